"""Report figures of a nominal maneuver and of its flight (PNG, headless).

Nominal figures show the LGL solution as it is: markers at the nodes and
the barycentric interpolant (docs/method.md §4) drawn between them, so that a reader
sees both what the NLP constrains (the nodes) and what is flown (the
interpolant, sampled by the command generator).  Flight figures overlay the
simulated plant history on the optimised one.

Angles are the YPR Euler angles (docs/method.md §1) in degrees, rates the body
inertial rates in mdeg/s, momentum in the scenario's unit.  Figures are
built on :class:`matplotlib.figure.Figure` directly (the Agg canvas, no
pyplot state: nothing to close, safe without a display) and written
atomically.

Campaign figures are :mod:`zpm.report.campaign_figures`'.
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Callable, Mapping, Sequence
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from numpy.typing import ArrayLike, NDArray

from zpm import attitude
from zpm.report.plotting import save_png
from zpm.state import MOMENTUM, OMEGA, QUATERNION
from zpm.types import FloatArray

if TYPE_CHECKING:
    from zpm.nominal.solution import Solution


__all__ = [
    "FLIGHT_FIGURES",
    "NOMINAL_FIGURES",
    "flight_figures",
    "nominal_figures",
    "plot_flight_euler",
    "plot_flight_momentum",
    "plot_flight_rates",
    "plot_nominal_euler",
    "plot_nominal_momentum",
    "plot_nominal_rates",
]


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

_AXES = ("x", "y", "z")
_EULER_NAMES = ("roll", "pitch", "yaw")
_EULER_LABELS = tuple(f"{name} (deg)" for name in _EULER_NAMES)
_COLOURS = ("tab:blue", "tab:orange", "tab:green")
_FIGSIZE = (8.0, 7.5)
DPI = 120
_SAMPLES_PER_ORDER = 20
_MIN_SAMPLES = 400


# ---------------------------------------------------------------------------
# helpers


def _dense_times(solution: Solution) -> FloatArray:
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
    return save_png(fig, path, DPI)


def _rate_labels(time_unit: str) -> tuple[str, ...]:
    return tuple(f"$\\omega_{axis}$ (mdeg/{time_unit})" for axis in _AXES)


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


def _figure_title(title: str, what: str, solution: Solution, quantity: str) -> str:
    """``title``, then e.g. ``nominal (zpm, N = 12): body rates`` on a second line."""
    return f"{title}\n{what} ({solution.formulation}, N = {solution.order}): {quantity}"


def _legend_finish_save(
    fig: Figure, axes: list[Axes], solution: Solution, path: str | os.PathLike[str], time_unit: str
) -> Path:
    """Legend on the top panel, grid and time axis on every panel, and the PNG file."""
    axes[0].legend(loc="best", fontsize="small")
    _finish(axes, time_unit, solution.t0, solution.tf)
    return _save(fig, path)


def _nominal_panels(
    solution: Solution,
    path: str | os.PathLike[str],
    *,
    title: str,
    ylabels: Sequence[str],
    dense: tuple[ArrayLike, FloatArray],
    nodes: tuple[ArrayLike, FloatArray],
    time_unit: str,
) -> Path:
    """One panel per component of a nominal: ``dense`` (times, (K, 3) values) drawn as
    the interpolant, ``nodes`` (times, (N+1, 3) values) as markers."""
    fig, axes = _new_figure(3, title)
    for k, ax in enumerate(axes):
        ax.plot(dense[0], dense[1][:, k], color=_COLOURS[k], label="interpolant")
        ax.plot(nodes[0], nodes[1][:, k], "o", color=_COLOURS[k], markersize=3.5, label="LGL nodes")
        ax.set_ylabel(ylabels[k])
    return _legend_finish_save(fig, axes, solution, path, time_unit)


def _flight_panels(
    solution: Solution,
    flight: Any,
    path: str | os.PathLike[str],
    *,
    title: str,
    ylabels: Sequence[str],
    optimised: tuple[ArrayLike, FloatArray],
    flown: FloatArray,
    time_unit: str,
) -> Path:
    """One panel per component of a flight: ``optimised`` (times, (K, 3) values) dashed,
    ``flown`` ((flight samples, 3) values) solid, and the saturation time if any."""
    fig, axes = _new_figure(3, title)
    for k, ax in enumerate(axes):
        ax.plot(
            optimised[0],
            optimised[1][:, k],
            "--",
            color="black",
            linewidth=1.2,
            zorder=3,
            label="optimised",
        )
        ax.plot(flight.times, flown[:, k], color=_COLOURS[k], label="flown (simulated)")
        ax.set_ylabel(ylabels[k])
    _mark_saturation(axes, flight.saturation_time_s, time_unit)
    return _legend_finish_save(fig, axes, solution, path, time_unit)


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


def _norm_axis(ax: Axes, h_max: float, h_sat: float, unit: str, peak: float) -> None:
    """The ``|h|`` panel of a momentum figure: h_max and h_sat lines, limits and label."""
    _bound_lines(ax, h_max, h_sat, unit)
    ax.set_ylim(0.0, 1.08 * max(h_sat, peak))
    ax.set_ylabel(f"|h| ({unit})")


def _write_figures(
    names: Mapping[str, str],
    plots: Sequence[Callable[..., Path]],
    out_dir: str | os.PathLike[str],
    *,
    title: str,
    h_sat: float,
    momentum_unit: str,
    time_unit: str,
) -> dict[str, Path]:
    """Write the figures of a nominal or a flight into ``out_dir`` (file names ``names``):
    ``plots`` draw the Euler angles, rates and momentum (output path first)."""
    out = Path(out_dir)
    euler, rates, momentum = plots
    return {
        "euler": euler(out / names["euler"], title=title, time_unit=time_unit),
        "rates": rates(out / names["rates"], title=title, time_unit=time_unit),
        "momentum": momentum(
            out / names["momentum"],
            title=title,
            h_sat=h_sat,
            momentum_unit=momentum_unit,
            time_unit=time_unit,
        ),
    }


# ---------------------------------------------------------------------------
# nominal


def plot_nominal_euler(
    solution: Solution, path: str | os.PathLike[str], *, title: str, time_unit: str = "s"
) -> Path:
    """YPR Euler angles (deg) of a nominal: interpolant and node markers, one panel per angle."""
    t = _dense_times(solution)
    euler = _euler_deg(solution.state_at(t)[:, QUATERNION])
    idx = _node_indices(t, np.asarray(solution.times))
    return _nominal_panels(
        solution,
        path,
        title=_figure_title(title, "nominal", solution, "Euler angles (YPR)"),
        ylabels=_EULER_LABELS,
        dense=(t, euler),
        nodes=(t[idx], euler[idx]),
        time_unit=time_unit,
    )


def plot_nominal_rates(
    solution: Solution, path: str | os.PathLike[str], *, title: str, time_unit: str = "s"
) -> Path:
    """Body inertial rates ω (mdeg/s) of a nominal, one panel per body axis."""
    t = _dense_times(solution)
    return _nominal_panels(
        solution,
        path,
        title=_figure_title(title, "nominal", solution, "body rates"),
        ylabels=_rate_labels(time_unit),
        dense=(t, _mdeg_s(solution.state_at(t)[:, OMEGA])),
        nodes=(solution.times, _mdeg_s(np.asarray(solution.states)[:, OMEGA])),
        time_unit=time_unit,
    )


def plot_nominal_momentum(
    solution: Solution,
    path: str | os.PathLike[str],
    *,
    title: str,
    h_sat: float,
    momentum_unit: str,
    time_unit: str = "s",
) -> Path:
    """CMG momentum of a nominal: body components (top) and ``|h|`` with h_max, h_sat (bottom)."""
    t = _dense_times(solution)
    h = solution.state_at(t)[:, MOMENTUM]
    h_nodes = np.asarray(solution.states)[:, MOMENTUM]
    fig, (ax_c, ax_n) = _new_figure(2, _figure_title(title, "nominal", solution, "CMG momentum"))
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
    peak = float(np.linalg.norm(h, axis=1).max())
    _norm_axis(ax_n, float(solution.h_max), float(h_sat), momentum_unit, peak)
    ax_n.legend(loc="best", fontsize="small")
    _finish([ax_c, ax_n], time_unit, solution.t0, solution.tf)
    return _save(fig, path)


def nominal_figures(
    solution: Solution,
    out_dir: str | os.PathLike[str],
    *,
    title: str,
    h_sat: float,
    momentum_unit: str,
    time_unit: str = "s",
) -> dict[str, Path]:
    """Write the three nominal figures (:data:`NOMINAL_FIGURES`) into ``out_dir``."""
    plots = (plot_nominal_euler, plot_nominal_rates, plot_nominal_momentum)
    return _write_figures(
        NOMINAL_FIGURES,
        [partial(plot, solution) for plot in plots],
        out_dir,
        title=title,
        h_sat=h_sat,
        momentum_unit=momentum_unit,
        time_unit=time_unit,
    )


# ---------------------------------------------------------------------------
# flight (optimised vs simulated)


def plot_flight_euler(
    solution: Solution,
    flight: Any,
    path: str | os.PathLike[str],
    *,
    title: str,
    time_unit: str = "s",
) -> Path:
    """YPR Euler angles (deg), optimised (dashed) and flown (solid)."""
    t = _dense_times(solution)
    nominal = _euler_deg(solution.state_at(t)[:, QUATERNION])
    return _flight_panels(
        solution,
        flight,
        path,
        title=_figure_title(title, "flight vs nominal", solution, "Euler angles (YPR)"),
        ylabels=_EULER_LABELS,
        optimised=(t, nominal),
        flown=_align_deg(_euler_deg(np.asarray(flight.states)[:, QUATERNION]), nominal[0]),
        time_unit=time_unit,
    )


def plot_flight_rates(
    solution: Solution,
    flight: Any,
    path: str | os.PathLike[str],
    *,
    title: str,
    time_unit: str = "s",
) -> Path:
    """Body inertial rates (mdeg/s), optimised (dashed) and flown (solid)."""
    t = _dense_times(solution)
    return _flight_panels(
        solution,
        flight,
        path,
        title=_figure_title(title, "flight vs nominal", solution, "body rates"),
        ylabels=_rate_labels(time_unit),
        optimised=(t, _mdeg_s(solution.state_at(t)[:, OMEGA])),
        flown=_mdeg_s(np.asarray(flight.states)[:, OMEGA]),
        time_unit=time_unit,
    )


def plot_flight_momentum(
    solution: Solution,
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
    h_nom = solution.state_at(t)[:, MOMENTUM]
    h_fly = np.asarray(flight.states)[:, MOMENTUM]
    fig, (ax_c, ax_n) = _new_figure(
        2, _figure_title(title, "flight vs nominal", solution, "CMG momentum")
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
    _norm_axis(ax_n, float(solution.h_max), float(h_sat), momentum_unit, float(norm_fly.max()))
    _mark_saturation([ax_c, ax_n], flight.saturation_time_s, time_unit)
    ax_c.legend(loc="best", fontsize="small", ncol=3)
    ax_n.legend(loc="best", fontsize="small")
    _finish([ax_c, ax_n], time_unit, solution.t0, solution.tf)
    return _save(fig, path)


def flight_figures(
    solution: Solution,
    flight: Any,
    out_dir: str | os.PathLike[str],
    *,
    title: str,
    h_sat: float,
    momentum_unit: str,
    time_unit: str = "s",
) -> dict[str, Path]:
    """Write the three flight figures (:data:`FLIGHT_FIGURES`) into ``out_dir``."""
    plots = (plot_flight_euler, plot_flight_rates, plot_flight_momentum)
    return _write_figures(
        FLIGHT_FIGURES,
        [partial(plot, solution, flight) for plot in plots],
        out_dir,
        title=title,
        h_sat=h_sat,
        momentum_unit=momentum_unit,
        time_unit=time_unit,
    )
