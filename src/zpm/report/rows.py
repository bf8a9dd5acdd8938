"""The rows of the Markdown report: small frozen records of a nominal, a flight, a campaign.

Built from a solution, a flight or a campaign summary (:func:`nominal_row`,
:func:`flight_row`, :func:`campaign_row`, :func:`guided_row`);
:func:`zpm.report.markdown.render_report` turns them into tables.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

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
    "WrittenRow",
    "campaign_row",
    "flight_row",
    "guided_row",
    "nominal_row",
]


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


@dataclass(frozen=True, kw_only=True)
class WrittenRow:
    """A row of results written to ``json_path``, with their ``figures`` and a ``note``."""

    json_path: Path
    figures: Mapping[str, Path] = field(default_factory=dict)
    note: str = ""


@dataclass(frozen=True)
class FlightRow(WrittenRow):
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


@dataclass(frozen=True)
class CampaignRow(WrittenRow):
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
    written by :func:`zpm.report.campaign.write_campaign`).
    """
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
    (:meth:`zpm.correction.guidance.GuidedFlight.summary` or ``simulation.json``).
    """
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
