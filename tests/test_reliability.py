"""Reliability of long runs (issue 10): kill and resume, one writer per output, clean-up,
bounded run times and exit codes, clean stderr.

Most tests run ``zpm`` as a user does (a subprocess, killed with SIGKILL where a kill
is the point); the refusals of absurd scenario scales, options and campaign sizes,
rules of the library, run in this process (``helpers.zpm_here``, stopped after 60 s
like the subprocesses), and so do the runs after a kill that was only simulated and
references compared with a subprocess's results only where they are exact anyway (the
draws); the bit-for-bit references of killed-and-resumed runs stay fresh processes
(tests/test_reopt_reproducible.py: in-process rows once differed from fresh processes'
in their last bits, in some orders of the full suite); every test ends within 60 s.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from helpers import (
    DASK,
    ISS12,
    assert_clean_stderr,
    assert_one_line_error,
    command_env,
    free_port,
    start_dask,
    stop_group,
    zpm,
    zpm_here,
)

from zpm.campaign.identity import UPDATES_NAME, compare_updates
from zpm.campaign.store import ChunkStore
from zpm.modes import STUDY_MODES

STORE_INPUTS = ("manifest.json", "context.npz", UPDATES_NAME)


def start(*args: str | os.PathLike[str], cwd: Path) -> subprocess.Popen[str]:
    """``zpm ARGS`` started in the background (stdout and stderr captured)."""
    return subprocess.Popen(
        [sys.executable, "-m", "zpm.cli", *map(str, args)],
        cwd=cwd,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=command_env(),
    )


def wait_for(condition: Callable[[], bool], proc: subprocess.Popen[str], timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        if proc.poll() is not None:
            _, err = proc.communicate()
            pytest.fail(f"finished (exit {proc.returncode}) before the kill: {err}")
        assert time.monotonic() < deadline, "condition not met in time"
        time.sleep(0.05)


def kill9(proc: subprocess.Popen[str]) -> None:
    proc.kill()  # SIGKILL: no clean-up of any kind
    proc.communicate(timeout=30)
    assert proc.returncode == -signal.SIGKILL


def chunks(store: Path) -> list[Path]:
    return sorted(store.glob("chunk-*.npz"))


def inputs_only(src: Path, dst: Path) -> None:
    """Copy the stored inputs of every campaign store under ``src`` (no chunks) to ``dst``.

    Resuming such a copy flies the stored inputs from scratch in one run: what an
    uninterrupted run with the first run's inputs computes.
    """
    for manifest in src.rglob("store/manifest.json"):
        store = manifest.parent
        target = dst / store.relative_to(src)
        target.mkdir(parents=True)
        for name in STORE_INPUTS:
            if (store / name).exists():
                shutil.copy2(store / name, target / name)


def csv_files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("samples.csv"))}


# ---------------------------------------------------------------------------
# kill and resume of guided runs


@pytest.mark.parametrize("guidance", ["noc", "mpc", "bounded"])
def test_guided_campaign_killed_and_resumed_is_bit_identical(tmp_path: Path, guidance: str) -> None:
    # 5 chunks of 4: killed after 2, so both stored and recomputed chunks are in the result
    args = ("campaign", ISS12, "--factor", "attitude", "--guidance", guidance, "--samples", "20")
    out = tmp_path / guidance
    proc = start(*args, "--chunk-size", "4", "--workers", "1", "--out", out, cwd=tmp_path)
    wait_for(lambda: len(chunks(out / "store")) >= 2, proc, timeout=45)
    kill9(proc)
    assert (out / "store" / UPDATES_NAME).is_file()
    killed = {p.name: p.read_bytes() for p in chunks(out / "store")}
    assert 2 <= len(killed) < 5

    # A fresh process rebuilds the gains with last-bit differences (~1e-11): accepted,
    # and the first run's stored gains are flown.
    resumed = zpm(*args, "--chunk-size", "4", "--workers", "1", "--resume", "--out", out,
                  cwd=tmp_path)  # fmt: skip
    assert resumed.returncode == 0, resumed.stderr
    for name, data in killed.items():
        assert (out / "store" / name).read_bytes() == data, f"{name} was rewritten"

    ref = tmp_path / "ref"
    inputs_only(out, ref)
    whole = zpm(*args, "--chunk-size", "20", "--resume", "--out", ref, cwd=tmp_path)
    assert whole.returncode == 0, whole.stderr
    assert "1 computed, 0 reused" in whole.stderr
    assert (out / "samples.csv").read_bytes() == (ref / "samples.csv").read_bytes()


def test_study_killed_and_resumed_is_bit_identical(tmp_path: Path) -> None:
    # open loop and one guided mode: what a study resumes is mode-blind (each campaign's
    # store); MPC's and bounded's stored updates are resumed above, campaign by campaign
    args = ("study", ISS12, "--samples", "4", "--window-samples", "4", "--workers", "1",
            "--modes", "open,noc")  # fmt: skip
    out = tmp_path / "study"
    proc = start(*args, "--out", out, cwd=tmp_path)
    # killed in the momentum campaigns: attitude and rate (open, NOC) are done
    wait_for(lambda: (out / "momentum-noc" / "store" / "manifest.json").exists(), proc, 50)
    kill9(proc)
    assert not (out / "study.json").exists()
    done = {str(p.relative_to(out)): p.read_bytes() for p in out.glob("*/store/chunk-*.npz")}
    assert any(name.startswith("rate-noc/") for name in done)

    resumed = zpm(*args, "--resume", "--out", out, cwd=tmp_path)
    assert resumed.returncode == 0, resumed.stderr
    for name, data in done.items():  # finished campaigns, guided ones included, are reused
        assert (out / name).read_bytes() == data, f"{name} was rewritten"
    ref = tmp_path / "ref"
    inputs_only(out, ref)
    whole = zpm(*args, "--resume", "--out", ref, cwd=tmp_path)
    assert whole.returncode == 0, whole.stderr
    got, want = csv_files(out), csv_files(ref)
    assert len(got) == 14 and got == want


@dataclasses.dataclass(frozen=True)
class _SolvingUpdate:
    """A guidance update that carries its own data and solves per sample."""

    time_s: float
    weights: np.ndarray
    label: str

    def commands(self, states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One command per sample: the identity attitude at rest (never flown here)."""
        n = states.shape[0]
        return np.tile([1.0, 0.0, 0.0, 0.0], (n, 1, 1)), np.zeros((n, 1, 3))


class _PlainUpdate:
    def __init__(self, time_s: float, data: dict[str, Any]) -> None:
        self.time_s = time_s
        self.data = data


class _SlottedUpdate:
    __slots__ = ("gain", "time_s")

    def __init__(self, time_s: float, gain: np.ndarray) -> None:
        self.time_s = time_s
        self.gain = gain


def test_updates_are_compared_field_by_field_to_their_rounding() -> None:
    w = np.linspace(1.0, 2.0, 5)
    stored = (_SolvingUpdate(0.0, w, "a"), _PlainUpdate(1.0, {"gain": w, "n": 3}))
    close = (_SolvingUpdate(0.0, w * (1 + 1e-9), "a"), _PlainUpdate(1.0, {"gain": w, "n": 3}))
    assert compare_updates(stored, close) is None
    far = (_SolvingUpdate(0.0, w, "a"), _PlainUpdate(1.0, {"gain": w * 1.001, "n": 3}))
    name, rel = compare_updates(stored, far) or ("", 0.0)
    assert name == "update1.data['gain']" and rel == pytest.approx(1e-3, rel=1e-6)
    other = (_SolvingUpdate(0.0, w, "b"), stored[1])
    assert compare_updates(stored, other) == ("update0.label", float("inf"))
    assert compare_updates(stored, stored[:1]) is not None
    slotted = (_SlottedUpdate(0.0, w),)
    assert compare_updates(slotted, (_SlottedUpdate(0.0, w * (1 + 1e-12)),)) is None
    assert compare_updates(slotted, (_SlottedUpdate(0.0, -w),)) == ("update0.gain", 2.0)


def test_a_foreign_chunk_is_recomputed(iss12: Any, nominal12_z: Any, tmp_path: Path) -> None:
    from zpm.campaign.runner import build_context, run_campaign

    one, two = (build_context(iss12, nominal12_z, "attitude", seed) for seed in (1, 2))
    a = run_campaign(one, 20, tmp_path / "a", chunk_size=10, workers=1, progress=False)
    b = run_campaign(two, 20, tmp_path / "b", chunk_size=10, workers=1, progress=False)
    name = "chunk-000000000-000000010.npz"
    shutil.copy2(a.out_dir / "store" / name, b.out_dir / "store" / name)  # same range, other run
    again = run_campaign(two, 20, tmp_path / "b", workers=1, resume=True, progress=False)
    assert (again.chunks_computed, again.chunks_reused, again.chunks_discarded) == (1, 1, 1)
    for column, values in b.columns.items():
        np.testing.assert_array_equal(again.columns[column], values, err_msg=column)


# ---------------------------------------------------------------------------
# one writer per output directory


def _race(
    first: list[str | Path], second: list[str | Path], cwd: Path, reset: Path | None = None
) -> subprocess.CompletedProcess[str]:
    """Start both commands together: one runs (exit 0), the other is refused at once (exit 2).

    Returns the winner.  Should the two not overlap at all on a loaded machine (the
    second refused for the finished first one's results), ``reset`` is removed and the
    race run again.
    """
    for _ in range(3):
        procs = [start(*first, cwd=cwd), start(*second, cwd=cwd)]
        results = []
        for p in procs:
            out, err = p.communicate(timeout=120)
            assert_clean_stderr(err)
            results.append(subprocess.CompletedProcess(p.args, p.returncode, out, err))
        codes = sorted(r.returncode for r in results)
        assert codes in ([0, 2], [0, 0]), [(r.returncode, r.stderr) for r in results]
        winner = next(r for r in results if r.returncode == 0)
        loser = next((r for r in results if r is not winner), winner)
        if loser.returncode == 2 and "being written by another zpm run" in loser.stderr:
            assert_one_line_error(loser, 2)
            return winner
        assert reset is not None, "the two runs did not overlap"
        shutil.rmtree(reset)
    pytest.fail("the two runs never overlapped")


@pytest.mark.parametrize("executor", ["local", "dask"])
def test_two_campaigns_into_one_out(tmp_path: Path, executor: str) -> None:
    out = tmp_path / "out"
    base: list[str | Path] = ["campaign", ISS12, "--factor", "attitude", "--samples", "30",
                              "--executor", executor, "--out", out]  # fmt: skip
    winner = _race([*base, "--seed", "1"], [*base, "--seed", "2"], tmp_path, reset=out)
    seed = 1 if winner.args[-1] == "1" else 2
    store = ChunkStore._read_manifest(out / "store")
    assert store is not None and store["seed"] == seed
    assert json.loads((out / "campaign.json").read_text())["seed"] == seed
    # the winner's campaign run alone, the reference: in this process and on the local
    # executor (every executor computes the same columns, tests/test_campaign_runner.py)
    alone = tmp_path / "alone"
    proc = zpm_here("campaign", ISS12, "--factor", "attitude", "--samples", "30",
                    "--out", alone, "--seed", str(seed), cwd=tmp_path)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    got = (out / "samples.csv").read_text().splitlines()
    want = (alone / "samples.csv").read_text().splitlines()
    # same draws (the perturbation columns are exact); flights agree to rounding
    assert [r.split(",")[:24] for r in got] == [r.split(",")[:24] for r in want]
    assert not (out / ".zpm.lock").exists()


def test_two_solves_into_one_out(tmp_path: Path) -> None:
    out = tmp_path / "out"
    winner = _race(
        ["solve", ISS12, "--formulation", "inequality", "--out", out],
        ["solve", ISS12, "--formulation", "slack", "--out", out],
        tmp_path,
        reset=out,
    )
    form = winner.args[winner.args.index("--formulation") + 1]
    assert json.loads((out / "nominal.json").read_text())["formulation"] == form
    assert sorted(p.name for p in out.iterdir()) == [
        "commands.csv", "commands.json", "euler.png", "momentum.png", "nominal.json", "rates.png",
    ]  # fmt: skip


def test_concurrent_resumes_leave_a_finishable_store(tmp_path: Path) -> None:
    out = tmp_path / "c"
    args = ["campaign", ISS12, "--factor", "attitude", "--samples", "40", "--workers", "1"]
    proc = start(*args, "--chunk-size", "4", "--out", out, cwd=tmp_path)
    wait_for(lambda: len(chunks(out / "store")) >= 1, proc, timeout=45)
    kill9(proc)
    _race(
        [*args, "--chunk-size", "3", "--resume", "--out", out],
        [*args, "--chunk-size", "7", "--resume", "--out", out],
        tmp_path,
    )
    again = zpm_here(*args, "--resume", "--out", out, cwd=tmp_path)  # the store: in-process
    assert again.returncode == 0, again.stderr
    assert "0 computed" in again.stderr


# ---------------------------------------------------------------------------
# clean-up after kills


def _children(pid: int) -> list[int]:
    import psutil

    try:
        return [c.pid for c in psutil.Process(pid).children(recursive=True)]
    except psutil.NoSuchProcess:
        return []


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
def test_pool_workers_die_with_a_killed_campaign(tmp_path: Path) -> None:
    import psutil

    out = tmp_path / "c"
    proc = start("campaign", ISS12, "--factor", "attitude", "--samples", "400", "--workers", "2",
                 "--chunk-size", "5", "--out", out, cwd=tmp_path)  # fmt: skip
    wait_for(lambda: len(_children(proc.pid)) >= 2 and bool(chunks(out / "store")), proc, 45)
    workers = [psutil.Process(p) for p in _children(proc.pid)]
    kill9(proc)
    try:
        _, alive = psutil.wait_procs(workers, timeout=20)
        assert not alive, "pool workers outlived their campaign"
    finally:
        for p in workers:  # a failing run must not leave them behind either
            with contextlib.suppress(psutil.NoSuchProcess):
                p.kill()


def test_a_killed_force_run_is_cleaned_up_by_the_next_run(tmp_path: Path) -> None:
    out = tmp_path / "c"
    args = ["campaign", ISS12, "--factor", "attitude", "--samples", "20", "--out", out]
    # no process is killed: the kill's leftovers are made by hand, the clean-up is the
    # library's, so both runs are in this process
    assert zpm_here(*args, cwd=tmp_path).returncode == 0
    before = (out / "samples.csv").read_bytes()
    # what `kill -9` of a --force run leaves before its new store exists
    aside = out / ".zpm-replaced-abc123"
    aside.mkdir()
    for name in ("store", "samples.csv", "campaign.json", "peak-momentum.png"):
        os.replace(out / name, aside / name)
    proc = zpm_here(*args, "--resume", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "0 computed" in proc.stderr  # the old store was restored, not recomputed
    assert (out / "samples.csv").read_bytes() == before
    assert not list(out.glob(".zpm-replaced-*"))


# ---------------------------------------------------------------------------
# bounded run times and the right exit codes


def _scenario_with(tmp_path: Path, old: str, new: str) -> Path:
    import re

    from zpm import scenario

    text = scenario._builtin_dir().joinpath(f"{ISS12}.toml").read_text(encoding="utf-8")
    edited, count = re.subn(old, new, text, count=1, flags=re.M | re.S)
    assert count == 1, old
    path = tmp_path / "edited.toml"
    path.write_text(edited, encoding="utf-8")
    return path


@pytest.mark.parametrize(
    ("old", "new", "field"),
    [
        (r"^kp = .*?$", "kp = 1e300", "controller.kp"),
        (r"^kd = .*?$", "kd = 1e300", "controller.kd"),
        (r"^rate = .*?$", "rate = 1e300", "orbit.rate"),
        (
            r"^inertia = \[.*?\n\]",
            "inertia = [[1e-300, 0.0, 0.0], [0.0, 1e-300, 0.0], [0.0, 0.0, 1e-300]]",
            "vehicle.inertia",
        ),
        (r"^command_interval = .*?$", "command_interval = 1e-9", "controller.command_interval"),
    ],
    ids=["kp", "kd", "orbit-rate", "inertia", "command-interval"],
)
def test_absurd_scenario_scales_are_refused(tmp_path: Path, old: str, new: str, field: str) -> None:
    path = _scenario_with(tmp_path, old, new)
    proc = zpm_here("simulate", path, "--out", tmp_path / "out", cwd=tmp_path, timeout=60)
    assert f"{field}: " in assert_one_line_error(proc, 2)
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(
    ("args", "field"),
    [
        (["simulate", ISS12, "--perturb-rate", "1e300,0,0"], "perturbation.rate_mdeg_s"),
        (["simulate", ISS12, "--perturb-momentum", "1e300,0,0"], "perturbation.momentum"),
        (["simulate", ISS12, "--perturb-attitude", "1e300,0,0"], "perturbation.attitude_deg"),
        (["simulate", ISS12, "--guidance", "noc", "--update-interval", "1e-9"], "update_interval"),
        (["timing", ISS12, "--update-interval", "1e-9"], "update_interval"),
        (["study", ISS12, "--update-interval", "1e-9"], "update_interval"),
        (
            [
                "campaign",
                ISS12,
                "--factor",
                "rate",
                "--guidance",
                "noc",
                "--update-interval",
                "1e-9",
            ],
            "update_interval",
        ),  # fmt: skip
        (["simulate", ISS12, "--guidance", "noc", "--update-interval", "15"], "update_interval"),
        (["simulate", ISS12, "--command-interval", "1e9"], "command_interval"),
        (["campaign", ISS12, "--factor", "rate", "--command-interval", "1e9"], "command_interval"),
        (["simulate", ISS12, "--command-interval", "1e-9"], "command_interval"),
        (["campaign", ISS12, "--factor", "rate", "--step", "1e-9"], "step"),
        (
            [
                "campaign",
                ISS12,
                "--factor",
                "rate",
                "--executor",
                "dask",
                "--connect-timeout",
                "1e300",
            ],
            "connect_timeout",
        ),  # fmt: skip
    ],
    ids=[
        "rate",
        "momentum",
        "attitude",
        "simulate-update",
        "timing-update",
        "study-update",
        "campaign-update",
        "simulate-update-multiple",
        "simulate-command",
        "campaign-command",
        "simulate-command-tiny",
        "campaign-step",
        "connect-timeout",
    ],  # fmt: skip
)
def test_absurd_options_are_refused_naming_the_field(
    tmp_path: Path, args: list[str], field: str
) -> None:
    proc = zpm_here(*args, "--out", tmp_path / "out", cwd=tmp_path, timeout=60)
    message = assert_one_line_error(proc, 2)
    assert f"zpm: error: {field}: " in message and "--" not in message.split(":", 2)[2][:40]
    assert not (tmp_path / "out").exists()


def test_a_scenario_that_is_a_device_or_too_large_is_refused(tmp_path: Path) -> None:
    link = tmp_path / "zero.toml"
    link.symlink_to("/dev/zero")
    proc = zpm("solve", link, cwd=tmp_path, timeout=60)
    assert "not a regular file" in assert_one_line_error(proc, 2)
    big = tmp_path / "big.toml"
    big.write_bytes(b"#" * (2 << 20))
    proc = zpm("solve", big, cwd=tmp_path, timeout=60)
    assert "larger than" in assert_one_line_error(proc, 2)


# ---------------------------------------------------------------------------
# schedulers that do not answer, are not Dask, or go away


def _peer(answer: bytes | None) -> tuple[str, Callable[[], None]]:
    """A TCP server on a free loopback port that accepts and then never speaks
    (``answer=None``) or answers every connection with ``answer``; (address, stop)."""
    import socket
    import threading

    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen(16)
    held: list[socket.socket] = []

    def serve() -> None:
        while True:
            try:
                conn, _ = server.accept()
            except OSError:
                return
            held.append(conn)
            if answer is not None:
                with contextlib.suppress(OSError):
                    conn.sendall(answer)

    threading.Thread(target=serve, daemon=True).start()

    def stop() -> None:
        server.close()
        for c in held:
            c.close()

    return f"tcp://127.0.0.1:{server.getsockname()[1]}", stop


@pytest.mark.parametrize(
    ("answer", "expected"),
    [
        (None, "cannot reach"),
        (b"HTTP/1.1 400 Bad Request\r\n\r\n" * 8, "does not answer as"),
        (random.Random(17).randbytes(4096), "does not answer as"),
    ],
    ids=["silent", "not-dask", "random-bytes"],
)
def test_a_scheduler_that_does_not_speak_dask_is_refused_in_time(
    tmp_path: Path, answer: bytes | None, expected: str
) -> None:
    # the silent peer is refused when the wait runs out, so it waits the whole of it (1 s
    # rather than 3: the same deadline expiring); the others answer at once, and keep 3 s
    # for their handshake on a loaded machine
    wait = "1" if answer is None else "3"
    address, stop = _peer(answer)
    try:
        started = time.monotonic()
        proc = zpm("campaign", ISS12, "--factor", "attitude", "--samples", "10", "--executor",
                   "dask", "--scheduler", address, "--connect-timeout", wait, "--out",
                   tmp_path / "c", cwd=tmp_path, timeout=60)  # fmt: skip
        elapsed = time.monotonic() - started
    finally:
        stop()
    assert f"scheduler: {expected}" in assert_one_line_error(proc, 2).replace(address + " ", "")
    assert elapsed < 30
    assert not (tmp_path / "c").exists()


def test_a_peer_sending_random_bytes_is_not_a_dask_scheduler() -> None:
    """Random bytes read as a frame length fail as MemoryError or ValueError ("Maximum
    allowed dimension exceeded"), or the peer closes: each is the same one-line answer."""
    from zpm.campaign.executors import _probe_scheduler
    from zpm.campaign.perturbations import CampaignError

    for seed in range(8):
        address, stop = _peer(random.Random(seed).randbytes(4096))
        try:
            with pytest.raises(CampaignError) as err:
                _probe_scheduler(address, 5.0)
        finally:
            stop()
        msg = str(err.value)
        assert msg.startswith(f"scheduler: {address} does not answer as a Dask scheduler ("), msg
        assert msg.endswith("); check the address and port") and "\n" not in msg
    for typo in ("tcp://host", "foo://host:1", "tcp://host:x"):
        with pytest.raises(CampaignError, match=r"^scheduler: '.*' is not a scheduler address"):
            _probe_scheduler(typo, 1.0)


def test_a_lost_scheduler_is_one_line_and_exit_1(tmp_path: Path) -> None:
    if not DASK.exists():
        pytest.skip(f"no dask command next to {sys.executable}")
    port = free_port()
    address = f"tcp://127.0.0.1:{port}"
    sched = start_dask(["scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
                   tmp_path / "scheduler.log")  # fmt: skip
    worker = start_dask(["worker", address, "--nworkers", "1", "--nthreads", "1", "--no-dashboard"],
                    tmp_path / "worker.log")  # fmt: skip
    out = tmp_path / "c"
    try:
        proc = start("campaign", ISS12, "--factor", "attitude", "--samples", "5000",
                     "--chunk-size", "50", "--executor", "dask", "--scheduler", address,
                     "--connect-timeout", "20", "--out", out, cwd=tmp_path)  # fmt: skip
        wait_for(lambda: len(chunks(out / "store")) >= 1, proc, timeout=45)
        os.killpg(sched.pid, signal.SIGKILL)
        _, err = proc.communicate(timeout=50)
    finally:
        stop_group(worker)
        stop_group(sched)
    result = subprocess.CompletedProcess(proc.args, proc.returncode, "", err)
    assert_clean_stderr(err)
    assert "executor: lost the connection to" in assert_one_line_error(result, 1)
    assert chunks(out / "store")  # the finished chunks stay for --resume


def test_a_full_disk_while_writing_nominal_json_leaves_no_figures(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    import errno

    from zpm import cli
    from zpm.report import results

    real = results.atomic_write_json

    def full_disk(path: Any, data: Any) -> Path:
        if Path(path).name == "nominal.json":
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))
        return real(path, data)

    out = tmp_path / "n"
    monkeypatch.setattr(results, "atomic_write_json", full_disk)
    assert cli.run(["solve", ISS12, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert_clean_stderr(err)
    assert "No space left on device" in err
    assert not out.exists() or not list(out.iterdir())  # no figures without nominal.json
    monkeypatch.undo()
    assert cli.run(["solve", ISS12, "--out", str(out)]) == 0  # the rerun is not refused
    assert_clean_stderr(capsys.readouterr().err)
    assert sorted(p.name for p in out.iterdir()) == [
        "commands.csv", "commands.json", "euler.png", "momentum.png", "nominal.json", "rates.png",
    ]  # fmt: skip


# ---------------------------------------------------------------------------
# clean stderr


def test_library_warnings_become_one_zpm_line(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    import logging
    import warnings

    from zpm import cli
    from zpm.nominal import ConvergenceError

    def noisy(*args: object, **kwargs: object) -> Any:
        warnings.warn("overflow encountered in dot\nsecond line", RuntimeWarning, stacklevel=1)
        warnings.warn("this API will change", DeprecationWarning, stacklevel=1)
        warnings.warn("this API will change", FutureWarning, stacklevel=1)
        casadi = 'CasADi - 2026-12-15 07:14:45 WARNING("s:nlp_grad_f failed: NaN detected.")'
        for _ in range(2):  # as CasADi writes them: to sys.stderr, repeated
            sys.stderr.write(casadi + " [.../casadi/core/oracle_function.cpp:411]\n")
        logging.getLogger("matplotlib.font_manager").warning("findfont: Font family 'X' not found.")
        raise ConvergenceError("Maximum_Iterations_Exceeded", 3)

    monkeypatch.setattr("zpm.nominal.solve", noisy)
    with warnings.catch_warnings():
        warnings.simplefilter("always")
        assert cli.run(["solve", ISS12, "--out", str(tmp_path / "n")]) == 1
    err = capsys.readouterr().err
    assert_clean_stderr(err)
    lines = err.strip().splitlines()
    assert all(line.startswith("zpm: ") for line in lines), err
    warned = [line for line in lines if line.startswith("zpm: warning: ")]
    assert warned == [
        "zpm: warning: overflow encountered in dot second line (RuntimeWarning)",
        "zpm: warning: s:nlp_grad_f failed: NaN detected. (CasADi)",
        "zpm: warning: findfont: Font family 'X' not found. (matplotlib.font_manager)",
    ]


@pytest.mark.parametrize(
    ("extra", "expected"),
    [(["campaign", ISS12, "--factor", "attitude", "--samples", "999999999"], "GB of results"),
     (["campaign", ISS12, "--factor", "attitude", "--samples", "1000000", "--guidance",
       "reopt"], "days on"),
     (["study", ISS12, "--samples", "100000000"],
      f"study's {7 * len(STUDY_MODES)} campaigns")],  # 7 factors, every mode a study flies
    ids=["size", "run-time", "study"],
)  # fmt: skip
def test_an_absurd_campaign_is_refused_unless_forced(
    tmp_path: Path, extra: list[str], expected: str
) -> None:
    from zpm.campaign.budget import check_budget

    proc = zpm_here(*extra, "--workers", "2", "--out", tmp_path / "c", cwd=tmp_path, timeout=60)
    assert expected in assert_one_line_error(proc, 2)
    assert not (tmp_path / "c").exists()
    check_budget(999_999_999, "reopt", 6, 2, 5000, force=True)  # --force accepts it


def test_a_store_keeps_and_restores_the_numbers_of_any_plain_updates(
    iss12: Any, nominal12_z: Any, tmp_path: Path
) -> None:
    """A guidance mode whose updates carry their own data: its numbers stored, compared and
    flown; the objects themselves are rebuilt (never read from the store)."""
    from zpm.campaign.perturbations import CampaignError
    from zpm.campaign.runner import build_context

    base = build_context(iss12, nominal12_z, "attitude", 0)
    w = np.linspace(1.0, 2.0, 7)
    first = (_SolvingUpdate(0.0, w, "a"), _SolvingUpdate(1000.0, 2 * w, "a"))
    ctx = dataclasses.replace(base, guidance="noc", update_interval_s=1000.0, updates=first)
    store = ChunkStore.open(tmp_path / "store", ctx, 10, resume=False)
    store.create()

    rebuilt = tuple(dataclasses.replace(u, weights=u.weights * (1 + 1e-12)) for u in first)
    again = ChunkStore.open(tmp_path / "store", dataclasses.replace(ctx, updates=rebuilt), 10,
                            resume=True)  # fmt: skip
    flown = again.context(ctx).updates
    assert [type(u) for u in flown] == [_SolvingUpdate, _SolvingUpdate]
    for got, want, new in zip(flown, first, rebuilt, strict=True):
        assert got.time_s == want.time_s and np.array_equal(got.weights, want.weights)
        assert got is not new and np.array_equal(new.weights, want.weights * (1 + 1e-12))

    other = (first[0], dataclasses.replace(first[1], weights=3 * w))
    with pytest.raises(CampaignError, match=r"^resume: update1\.weights differs"):
        ChunkStore.open(tmp_path / "store", dataclasses.replace(ctx, updates=other), 10,
                        resume=True)  # fmt: skip


def test_the_output_lock_is_reentrant_per_thread_only(tmp_path: Path) -> None:
    import threading

    from zpm.locking import LOCK_NAME, OutputLockedError, output_lock

    errors: list[BaseException] = []

    def other_thread() -> None:
        try:
            with output_lock(tmp_path):
                pass
        except OutputLockedError as err:
            errors.append(err)

    with output_lock(tmp_path), output_lock(tmp_path):  # re-entrant in this thread
        t = threading.Thread(target=other_thread)
        t.start()
        t.join()
        assert (tmp_path / LOCK_NAME).exists()
    assert len(errors) == 1 and "being written by another zpm run" in str(errors[0])
    assert not (tmp_path / LOCK_NAME).exists()  # removed by its holder
    with output_lock(tmp_path):  # and free again
        pass
