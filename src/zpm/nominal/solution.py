"""The nominal optimal maneuver: states, controls, costates on the LGL grid (docs/method.md §5).

All arrays are in the scenario's physical units (see
:class:`zpm.nominal.model.Scales` for how they relate to the scaled NLP).
Between nodes the solution is evaluated by barycentric Lagrange
interpolation (docs/method.md §4); quaternions are re-normalised after interpolation.
"""

from __future__ import annotations

import abc
import dataclasses
import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from zpm import attitude, errors
from zpm.lgl import MAX_ORDER, MAX_SEGMENTS, MIN_ORDER, Mesh
from zpm.lgl import mesh as make_mesh
from zpm.nominal.model import FORMULATION_ALIASES, FORMULATIONS, n_controls, n_states
from zpm.nominal.transcription import NLPResult
from zpm.state import MOMENTUM, OMEGA, QUATERNION
from zpm.types import FloatArray

STATE_NAMES = ("omega_x", "omega_y", "omega_z", "h_x", "h_y", "h_z", "q0", "q1", "q2", "q3", "a")
CONTROL_NAMES = ("u_x", "u_y", "u_z", "u_a")
FORMAT_VERSION = 1
NOMINAL_JSON = "nominal.json"


class NominalError(errors.ReasonedError, ValueError):
    """A nominal file or solution that cannot be used (one line; ``reason``: zpm.errors)."""


class NodeTrajectory(abc.ABC):
    """A trajectory held at nodes, evaluated between them by an interpolation matrix.

    One ``state_at`` / ``control_at`` for the nominal (:class:`Solution`) and for a
    correction's plan (:class:`zpm.correction.corrector.Correction`): a subclass gives
    ``states`` ``(K, n)`` ``[ω, h, q, ...]``, ``controls`` ``(K, m)`` and ``_interp``.
    """

    states: FloatArray
    controls: FloatArray

    @abc.abstractmethod
    def _interp(self, values: FloatArray, t: ArrayLike) -> FloatArray:
        """``values`` at the nodes, interpolated to times ``t``."""

    def state_at(self, t: ArrayLike) -> FloatArray:
        """States at times ``t`` (interpolated; the quaternion re-normalised to unit)."""
        x = self._interp(self.states, t)
        x[:, QUATERNION] = attitude.normalize(x[:, QUATERNION])
        return x

    def control_at(self, t: ArrayLike) -> FloatArray:
        """Controls at times ``t`` (interpolated)."""
        return self._interp(self.controls, t)


@dataclass(frozen=True)
class Solution(NodeTrajectory):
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
    bias_torque : the constant body-frame disturbance ``τ_d`` (3,) of (D1) the design
        model carried (torque unit; the oracle's plans, docs/method.md §11), or ``None``
        for none (every nominal)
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
    bias_torque: FloatArray | None = None

    @property
    def grid(self) -> Mesh:
        """The mesh of the nodes (one segment of order ``order`` unless multi-segment)."""
        return self.mesh if self.mesh is not None else make_mesh(self.order)

    @property
    def segments(self) -> int:
        """Number of mesh segments (1 for the single LGL grid)."""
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
        """(K, 3) body rate ``ω`` at the nodes, rad/s."""
        return self.states[:, OMEGA]

    @property
    def momentum(self) -> FloatArray:
        """(K, 3) CMG momentum ``h`` at the nodes (momentum unit)."""
        return self.states[:, MOMENTUM]

    @property
    def quaternion(self) -> FloatArray:
        """(K, 4) attitude quaternion ``q`` (scalar first) at the nodes."""
        return self.states[:, QUATERNION]

    @property
    def torque(self) -> FloatArray:
        """(K, 3) CMG torque ``u`` at the nodes (torque unit), without formulation S's ``u_a``."""
        return self.controls[:, 0:3]

    @property
    def momentum_norm(self) -> FloatArray:
        """(K,) ``|h|`` at the nodes (momentum unit)."""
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

    def costate_at(self, t: ArrayLike) -> FloatArray:
        """Costates ``λ`` at times ``t`` (interpolated), cost units per state unit."""
        return self._interp(self.costates, t)

    def path_multiplier_at(self, t: ArrayLike) -> FloatArray:
        """Path multiplier ``μ`` at times ``t`` (interpolated)."""
        return self._interp(self.path_multipliers[:, None], t)[:, 0]

    # -- serialisation --------------------------------------------------------------------
    def summary(self, units: dict[str, str] | None = None) -> dict[str, Any]:
        """The solution's figures without its trajectories (the head of ``nominal.json``);
        ``units`` names the scenario's units.
        """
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
        """The whole solution as the ``nominal.json`` object (:meth:`from_json_dict` reads it)."""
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
            "bias_torque": None if self.bias_torque is None else self.bias_torque.tolist(),
        }

    def save(self, path: str | os.PathLike[str], units: dict[str, str] | None = None) -> None:
        """Write :meth:`to_json_dict` to ``path`` as JSON (not atomically)."""
        Path(path).write_text(json.dumps(self.to_json_dict(units), indent=1))

    @classmethod
    def from_json_dict(cls, d: Any) -> Solution:
        """The solution a ``nominal.json`` object holds, its fields and shapes checked.

        Raises :class:`NominalError` naming the first field that is missing, of the
        wrong type or shape, or not finite.  Nothing here knows the scenario:
        :func:`zpm.nominal.check.check_nominal_for` checks the solution against it.
        """
        if not isinstance(d, dict):
            raise NominalError(
                f"not a usable nominal: a JSON object expected, got {type(d).__name__}",
                reason=errors.RESOLVE,
            )
        version = d.get("format_version")
        # bool is an int in Python: JSON true must not pass as version 1
        if type(version) is not int or version != FORMAT_VERSION:
            raise NominalError(
                f"format_version must be {FORMAT_VERSION} (an integer), got {_short(version)}",
                reason=errors.STALE,
            )
        status = d.get("status")
        if not isinstance(status, str) or not (
            status == "Solve_Succeeded" or status.startswith("Solved")
        ):
            raise NominalError(f"holds a failed solve (status {_short(status)})")
        formulation = _field(d, "formulation")
        if formulation == "commands":
            raise NominalError(
                "holds a command-level design (formulation commands), which is flown from "
                "its command table (commands.csv beside it), not as a torque-level nominal",
                reason=errors.COMMAND_DESIGN,
            )
        if not isinstance(formulation, str) or formulation not in (
            *FORMULATIONS,
            *FORMULATION_ALIASES,
        ):
            names = ", ".join(repr(f) for f in (*FORMULATIONS, *FORMULATION_ALIASES))
            raise NominalError(
                f"field formulation must be one of {names}, got {_short(formulation)}",
                reason=errors.RESOLVE,
            )
        scenario_name = _field(d, "scenario")
        if not isinstance(scenario_name, str):
            raise NominalError(
                f"field scenario must be a scenario name, got {_short(scenario_name)}",
                reason=errors.RESOLVE,
            )
        order = _integer(d, "order")
        if not MIN_ORDER <= order <= MAX_ORDER:
            raise NominalError(
                f"field order must be an LGL order in [{MIN_ORDER}, {MAX_ORDER}], got {order}",
                reason=errors.RESOLVE,
            )
        arr = lambda k: _array(d, k)  # noqa: E731
        opt = lambda k: None if d.get(k) is None else _number(d, k)  # noqa: E731
        sol = cls(
            scenario_name=scenario_name,
            # files written before the rename name formulation Z "zpm"
            formulation=FORMULATION_ALIASES.get(formulation, formulation),
            order=order,
            t0=_number(d, "t0"),
            tf=_number(d, "tf"),
            times=arr("times"),
            states=arr("states"),
            controls=arr("controls"),
            costates=arr("costates"),
            path_multipliers=arr("path_multipliers"),
            nu_initial=arr("nu_initial"),
            nu_terminal=arr("nu_terminal"),
            hamiltonian=arr("hamiltonian"),
            cost=_number(d, "cost"),
            h_max=_number(d, "h_max"),
            status=status,
            iterations=_integer(d, "iterations"),
            solve_time_s=_number(d, "solve_time_s"),
            mesh=None,
            torque_max=opt("torque_max"),
            peak_weight=opt("peak_weight"),
            gamma=opt("gamma"),
            torque_multipliers=None
            if d.get("torque_multipliers") is None
            else arr("torque_multipliers"),
            bias_torque=None if d.get("bias_torque") is None else arr("bias_torque"),
        )
        problem = malformed(sol)
        if problem is not None:
            raise NominalError(f"malformed nominal: {problem}", reason=errors.RESOLVE)
        # the mesh is built once the arrays are known to fit its order (an LGL grid
        # costs O(N²): a huge order in a small file is refused above, not built)
        return dataclasses.replace(sol, mesh=_mesh_from_json(d))

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> Solution:
        """The solution in a ``nominal.json`` file; :class:`NominalError` naming the file.

        The file's own consistency is checked (:meth:`from_json_dict`), not whether it
        solves a scenario: read a nominal to fly with
        :func:`zpm.nominal.check.load_nominal`, which checks it against its scenario
        like a fresh solve.
        """
        file = Path(path)
        try:
            data = json.loads(file.read_text())
            return cls.from_json_dict(data)
        except NominalError as err:
            raise NominalError(f"{file}: {err}", reason=err.reason) from err
        except RecursionError as err:
            # json (and NumPy on the arrays) recurse once per nesting level
            raise NominalError(
                f"{file}: not a nominal file (JSON nested too deeply)", reason=errors.RESOLVE
            ) from err
        except KeyError as err:
            raise NominalError(
                f"{file}: not a nominal file (missing key {err})", reason=errors.RESOLVE
            ) from err
        except (OSError, ValueError, TypeError) as err:
            raise NominalError(
                f"{file}: not a usable nominal: {' '.join(str(err).split())}",
                reason=errors.RESOLVE,
            ) from err


def malformed(sol: Solution) -> str | None:
    """What makes ``sol``'s arrays unusable, as a phrase naming the field; ``None`` if nothing.

    Shapes follow from the order and formulation (``K = order + 1`` nodes, ``n`` states,
    ``m`` controls); every value must be finite, the horizon and ``h_max`` positive
    and the node times strictly increasing.
    """
    if sol.formulation not in FORMULATIONS:
        return f"formulation {sol.formulation!r} is not one of {', '.join(FORMULATIONS)}"
    if not isinstance(sol.order, int | np.integer) or isinstance(sol.order, bool):
        return f"order must be an integer, got {sol.order!r}"
    if sol.mesh is not None and (not isinstance(sol.mesh, Mesh) or sol.mesh.order != sol.order):
        return f"its mesh is not a zpm.lgl.Mesh of order {sol.order}"
    k = int(sol.order) + 1
    n, m = n_states(sol.formulation), n_controls(sol.formulation)
    expected: dict[str, tuple[int, ...]] = {
        "times": (k,),
        "states": (k, n),
        "controls": (k, m),
        "costates": (k, n),
        "path_multipliers": (k,),
        "nu_initial": (n,),
        "nu_terminal": (9,),
        "hamiltonian": (k,),
    }
    if sol.torque_multipliers is not None:
        expected["torque_multipliers"] = (k,)
    if sol.bias_torque is not None:
        expected["bias_torque"] = (3,)
    for name, shape in expected.items():
        value = np.asarray(getattr(sol, name))
        if value.shape != shape:
            return (
                f"{name} has shape {value.shape}, expected {shape} "
                f"(order {sol.order}, formulation {sol.formulation}): array shapes do not match"
            )
        if not np.issubdtype(value.dtype, np.number) or not np.all(np.isfinite(value)):
            return f"{name} holds non-finite values"
    for name in ("t0", "tf", "h_max", "cost", "torque_max", "peak_weight", "gamma"):
        value = getattr(sol, name)
        if value is not None and not math.isfinite(float(value)):
            return f"{name} is not finite ({value})"
    if not sol.tf > sol.t0:
        return f"the horizon [t0, tf] = [{sol.t0:g}, {sol.tf:g}] s is empty"
    if not sol.h_max > 0.0:
        return f"h_max must be positive, got {sol.h_max:g}"
    if not np.all(np.diff(np.asarray(sol.times)) > 0.0):
        return "times do not increase strictly"
    return None


def _short(value: object) -> str:
    """``value`` for a one-line message: its JSON spelling, cut short."""
    try:
        text = json.dumps(value)
    except (TypeError, ValueError, RecursionError):
        text = type(value).__name__
    return text if len(text) <= 40 else text[:37] + "..."


def _field(d: dict[str, Any], key: str) -> Any:
    if key not in d:
        raise KeyError(key)
    return d[key]


def _number(d: dict[str, Any], key: str) -> float:
    value = _field(d, key)
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise NominalError(
            f"field {key} must be a number, got {_short(value)}", reason=errors.RESOLVE
        )
    return float(value)


def _integer(d: dict[str, Any], key: str) -> int:
    value = _field(d, key)
    if type(value) is not int:
        raise NominalError(
            f"field {key} must be an integer, got {_short(value)}", reason=errors.RESOLVE
        )
    return value


def _array(d: dict[str, Any], key: str) -> FloatArray:
    """Field ``key`` as a float array: nested lists of numbers only (no strings, no objects)."""
    value = _field(d, key)
    try:
        out = np.asarray(value, dtype=float)
        numeric = _numbers_only(value)
    except RecursionError as err:
        raise NominalError(f"field {key} is nested too deeply", reason=errors.RESOLVE) from err
    except (ValueError, TypeError) as err:
        raise NominalError(
            f"field {key} must be an array of numbers ({' '.join(str(err).split())})",
            reason=errors.RESOLVE,
        ) from err
    if not numeric:
        raise NominalError(f"field {key} must be an array of numbers", reason=errors.RESOLVE)
    return out


def _numbers_only(value: Any) -> bool:
    """Whether ``value`` is a (nested) list of JSON numbers (``"1.5"`` or ``true`` are not)."""
    if isinstance(value, list):
        return all(_numbers_only(v) for v in value)
    return isinstance(value, int | float) and not isinstance(value, bool)


def _mesh_from_json(d: dict[str, Any]) -> Mesh | None:
    """The mesh of a nominal.json (files before multi-segment meshes hold one segment)."""
    if "segments" not in d:
        return None
    segments, breakpoints = d["segments"], d.get("breakpoints", [])
    if not (
        isinstance(segments, list)
        and 0 < len(segments) <= MAX_SEGMENTS
        and all(type(n) is int for n in segments)
    ):
        raise NominalError(
            f"field segments must be a list of at most {MAX_SEGMENTS} integer LGL orders, "
            f"got {_short(segments)}",
            reason=errors.RESOLVE,
        )
    if not (isinstance(breakpoints, list) and _numbers_only(breakpoints)):
        raise NominalError(
            f"field breakpoints must be a list of numbers, got {_short(breakpoints)}",
            reason=errors.RESOLVE,
        )
    if sum(segments) != int(d["order"]):
        raise NominalError(
            f"segments {segments} do not add up to its order {d['order']}",
            reason=errors.STALE,
        )
    try:
        m = make_mesh(segments, breakpoints)
    except (TypeError, ValueError) as err:
        raise NominalError(
            f"fields segments/breakpoints: {' '.join(str(err).split())}", reason=errors.RESOLVE
        ) from err
    return None if m.segments == 1 else m
