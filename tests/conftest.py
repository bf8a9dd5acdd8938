"""Shared fixtures: the built-in scenarios and their nominal solutions (solved once per
session), and one small 12A.1 study that every test of a study's outputs reads."""

from __future__ import annotations

import fcntl
import json
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np
import pytest
from helpers import STUDY12_MODES, STUDY12_SAMPLES

from zpm import scenario
from zpm.nominal import Solution, solve
from zpm.nominal.flight import fly
from zpm.options import ExecutorOptions, StudySettings
from zpm.plant.single import SimulationResult
from zpm.study import StudyResult, run_study


def _test_cache_root() -> str:
    """The NLP cache of the suite (zpm.nominal.cache): never the user's.

    One directory in the temporary directory, shared by the suite's processes
    (xdist workers, CLI subprocesses inherit the environment) and kept between
    runs, so only the first run builds; a fresh one if another user owns it.
    ``ZPM_TEST_CACHE_DIR`` overrides it (``off`` to run the suite without the cache).
    """
    chosen = os.environ.get("ZPM_TEST_CACHE_DIR")
    if chosen:
        return chosen
    uid = os.getuid() if hasattr(os, "getuid") else 0
    root = Path(tempfile.gettempdir()) / f"zpm-test-cache-{uid}"
    root.mkdir(mode=0o700, exist_ok=True)
    if hasattr(os, "getuid") and root.stat().st_uid != uid:
        return tempfile.mkdtemp(prefix="zpm-test-cache-")
    return str(root)


os.environ["ZPM_CACHE_DIR"] = _test_cache_root()


#: The test files that cost most, dearest first: the seconds each spent in the
#: ``--durations=60`` list of one ``make test`` run (2026-12-22, two workers on a loaded
#: 2-core machine): test_study 352 (one test: the full study), test_reliability 520,
#: test_study_report 151, test_study_reproduce 150, test_demo 123, test_campaign_guidance
#: 114, test_campaign_oracle 85, test_reopt_reproducible 79, test_batch 72, test_simulate
#: 65, test_reopt 51, test_oracle 49, test_store_trust 48; every other file under 45.
#: The full study goes first: it is the longest single test, and last it was the tail.
DEAREST_FIRST = (
    "test_study.py",
    "test_reliability.py",
    "test_study_report.py",
    "test_study_reproduce.py",
    "test_demo.py",
    "test_campaign_guidance.py",
    "test_campaign_oracle.py",
    "test_study_noise.py",  # 24 s: last in name order, it left one worker idle 14 s at the end
    "test_reopt_reproducible.py",
    "test_batch.py",
    "test_simulate.py",
    "test_reopt.py",
    "test_oracle.py",
    "test_store_trust.py",
)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Run the dearest files first (:data:`DEAREST_FIRST`), the others after them in their
    collection order: with ``--dist loadfile --no-loadscope-reorder`` (make test) each
    xdist worker then takes the next file when it is free, and the last files to start
    are short ones, so neither worker waits long for the other at the end.  (xdist's own
    reorder, by the number of tests in a file, put the full study near the end.)"""
    rank = {name: k for k, name in enumerate(DEAREST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: files stay whole


@pytest.fixture(scope="session")
def iss12() -> scenario.Scenario:
    return scenario.load("iss-12a1-yaw90")


@pytest.fixture(scope="session")
def iss13() -> scenario.Scenario:
    return scenario.load("iss-13a1-recovery")


@pytest.fixture(scope="session")
def nominal12_z(iss12: scenario.Scenario) -> Solution:
    return solve(iss12, "inequality")


@pytest.fixture(scope="session")
def nominal12_s(iss12: scenario.Scenario) -> Solution:
    return solve(iss12, "slack")


@pytest.fixture(scope="session")
def nominal13_z(iss13: scenario.Scenario) -> Solution:
    return solve(iss13, "inequality")


@pytest.fixture(scope="session")
def nominal13_s(iss13: scenario.Scenario) -> Solution:
    return solve(iss13, "slack")


@pytest.fixture(scope="session")
def flight12_z(iss12: scenario.Scenario, nominal12_z: Solution) -> SimulationResult:
    """``fly(iss12, nominal12_z)``: the open-loop flight of the nominal from the scenario's
    own start, which several files check (read it, never change its arrays)."""
    return fly(iss12, nominal12_z)


@pytest.fixture(scope="session")
def flight12_s(iss12: scenario.Scenario, nominal12_s: Solution) -> SimulationResult:
    """``fly(iss12, nominal12_s)``, as :func:`flight12_z` (read only)."""
    return fly(iss12, nominal12_s)


def _run_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The temporary directory of this whole pytest run: under pytest-xdist the parent of
    every worker's own, so that the workers share what is stored there."""
    base = tmp_path_factory.getbasetemp()
    return base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base


_SEP = "::"  # campaign key and column name in the stored columns' member names


@pytest.fixture(scope="session")
def study12(
    iss12: scenario.Scenario,
    request: pytest.FixtureRequest,
    tmp_path_factory: pytest.TempPathFactory,
) -> StudyResult:
    """``run_study(iss12, StudySettings(STUDY12_SAMPLES, modes=STUDY12_MODES))`` with the session's
    slack nominal: run once per pytest run, whichever worker asks first.

    The worker that ran it gets :func:`run_study`'s own result; the others read the
    directory it wrote (``study.json``) and the columns it held in memory (stored
    exactly, ``.npz``), never the ``samples.csv`` files the tests read back.  Tests must
    not write into ``out_dir``; a test that resumes or replaces the study works on a copy.
    """
    root = _run_root(tmp_path_factory)
    out, columns, done = root / "study12", root / "study12-columns.npz", root / "study12.done"
    with (root / "study12.lock").open("w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # released when the file closes, however this ends
        if not done.exists():
            shutil.rmtree(out, ignore_errors=True)  # what a worker that failed left
            nominal: Solution = request.getfixturevalue("nominal12_s")
            result = run_study(
                iss12, out, StudySettings(STUDY12_SAMPLES, modes=STUDY12_MODES),
                executor=ExecutorOptions(progress=False),
                nominal=nominal,
            )  # fmt: skip
            np.savez(
                columns,
                **{
                    f"{k}{_SEP}{c}": v
                    for k, cols in result.columns.items()
                    for c, v in cols.items()
                },
            )
            done.write_text("")
            return result
    data = json.loads((out / "study.json").read_text())
    stored: dict[str, dict[str, np.ndarray]] = {}
    with np.load(columns, allow_pickle=False) as arrays:
        for name in arrays.files:
            key, column = name.split(_SEP)
            stored.setdefault(key, {})[column] = arrays[name]
    return StudyResult(
        scenario=data["scenario"],
        out_dir=out,
        nominal=data["nominal"],
        campaigns=data["campaigns"],
        settings=data["settings"],
        software=data["software"],
        wall_time_s=data["wall_time_s"],
        columns=stored,
    )
