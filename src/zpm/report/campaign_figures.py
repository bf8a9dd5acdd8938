"""Figures of robustness campaigns (docs/method.md §8; PNG, headless).

Campaign figures take a list of *series*, ``(label, columns)`` pairs where
``columns`` are a campaign's per-sample columns
(:data:`zpm.campaign.evaluate.COLUMNS`), so that several guidance modes
(open loop, NOC, MPC) flown on the same samples can share one set of axes.
Their statistics (tolerance limit, uncertainty window) are computed here
with :mod:`zpm.campaign.analysis`, the same functions that fill
``campaign.json``.  Built on :class:`matplotlib.figure.Figure` directly and
written atomically, as :mod:`zpm.report.figures`.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.colors import to_rgb
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle
from numpy.typing import ArrayLike, NDArray

from zpm.campaign import analysis
from zpm.report.figures import DPI
from zpm.report.plotting import peak_pct_axis, plot_outcomes, save_png, single_axes
from zpm.types import FloatArray

__all__ = [
    "CAMPAIGN_FIGURES",
    "Series",
    "campaign_figures",
    "plot_campaign_window",
    "plot_peak_momentum",
]


#: figure key -> file name, for :func:`campaign_figures` (one of them per campaign)
CAMPAIGN_FIGURES: Mapping[str, str] = {
    "peak_momentum": "peak-momentum.png",
    "window": "window.png",
}

#: One campaign's results on a figure: a legend label (e.g. a guidance mode)
#: and its per-sample columns (column name -> (samples,) array).
Series = tuple[str, Mapping[str, ArrayLike]]


def _save(fig: Figure, path: str | os.PathLike[str]) -> Path:
    return save_png(fig, path, DPI)


_SERIES_COLOURS = ("tab:blue", "tab:green", "tab:purple", "tab:orange", "tab:brown", "tab:cyan")
_CAMPAIGN_FIGSIZE = (8.0, 6.0)


def _series_arrays(
    series: Sequence[Series], names: Sequence[str]
) -> list[tuple[str, dict[str, FloatArray]]]:
    """Check ``series`` and return its needed columns as float arrays of one length each."""
    if not series:
        raise ValueError("campaign figure: no series to plot")
    out = []
    for label, columns in series:
        missing = [n for n in names if n not in columns]
        if missing:
            raise ValueError(f"campaign figure: series {label!r} has no column {missing[0]!r}")
        arrays = {n: np.asarray(columns[n], dtype=float).ravel() for n in names}
        if len({a.size for a in arrays.values()}) != 1:
            raise ValueError(f"campaign figure: columns of series {label!r} differ in length")
        out.append((label, arrays))
    return out


def _series_style(k: int, count: int) -> tuple[str, str]:
    """(colour of the successes, colour of the failures) of series ``k`` of ``count``."""
    colour = _SERIES_COLOURS[k % len(_SERIES_COLOURS)]
    # one series: failures in red; several: each in its own colour (marker 'x' either way)
    return colour, ("red" if count == 1 else colour)


def _fmt(value: float) -> str:
    return f"{value:,.0f}" if abs(value) >= 100.0 else f"{value:.3g}"


def _plot_outcomes(
    ax: Axes,
    x: FloatArray,
    y: FloatArray,
    bad: NDArray[np.bool_],
    colour: Any,
    fail_colour: Any,
    prefix: str,
) -> None:
    """Successes as dots, failures (saturated samples) as crosses, with their counts."""
    plot_outcomes(
        ax,
        x,
        y,
        bad,
        ok=("o", {"color": colour, "markersize": 3.0, "alpha": 0.7}),
        failed=("x", {"color": fail_colour, "markersize": 5.5}),
        prefix=prefix,
    )


def plot_peak_momentum(
    series: Sequence[Series],
    path: str | os.PathLike[str],
    *,
    magnitude: str,
    magnitude_label: str,
    unit: str,
    title: str,
    h_max_pct: float | None = None,
) -> Path:
    """Peak CMG momentum (% of h_sat) of every sample against its perturbation magnitude.

    ``magnitude`` is the column on the horizontal axis (e.g. ``attitude_deg``,
    the principal angle of the attitude perturbation), ``magnitude_label``
    its axis label without the unit, ``unit`` its unit.  Successes are dots,
    failures (saturated, plotted at 100 %) crosses — red for a single series;
    each series' tolerance limit (smallest failing magnitude,
    :func:`zpm.campaign.analysis.tolerance_limit`) is a vertical line.  The
    100 % line is h_sat (capacity); ``h_max_pct`` (the design bound as % of
    h_sat) is drawn dashed when given.
    """
    data = _series_arrays(series, (magnitude, "peak_momentum_pct", "saturated"))
    fig, ax = single_axes(_CAMPAIGN_FIGSIZE, title)
    lowest = 100.0
    for k, (label, cols) in enumerate(data):
        colour, fail_colour = _series_style(k, len(data))
        x, pct, bad = cols[magnitude], cols["peak_momentum_pct"], cols["saturated"] > 0.5
        prefix = f"{label}: " if label else ""
        _plot_outcomes(ax, x, pct, bad, colour, fail_colour, prefix)
        limit = analysis.tolerance_limit(x, bad)
        if limit["value"] is not None:
            value = float(limit["value"])
            text = (
                f"tolerance limit {_fmt(value)} {unit}"
                if limit["bounded"]
                else f"no failure up to {_fmt(value)} {unit}"
            )
            ax.axvline(
                value,
                color="black" if len(data) == 1 else colour,
                linestyle=":" if limit["bounded"] else (0, (1, 4)),
                linewidth=1.5,
                label=f"{prefix}{text}",
            )
        if pct.size:
            lowest = min(lowest, float(np.nanmin(pct)))
    peak_pct_axis(ax, lowest, h_max_pct, h_sat_colour="red", h_sat_width=1.0, h_max_width=1.2)
    ax.set_xlim(left=0.0)
    ax.set_xlabel(f"{magnitude_label} ({unit})")
    ax.legend(loc="lower left", fontsize="small")
    return _save(fig, path)


def plot_campaign_window(
    series: Sequence[Series],
    path: str | os.PathLike[str],
    *,
    title: str,
) -> Path:
    """Success/failure map over (attitude-error magnitude, rate-error magnitude), with the window.

    Horizontal axis: ``attitude_deg`` (principal angle of the attitude
    perturbation, deg); vertical: ``rate_mdeg_s`` (norm of the body-rate
    perturbation, mdeg/s).  Successes are dots, failures crosses (red for a
    single series).  The uncertainty window of each series
    (:func:`zpm.campaign.analysis.uncertainty_window`: the largest-area box
    ``[0, a] × [0, r]`` with no failure inside) is drawn from the origin,
    its size in the legend, with a note when a side is set by the sampled
    range rather than by a failure (the window may then be larger).
    """
    data = _series_arrays(series, ("attitude_deg", "rate_mdeg_s", "saturated"))
    fig, ax = single_axes(_CAMPAIGN_FIGSIZE, title)
    top = 0.0
    for k, (label, cols) in enumerate(data):
        colour, fail_colour = _series_style(k, len(data))
        a, r, bad = cols["attitude_deg"], cols["rate_mdeg_s"], cols["saturated"] > 0.5
        prefix = f"{label}: " if label else ""
        _plot_outcomes(ax, a, r, bad, colour, fail_colour, prefix)
        w = analysis.uncertainty_window(a, r, bad)
        note = " — touches the sampled range, may be larger" if w["touches_range"] else ""
        ax.add_patch(
            Rectangle(
                (0.0, 0.0),
                w["attitude_deg"],
                w["rate_mdeg_s"],
                fill=True,
                facecolor=(*to_rgb(colour), 0.12),
                edgecolor=colour if len(data) > 1 else "black",
                linewidth=1.8,
                label=(
                    f"{prefix}window {w['attitude_deg']:#.3g} deg × "
                    f"{w['rate_mdeg_s']:#.3g} mdeg/s{note}"
                ),
            )
        )
        top = max(top, w["sampled_rate_max_mdeg_s"])
    ax.set_xlim(left=0.0)
    ax.set_ylim(0.0, 1.05 * top if top > 0.0 else None)
    ax.set_xlabel("attitude perturbation, principal angle (deg)")
    ax.set_ylabel("body-rate perturbation, norm (mdeg/s)")
    ax.grid(True, alpha=0.3)
    # below the axes: the map fills its whole area
    fig.legend(loc="outside lower center", ncols=2, fontsize="small")
    return _save(fig, path)


def campaign_figures(
    series: Sequence[Series],
    out_dir: str | os.PathLike[str],
    *,
    factor: str,
    magnitude: str,
    magnitude_label: str,
    unit: str,
    title: str,
    h_max_pct: float | None = None,
) -> dict[str, Path]:
    """The figure of one campaign factor (:data:`CAMPAIGN_FIGURES`) written into ``out_dir``:
    ``window.png`` for the coupled ``window`` factor, else ``peak-momentum.png``
    (:func:`plot_peak_momentum` over ``magnitude``).
    """
    out = Path(out_dir)
    if factor == "window":
        return {
            "window": plot_campaign_window(series, out / CAMPAIGN_FIGURES["window"], title=title)
        }
    return {
        "peak_momentum": plot_peak_momentum(
            series,
            out / CAMPAIGN_FIGURES["peak_momentum"],
            magnitude=magnitude,
            magnitude_label=magnitude_label,
            unit=unit,
            title=title,
            h_max_pct=h_max_pct,
        )
    }
