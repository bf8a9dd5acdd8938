"""Result files of a robustness campaign (method.md §8): figures, ``campaign.json`` (units), text.

:func:`zpm.campaign.runner.run_campaign` writes ``campaign.json`` (the
statistics and the campaign's settings), ``samples.csv`` and ``store/``;
:func:`write_campaign` adds the figure (``peak-momentum.png`` for a
single-factor campaign, ``window.png`` for the coupled ``window`` factor)
and rewrites ``campaign.json`` atomically with what a reader needs to use
the numbers without the code:

* ``units`` — the unit of every magnitude column, in the scenario's units;
* ``tolerance_limit[column]`` gains ``unit`` and ``magnitude`` (what is
  measured); ``window`` gains ``units`` and ``criterion``;
* ``range_units`` in the scenario's units (the runner says "momentum unit");
* ``guidance`` (the mode of :func:`zpm.campaign.runner.build_context`: ``open``
  = the nominal commands, no corrections) and ``guidance_label`` (``open loop``,
  ``NOC``, ``MPC``, ...), ``nominal`` (formulation, order, cost), ``h_sat``,
  ``h_max``, ``h_max_pct``;
* ``files.figures`` — figure key -> file name, relative to ``campaign.json``.

Layout of a campaign directory::

    DIR/campaign.json  DIR/samples.csv  DIR/store/  DIR/peak-momentum.png | DIR/window.png
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from zpm._version import __version__
from zpm.campaign.evaluate import MAGNITUDE
from zpm.campaign.runner import CSV_NAME, STORE_DIR, SUMMARY_NAME
from zpm.files import atomic_write_text
from zpm.modes import LABELS
from zpm.report import campaign_figures as figures

if TYPE_CHECKING:
    from zpm.nominal.solution import Solution
    from zpm.scenario import Scenario


__all__ = [
    "CAMPAIGN_JSON",
    "CAMPAIGN_SAMPLES",
    "CAMPAIGN_STORE",
    "GUIDANCE_LABELS",
    "CampaignFiles",
    "campaign_json",
    "campaign_paths",
    "campaign_title",
    "describe_campaign",
    "format_ranges",
    "format_tolerance",
    "format_window",
    "guidance_label",
    "magnitude_label",
    "magnitude_unit",
    "write_campaign",
]

CAMPAIGN_JSON = SUMMARY_NAME
CAMPAIGN_SAMPLES = CSV_NAME
CAMPAIGN_STORE = STORE_DIR
#: guidance mode (:func:`zpm.campaign.runner.build_context`) -> its name in figures and text
GUIDANCE_LABELS = LABELS

#: magnitude column -> what it measures (axis labels, ``campaign.json``)
_MAGNITUDE_LABELS = {
    "attitude_deg": "attitude perturbation, principal angle",
    "rate_mdeg_s": "body-rate perturbation, norm",
    "momentum_norm": "CMG momentum perturbation, norm",
    "inertia_frac": "largest relative inertia-element error",
    "bias_norm": "disturbance torque bias, norm",
}
_WINDOW_CRITERION = (
    "largest-area box [0, a] x [0, r] (a: attitude_deg, r: rate_mdeg_s) with no failure "
    "inside; a side that touches the sampled range may be larger"
)


def guidance_label(summary: Mapping[str, Any]) -> str:
    """How a campaign's guidance is named: ``open loop`` (nominal commands only), ``NOC``, ..."""
    if summary.get("guidance_label"):
        return str(summary["guidance_label"])
    mode = str(summary.get("guidance") or "open")
    return GUIDANCE_LABELS.get(mode, mode)


def magnitude_label(column: str) -> str:
    """What a magnitude column measures, e.g. ``attitude perturbation, principal angle``."""
    return _MAGNITUDE_LABELS.get(column, column)


def _scenario_units(scenario: Scenario) -> tuple[str, str]:
    return str(scenario.units.momentum), str(scenario.units.torque)


def magnitude_unit(column: str, scenario: Scenario) -> str:
    """Unit of a magnitude column or range key for ``scenario`` (``deg``, ``ft*lbf*s``, ...)."""
    momentum, torque = _scenario_units(scenario)
    return {
        "attitude_deg": "deg",
        "rate_mdeg_s": "mdeg/s",
        "momentum_norm": momentum,
        "momentum": momentum,
        "inertia_frac": "fraction",
        "bias_norm": torque,
        "bias_torque": torque,
    }.get(column, "")


# ---------------------------------------------------------------------------
# campaign.json


def campaign_json(
    summary: Mapping[str, Any],
    scenario: Scenario,
    solution: Solution,
    *,
    figure_files: Mapping[str, str | os.PathLike[str]] | None = None,
    guidance: str | None = None,
) -> dict[str, Any]:
    """The runner's ``summary`` with units, nominal, guidance and figure names (module doc).

    ``guidance`` is the campaign's guidance mode (``open``, ``noc``, ``mpc``,
    ``reopt``) when the summary does not say; default ``open``.
    """
    data: dict[str, Any] = json.loads(json.dumps(dict(summary)))  # a deep, JSON-clean copy
    mode = str(data.get("guidance") or guidance or "open")
    factor = str(data["factor"])
    limits = data.get("tolerance_limit") or {}
    for column, entry in limits.items():
        if isinstance(entry, dict):
            entry["unit"] = magnitude_unit(column, scenario)
            entry["magnitude"] = magnitude_label(column)
    window = data.get("window")
    if isinstance(window, dict):
        window["units"] = {
            "attitude_deg": "deg",
            "rate_mdeg_s": "mdeg/s",
            "area": "deg*mdeg/s",
            "sampled_attitude_max_deg": "deg",
            "sampled_rate_max_mdeg_s": "mdeg/s",
        }
        window["criterion"] = _WINDOW_CRITERION
    ranges = data.get("ranges") or {}
    data["range_units"] = {key: _range_unit(key, scenario) for key in ranges}
    h_sat, h_max = float(scenario.h_sat), float(scenario.h_max)
    data.update(
        {
            "guidance": mode,
            "guidance_label": GUIDANCE_LABELS.get(mode, mode),
            "nominal": {
                "formulation": solution.formulation,
                "order": int(solution.order),
                "nodes": int(solution.order) + 1,
                "status": solution.status,
                "cost": float(solution.cost),
            },
            "h_sat": h_sat,
            "h_max": h_max,
            "h_max_pct": 100.0 * h_max / h_sat,
            "units": {
                **{c: magnitude_unit(c, scenario) for c in MAGNITUDE[factor]},
                "peak_momentum": _scenario_units(scenario)[0],
                "peak_momentum_pct": "% of h_sat",
                "saturation_time_s": str(scenario.units.time),
                "attitude_error_deg": "deg",
                "rate_error_mdeg_s": "mdeg/s",
                "momentum_error": _scenario_units(scenario)[0],
                "wall_time_s": "s",
            },
            "scenario_source": str(scenario.source),
            "zpm_version": __version__,
        }
    )
    files = dict(data.get("files") or {})
    files["figures"] = {k: Path(v).name for k, v in (figure_files or {}).items()}
    data["files"] = files
    return data


def _range_unit(key: str, scenario: Scenario) -> str:
    if key == "inertia_frac":
        return "fraction of each inertia element"
    return magnitude_unit(key, scenario)


# ---------------------------------------------------------------------------
# text


def _num(value: float) -> str:
    return f"{value:,.0f}" if abs(value) >= 100.0 else f"{value:.3g}"


def magnitude_unit_of(summary: Mapping[str, Any], column: str) -> str:
    """Unit of ``column`` as recorded in a ``campaign.json`` content (``""`` if absent)."""
    entry = (summary.get("tolerance_limit") or {}).get(column)
    if isinstance(entry, dict) and entry.get("unit"):
        return str(entry["unit"])
    return str((summary.get("units") or {}).get(column, ""))


def format_ranges(summary: Mapping[str, Any]) -> str:
    """E.g. ``±4 deg per axis``; a window: ``magnitudes ≤ 20 deg and ≤ 20 mdeg/s``."""
    ranges = summary.get("ranges") or {}
    units = summary.get("range_units") or {}
    if summary.get("factor") == "window":
        # window draws: uniform magnitude in [0, range], random direction
        a, r = ranges.get("attitude_deg"), ranges.get("rate_mdeg_s")
        if a is not None and r is not None:
            return f"magnitudes ≤ {float(a):g} deg and ≤ {float(r):g} mdeg/s"
    parts = []
    for key, value in ranges.items():
        if key == "inertia_frac":
            parts.append(f"±{100.0 * float(value):g} % of each inertia element")
        else:
            parts.append(f"±{float(value):g} {units.get(key, '')}".rstrip())
    if not parts:
        return ""
    return " and ".join(parts) + ("" if summary.get("factor") == "inertia" else " per axis")


def format_tolerance(summary: Mapping[str, Any], column: str | None = None) -> str:
    """The tolerance limit of ``column`` (default: the factor's first magnitude) with its unit.

    ``3.77 deg`` when a sample failed; ``> 6.12 deg (no failure)`` when none did
    (the limit is then only known to exceed the largest magnitude sampled).
    """
    limits = summary.get("tolerance_limit") or {}
    if column is None:
        column = MAGNITUDE[str(summary["factor"])][0]
    entry = limits.get(column)
    if not isinstance(entry, dict) or entry.get("value") is None:
        return "—"
    text = f"{_num(float(entry['value']))} {magnitude_unit_of(summary, column)}".rstrip()
    return text if entry.get("bounded") else f"> {text} (no failure)"


def format_window(summary: Mapping[str, Any]) -> str:
    """E.g. ``2.00 deg × 11.7 mdeg/s (touches the sampled range)``; ``—`` without a window."""
    w = summary.get("window")
    if not isinstance(w, dict):
        return "—"
    text = f"{float(w['attitude_deg']):#.3g} deg × {float(w['rate_mdeg_s']):#.3g} mdeg/s"
    return text + (" (touches the sampled range)" if w.get("touches_range") else "")


def _window_sides_at_range(w: Mapping[str, Any]) -> list[str]:
    sides = []
    a_max, r_max = float(w["sampled_attitude_max_deg"]), float(w["sampled_rate_max_mdeg_s"])
    if float(w["attitude_deg"]) >= a_max:
        sides.append(f"attitude side (largest sampled {a_max:.3g} deg)")
    if float(w["rate_mdeg_s"]) >= r_max:
        sides.append(f"rate side (largest sampled {r_max:.3g} mdeg/s)")
    return sides


def campaign_title(summary: Mapping[str, Any], *, multi_line: bool = True) -> str:
    """Figure title: scenario, factor, guidance, samples, seed, ranges."""
    first = f"{summary['scenario']}: {summary['factor']} campaign, {guidance_label(summary)}"
    second = (
        f"{int(summary['samples']):,} samples, seed {summary['seed']}, {format_ranges(summary)}"
    )
    return f"{first}\n{second}" if multi_line else f"{first}; {second}"


def describe_campaign(summary: Mapping[str, Any]) -> str:
    """One paragraph: samples, failures, failure fraction, tolerance limit or window, wall time."""
    factor = str(summary["factor"])
    n, failures = int(summary["samples"]), int(summary["failures"])
    fraction = float(summary["failure_fraction"])
    nominal = summary.get("nominal") or {}
    nominal_text = f", {nominal['formulation']} nominal N = {nominal['order']}" if nominal else ""
    out = [
        f"{summary['scenario']}, {factor} campaign ({guidance_label(summary)}"
        f"{nominal_text}; {format_ranges(summary)}; seed {summary['seed']}): "
        f"{failures:,} of {n:,} samples failed (CMG saturation), failure fraction "
        f"{fraction:.3f} ({100.0 * fraction:.1f} %)."
    ]
    if factor == "window" and isinstance(summary.get("window"), dict):
        w = summary["window"]
        out.append(
            f"Uncertainty window: {float(w['attitude_deg']):#.3g} deg × "
            f"{float(w['rate_mdeg_s']):#.3g} mdeg/s (attitude-error × rate-error magnitude; "
            "the largest-area failure-free box from the origin)."
        )
        limits = summary.get("tolerance_limit") or {}
        if {"attitude_deg", "rate_mdeg_s"} <= set(limits):
            out.append(
                f"Smallest failing magnitudes: attitude {format_tolerance(summary, 'attitude_deg')}"
                f", rate {format_tolerance(summary, 'rate_mdeg_s')}."
            )
        sides = _window_sides_at_range(w)
        if sides:
            out.append(
                f"Its {' and '.join(sides)} touches the sampled range, so the window may be "
                "larger: widen that --range to find out."
            )
    else:
        column = MAGNITUDE[factor][0]
        entry = (summary.get("tolerance_limit") or {}).get(column) or {}
        what = magnitude_label(column)
        if entry.get("value") is None:
            out.append("Tolerance limit: none (no sample).")
        elif entry.get("bounded"):
            out.append(
                f"Tolerance limit: {format_tolerance(summary, column)} ({what}; "
                "no sample below it failed)."
            )
        else:
            largest = f"{_num(float(entry['value']))} {magnitude_unit_of(summary, column)}"
            out.append(
                f"Tolerance limit: no failure, so above the largest magnitude sampled, "
                f"{largest.rstrip()} ({what})."
            )
    peak = summary.get("peak_momentum_pct_max")
    if peak is not None and math.isfinite(float(peak)):
        out.append(f"Peak |h| up to {float(peak):.1f} % of h_sat.")
    computed = int(summary.get("chunks_computed", 0))
    reused = int(summary.get("chunks_reused", 0))
    out.append(
        f"Wall time {float(summary['wall_time_s']):.2f} s ({computed} chunk"
        f"{'' if computed == 1 else 's'} computed, {reused} reused from the store)."
    )
    oracle = summary.get("oracle")
    if isinstance(oracle, Mapping):
        out.append(
            f"Oracle (docs/method.md §11): {int(oracle['unrecoverable'])} of the "
            f"{int(summary['failures'])} failed samples unrecoverable "
            f"({int(oracle['proved'])} proved, {int(oracle['undecided'])} undecided), "
            f"the others could have been flown ({oracle.get('file', 'oracle.csv')})."
        )
    return " ".join(out)


# ---------------------------------------------------------------------------
# writer


@dataclass(frozen=True)
class CampaignFiles:
    """Where a campaign was written, and its final ``campaign.json`` content."""

    json: Path
    samples: Path
    store: Path
    figures: dict[str, Path]
    summary: dict[str, Any]


def campaign_paths(out_dir: str | os.PathLike[str]) -> list[Path]:
    """Every entry a campaign owns in ``out_dir`` (either figure: the factor picks one)."""
    out = Path(out_dir)
    return [
        out / CAMPAIGN_JSON,
        out / CAMPAIGN_SAMPLES,
        out / CAMPAIGN_STORE,
        out / "oracle.csv",  # zpm.campaign.oracle.ORACLE_CSV (--oracle)
        *(out / name for name in figures.CAMPAIGN_FIGURES.values()),
    ]


def write_campaign(
    out_dir: str | os.PathLike[str],
    scenario: Scenario,
    solution: Solution,
    result: Any,
    *,
    guidance: str | None = None,
) -> CampaignFiles:
    """Write the figure of a finished campaign ``result`` (a
    :class:`zpm.campaign.runner.CampaignResult`) into ``out_dir`` and rewrite
    its ``campaign.json`` with units and the figure's name (atomically).
    ``guidance``: the campaign's guidance mode if its summary does not name it
    (default ``open``).
    """
    out = Path(out_dir)
    base = campaign_json(result.summary, scenario, solution, guidance=guidance)
    factor = str(base["factor"])
    magnitude = MAGNITUDE[factor][0]
    figs = figures.campaign_figures(
        [("", result.columns)],
        out,
        factor=factor,
        magnitude=magnitude,
        magnitude_label=magnitude_label(magnitude),
        unit=magnitude_unit(magnitude, scenario),
        title=campaign_title(base),
        h_max_pct=float(base["h_max_pct"]),
    )
    data = campaign_json(result.summary, scenario, solution, figure_files=figs, guidance=guidance)
    text = json.dumps(data, indent=2, allow_nan=False) + "\n"
    return CampaignFiles(
        json=atomic_write_text(out / CAMPAIGN_JSON, text),
        samples=out / CAMPAIGN_SAMPLES,
        store=out / CAMPAIGN_STORE,
        figures=figs,
        summary=data,
    )
