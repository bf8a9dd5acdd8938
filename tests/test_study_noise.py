"""``zpm study --noise``: failures with and without sensor noise side by side (method §12.4)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

from zpm import scenario
from zpm.nominal.solution import Solution
from zpm.options import ExecutorOptions, GuidanceOptions, StudySettings
from zpm.report.study_html import render_study_report
from zpm.report.study_text import what_this_shows
from zpm.study import NOISE_FREE_DIR, run_study

NOISE = {"attitude_deg": 0.01, "rate_mdeg_s": 0.05, "gyro_bias_mdeg_s": 0.01, "momentum": 10.0}


def test_a_noisy_study_sets_each_guided_campaign_beside_its_noise_free_twin(
    iss12: scenario.Scenario, nominal12_s: Solution, tmp_path: Path
) -> None:
    settings = StudySettings(2, modes=("open", "bounded"))
    run = ExecutorOptions(workers=1, progress=False)
    out = tmp_path / "study"
    result = run_study(
        iss12, out, settings, GuidanceOptions(noise=NOISE), run, nominal=nominal12_s
    )  # fmt: skip
    study = json.loads((out / "study.json").read_text())
    assert study["settings"]["noise"] == {**NOISE, "rate_hz": 1.0}
    guided = {k: s for k, s in study["campaigns"].items() if s["guidance"] == "bounded"}
    assert len(guided) == 7
    for key, s in guided.items():
        free = s["noise_free"]
        assert free["samples"] == s["samples"] == 2
        assert free["directory"] == f"{NOISE_FREE_DIR}/{key}"
        assert (out / free["directory"] / "campaign.json").is_file()
        stored = json.loads((out / free["directory"] / "store" / "manifest.json").read_text())
        assert stored["sensors"] is None  # its own identity: flown on perfect sensors
        assert "estimate_bias_std_median" in s  # the Bayesian estimate's σ, noisy side only
        assert "estimate_bias_std_median" not in json.loads(
            (out / free["directory"] / "campaign.json").read_text()
        )
    # open loop measures nothing: no twin
    assert all(
        "noise_free" not in s for s in study["campaigns"].values() if s["guidance"] == "open"
    )
    rows = [r for r in study["summary"] if r["guidance"] == "bounded"]
    assert all("failures_noise_free" in r for r in rows)
    html = render_study_report(study, result.columns, pngs={})
    table = html[html.index('id="noise"') : html.index("<h3>Every campaign</h3>")]
    assert "failures, no noise" in table and table.count("<tr data-campaign=") == 7
    shows = what_this_shows(study, result.columns)
    assert any(s.startswith("With sensor noise bound-aware failed") for s in shows), shows
    # a second noisy study into a fresh directory reuses nothing; the same directory with
    # resume reuses the twins' stored chunks
    again = run_study(
        iss12, out, settings, GuidanceOptions(noise=NOISE), run, resume=True, nominal=nominal12_s
    )  # fmt: skip
    for key in guided:
        assert again.campaigns[key]["noise_free"]["chunks_reused"] >= 1
    # a twin's store of another campaign (an older zpm's, say) is replaced, not resumed
    key = next(iter(guided))
    manifest = out / NOISE_FREE_DIR / key / "store" / "manifest.json"
    m = json.loads(manifest.read_text())
    m["zpm_version"] = "0.0.0"
    manifest.write_text(json.dumps(m))
    shutil.rmtree(out / key)  # the noisy campaign runs again too
    third = run_study(
        iss12, out, settings, GuidanceOptions(noise=NOISE), run, resume=True, nominal=nominal12_s
    )  # fmt: skip
    assert third.campaigns[key]["noise_free"]["chunks_reused"] == 0
    assert (
        third.campaigns[key]["noise_free"]["failures"]
        == result.campaigns[key]["noise_free"]["failures"]
    )


def test_a_noise_free_study_has_no_twins_table() -> None:
    from zpm.report.noise_html import noise_html

    study = {"campaigns": {"attitude-bounded": {"factor": "attitude", "guidance": "bounded"}}}
    assert noise_html(study) == ""
