"""The default study: its campaigns, their counts, the run-time estimate, and what
``zpm study`` prints before it starts (issue 17, item 6).

Nothing here flies a sample: the CLI tests replace the nominal solve and the study
itself with stand-ins that record what they were asked to run.
"""

from __future__ import annotations

import inspect
from pathlib import Path
from typing import Any

import pytest

from zpm import cli, scenario
from zpm.campaign import budget
from zpm.campaign.perturbations import CampaignError
from zpm.cli.study import duration, study_cmd
from zpm.options import ExecutorOptions, GuidanceOptions, StudySettings
from zpm.report import study_html
from zpm.study import (
    DEFAULT_REOPT_SAMPLES,
    GUIDANCE_MODES,
    REFERENCE_SAMPLES,
    planned_campaigns,
    run_study,
)

ISS12, ISS13 = "iss-12a1-yaw90", "iss-13a1-recovery"
#: The targets of issue 17 for the default study on a 2-core machine (s)
LIMIT_S = {ISS12: 600.0, ISS13: 1200.0}
#: Quiet-machine wall times of `zpm study --samples 250 --reopt-samples 25`, every mode
#: (docs/corrections.md, "Measured: the studies")
MEASURED_S = {ISS12: 263.0, ISS13: 607.0}
#: The modes those studies flew (before scp joined the study)
MEASURED_MODES = ("open", "noc", "mpc", "bounded", "reopt", "noc-thesis", "mpc-thesis")
#: Campaigns per mode: attitude, rate, momentum, window, inertia ±5 % and ±10 %, bias
FACTORS = 7


def default_estimate(
    name: str, reopt: int | None = DEFAULT_REOPT_SAMPLES, modes: tuple[str, ...] = GUIDANCE_MODES
) -> Any:
    s = scenario.load(name)
    plan = planned_campaigns(s, modes, REFERENCE_SAMPLES, None, reopt)
    return budget.estimate_study(
        s, [(spec.key, spec.guidance, n) for spec, n in plan], 1000.0, "local", 2
    )


# ---------------------------------------------------------------------------
# the defaults, defined once


def test_the_library_and_the_command_line_share_the_default_counts() -> None:
    defaults = StudySettings()  # zpm.run_study's settings unless told otherwise
    assert inspect.signature(run_study).parameters["settings"].default is None
    assert defaults.samples == REFERENCE_SAMPLES == 250
    assert defaults.reopt_samples == DEFAULT_REOPT_SAMPLES == 25
    assert defaults.modes == tuple(GUIDANCE_MODES)
    options = {p.name: p for p in study_cmd.params}
    assert options["samples"].default == REFERENCE_SAMPLES
    assert options["reopt_samples"].default == DEFAULT_REOPT_SAMPLES
    assert options["full"].is_flag


def test_planned_campaigns_give_reoptimisation_its_reduced_count() -> None:
    s = scenario.load(ISS12)
    plan = planned_campaigns(s)
    assert len(plan) == FACTORS * len(GUIDANCE_MODES)
    counts = {spec.key: n for spec, n in plan}
    assert all(n == 25 for k, n in counts.items() if k.endswith("-reopt"))
    assert all(n == 250 for k, n in counts.items() if not k.endswith("-reopt"))
    full = {spec.key: n for spec, n in planned_campaigns(s, reopt_samples=None)}
    assert set(full.values()) == {250}
    wide = {spec.key: n for spec, n in planned_campaigns(s, ("open", "reopt"), 40, 80, 60)}
    assert wide == {
        **{f"{f}-open": 40 for f in ("attitude", "rate", "momentum", "inertia05", "inertia10")},
        **{f"{f}-reopt": 40 for f in ("attitude", "rate", "momentum", "inertia05", "inertia10")},
        "bias-open": 40, "bias-reopt": 40, "window-open": 80, "window-reopt": 60,
    }  # fmt: skip


# ---------------------------------------------------------------------------
# the estimate


@pytest.mark.parametrize("name", [ISS12, ISS13])
def test_the_default_study_is_estimated_within_its_limit(name: str) -> None:
    est = default_estimate(name)
    assert est.workers == 2 and len(est.campaigns) == FACTORS * len(GUIDANCE_MODES)
    assert est.seconds <= LIMIT_S[name]
    # the full study is the heavy one, one flag away
    assert default_estimate(name, None).seconds > 2 * LIMIT_S[name]


@pytest.mark.parametrize("name", [ISS12, ISS13])
def test_the_model_reproduces_the_measured_studies(name: str) -> None:
    """Calibrated on them (budget's docstring): within a factor 1.2 of the measurement."""
    est = default_estimate(name, 25, MEASURED_MODES)
    assert MEASURED_S[name] / 1.2 <= est.seconds <= MEASURED_S[name] * 1.2


def test_the_estimate_adds_up_and_prices_more_work_higher() -> None:
    est = default_estimate(ISS12)
    modes = est.by_mode()
    assert sum(sec for _, sec in modes.values()) + est.nominal_s == pytest.approx(est.seconds)
    s = scenario.load(ISS12)
    one = budget.estimate_study(s, [("a", "reopt", 25)], 1000.0, "local", 1).seconds
    two = budget.estimate_study(s, [("a", "reopt", 25)], 1000.0, "local", 2).seconds
    assert two < 0.7 * one  # re-optimisation's small chunks spread over the workers
    fewer = budget.estimate_study(s, [("a", "bounded", 250)], None, "local", 2).seconds
    more = budget.estimate_study(s, [("a", "bounded", 250)], 500.0, "local", 2).seconds
    assert more > 1.5 * fewer  # 12 updates instead of 1
    longer = budget.estimate_study(scenario.load(ISS13), [("a", "open", 250)], None)
    assert longer.seconds > budget.estimate_study(s, [("a", "open", 250)], None).seconds


def test_the_study_budget_prices_reoptimisation_at_its_own_count() -> None:
    s = scenario.load(ISS12)
    full = StudySettings(200_000, modes=("open", "reopt"), reopt_samples=None)
    run = (GuidanceOptions(update_interval=1000.0), ExecutorOptions(workers=2))
    with pytest.raises(CampaignError, match=r"the study's 14 campaigns .* days on 2 worker"):
        budget.check_study_budget(s, full, *run)
    capped = StudySettings(200_000, modes=("open", "reopt"), reopt_samples=25)
    est = budget.check_study_budget(s, capped, *run)
    assert {c.samples for c in est.campaigns} == {200_000, 25}


def test_duration_is_readable() -> None:
    assert [duration(x) for x in (0.2, 42.4, 289.0, 5400.0, 9000.0)] == [
        "1 s", "42 s", "4.8 min", "1.5 h", "2.5 h",
    ]  # fmt: skip


# ---------------------------------------------------------------------------
# zpm study: the plan on stderr before anything runs


@pytest.fixture
def stand_ins(monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> list[Any]:
    """Replace the nominal solve and the study: record their calls and what stderr held."""
    calls: list[Any] = []

    def solve(s: Any, formulation: str, order: Any) -> str:
        calls.append(("solve", capsys.readouterr().err))
        return "nominal"

    def run_study_report(
        s: Any, sol: Any, out_dir: Path, settings: StudySettings, *args: Any, **kwargs: Any
    ) -> tuple[Path, str]:
        calls.append(("study", settings.to_json()))
        return out_dir / "report.html", "headline"

    monkeypatch.setattr("zpm.cli.study.solve", solve)
    monkeypatch.setattr("zpm.workflow.run_study_report", run_study_report)
    monkeypatch.setenv("COLUMNS", "200")
    return calls


def test_study_prints_its_plan_and_estimate_before_it_starts(
    stand_ins: list[Any], tmp_path: Path
) -> None:
    assert cli.run(["study", ISS12, "--workers", "2", "--out", str(tmp_path / "s")]) == 0
    (first, printed), (second, kwargs) = stand_ins
    assert (first, second) == ("solve", "study")
    lines = printed.splitlines()
    est = default_estimate(ISS12)
    n = len(GUIDANCE_MODES)
    assert lines[0] == f"zpm: plan: {FACTORS * n} campaigns (7 factors x {n} modes) on 2 worker(s):"
    shown = {line.split()[1]: line for line in lines[1 : 1 + n]}
    assert list(shown) == list(GUIDANCE_MODES)
    for mode, (_, seconds) in est.by_mode().items():
        assert shown[mode].endswith(f"samples, ~{duration(seconds)}") or mode == "reopt"
    assert "7 x 250 samples" in shown["bounded"]
    reopt = duration(est.by_mode()["reopt"][1])
    tail = f"7 x 25 samples, ~{reopt} (the first 25 of each campaign; --full flies all)"
    assert shown["reopt"].endswith(tail)
    assert lines[1 + n].startswith(f"zpm: estimated run time: about {duration(est.seconds)} (")
    assert (kwargs["samples"], kwargs["reopt_samples"]) == (250, 25)


def test_full_flies_reoptimisation_at_the_full_count(stand_ins: list[Any], tmp_path: Path) -> None:
    assert cli.run(["study", ISS13, "--full", "--workers", "2", "--out", str(tmp_path)]) == 0
    (_, printed), (_, kwargs) = stand_ins
    assert kwargs["reopt_samples"] is None
    reopt = next(line for line in printed.splitlines() if line.startswith("zpm:   reopt"))
    assert "7 x 250 samples" in reopt and "first" not in reopt
    est = default_estimate(ISS13, None)
    assert f"about {duration(est.seconds)}" in printed


def test_reopt_samples_and_full_are_one_choice(
    stand_ins: list[Any], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert cli.run(["study", ISS12, "--reopt-samples", "5", "--out", str(tmp_path / "a")]) == 0
    assert stand_ins[-1][1]["reopt_samples"] == 5
    argv = ["study", ISS12, "--full", "--reopt-samples", "25", "--out", str(tmp_path / "b")]
    assert cli.run(argv) == 2
    err = capsys.readouterr().err
    assert "--full" in err and "--reopt-samples" in err and "plan:" not in err
    assert not (tmp_path / "b").exists()


def test_help_states_the_defaults_and_the_estimated_times(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    """The help's numbers are the model's (rounded to the minute)."""
    monkeypatch.setenv("COLUMNS", "80")
    assert cli.run(["study", "--help"]) == 0
    text = " ".join(capsys.readouterr().out.split())
    assert "--full" in text and "--reopt-samples N" in text and "[default: 25; x>=1]" in text
    m = {n: round(default_estimate(n).seconds / 60) for n in (ISS12, ISS13)}
    f = {n: round(default_estimate(n, None).seconds / 60) for n in (ISS12, ISS13)}
    assert f"(about {m[ISS12]} min for iss-12a1-yaw90, {m[ISS13]} for iss-13a1-recovery)" in text
    assert f"(about {f[ISS12]} and {f[ISS13]} min)" in text


def test_the_report_reproduces_a_full_study() -> None:
    study = {
        "scenario": ISS12,
        "settings": {"samples": 250, "seed": 0, "modes": list(GUIDANCE_MODES)},
    }
    words = study_html.reproduce_command(study).split()
    assert "--full" in words and "--reopt-samples" not in words
    study["settings"]["reopt_samples"] = 25
    assert " --reopt-samples 25 " in study_html.reproduce_command(study)


def test_the_documented_estimates_are_the_models() -> None:
    """docs/campaigns.md, README.md and budget's docstring quote the model: kept in step."""
    root = Path(__file__).resolve().parents[1]
    docs = " ".join((root / "docs" / "campaigns.md").read_text().split())
    readme = " ".join((root / "README.md").read_text().split())
    doc = " ".join((budget.__doc__ or "").split())
    calibrated = {n: round(default_estimate(n, 25, MEASURED_MODES).seconds) for n in (ISS12, ISS13)}
    assert f"the model says {calibrated[ISS12]} s and {calibrated[ISS13]} s" in docs
    assert f"it gives {calibrated[ISS12]} s and {calibrated[ISS13]} s" in doc
    m12, m13 = (default_estimate(n).seconds / 60 for n in (ISS12, ISS13))
    f12, f13 = (round(default_estimate(n, None).seconds / 60) for n in (ISS12, ISS13))
    assert f"about {m12:.1f} min on 12A.1 and {m13:.0f} min on 13A.1 on 2 cores" in docs
    assert f"about {f12} min on 12A.1 and {f13} min on 13A.1" in docs
    assert f"about {round(m12)} min for 12A.1 and {round(m13)} for 13A.1 on 2 cores" in readme
    assert f"(about {f12} and {f13} min)" in readme
    s12, s13 = (
        budget.workload(scenario.load(n), "reopt", 1000.0).sample_s() for n in (ISS12, ISS13)
    )
    assert f"about {s12:.2f} s per sample on 12A.1 and {s13:.1f} s on 13A.1" in docs
