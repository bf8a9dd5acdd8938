"""The demo as a library call (zpm.demo.run_demo): its plan, its refusal, a tiny run.

The full demo (``zpm demo``) runs once, in tests/test_cli.py; here a tiny
:class:`~zpm.demo.DemoSettings` runs every kind of step with a few samples.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from zpm import errors, scenario
from zpm.demo import DemoSettings, demo_plan, run_demo
from zpm.outputs import OutputError

ISS12 = "iss-12a1-yaw90"
TINY = DemoSettings(
    scenarios=(ISS12,),
    campaigns=(("attitude", 4, {"attitude_deg": 4.0}),),
    realtime=(("open", None), ("noc", None)),
    timing_cases=1,
    timing_repeats=1,
    study_samples=2,
    study_window_samples=2,
    study_modes=("open",),
)


def test_the_plan_names_every_output_directory(tmp_path: Path) -> None:
    scenarios = [scenario.load(n) for n in ("iss-12a1-yaw90", "iss-13a1-recovery")]
    plan = demo_plan(tmp_path, scenarios)
    assert [d.name for _, _, d in plan.nominals] == [
        "iss-12a1-yaw90-inequality",
        "iss-12a1-yaw90-slack",
        "iss-13a1-recovery-inequality",
        "iss-13a1-recovery-slack",
    ]
    flights = {f.out_dir.name: f for f in plan.flights}
    assert flights["iss-12a1-yaw90-inequality-flight-90s"].command_interval == 90.0
    assert flights["iss-12a1-yaw90-inequality-flight-realtime"].perturbation.attitude_deg == (
        2.23,
        -2.48,
        -2.98,
    )
    assert [d.name for *_, d in plan.campaigns] == [
        f"{ISS12}-campaign-{f}" for f in ("attitude", "rate", "momentum", "window")
    ]
    outputs = plan.outputs()
    assert tmp_path / "report.md" in outputs and tmp_path / "studies.html" in outputs
    assert tmp_path / f"{ISS12}-timing" / "timing.json" in outputs
    assert tmp_path / f"{ISS12}-realtime" / "realtime.json" in outputs
    assert tmp_path / "iss-13a1-recovery-study" / "study.json" in outputs
    assert all(p.is_relative_to(tmp_path) for p in outputs)


def test_run_demo_refuses_existing_results_before_any_work(tmp_path: Path) -> None:
    (tmp_path / "report.md").write_text("# an earlier report")
    lines: list[str] = []
    with pytest.raises(OutputError, match="report.md already exists") as err:
        run_demo(tmp_path, progress=lines.append, settings=TINY)
    assert err.value.reason == errors.EXISTS
    assert lines == []
    assert sorted(p.name for p in tmp_path.iterdir()) == ["report.md"]
    assert (tmp_path / "report.md").read_text() == "# an earlier report"


def test_a_tiny_demo_runs_every_step_and_reports_progress(tmp_path: Path) -> None:
    lines: list[str] = []
    result = run_demo(tmp_path / "demo", progress=lines.append, settings=TINY)
    out = tmp_path / "demo"
    assert result.report == out / "report.md" and result.report.is_file()
    assert result.studies == [(ISS12, out / f"{ISS12}-study" / "report.html")]
    assert result.studies_index == out / "studies.html"
    # one numbered line per step: 2 nominals, 4 flights, 1 campaign, 2 real-time flights,
    # the timing, 1 study, the report
    total = 2 + 4 + 1 + 2 + 1 + 1 + 1
    assert lines[0].startswith(f"[1/{total}] solving {ISS12}: formulation inequality")
    assert lines[-1] == f"[{total}/{total}] writing {out / 'report.md'}"
    numbered = {line.split("]")[0] for line in lines if line.startswith("[")}
    assert numbered == {f"[{k}/{total}" for k in range(1, total + 1)}
    assert all("\n" not in line for line in lines)
    campaign = json.loads((out / f"{ISS12}-campaign-attitude" / "campaign.json").read_text())
    assert campaign["samples"] == 4 and campaign["nominal"]["formulation"] == "inequality"
    realtime = json.loads((out / f"{ISS12}-realtime" / "realtime.json").read_text())
    assert set(realtime["flights"]) == {"open", "noc-initial"}
    assert "## Robustness campaigns" in result.report.read_text()
    with pytest.raises(OutputError):  # and a second run is refused
        run_demo(out, settings=TINY)
