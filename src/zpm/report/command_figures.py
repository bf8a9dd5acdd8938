"""The figure of a flight's command table against what was flown (PNG, headless).

Left column: the commanded attitude of each row as YPR Euler angles (deg), drawn as
steps (each command holds until the next, zero-order hold, docs/method.md §3) over
the flown angles.  Right column: the commanded rate ``ω_c`` as steps over the flown
body rate (mdeg/s).  ``ω_c`` includes the feed-forward bias ``−(K_d J)⁻¹ u*``
(method.md §3), so on the nominal the flown rate sits off the commanded one by the
rate that makes the PD law return the planned torque; the attitude steps are where
the vehicle should be at each time tag.
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from zpm import attitude
from zpm.control import Commands
from zpm.report.plotting import save_png
from zpm.state import OMEGA, QUATERNION
from zpm.types import FloatArray

__all__ = ["COMMAND_FIGURE", "command_figure", "plot_commands"]

#: File name of the figure, next to the other flight figures.
COMMAND_FIGURE = "flight-commands.png"
_DPI = 120
_ANGLES = ("roll", "pitch", "yaw")
_RATES = ("x", "y", "z")
_COLOURS = ("tab:blue", "tab:orange", "tab:green")


def _angles_deg(quaternions: FloatArray) -> FloatArray:
    """(K, 3) roll, pitch, yaw in deg, unwrapped along K."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # SciPy's gimbal-lock warning
        rpy = attitude.to_euler(np.asarray(quaternions, dtype=float))
    return np.degrees(np.unwrap(np.atleast_2d(rpy), axis=0))


def _held(times: FloatArray, values: FloatArray, tf: float) -> tuple[FloatArray, FloatArray]:
    """Step-plot data of held values: each row from its time to the next, the last to tf."""
    return np.append(times, tf), np.vstack([values, values[-1:]])


def plot_commands(
    commands: Commands,
    flight: Any,
    *,
    title: str,
    time_unit: str = "s",
) -> Figure:
    """The figure (see the module docstring) of ``commands`` flown as ``flight`` (a
    :class:`zpm.plant.single.SimulationResult`).
    """
    times = np.asarray(flight.times, dtype=float)
    states = np.asarray(flight.states, dtype=float)
    tf = float(times[-1])
    flown_att = _angles_deg(states[:, QUATERNION])
    cmd_att = _angles_deg(commands.quaternions)
    # the same branch of each angle as the flown one, by whole turns
    cmd_att += 360.0 * np.round((flown_att[0] - cmd_att[0]) / 360.0)
    flown_rate = np.degrees(states[:, OMEGA]) * 1e3
    cmd_rate = np.degrees(commands.rates) * 1e3
    fig = Figure(figsize=(11.0, 7.5), layout="constrained")
    axes = fig.subplots(3, 2, sharex=True, squeeze=False)
    gaps = np.diff(commands.times)
    spacing = f", {gaps[0]:g} {time_unit} apart" if gaps.size and np.ptp(gaps) == 0.0 else ""
    fig.suptitle(f"{title}\n{len(commands)} commands (steps{spacing}) against the flight")
    columns = (
        (flown_att, cmd_att, [f"{a} (deg)" for a in _ANGLES], "commanded attitude"),
        (
            flown_rate,
            cmd_rate,
            [f"$\\omega_{a}$ (mdeg/{time_unit})" for a in _RATES],
            "commanded rate $\\omega_c$",
        ),
    )
    for col, (flown, cmd, labels, what) in enumerate(columns):
        step_t, step_v = _held(commands.times, cmd, tf)
        for k in range(3):
            ax = axes[k, col]
            ax.plot(times, flown[:, k], color=_COLOURS[k], linewidth=2.4, label="flown")
            ax.step(step_t, step_v[:, k], where="post", color="black", linewidth=0.9, label=what)
            ax.set_ylabel(labels[k])
            ax.grid(True, alpha=0.3)
            ax.set_xlim(float(times[0]), tf)
        axes[0, col].legend(loc="best", fontsize="small")
        axes[2, col].set_xlabel(f"time ({time_unit})")
    return fig


def command_figure(
    commands: Commands,
    flight: Any,
    out_dir: str | os.PathLike[str],
    *,
    title: str,
    time_unit: str = "s",
) -> Path:
    """Write :func:`plot_commands` as ``out_dir/flight-commands.png``; returns the path."""
    fig = plot_commands(commands, flight, title=title, time_unit=time_unit)
    return save_png(fig, Path(out_dir) / COMMAND_FIGURE, _DPI)
