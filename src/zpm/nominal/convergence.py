"""Mesh convergence of a nominal solve: the chosen LGL mesh against a refined one.

A transcription is trusted when refining its mesh no longer changes what the
corrections use.  :func:`mesh_convergence` solves the scenario on a mesh and
on its refinement (every segment's order times ``factor``, rounded up) and
reports, for each: the cost, the peak ``|h|`` at the nodes, the Hamiltonian
variation ``std(H) / |mean(H)|`` (``H`` is constant along the optimum of this
autonomous fixed-time problem, docs/method.md §5.5) and, between them, the relative
change of cost and peak and the costate variation

    max_i max_k |λ_i(t_k) − λ_i^fine(t_k)| / max_k |λ_i^fine(t_k)|

over the refined mesh's nodes ``t_k`` and the costate components ``i``
(the chosen mesh's costates interpolated there).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from zpm.lgl import Mesh, mesh
from zpm.nominal.problem import scenario_mesh, solve

if TYPE_CHECKING:
    from zpm.nominal.solution import Solution
    from zpm.scenario import Scenario


def refined(grid: Mesh, factor: float = 1.5) -> Mesh:
    """The same breakpoints with every order multiplied by ``factor`` (rounded up)."""
    if not factor > 1.0:
        raise ValueError(f"refinement factor must be > 1, got {factor}")
    orders = [int(math.ceil(n * factor)) for n in grid.orders]
    return mesh(orders, list(grid.breaks[1:-1]) if grid.segments > 1 else None)


def hamiltonian_variation(sol: Solution) -> float:
    """``std(H) / |mean(H)|`` over the nodes."""
    h = np.asarray(sol.hamiltonian)
    return float(np.std(h) / abs(np.mean(h)))


@dataclass(frozen=True)
class MeshReport:
    """One mesh's figures (physical units) and its cold solve time."""

    segments: tuple[int, ...]
    breakpoints: tuple[float, ...]
    cost: float
    effort: float
    peak_momentum: float
    hamiltonian_variation: float
    iterations: int
    solve_time_s: float

    @classmethod
    def of(cls, sol: Solution, elapsed: float) -> MeshReport:
        """The report of ``sol``, whose cold solve took ``elapsed`` s."""
        return cls(
            segments=sol.grid.orders,
            breakpoints=sol.grid.breaks[1:-1],
            cost=float(sol.cost),
            effort=float(sol.effort),
            peak_momentum=float(sol.peak_momentum),
            hamiltonian_variation=hamiltonian_variation(sol),
            iterations=int(sol.iterations),
            solve_time_s=float(elapsed),
        )

    def to_json_dict(self) -> dict[str, Any]:
        """The report as a JSON object, one key per field."""
        return {
            "segments": list(self.segments),
            "breakpoints": list(self.breakpoints),
            "cost": self.cost,
            "effort": self.effort,
            "peak_momentum": self.peak_momentum,
            "hamiltonian_variation": self.hamiltonian_variation,
            "iterations": self.iterations,
            "solve_time_s": self.solve_time_s,
        }


def costate_variation(sol: Solution, fine: Solution) -> float:
    """Largest relative costate difference, per component, at the nodes of ``fine``."""
    lam = sol.costate_at(fine.times)
    ref = fine.costates
    scale = np.abs(ref).max(axis=0)
    scale = np.where(scale > 0.0, scale, 1.0)
    return float((np.abs(lam - ref).max(axis=0) / scale).max())


def mesh_convergence(
    scenario: Scenario,
    formulation: str,
    grid: Mesh | None = None,
    factor: float = 1.5,
) -> dict[str, Any]:
    """Solve on ``grid`` (default the scenario's mesh) and on its refinement; compare.

    Raises :class:`zpm.nominal.ConvergenceError` if either solve fails.
    """
    base_mesh = scenario_mesh(scenario) if grid is None else grid
    fine_mesh = refined(base_mesh, factor)
    out: dict[str, Any] = {"scenario": scenario.name, "formulation": formulation}
    sols = []
    for label, m in (("chosen", base_mesh), ("refined", fine_mesh)):
        t0 = time.perf_counter()
        sol = solve(scenario, formulation, mesh=m)
        sols.append(sol)
        out[label] = MeshReport.of(sol, time.perf_counter() - t0).to_json_dict()
    base, fine = sols
    out["cost_change"] = abs(base.cost / fine.cost - 1.0)
    out["peak_momentum_change"] = abs(base.peak_momentum / fine.peak_momentum - 1.0)
    out["costate_variation"] = costate_variation(base, fine)
    return out
