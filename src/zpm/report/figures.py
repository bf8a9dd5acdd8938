"""Report figures of a nominal maneuver, of its flight and of robustness campaigns (PNG, headless).

Nominal figures show the LGL solution as it is: markers at the nodes and
the barycentric interpolant (SPEC §4) drawn between them, so that a reader
sees both what the NLP constrains (the nodes) and what is flown (the
interpolant, sampled by the command generator).  Flight figures overlay the
simulated plant history on the optimised one.

Angles are the YPR Euler angles (SPEC §1) in degrees, rates the body
inertial rates in mdeg/s, momentum in the scenario's unit.  Figures are
built on :class:`matplotlib.figure.Figure` directly (the Agg canvas, no
pyplot state: nothing to close, safe without a display) and written
atomically.

Campaign figures (SPEC §8) take a list of *series*, ``(label, columns)``
pairs where ``columns`` are a campaign's per-sample columns
(:data:`zpm.campaign.evaluate.COLUMNS`), so that several guidance modes
(open loop, NOC, MPC) flown on the same samples can share one set of axes.
Their statistics (tolerance limit, uncertainty window) are computed here
with :mod:`zpm.campaign.analysis`, the same functions that fill
``campaign.json``.
"""

from __future__ import annotations

import io
import os
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # headless: never try to open a window (no pyplot is used anyway)

import numpy as np  # noqa: E402
from matplotlib.axes import Axes  # noqa: E402
from matplotlib.colors import to_rgb  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.patches import Rectangle  # noqa: E402
from numpy.typing import ArrayLike, NDArray  # noqa: E402

from zpm import attitude  # noqa: E402
from zpm.campaign import analysis  # noqa: E402
from zpm.report.files import atomic_write_bytes  # noqa: E402

__all__ = [
    "CAMPAIGN_FIGURES",
    "FLIGHT_FIGURES",
    "NOMINAL_FIGURES",
    "Series",
    "campaign_figures",
    "flight_figures",
    "nominal_figures",
    "plot_campaign_window",
    "plot_flight_euler",
    "plot_flight_momentum",
    "plot_flight_rates",
    "plot_nominal_euler",
    "plot_nominal_momentum",
    "plot_nominal_rates",
    "plot_peak_momentum",
]

FloatArray = NDArray[np.float64]

#: figure key -> file name, for :func:`nominal_figures`
NOMINAL_FIGURES: Mapping[str, str] = {
    "euler": "euler.png",
    "rates": "rates.png",
    "momentum": "momentum.png",
}
#: figure key -> file name, for :func:`flight_figures`
FLIGHT_FIGURES: Mapping[str, str] = {
    "euler": "flight-euler.png",
    "rates": "flight-rates.png",
    "momentum": "flight-momentum.png",
}
#: figure key -> file name, for :func:`campaign_figures` (one of them per campaign)
CAMPAIGN_FIGURES: Mapping[str, str] = {
    "peak_momentum": "peak-momentum.png",
    "window": "window.png",
}

#: One campaign's results on a figure: a legend label (e.g. a guidance mode)
#: and its per-sample columns (column name -> (samples,) array).
Series = tuple[str, Mapping[str, ArrayLike]]

_AXES = ("x", "y", "z")
_EULER_NAMES = ("roll", "pitch", "yaw")
_COLOURS = ("tab:blue", "tab:orange", "tab:green")
_FIGSIZE = (8.0, 7.5)
_DPI = 120
_SAMPLES_PER_ORDER = 20
_MIN_SAMPLES = 400


# ---------------------------------------------------------------------------
# helpers


def _dense_times(solution: Any) -> FloatArray:
    """Sampling times for the interpolant, including the nodes themselves."""
    count = max(_MIN_SAMPLES, _SAMPLES_PER_ORDER * int(solution.order) + 1)
    dense = np.linspace(float(solution.t0), float(solution.tf), count)
    return np.union1d(dense, np.asarray(solution.times, dtype=float))


def _euler_deg(quaternions: FloatArray) -> FloatArray:
    """(K, 3) YPR Euler angles (roll, pitch, yaw) in degrees, unwrapped along K."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # SciPy's gimbal-lock warning
        euler = attitude.to_euler(np.asarray(quaternions, dtype=float))
    return np.degrees(np.unwrap(np.atleast_2d(euler), axis=0))


def _align_deg(series: FloatArray, reference: FloatArray) -> FloatArray:
    """Shift each column of ``series`` by whole turns so that it starts nearest ``reference``."""
    turns = np.round((reference - series[0]) / 360.0)
    return series + 360.0 * turns


def _mdeg_s(rates: FloatArray) -> FloatArray:
    return np.degrees(np.asarray(rates, dtype=float)) * 1e3


def _node_indices(dense: FloatArray, nodes: FloatArray) -> NDArray[np.intp]:
    return np.searchsorted(dense, nodes).clip(0, dense.size - 1)


def _save(fig: Figure, path: str | os.PathLike[str]) -> Path:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=_DPI)
    return atomic_write_bytes(path, buf.getvalue())


def _new_figure(rows: int, title: str) -> tuple[Figure, list[Axes]]:
    fig = Figure(figsize=_FIGSIZE, layout="constrained")
    axes = fig.subplots(rows, 1, sharex=True, squeeze=False)[:, 0].tolist()
    fig.suptitle(title)
    return fig, axes


def _finish(axes: list[Axes], time_unit: str, t0: float, tf: float) -> None:
    for ax in axes:
        ax.grid(True, alpha=0.3)
        ax.set_xlim(t0, tf)
    axes[-1].set_xlabel(f"time ({time_unit})")


def _mark_saturation(axes: list[Axes], saturation_time: float | None, time_unit: str) -> None:
    if saturation_time is None:
        return
    for ax in axes:
        ax.axvline(
            saturation_time,
            color="red",
            linestyle=":",
            linewidth=1.5,
            label=f"CMG saturation, t = {saturation_time:.0f} {time_unit}",
        )


def _nominal_label(solution: Any) -> str:
    return f"{solution.formulation}, N = {solution.order}"


# ---------------------------------------------------------------------------
# nominal


def plot_nominal_euler(
    solution: Any, path: str | os.PathLike[str], *, title: str, time_unit: str = "s"
) -> Path:
    """YPR Euler angles (deg) of a nominal: interpolant and node markers, one panel per angle."""
    t = _dense_times(solution)
    euler = _euler_deg(solution.state_at(t)[:, 6:10])
    idx = _node_indices(t, np.asarray(solution.times))
    fig, axes = _new_figure(3, f"{title}\nnominal ({_nominal_label(solution)}): Euler angles (YPR)")
    for k, ax in enumerate(axes):
        ax.plot(t, euler[:, k], color=_COLOURS[k], label="interpolant")
        ax.plot(t[idx], euler[idx, k], "o", color=_COLOURS[k], markersize=3.5, label="LGL nodes")
        ax.set_ylabel(f"{_EULER_NAMES[k]} (deg)")
    axes[0].legend(loc="best", fontsize="small")
    _finish(axes, time_unit, solution.t0, solution.tf)
    return _save(fig, path)


def plot_nominal_rates(
    solution: Any, path: str | os.PathLike[str], *, title: str, time_unit: str = "s"
) -> Path:
    """Body inertial rates ω (mdeg/s) of a nominal, one panel per body axis."""
    t = _dense_times(solution)
    omega = _mdeg_s(solution.state_at(t)[:, 0:3])
    nodes = _mdeg_s(np.asarray(solution.states)[:, 0:3])
    fig, axes = _new_figure(3, f"{title}\nnominal ({_nominal_label(solution)}): body rates")
    for k, ax in enumerate(axes):
        ax.plot(t, omega[:, k], color=_COLOURS[k], label="interpolant")
        ax.plot(
            solution.times, nodes[:, k], "o", color=_COLOURS[k], markersize=3.5, label="LGL nodes"
        )
        ax.set_ylabel(f"$\\omega_{_AXES[k]}$ (mdeg/{time_unit})")
    axes[0].legend(loc="best", fontsize="small")
    _finish(axes, time_unit, solution.t0, solution.tf)
    return _save(fig, path)


def _bound_lines(ax: Axes, h_max: float, h_sat: float, unit: str) -> None:
    ax.axhline(
        h_max,
        color="tab:brown",
        linestyle=(0, (6, 3)),
        linewidth=1.3,
        label=f"h_max = {h_max:,.0f} {unit} (design bound)",
    )
    ax.axhline(
        h_sat,
        color="red",
        linestyle="-.",
        linewidth=1.0,
        label=f"h_sat = {h_sat:,.0f} {unit} (capacity)",
    )


def plot_nominal_momentum(
    solution: Any,
    path: str | os.PathLike[str],
    *,
    title: str,
    h_sat: float,
    momentum_unit: str,
    time_unit: str = "s",
) -> Path:
    """CMG momentum of a nominal: body components (top) and ``|h|`` with h_max, h_sat (bottom)."""
    t = _dense_times(solution)
    h = solution.state_at(t)[:, 3:6]
    h_nodes = np.asarray(solution.states)[:, 3:6]
    fig, (ax_c, ax_n) = _new_figure(
        2, f"{title}\nnominal ({_nominal_label(solution)}): CMG momentum"
    )
    for k in range(3):
        ax_c.plot(t, h[:, k], color=_COLOURS[k], label=f"$h_{_AXES[k]}$")
        ax_c.plot(solution.times, h_nodes[:, k], "o", color=_COLOURS[k], markersize=3.0)
    ax_c.plot([], [], "o", color="grey", markersize=3.0, label="LGL nodes")
    ax_c.set_ylabel(f"h, body axes ({momentum_unit})")
    ax_c.legend(loc="best", fontsize="small", ncol=4)
    ax_n.plot(t, np.linalg.norm(h, axis=1), color="tab:purple", label="|h| interpolant")
    ax_n.plot(
        solution.times,
        np.linalg.norm(h_nodes, axis=1),
        "o",
        color="tab:purple",
        markersize=3.5,
        label="|h| at LGL nodes",
    )
    _bound_lines(ax_n, float(solution.h_max), float(h_sat), momentum_unit)
    ax_n.set_ylim(0.0, 1.08 * max(float(h_sat), float(np.linalg.norm(h, axis=1).max())))
    ax_n.set_ylabel(f"|h| ({momentum_unit})")
    ax_n.legend(loc="best", fontsize="small")
    _finish([ax_c, ax_n], time_unit, solution.t0, solution.tf)
    return _save(fig, path)


def nominal_figures(
    solution: Any,
    out_dir: str | os.PathLike[str],
    *,
    title: str,
    h_sat: float,
    momentum_unit: str,
    time_unit: str = "s",
) -> dict[str, Path]:
    """Write the three nominal figures (:data:`NOMINAL_FIGURES`) into ``out_dir``."""
    out = Path(out_dir)
    return {
        "euler": plot_nominal_euler(
            solution, out / NOMINAL_FIGURES["euler"], title=title, time_unit=time_unit
        ),
        "rates": plot_nominal_rates(
            solution, out / NOMINAL_FIGURES["rates"], title=title, time_unit=time_unit
        ),
        "momentum": plot_nominal_momentum(
            solution,
            out / NOMINAL_FIGURES["momentum"],
            title=title,
            h_sat=h_sat,
            momentum_unit=momentum_unit,
            time_unit=time_unit,
        ),
    }


# ---------------------------------------------------------------------------
# flight (optimised vs simulated)


def plot_flight_euler(
    solution: Any, flight: Any, path: str | os.PathLike[str], *, title: str, time_unit: str = "s"
) -> Path:
    """YPR Euler angles (deg), optimised (dashed) and flown (solid)."""
    t = _dense_times(solution)
    nominal = _euler_deg(solution.state_at(t)[:, 6:10])
    flown = _align_deg(_euler_deg(np.asarray(flight.states)[:, 6:10]), nominal[0])
    fig, axes = _new_figure(
        3, f"{title}\nflight vs nominal ({_nominal_label(solution)}): Euler angles (YPR)"
    )
    for k, ax in enumerate(axes):
        ax.plot(t, nominal[:, k], "--", color="black", linewidth=1.2, zorder=3, label="optimised")
        ax.plot(flight.times, flown[:, k], color=_COLOURS[k], label="flown (simulated)")
        ax.set_ylabel(f"{_EULER_NAMES[k]} (deg)")
    _mark_saturation(axes, flight.saturation_time_s, time_unit)
    axes[0].legend(loc="best", fontsize="small")
    _finish(axes, time_unit, solution.t0, solution.tf)
    return _save(fig, path)


def plot_flight_rates(
    solution: Any, flight: Any, path: str | os.PathLike[str], *, title: str, time_unit: str = "s"
) -> Path:
    """Body inertial rates (mdeg/s), optimised (dashed) and flown (solid)."""
    t = _dense_times(solution)
    nominal = _mdeg_s(solution.state_at(t)[:, 0:3])
    flown = _mdeg_s(np.asarray(flight.states)[:, 0:3])
    fig, axes = _new_figure(
        3, f"{title}\nflight vs nominal ({_nominal_label(solution)}): body rates"
    )
    for k, ax in enumerate(axes):
        ax.plot(t, nominal[:, k], "--", color="black", linewidth=1.2, zorder=3, label="optimised")
        ax.plot(flight.times, flown[:, k], color=_COLOURS[k], label="flown (simulated)")
        ax.set_ylabel(f"$\\omega_{_AXES[k]}$ (mdeg/{time_unit})")
    _mark_saturation(axes, flight.saturation_time_s, time_unit)
    axes[0].legend(loc="best", fontsize="small")
    _finish(axes, time_unit, solution.t0, solution.tf)
    return _save(fig, path)


def plot_flight_momentum(
    solution: Any,
    flight: Any,
    path: str | os.PathLike[str],
    *,
    title: str,
    h_sat: float,
    momentum_unit: str,
    time_unit: str = "s",
) -> Path:
    """CMG momentum, optimised vs flown: components (top), ``|h|`` with h_max, h_sat (bottom)."""
    t = _dense_times(solution)
    h_nom = solution.state_at(t)[:, 3:6]
    h_fly = np.asarray(flight.states)[:, 3:6]
    fig, (ax_c, ax_n) = _new_figure(
        2, f"{title}\nflight vs nominal ({_nominal_label(solution)}): CMG momentum"
    )
    for k in range(3):
        ax_c.plot(t, h_nom[:, k], "--", color=_COLOURS[k], linewidth=1.0, zorder=3)
        ax_c.plot(flight.times, h_fly[:, k], color=_COLOURS[k], label=f"$h_{_AXES[k]}$")
    ax_c.plot([], [], "--", color="grey", label="optimised")
    ax_c.plot([], [], "-", color="grey", label="flown")
    ax_c.set_ylabel(f"h, body axes ({momentum_unit})")
    norm_fly = np.linalg.norm(h_fly, axis=1)
    ax_n.plot(
        t,
        np.linalg.norm(h_nom, axis=1),
        "--",
        color="black",
        linewidth=1.2,
        zorder=3,
        label="|h| optimised",
    )
    ax_n.plot(flight.times, norm_fly, color="tab:purple", label="|h| flown (simulated)")
    _bound_lines(ax_n, float(solution.h_max), float(h_sat), momentum_unit)
    ax_n.set_ylim(0.0, 1.08 * max(float(h_sat), float(norm_fly.max())))
    ax_n.set_ylabel(f"|h| ({momentum_unit})")
    _mark_saturation([ax_c, ax_n], flight.saturation_time_s, time_unit)
    ax_c.legend(loc="best", fontsize="small", ncol=3)
    ax_n.legend(loc="best", fontsize="small")
    _finish([ax_c, ax_n], time_unit, solution.t0, solution.tf)
    return _save(fig, path)


def flight_figures(
    solution: Any,
    flight: Any,
    out_dir: str | os.PathLike[str],
    *,
    title: str,
    h_sat: float,
    momentum_unit: str,
    time_unit: str = "s",
) -> dict[str, Path]:
    """Write the three flight figures (:data:`FLIGHT_FIGURES`) into ``out_dir``."""
    out = Path(out_dir)
    return {
        "euler": plot_flight_euler(
            solution, flight, out / FLIGHT_FIGURES["euler"], title=title, time_unit=time_unit
        ),
        "rates": plot_flight_rates(
            solution, flight, out / FLIGHT_FIGURES["rates"], title=title, time_unit=time_unit
        ),
        "momentum": plot_flight_momentum(
            solution,
            flight,
            out / FLIGHT_FIGURES["momentum"],
            title=title,
            h_sat=h_sat,
            momentum_unit=momentum_unit,
            time_unit=time_unit,
        ),
    }


# ---------------------------------------------------------------------------
# robustness campaigns (SPEC §8)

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
    ax.plot(
        x[~bad],
        y[~bad],
        "o",
        color=colour,
        markersize=3.0,
        alpha=0.7,
        label=f"{prefix}not saturated ({int((~bad).sum())})",
    )
    ax.plot(
        x[bad],
        y[bad],
        "x",
        color=fail_colour,
        markersize=5.5,
        label=f"{prefix}saturated = failed ({int(bad.sum())})",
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
    fig = Figure(figsize=_CAMPAIGN_FIGSIZE, layout="constrained")
    ax = fig.subplots()
    fig.suptitle(title)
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
    ax.axhline(100.0, color="red", linestyle="-", linewidth=1.0, label="h_sat = 100 % (capacity)")
    if h_max_pct is not None:
        ax.axhline(
            h_max_pct,
            color="tab:brown",
            linestyle=(0, (6, 3)),
            linewidth=1.2,
            label=f"h_max = {h_max_pct:.1f} % of h_sat (design bound)",
        )
        lowest = min(lowest, h_max_pct)
    ax.set_ylim(max(0.0, 5.0 * np.floor((lowest - 5.0) / 5.0)), 104.0)
    ax.set_xlim(left=0.0)
    ax.set_xlabel(f"{magnitude_label} ({unit})")
    ax.set_ylabel("peak |h| (% of h_sat)")
    ax.grid(True, alpha=0.3)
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
    fig = Figure(figsize=_CAMPAIGN_FIGSIZE, layout="constrained")
    ax = fig.subplots()
    fig.suptitle(title)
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
    (:func:`plot_peak_momentum` over ``magnitude``)."""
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
