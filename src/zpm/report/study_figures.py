"""Figures of a corrected robustness study (method.md §8; :mod:`zpm.study`), as Matplotlib figures.

Every function takes the study's JSON dict (``study.json``, the output of
:meth:`zpm.study.StudyResult.to_json`) and the per-sample columns of its
campaigns (campaign key -> column name -> (samples,) array, names as in
:data:`zpm.campaign.evaluate.COLUMNS`; :attr:`zpm.study.StudyResult.columns`
or :func:`zpm.report.study_html.load_study`), and returns
:class:`matplotlib.figure.Figure` objects on the Agg canvas (no pyplot state:
nothing to close, safe without a display).

* :func:`plot_factor_peak_momentum` — one single factor (attitude, rate,
  momentum, inertia ±5 %, inertia ±10 %, bias): peak |h| in % of h_sat
  against the perturbation magnitude, open loop, NOC and MPC overlaid, each
  mode's tolerance limit a vertical line in its colour;
* :func:`plot_window_maps` — the coupled attitude-and-rate campaign, one
  success/failure panel per mode with its uncertainty window;
* :func:`plot_failure_summary` — failed samples (%) of every campaign.

The statistics drawn (tolerance limits, windows, failure counts) are the
numbers of ``study.json``, so a figure and the report's table always agree.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.colors import to_rgb
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle
from numpy.typing import ArrayLike

from zpm.campaign.evaluate import MAGNITUDE
from zpm.files import atomic_write_bytes
from zpm.modes import LABELS
from zpm.report import plotting
from zpm.types import FloatArray

__all__ = [
    "FAILURE_SUMMARY",
    "MODE_LABELS",
    "WINDOW_GROUP",
    "AxisSpec",
    "axis_spec",
    "campaign_key",
    "figure_png",
    "group_label",
    "plot_factor_peak_momentum",
    "plot_failure_summary",
    "plot_window_maps",
    "pretty_unit",
    "save_study_figures",
    "single_factor_groups",
    "study_figure_pngs",
    "study_figures",
    "study_groups",
    "study_modes",
]

Columns = Mapping[str, Mapping[str, ArrayLike]]

#: guidance mode -> its name in figures and text
MODE_LABELS: Mapping[str, str] = LABELS
#: the group (campaign key without its mode) of the coupled attitude-and-rate campaign
WINDOW_GROUP = "window"
#: figure key of :func:`plot_failure_summary` in :func:`study_figures`
FAILURE_SUMMARY = "failures"

# mode -> (colour, success marker, failure marker, tolerance-line style).  Failures are
# line markers (x, +, tri) so that the same sample failing in two modes stays legible.
_MODE_STYLE: Mapping[str, tuple[str, str, str, Any]] = {
    "open": ("tab:blue", "o", "x", "-"),
    "noc": ("tab:orange", "s", "+", (0, (5, 2))),
    "mpc": ("tab:green", "^", "1", (0, (1, 1.5))),
    "reopt": ("tab:purple", "D", "2", (0, (3, 1, 1, 1))),
}
_OTHER_STYLE = ("tab:gray", "v", "3", "-.")
_DPI = 110
_PEAK_FIGSIZE = (8.0, 6.4)
_PANEL_SIZE = (4.3, 4.6)


def pretty_unit(unit: str) -> str:
    """A unit for display: ``ft*lbf*s`` -> ``ft·lbf·s``."""
    return unit.replace("*", "·")


def campaign_key(group: str, mode: str) -> str:
    """The campaign key (``study.json`` and directory name) of ``group`` flown with ``mode``."""
    return f"{group}-{mode}"


def study_modes(study: Mapping[str, Any]) -> tuple[str, ...]:
    """Guidance modes of the study, in the order they were flown."""
    modes = study.get("settings", {}).get("modes")
    if modes:
        return tuple(str(m) for m in modes)
    seen: list[str] = []
    for summary in study["campaigns"].values():
        mode = str(summary.get("guidance") or "open")
        if mode not in seen:
            seen.append(mode)
    return tuple(seen)


def _group_of(key: str, summary: Mapping[str, Any]) -> str:
    mode = str(summary.get("guidance") or "open")
    suffix = f"-{mode}"
    return key[: -len(suffix)] if key.endswith(suffix) else key


def study_groups(study: Mapping[str, Any]) -> list[str]:
    """Campaign groups (factor and range, e.g. ``attitude``, ``inertia05``) in run order."""
    groups: list[str] = []
    for key, summary in study["campaigns"].items():
        group = _group_of(key, summary)
        if group not in groups:
            groups.append(group)
    return groups


def _group_campaigns(study: Mapping[str, Any], group: str) -> dict[str, Mapping[str, Any]]:
    """The campaign summary of each mode of ``group`` present in the study, by mode."""
    out: dict[str, Mapping[str, Any]] = {}
    for mode in study_modes(study):
        summary = study["campaigns"].get(campaign_key(group, mode))
        if summary is not None:
            out[mode] = summary
    return out


def _group_factor(study: Mapping[str, Any], group: str) -> str:
    campaigns = _group_campaigns(study, group)
    if not campaigns:
        raise KeyError(f"study has no campaign of group {group!r}")
    return str(next(iter(campaigns.values()))["factor"])


def single_factor_groups(study: Mapping[str, Any]) -> list[str]:
    """The groups plotted as peak momentum against magnitude (all but the window)."""
    return [g for g in study_groups(study) if _group_factor(study, g) != WINDOW_GROUP]


def group_label(study: Mapping[str, Any], group: str) -> str:
    """A reader's name for a group: ``initial attitude``, ``plant inertia ±5 %``, ..."""
    factor = _group_factor(study, group)
    summary = next(iter(_group_campaigns(study, group).values()))
    ranges = summary.get("ranges") or {}
    if factor == "inertia" and "inertia_frac" in ranges:
        return f"plant inertia ±{100.0 * float(ranges['inertia_frac']):g} %"
    return {
        "attitude": "initial attitude",
        "rate": "initial body rate",
        "momentum": "initial CMG momentum",
        "window": "initial attitude and rate (coupled)",
        "inertia": "plant inertia",
        "bias": "constant bias torque",
    }.get(factor, str(summary.get("label") or factor))


@dataclass(frozen=True)
class AxisSpec:
    """How a magnitude column is shown: ``value_shown = scale * column``, in ``unit``."""

    column: str
    label: str
    unit: str
    scale: float = 1.0

    def text(self, value: float) -> str:
        """``value`` (in the column's own unit) as shown, with its unit."""
        shown = self.scale * value
        number = f"{shown:,.0f}" if abs(shown) >= 100.0 else f"{shown:.3g}"
        return f"{number} {self.unit}"


def axis_spec(study: Mapping[str, Any], factor: str) -> AxisSpec:
    """The magnitude axis of one ``factor`` (method.md §8: principal angle, Euclidean norms)."""
    units = study.get("settings", {}).get("units", {})
    momentum = pretty_unit(str(units.get("momentum", "momentum unit")))
    torque = pretty_unit(str(units.get("torque", "torque unit")))
    column = MAGNITUDE[factor][0]
    return {
        "attitude": AxisSpec(column, "attitude perturbation, principal angle", "deg"),
        "rate": AxisSpec(column, "body-rate perturbation, norm", "mdeg/s"),
        "momentum": AxisSpec(column, "CMG momentum perturbation, norm", momentum),
        "inertia": AxisSpec(column, "inertia error, largest relative element error", "%", 100.0),
        "bias": AxisSpec(column, "bias torque, norm", torque),
    }.get(factor, AxisSpec(column, column, ""))


def _style(mode: str) -> tuple[str, str, str, Any]:
    return _MODE_STYLE.get(mode, _OTHER_STYLE)


def _mode_label(mode: str) -> str:
    return MODE_LABELS.get(mode, mode)


def _column(columns: Columns, key: str, name: str) -> FloatArray | None:
    cols = columns.get(key)
    if cols is None or name not in cols:
        return None
    return np.asarray(cols[name], dtype=float)


def _h_max_pct(study: Mapping[str, Any]) -> float | None:
    nominal = study.get("nominal", {})
    h_max, h_sat = nominal.get("h_max"), nominal.get("h_sat")
    if h_max is None or not h_sat:
        return None
    return 100.0 * float(h_max) / float(h_sat)


def plot_factor_peak_momentum(study: Mapping[str, Any], columns: Columns, group: str) -> Figure:
    """Peak CMG momentum (% of h_sat) against the perturbation magnitude of one single factor.

    One series per guidance mode (open loop, NOC, MPC: colour and marker),
    on the same samples.  Failures (saturated, peak = 100 %) are line
    markers (x, +, tri) in their mode's colour; each mode's tolerance limit
    (``study.json``: the smallest failing magnitude, or, *not bounded*, the
    largest magnitude sampled when nothing failed) is a vertical line in the
    mode's colour.  The 100 % line is h_sat (capacity, solid); h_max, the
    design bound of the nominal, is dashed.
    """
    factor = _group_factor(study, group)
    if factor == WINDOW_GROUP:
        raise ValueError("the window campaign is plotted by plot_window_maps")
    spec = axis_spec(study, factor)
    campaigns = _group_campaigns(study, group)
    fig, ax = plotting.single_axes(
        _PEAK_FIGSIZE, f"{study['scenario']}: {group_label(study, group)} — peak CMG momentum"
    )
    lowest, widest = 100.0, 0.0
    for mode, summary in campaigns.items():
        key = campaign_key(group, mode)
        colour, marker, fail_marker, line = _style(mode)
        label = _mode_label(mode)
        x = _column(columns, key, spec.column)
        pct = _column(columns, key, "peak_momentum_pct")
        sat = _column(columns, key, "saturated")
        if x is not None and pct is not None and sat is not None:
            x = spec.scale * x
            plotting.plot_outcomes(
                ax,
                x,
                pct,
                sat > 0.5,
                ok=(
                    marker,
                    {"linestyle": "none", "color": colour, "markersize": 3.6, "alpha": 0.65},
                ),
                failed=(
                    fail_marker,
                    {
                        "linestyle": "none",
                        "color": colour,
                        "markersize": 9.0,
                        "markeredgewidth": 1.8,
                        "zorder": 4,
                    },
                ),
                prefix=f"{label}: ",
            )
            if pct.size:
                lowest = min(lowest, float(np.nanmin(pct)))
                widest = max(widest, float(np.nanmax(x)))
        limit = summary.get("tolerance_limit", {}).get(spec.column)
        if limit and limit.get("value") is not None:
            value = float(limit["value"])
            text = (
                f"tolerance limit {spec.text(value)}"
                if limit.get("bounded")
                else f"no failure up to {spec.text(value)} (not bounded)"
            )
            ax.axvline(
                spec.scale * value,
                color=colour,
                linestyle=line,
                linewidth=2.0 if limit.get("bounded") else 1.3,
                alpha=1.0 if limit.get("bounded") else 0.7,
                label=f"{label}: {text}",
            )
            widest = max(widest, spec.scale * value)
    plotting.peak_pct_axis(
        ax,
        lowest,
        _h_max_pct(study),
        h_sat_colour="firebrick",
        h_sat_width=1.2,
        h_max_width=1.3,
    )
    ax.set_xlim(0.0, 1.04 * widest if widest > 0.0 else None)
    ax.set_xlabel(f"{spec.label} ({spec.unit})")
    fig.legend(loc="outside lower center", ncols=2, fontsize="small")
    return fig


def plot_window_maps(
    study: Mapping[str, Any], columns: Columns, group: str = WINDOW_GROUP
) -> Figure:
    """Success/failure maps of the coupled campaign, one panel per mode, shared axes.

    Horizontal: attitude-error magnitude (principal angle, deg); vertical:
    rate-error magnitude (norm, mdeg/s).  Successes are dots in the mode's
    colour, failures red crosses.  The uncertainty window of ``study.json``
    (the largest-area failure-free box ``[0, a] × [0, r]``) is drawn from
    the origin with its size in the legend; the sampled range (dashed) and a
    note when a side of the window is set by it rather than by a failure
    (the window may then be larger).
    """
    campaigns = _group_campaigns(study, group)
    if not campaigns:
        raise KeyError(f"study has no campaign of group {group!r}")
    n = len(campaigns)
    fig = Figure(figsize=(_PANEL_SIZE[0] * n + 0.4, _PANEL_SIZE[1]), layout="constrained")
    axes: Sequence[Axes] = fig.subplots(1, n, sharex=True, sharey=True, squeeze=False)[0]
    fig.suptitle(f"{study['scenario']}: uncertainty window — attitude and rate errors together")
    top_a, top_r = 0.0, 0.0
    for ax, (mode, summary) in zip(axes, campaigns.items(), strict=True):
        key = campaign_key(group, mode)
        colour = _style(mode)[0]
        a = _column(columns, key, "attitude_deg")
        r = _column(columns, key, "rate_mdeg_s")
        sat = _column(columns, key, "saturated")
        if a is not None and r is not None and sat is not None:
            plotting.plot_outcomes(
                ax,
                a,
                r,
                sat > 0.5,
                ok=("o", {"color": colour, "markersize": 3.2, "alpha": 0.7}),
                failed=("x", {"color": "red", "markersize": 6.0, "markeredgewidth": 1.5}),
            )
        w = summary.get("window") or {}
        ranges = summary.get("ranges") or {}
        range_a = float(ranges.get("attitude_deg", w.get("sampled_attitude_max_deg", 0.0)))
        range_r = float(ranges.get("rate_mdeg_s", w.get("sampled_rate_max_mdeg_s", 0.0)))
        if range_a > 0.0 and range_r > 0.0:
            ax.add_patch(
                Rectangle(
                    (0.0, 0.0),
                    range_a,
                    range_r,
                    fill=False,
                    edgecolor="0.45",
                    linestyle=(0, (4, 3)),
                    linewidth=1.0,
                    label=f"sampled range {range_a:g} deg × {range_r:g} mdeg/s",
                )
            )
        top_a, top_r = max(top_a, range_a), max(top_r, range_r)
        if w:
            wa, wr = float(w["attitude_deg"]), float(w["rate_mdeg_s"])
            ax.add_patch(
                Rectangle(
                    (0.0, 0.0),
                    wa,
                    wr,
                    facecolor=(*to_rgb(colour), 0.18),
                    edgecolor="black",
                    linewidth=2.0,
                    zorder=3,
                    label=f"window {wa:#.3g} deg × {wr:#.3g} mdeg/s",
                )
            )
            if w.get("touches_range"):
                ax.text(
                    0.98,
                    0.98,
                    "window touches the sampled range:\nit may be larger",
                    transform=ax.transAxes,
                    ha="right",
                    va="top",
                    fontsize="small",
                    bbox={"facecolor": "white", "edgecolor": "0.6", "alpha": 0.9},
                    zorder=5,
                )
            top_a = max(top_a, float(w.get("sampled_attitude_max_deg", 0.0)))
            top_r = max(top_r, float(w.get("sampled_rate_max_mdeg_s", 0.0)))
        failures, samples = summary.get("failures"), summary.get("samples")
        ax.set_title(f"{_mode_label(mode)} — {failures}/{samples} failed", fontsize="medium")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.15), fontsize="small", ncols=1)
    axes[0].set_xlim(0.0, 1.04 * top_a if top_a > 0.0 else None)
    axes[0].set_ylim(0.0, 1.04 * top_r if top_r > 0.0 else None)
    axes[0].set_ylabel("rate-error magnitude, norm (mdeg/s)")
    for ax in axes:
        ax.set_xlabel("attitude-error magnitude, principal angle (deg)")
    return fig


def plot_failure_summary(study: Mapping[str, Any]) -> Figure:
    """Failed samples (% of the campaign) of every campaign, grouped by factor, bars by mode."""
    groups = study_groups(study)
    modes = study_modes(study)
    fig, ax = plotting.single_axes(
        (max(7.0, 1.25 * len(groups) + 2.0), 4.8),
        f"{study['scenario']}: failed samples by campaign and guidance",
    )
    width = 0.8 / max(len(modes), 1)
    centres = np.arange(len(groups), dtype=float)
    for k, mode in enumerate(modes):
        colour = _style(mode)[0]
        heights, counts = [], []
        for group in groups:
            summary = study["campaigns"].get(campaign_key(group, mode))
            if summary is None:
                heights.append(np.nan)
                counts.append("")
                continue
            heights.append(100.0 * float(summary["failure_fraction"]))
            counts.append(f"{summary['failures']}")
        xs = centres + (k - (len(modes) - 1) / 2.0) * width
        bars = ax.bar(xs, heights, width=0.95 * width, color=colour, label=_mode_label(mode))
        ax.bar_label(bars, labels=counts, fontsize="x-small", padding=1.5)
    ax.set_xticks(centres, [_short_group_label(study, g) for g in groups])
    ax.set_ylabel("failed samples (%)")
    ax.set_ylim(0.0, 108.0)
    ax.grid(True, axis="y", alpha=0.3)
    ax.legend(loc="upper left", fontsize="small", title="numbers: failed samples")
    return fig


def _short_group_label(study: Mapping[str, Any], group: str) -> str:
    factor = _group_factor(study, group)
    if factor == "inertia":
        return group_label(study, group).replace("plant ", "")
    return {"window": "window\n(att. + rate)", "momentum": "CMG momentum"}.get(factor, factor)


def study_figures(study: Mapping[str, Any], columns: Columns) -> dict[str, Figure]:
    """Every figure of the study, in report order.

    Keys: ``peak-<group>`` for each single factor (:func:`single_factor_groups`),
    ``window`` (:func:`plot_window_maps`, when the study has the coupled
    campaign), ``failures`` (:func:`plot_failure_summary`).
    """
    figs: dict[str, Figure] = {}
    for group in single_factor_groups(study):
        figs[f"peak-{group}"] = plot_factor_peak_momentum(study, columns, group)
    if WINDOW_GROUP in study_groups(study):
        figs[WINDOW_GROUP] = plot_window_maps(study, columns, WINDOW_GROUP)
    figs[FAILURE_SUMMARY] = plot_failure_summary(study)
    return figs


def figure_png(fig: Figure, dpi: int = _DPI) -> bytes:
    """``fig`` rendered as PNG bytes."""
    return plotting.figure_png(fig, dpi)


def study_figure_pngs(
    study: Mapping[str, Any], columns: Columns, dpi: int = _DPI
) -> dict[str, bytes]:
    """:func:`study_figures` rendered as PNG bytes (same keys)."""
    return {key: figure_png(fig, dpi) for key, fig in study_figures(study, columns).items()}


def save_study_figures(
    study: Mapping[str, Any],
    columns: Columns,
    out_dir: str | os.PathLike[str],
    dpi: int = _DPI,
) -> dict[str, Path]:
    """Write :func:`study_figures` as ``out_dir/<key>.png`` (atomically); key -> path."""
    out = Path(out_dir)
    return {
        key: atomic_write_bytes(out / f"{key}.png", png)
        for key, png in study_figure_pngs(study, columns, dpi).items()
    }
