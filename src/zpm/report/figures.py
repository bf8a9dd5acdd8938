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
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from numpy.typing import NDArray

from zpm import attitude
from zpm.report.plotting import FigureLabels, save_png
from zpm.state import MOMENTUM, OMEGA, QUATERNION
from zpm.types import FloatArray

if TYPE_CHECKING:
    from zpm.nominal.solution import Solution


__all__ = [
    "FLIGHT_FIGURES",
    "NOMINAL_FIGURES",
    "FigureLabels",
    "flight_figures",
    "nominal_figures",
    "plot_flight",
    "plot_nominal",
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


@dataclass(frozen=True)
class _Quantity:
    """A three-component quantity drawn one panel per component.

    ``name`` ends the figure title, ``ylabels`` gives the panel labels for a time unit,
    ``values`` maps states ``(K, n)`` to the plotted ``(K, 3)``.  An ``unwrapped`` quantity
    (angles) is continuous only along a dense curve: a nominal's node markers are picked
    from the dense curve, and a flight is shifted by whole turns to start nearest it.
    """

    name: str
    ylabels: Callable[[str], Sequence[str]]
    values: Callable[[FloatArray], FloatArray]
    unwrapped: bool = False


_QUANTITIES: Mapping[str, _Quantity] = {
    "euler": _Quantity(
        "Euler angles (YPR)",
        lambda _unit: _EULER_LABELS,
        lambda x: _euler_deg(x[:, QUATERNION]),
        unwrapped=True,
    ),
    "rates": _Quantity("body rates", _rate_labels, lambda x: _mdeg_s(x[:, OMEGA])),
}


def _nominal_panels(
    solution: Solution, path: str | os.PathLike[str], quantity: _Quantity, labels: FigureLabels
) -> Path:
    """One panel per component of a nominal: the interpolant, and markers at the nodes."""
    t = _dense_times(solution)
    dense = quantity.values(solution.state_at(t))
    if quantity.unwrapped:
        idx = _node_indices(t, np.asarray(solution.times))
        node_t, nodes = t[idx], dense[idx]
    else:
        node_t, nodes = solution.times, quantity.values(np.asarray(solution.states))
    fig, axes = _new_figure(3, _figure_title(labels.title, "nominal", solution, quantity.name))
    ylabels = quantity.ylabels(labels.time_unit)
    for k, ax in enumerate(axes):
        ax.plot(t, dense[:, k], color=_COLOURS[k], label="interpolant")
        ax.plot(node_t, nodes[:, k], "o", color=_COLOURS[k], markersize=3.5, label="LGL nodes")
        ax.set_ylabel(ylabels[k])
    return _legend_finish_save(fig, axes, solution, path, labels.time_unit)


def _flight_panels(
    solution: Solution,
    flight: Any,
    path: str | os.PathLike[str],
    quantity: _Quantity,
    labels: FigureLabels,
) -> Path:
    """One panel per component of a flight: optimised (dashed), flown (solid), and the
    saturation time if any.
    """
    t = _dense_times(solution)
    optimised = quantity.values(solution.state_at(t))
    flown = quantity.values(np.asarray(flight.states))
    if quantity.unwrapped:
        flown = _align_deg(flown, optimised[0])
    title = _figure_title(labels.title, "flight vs nominal", solution, quantity.name)
    fig, axes = _new_figure(3, title)
    ylabels = quantity.ylabels(labels.time_unit)
    for k, ax in enumerate(axes):
        ax.plot(
            t,
            optimised[:, k],
            "--",
            color="black",
            linewidth=1.2,
            zorder=3,
            label="optimised",
        )
        ax.plot(flight.times, flown[:, k], color=_COLOURS[k], label="flown (simulated)")
        ax.set_ylabel(ylabels[k])
    _mark_saturation(axes, flight.saturation_time_s, labels.time_unit)
    return _legend_finish_save(fig, axes, solution, path, labels.time_unit)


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


def _nominal_momentum(ax_c: Axes, ax_n: Axes, solution: Solution, t: FloatArray) -> float:
    """Draw a nominal's momentum (interpolant and node markers); its peak ``|h|``."""
    h = solution.state_at(t)[:, MOMENTUM]
    h_nodes = np.asarray(solution.states)[:, MOMENTUM]
    for k in range(3):
        ax_c.plot(t, h[:, k], color=_COLOURS[k], label=f"$h_{_AXES[k]}$")
        ax_c.plot(solution.times, h_nodes[:, k], "o", color=_COLOURS[k], markersize=3.0)
    ax_c.plot([], [], "o", color="grey", markersize=3.0, label="LGL nodes")
    ax_n.plot(t, np.linalg.norm(h, axis=1), color="tab:purple", label="|h| interpolant")
    ax_n.plot(
        solution.times,
        np.linalg.norm(h_nodes, axis=1),
        "o",
        color="tab:purple",
        markersize=3.5,
        label="|h| at LGL nodes",
    )
    return float(np.linalg.norm(h, axis=1).max())


def _flight_momentum(
    ax_c: Axes, ax_n: Axes, solution: Solution, t: FloatArray, flight: Any
) -> float:
    """Draw a flight's momentum against the optimised one; the flown peak ``|h|``."""
    h_nom = solution.state_at(t)[:, MOMENTUM]
    h_fly = np.asarray(flight.states)[:, MOMENTUM]
    for k in range(3):
        ax_c.plot(t, h_nom[:, k], "--", color=_COLOURS[k], linewidth=1.0, zorder=3)
        ax_c.plot(flight.times, h_fly[:, k], color=_COLOURS[k], label=f"$h_{_AXES[k]}$")
    ax_c.plot([], [], "--", color="grey", label="optimised")
    ax_c.plot([], [], "-", color="grey", label="flown")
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
    return float(norm_fly.max())


def _momentum_figure(
    solution: Solution, flight: Any, path: str | os.PathLike[str], labels: FigureLabels
) -> Path:
    """CMG momentum: body components (top), ``|h|`` with h_max and h_sat (bottom); of the
    nominal (``flight`` None: interpolant and nodes) or optimised against flown.
    """
    t = _dense_times(solution)
    what = "nominal" if flight is None else "flight vs nominal"
    fig, (ax_c, ax_n) = _new_figure(2, _figure_title(labels.title, what, solution, "CMG momentum"))
    if flight is None:
        peak = _nominal_momentum(ax_c, ax_n, solution, t)
    else:
        peak = _flight_momentum(ax_c, ax_n, solution, t, flight)
    ax_c.set_ylabel(f"h, body axes ({labels.momentum_unit})")
    _norm_axis(ax_n, float(solution.h_max), float(labels.h_sat), labels.momentum_unit, peak)
    if flight is not None:
        _mark_saturation([ax_c, ax_n], flight.saturation_time_s, labels.time_unit)
    ax_c.legend(loc="best", fontsize="small", ncol=4 if flight is None else 3)
    ax_n.legend(loc="best", fontsize="small")
    _finish([ax_c, ax_n], labels.time_unit, solution.t0, solution.tf)
    return _save(fig, path)


def plot_nominal(
    solution: Solution, path: str | os.PathLike[str], key: str, labels: FigureLabels
) -> Path:
    """The nominal figure ``key`` of :data:`NOMINAL_FIGURES`: ``"euler"`` (YPR, deg) and
    ``"rates"`` (mdeg/s) one panel per component, interpolant and node markers;
    ``"momentum"`` its components and ``|h|`` with h_max and h_sat.
    """
    if key == "momentum":
        return _momentum_figure(solution, None, path, labels)
    return _nominal_panels(solution, path, _QUANTITIES[key], labels)


def plot_flight(
    solution: Solution, flight: Any, path: str | os.PathLike[str], key: str, labels: FigureLabels
) -> Path:
    """The flight figure ``key`` of :data:`FLIGHT_FIGURES`, as :func:`plot_nominal`'s but
    optimised (dashed) against flown (solid), with the saturation time if any.
    """
    if key == "momentum":
        return _momentum_figure(solution, flight, path, labels)
    return _flight_panels(solution, flight, path, _QUANTITIES[key], labels)


def nominal_figures(
    solution: Solution, out_dir: str | os.PathLike[str], labels: FigureLabels
) -> dict[str, Path]:
    """Write the three nominal figures (:data:`NOMINAL_FIGURES`) into ``out_dir``."""
    out = Path(out_dir)
    return {
        key: plot_nominal(solution, out / name, key, labels)
        for key, name in NOMINAL_FIGURES.items()
    }


def flight_figures(
    solution: Solution, flight: Any, out_dir: str | os.PathLike[str], labels: FigureLabels
) -> dict[str, Path]:
    """Write the three flight figures (:data:`FLIGHT_FIGURES`) into ``out_dir``."""
    out = Path(out_dir)
    return {
        key: plot_flight(solution, flight, out / name, key, labels)
        for key, name in FLIGHT_FIGURES.items()
    }
