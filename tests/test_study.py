"""The corrected robustness study end to end: plan, outputs, numbers that must relate.

This is the one file that runs the study as a user does: ``zpm study`` with every
default mode, in a subprocess (the README's command, with the sample counts the docs
test would substitute).  Every other test of a study's outputs reads the session's
small study (``study12`` of tests/conftest.py) instead of running its own.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
from helpers import ISS12, STUDY12_MODES, STUDY12_SAMPLES, assert_only_error, zpm, zpm_here

from zpm import scenario
from zpm.modes import RECOMMENDED
from zpm.nominal import Solution
from zpm.options import ExecutorOptions, StudySettings
from zpm.study import StudyResult, run_study, study_plan, summary_table

#: The README's ``zpm study iss-12a1-yaw90`` with a few samples (tests/test_docs.py
#: counts it as run here): 2 per campaign, 1 for the re-optimisation (~2 s a sample).
#: Two, not one, so that re-optimisation flies fewer samples than the other modes and is
#: left out of the recommendation as at full size; more add nothing the checks read
#: (counts, the plan, the recommendation's consistency with the numbers), and a batched
#: campaign's cost is its steps, not its samples: 4 per campaign cost 4.5 s more CPU.
README_STUDY = ("--samples", "2", "--window-samples", "2", "--reopt-samples", "1")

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


def test_small_study_writes_every_number(iss12: scenario.Scenario, study12: StudyResult) -> None:
    res, out = study12, study12.out_dir
    data = json.loads((out / "study.json").read_text())
    assert set(data["campaigns"]) == {c.key for c in study_plan(iss12, STUDY12_MODES)}
    for key, summary in data["campaigns"].items():
        assert (out / key / "campaign.json").exists() and (out / key / "samples.csv").exists()
        assert summary["samples"] == STUDY12_SAMPLES
        assert 0 <= summary["failures"] <= STUDY12_SAMPLES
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
    iss12: scenario.Scenario, nominal12_s: Solution, study12: StudyResult, tmp_path: Path
) -> None:
    out = tmp_path / "study"
    shutil.copytree(study12.out_dir, out)  # the session's study stays as it is
    settings = StudySettings(STUDY12_SAMPLES, modes=STUDY12_MODES)

    def study(resume: bool = False) -> StudyResult:
        return run_study(iss12, out, settings, executor=QUIET, nominal=nominal12_s, resume=resume)

    with pytest.raises(Exception, match="resume"):
        study()
    again = study(resume=True)
    assert set(again.campaigns) == set(study12.campaigns)
    assert all(c["chunks_computed"] == 0 for c in again.campaigns.values())


def test_the_study_command_flies_every_mode_and_names_the_recommended_one(
    iss12: scenario.Scenario, tmp_path: Path
) -> None:
    out = tmp_path / "study"
    proc = zpm("study", ISS12, *README_STUDY, "--out", out, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    plan = study_plan(iss12)
    study = json.loads((out / "study.json").read_text())
    assert len(study["campaigns"]) == len(plan) == 56
    assert f"zpm: [1/56] {plan[0].key}" in proc.stderr and plan[0].key == "attitude-open"
    assert f"zpm: [56/56] {plan[-1].key}" in proc.stderr
    assert proc.stdout.strip().splitlines()[-1] == f"Report: {out / 'report.html'}"
    modes = {s["guidance"] for s in study["campaigns"].values()}
    assert modes == {"open", "noc", "mpc", "bounded", "reopt", "scp", "noc-thesis", "mpc-thesis"}
    assert all(s["samples"] == 1 for s in study["campaigns"].values() if s["guidance"] == "reopt")
    assert all(s["samples"] == 2 for s in study["campaigns"].values() if s["guidance"] != "reopt")
    rec = study["recommended_mode"]
    assert rec["mode"] not in ("open", "reopt")  # reopt flew fewer samples: not comparable
    by_key = study["campaigns"]
    worse = [
        k.rsplit("-", 1)[0] for k, s in by_key.items() if s["guidance"] == rec["mode"]
        and s["failures"] > by_key[k.replace(rec["mode"], "open")]["failures"]
    ]  # fmt: skip
    assert rec["never_worse_than_open_loop"] == (not worse)
    assert rec["declared"] == RECOMMENDED and rec["agrees"] == (rec["mode"] == RECOMMENDED)
    html = (out / "report.html").read_text()
    assert html.startswith("<!DOCTYPE html>")
    assert "Recommended guidance mode" in html and "Re-optimisation campaigns fly 1" in html
    assert "zpm.modes.RECOMMENDED</code>); this study " in html
    assert "--modes open,noc,mpc,bounded,reopt,scp,noc-thesis,mpc-thesis --reopt-samples 1" in html
    # a second run into the same directory is refused (a rule of the library: in-process)
    again = zpm_here("study", ISS12, "--samples", "4", "--out", out, cwd=tmp_path)
    assert "--resume" in assert_only_error(again, 2)
