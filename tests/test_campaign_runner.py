"""Campaign runner: executors, chunking, store and resume, outputs, argument checks (method.md §8).

A real but small campaign: 12A.1, its ZPM nominal, factor ``attitude`` at
the default ±4° per axis (some samples saturate).  Every comparison of
results is exact (``np.array_equal``, NaN positions included): a sample's
row must not depend on the chunk, process or executor that computed it.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import pickle
import signal
import subprocess
import sys
import textwrap
import time
import tracemalloc
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from zpm import errors
from zpm.campaign import runner
from zpm.campaign.evaluate import COLUMNS, CampaignContext, evaluate
from zpm.campaign.identity import CONTEXT_NAME, MANIFEST_NAME
from zpm.campaign.perturbations import CampaignError
from zpm.campaign.runner import build_context, default_chunk_size, run_campaign, split
from zpm.campaign.store import ChunkStore, chunk_name

SAMPLES = 48
SEED = 2024


@pytest.fixture(scope="module")
def ctx(iss12: Any, nominal12_z: Any) -> CampaignContext:
    return build_context(iss12, nominal12_z, "attitude", SEED)


@pytest.fixture(scope="module")
def reference(ctx: CampaignContext) -> dict[str, np.ndarray]:
    """All samples in one batch, no runner involved."""
    return evaluate(ctx, range(SAMPLES))


@pytest.fixture(scope="module")
def reference_run(ctx: CampaignContext, tmp_path_factory: pytest.TempPathFactory) -> Any:
    out = tmp_path_factory.mktemp("reference") / "campaign"
    return run_campaign(ctx, SAMPLES, out, workers=1, progress=False)


def assert_same(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> None:
    assert tuple(a) == tuple(b) == COLUMNS
    for name in COLUMNS:
        assert a[name].dtype == b[name].dtype == np.float64, name
        assert np.array_equal(a[name], b[name], equal_nan=True), name


def fake_columns(indices: Any) -> dict[str, np.ndarray]:
    """Cheap stand-in for evaluate(): deterministic rows, some failures, NaNs where unsaturated."""
    idx = np.asarray(indices, dtype=np.int64)
    cols = {name: np.sin(idx * (k + 1.0)) for k, name in enumerate(COLUMNS)}
    cols["index"] = idx.astype(float)
    sat = (idx % 7 == 3).astype(float)
    cols["saturated"] = sat
    cols["saturation_time_s"] = np.where(sat > 0, 100.0 + idx, np.nan)
    cols["peak_momentum_pct"] = np.where(sat > 0, 100.0, 50.0 + np.abs(cols["peak_momentum_pct"]))
    cols["attitude_deg"] = np.abs(cols["attitude_deg"]) * 4.0
    return cols


# ---------------------------------------------------------------------------
# determinism


def test_reference_campaign_has_failures_and_successes(reference: dict[str, np.ndarray]) -> None:
    sat = reference["saturated"]
    assert 0 < sat.sum() < SAMPLES  # the comparison below is not trivially all-NaN or none
    assert np.isnan(reference["saturation_time_s"][sat == 0]).all()
    assert np.isfinite(reference["saturation_time_s"][sat == 1]).all()


@pytest.mark.parametrize(
    ("executor", "workers", "chunk_size", "in_process"),
    [
        ("local", 1, None, True),
        ("local", 2, None, True),  # one default chunk (>= 50 samples): no pool
        ("local", 2, 24, False),
        ("local", 2, 7, False),
        ("local", 1, 25, True),
        ("dask", 2, None, False),
        ("dask", 2, 7, False),
    ],
)
def test_executors_and_chunkings_give_identical_columns(
    ctx: CampaignContext,
    reference: dict[str, np.ndarray],
    tmp_path: Path,
    executor: str,
    workers: int,
    chunk_size: int | None,
    in_process: bool,
) -> None:
    res = run_campaign(
        ctx, SAMPLES, tmp_path / "c", executor=executor, workers=workers,
        chunk_size=chunk_size, progress=False,
    )  # fmt: skip
    assert_same(res.columns, reference)
    size = chunk_size or default_chunk_size(SAMPLES, workers)
    assert res.summary["chunk_size"] == size
    assert res.chunks_computed == math.ceil(SAMPLES / size)
    assert res.summary["in_process"] is in_process
    assert res.summary["executor"] == executor
    assert len(list((tmp_path / "c" / "store").glob("chunk-*.npz"))) == res.chunks_computed


@pytest.mark.parametrize("i", [0, 17, SAMPLES - 1])
def test_each_sample_reproducible_alone(ctx: CampaignContext, reference_run: Any, i: int) -> None:
    alone = evaluate(ctx, np.array([i], dtype=np.int64))
    for name in COLUMNS:
        assert np.array_equal(alone[name], reference_run.columns[name][i : i + 1], equal_nan=True)


def test_split_and_default_chunk_size() -> None:
    assert split([(0, 10)], 4) == [(0, 4), (4, 8), (8, 10)]
    assert split([(0, 3), (5, 12)], 5) == [(0, 3), (5, 10), (10, 12)]
    assert default_chunk_size(48, 2) == 48  # never above the sample count
    assert default_chunk_size(250, 2) == 250  # floor
    assert default_chunk_size(2000, 2) == 500  # 2 chunks per worker
    assert default_chunk_size(100_000, 8) == 5000  # ceiling
    # re-optimisation flies sample by sample: ~10 chunks per worker, at least one sample
    assert default_chunk_size(250, 2, "reopt") == 13
    assert default_chunk_size(5, 2, "reopt") == 1
    assert default_chunk_size(100_000, 8, "reopt") == 250
    for n in (1, 7, 99, 1234):
        chunks = split([(0, n)], default_chunk_size(n, 3))
        assert [i for a, b in chunks for i in range(a, b)] == list(range(n))


# ---------------------------------------------------------------------------
# store and resume


# The killed run flies the test's own context (pickled), so that the
# comparison with an uninterrupted run below is exact; rebuilding it from the
# scenario in the child would reproduce the nominal commands only to a few
# ulps (BLAS in the interpolation) -- see test_resume_adopts_the_stored_inputs.
_KILLED_RUN = textwrap.dedent(
    """
    import pickle
    from zpm.campaign.runner import run_campaign
    with open({ctx_file!r}, "rb") as f:
        ctx = pickle.load(f)
    run_campaign(ctx, {samples}, {out!r}, executor="local", workers=1, chunk_size={chunk},
                 progress=False)
    """
)


def _chunk_files(store: Path) -> dict[str, tuple[int, int]]:
    return {p.name: (p.stat().st_mtime_ns, p.stat().st_ino) for p in store.glob("chunk-*.npz")}


def test_resume_after_kill_computes_only_the_missing_samples(
    ctx: CampaignContext, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    samples, chunk = 300, 10
    out = tmp_path / "killed"
    store = out / "store"
    ctx_file = tmp_path / "ctx.pkl"
    ctx_file.write_bytes(pickle.dumps(ctx))
    code = _KILLED_RUN.format(ctx_file=str(ctx_file), samples=samples, out=str(out), chunk=chunk)
    proc = subprocess.Popen([sys.executable, "-c", code], stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 120.0
        while len(_chunk_files(store)) < 3:
            assert proc.poll() is None, proc.stderr.read().decode() if proc.stderr else ""
            assert time.monotonic() < deadline, "no chunk files within 120 s"
            time.sleep(0.05)
    finally:
        proc.kill()  # SIGKILL: no clean-up of any kind
        proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL
    assert not (out / "campaign.json").exists()

    # What a kill (or a disk error) may leave behind: a stray temp file and a
    # truncated chunk.  Neither may be taken for a finished chunk.
    (store / f".{chunk_name(290, 300)}.0123456789ab.tmp").write_bytes(b"PK\x03\x04partial")
    (store / chunk_name(290, 300)).write_bytes(b"PK\x03\x04truncated")
    before = _chunk_files(store)
    before.pop(chunk_name(290, 300))
    done = sorted(tuple(int(x) for x in name[6:-4].split("-")) for name in before)
    assert len(done) >= 3

    with pytest.raises(CampaignError, match=r"^out: .* already holds a campaign store$") as err:
        run_campaign(ctx, samples, out, workers=1, progress=False)
    assert err.value.reason == errors.STORE_EXISTS  # the CLI: pass --resume, or another --out

    computed: list[int] = []

    def counting_evaluate(c: CampaignContext, indices: Any) -> dict[str, np.ndarray]:
        computed.extend(indices)
        return evaluate(c, indices)

    monkeypatch.setattr(runner, "evaluate", counting_evaluate)
    res = run_campaign(ctx, samples, out, workers=1, resume=True, progress=False)
    monkeypatch.undo()

    finished_before = {i for a, b in done for i in range(a, b)}
    assert sorted(computed) == sorted(set(range(samples)) - finished_before)  # each once
    assert res.chunks_reused == len(done)
    assert res.chunks_discarded == 1
    assert res.summary["resumed"] is True
    after = _chunk_files(store)
    for name, stamp in before.items():
        assert after[name] == stamp, f"{name} was rewritten"
    assert not list(store.glob(".*.tmp"))
    assert np.array_equal(res.columns["index"], np.arange(samples, dtype=float))

    uninterrupted = run_campaign(
        ctx, samples, tmp_path / "whole", workers=1, chunk_size=samples, progress=False
    )
    assert_same(res.columns, uninterrupted.columns)
    assert (out / "samples.csv").read_bytes() == (tmp_path / "whole" / "samples.csv").read_bytes()


def test_resume_after_an_error_keeps_finished_chunks(
    ctx: CampaignContext, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    calls: list[tuple[int, int]] = []

    def failing(c: CampaignContext, indices: Any) -> dict[str, np.ndarray]:
        r = range(indices.start, indices.stop)
        calls.append((r.start, r.stop))
        if r.start == 300:
            raise RuntimeError("node lost")
        return fake_columns(r)

    monkeypatch.setattr(runner, "evaluate", failing)
    with pytest.raises(RuntimeError, match="node lost"):
        run_campaign(ctx, 500, tmp_path / "c", workers=1, chunk_size=100, progress=False)
    assert sorted(_chunk_files(tmp_path / "c" / "store")) == [
        chunk_name(a, a + 100) for a in (0, 100, 200)
    ]
    calls.clear()
    monkeypatch.setattr(runner, "evaluate", lambda c, idx: fake_columns(idx))
    res = run_campaign(
        ctx, 500, tmp_path / "c", workers=1, chunk_size=150, resume=True, progress=False
    )
    assert res.chunks_reused == 3 and res.chunks_computed == 2  # 300..450, 450..500
    assert_same(res.columns, fake_columns(range(500)))


def test_resume_of_a_finished_campaign_computes_nothing(
    ctx: CampaignContext, reference_run: Any, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    out = tmp_path / "again"
    src = reference_run.out_dir / "store"
    (out / "store").mkdir(parents=True)
    for p in src.iterdir():
        (out / "store" / p.name).write_bytes(p.read_bytes())

    def no_evaluate(*args: Any) -> None:
        raise AssertionError("nothing should be recomputed")

    monkeypatch.setattr(runner, "evaluate", no_evaluate)
    # Not even a Dask cluster is started when nothing is missing.
    res = run_campaign(ctx, SAMPLES, out, executor="dask", resume=True, progress=False)
    assert res.chunks_computed == 0
    assert_same(res.columns, reference_run.columns)


def test_existing_store_is_never_overwritten(reference_run: Any, ctx: CampaignContext) -> None:
    store = reference_run.out_dir / "store"
    before = _chunk_files(store)
    manifest = (store / MANIFEST_NAME).read_text()
    with pytest.raises(CampaignError, match=r"^out: .* already holds a campaign store$") as err:
        run_campaign(ctx, SAMPLES, reference_run.out_dir, workers=1, progress=False)
    assert err.value.reason == errors.STORE_EXISTS
    assert _chunk_files(store) == before
    assert (store / MANIFEST_NAME).read_text() == manifest


@pytest.mark.parametrize(
    ("change", "field"),
    [
        ({"seed": SEED + 1}, "seed"),
        ({"factor": "rate"}, "factor"),
        ({"ranges": {"attitude_deg": 2.0}}, "ranges"),
        ({"command_interval": 20.0}, "command_interval_s"),
        ({"step_s": 5.0}, "step_s"),
        ({"samples": SAMPLES + 1}, "samples"),
        ({"nominal": "slack"}, "commands.quaternions"),
    ],
)
def test_resume_refuses_a_different_campaign(
    reference_run: Any,
    iss12: Any,
    nominal12_z: Any,
    nominal12_s: Any,
    change: dict[str, Any],
    field: str,
) -> None:
    args: dict[str, Any] = {"factor": "attitude", "seed": SEED}
    kwargs: dict[str, Any] = {}
    nominal = nominal12_s if change.get("nominal") == "slack" else nominal12_z
    samples = change.get("samples", SAMPLES)
    for key in ("seed", "factor", "ranges", "command_interval", "step_s"):
        if key in change:
            (args if key in ("seed", "factor") else kwargs)[key] = change[key]
    if args["factor"] == "rate":
        kwargs.pop("ranges", None)
    other = build_context(iss12, nominal, args["factor"], args["seed"], **kwargs)
    before = _chunk_files(reference_run.out_dir / "store")
    with pytest.raises(CampaignError) as err:
        run_campaign(other, samples, reference_run.out_dir, resume=True, workers=1, progress=False)
    msg = str(err.value)
    assert msg.startswith(f"resume: {field} differs") and "\n" not in msg
    assert msg.endswith("rerun with the stored settings") and "--" not in msg
    assert err.value.reason == errors.SETTINGS_DIFFER  # the CLI: or choose another --out
    assert _chunk_files(reference_run.out_dir / "store") == before


def _nudged(ctx: CampaignContext, rel: float) -> CampaignContext:
    """``ctx`` with its command rates changed by ``rel`` relative (0: by one ulp)."""
    rates = ctx.commands.rates
    new = np.nextafter(rates, np.inf) if rel == 0.0 else rates * (1.0 + rel)
    return dataclasses.replace(ctx, commands=dataclasses.replace(ctx.commands, rates=new))


def test_resume_adopts_the_stored_inputs(
    ctx: CampaignContext, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A context equal to a few ulps resumes with the first run's numbers; more is refused."""
    seen: list[np.ndarray] = []

    def recording(c: CampaignContext, indices: Any) -> dict[str, np.ndarray]:
        seen.append(c.commands.rates)
        if indices.start >= 100:
            raise KeyboardInterrupt  # the first run stops after one chunk
        return fake_columns(indices)

    monkeypatch.setattr(runner, "evaluate", recording)
    out = tmp_path / "c"
    with pytest.raises(KeyboardInterrupt):
        run_campaign(ctx, 300, out, workers=1, chunk_size=100, progress=False)
    assert (out / "store" / CONTEXT_NAME).exists()

    with pytest.raises(CampaignError) as err:
        run_campaign(_nudged(ctx, 1e-9), 300, out, workers=1, resume=True, progress=False)
    msg = str(err.value)
    assert msg.startswith("resume: commands.rates differs") and "another nominal" in msg

    seen.clear()

    def recording_all(c: CampaignContext, indices: Any) -> dict[str, np.ndarray]:
        seen.append(c.commands.rates)
        return fake_columns(indices)

    monkeypatch.setattr(runner, "evaluate", recording_all)
    nudged = _nudged(ctx, 0.0)
    assert not np.array_equal(nudged.commands.rates, ctx.commands.rates)
    res = run_campaign(nudged, 300, out, workers=1, resume=True, progress=False)
    assert res.chunks_reused == 1 and seen
    for rates in seen:
        assert np.array_equal(rates, ctx.commands.rates)  # the stored numbers, not the nudged


def test_store_rejects_overlapping_chunks(ctx: CampaignContext, tmp_path: Path) -> None:
    store = ChunkStore.open(tmp_path / "store", ctx, 30, resume=False)
    store.create()
    store.write_chunk(0, 20, fake_columns(range(0, 20)))
    store.write_chunk(10, 30, fake_columns(range(10, 30)))
    with pytest.raises(CampaignError, match="^store: .* overlap"):
        store.finished()
    with pytest.raises(CampaignError, match="^store: samples 10..19 are duplicated"):
        store.assemble()


def test_store_write_chunk_checks_its_range(ctx: CampaignContext, tmp_path: Path) -> None:
    store = ChunkStore.open(tmp_path / "store", ctx, 30, resume=False)
    store.create()
    with pytest.raises(ValueError, match="index column"):
        store.write_chunk(0, 10, fake_columns(range(1, 11)))
    assert store.finished() == ([], 0)


# ---------------------------------------------------------------------------
# outputs


def test_samples_csv(reference_run: Any) -> None:
    with open(reference_run.out_dir / "samples.csv", newline="") as f:
        rows = list(csv.reader(f))
    assert tuple(rows[0]) == COLUMNS
    body = rows[1:]
    assert len(body) == SAMPLES
    assert [int(r[0]) for r in body] == list(range(SAMPLES))
    cols = reference_run.columns
    assert {r[COLUMNS.index("saturated")] for r in body} <= {"0", "1"}
    for k, name in enumerate(COLUMNS):
        parsed = np.array([float(r[k]) for r in body])
        assert np.array_equal(parsed, cols[name], equal_nan=True), name  # exact round trip
    never = cols["saturated"] == 0
    assert {
        r[COLUMNS.index("saturation_time_s")] for r, n in zip(body, never, strict=True) if n
    } == {"nan"}


def test_campaign_json(reference_run: Any) -> None:
    summary = json.loads((reference_run.out_dir / "campaign.json").read_text())
    assert summary == reference_run.summary
    for key in (
        "samples", "failures", "failure_fraction", "peak_momentum_pct_max", "tolerance_limit",
        "factor", "seed", "ranges", "range_units", "scenario", "executor", "workers",
        "chunk_size", "wall_time_s",
    ):  # fmt: skip
        assert key in summary, key
    assert summary["samples"] == SAMPLES
    assert summary["failures"] == int(reference_run.columns["saturated"].sum())
    assert summary["ranges"] == {"attitude_deg": 4.0}
    assert summary["range_units"] == {"attitude_deg": "deg"}
    assert summary["scenario"] == "iss-12a1-yaw90"
    limit = summary["tolerance_limit"]["attitude_deg"]
    failed = reference_run.columns["saturated"] == 1
    assert limit["bounded"] is True
    assert limit["value"] == reference_run.columns["attitude_deg"][failed].min()
    assert not list(reference_run.out_dir.glob(".*.tmp"))


def test_progress_bar(ctx: CampaignContext, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                      capsys: pytest.CaptureFixture[str]) -> None:  # fmt: skip
    monkeypatch.setattr(runner, "evaluate", lambda c, idx: fake_columns(idx))
    run_campaign(ctx, 200, tmp_path / "on", workers=1, chunk_size=50, progress=True)
    assert "200/200" in capsys.readouterr().err
    run_campaign(ctx, 200, tmp_path / "off", workers=1, chunk_size=50, progress=False)
    run_campaign(ctx, 200, tmp_path / "auto", workers=1, chunk_size=50)  # stderr not a tty
    assert capsys.readouterr().err == ""


def test_memory_stays_bounded_for_100k_samples(
    ctx: CampaignContext, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Storage, assembly and CSV of 100,000 samples need the final columns and little more.

    The flights are replaced by a cheap stand-in (evaluate() itself keeps
    no histories, only its (chunk,) summaries); what is measured is
    everything the runner adds around it.
    """
    n = 100_000
    monkeypatch.setattr(runner, "evaluate", lambda c, idx: fake_columns(idx))
    tracemalloc.start()
    try:
        res = run_campaign(ctx, n, tmp_path / "big", workers=1, progress=False)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    final = n * len(COLUMNS) * 8  # the columns the result must hold: 24.8 MB
    assert res.chunks_computed == n // default_chunk_size(n, 1)
    assert peak < final + 12e6, f"peak {peak / 1e6:.1f} MB for {final / 1e6:.1f} MB of columns"
    assert (tmp_path / "big" / "samples.csv").stat().st_size > 0


# ---------------------------------------------------------------------------
# argument checks


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"samples": 0}, "samples"),
        ({"samples": -5}, "samples"),
        ({"samples": 2.5}, "samples"),
        ({"samples": True}, "samples"),
        ({"workers": 0}, "workers"),
        ({"workers": -1}, "workers"),
        ({"chunk_size": 0}, "chunk_size"),
        ({"executor": "threads"}, "executor"),
        ({"scheduler": "tcp://127.0.0.1:8786"}, "scheduler"),
        ({"executor": "dask", "scheduler": ""}, "scheduler"),
        ({"executor": "dask", "scheduler": "tcp://127.0.0.1:8786", "workers": 2}, "workers"),
    ],
)
def test_bad_arguments(
    ctx: CampaignContext, tmp_path: Path, kwargs: dict[str, Any], field: str
) -> None:
    args: dict[str, Any] = {"samples": 10, **kwargs}
    with pytest.raises(CampaignError) as err:
        run_campaign(ctx, out_dir=tmp_path / "c", progress=False, **args)
    msg = str(err.value)
    assert msg.startswith(f"{field}: ") and "\n" not in msg
    assert not (tmp_path / "c").exists()


def test_unreachable_scheduler(ctx: CampaignContext, tmp_path: Path) -> None:
    t = time.monotonic()
    with pytest.raises(CampaignError) as err:
        run_campaign(
            ctx, 10, tmp_path / "c", executor="dask", scheduler="tcp://127.0.0.1:1",
            connect_timeout_s=1.0, progress=False,
        )  # fmt: skip
    msg = str(err.value)
    assert msg.startswith("scheduler: cannot reach tcp://127.0.0.1:1") and "\n" not in msg
    assert msg.endswith("start one with `dask scheduler`")
    assert err.value.reason == errors.LOCAL_CLUSTER  # the CLI: or omit --scheduler
    assert time.monotonic() - t < 15.0
    assert not (tmp_path / "c" / "store").exists()  # a retry needs no --resume


def test_context_is_not_a_context(tmp_path: Path) -> None:
    with pytest.raises(CampaignError, match="^context: "):
        run_campaign("ctx", 10, tmp_path)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"ranges": {"attitude_deg": -1.0}}, "range"),
        ({"ranges": {"attitude_deg": float("nan")}}, "range"),
        ({"ranges": {"rate_mdeg_s": 1.0}}, "range"),  # not an attitude range
        ({"factor": "spin"}, "factor"),
        ({"seed": -1}, "seed"),
        ({"seed": 1.5}, "seed"),
        ({"command_interval": 0.0}, "command_interval"),
        ({"command_interval": 1e9}, "command_interval"),
        ({"step_s": 0.0}, "step"),
        ({"step_s": float("inf")}, "step"),
    ],
)
def test_bad_context_arguments(
    iss12: Any, nominal12_z: Any, kwargs: dict[str, Any], field: str
) -> None:
    args: dict[str, Any] = {"factor": "attitude", "seed": 1, **kwargs}
    with pytest.raises(CampaignError) as err:
        build_context(iss12, nominal12_z, **args)
    msg = str(err.value)
    assert msg.startswith(f"{field}: ") and "\n" not in msg


def test_nominal_of_another_scenario_is_refused(iss13: Any, nominal12_z: Any) -> None:
    with pytest.raises(CampaignError, match="^nominal: solves scenario 'iss-12a1-yaw90'"):
        build_context(iss13, nominal12_z, "attitude", 1)


def test_context_round_trips_its_settings(ctx: CampaignContext, iss12: Any) -> None:
    assert ctx.scenario_name == iss12.name and ctx.factor == "attitude" and ctx.seed == SEED
    assert ctx.ranges == {"attitude_deg": 4.0}
    assert np.array_equal(ctx.x0, iss12.initial.vector())
    assert np.array_equal(ctx.target.quaternion, iss12.final.quaternion)
    assert np.allclose(np.diff(ctx.commands.times), iss12.command_interval)
    assert ctx.kd == iss12.kd and ctx.kp == iss12.kp
