"""Matplotlib pieces shared by the report figures (PNG, headless).

Used by :mod:`zpm.report.figures`, :mod:`zpm.report.guidance` and
:mod:`zpm.report.study_figures`: a figure with one set of axes, PNG output
(bytes, or a file written atomically), the success/failure markers of a
campaign and the peak-momentum axis in % of h_sat.  Figures are built on
:class:`matplotlib.figure.Figure` directly (the Agg canvas, no pyplot state);
importing this module selects the Agg backend, for every figure module.
"""

from __future__ import annotations

import io
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import matplotlib

matplotlib.use("Agg")  # headless: never try to open a window (no pyplot is used anyway)

import numpy as np  # noqa: E402
from matplotlib.axes import Axes  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from numpy.typing import NDArray  # noqa: E402

from zpm.files import atomic_write_bytes  # noqa: E402

if TYPE_CHECKING:
    from zpm.scenario import Scenario

__all__ = [
    "PEAK_PCT_LABEL",
    "FigureLabels",
    "MarkerSpec",
    "figure_png",
    "peak_pct_axis",
    "plot_outcomes",
    "save_png",
    "single_axes",
]

#: y label of a peak-momentum axis in % of h_sat
PEAK_PCT_LABEL = "peak |h| (% of h_sat)"

#: a marker series: Matplotlib format string and line keywords (colour, size, ...)
MarkerSpec = tuple[str, Mapping[str, Any]]


@dataclass(frozen=True)
class FigureLabels:
    """What the figures of one maneuver are labelled with, passed whole to every writer.

    ``title`` heads each figure; ``h_sat`` (momentum unit) is the capacity line of the
    momentum panels; ``momentum_unit`` and ``time_unit`` label the axes.
    """

    title: str
    h_sat: float
    momentum_unit: str
    time_unit: str = "s"

    @classmethod
    def of(cls, scenario: Scenario, title: str) -> FigureLabels:
        """The labels of ``scenario``'s figures under ``title``."""
        return cls(
            title=title,
            h_sat=float(scenario.h_sat),
            momentum_unit=scenario.units.momentum,
            time_unit=scenario.units.time,
        )


def single_axes(
    figsize: tuple[float, float], title: str, *, title_size: str | None = None
) -> tuple[Figure, Axes]:
    """A constrained-layout figure with one set of axes and ``title`` as its suptitle."""
    fig = Figure(figsize=figsize, layout="constrained")
    ax = fig.subplots()
    if title_size is None:
        fig.suptitle(title)
    else:
        fig.suptitle(title, fontsize=title_size)
    return fig, ax


def figure_png(fig: Figure, dpi: int) -> bytes:
    """``fig`` rendered as PNG bytes at ``dpi``."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    return buf.getvalue()


def save_png(fig: Figure, path: str | os.PathLike[str], dpi: int) -> Path:
    """Write ``fig`` as a PNG file at ``path`` (atomically); returns the path."""
    return atomic_write_bytes(path, figure_png(fig, dpi))


def plot_outcomes(
    ax: Axes,
    x: NDArray[np.float64],
    y: NDArray[np.float64],
    bad: NDArray[np.bool_],
    *,
    ok: MarkerSpec,
    failed: MarkerSpec,
    prefix: str = "",
) -> None:
    """Campaign samples as markers: successes (``ok``) and failures (``failed``: the
    saturated samples, ``bad``), each labelled with its count after ``prefix``.
    """
    ok_format, ok_style = ok
    failed_format, failed_style = failed
    ax.plot(
        x[~bad],
        y[~bad],
        ok_format,
        label=f"{prefix}not saturated ({int((~bad).sum())})",
        **ok_style,
    )
    ax.plot(
        x[bad],
        y[bad],
        failed_format,
        label=f"{prefix}saturated = failed ({int(bad.sum())})",
        **failed_style,
    )


def peak_pct_axis(
    ax: Axes,
    lowest: float,
    h_max_pct: float | None,
    *,
    h_sat_colour: str,
    h_sat_width: float,
    h_max_width: float,
) -> None:
    """The vertical axis of peak momentum in % of h_sat: the 100 % line (h_sat,
    capacity, solid), h_max (design bound, dashed) when given, limits from
    ``lowest`` (and h_max) down in 5 % steps to 104 %, the label and the grid.
    """
    ax.axhline(
        100.0,
        color=h_sat_colour,
        linestyle="-",
        linewidth=h_sat_width,
        label="h_sat = 100 % (capacity)",
    )
    if h_max_pct is not None:
        ax.axhline(
            h_max_pct,
            color="tab:brown",
            linestyle=(0, (6, 3)),
            linewidth=h_max_width,
            label=f"h_max = {h_max_pct:.1f} % of h_sat (design bound)",
        )
        lowest = min(lowest, h_max_pct)
    ax.set_ylim(max(0.0, 5.0 * np.floor((lowest - 5.0) / 5.0)), 104.0)
    ax.set_ylabel(PEAK_PCT_LABEL)
    ax.grid(True, alpha=0.3)
