"""The nominal optimal maneuver: states, controls, costates on the LGL grid (docs/method.md §5).

All arrays are in the scenario's physical units (see
:class:`zpm.nominal.model.Scales` for how they relate to the scaled NLP).
Between nodes the solution is evaluated by barycentric Lagrange
interpolation (docs/method.md §4); quaternions are re-normalised after interpolation.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from zpm import attitude, errors
from zpm.lgl import Mesh
from zpm.lgl import mesh as make_mesh
from zpm.nominal.model import FORMULATION_ALIASES
from zpm.nominal.transcription import NLPResult
from zpm.state import MOMENTUM, OMEGA, QUATERNION
from zpm.types import FloatArray

STATE_NAMES = ("omega_x", "omega_y", "omega_z", "h_x", "h_y", "h_z", "q0", "q1", "q2", "q3", "a")
CONTROL_NAMES = ("u_x", "u_y", "u_z", "u_a")
FORMAT_VERSION = 1
NOMINAL_JSON = "nominal.json"


class NominalError(errors.ReasonedError, ValueError):
    """A nominal file or solution that cannot be used (one line; ``reason``: zpm.errors)."""


@dataclass(frozen=True)
class Solution:
    """A converged nominal maneuver.

    Attributes (``K = N + 1`` nodes; ``n = 10`` for formulation Z, 11 for S)
    ----------
    scenario_name : scenario it solves
    formulation : ``"inequality"`` (Z) or ``"slack"`` (S)
    order : LGL order ``N``; on a multi-segment mesh the total order ``Σ N_s``
        (``K = order + 1`` distinct nodes, junctions counted once)
    t0, tf : horizon (s)
    times : node times (K,), s, increasing (a junction once)
    states : (K, n) ``[ω (rad/s), h (momentum unit), q, (a)]``
    controls : (K, m) CMG torque ``u`` (torque unit) ``[, u_a]``
    costates : (K, n) ``λ`` by the covector mapping (H2), cost units per state unit
    path_multipliers : (K,) ``μ`` of the path constraint (H2)
    nu_initial, nu_terminal : boundary-condition multipliers (physical units)
    hamiltonian : (K,) ``H`` of (H1) at the nodes
    cost : objective value (torque² · time)
    h_max : momentum bound used
    status, iterations : IPOPT's return status and iteration count
    solve_time_s : wall time to build (if not cached) and solve the NLP
    mesh : the LGL mesh (:class:`zpm.lgl.Mesh`); ``None`` is the single
        segment of order ``order``
    torque_max : the CMG torque limit ``|u| ≤ τ_max`` imposed at every node, or ``None``
    torque_multipliers : (K,) multipliers of ``uᵀu − τ_max² ≤ 0`` (H2), or ``None``
    peak_weight : ``w`` of a lowest-peak design (objective ``∫uᵀu dt + w γ``), or ``None``
    gamma : its optimal bound ``γ*`` on ``|h|²`` (momentum²); ``√γ*`` is the peak it allows
    """

    scenario_name: str
    formulation: str
    order: int
    t0: float
    tf: float
    times: FloatArray
    states: FloatArray
    controls: FloatArray
    costates: FloatArray
    path_multipliers: FloatArray
    nu_initial: FloatArray
    nu_terminal: FloatArray
    hamiltonian: FloatArray
    cost: float
    h_max: float
    status: str
    iterations: int
    solve_time_s: float = field(compare=False)  # a measurement, not part of the design
    nlp: NLPResult | None = field(default=None, repr=False, compare=False)
    mesh: Mesh | None = None
    torque_max: float | None = None
    torque_multipliers: FloatArray | None = None
    peak_weight: float | None = None
    gamma: float | None = None

    @property
    def grid(self) -> Mesh:
        """The mesh of the nodes (one segment of order ``order`` unless multi-segment)."""
        return self.mesh if self.mesh is not None else make_mesh(self.order)

    @property
    def segments(self) -> int:
        return self.grid.segments

    @property
    def quadrature_weights(self) -> FloatArray:
        """Composite LGL weights in time (K,): ``Σ_k W_k f(t_k) ≈ ∫ f dt`` (s)."""
        return self.grid.weights(self.t0, self.tf)

    @property
    def effort(self) -> float:
        """Control effort ``∫ uᵀu dt`` of the CMG torque, by LGL quadrature (torque² · time).

        One definition for both formulations: ``cost`` is each formulation's own
        objective (Z: ``∫ uᵀu dt``, equal to this; S: ``½ ∫ (uᵀu + u_a²) dt``).
        """
        return float(self.quadrature_weights @ np.sum(self.controls[:, 0:3] ** 2, axis=1))

    # -- node quantities ---------------------------------------------------------------
    @property
    def omega(self) -> FloatArray:
        return self.states[:, OMEGA]

    @property
    def momentum(self) -> FloatArray:
        return self.states[:, MOMENTUM]

    @property
    def quaternion(self) -> FloatArray:
        return self.states[:, QUATERNION]

    @property
    def torque(self) -> FloatArray:
        return self.controls[:, 0:3]

    @property
    def momentum_norm(self) -> FloatArray:
        return np.linalg.norm(self.momentum, axis=1)

    @property
    def euler(self) -> FloatArray:
        """(K, 3) ``(roll, pitch, yaw)`` in rad at the nodes."""
        return attitude.to_euler(self.quaternion)

    @property
    def peak_momentum(self) -> float:
        """Peak ``|h|`` over the nodes: the quantity the NLP constrains.

        For formulation Z the continuous optimum rides on ``h_max`` (docs/method.md §5.2)
        and this equals ``h_max`` to solver tolerance.
        """
        return float(self.momentum_norm.max())

    @property
    def peak_momentum_interpolated(self) -> float:
        """Peak ``|h|`` of the barycentric interpolant, sampled densely between nodes.

        On an active bound (formulation Z) the interpolant overshoots ``h_max``
        slightly between nodes (the constrained arc has corners a polynomial
        cannot follow); the overshoot shrinks as the order grows.
        """
        t = np.linspace(self.t0, self.tf, 20 * self.order + 1)
        dense = np.linalg.norm(self.state_at(t)[:, MOMENTUM], axis=1).max()
        return float(max(dense, self.peak_momentum))

    # -- evaluation between nodes ----------------------------------------------------
    def _interp(self, values: FloatArray, t: ArrayLike) -> FloatArray:
        ta = np.atleast_1d(np.asarray(t, dtype=float))
        if np.any(ta < self.t0 - 1e-9 * max(1.0, abs(self.tf))) or np.any(
            ta > self.tf + 1e-9 * max(1.0, abs(self.tf))
        ):
            raise ValueError(
                f"time outside the maneuver [{self.t0}, {self.tf}] s: [{ta.min()}, {ta.max()}]"
            )
        return self.interpolation_matrix(ta) @ values

    def interpolation_matrix(self, t: ArrayLike) -> FloatArray:
        """Barycentric interpolation matrix from the nodes to times ``t`` (clipped to [t0, tf])."""
        return self.grid.interpolation_matrix(t, self.t0, self.tf)

    def state_at(self, t: ArrayLike) -> FloatArray:
        """States at times ``t`` (barycentric interpolation; unit quaternion)."""
        x = self._interp(self.states, t)
        x[:, QUATERNION] = attitude.normalize(x[:, QUATERNION])
        return x

    def control_at(self, t: ArrayLike) -> FloatArray:
        return self._interp(self.controls, t)

    def costate_at(self, t: ArrayLike) -> FloatArray:
        return self._interp(self.costates, t)

    def path_multiplier_at(self, t: ArrayLike) -> FloatArray:
        return self._interp(self.path_multipliers[:, None], t)[:, 0]

    # -- serialisation --------------------------------------------------------------------
    def summary(self, units: dict[str, str] | None = None) -> dict[str, Any]:
        return {
            "status": self.status,
            "formulation": self.formulation,
            "scenario": self.scenario_name,
            "nodes": self.order + 1,
            "order": self.order,
            "segments": list(self.grid.orders),
            "breakpoints": list(self.grid.breaks[1:-1]),
            "cost": self.cost,
            "effort": self.effort,
            "peak_momentum": self.peak_momentum,
            "peak_momentum_interpolated": self.peak_momentum_interpolated,
            "h_max": self.h_max,
            "solve_time_s": self.solve_time_s,
            "iterations": self.iterations,
            "units": units or {},
        }

    def to_json_dict(self, units: dict[str, str] | None = None) -> dict[str, Any]:
        n, m = self.states.shape[1], self.controls.shape[1]
        return {
            "format_version": FORMAT_VERSION,
            **self.summary(units),
            "t0": self.t0,
            "tf": self.tf,
            "state_names": list(STATE_NAMES[:n]),
            "control_names": list(CONTROL_NAMES[:m]),
            "times": self.times.tolist(),
            "states": self.states.tolist(),
            "controls": self.controls.tolist(),
            "costates": self.costates.tolist(),
            "path_multipliers": self.path_multipliers.tolist(),
            "nu_initial": self.nu_initial.tolist(),
            "nu_terminal": self.nu_terminal.tolist(),
            "hamiltonian": self.hamiltonian.tolist(),
            "torque_max": self.torque_max,
            "peak_weight": self.peak_weight,
            "gamma": self.gamma,
            "peak_bound": None if self.gamma is None else float(np.sqrt(self.gamma)),
            "torque_multipliers": (
                None if self.torque_multipliers is None else self.torque_multipliers.tolist()
            ),
        }

    def save(self, path: str | os.PathLike[str], units: dict[str, str] | None = None) -> None:
        Path(path).write_text(json.dumps(self.to_json_dict(units), indent=1))

    @classmethod
    def from_json_dict(cls, d: dict[str, Any]) -> Solution:
        if d.get("format_version") != FORMAT_VERSION:
            raise NominalError(
                f"nominal.json format_version must be {FORMAT_VERSION}, "
                f"got {d.get('format_version')!r}",
                reason=errors.STALE,
            )
        if d.get("status") != "Solve_Succeeded" and not str(d.get("status", "")).startswith(
            "Solved"
        ):
            raise NominalError(f"nominal.json holds a failed solve (status {d.get('status')!r})")
        arr = lambda k: np.asarray(d[k], dtype=float)  # noqa: E731
        return cls(
            scenario_name=str(d["scenario"]),
            # files written before the rename name formulation Z "zpm"
            formulation=FORMULATION_ALIASES.get(str(d["formulation"]), str(d["formulation"])),
            order=int(d["order"]),
            t0=float(d["t0"]),
            tf=float(d["tf"]),
            times=arr("times"),
            states=arr("states"),
            controls=arr("controls"),
            costates=arr("costates"),
            path_multipliers=arr("path_multipliers"),
            nu_initial=arr("nu_initial"),
            nu_terminal=arr("nu_terminal"),
            hamiltonian=arr("hamiltonian"),
            cost=float(d["cost"]),
            h_max=float(d["h_max"]),
            status=str(d["status"]),
            iterations=int(d["iterations"]),
            solve_time_s=float(d["solve_time_s"]),
            mesh=_mesh_from_json(d),
            torque_max=None if d.get("torque_max") is None else float(d["torque_max"]),
            peak_weight=None if d.get("peak_weight") is None else float(d["peak_weight"]),
            gamma=None if d.get("gamma") is None else float(d["gamma"]),
            torque_multipliers=(
                None if d.get("torque_multipliers") is None else arr("torque_multipliers")
            ),
        )

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> Solution:
        return cls.from_json_dict(json.loads(Path(path).read_text()))


def _mesh_from_json(d: dict[str, Any]) -> Mesh | None:
    """The mesh of a nominal.json (files before multi-segment meshes hold one segment)."""
    if "segments" not in d:
        return None
    orders = [int(n) for n in d["segments"]]
    m = make_mesh(orders, d.get("breakpoints", []))
    if m.order != int(d["order"]):
        raise NominalError(
            f"nominal.json segments {orders} do not add up to its order {d['order']}",
            reason=errors.STALE,
        )
    return None if m.segments == 1 else m
