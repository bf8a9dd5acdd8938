"""Result files of a nominal solve and of a flight: their JSON content, paths and writers.

Layout of one result directory (the ``zpm`` command's ``--out``):

* nominal — ``nominal.json`` (:func:`nominal_json`), the figures
  ``euler.png``, ``rates.png``, ``momentum.png`` and its command table
  ``commands.csv``, ``commands.json`` (:mod:`zpm.command_table`);
* flight — ``simulation.json`` (:func:`simulation_json`) and the figures
  ``flight-euler.png``, ``flight-rates.png``, ``flight-momentum.png``.

The names differ, so a flight may be written next to its nominal.  Every
file is written atomically (:mod:`zpm.files`).
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from zpm import command_table
from zpm._version import __version__
from zpm.files import atomic_write_json
from zpm.modes import LABELS
from zpm.nominal.solution import NOMINAL_JSON, STATE_NAMES
from zpm.report import figures
from zpm.report import guidance as guidance_figures
from zpm.report.plotting import FigureLabels, save_png
from zpm.state import MOMENTUM

if TYPE_CHECKING:
    from zpm.correction.guidance import GuidedFlight
    from zpm.nominal.solution import Solution
    from zpm.plant.perturbation import Perturbation
    from zpm.plant.single import SimulationResult
    from zpm.scenario import Scenario


__all__ = [
    "FLIGHT_JSON",
    "NOMINAL_JSON",
    "SIMULATION_FORMAT_VERSION",
    "FlightFiles",
    "FlightProvenance",
    "NominalFiles",
    "flight_paths",
    "guidance_label",
    "nominal_json",
    "nominal_paths",
    "peak_momentum_interpolated",
    "peak_momentum_node",
    "simulation_json",
    "units_of",
    "write_flight",
    "write_nominal",
]


FLIGHT_JSON = "simulation.json"
SIMULATION_FORMAT_VERSION = 1
_PEAK_SAMPLES_PER_ORDER = 20


def units_of(scenario: Scenario) -> dict[str, str]:
    """Unit labels of the numbers in the result files of ``scenario``."""
    u = scenario.units
    return {
        "inertia": u.inertia,
        "momentum": u.momentum,
        "torque": u.torque,
        "time": u.time,
        "rate": f"rad/{u.time}",
        "angle": "deg",
    }


def peak_momentum_node(solution: Solution) -> float:
    """Max ``|h|`` over the LGL nodes: what the NLP constrains (momentum unit)."""
    return float(np.max(solution.momentum_norm))


def peak_momentum_interpolated(solution: Solution) -> float:
    """Max ``|h|`` of the barycentric interpolant between the nodes (momentum unit).

    Uses the solution's own ``peak_momentum_interpolated`` when it has one,
    else samples the interpolant densely (20 points per order, plus the nodes).
    """
    own = getattr(solution, "peak_momentum_interpolated", None)
    if own is not None:
        return float(own)
    t = np.linspace(solution.t0, solution.tf, _PEAK_SAMPLES_PER_ORDER * solution.order + 1)
    dense = float(np.linalg.norm(solution.state_at(t)[:, MOMENTUM], axis=1).max())
    return max(dense, peak_momentum_node(solution))


# ---------------------------------------------------------------------------
# JSON content


def nominal_json(solution: Solution, scenario: Scenario) -> dict[str, Any]:
    """Content of ``nominal.json``: the solution's own dict (``Solution.to_json_dict``,
    which :meth:`zpm.nominal.Solution.load` reads back) plus both peak-momentum
    measures, ``h_sat`` and provenance.
    """
    data = dict(solution.to_json_dict(units_of(scenario)))
    data.update(
        {
            "peak_momentum_node": peak_momentum_node(solution),
            "peak_momentum_interpolated": peak_momentum_interpolated(solution),
            "h_sat": float(scenario.h_sat),
            "scenario_source": str(scenario.source),
            "zpm_version": __version__,
        }
    )
    return data


@dataclass(frozen=True, eq=False)
class FlightProvenance:
    """What a flight started from, as ``simulation.json`` records it.

    ``perturbation`` of the scenario's initial state; ``nominal_source`` the nominal
    flown (its ``nominal.json``, or how this run solved it); ``initial_state`` the
    perturbed state ``[ω, h, q]`` (10,) the flight started from; ``commands`` where the
    flown command table came from, when it was not the nominal's own (``zpm simulate
    --commands``).  Compared by identity (it holds an array).
    """

    perturbation: Perturbation
    nominal_source: str
    initial_state: ArrayLike
    commands: Mapping[str, Any] | None = None


def _flown(flight: SimulationResult | GuidedFlight) -> tuple[SimulationResult, GuidedFlight | None]:
    """The flown history of ``flight`` and, when it was guided, the guided flight."""
    from zpm.plant.single import SimulationResult  # loaded already by whoever flew it

    if isinstance(flight, SimulationResult):
        return flight, None
    return flight.flight, flight


def _command_interval(result: SimulationResult) -> float:
    """The flight's zero-order-hold command interval, s (every flight written has one)."""
    if result.command_interval is None:
        raise ValueError("a flight written to simulation.json needs its command interval")
    return float(result.command_interval)


def simulation_json(
    flight: SimulationResult | GuidedFlight,
    scenario: Scenario,
    solution: Solution,
    provenance: FlightProvenance,
) -> dict[str, Any]:
    """Content of ``simulation.json``: flight summary, what was flown and the history.

    ``flight`` is the open-loop :class:`zpm.plant.single.SimulationResult` or the
    :class:`zpm.correction.guidance.GuidedFlight` (adding its guidance, update times,
    failed updates and correction compute times).
    """
    result, guided = _flown(flight)
    if guided is not None:
        summary = dict(guided.summary(units_of(scenario)))
    else:
        summary = dict(result.summary(units_of(scenario)))
        summary.update(
            {
                "guidance": "open",
                "update_interval_s": None,
                "update_times_s": [],
                "updates_failed": [],
                "correction_compute_time": {
                    "mean_s": None,
                    "std_s": None,
                    "p99_s": None,
                    "median_s": None,
                    "count": 0,
                },
            }
        )
    return {
        "format_version": SIMULATION_FORMAT_VERSION,
        "scenario": scenario.name,
        "scenario_source": str(scenario.source),
        "zpm_version": __version__,
        **summary,
        "h_max": float(scenario.h_max),
        "command_interval_s": _command_interval(result),
        **({"commands": dict(provenance.commands)} if provenance.commands is not None else {}),
        "perturbation": provenance.perturbation.to_json_dict(),
        "nominal": {
            "source": provenance.nominal_source,
            "formulation": solution.formulation,
            "order": int(solution.order),
            "nodes": int(solution.order) + 1,
            "status": solution.status,
            "cost": float(solution.cost),
            "peak_momentum_node": peak_momentum_node(solution),
            "peak_momentum_interpolated": peak_momentum_interpolated(solution),
        },
        "initial_state": np.asarray(provenance.initial_state, dtype=float).tolist(),
        "final_state": np.asarray(result.final_state, dtype=float).tolist(),
        "state_names": list(STATE_NAMES[:10]),
        "times": np.asarray(result.times, dtype=float).tolist(),
        "states": np.asarray(result.states, dtype=float).tolist(),
        "torques": np.asarray(result.torques, dtype=float).tolist(),
    }


# ---------------------------------------------------------------------------
# writers


@dataclass(frozen=True)
class NominalFiles:
    """Where a nominal was written: its JSON, figures (key -> path) and command table."""

    json: Path
    figures: dict[str, Path]
    commands: tuple[Path, ...] = ()


@dataclass(frozen=True)
class FlightFiles:
    """Where a flight was written: its JSON and figures (key -> path)."""

    json: Path
    figures: dict[str, Path]


def nominal_paths(out_dir: str | os.PathLike[str]) -> list[Path]:
    """Every file :func:`write_nominal` writes into ``out_dir``."""
    out = Path(out_dir)
    return [
        out / NOMINAL_JSON,
        *(out / name for name in figures.NOMINAL_FIGURES.values()),
        *command_table.command_table_paths(out),
    ]


def flight_paths(out_dir: str | os.PathLike[str], guided: bool = False) -> list[Path]:
    """Every file :func:`write_flight` writes into ``out_dir`` (``guided``: with the
    guidance figures of :mod:`zpm.report.guidance`).
    """
    out = Path(out_dir)
    names = list(figures.FLIGHT_FIGURES.values())
    if guided:
        names += list(guidance_figures.GUIDANCE_FIGURES.values())
        names.append(guidance_figures.UPDATE_PEAKS_FIGURE)
    return [out / FLIGHT_JSON, *(out / name for name in names)]


def _title(scenario: Scenario) -> str:
    return f"{scenario.name}: {scenario.description}" if scenario.description else scenario.name


def write_nominal(
    out_dir: str | os.PathLike[str], scenario: Scenario, solution: Solution
) -> NominalFiles:
    """Write ``nominal.json``, the nominal figures and the command table (at the scenario's
    command interval, :func:`zpm.command_table.nominal_table`) into ``out_dir``
    (overwriting).
    """
    out = Path(out_dir)
    data = nominal_json(solution, scenario)
    # figures first: the JSON, written last, marks a complete result directory; a failure
    # part-way (a full disk) leaves none of the set, so a rerun is not refused for it
    with _all_or_nothing(nominal_paths(out)):
        figs = figures.nominal_figures(solution, out, FigureLabels.of(scenario, _title(scenario)))
        table = command_table.nominal_table(solution, scenario)
        tables = tuple(command_table.write_tables(out, scenario, table))
        json_path = atomic_write_json(out / NOMINAL_JSON, data)
        return NominalFiles(json=json_path, figures=figs, commands=tables)


@contextlib.contextmanager
def _all_or_nothing(paths: Sequence[Path]) -> Iterator[None]:
    """On any failure inside, remove ``paths`` (the result set being written) and re-raise.

    Each file is written atomically; this makes the set so: a directory holds the whole
    set or none of it, never figures without their JSON.
    """
    try:
        yield
    except BaseException:
        for p in paths:
            with contextlib.suppress(OSError):
                p.unlink()
        raise


def write_flight(
    out_dir: str | os.PathLike[str],
    scenario: Scenario,
    solution: Solution,
    flight: SimulationResult | GuidedFlight,
    provenance: FlightProvenance,
    open_loop: SimulationResult | None = None,
) -> FlightFiles:
    """Write ``simulation.json`` and the flight figures into ``out_dir`` (overwriting).

    ``flight`` as in :func:`simulation_json`.  A guided flight (a
    :class:`zpm.correction.guidance.GuidedFlight`) also gets the guidance figures:
    variations about the nominal and ``|h|`` against ``open_loop`` (the open-loop
    flight from the same start), when given.
    """
    out = Path(out_dir)
    result, guided = _flown(flight)
    data = simulation_json(flight, scenario, solution, provenance)
    title = (
        f"{_title(scenario)}\nflown with {_command_interval(result):g}-"
        f"{scenario.units.time} commands, perturbation: "
        f"{provenance.perturbation.describe(scenario.units.momentum)}"
    )
    with _all_or_nothing(flight_paths(out, guided=guided is not None)):
        return _write_flight_files(out, scenario, solution, flight, data, title, open_loop)


def _write_flight_files(
    out: Path,
    scenario: Scenario,
    solution: Solution,
    flight: SimulationResult | GuidedFlight,
    data: Any,
    title: str,
    open_loop: SimulationResult | None,
) -> FlightFiles:
    result, guided = _flown(flight)
    extra: dict[str, Path] = {}
    labels = FigureLabels.of(scenario, title)
    if guided is not None:
        label = guidance_label(guided.guidance, guided.update_interval_s)
        flights = [(label, result)]
        if open_loop is not None:
            flights.insert(0, ("open loop", open_loop))
        h_max = float(scenario.h_max)
        extra = guidance_figures.guidance_figures(
            solution, flights, out, labels, h_max=h_max, update_times=guided.update_times
        )
        extra["update_peaks"] = save_png(
            guidance_figures.plot_update_peaks(
                [u.summary() for u in guided.updates], labels, h_max=h_max
            ),
            out / guidance_figures.UPDATE_PEAKS_FIGURE,
            120,
        )
    figs = figures.flight_figures(solution, result, out, labels)
    figs.update(extra)
    return FlightFiles(json=atomic_write_json(out / FLIGHT_JSON, data), figures=figs)


_GUIDANCE_NAMES = {**LABELS, "reopt": "reopt"}  # "reopt every 1000 s" in flight tables


def guidance_label(guidance: str, update_interval_s: float | None) -> str:
    """E.g. ``NOC every 1000 s``, ``MPC initial only``, ``open loop``."""
    name = _GUIDANCE_NAMES.get(guidance, guidance)
    if guidance == "open":
        return name
    if update_interval_s is None:
        return f"{name} initial only"
    return f"{name} every {update_interval_s:g} s"
