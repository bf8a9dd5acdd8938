"""The Markdown study report: summary tables of nominals, flights and campaigns, and figures.

Rows are small frozen records built from a solution, a flight or a
campaign summary (:func:`nominal_row`, :func:`flight_row`,
:func:`campaign_row`); :func:`render_report` turns them
into Markdown with links relative to the report's own directory, so the
report directory can be moved or published as a whole.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from zpm._version import __version__
from zpm.files import atomic_write_text
from zpm.plant.perturbation import Perturbation
from zpm.report.campaign import format_ranges, format_tolerance, format_window, guidance_label
from zpm.report.results import peak_momentum_interpolated, peak_momentum_node

if TYPE_CHECKING:
    from zpm.nominal.solution import Solution
    from zpm.scenario import Scenario


__all__ = [
    "CampaignRow",
    "FlightRow",
    "GuidedRow",
    "NominalRow",
    "StudyLink",
    "campaign_row",
    "flight_row",
    "guided_row",
    "timing_table",
    "nominal_row",
    "render_report",
    "write_report",
]

_FIGURE_CAPTIONS = {
    "euler": "Euler angles (YPR)",
    "rates": "body rates",
    "momentum": "CMG momentum",
    "peak_momentum": "peak CMG momentum against the perturbation magnitude",
    "window": "success/failure map and uncertainty window",
    "variations": "variational states about the nominal (δθ, δω, δh)",
    "guided_momentum": "CMG momentum magnitude, guided vs open loop",
}


@dataclass(frozen=True)
class NominalRow:
    """One nominal solve in the report (momentum in ``momentum_unit``)."""

    scenario: str
    description: str
    formulation: str
    order: int
    status: str
    cost: float
    effort: float
    peak_momentum_node: float
    peak_momentum_interpolated: float
    h_max: float
    iterations: int
    solve_time_s: float
    momentum_unit: str
    torque_unit: str
    time_unit: str
    json_path: Path
    figures: Mapping[str, Path] = field(default_factory=dict)


@dataclass(frozen=True)
class FlightRow:
    """One flight in the report (momentum in ``momentum_unit``)."""

    label: str
    scenario: str
    formulation: str
    command_interval_s: float
    perturbation: str
    peak_momentum: float
    peak_momentum_pct: float
    h_sat: float
    saturated: bool
    saturation_time_s: float | None
    attitude_error_deg: float
    rate_error_mdeg_s: float
    momentum_error: float
    momentum_unit: str
    json_path: Path
    figures: Mapping[str, Path] = field(default_factory=dict)
    note: str = ""


@dataclass(frozen=True)
class CampaignRow:
    """One robustness campaign in the report (docs/method.md §8); texts carry their units."""

    label: str
    scenario: str
    factor: str
    guidance: str
    formulation: str
    ranges: str
    samples: int
    seed: int
    failures: int
    failure_fraction: float
    tolerance_limit: str
    window: str
    wall_time_s: float
    json_path: Path
    figures: Mapping[str, Path] = field(default_factory=dict)
    note: str = ""


def nominal_row(
    solution: Solution, scenario: Scenario, *, json_path: Path, figures: Mapping[str, Path]
) -> NominalRow:
    """The report row of a nominal ``solution`` of ``scenario`` written to ``json_path``."""
    return NominalRow(
        scenario=scenario.name,
        description=scenario.description,
        formulation=solution.formulation,
        order=int(solution.order),
        status=solution.status,
        cost=float(solution.cost),
        effort=float(solution.effort),
        peak_momentum_node=peak_momentum_node(solution),
        peak_momentum_interpolated=peak_momentum_interpolated(solution),
        h_max=float(solution.h_max),
        iterations=int(solution.iterations),
        solve_time_s=float(solution.solve_time_s),
        momentum_unit=scenario.units.momentum,
        torque_unit=scenario.units.torque,
        time_unit=scenario.units.time,
        json_path=Path(json_path),
        figures=dict(figures),
    )


def flight_row(
    result: Any,
    scenario: Scenario,
    solution: Solution,
    *,
    label: str,
    perturbation: Perturbation,
    json_path: Path,
    figures: Mapping[str, Path],
    note: str = "",
) -> FlightRow:
    """The report row of a flight ``result`` of ``solution`` written to ``json_path``."""
    return FlightRow(
        label=label,
        scenario=scenario.name,
        formulation=solution.formulation,
        command_interval_s=float(result.command_interval),
        perturbation=perturbation.describe(scenario.units.momentum),
        peak_momentum=float(result.peak_momentum),
        peak_momentum_pct=float(result.peak_momentum_pct),
        h_sat=float(result.h_sat),
        saturated=bool(result.saturated),
        saturation_time_s=result.saturation_time_s,
        attitude_error_deg=float(result.attitude_error_deg),
        rate_error_mdeg_s=float(result.rate_error_mdeg_s),
        momentum_error=float(result.momentum_error),
        momentum_unit=scenario.units.momentum,
        json_path=Path(json_path),
        figures=dict(figures),
        note=note,
    )


def campaign_row(
    summary: Mapping[str, Any],
    *,
    json_path: Path,
    figures: Mapping[str, Path],
    label: str | None = None,
    note: str = "",
) -> CampaignRow:
    """The report row of a campaign from its ``campaign.json`` content (with units, as
    written by :func:`zpm.report.campaign.write_campaign`)."""
    factor = str(summary["factor"])
    nominal = summary.get("nominal") or {}
    return CampaignRow(
        label=label if label is not None else f"{summary['scenario']} {factor}",
        scenario=str(summary["scenario"]),
        factor=factor,
        guidance=guidance_label(summary),
        formulation=str(nominal.get("formulation", "")),
        ranges=format_ranges(summary),
        samples=int(summary["samples"]),
        seed=int(summary["seed"]),
        failures=int(summary["failures"]),
        failure_fraction=float(summary["failure_fraction"]),
        tolerance_limit="—" if factor == "window" else format_tolerance(summary),
        window=format_window(summary),
        wall_time_s=float(summary["wall_time_s"]),
        json_path=Path(json_path),
        figures=dict(figures),
        note=note,
    )


@dataclass(frozen=True)
class GuidedRow:
    """One flight of the real-time case (docs/method.md §7.4, §9.1) with its guidance."""

    label: str
    guidance: str
    update_interval_s: float | None
    peak_momentum: float
    peak_momentum_pct: float
    saturated: bool
    saturation_time_s: float | None
    attitude_error_deg: float
    rate_error_mdeg_s: float
    momentum_error: float
    updates: int
    updates_failed: int
    compute_median_s: float | None
    compute_p99_s: float | None
    momentum_unit: str
    json_path: Path | None = None


def guided_row(
    summary: Mapping[str, Any], *, label: str, momentum_unit: str, json_path: Path | None = None
) -> GuidedRow:
    """The row of a guided flight from its summary
    (:meth:`zpm.correction.guidance.GuidedFlight.summary` or ``simulation.json``)."""
    timing = summary.get("correction_compute_time") or {}
    return GuidedRow(
        label=label,
        guidance=str(summary.get("guidance", "open")),
        update_interval_s=summary.get("update_interval_s"),
        peak_momentum=float(summary["peak_momentum"]),
        peak_momentum_pct=float(summary["peak_momentum_pct"]),
        saturated=bool(summary["saturated"]),
        saturation_time_s=summary.get("saturation_time_s"),
        attitude_error_deg=float(summary["attitude_error_deg"]),
        rate_error_mdeg_s=float(summary["rate_error_mdeg_s"]),
        momentum_error=float(summary["momentum_error"]),
        updates=len(summary.get("update_times_s") or []),
        updates_failed=len(summary.get("updates_failed") or []),
        compute_median_s=timing.get("median_s"),
        compute_p99_s=timing.get("p99_s"),
        momentum_unit=momentum_unit,
        json_path=json_path,
    )


@dataclass(frozen=True)
class StudyLink:
    """A robustness study's HTML report in the report (``headline`` one line)."""

    scenario: str
    path: Path
    headline: str = ""


def _ms(value: float | None) -> str:
    return "—" if value is None else f"{1e3 * float(value):.3g}"


_TIMING_HEADER = (
    "method",
    "median (ms)",
    "mean (ms)",
    "std/mean",
    "p99 (ms)",
    "count",
    "median / reopt",
)
_TIMING_NAMES = {
    "noc": "NOC (full correction)",
    "mpc": "MPC (full correction)",
    "noc_gain": "NOC, precomputed gain",
    "mpc_gain": "MPC, precomputed gain",
    "bounded": "bound-aware (convex solve)",
    "reopt": "re-optimisation (warm start)",
}


def _reopt_name(timing: Mapping[str, Any]) -> str:
    """The re-optimisation row's label: its caps and how many updates fell back."""
    info = timing.get("reopt")
    if not isinstance(info, Mapping):
        return _TIMING_NAMES["reopt"]
    caps = []
    if info.get("max_iter") is not None:
        caps.append(f"<= {info['max_iter']} iterations")
    if info.get("time_budget_s") is not None:
        caps.append(f"<= {float(info['time_budget_s']):g} s")
    cap = ", ".join(caps) if caps else "uncapped"
    return f"re-optimisation ({cap}; {info.get('fallbacks', 0)} fell back to bound-aware)"


def timing_table(timing: Mapping[str, Any]) -> tuple[list[str], list[list[str]]]:
    """Header and rows of a :func:`zpm.correction.timing.timing_study` result."""
    rows = []
    ratios = timing.get("ratio_to_reopt_median") or {}
    for method, st in (timing.get("methods") or {}).items():
        mean, std = st.get("mean_s"), st.get("std_s")
        cv = "—" if not mean or std is None else f"{float(std) / float(mean):.2f}"
        ratio = ratios.get(method)
        rows.append(
            [
                _reopt_name(timing) if method == "reopt" else _TIMING_NAMES.get(method, method),
                _ms(st.get("median_s")),
                _ms(mean),
                cv,
                _ms(st.get("p99_s")),
                str(st.get("count", 0)),
                "1" if method == "reopt" else ("—" if ratio is None else f"{ratio:.2g}"),
            ]
        )
    return list(_TIMING_HEADER), rows


_GUIDED_HEADER = (
    "flight",
    "updates (failed)",
    "peak |h|",
    "% of h_sat",
    "saturated",
    "attitude error (deg)",
    "rate error (mdeg/s)",
    "momentum error",
    "correction time median / p99 (ms)",
    "data",
)


def _guided_cells(r: GuidedRow, base: Path) -> list[object]:
    return [
        r.label,
        "—" if r.guidance == "open" else f"{r.updates} ({r.updates_failed})",
        f"{r.peak_momentum:,.0f}",
        f"{r.peak_momentum_pct:.1f}",
        _saturation_cell(r, "yes", "t = {:,.0f} s"),
        f"{r.attitude_error_deg:.3g}",
        f"{r.rate_error_mdeg_s:.3g}",
        f"{r.momentum_error:,.0f}",
        "—"
        if r.compute_median_s is None
        else f"{_ms(r.compute_median_s)} / {_ms(r.compute_p99_s)}",
        "—" if r.json_path is None else _data_link(r.json_path, base),
    ]


# ---------------------------------------------------------------------------
# rendering


def _link(path: Path, base: Path) -> str:
    """Relative POSIX link from ``base`` (a directory) to ``path``, safe in Markdown."""
    rel = Path(os.path.relpath(Path(path).resolve(), base.resolve())).as_posix()
    return f"<{rel}>" if any(c in rel for c in " ()<>") else rel


def _data_link(path: Path, base: Path) -> str:
    """The ``data`` cell of a table row: a link to the row's JSON file, named by its file name."""
    return f"[{path.name}]({_link(path, base)})"


def _saturation_cell(r: FlightRow | GuidedRow, yes: str, time_format: str) -> str:
    """``no``, or ``yes`` followed by the saturation time (``time_format``) when it is known."""
    if not r.saturated:
        return "no"
    if r.saturation_time_s is None:
        return yes
    return f"{yes}, {time_format.format(r.saturation_time_s)}"


def _cell(text: object) -> str:
    return str(text).replace("|", "\\|")


def _table(header: Sequence[str], rows: Sequence[Sequence[object]]) -> list[str]:
    """Lines of a Markdown table: ``header``, the separator, one line per row (``|`` escaped)."""
    lines = [
        "| " + " | ".join(_cell(h) for h in header) + " |",
        "|" + "|".join("---" for _ in header) + "|",
    ]
    lines += ["| " + " | ".join(_cell(c) for c in row) + " |" for row in rows]
    return lines


def _section(heading: str, paragraphs: Sequence[str], table: Sequence[str]) -> list[str]:
    """Lines of a report section: ``heading``, ``paragraphs`` and ``table``, each followed by
    an empty line."""
    lines = [heading, ""]
    for text in paragraphs:
        lines += [text, ""]
    return [*lines, *table, ""]


def _notes(rows: Sequence[FlightRow | CampaignRow]) -> list[str]:
    """A bullet per row with a note (``* label: note``) and an empty line; none without notes."""
    notes = [f"* {r.label}: {r.note}" for r in rows if r.note]
    return [*notes, ""] if notes else []


def _units_note(rows: Sequence[NominalRow | FlightRow]) -> str:
    units = sorted({r.momentum_unit for r in rows})
    return ", ".join(units) if units else "momentum unit"


_NOMINAL_HEADER = (
    "scenario",
    "formulation",
    "order N (nodes)",
    "status",
    "cost",
    "effort ∫uᵀu dt",
    "peak |h| at nodes",
    "peak |h| interpolated",
    "h_max",
    "iterations",
    "solve time (s)",
    "data",
)


def _nominal_cells(r: NominalRow, base: Path) -> list[object]:
    return [
        r.scenario,
        r.formulation,
        f"{r.order} ({r.order + 1})",
        r.status,
        f"{r.cost:.6g} ({r.torque_unit})²·{r.time_unit}",
        f"{r.effort:.6g} ({r.torque_unit})²·{r.time_unit}",
        f"{r.peak_momentum_node:,.0f}",
        f"{r.peak_momentum_interpolated:,.0f}",
        f"{r.h_max:,.0f}",
        r.iterations,
        f"{r.solve_time_s:.2f}",
        _data_link(r.json_path, base),
    ]


_FLIGHT_HEADER = (
    "flight",
    "scenario",
    "nominal",
    "command interval (s)",
    "initial-state perturbation",
    "peak |h|",
    "% of h_sat",
    "saturated",
    "final attitude error (deg)",
    "final rate error (mdeg/s)",
    "final momentum error",
    "data",
)


def _flight_cells(r: FlightRow, base: Path) -> list[object]:
    return [
        r.label,
        r.scenario,
        r.formulation,
        f"{r.command_interval_s:g}",
        r.perturbation,
        f"{r.peak_momentum:,.0f}",
        f"{r.peak_momentum_pct:.1f}",
        _saturation_cell(r, "**yes**", "at t = {:.0f} s"),
        f"{r.attitude_error_deg:.3g}",
        f"{r.rate_error_mdeg_s:.3g}",
        f"{r.momentum_error:,.0f}",
        _data_link(r.json_path, base),
    ]


_CAMPAIGN_HEADER = (
    "factor",
    "scenario",
    "guidance (nominal)",
    "ranges",
    "samples",
    "seed",
    "failures",
    "failure fraction",
    "tolerance limit",
    "window",
    "wall time (s)",
    "data",
)


def _campaign_cells(r: CampaignRow, base: Path) -> list[object]:
    return [
        r.factor,
        r.scenario,
        f"{r.guidance} ({r.formulation})" if r.formulation else r.guidance,
        r.ranges,
        f"{r.samples:,}",
        r.seed,
        f"{r.failures:,}",
        f"{r.failure_fraction:.3f}",
        r.tolerance_limit,
        r.window,
        f"{r.wall_time_s:.2f}",
        _data_link(r.json_path, base),
    ]


_CAMPAIGN_TEXT = (
    "Monte Carlo campaigns (method.md §8): single factors draw independent uniform perturbations "
    "per axis within ±range; a window campaign draws attitude and rate errors of uniform "
    "magnitude in [0, range] in a random direction. Each sample is flown in the nonlinear "
    "plant with a fixed-step batched RK4 integration, open loop (the nominal commands, no "
    "corrections) unless the guidance column says otherwise. A sample fails when its CMG "
    "momentum reaches h_sat. The tolerance limit is the smallest perturbation magnitude "
    "(attitude: principal angle; rate, momentum: Euclidean norm) among the failures — no "
    "sample below it failed; '> x (no failure)' means none failed up to the largest magnitude "
    "sampled. The uncertainty window is the largest-area box [0, a] × [0, r] over "
    "(attitude-error magnitude, rate-error magnitude) with no failure inside; when it touches "
    "the sampled range it may be larger."
)


def _figures(title: str, figs: Mapping[str, Path], base: Path) -> list[str]:
    lines = [title, ""]
    for key, path in figs.items():
        caption = _FIGURE_CAPTIONS.get(key, key)
        lines += [f"![{caption}]({_link(path, base)})", ""]
    return lines


def render_report(
    report_path: str | os.PathLike[str],
    nominals: Sequence[NominalRow],
    flights: Sequence[FlightRow],
    *,
    title: str = "zpm report",
    intro: str = "",
    campaigns: Sequence[CampaignRow] = (),
    guided: Sequence[GuidedRow] = (),
    guided_text: str = "",
    guided_figures: Mapping[str, Path] | None = None,
    timing: Mapping[str, Any] | None = None,
    studies: Sequence[StudyLink] = (),
    studies_index: Path | None = None,
) -> str:
    """Markdown text of the report that will live at ``report_path`` (links relative to it).

    Optional sections: ``guided`` (the real-time case, docs/method.md §7.4: one row per
    guidance mode, ``guided_text`` above it, ``guided_figures`` below), ``timing`` (a
    :func:`zpm.correction.timing.timing_study` result) and ``studies`` (links to the
    HTML study reports and their ``studies_index``)."""
    base = Path(report_path).parent
    out: list[str] = [f"# {title}", ""]
    if intro:
        out += [intro.strip(), ""]
    out += [f"Generated by zpm {__version__}.", ""]
    if nominals:
        out += _section(
            "## Nominal maneuvers",
            [
                "Cost: formulation Z (`zpm`) minimises ∫uᵀu dt; formulation S (`slack`) "
                "minimises ½∫(uᵀu + u_a²) dt, so the two costs are not directly comparable; "
                "the effort ∫uᵀu dt of the CMG torque (LGL quadrature) is, for both. "
                "Peak |h| at nodes is what the NLP constrains; the interpolated peak is the "
                "maximum of the barycentric interpolant between nodes, which is what the "
                f"command generator samples. Momentum in {_units_note(nominals)}."
            ],
            _table(_NOMINAL_HEADER, [_nominal_cells(r, base) for r in nominals]),
        )
    if flights:
        out += _section(
            "## Flights",
            [
                "Open-loop flights of the nominal commands (PD law, zero-order hold) in the "
                "nonlinear plant with CMG saturation. A flight that reaches h_sat has lost "
                "control authority and counts as failed; its peak is reported as 100 % of "
                "capacity. Final errors are against the scenario's target state at t_f. "
                f"Momentum in {_units_note(flights)}."
            ],
            _table(_FLIGHT_HEADER, [_flight_cells(r, base) for r in flights]),
        )
        out += _notes(flights)
    if campaigns:
        out += _section(
            "## Robustness campaigns",
            [_CAMPAIGN_TEXT],
            _table(_CAMPAIGN_HEADER, [_campaign_cells(r, base) for r in campaigns]),
        )
        out += _notes(campaigns)
    if guided:
        out += _section(
            "## Real-time corrections (docs/method.md §7.4)",
            [
                *([guided_text.strip()] if guided_text else []),
                f"Momentum in {guided[0].momentum_unit}.",
            ],
            _table(_GUIDED_HEADER, [_guided_cells(r, base) for r in guided]),
        )
        if guided_figures:
            out += _figures("Guided flights, overlaid:", guided_figures, base)
    if timing:
        out += _section(
            "## Correction compute time",
            [
                f"Wall-clock time per update on this machine (single-threaded Python), "
                f"{timing.get('cases')} perturbed cases × "
                f"{len(timing.get('update_times_s') or [])} update times, "
                f"{timing.get('repeats')} repeats for the fast methods; compare "
                "ratios measured in the same run. Each method's first repeat follows "
                "the other methods' calls and runs with cold caches, so with few "
                "repeats the medians include it (`make bench` times 5 repeats of 8 "
                "cases and, separately, updates after idling)."
            ],
            _table(*timing_table(timing)),
        )
    if studies:
        out += [
            "## Robustness studies (open loop, NOC, MPC)",
            "",
            "Self-contained HTML reports of the corrected robustness study (docs/method.md §8), "
            "reduced sample counts for the demo:",
            "",
        ]
        if studies_index is not None:
            out += [f"* [index of the study reports]({_link(studies_index, base)})"]
        for st in studies:
            extra = f" — {st.headline}" if st.headline else ""
            out += [f"* [{st.scenario}]({_link(st.path, base)}){extra}"]
        out += [""]
    if nominals or flights or campaigns:
        out += ["## Figures", ""]
    names = [r.scenario for r in nominals] + [r.scenario for r in flights]
    for scenario in dict.fromkeys(names + [r.scenario for r in campaigns]):
        desc = next((r.description for r in nominals if r.scenario == scenario), "")
        out += [f"### {scenario}" + (f" — {desc}" if desc else ""), ""]
        for n in (r for r in nominals if r.scenario == scenario):
            out += _figures(
                f"#### Nominal, formulation {n.formulation} (N = {n.order})", n.figures, base
            )
        for f in (r for r in flights if r.scenario == scenario):
            out += _figures(f"#### Flight: {f.label}", f.figures, base)
        for c in (r for r in campaigns if r.scenario == scenario):
            out += _figures(
                f"#### Campaign: {c.factor}, {c.guidance}, {c.samples:,} samples (seed {c.seed})",
                c.figures,
                base,
            )
    return "\n".join(out).rstrip() + "\n"


def write_report(
    report_path: str | os.PathLike[str],
    nominals: Sequence[NominalRow],
    flights: Sequence[FlightRow],
    *,
    title: str = "zpm report",
    intro: str = "",
    campaigns: Sequence[CampaignRow] = (),
    **sections: Any,
) -> Path:
    """Render the report and write it to ``report_path`` atomically (``sections``: the
    optional sections of :func:`render_report`)."""
    text = render_report(
        report_path,
        nominals,
        flights,
        title=title,
        intro=intro,
        campaigns=campaigns,
        **sections,
    )
    return atomic_write_text(report_path, text)
