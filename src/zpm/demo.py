"""The demo study: both ISS scenarios solved, flown, stressed and reported (``zpm demo``).

:func:`run_demo` solves both ISS scenarios (docs/method.md §9) with both
formulations, flies every nominal open loop, flies the 12A.1 nominal with 90-s
commands and with the real-time test-case perturbation, runs the docs/method.md §8
reference campaigns, flies the §9.1 real-time case with corrections, times them,
runs a reduced corrected study of both scenarios, and writes ``DIR/report.md``::

    from pathlib import Path
    from zpm.demo import run_demo

    result = run_demo(Path("zpm-out"), progress=print)   # about 100 s
    print(result.report)

Every step reports one line through ``progress``.  Nothing already written is
overwritten unless ``force`` (:func:`zpm.outputs.output_dir`).  :class:`DemoSettings`
sizes the campaigns, the timing and the studies (the defaults are the documented demo).
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from zpm import scenario
from zpm.modes import DEFAULT_UPDATE_INTERVAL_S
from zpm.nominal.model import FORMULATIONS
from zpm.options import GuidanceOptions, StudySettings
from zpm.workflow import (
    CampaignRequest,
    Log,
    fly_nominal,
    fly_with_guidance,
    run_one_campaign,
    run_study_report,
    run_timing,
    solve_nominal,
    timing_text,
)

if TYPE_CHECKING:
    from zpm.nominal import Solution
    from zpm.plant.perturbation import Perturbation
    from zpm.report import GuidedRow
    from zpm.scenario import Scenario

__all__ = ["DemoPlan", "DemoResult", "DemoSettings", "Flight", "demo_plan", "run_demo"]

REPORT_NAME = "report.md"
REALTIME_JSON = "realtime.json"
TIMING_JSON = "timing.json"
STUDIES_INDEX = "studies.html"
SCENARIOS = ("iss-12a1-yaw90", "iss-13a1-recovery")
#: The open-loop formulation (Z) and the formulation the corrections need (S).
OPEN_FORMULATION, GUIDED_FORMULATION = FORMULATIONS
# docs/method.md §3: the flown ISS 90° maneuver used 80 attitude-and-rate commands 90 s apart.
FLIGHT_COMMAND_INTERVAL = {"iss-12a1-yaw90": 90.0}
# docs/method.md §8 reference campaigns on 12A.1 (formulation Z nominal, open loop, seed 0):
# factor, samples, ranges (attitude ±4°, rate ±7 mdeg/s, momentum ±3000 ft·lbf·s per axis);
# the window couples attitude and rate over the scenario's [campaign] window ranges (more
# samples: it maps a plane).
CAMPAIGN_SCENARIO = "iss-12a1-yaw90"
CAMPAIGNS: tuple[tuple[str, int, dict[str, float]], ...] = (
    ("attitude", 250, {"attitude_deg": 4.0}),
    ("rate", 250, {"rate_mdeg_s": 7.0}),
    ("momentum", 250, {"momentum": 3000.0}),
    ("window", 500, {}),
)
# method.md §9.1 real-time case (12A.1, slack nominal): guidance modes and update intervals flown
REALTIME_SCENARIO = "iss-12a1-yaw90"
REALTIME: tuple[tuple[str, float | None], ...] = (
    ("open", None),
    ("noc", 1000.0),
    ("mpc", 1000.0),
    ("reopt", 1000.0),
    ("noc", None),
    ("mpc", None),
    ("reopt", None),
)
# the demo's reduced studies fly the modes a flight engineer compares (re-optimisation
# and the thesis variants cost minutes more; `zpm study` flies them all)
STUDY_MODES = ("open", "noc", "mpc", "bounded")


@dataclass(frozen=True)
class DemoSettings:
    """What the demo runs beyond the nominals and flights (defaults: the documented demo).

    ``scenarios`` must include :data:`CAMPAIGN_SCENARIO` and :data:`REALTIME_SCENARIO`.
    """

    scenarios: tuple[str, ...] = SCENARIOS
    campaigns: tuple[tuple[str, int, dict[str, float]], ...] = CAMPAIGNS
    campaign_seed: int = 0
    realtime: tuple[tuple[str, float | None], ...] = REALTIME
    timing_cases: int = 2
    timing_repeats: int = 2
    timing_seed: int = 0
    study_samples: int = 60
    study_window_samples: int = 120
    study_seed: int = 0
    study_modes: tuple[str, ...] = STUDY_MODES


@dataclass(frozen=True)
class Flight:
    """One open-loop flight of the demo: a nominal of ``scenario``, flown into ``out_dir``."""

    label: str
    scenario: str
    formulation: str
    out_dir: Path
    command_interval: float | None
    perturbation: Perturbation
    note: str = ""


@dataclass(frozen=True)
class DemoPlan:
    """Every job of the demo under ``root``, with its output directory."""

    root: Path
    settings: DemoSettings
    scenarios: tuple[Scenario, ...]
    nominals: tuple[tuple[Scenario, str, Path], ...]
    flights: tuple[Flight, ...]
    campaigns: tuple[tuple[str, int, dict[str, float], Path], ...]

    @property
    def report(self) -> Path:
        """Path of the demo's report, ``report.md`` under ``root``."""
        return self.root / REPORT_NAME

    @property
    def studies_index(self) -> Path:
        """Path of the page linking every scenario's study, ``studies.html`` under ``root``."""
        return self.root / STUDIES_INDEX

    @property
    def realtime_dir(self) -> Path:
        """Directory of the real-time guidance flights of :data:`REALTIME_SCENARIO`."""
        return self.root / f"{REALTIME_SCENARIO}-realtime"

    @property
    def timing_json(self) -> Path:
        """Path of the correction-timing measurement of :data:`REALTIME_SCENARIO`."""
        return self.root / f"{REALTIME_SCENARIO}-timing" / TIMING_JSON

    def study_dir(self, s: Scenario) -> Path:
        """Directory of the guidance study of scenario ``s``."""
        return self.root / f"{s.name}-study"

    def outputs(self) -> list[Path]:
        """Every file and directory the demo writes (what ``force`` may overwrite)."""
        from zpm.report import campaign_paths, flight_paths, nominal_paths
        from zpm.report.guidance import GUIDANCE_FIGURES
        from zpm.study import study_outputs

        planned = [self.report, self.studies_index, self.timing_json]
        planned += [
            self.realtime_dir / REALTIME_JSON,
            *(self.realtime_dir / n for n in GUIDANCE_FIGURES.values()),
        ]
        for _, _, d in self.nominals:
            planned += nominal_paths(d)
        for f in self.flights:
            planned += flight_paths(f.out_dir)
        for *_, d in self.campaigns:
            planned += campaign_paths(d)
        for sc in self.scenarios:
            planned += study_outputs(sc, self.study_dir(sc))
        return planned


@dataclass(frozen=True)
class DemoResult:
    """What :func:`run_demo` wrote: the report, each scenario's study report, the index."""

    report: Path
    studies: list[tuple[str, Path]] = field(default_factory=list)
    studies_index: Path | None = None


def _flight(
    root: Path,
    scenario_name: str,
    form: str,
    what: str,
    suffix: str = "",
    *,
    interval: float | None = None,
    start: Perturbation | None = None,
    note: str = "",
) -> Flight:
    """The ``form`` nominal of a scenario flown from ``start`` with commands ``interval``
    apart, into ``root/<scenario>-<form>-flight<suffix>``.
    """
    from zpm.plant.perturbation import Perturbation

    base = f"{scenario_name}-{form}"
    return Flight(
        label=f"{base} {what}",
        scenario=scenario_name,
        formulation=form,
        out_dir=root / f"{base}-flight{suffix}",
        command_interval=interval,
        perturbation=Perturbation() if start is None else start,
        note=note,
    )


def demo_plan(
    root: Path, scenarios: Sequence[Scenario], settings: DemoSettings = DemoSettings()
) -> DemoPlan:
    """The demo's nominal solves, flights and campaigns, with their output directories."""
    from zpm.plant.perturbation import Perturbation

    nominals: list[tuple[Scenario, str, Path]] = []
    flights: list[Flight] = []
    for s in scenarios:
        for form in FORMULATIONS:
            nominals.append((s, form, root / f"{s.name}-{form}"))
            flights.append(_flight(root, s.name, form, "nominal"))
        interval = FLIGHT_COMMAND_INTERVAL.get(s.name)
        if interval is not None:
            what, suffix = f"{interval:g}-s commands", f"-{interval:g}s"
            note = f"commands {interval:g} s apart, as flown on the ISS (method.md §3)."
            flights.append(
                _flight(root, s.name, OPEN_FORMULATION, what, suffix, interval=interval, note=note)
            )
        if s.realtime_perturbation is not None:
            r, p, y = (float(round(x, 9)) for x in np.degrees(s.realtime_perturbation))
            note = (
                "the scenario's real-time test-case attitude perturbation flown open loop "
                "(nominal commands, no corrections), for information."
            )
            start = Perturbation(attitude_deg=(r, p, y))
            what, suffix = "real-time test case", "-realtime"
            flights.append(
                _flight(root, s.name, OPEN_FORMULATION, what, suffix, start=start, note=note)
            )
    campaigns = tuple(
        (factor, n, ranges, root / f"{CAMPAIGN_SCENARIO}-campaign-{factor}")
        for factor, n, ranges in settings.campaigns
    )
    return DemoPlan(root, settings, tuple(scenarios), tuple(nominals), tuple(flights), campaigns)


def _intro(settings: DemoSettings) -> str:
    samples = {factor: n for factor, n, _ in settings.campaigns}
    per_axis = sorted({samples.get(f, 0) for f in ("attitude", "rate", "momentum")})
    each = "/".join(f"{n}" for n in per_axis)
    return f"""\
Both ISS scenarios (docs/method.md §9) solved with formulation Z (`{OPEN_FORMULATION}`) and
formulation S (`{GUIDED_FORMULATION}`) at their default LGL order, and every nominal flown open
loop in the nonlinear plant (PD law on the nominal commands, scenario command
interval). The 12A.1 nominal is also flown with commands 90 s apart and with
the real-time test-case attitude perturbation (no corrections), and stressed
by the docs/method.md §8 reference Monte Carlo campaigns (open loop, seed {settings.campaign_seed}):
attitude ±4° per axis, rate ±7 mdeg/s per axis and CMG momentum ±3000 ft·lbf·s per
axis ({each} samples each), and the attitude-and-rate uncertainty window over
the scenario's window ranges ({samples.get("window", 0)} samples). The 12A.1 real-time test case
is also flown with corrections (NOC, MPC, re-optimisation), their compute time is
measured, and a reduced corrected robustness study (open loop, NOC, MPC; {settings.study_samples}
samples per campaign, {settings.study_window_samples} per window campaign) is run for both
scenarios."""


_REALTIME_TEXT = f"""\
docs/method.md §9.1 real-time test case: the 12A.1 formulation-S (`{GUIDED_FORMULATION}`) nominal
flown from the initial attitude perturbed by (2.23°, −2.48°, −2.98°) on the Euler angles,
open loop (nominal commands) and with NOC, MPC (Q = 0, R = I) and warm-started
re-optimisation updates every 1000 s or at t₀ only. Correction time is the
wall-clock time of one update on this machine (full NOC/MPC correction; the
re-optimisation for reopt)."""


def _quiet(message: str) -> None:
    """The default progress: nothing."""


def run_demo(
    out_dir: str | os.PathLike[str],
    force: bool = False,
    progress: Log = _quiet,
    settings: DemoSettings = DemoSettings(),
) -> DemoResult:
    """Run the demo into ``out_dir`` and write ``out_dir/report.md`` (see the module docstring).

    ``progress`` receives one line per step (``"[3/29] solving ..."``) and the
    correction-timing table line by line.  Without ``force``, any existing output of the
    demo is refused before any work (:class:`zpm.outputs.OutputError`, reason
    ``zpm.errors.EXISTS``); with it, the previous outputs are replaced.
    """
    from zpm.outputs import output_dir
    from zpm.study import clear_study

    root = Path(out_dir)
    scenarios = [scenario.load(name) for name in settings.scenarios]
    plan = demo_plan(root, scenarios, settings)
    with output_dir(root, plan.outputs(), force):
        if force:
            for sc in scenarios:
                clear_study(sc, plan.study_dir(sc))
        return _run(plan, force, progress)


def _realtime(
    s: Scenario,
    sol: Solution,
    plan: DemoPlan,
    tag: Callable[[], str],
    progress: Log,
) -> Any:
    """docs/method.md §9.1 real-time case: every realtime flight from the perturbed start."""
    from zpm.nominal.flight import fly
    from zpm.plant.perturbation import perturbed_state
    from zpm.report import atomic_write_json, guidance_label, guided_row, units_of
    from zpm.report.guidance import guidance_figures
    from zpm.report.plotting import FigureLabels

    assert s.realtime_perturbation is not None
    out_dir = plan.realtime_dir
    x0 = perturbed_state(s.initial.vector(), s.realtime_perturbation)
    rows: list[GuidedRow] = []
    flights: list[tuple[str, Any]] = []
    summaries: dict[str, Any] = {}
    for guidance, interval in plan.settings.realtime:
        label = guidance_label(guidance, interval)
        if guidance == "open":
            progress(f"{tag()}real-time case: flying {s.name} open loop from the perturbed start")
            res = fly(s, sol, x0=x0)
            summary = res.summary(units_of(s))
            summary.update(
                guidance="open",
                update_interval_s=None,
                update_times_s=[],
                updates_failed=[],
                correction_compute_time={
                    "mean_s": None,
                    "std_s": None,
                    "p99_s": None,
                    "median_s": None,
                    "count": 0,
                },
            )
        else:
            g = fly_with_guidance(
                s, sol, x0, GuidanceOptions(guidance, interval), log=progress, step=tag()
            )
            res = g.flight
            summary = g.summary(units_of(s))
        key = guidance if interval is not None or guidance == "open" else f"{guidance}-initial"
        summaries[key] = {"label": label, **summary}
        flights.append((label, res))
        rows.append(guided_row(summary, label=label, momentum_unit=s.units.momentum))
    r, p, y = np.degrees(s.realtime_perturbation)
    title = (
        f"{s.name}: real-time test case, attitude perturbation ({r:.2f}, {p:.2f}, {y:.2f}) deg, "
        "slack nominal"
    )
    out_dir.mkdir(parents=True, exist_ok=True)
    figs = guidance_figures(sol, flights, out_dir, FigureLabels.of(s, title), h_max=float(s.h_max))
    json_path = atomic_write_json(
        out_dir / REALTIME_JSON,
        {
            "scenario": s.name,
            "perturbation_deg": [float(r), float(p), float(y)],
            "initial_state": x0.tolist(),
            "nominal": {"formulation": sol.formulation, "order": int(sol.order)},
            "flights": summaries,
        },
    )
    rows = [dataclasses.replace(row, json_path=json_path) for row in rows]
    return rows, figs


def _run(plan: DemoPlan, force: bool, progress: Log) -> DemoResult:
    from zpm.report import (
        CampaignRow,
        FlightProvenance,
        FlightRow,
        NominalRow,
        StudyLink,
        atomic_write_json,
        campaign_row,
        flight_row,
        nominal_row,
        write_flight,
        write_nominal,
        write_report,
    )
    from zpm.report.study_html import write_combined_index

    settings = plan.settings
    total = (
        len(plan.nominals)
        + len(plan.flights)
        + len(plan.campaigns)
        + len(settings.realtime)
        + 1
        + len(plan.scenarios)
        + 1
    )
    step = iter(range(1, total + 1))
    tag: Callable[[], str] = lambda: f"[{next(step)}/{total}] "  # noqa: E731
    by_name = {s.name: s for s in plan.scenarios}
    solutions: dict[tuple[str, str], tuple[Solution, Path]] = {}
    nominal_rows: list[NominalRow] = []
    for s, form, d in plan.nominals:
        sol = solve_nominal(s, form, None, log=progress, step=tag())
        files = write_nominal(d, s, sol)
        solutions[(s.name, form)] = (sol, files.json)
        nominal_rows.append(nominal_row(sol, s, json_path=files.json, figures=files.figures))
    flight_rows: list[FlightRow] = []
    for f in plan.flights:
        s = by_name[f.scenario]
        sol, json_path = solutions[(f.scenario, f.formulation)]
        result, x0 = fly_nominal(
            s, sol, f.perturbation, f.command_interval, log=progress, step=tag()
        )
        files_f = write_flight(
            f.out_dir,
            s,
            sol,
            result,
            FlightProvenance(f.perturbation, str(json_path), x0),
        )
        flight_rows.append(
            flight_row(
                result,
                s,
                sol,
                label=f.label,
                perturbation=f.perturbation,
                json_path=files_f.json,
                figures=files_f.figures,
                note=f.note,
            )
        )
    campaign_rows: list[CampaignRow] = []
    s = by_name[CAMPAIGN_SCENARIO]
    sol, _ = solutions[(CAMPAIGN_SCENARIO, OPEN_FORMULATION)]
    for factor, samples, ranges, d in plan.campaigns:
        request = CampaignRequest(factor, samples, settings.campaign_seed, ranges, replace=force)
        _, files_c = run_one_campaign(s, sol, request, d, log=progress, step=tag())
        campaign_rows.append(
            campaign_row(
                files_c.summary,
                json_path=files_c.json,
                figures=files_c.figures,
                label=f"{s.name}-{OPEN_FORMULATION} {factor} campaign",
            )
        )
    root = plan.root
    rt = by_name[REALTIME_SCENARIO]
    rt_sol, _ = solutions[(REALTIME_SCENARIO, GUIDED_FORMULATION)]
    guided_rows, guided_figs = _realtime(rt, rt_sol, plan, tag, progress)
    timing = run_timing(
        rt,
        rt_sol,
        cases=settings.timing_cases,
        seed=settings.timing_seed,
        update_interval=DEFAULT_UPDATE_INTERVAL_S,
        repeats=settings.timing_repeats,
        log=progress,
        step=tag(),
    )
    plan.timing_json.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_json(plan.timing_json, timing)
    for line in timing_text(timing).splitlines():
        progress(line)
    links: list[StudyLink] = []
    studies: list[tuple[str, Path]] = []
    for sc in plan.scenarios:
        sc_sol, _ = solutions[(sc.name, GUIDED_FORMULATION)]
        study = StudySettings(
            samples=settings.study_samples,
            window_samples=settings.study_window_samples,
            seed=settings.study_seed,
            modes=tuple(settings.study_modes),
            reopt_samples=None,
        )
        prefix = tag()
        report, head = run_study_report(
            sc, sc_sol, plan.study_dir(sc), study, GuidanceOptions(),
            log=lambda line, prefix=prefix: progress(prefix + line),  # type: ignore[misc]
        )  # fmt: skip
        links.append(StudyLink(sc.name, report, head))
        studies.append((sc.name, report))
    index = write_combined_index(
        [(link.scenario, os.path.relpath(link.path, root)) for link in links],
        plan.studies_index,
        summaries={link.scenario: link.headline for link in links},
    )
    progress(f"{tag()}writing {plan.report}")
    path = write_report(
        plan.report,
        nominal_rows,
        flight_rows,
        title="zpm demo: ISS zero-propellant maneuvers",
        intro=_intro(settings),
        campaigns=campaign_rows,
        guided=guided_rows,
        guided_text=_REALTIME_TEXT,
        guided_figures=guided_figs,
        timing=timing,
        studies=links,
        studies_index=Path(index),
    )
    return DemoResult(report=path, studies=studies, studies_index=Path(index))
