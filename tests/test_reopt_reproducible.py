"""A re-optimisation campaign's rows are a function of the campaign and the sample index alone.

Issue 17: the same 4-sample 12A.1 study, uninterrupted and killed-and-resumed, gave for
``window-reopt`` sample 3 five fallbacks against six and a final attitude error of
0.0012° against 0.0152°.  The cause: SciPy's barycentric weights multiply in a random
order drawn from NumPy's global random state, which every process seeds afresh; every
interpolation (commands, expected flight, linearisation grids, warm starts) then
differed in its last bits from process to process, and the 12-iteration cap of the
re-optimisation turned last bits into different iteration counts (that sample's second
update took 5, 10 or 11 iterations in three processes) and so into different flights.
:func:`zpm.lgl.barycentric` seeds the order.

Every comparison here is exact (``np.array_equal``, NaN positions included).
"""

from __future__ import annotations

import csv
import json
import os
import re
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
from helpers import ISS12, assert_clean_stderr, zpm

from zpm import lgl
from zpm.campaign.evaluate import COLUMNS

#: 12A.1 window campaign, re-optimised at 0 and 3000 s: sample 0 and 1 saturate after
#: fallbacks, sample 2 flies two converged re-optimisations (measured)
SAMPLES = 3
INTERVAL_S = 3000.0


def _run_python(code: str, timeout: float = 300) -> subprocess.CompletedProcess[str]:
    """``code`` in a fresh interpreter (its own global random state), this tree first."""
    proc = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)],
        capture_output=True,
        text=True,
        timeout=timeout,
        env={**os.environ, "MPLBACKEND": "Agg"},
    )
    assert proc.returncode == 0, proc.stderr
    return proc


def assert_same_rows(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> None:
    for name in COLUMNS:
        assert np.array_equal(a[name], b[name], equal_nan=True), (name, a[name], b[name])


# ---------------------------------------------------------------------------
# the cause: interpolation weights, cheap


def test_interpolation_has_the_same_bits_in_any_process_and_random_state() -> None:
    nodes = np.sort(np.random.default_rng(1).uniform(-1.0, 1.0, 30))
    at = np.linspace(-0.97, 0.97, 11)
    first = lgl.interpolation_matrix(nodes, at)
    np.random.random(17)  # noqa: NPY002  (moves the global random state, as any draw would)
    assert np.array_equal(lgl.interpolation_matrix(nodes, at), first)
    grid = lgl.lgl(40)
    here = {
        "general": first.tolist(),
        "lgl": grid.interpolation_matrix(at).tolist(),
        "radau": lgl.radau(9).diff.tolist(),
    }
    out = _run_python("""
        import json, numpy as np
        from zpm import lgl
        np.random.random(5)
        nodes = np.sort(np.random.default_rng(1).uniform(-1.0, 1.0, 30))
        at = np.linspace(-0.97, 0.97, 11)
        print(json.dumps({
            "general": lgl.interpolation_matrix(nodes, at).tolist(),
            "lgl": lgl.lgl(40).interpolation_matrix(at).tolist(),
            "radau": lgl.radau(9).diff.tolist(),
        }))
    """)
    there = json.loads(out.stdout)
    for key, value in here.items():  # JSON floats round-trip float64 exactly (repr)
        assert np.array_equal(np.array(there[key]), np.array(value)), key


def test_a_permutation_still_makes_the_weights() -> None:
    """The seeded order is SciPy's stable product (Berrut–Trefethen), not a shortcut:
    the interpolant reproduces a polynomial of its degree to rounding."""
    nodes = lgl.lgl(30).tau
    at = np.linspace(-1.0, 1.0, 101)
    poly = np.polynomial.Polynomial(np.random.default_rng(2).standard_normal(31))
    got = lgl.interpolation_matrix(nodes, at) @ poly(nodes)
    assert np.max(np.abs(got - poly(at))) < 1e-11 * np.max(np.abs(poly(at)))


# ---------------------------------------------------------------------------
# re-optimisation campaigns


@pytest.fixture(scope="module")
def one_chunk(tmp_path_factory: pytest.TempPathFactory) -> dict[str, np.ndarray]:
    """Every sample in one chunk, in a fresh process of its own.

    Not in the test process: inside the full suite (two xdist workers, files in a
    changing order) the in-process rows differed from fresh processes in the last bits
    of ``peak_momentum`` in some orders, and never alone, with a fresh NLP cache, or with
    the cache off.  Which earlier test leaves the state behind is not found yet (the
    closing note of 2026-12-22); the claim tested here is between processes.
    """
    out = tmp_path_factory.mktemp("one-chunk") / "rows.npz"
    _run_python(f"""
        import numpy as np
        from zpm import scenario
        from zpm.campaign.evaluate import COLUMNS, evaluate
        from zpm.campaign.runner import build_context
        from zpm.nominal import solve
        from zpm.options import GuidanceOptions
        s = scenario.load("iss-12a1-yaw90")
        ctx = build_context(s, solve(s, "slack"), "window", 0,
                            guidance=GuidanceOptions("reopt", {INTERVAL_S!r}))
        rows = evaluate(ctx, range({SAMPLES}))
        np.savez({str(out)!r}, **{{c: rows[c] for c in COLUMNS}})
    """)
    with np.load(out, allow_pickle=False) as data:
        return {name: data[name] for name in COLUMNS}


def test_the_campaign_exercises_converged_and_fallback_updates(
    one_chunk: dict[str, np.ndarray],
) -> None:
    fallbacks = one_chunk["updates_fallback"]
    assert np.any(fallbacks == 0) and np.any(fallbacks > 0), fallbacks
    assert np.any(one_chunk["saturated"] == 0.0)


def test_reopt_rows_are_the_same_sample_by_sample_in_a_fresh_process(
    one_chunk: dict[str, np.ndarray], tmp_path: Path
) -> None:
    """Each sample alone, in reverse order, in another process that solves its own
    nominal and builds its own context: the same bits as the one chunk here."""
    out = tmp_path / "rows.npz"
    _run_python(f"""
        import numpy as np
        from zpm import scenario
        from zpm.campaign.evaluate import COLUMNS, evaluate
        from zpm.campaign.runner import build_context
        from zpm.nominal import solve
        from zpm.options import GuidanceOptions
        s = scenario.load("iss-12a1-yaw90")
        ctx = build_context(s, solve(s, "slack"), "window", 0,
                            guidance=GuidanceOptions("reopt", {INTERVAL_S!r}))
        rows = {{i: evaluate(ctx, range(i, i + 1)) for i in reversed(range({SAMPLES}))}}
        np.savez({str(out)!r}, **{{c: np.concatenate([rows[i][c] for i in range({SAMPLES})])
                                  for c in COLUMNS}})
    """)
    with np.load(out, allow_pickle=False) as data:
        alone = {name: data[name] for name in COLUMNS}
    assert_same_rows(alone, one_chunk)


def _csv_columns(path: Path) -> dict[str, np.ndarray]:
    """samples.csv as float64 columns (its fields are repr's, which round-trip exactly)."""
    with path.open(newline="") as f:
        rows = list(csv.reader(f))
    assert tuple(rows[0]) == COLUMNS
    return {name: np.array([float(r[k]) for r in rows[1:]]) for k, name in enumerate(COLUMNS)}


def test_killed_and_resumed_reopt_campaign_equals_an_uninterrupted_one(
    one_chunk: dict[str, np.ndarray], tmp_path: Path
) -> None:
    """Killed after its first chunk, resumed in a new process: the rows of the one chunk
    flown uninterrupted in this process."""
    args = ("campaign", ISS12, "--factor", "window", "--guidance", "reopt",
            "--samples", str(SAMPLES), "--update-interval", str(INTERVAL_S),
            "--chunk-size", "1", "--workers", "1")  # fmt: skip
    out = tmp_path / "killed"
    proc = subprocess.Popen(
        [sys.executable, "-m", "zpm.cli", *args, "--out", str(out)],
        cwd=tmp_path,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "MPLBACKEND": "Agg"},
    )
    deadline = time.monotonic() + 240
    while not list((out / "store").glob("chunk-*.npz")):
        if proc.poll() is not None:
            pytest.fail(f"finished (exit {proc.returncode}) before the kill: {proc.stderr}")
        assert time.monotonic() < deadline, "no chunk in time"
        time.sleep(0.05)
    proc.kill()  # SIGKILL: no clean-up of any kind
    _, err = proc.communicate(timeout=30)
    assert_clean_stderr(err)
    assert len(list((out / "store").glob("chunk-*.npz"))) < SAMPLES

    resumed = zpm(*args, "--resume", "--out", out, cwd=tmp_path)
    assert resumed.returncode == 0, resumed.stderr
    counts = re.search(r"(\d+) computed, (\d+) reused", resumed.stderr)
    assert counts is not None, resumed.stderr
    assert int(counts[1]) >= 1 and int(counts[2]) >= 1  # both kinds of chunk in the result
    assert_same_rows(_csv_columns(out / "samples.csv"), one_chunk)
