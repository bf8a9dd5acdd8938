"""Figures of guided flights (method.md §7.4): variational states and momentum against open loop.

* :func:`variations` — the variational states of a flown trajectory against
  the nominal: ``δθ = 2·vec(q*⁻¹ ⊗ q)`` (attitude error, body axes, deg),
  ``δh`` (momentum unit) and ``δω`` (mdeg/s), at the flight's output times;
* :func:`plot_variations` — δθ, δω, δh against time (rows) per body axis
  (columns), one colour per flight, so several guidance modes (open loop,
  NOC, MPC, re-optimisation) flown from the same start share the axes;
* :func:`plot_momentum_comparison` — ``|h|`` of each flight with the h_max and
  h_sat lines and the update times;
* :func:`plot_update_peaks` — per guidance update, the peak ``|h|`` its plan
  expected and the peak flown until the next update (the diagnosis of plans
  that the flight does not follow), with h_max and h_sat;
* :func:`guidance_figures` — both, written as PNG files (atomically).

Figures are :class:`matplotlib.figure.Figure` objects (Agg, no pyplot), as
in :mod:`zpm.report.figures`.  A *flight* here is ``(label, result)`` with
``result`` a :class:`zpm.plant.single.SimulationResult`.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from matplotlib.figure import Figure

from zpm import attitude
from zpm.report.plotting import FigureLabels, save_png, single_axes
from zpm.state import MOMENTUM, OMEGA, QUATERNION
from zpm.types import FloatArray

if TYPE_CHECKING:
    from zpm.nominal.solution import Solution


__all__ = [
    "GUIDANCE_FIGURES",
    "UPDATE_PEAKS_FIGURE",
    "LabelledFlight",
    "guidance_figures",
    "plot_momentum_comparison",
    "plot_update_peaks",
    "plot_variations",
    "variations",
]

#: ``(legend label, SimulationResult)``
LabelledFlight = tuple[str, Any]

#: figure key -> file name, for :func:`guidance_figures`
GUIDANCE_FIGURES: Mapping[str, str] = {
    "variations": "guidance-variations.png",
    "guided_momentum": "guidance-momentum.png",
}
#: file of :func:`plot_update_peaks` (written for flights with updates)
UPDATE_PEAKS_FIGURE = "guidance-updates.png"

_AXES = ("x", "y", "z")
_STYLE = {
    "open": ("tab:gray", "--"),
    "noc": ("tab:blue", "-"),
    "mpc": ("tab:green", "-"),
    "reopt": ("tab:red", ":"),
}
_PALETTE = ("tab:blue", "tab:green", "tab:red", "tab:purple", "tab:orange", "tab:brown")
_DPI = 120


def variations(
    nominal: Solution, flight: Any
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """``(t, δθ deg (K, 3), δh (K, 3), δω mdeg/s (K, 3))`` of ``flight`` about ``nominal``."""
    t = np.asarray(flight.times, dtype=float)
    x = np.asarray(flight.states, dtype=float)
    ref = np.asarray(nominal.state_at(np.clip(t, nominal.t0, nominal.tf)), dtype=float)
    q_nom = attitude.normalize(ref[:, QUATERNION])
    dq = attitude.multiply(attitude.conjugate(q_nom), attitude.normalize(x[:, QUATERNION]))
    dq = np.where(dq[:, :1] < 0.0, -dq, dq)  # the short way round
    dtheta = np.degrees(2.0 * dq[:, 1:4])
    dh = x[:, MOMENTUM] - ref[:, MOMENTUM]
    domega = np.degrees(x[:, OMEGA] - ref[:, OMEGA]) * 1e3
    return t, dtheta, dh, domega


def _style(label: str, k: int) -> tuple[str, str]:
    key = label.split()[0].lower() if label else ""
    colour, ls = _STYLE.get(key, (_PALETTE[k % len(_PALETTE)], "-"))
    if "initial" in label and key != "open":
        ls = "-."
    return colour, ls


def plot_variations(
    nominal: Solution, flights: Sequence[LabelledFlight], labels: FigureLabels
) -> Figure:
    """δθ (deg), δω (mdeg/s), δh (momentum unit) of each flight against ``nominal``."""
    fig = Figure(figsize=(12.0, 8.0), layout="constrained")
    axes = fig.subplots(3, 3, sharex=True)
    fig.suptitle(f"{labels.title}\nvariations about the nominal", fontsize="medium")
    rows = (
        ("δθ", "deg"),
        ("δω", f"mdeg/{labels.time_unit}"),
        ("δh", labels.momentum_unit),
    )
    for k, (label, flight) in enumerate(flights):
        colour, ls = _style(label, k)
        t, dtheta, dh, domega = variations(nominal, flight)
        for row, data in enumerate((dtheta, domega, dh)):
            for col in range(3):
                axes[row][col].plot(
                    t,
                    data[:, col],
                    ls,
                    color=colour,
                    linewidth=1.1,
                    label=label if row == col == 0 else None,
                )
    for row, (name, unit) in enumerate(rows):
        for col in range(3):
            ax = axes[row][col]
            ax.axhline(0.0, color="black", linewidth=0.6)
            ax.grid(True, alpha=0.3)
            if col == 0:
                ax.set_ylabel(f"{name} ({unit})")
            if row == 0:
                ax.set_title(f"{_AXES[col]} axis", fontsize="small")
            if row == 2:
                ax.set_xlabel(f"t ({labels.time_unit})")
    if flights:
        axes[0][0].legend(loc="best", fontsize="small")
    return fig


def _bound_lines(ax: Any, h_max: float, h_sat: float) -> None:
    """The h_max and h_sat lines of the momentum figures."""
    ax.axhline(
        h_max, color="tab:orange", linestyle="-.", linewidth=1.0, label=f"h_max {h_max:,.0f}"
    )
    ax.axhline(h_sat, color="tab:red", linestyle="-", linewidth=1.0, label=f"h_sat {h_sat:,.0f}")


def _finish(ax: Any, top: float, xlabel: str, ylabel: str) -> None:
    """Limits, labels, grid and legend of the momentum figures."""
    ax.set_ylim(0.0, 1.08 * top)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize="small")


def plot_momentum_comparison(
    flights: Sequence[LabelledFlight],
    labels: FigureLabels,
    *,
    h_max: float,
    update_times: Sequence[float] = (),
) -> Figure:
    """``|h|`` of each flight with h_max and h_sat lines (and the update times)."""
    title = f"{labels.title}\nCMG momentum magnitude"
    fig, ax = single_axes((8.0, 4.8), title, title_size="medium")
    top = float(labels.h_sat)
    for k, (label, flight) in enumerate(flights):
        colour, ls = _style(label, k)
        norm = np.linalg.norm(np.asarray(flight.states)[:, MOMENTUM], axis=1)
        top = max(top, float(norm.max()))
        ax.plot(flight.times, norm, ls, color=colour, linewidth=1.3, label=label)
        if flight.saturation_time_s is not None:
            ax.axvline(float(flight.saturation_time_s), color=colour, linewidth=0.8, alpha=0.6)
    _bound_lines(ax, h_max, labels.h_sat)
    for j, t in enumerate(update_times):
        ax.axvline(
            float(t),
            color="black",
            linestyle=":",
            linewidth=0.7,
            label="updates" if j == 0 else None,
        )
    _finish(ax, top, f"t ({labels.time_unit})", f"|h| ({labels.momentum_unit})")
    return fig


def plot_update_peaks(
    updates: Sequence[Mapping[str, Any]], labels: FigureLabels, *, h_max: float
) -> Figure:
    """Planned against flown peak ``|h|`` per update (``simulation.json`` ``updates`` rows).

    A plan the flight follows puts both markers together; an update whose plan was
    refused or failed is drawn hollow at its flown peak (the previous commands flew).
    """
    title = f"{labels.title}\npeak |h| per guidance update"
    fig, ax = single_axes((8.0, 4.4), title, title_size="medium")
    t = np.array([float(u["time_s"]) for u in updates])
    flown = np.array(
        [
            np.nan if u.get("flown_peak_momentum") is None else u["flown_peak_momentum"]
            for u in updates
        ],
        dtype=float,
    )
    planned = np.array(
        [
            np.nan if u.get("planned_peak_momentum") is None else u["planned_peak_momentum"]
            for u in updates
        ],
        dtype=float,
    )
    ok = np.array([bool(u.get("ok", True)) for u in updates])
    top = float(labels.h_sat)
    if t.size:
        ax.plot(t[ok], planned[ok], "o", color="tab:blue", label="planned (nodes)")
        ax.plot(t, flown, "s", color="tab:red", mfc="none", label="flown until next update")
        if (~ok).any():
            ax.plot(t[~ok], planned[~ok], "x", color="tab:gray", label="plan refused / failed")
        finite = np.concatenate([planned[np.isfinite(planned)], flown[np.isfinite(flown)]])
        if finite.size:
            top = max(top, float(finite.max()))
    _bound_lines(ax, h_max, labels.h_sat)
    _finish(ax, top, f"update time ({labels.time_unit})", f"peak |h| ({labels.momentum_unit})")
    return fig


def guidance_figures(
    nominal: Solution,
    flights: Sequence[LabelledFlight],
    out_dir: str | os.PathLike[str],
    labels: FigureLabels,
    *,
    h_max: float,
    update_times: Sequence[float] = (),
) -> dict[str, Path]:
    """Write :data:`GUIDANCE_FIGURES` into ``out_dir``: variations of every flight,
    and their momentum magnitudes (put the open-loop flight among ``flights``).
    """
    out = Path(out_dir)
    return {
        "variations": save_png(
            plot_variations(nominal, flights, labels),
            out / GUIDANCE_FIGURES["variations"],
            _DPI,
        ),
        "guided_momentum": save_png(
            plot_momentum_comparison(flights, labels, h_max=h_max, update_times=update_times),
            out / GUIDANCE_FIGURES["guided_momentum"],
            _DPI,
        ),
    }
