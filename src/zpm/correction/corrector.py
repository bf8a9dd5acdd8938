"""One correction: measured error → corrected trajectory and commands (docs/method.md §7.3–7.4).

:class:`Corrector` holds a formulation-S nominal and a law (``"noc"`` or
``"mpc"``).  :meth:`Corrector.correct` does the whole real-time job —
interpolate the nominal on the LGL nodes of ``[t_c, t_f]``, linearise,
assemble, solve the TPBVP, recover ``δu`` — and returns the corrected
trajectory ``x* + δx``, ``u* + δu`` in physical units.  :meth:`Corrector.gain`
precomputes the same map as a matrix for a fixed update time (the flight-
software mode); :meth:`PrecomputedGain.correct` is then a matrix–vector
product.  Every correction is computed against the original nominal.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import lru_cache
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike
from threadpoolctl import ThreadpoolController

from zpm import attitude
from zpm.control import Commands, feedforward_commands
from zpm.correction import tpbvp
from zpm.correction.acceptance import plan_accepted, rescue_refused
from zpm.correction.collocation import N_X
from zpm.correction.laws import LAWS, CorrectionError, LawMatrices, check_weights, law_matrices
from zpm.correction.linearize import N_CONTROLS, N_REDUCED, Linearizer, attitude_map
from zpm.lgl import lgl
from zpm.nominal.problem import initial_slack, scales_for
from zpm.nominal.solution import NodeTrajectory, Solution
from zpm.plant.batch import BatchCommands
from zpm.state import MOMENTUM, OMEGA, QUATERNION, SLACK
from zpm.types import FloatArray

if TYPE_CHECKING:
    from zpm.nominal.model import Scales
    from zpm.scenario import Scenario


SOLVERS = ("fast", "reference")


@lru_cache(maxsize=1)
def _blas_controller() -> ThreadpoolController:
    return ThreadpoolController()


def _single_thread_blas() -> Any:
    """A context with BLAS limited to one thread (the corrections' matrices are small)."""
    return _blas_controller().limit(limits=1, user_api="blas")


#: Fast solver: LGL order of each segment, and segments per full maneuver length
#: (a horizon [t_c, t_f] gets ceil(SEGMENTS · (t_f − t_c) / (t_f − t_0)) of them).
DEFAULT_SEGMENT_ORDER = 10
DEFAULT_SEGMENTS = 6
#: Index of δa in the reduced variation (its terminal condition is redundant, tpbvp.solve_fast).
REDUCED_SLACK = 9
#: Reference solver: one LGL segment of this order.
DEFAULT_REFERENCE_ORDER = 48
#: Relative residual above which the linear problem is inconsistent (1 means unreachable).
#: Measured: docs/experiments/2026-12-22-tuned-constants.md#residual_limit.
RESIDUAL_LIMIT = 0.25


@dataclass(frozen=True)
class Correction(NodeTrajectory):
    """A corrected trajectory on the LGL nodes of ``[t_c, t_f]``, physical units.

    ``states`` (K, 11) ``[ω, h, q, a]``, ``controls`` (K, 4) ``[u, u_a]``;
    ``dx`` (K, 10) the scaled reduced variation ``[δω̂, δĥ, δθ, δâ]`` and ``du``
    (K, 4) the scaled control variation; ``residual`` the relative (T1)
    residual; ``compute_time_s`` the wall time of the whole correction.
    """

    law: str
    t_c: float
    tf: float
    mesh: tpbvp.Mesh
    times: FloatArray
    states: FloatArray
    controls: FloatArray
    dx: FloatArray
    du: FloatArray
    residual: float
    compute_time_s: float

    def _interp(self, values: FloatArray, t: ArrayLike) -> FloatArray:
        return self.mesh.interpolation_matrix(t) @ values

    def commands(self, times: ArrayLike, inertia: ArrayLike, kd: float) -> Commands:
        """Feed-forward commands (method.md §3 rule) of the corrected trajectory at ``times``."""
        t = np.asarray(times, dtype=float)
        interp = self.mesh.interpolation_matrix(t)  # one matrix for states and torques
        q = interp @ self.states[:, QUATERNION]
        return feedforward_commands(
            t, q, interp @ self.states[:, OMEGA], interp @ self.controls[:, 0:3], inertia, kd
        )


def first_order_attitude(q_nominal: FloatArray, theta: FloatArray) -> FloatArray:
    """``q* ⊗ [1; δθ/2] = q* + E(q*) δθ``, ``E = ½ T(q*)[:, 1:4]`` (A1), normalised:
    the attitude of a deviation ``δθ`` to first order; stacked ``(K, 4)``, ``(K, 3)``.
    """
    q = q_nominal + np.einsum("kij,kj->ki", attitude_map(q_nominal), theta)
    return attitude.normalize(q)


def varied_states(
    x_nominal: FloatArray,
    dx: FloatArray,
    scales: Scales,
    attitude_of: Callable[[FloatArray, FloatArray], FloatArray] = first_order_attitude,
) -> FloatArray:
    """``x* + δx`` at the nodes, physical: ``x_nominal`` (K, 11) ``[ω, h, q, a]`` and the
    scaled reduced variation ``dx`` (K, ≥ 9) ``[δω̂, δĥ, δθ, ...]``.

    ω and h shift by the variation in their units, the attitude is
    ``attitude_of(q*, δθ)`` (default :func:`first_order_attitude`); the slack is left
    the nominal's, for the caller (each law has its own).
    """
    states = x_nominal.copy()
    states[:, OMEGA] += dx[:, 0:3] * scales.rate
    states[:, MOMENTUM] += dx[:, 3:6] * scales.momentum
    states[:, QUATERNION] = attitude_of(x_nominal[:, QUATERNION], dx[:, 6:9])
    return states


def error_units(scenario: Scenario) -> FloatArray:
    """Units of the reduced variation ``[δω, δh, δθ, δa]`` (physical = scaled · unit)."""
    sc = scales_for(scenario)
    return np.concatenate([np.full(3, sc.rate), np.full(3, sc.momentum), np.ones(3), [sc.momentum]])


def reduced_error(
    x_star: FloatArray, x_meas: ArrayLike, h_max: float, units: FloatArray
) -> FloatArray:
    """``δx_c`` of measured ``[ω, h, q]`` (10,) or (S, 10) against nominal ``[ω, h, q, a]``."""
    x = np.asarray(x_meas, dtype=float)
    q = x[..., QUATERNION] / np.linalg.norm(x[..., QUATERNION], axis=-1, keepdims=True)
    qe = attitude.multiply(attitude.conjugate(x_star[QUATERNION]), q)
    qe = np.where(qe[..., :1] < 0.0, -qe, qe)
    a_meas = initial_slack(x[..., MOMENTUM], h_max)
    dx = np.concatenate(
        [x[..., 0:6] - x_star[0:6], 2.0 * qe[..., 1:4], (a_meas - x_star[SLACK])[..., None]],
        axis=-1,
    )
    return np.asarray(dx / units, dtype=float)


def _state_error(x_star: FloatArray, x: FloatArray, h_max: float, units: FloatArray) -> FloatArray:
    """:func:`reduced_error` of one validated measured state, in scalar arithmetic.

    The real-time paths (:meth:`Corrector.correct`, :meth:`CommandGain.for_state`) call
    this per update; a handful of Python floats is several times faster than the array
    version's small-array calls.  Same formulas: ``δθ = 2·vec(q*⁻¹ ⊗ q)`` (A1) with a
    non-negative scalar part, ``a = √(2 max(h_max² − |h|², 0))``.
    """
    a0, a1, a2, a3 = (float(v) for v in x_star[QUATERNION])
    b0, b1, b2, b3 = (float(v) for v in x[QUATERNION])
    # conj(a) ⊗ b, the Hamilton product with a's vector part negated
    e0 = a0 * b0 + a1 * b1 + a2 * b2 + a3 * b3
    e1 = a0 * b1 - a1 * b0 - a2 * b3 + a3 * b2
    e2 = a0 * b2 + a1 * b3 - a2 * b0 - a3 * b1
    e3 = a0 * b3 - a1 * b2 + a2 * b1 - a3 * b0
    scale = (2.0 if e0 >= 0.0 else -2.0) / math.sqrt(b0 * b0 + b1 * b1 + b2 * b2 + b3 * b3)
    h0, h1, h2 = (float(v) for v in x[MOMENTUM])
    a_meas = math.sqrt(2.0 * max(h_max * h_max - (h0 * h0 + h1 * h1 + h2 * h2), 0.0))
    dx = np.empty(N_REDUCED)
    dx[0:6] = x[0:6] - x_star[0:6]
    dx[6:9] = (scale * e1, scale * e2, scale * e3)
    dx[REDUCED_SLACK] = a_meas - float(x_star[SLACK])
    dx /= units
    return dx


def reference_state(reference: ArrayLike, h_max: float) -> FloatArray:
    """An expected ``[ω, h, q]`` as the ``[ω, h, q, a]`` the error formulas compare with."""
    ref = np.asarray(reference, dtype=float)
    if ref.shape != (10,) or not np.all(np.isfinite(ref)):
        raise CorrectionError("reference state must be 10 finite numbers [omega, h, q]")
    return np.append(ref, initial_slack(ref[MOMENTUM], h_max))


def _measured_state(x_meas: ArrayLike) -> FloatArray:
    """A measured ``[ω, h, q]`` as 10 floats; a clear error otherwise."""
    x = np.asarray(x_meas, dtype=float)
    if x.shape != (10,) or not np.isfinite(x).all():
        raise CorrectionError("measured state must be 10 finite numbers [omega, h, q]")
    return x


def _start_error(
    x_default: FloatArray,
    x: FloatArray,
    reference: ArrayLike | None,
    h_max: float,
    units: FloatArray,
) -> FloatArray:
    """The planners' ``δx_c`` (9 numbers, no ``δa``) of a measured ``x`` from ``reference``
    (the expected ``[ω, h, q]``), or from ``x_default`` (``[ω, h, q, a]``) without one.
    """
    x_ref = x_default if reference is None else reference_state(reference, h_max)
    return _state_error(x_ref, x, h_max, units)[:N_X]


def _given_error(dx0: ArrayLike) -> FloatArray:
    """A given scaled reduced error ``δx_c`` checked: its 9 numbers (a 10th, ``δa``, ignored)."""
    d = np.asarray(dx0, dtype=float).ravel()
    if d.size not in (N_X, N_X + 1) or not np.all(np.isfinite(d)):
        raise CorrectionError(f"state error must be {N_X} finite numbers")
    return d[:N_X]


def measured_error(
    nominal: Solution,
    scenario: Scenario,
    t_c: float,
    x_meas: ArrayLike,
    units: FloatArray | None = None,
) -> FloatArray:
    """Scaled reduced error ``δx_c = [δω̂, δĥ, δθ, δâ]`` of measured ``[ω, h, q]`` (method.md §7.4).

    ``δθ = 2·vec(q*⁻¹ ⊗ q)`` (sign with non-negative scalar part); the
    slack part from the measured momentum, ``a = √(2(h_max² − |h|²))``
    (zero when ``|h| ≥ h_max``).  ``units`` defaults to :func:`error_units`.
    """
    x = _measured_state(x_meas)
    units = error_units(scenario) if units is None else units
    return _state_error(nominal.state_at(t_c)[0], x, float(scenario.h_max), units)


class Corrector:
    """NOC or linear MPC about a formulation-S nominal (docs/method.md §7).

    Parameters
    ----------
    nominal : formulation-S solution of ``scenario`` (costates included)
    law : ``"noc"`` (second variation, (N1')) or ``"mpc"`` (weights ``q``, ``r``)
    q, r : MPC weights on the scaled reduced variables (default 0 and I)
    solver : ``"fast"`` (segmented LGL, sparse LU) or ``"reference"`` (one LGL
        segment, least squares; docs/method.md §7.3)
    order : LGL order per segment (fast) or of the single segment (reference)
    segments : fast solver's segments per full maneuver length
    """

    def __init__(
        self,
        nominal: Solution,
        scenario: Scenario,
        law: str = "noc",
        q: ArrayLike | None = None,
        r: ArrayLike | None = None,
        solver: str = "fast",
        order: int | None = None,
        segments: int = DEFAULT_SEGMENTS,
    ) -> None:
        if law not in LAWS:
            raise CorrectionError(f"guidance law must be one of {', '.join(LAWS)}, got {law!r}")
        if solver not in SOLVERS:
            raise CorrectionError(f"solver must be one of {', '.join(SOLVERS)}, got {solver!r}")
        if nominal.formulation != "slack":
            raise CorrectionError("corrections need a formulation-S nominal (formulation 'slack')")
        self.nominal = nominal
        self.scenario = scenario
        self.law = law
        default = DEFAULT_SEGMENT_ORDER if solver == "fast" else DEFAULT_REFERENCE_ORDER
        self.order = int(default if order is None else order)
        lgl(self.order)
        if int(segments) < 1:
            raise CorrectionError(f"segments must be at least 1, got {segments}")
        self.segments = int(segments)
        self.q: FloatArray | None = None
        self.r: FloatArray | None = None
        if law == "mpc":
            self.q, self.r = check_weights(q, r)
        self.solver = solver
        self.scales = scales_for(scenario)
        self._linearizer = Linearizer(nominal, scenario)
        self._error_units = error_units(scenario)
        self._x_unit = self.scales.state("slack")
        self._u_unit = self.scales.control("slack")

    # -- pieces ----------------------------------------------------------------------------
    def _check_time(self, t_c: float) -> None:
        if not np.isfinite(t_c) or not (self.nominal.t0 <= t_c < self.nominal.tf):
            raise CorrectionError(
                f"correction time {t_c} s is outside the maneuver [{self.nominal.t0}, "
                f"{self.nominal.tf}) s"
            )

    def mesh(self, t_c: float) -> tpbvp.Mesh:
        """Correction grid on ``[t_c, t_f]`` in scaled time."""
        self._check_time(t_c)
        nom = self.nominal
        if self.solver == "reference":
            segs = 1
        else:
            segs = max(1, int(np.ceil(self.segments * (nom.tf - t_c) / (nom.tf - nom.t0) - 1e-9)))
        return tpbvp.Mesh(t_c / self.scales.time, nom.tf / self.scales.time, segs, self.order)

    def matrices(self, t_c: float) -> tuple[tpbvp.Mesh, FloatArray, LawMatrices, Any]:
        """Mesh (scaled time), node times (s) and law matrices on ``[t_c, t_f]``."""
        mesh = self.mesh(t_c)
        times = mesh.times * self.scales.time
        times[0], times[-1] = t_c, self.nominal.tf  # exact ends despite the scaling round trip
        lin = self._linearizer(times)
        return mesh, times, law_matrices(lin, self.law, self.q, self.r, validated=True), lin

    # 9 parameters: the linear system's pieces, built by the caller just above; one call.
    def _assemble(
        self,
        t_c: float,
        mesh: tpbvp.Mesh,
        times: FloatArray,
        lin: Any,
        mats: LawMatrices,
        dx: FloatArray,
        lam: FloatArray,
        residual: float,
        started: float,
    ) -> Correction:
        z = np.concatenate([dx, lam], axis=1)
        du = np.einsum("kij,kj->ki", mats.G, z)[:, :N_CONTROLS]
        x_nom = lin.x * self._x_unit
        u_nom = lin.u * self._u_unit
        states = varied_states(x_nom, dx, self.scales)
        states[:, SLACK] += dx[:, REDUCED_SLACK] * self.scales.momentum
        controls = u_nom + du * self._u_unit
        if not residual <= RESIDUAL_LIMIT or not np.all(np.isfinite(states)):
            raise CorrectionError(
                f"{self.law} correction at t = {t_c:.1f} s is inconsistent: relative TPBVP "
                f"residual {residual:.2e} > {RESIDUAL_LIMIT:g}; not flown"
            )
        return Correction(
            law=self.law,
            t_c=float(t_c),
            tf=float(self.nominal.tf),
            mesh=mesh.spanning(float(t_c), float(self.nominal.tf)),
            times=times,
            states=states,
            controls=controls,
            dx=dx,
            du=du,
            residual=residual,
            compute_time_s=time.perf_counter() - started,
        )

    # -- the real-time call ------------------------------------------------------------------
    def correct(
        self, t_c: float, x_meas: ArrayLike, reference: ArrayLike | None = None
    ) -> Correction:
        """Full correction from the measured state ``[ω, h, q]`` at ``t_c`` (physical units).

        ``reference`` is the state ``[ω, h, q]`` the flight was expected to have at
        ``t_c`` (:func:`zpm.correction.reference.expected_flight`); the error is
        measured against it.  Default: the nominal's own state (the thesis's choice).
        """
        started = time.perf_counter()
        self._check_time(t_c)
        if reference is None:
            dx0 = measured_error(self.nominal, self.scenario, t_c, x_meas, self._error_units)
        else:
            x_ref = reference_state(reference, float(self.scenario.h_max))
            dx0 = _state_error(
                x_ref, _measured_state(x_meas), float(self.scenario.h_max), self._error_units
            )
        return self.correct_error(t_c, dx0, started)

    def correct_error(self, t_c: float, dx0: ArrayLike, started: float | None = None) -> Correction:
        """Correction for a given scaled reduced error ``δx_c`` (see :func:`measured_error`)."""
        started = time.perf_counter() if started is None else started
        with _single_thread_blas():
            return self._correct_error(t_c, dx0, started)

    def _correct_error(self, t_c: float, dx0: ArrayLike, started: float) -> Correction:
        dx0 = np.asarray(dx0, dtype=float)
        if dx0.shape != (N_REDUCED,) or not np.all(np.isfinite(dx0)):
            raise CorrectionError(f"state error must be {N_REDUCED} finite numbers")
        mesh, times, mats, lin = self.matrices(t_c)
        if self.solver == "fast":
            sol = tpbvp.solve_fast(mesh, mats.M, dx0, free=REDUCED_SLACK)
        else:
            sol = tpbvp.solve_reference(mesh, mats.M, dx0)
        return self._assemble(t_c, mesh, times, lin, mats, sol.dx, sol.lam, sol.residual, started)

    def gain(
        self,
        t_c: float,
        command_times: ArrayLike | None = None,
        reference: ArrayLike | None = None,
    ) -> PrecomputedGain:
        """Precompute the correction map at update time ``t_c`` (flight-software mode).

        ``command_times`` (default: every scenario command interval from
        ``t_c``) are where :meth:`PrecomputedGain.commands` produces commands;
        ``reference`` as in :meth:`correct`.
        """
        with _single_thread_blas():
            return self._gain(t_c, command_times, reference)

    def _gain(
        self, t_c: float, command_times: ArrayLike | None, reference: ArrayLike | None
    ) -> PrecomputedGain:
        mesh, times, mats, lin = self.matrices(t_c)
        gain = tpbvp.Gain.from_fast(mesh, mats.M, free=REDUCED_SLACK)
        residual = gain.residual
        if not residual <= RESIDUAL_LIMIT:
            raise CorrectionError(
                f"{self.law} gain at t = {t_c:.1f} s is inconsistent: relative TPBVP residual "
                f"{residual:.2e} > {RESIDUAL_LIMIT:g}"
            )
        if command_times is None:
            step = float(self.scenario.command_interval)
            command_times = t_c + step * np.arange(
                int(np.ceil((self.nominal.tf - t_c) / step - 1e-9))
            )
        cmd = _command_map(
            self, mesh, times, lin, mats, gain, np.asarray(command_times, dtype=float)
        )
        if reference is not None:
            x_ref = reference_state(reference, float(self.scenario.h_max))
            cmd = dataclasses.replace(cmd, x_star_c=x_ref)
        return PrecomputedGain(self, float(t_c), mesh, times, lin, mats, gain, residual, cmd)


@dataclass(frozen=True)
class PrecomputedGain:
    """``z = K δx_c`` for one update time; :meth:`correct` is a matrix–vector product."""

    corrector: Corrector
    t_c: float
    mesh: tpbvp.Mesh
    times: FloatArray
    lin: Any
    mats: LawMatrices
    gain: tpbvp.Gain
    residual: float
    command_map: CommandGain

    def commands(self, x_meas: ArrayLike) -> Commands:
        """Corrected commands for a measured ``[ω, h, q]``: one matrix–vector product."""
        return self.command_map.for_state(x_meas)

    def correct(self, x_meas: ArrayLike) -> Correction:
        """Correction at this gain's update time: one matrix–vector product."""
        started = time.perf_counter()
        c = self.corrector
        dx0 = measured_error(c.nominal, c.scenario, self.t_c, x_meas, c._error_units)
        dx, lam = self.gain.apply(dx0)
        return self.corrector._assemble(
            self.t_c, self.mesh, self.times, self.lin, self.mats, dx, lam, self.residual, started
        )


@dataclass(frozen=True)
class CommandGain:
    """Commands at ``times`` as ``nominal + gain @ δx_c`` for the update at ``time_s``.

    The map from the measured error ``δx_c`` to the attitude and rate
    commands is linear to first order, like the correction itself; only the
    quaternions are re-normalised afterwards.  ``gain`` (10, 7M) maps
    ``δx_c`` to the ``4M`` quaternion entries (time-major) and then the
    ``3M`` rate entries, so one vector–matrix product over contiguous rows
    (measured 2.7× faster than the transposed layout) gives both command
    arrays as contiguous views.  Plain
    arrays: it pickles, so batched campaigns ship it to their workers.
    """

    time_s: float
    times: FloatArray  # (M,) strictly increasing
    q_nominal: FloatArray  # (M, 4), unnormalised
    w_nominal: FloatArray  # (M, 3)
    gain: FloatArray  # (10, 7M): columns 0..4M−1 quaternions, then 3M rates
    x_star_c: FloatArray  # nominal [ω, h, q, a] at time_s
    h_max: float
    units: FloatArray
    h_sat: float = math.inf
    #: planned |h| at the correction's nodes = |h_nodes + δx_c @ h_gain| (K, 3), (10, 3K)
    h_nodes: FloatArray | None = None
    h_gain: FloatArray | None = None
    #: refuse, per sample, plans beyond this margin (:func:`plan_accepted`); None: fly all
    plan_margin: float | None = None
    _base: FloatArray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        m = self.times.size
        if self.times.ndim != 1 or m == 0 or np.any(np.diff(self.times) <= 0.0):
            raise ValueError("command gain times must be a non-empty increasing sequence")
        if (
            self.q_nominal.shape != (m, 4)
            or self.w_nominal.shape != (m, 3)
            or self.gain.shape != (N_REDUCED, 7 * m)
        ):
            raise ValueError("command gain arrays do not match its times")
        self.times.setflags(write=False)  # shared by every Commands it produces
        base = np.concatenate([self.q_nominal.ravel(), self.w_nominal.ravel()])
        object.__setattr__(self, "_base", base)

    def for_state(self, x_meas: ArrayLike) -> Commands:
        """Commands for one measured ``[ω, h, q]`` (the flight-software update)."""
        x = _measured_state(x_meas)
        out = _state_error(self.x_star_c, x, self.h_max, self.units) @ self.gain
        out += self._base
        m = self.times.size
        q = out[: 4 * m].reshape(m, 4)
        q /= np.sqrt(np.einsum("ij,ij->i", q, q))[:, None]
        return Commands.trusted(self.times, q, out[4 * m :].reshape(m, 3))

    def planned_peaks(self, states: FloatArray) -> FloatArray:
        """Peak planned ``|h|`` at the correction's nodes per sample (S,) for states (S, 10)."""
        if self.h_nodes is None or self.h_gain is None:
            raise ValueError("this command gain carries no momentum map")
        dx0 = reduced_error(self.x_star_c, states, self.h_max, self.units)
        h = self.h_nodes.ravel()[None] + np.einsum("sk,km->sm", dx0, self.h_gain)
        h = h.reshape(states.shape[0], -1, 3)
        return np.asarray(np.sqrt(np.einsum("skj,skj->sk", h, h)).max(axis=1), dtype=float)

    def commands(self, states: FloatArray) -> tuple[FloatArray, FloatArray] | BatchCommands:
        """Per-sample commands (S, M, 4) and (S, M, 3) for states (S, 10) (a batch update).

        With :attr:`plan_margin`, a :class:`~zpm.plant.batch.BatchCommands` that also
        says which samples' plans pass the plan check (the others keep the commands
        they had, unless keeping them is predicted worse: ``rescue``) and their
        planned peaks.
        """
        dx0 = reduced_error(self.x_star_c, states, self.h_max, self.units)  # (S, 10)
        # einsum's own loops (no BLAS): each sample's commands are bit-for-bit the same
        # whatever the batch size, as campaigns need across chunkings
        inc = np.einsum("sk,km->sm", dx0, self.gain)
        s, m = states.shape[0], self.times.size
        q = self.q_nominal[None] + inc[:, : 4 * m].reshape(s, m, 4)
        q /= np.sqrt(q[..., 0] ** 2 + q[..., 1] ** 2 + q[..., 2] ** 2 + q[..., 3] ** 2)[..., None]
        w = self.w_nominal[None] + inc[:, 4 * m :].reshape(s, m, 3)
        if self.plan_margin is None:  # the thesis laws: no plan check but capacity
            if self.h_nodes is None or self.h_gain is None:
                return q, w
            return BatchCommands(q, w, None, self.planned_peaks(states))
        h_meas = np.sqrt(np.einsum("sj,sj->s", states[:, MOMENTUM], states[:, MOMENTUM]))
        peaks = self.planned_peaks(states)
        accepted = plan_accepted(peaks, h_meas, self.h_max, self.h_sat, self.plan_margin)
        return BatchCommands(q, w, np.asarray(accepted, dtype=bool), peaks, rescue=rescue_refused)


def _command_map(
    corrector: Corrector,
    mesh: tpbvp.Mesh,
    times: FloatArray,
    lin: Any,
    mats: LawMatrices,
    gain: tpbvp.Gain,
    command_times: FloatArray,
) -> CommandGain:
    """Linear map ``δx_c ↦`` command increments at ``command_times`` (docs/method.md §3 rule)."""
    sc = corrector.scales
    phys = mesh.spanning(float(times[0]), float(times[-1]))
    interp = phys.interpolation_matrix(command_times)  # (M, K)
    z_gain = np.concatenate([gain.dx_gain, gain.lam_gain], axis=1)  # (K, 2n, n)
    du_gain = np.einsum("kij,kjl->kil", mats.G[:, :N_CONTROLS, :], z_gain)  # (K, 4, n)
    x_nom = lin.x * corrector._x_unit
    u_nom = lin.u * corrector._u_unit
    e = 0.5 * attitude.product_matrix(x_nom[:, QUATERNION])[:, :, 1:4]  # q* ⊗ [1; δθ/2] ≈ q* + E δθ
    q_gain = np.einsum("mk,kij,kjl->mil", interp, e, gain.dx_gain[:, 6:9, :])
    kd_j_inv = np.linalg.inv(corrector.scenario.kd * np.asarray(corrector.scenario.inertia))
    w_gain = sc.rate * np.einsum(
        "mk,kil->mil", interp, gain.dx_gain[:, 0:3, :]
    ) - sc.torque * np.einsum("ij,mk,kjl->mil", kd_j_inv, interp, du_gain[:, 0:3, :])
    w_nominal = interp @ x_nom[:, OMEGA] - (interp @ u_nom[:, 0:3]) @ kd_j_inv.T
    x_star_c = corrector.nominal.state_at(times[0])[0]
    h_gain = sc.momentum * gain.dx_gain[:, 3:6, :]  # (K, 3, n)
    return CommandGain(
        time_s=float(times[0]),
        times=np.array(command_times, dtype=float),  # own copy: made read-only
        q_nominal=interp @ x_nom[:, QUATERNION],
        w_nominal=w_nominal,
        gain=np.ascontiguousarray(
            np.concatenate([q_gain.reshape(-1, N_REDUCED), w_gain.reshape(-1, N_REDUCED)]).T
        ),
        x_star_c=x_star_c,
        h_max=float(corrector.scenario.h_max),
        units=error_units(corrector.scenario),
        h_sat=float(corrector.scenario.h_sat),
        h_nodes=np.ascontiguousarray(x_nom[:, MOMENTUM]),
        h_gain=np.ascontiguousarray(h_gain.reshape(-1, N_REDUCED).T),
    )
