"""The corrected robustness study: plan, outputs, numbers that must relate."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from zpm import scenario
from zpm.nominal import Solution
from zpm.options import ExecutorOptions, StudySettings
from zpm.study import run_study, study_plan, summary_table

QUIET = ExecutorOptions(progress=False)
TEN_OPEN = StudySettings(10, modes=("open",))


def test_plan_covers_factors_modes_and_model_errors(iss12: scenario.Scenario) -> None:
    keys = [c.key for c in study_plan(iss12)]
    modes = ("open", "noc", "mpc", "bounded", "reopt", "scp", "noc-thesis", "mpc-thesis")
    for factor in ("attitude", "rate", "momentum", "window", "inertia05", "inertia10", "bias"):
        for mode in modes:
            assert f"{factor}-{mode}" in keys
    assert len(keys) == len(set(keys)) == 56
    assert len(study_plan(iss12, ("open", "noc", "mpc"))) == 21


def test_small_study_writes_every_number(
    iss12: scenario.Scenario, nominal12_s: Solution, tmp_path: Path
) -> None:
    res = run_study(
        iss12, tmp_path, StudySettings(24, modes=("open", "noc")), executor=QUIET,
        nominal=nominal12_s,
    )  # fmt: skip
    data = json.loads((tmp_path / "study.json").read_text())
    assert set(data["campaigns"]) == {c.key for c in study_plan(iss12, ("open", "noc"))}
    for key, summary in data["campaigns"].items():
        assert (tmp_path / key / "campaign.json").exists() and (
            tmp_path / key / "samples.csv"
        ).exists()
        assert summary["samples"] == 24 and 0 <= summary["failures"] <= 24
    assert data["settings"]["seed"] == 0 and data["software"]["zpm"]
    rows = {r["campaign"]: r for r in summary_table(res.campaigns)}
    assert (
        "window_attitude_deg" in rows["window-noc"] and "tolerance_limit" in rows["attitude-open"]
    )
    # the same draws in every mode: identical perturbation columns
    a, b = res.columns["attitude-open"], res.columns["attitude-noc"]
    assert (a["attitude_deg"] == b["attitude_deg"]).all()
    # corrections do not fail more often than open loop on initial-state errors
    assert rows["attitude-noc"]["failures"] <= rows["attitude-open"]["failures"]
    assert data["nominal"]["formulation"] == "slack"


def test_study_resumes_without_recomputing(
    iss12: scenario.Scenario, nominal12_s: Solution, tmp_path: Path
) -> None:
    run_study(iss12, tmp_path, TEN_OPEN, executor=QUIET, nominal=nominal12_s)
    with pytest.raises(Exception, match="resume"):
        run_study(iss12, tmp_path, TEN_OPEN, executor=QUIET, nominal=nominal12_s)
    again = run_study(iss12, tmp_path, TEN_OPEN, executor=QUIET, nominal=nominal12_s, resume=True)
    assert all(c["chunks_computed"] == 0 for c in again.campaigns.values())
