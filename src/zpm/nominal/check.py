"""A nominal against the scenario it is flown in, and a warm start against its solve.

:func:`check_nominal_for` is the one check of a nominal against a scenario, whatever
the nominal's origin: :func:`load_nominal` (every nominal read from disk, library and
command line) and the entries of :func:`zpm.fly`, :func:`zpm.fly_guided`,
:func:`zpm.build_context` and :func:`zpm.run_study` call it.  It refuses, in this order:

1. another scenario's nominal (by name);
2. malformed arrays (:func:`zpm.nominal.solution.malformed`: shapes against the order
   and formulation, finite values, increasing times);
3. a nominal of an edited scenario: horizon, momentum bound, node times against the
   mesh on ``[t0, tf]``, boundary states to :data:`MATCH_ATTITUDE_RAD` and
   :data:`MATCH_MOMENTUM_FRACTION` (sign of the quaternion ignored);
4. a nominal that is not a solution of the scenario's problem: every condition a
   fresh solve must pass (:func:`zpm.nominal.verify.violations`: boundary states to
   1e-6, the momentum bound at the nodes, the slack invariant of S, the torque limit,
   and the collocation defects (N1) recomputed with the scenario's model).

Step 4 is what a file edited by hand breaks (its controls multiplied, its momentum
scaled).  The whole check costs milliseconds once the model function is built (tens
of ms, once per process): best of 20 on a loaded machine, 2 ms for 12A.1 (N = 24) and
12 ms for 13A.1 (101 nodes on ten segments).

Errors are :class:`~zpm.nominal.solution.NominalError` (a ``ValueError``) with a
one-line message naming the file (or ``nominal``) and the condition, and a ``reason``
(:mod:`zpm.errors`) where solving again is the fix.  :func:`check_warm_start` is the
check of a warm start at the entry of :func:`zpm.solve`.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from zpm import attitude, errors
from zpm.nominal import verify
from zpm.nominal.solution import NOMINAL_JSON, NominalError, Solution, malformed
from zpm.scenario import NODES_RANGE, Scenario

__all__ = [
    "NOMINAL_JSON",
    "check_nominal",
    "check_nominal_for",
    "check_warm_start",
    "load_nominal",
    "nominal_file",
]

# Match of a nominal against its scenario (the NLP meets the boundary conditions to
# ~1e-10; these catch a nominal of an edited scenario before the finer checks of
# zpm.nominal.verify name the condition).
MATCH_RTOL = 1e-9
MATCH_ATTITUDE_RAD = 1e-3
MATCH_MOMENTUM_FRACTION = 1e-3


def nominal_file(path: str | os.PathLike[str]) -> Path:
    """``path`` itself if it is a file, else ``path/nominal.json``; NominalError if absent."""
    path = Path(path)
    if path.is_file():
        return path
    candidate = path / NOMINAL_JSON
    if path.is_dir() and candidate.is_file():
        return candidate
    if path.is_dir():
        raise NominalError(
            f"{path}: no {NOMINAL_JSON} in this directory", reason=errors.SOLVE_FIRST
        )
    raise NominalError(f"{path}: no such nominal directory or file")


def check_nominal_for(
    scenario: Scenario,
    nominal: Solution,
    where: str | os.PathLike[str] = "nominal",
    formulation: str | None = None,
) -> None:
    """Refuse a ``nominal`` that is not a valid solution of ``scenario`` (module docstring).

    ``where`` names the nominal in the message (its file, or ``nominal``);
    ``formulation``, when given, is the formulation the caller needs.
    """
    if not isinstance(nominal, Solution):
        raise NominalError(f"{where} must be a zpm.nominal.Solution, got {type(nominal).__name__}")
    name = nominal.scenario_name
    if name != scenario.name:
        raise NominalError(
            f"{where}: solves scenario {name!r}, not {scenario.name!r}; pass the matching scenario",
            reason=errors.OTHER_SCENARIO,
        )
    problem = malformed(nominal)
    if problem is None and not NODES_RANGE[0] <= nominal.order <= NODES_RANGE[1]:
        problem = f"order {nominal.order} is outside [{NODES_RANGE[0]}, {NODES_RANGE[1]}]"
    if problem is not None:
        raise NominalError(f"{where}: malformed nominal: {problem}", reason=errors.RESOLVE)
    if formulation is not None and nominal.formulation != formulation:
        raise NominalError(
            f"{where}: has formulation {nominal.formulation!r}, but {formulation!r} is "
            f"needed here; solve the nominal with formulation {formulation!r}"
        )
    for attr in ("t0", "tf", "h_max"):
        mine, theirs = float(getattr(scenario, attr)), float(getattr(nominal, attr))
        if not math.isclose(mine, theirs, rel_tol=MATCH_RTOL, abs_tol=MATCH_RTOL):
            raise NominalError(
                f"{where}: nominal has {attr} = {theirs:g} but scenario {scenario.name!r} "
                f"has {mine:g}",
                reason=errors.RESOLVE,
            )
    nodes = nominal.grid.times(nominal.t0, nominal.tf)
    off = float(np.abs(nominal.times - nodes).max())
    if not off <= MATCH_RTOL * (nominal.tf - nominal.t0):
        raise NominalError(
            f"{where}: node times differ from the LGL nodes of its mesh on [t0, tf] by {off:.3g} s",
            reason=errors.RESOLVE,
        )
    for idx, end in ((0, scenario.initial), (-1, scenario.final)):
        angle = float(attitude.error_angle(end.quaternion, nominal.states[idx, 6:10]))
        dh = float(np.linalg.norm(nominal.states[idx, 3:6] - end.momentum))
        if angle > MATCH_ATTITUDE_RAD or dh > MATCH_MOMENTUM_FRACTION * scenario.h_sat:
            which = "initial" if idx == 0 else "final"
            raise NominalError(
                f"{where}: nominal's {which} state differs from that of scenario {scenario.name!r} "
                f"(attitude by {np.degrees(angle):.3g} deg, momentum by {dh:.4g}); "
                f"the scenario was changed since{_or_edited(where)}",
                reason=errors.STALE,
            )
    _check_problem(scenario, nominal, where)


def _or_edited(where: object) -> str:
    return ", or the file was edited" if isinstance(where, os.PathLike) else ""


def _check_problem(scenario: Scenario, nominal: Solution, where: object) -> None:
    """Step 4 of the module docstring: the conditions a fresh solve passes."""
    if isinstance(where, os.PathLike):
        cause = "the file was edited or is damaged, or the scenario was changed since"
    else:
        cause = f"it is not a solution of scenario {scenario.name!r}"
    value, node, state = verify.largest_defect(scenario, nominal)
    if not value <= verify.DEFECT_TOL:
        raise NominalError(
            f"{where}: collocation defect {value:.2g} at node {node} (state {state}) exceeds "
            f"{verify.DEFECT_TOL:g}; {cause}",
            reason=errors.RESOLVE,
        )
    found = verify.violations(scenario, nominal, defects=False)
    if found:
        raise NominalError(f"{where}: breaks {found[0]}; {cause}", reason=errors.RESOLVE)


def check_nominal(sol: Solution, s: Scenario, where: str | os.PathLike[str]) -> None:
    """:func:`check_nominal_for` with the older argument order (nominal first)."""
    check_nominal_for(s, sol, where)


def load_nominal(path: str | os.PathLike[str], s: Scenario) -> tuple[Solution, Path]:
    """The nominal in ``path`` (a directory or a .json file), verified against ``s``."""
    file = nominal_file(path)
    sol = Solution.load(file)
    check_nominal_for(s, sol, file)
    return sol, file


def check_warm_start(scenario: Scenario, formulation: str, warm: Solution | None) -> None:
    """Refuse a warm start :func:`zpm.solve` cannot use, before any NLP is built.

    Compatible means: a well-formed solution (:func:`~zpm.nominal.solution.malformed`)
    of the same formulation (the same states and multipliers) and of the same scenario
    by name, whose horizon overlaps ``scenario``'s.  Its horizon, mesh, order, initial
    state and ``h_max`` may differ: re-optimisation (:mod:`zpm.correction.reopt`)
    warm-starts the tail ``[t_c, t_f]`` from a measured state with the full nominal.
    """
    if warm is None:
        return
    if not isinstance(warm, Solution):
        raise NominalError(f"warm_start must be a zpm.nominal.Solution, got {type(warm).__name__}")
    problem = malformed(warm)
    if problem is not None:
        raise NominalError(f"warm_start: malformed solution: {problem}")
    if warm.formulation != formulation:
        raise NominalError(
            f"warm_start: is formulation {warm.formulation!r} but {formulation!r} was asked; "
            "warm-start from a solution of the same formulation"
        )
    if warm.scenario_name != scenario.name:
        raise NominalError(
            f"warm_start: solves scenario {warm.scenario_name!r}, not {scenario.name!r}; "
            "warm-start from a solution of this scenario (any horizon or mesh) or omit it"
        )
    if not max(warm.t0, scenario.t0) < min(warm.tf, scenario.tf):
        raise NominalError(
            f"warm_start: its horizon [{warm.t0:g}, {warm.tf:g}] s does not overlap "
            f"[{scenario.t0:g}, {scenario.tf:g}] s"
        )
