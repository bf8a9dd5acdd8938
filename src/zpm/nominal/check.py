"""A loaded nominal against the scenario it is flown in.

:func:`load_nominal` reads ``DIR/nominal.json`` (or a ``.json`` file) and
:func:`check_nominal` refuses a nominal that is not a well-formed solution of this very
scenario: another scenario's, one whose arrays do not match its order, or one of a
scenario edited since (horizon, momentum bound, boundary states).  Errors are
:class:`~zpm.nominal.solution.NominalError` (a ``ValueError``) with a one-line message
and, where solving again is the fix, a ``reason`` (:mod:`zpm.errors`).
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from zpm import attitude, errors
from zpm.nominal.model import FORMULATIONS, canonical_formulation
from zpm.nominal.solution import NOMINAL_JSON, NominalError, Solution
from zpm.scenario import NODES_RANGE, Scenario

__all__ = ["NOMINAL_JSON", "check_nominal", "load_nominal", "nominal_file"]

# Sanity bounds for a loaded nominal against its scenario (the NLP meets the
# boundary conditions to ~1e-10; these only catch a nominal of an edited scenario).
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


def check_nominal(sol: Solution, s: Scenario, where: str | os.PathLike[str]) -> None:
    """A loaded nominal must be a well-formed solution of this very scenario."""
    if sol.scenario_name != s.name:
        raise NominalError(
            f"{where}: nominal is for scenario {sol.scenario_name!r}, not {s.name!r}; "
            "pass the matching scenario",
            reason=errors.OTHER_SCENARIO,
        )
    k = sol.order + 1
    slack = sol.formulation in FORMULATIONS and canonical_formulation(sol.formulation) == "slack"
    shapes_ok = (
        sol.formulation in FORMULATIONS
        and NODES_RANGE[0] <= sol.order <= NODES_RANGE[1]
        and sol.times.shape == (k,)
        and sol.states.shape == (k, 11 if slack else 10)
        and sol.controls.ndim == 2
        and sol.controls.shape[0] == k
    )
    if not shapes_ok:
        raise NominalError(f"{where}: malformed nominal (array shapes do not match its order)")
    if not (np.all(np.isfinite(sol.states)) and np.all(np.isfinite(sol.controls))):
        raise NominalError(f"{where}: malformed nominal (non-finite states or controls)")
    for attr in ("t0", "tf", "h_max"):
        mine, theirs = float(getattr(s, attr)), float(getattr(sol, attr))
        if not math.isclose(mine, theirs, rel_tol=MATCH_RTOL, abs_tol=MATCH_RTOL):
            raise NominalError(
                f"{where}: nominal has {attr} = {theirs:g} but scenario {s.name!r} has {mine:g}",
                reason=errors.RESOLVE,
            )
    for idx, end in ((0, s.initial), (-1, s.final)):
        angle = float(attitude.error_angle(end.quaternion, sol.states[idx, 6:10]))
        dh = float(np.linalg.norm(sol.states[idx, 3:6] - end.momentum))
        if angle > MATCH_ATTITUDE_RAD or dh > MATCH_MOMENTUM_FRACTION * s.h_sat:
            which = "initial" if idx == 0 else "final"
            raise NominalError(
                f"{where}: nominal's {which} state differs from scenario {s.name!r}; "
                "the scenario was changed since",
                reason=errors.STALE,
            )


def load_nominal(path: str | os.PathLike[str], s: Scenario) -> tuple[Solution, Path]:
    """The nominal in ``path`` (a directory or a .json file), checked against ``s``."""
    file = nominal_file(path)
    try:
        sol = Solution.load(file)
    except KeyError as err:
        raise NominalError(
            f"{file}: not a nominal file (missing key {err})", reason=errors.RESOLVE
        ) from err
    except (OSError, ValueError, TypeError, AttributeError) as err:
        reason = err.reason if isinstance(err, errors.ReasonedError) else None
        raise NominalError(
            f"{file}: not a usable nominal: {' '.join(str(err).split())}", reason=reason
        ) from err
    check_nominal(sol, s, file)
    return sol, file
