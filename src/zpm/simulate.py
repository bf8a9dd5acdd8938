"""Nonlinear plant simulation of a commanded maneuver (docs/method.md §2–3).

The plant is :mod:`zpm.dynamics` — rigid body, CMG momentum, gravity
gradient, optional inertia error and disturbance torques the optimiser did
not see — flown by the PD law of :mod:`zpm.control` on zero-order-held
commands, with CMG saturation.  Integration is SciPy's adaptive DOP853,
restarted at every command update (the right-hand side is discontinuous
there), with tight tolerances: this is the reference single-run simulation.

A run that reaches ``h_sat`` has lost control authority: it is reported as
failed, its peak momentum as 100 % of capacity, with the time it saturated
(docs/method.md §2).  The simulation still continues to ``t_f`` with the projected
torque, so that the histories show what happens next.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.integrate import solve_ivp

from zpm import attitude
from zpm.control import Commands, pd_torque
from zpm.dynamics import PlantModel, limit_torque, saturate_torque
from zpm.state import MOMENTUM, OMEGA, QUATERNION
from zpm.types import FloatArray

if TYPE_CHECKING:
    from zpm.nominal.solution import Solution
    from zpm.scenario import Scenario


@dataclass(frozen=True)
class Target:
    """Where the maneuver should end: ``[ω_f, h_f, q_f]`` at ``t_f``."""

    omega: FloatArray
    momentum: FloatArray
    quaternion: FloatArray


@dataclass(frozen=True)
class SimulationResult:
    """A flown maneuver.

    Attributes
    ----------
    times : (K,) output times, s (every integrator step, plus command times)
    states : (K, 10) ``[ω, h, q]``
    torques : (K, 3) CMG torque actually produced (after saturation)
    peak_momentum : max ``|h|`` over the run (h_sat if it saturated)
    peak_momentum_pct : ``peak_momentum / h_sat`` in %
    saturated : whether ``|h|`` reached ``h_sat``
    saturation_time_s : first time it did (None if never)
    attitude_error_deg : principal angle between ``q(t_f)`` and the target
    rate_error : ``|ω(t_f) − ω_f|`` (rad/s)
    momentum_error : ``|h(t_f) − h_f|``
    """

    times: FloatArray
    states: FloatArray
    torques: FloatArray
    h_sat: float
    peak_momentum: float
    saturated: bool
    saturation_time_s: float | None
    attitude_error_deg: float
    rate_error: float
    momentum_error: float
    command_interval: float | None

    @property
    def peak_momentum_pct(self) -> float:
        return 100.0 * self.peak_momentum / self.h_sat

    @property
    def rate_error_mdeg_s(self) -> float:
        return float(np.degrees(self.rate_error) * 1e3)

    @property
    def final_state(self) -> FloatArray:
        return self.states[-1]

    def summary(self, units: dict[str, str] | None = None) -> dict[str, Any]:
        return {
            "peak_momentum": self.peak_momentum,
            "peak_momentum_pct": self.peak_momentum_pct,
            "h_sat": self.h_sat,
            "saturated": self.saturated,
            "saturation_time_s": self.saturation_time_s,
            "attitude_error_deg": self.attitude_error_deg,
            "rate_error_mdeg_s": self.rate_error_mdeg_s,
            "momentum_error": self.momentum_error,
            "command_interval_s": self.command_interval,
            "units": units or {},
        }


@dataclass(frozen=True)
class _LoopParameters:
    """Constants of the closed loop, as scalars or per-sample ``(S,)`` arrays."""

    j: tuple[Any, ...]  # plant inertia, row-major (9)
    jinv: tuple[Any, ...]  # its inverse (9)
    jc: tuple[float, ...]  # controller's inertia (9)
    kp: float
    kd: float
    orbit_rate: float
    h_sat2: float
    bias: tuple[Any, ...]  # (3)
    torque_max: float | None = None  # CMG torque limit (docs/method.md §10.4)


def _loop_parameters(
    j_plant: FloatArray,
    j_ctrl: FloatArray,
    kp: float,
    kd: float,
    orbit_rate: float,
    h_sat: float,
    bias: FloatArray,
    torque_max: float | None = None,
) -> _LoopParameters:
    """``j_plant`` (3, 3) or (S, 3, 3) and ``bias`` (3,) or (S, 3) give scalars or arrays."""
    jp = np.asarray(j_plant, dtype=float)
    b = np.asarray(bias, dtype=float)
    jinv = _inverse3(jp)

    def unpack(m: FloatArray) -> tuple[Any, ...]:
        if m.ndim == 2:
            return tuple(float(v) for v in m.ravel())
        return tuple(np.ascontiguousarray(m[:, i, k]) for i in range(3) for k in range(3))

    return _LoopParameters(
        j=unpack(jp),
        jinv=unpack(jinv),
        jc=tuple(float(v) for v in np.asarray(j_ctrl, dtype=float).ravel()),
        kp=float(kp),
        kd=float(kd),
        orbit_rate=float(orbit_rate),
        h_sat2=float(h_sat) ** 2,
        bias=tuple(float(v) for v in b)
        if b.ndim == 1
        else tuple(np.ascontiguousarray(b[:, i]) for i in range(3)),
        torque_max=None if torque_max is None else float(torque_max),
    )


def _inverse3(m: FloatArray) -> FloatArray:
    """Inverse of (3, 3) or (S, 3, 3) matrices by cofactors, with only ``+ − × ÷``.

    On the CI machine a batch of one flew 1e-13 (relative) away from the same
    sample in a batch of 13, which this machine never showed.  Three steps of
    that path were not element-wise and may round differently by shape and CPU:
    LAPACK's inverse of one matrix against a stack (OpenBLAS picks its kernels
    by CPU), NumPy's sum for the initial quaternion norm (its reduction order
    depends on shape and SIMD width) and ``** 0.5`` on Python floats (libm's
    ``pow``, not a correctly rounded root).  All three are now element-wise or
    correctly rounded, which gives the same bits in NumPy and in Python floats
    on any CPU.  An inertia matrix is symmetric positive definite and well
    conditioned, so the cofactor formula loses nothing against LU.
    """
    a, b, c = m[..., 0, 0], m[..., 0, 1], m[..., 0, 2]
    d, e, f = m[..., 1, 0], m[..., 1, 1], m[..., 1, 2]
    g, h, i = m[..., 2, 0], m[..., 2, 1], m[..., 2, 2]
    c11, c12, c13 = e * i - f * h, f * g - d * i, d * h - e * g
    det = a * c11 + b * c12 + c * c13
    if not np.all(np.isfinite(det)) or np.any(det == 0.0):
        raise ValueError("inertia matrix is singular; give a positive-definite inertia")
    adj = np.stack(
        [
            np.stack([c11, c * h - b * i, b * f - c * e], axis=-1),
            np.stack([c12, a * i - c * g, c * d - a * f], axis=-1),
            np.stack([c13, b * g - a * h, a * e - b * d], axis=-1),
        ],
        axis=-2,
    )
    return np.asarray(adj / np.asarray(det)[..., None, None], dtype=float)


def _checked_torque_max(torque_max: float | None) -> float | None:
    if torque_max is None:
        return None
    if not (np.isfinite(torque_max) and torque_max > 0.0):
        raise ValueError(f"torque_max must be positive and finite, got {torque_max}")
    return float(torque_max)


def _scalar_select(cond: Any, a: Any, b: Any) -> Any:
    return a if cond else b


def _scalar_and(a: Any, b: Any) -> Any:
    return a and b


def _loop_derivative(
    x: tuple[Any, ...],
    qc: tuple[Any, ...],
    wc: tuple[Any, ...],
    p: _LoopParameters,
    select: Any = _scalar_select,
    both: Any = _scalar_and,
    sqrt: Any = math.sqrt,
) -> tuple[tuple[Any, ...], tuple[Any, ...]]:
    """Plant + PD law + saturation: ``(ẋ, u)`` component by component.

    The same equations as :func:`zpm.dynamics.state_derivative`,
    :func:`zpm.control.pd_torque` and :func:`zpm.dynamics.saturate_torque`
    (the vectorised reference; tests check they agree), written out on
    components so that one implementation serves both the single run
    (Python floats: NumPy's per-call overhead on 3-vectors would dominate)
    and the batch (``(S,)`` arrays, ``select = np.where``, ``both =
    np.logical_and``, ``sqrt = np.sqrt``).  Only ``+ − × ÷`` (and, with a
    torque limit, a correctly rounded square root) appear: each sample's
    result is bit-for-bit independent of the other samples in its batch, and
    a batch of one (Python floats) gives the bits of the same sample in any batch.
    """
    wx, wy, wz, hx, hy, hz, q0, q1, q2, q3 = x
    c0, cx, cy, cz = qc
    j11, j12, j13, j21, j22, j23, j31, j32, j33 = p.j
    i11, i12, i13, i21, i22, i23, i31, i32, i33 = p.jinv
    k11, k12, k13, k21, k22, k23, k31, k32, k33 = p.jc
    w_orb, kp, kd = p.orbit_rate, p.kp, p.kd
    # (C1): q_e = q_c* ⊗ q, sign chosen with q_e0 ≥ 0; ε = 2 q_e,vec
    e0 = c0 * q0 + cx * q1 + cy * q2 + cz * q3
    ex = c0 * q1 - cx * q0 - cy * q3 + cz * q2
    ey = c0 * q2 - cy * q0 - cz * q1 + cx * q3
    ez = c0 * q3 - cz * q0 - cx * q2 + cy * q1
    sg = select(e0 >= 0.0, 2.0 * kp, -2.0 * kp)
    vx = sg * ex + kd * (wx - wc[0])
    vy = sg * ey + kd * (wy - wc[1])
    vz = sg * ez + kd * (wz - wc[2])
    # (C2): u = J (K_p ε + K_d ω_e), with the controller's J
    ux = k11 * vx + k12 * vy + k13 * vz
    uy = k21 * vx + k22 * vy + k23 * vz
    uz = k31 * vx + k32 * vy + k33 * vz
    if p.torque_max is not None:  # docs/method.md §10.4: the commanded torque saturates at τ_max
        uu = ux * ux + uy * uy + uz * uz
        f = select(
            uu > p.torque_max * p.torque_max, p.torque_max / sqrt(select(uu > 0.0, uu, 1.0)), 1.0
        )
        ux, uy, uz = f * ux, f * uy, f * uz
    # docs/method.md §2 saturation: no torque that grows |h| while |h| ≥ h_sat
    hh = hx * hx + hy * hy + hz * hz
    hu = hx * ux + hy * uy + hz * uz
    k = select(both(hh >= p.h_sat2, hu > 0.0), hu / select(hh > 0.0, hh, 1.0), 0.0)
    ux, uy, uz = ux - k * hx, uy - k * hy, uz - k * hz
    # (A2): columns C2 (LVLH y) and C3 (nadir) in body axes
    c2x = 2.0 * (q1 * q2 + q0 * q3)
    c2y = 1.0 - 2.0 * (q1 * q1 + q3 * q3)
    c2z = 2.0 * (q2 * q3 - q0 * q1)
    c3x = 2.0 * (q1 * q3 - q0 * q2)
    c3y = 2.0 * (q2 * q3 + q0 * q1)
    c3z = 1.0 - 2.0 * (q1 * q1 + q2 * q2)
    # (D3): τ_gg = 3 ω_orb² C3 × (J C3)
    gg = 3.0 * w_orb * w_orb
    jcx = j11 * c3x + j12 * c3y + j13 * c3z
    jcy = j21 * c3x + j22 * c3y + j23 * c3z
    jcz = j31 * c3x + j32 * c3y + j33 * c3z
    # (D1): J ω̇ = −ω × (Jω + h) − u + τ_gg + τ_d
    lx = j11 * wx + j12 * wy + j13 * wz + hx
    ly = j21 * wx + j22 * wy + j23 * wz + hy
    lz = j31 * wx + j32 * wy + j33 * wz + hz
    tx = (wz * ly - wy * lz) - ux + gg * (c3y * jcz - c3z * jcy) + p.bias[0]
    ty = (wx * lz - wz * lx) - uy + gg * (c3z * jcx - c3x * jcz) + p.bias[1]
    tz = (wy * lx - wx * ly) - uz + gg * (c3x * jcy - c3y * jcx) + p.bias[2]
    # (A4) with ω − ω_LVLH = ω + ω_orb C2
    rx, ry, rz = wx + w_orb * c2x, wy + w_orb * c2y, wz + w_orb * c2z
    dx = (
        i11 * tx + i12 * ty + i13 * tz,
        i21 * tx + i22 * ty + i23 * tz,
        i31 * tx + i32 * ty + i33 * tz,
        ux,
        uy,
        uz,
        0.5 * (-q1 * rx - q2 * ry - q3 * rz),
        0.5 * (q0 * rx + q2 * rz - q3 * ry),
        0.5 * (q0 * ry + q3 * rx - q1 * rz),
        0.5 * (q0 * rz + q1 * ry - q2 * rx),
    )
    return dx, (ux, uy, uz)


def _closed_loop_rhs(
    j_plant: FloatArray,
    j_ctrl: FloatArray,
    kp: float,
    kd: float,
    w_orb: float,
    h_sat: float,
    plant: PlantModel,
) -> Any:
    """``rhs(t, x, q_c, w_c)`` of the single-run simulation (scalar :func:`_loop_derivative`)."""
    prm = _loop_parameters(
        j_plant, j_ctrl, kp, kd, w_orb, h_sat, plant.bias_torque, plant.torque_max
    )
    dist = plant.disturbance
    jinv = np.linalg.inv(j_plant)

    def rhs(t: float, x: FloatArray, q_c: FloatArray, w_c: FloatArray) -> FloatArray:
        dx, _ = _loop_derivative(tuple(x.tolist()), tuple(q_c.tolist()), tuple(w_c.tolist()), prm)
        out = np.array(dx)
        if dist is not None:
            out[OMEGA] += jinv @ np.asarray(dist(t, x[QUATERNION]), dtype=float)
        return out

    return rhs


def final_errors(x: FloatArray, target: Target) -> tuple[float, float, float]:
    """(attitude error deg, rate error rad/s, momentum error) of state ``x`` vs ``target``."""
    att = float(np.degrees(attitude.error_angle(target.quaternion, x[QUATERNION])))
    rate = float(np.linalg.norm(x[OMEGA] - target.omega))
    mom = float(np.linalg.norm(x[MOMENTUM] - target.momentum))
    return att, rate, mom


def simulate(
    commands: Commands,
    x0: ArrayLike,
    t0: float,
    tf: float,
    plant: PlantModel,
    controller_inertia: ArrayLike,
    kp: float,
    kd: float,
    target: Target,
    rtol: float = 1e-10,
    atol: float | None = None,
    command_interval: float | None = None,
) -> SimulationResult:
    """Fly ``commands`` from state ``x0 = [ω, h, q]`` over ``[t0, tf]`` in the nonlinear plant.

    Parameters
    ----------
    commands : the zero-order-held attitude/rate commands (docs/method.md §3)
    plant : the simulated vehicle (its inertia error and disturbances are
        applied here; the controller does not know them)
    controller_inertia : the ``J`` in the PD law (C2), the optimiser's model
    kp, kd : PD gains (s⁻², s⁻¹)
    target : final state the maneuver should reach, for the error report
    rtol, atol : integrator tolerances (absolute per component; default
        scaled by the state's magnitudes)
    """
    x_init = np.asarray(x0, dtype=float).copy()
    if x_init.shape != (10,) or not np.all(np.isfinite(x_init)):
        raise ValueError(f"initial state must be 10 finite numbers [ω, h, q], got {x_init!r}")
    x_init[QUATERNION] = attitude.normalize(x_init[QUATERNION])
    if not tf > t0:
        raise ValueError(f"simulation needs tf > t0, got [{t0}, {tf}]")
    j_plant = plant.plant_inertia
    j_ctrl = np.asarray(controller_inertia, dtype=float)
    h_sat = float(plant.h_sat)
    w_orb = float(plant.orbit_rate)
    if atol is None:
        rate_scale = max(w_orb, float(np.abs(x_init[OMEGA]).max()))
        atol_vec = np.concatenate(
            [np.full(3, 1e-10 * rate_scale), np.full(3, 1e-10 * h_sat), np.full(4, 1e-11)]
        )
    else:
        atol_vec = np.full(10, atol)

    rhs = _closed_loop_rhs(j_plant, j_ctrl, kp, kd, w_orb, h_sat, plant)

    def saturation_event(t: float, x: FloatArray, q_c: FloatArray, w_c: FloatArray) -> float:
        return float(x[3] ** 2 + x[4] ** 2 + x[5] ** 2 - h_sat**2)

    saturation_event.direction = 1.0  # type: ignore[attr-defined]

    def peak_event(t: float, x: FloatArray, q_c: FloatArray, w_c: FloatArray) -> float:
        # d|h|²/dt = 2 hᵀu changes sign from + to − at a local peak of |h|;
        # located exactly so that the peak is not missed between output steps
        u = rhs(t, x, q_c, w_c)[MOMENTUM]
        return float(x[3] * u[0] + x[4] * u[1] + x[5] * u[2])

    peak_event.direction = -1.0  # type: ignore[attr-defined]

    bounds = np.concatenate([commands.times[(commands.times > t0) & (commands.times < tf)], [tf]])
    t_list, x_list = [np.array([t0])], [x_init[None, :]]
    k_list = [np.array([commands.index_at(t0)])]
    peak_norm = float(np.linalg.norm(x_init[MOMENTUM]))
    # a run that starts at capacity has saturated at t0 (the event sees upward crossings only)
    sat_time: float | None = float(t0) if peak_norm >= h_sat else None
    x = x_init
    t_start = t0
    for t_end in bounds:
        k = commands.index_at(t_start)
        q_c, w_c = commands.quaternions[k], commands.rates[k]
        sol = solve_ivp(
            rhs,
            (t_start, float(t_end)),
            x,
            method="DOP853",
            rtol=rtol,
            atol=atol_vec,
            args=(q_c, w_c),
            events=[peak_event, saturation_event] if sat_time is None else None,
        )
        if not sol.success:
            raise RuntimeError(f"plant integration failed at t = {t_start} s: {sol.message}")
        if sat_time is None and sol.t_events is not None:
            if sol.t_events[1].size:
                sat_time = float(sol.t_events[1][0])
            for y_peak in sol.y_events[0]:
                peak_norm = max(peak_norm, float(np.linalg.norm(y_peak[MOMENTUM])))
        x = sol.y[:, -1].copy()
        # remove integration drift of |q| at each restart
        x[QUATERNION] /= np.linalg.norm(x[QUATERNION])
        t_list.append(sol.t[1:])
        x_list.append(sol.y[:, 1:].T)
        k_list.append(np.full(sol.t.size - 1, k))
        t_start = float(t_end)
    times = np.concatenate(t_list)
    states = np.concatenate(x_list)
    h_norm = np.linalg.norm(states[:, MOMENTUM], axis=1)
    peak_norm = max(peak_norm, float(h_norm.max()))
    if sat_time is None and peak_norm >= h_sat:
        sat_time = float(times[int(np.argmax(h_norm >= h_sat))])
    saturated = sat_time is not None
    idx = np.concatenate(k_list)  # the command flown over each output point
    torques = saturate_torque(
        limit_torque(
            pd_torque(
                states[:, QUATERNION],
                states[:, OMEGA],
                commands.quaternions[idx],
                commands.rates[idx],
                j_ctrl,
                kp,
                kd,
            ),
            plant.torque_max,
        ),
        states[:, MOMENTUM],
        h_sat,
    )
    att, rate, mom = final_errors(states[-1], target)
    return SimulationResult(
        times=times,
        states=states,
        torques=torques,
        h_sat=h_sat,
        peak_momentum=h_sat if saturated else peak_norm,
        saturated=saturated,
        saturation_time_s=sat_time,
        attitude_error_deg=att,
        rate_error=rate,
        momentum_error=mom,
        command_interval=command_interval,
    )


def perturbed_state(
    x0: ArrayLike,
    attitude_rad: ArrayLike = (0.0, 0.0, 0.0),
    rate: ArrayLike = (0.0, 0.0, 0.0),
    momentum: ArrayLike = (0.0, 0.0, 0.0),
) -> FloatArray:
    """``x0 = [ω, h, q]`` with perturbations (docs/method.md §8).

    The attitude perturbation ``(roll, pitch, yaw)`` (rad) is *added to the
    Euler angles* of ``q``; rate and momentum perturbations add per axis.
    """
    x = np.asarray(x0, dtype=float).copy()
    euler = attitude.to_euler(x[QUATERNION]) + np.asarray(attitude_rad, dtype=float)
    x[QUATERNION] = attitude.from_euler(*euler)
    x[OMEGA] += np.asarray(rate, dtype=float)
    x[MOMENTUM] += np.asarray(momentum, dtype=float)
    return x


def _checked_flight(
    scenario: object,
    solution: object,
    x0: object,
    command_interval: object,
    plant: object,
    kp: object = None,
    kd: object = None,
    nominal_name: str = "solution",
) -> tuple[float, FloatArray, float, float]:
    """:func:`fly`'s (and :func:`~zpm.correction.guidance.fly_guided`'s) arguments checked
    (:mod:`zpm.validation`): ``(command interval s, initial state, kp, kd)``."""
    from zpm import validation

    s = validation.check_scenario(scenario)
    validation.check_nominal(solution, nominal_name)
    validation.check_plant(plant)
    interval = validation.check_command_interval(
        s.command_interval if command_interval is None else command_interval, s.duration
    )
    start = s.initial.vector() if x0 is None else validation.check_state(x0, s)
    kp_, kd_ = validation.check_gains(s, kp, kd)
    return interval, start, kp_, kd_


def fly(
    scenario: Scenario,
    solution: Solution,
    x0: ArrayLike | None = None,
    command_interval: float | None = None,
    plant: PlantModel | None = None,
    kp: float | None = None,
    kd: float | None = None,
) -> SimulationResult:
    """Fly a nominal ``solution`` of ``scenario`` in the plant (open loop, docs/method.md §3).

    Defaults: the scenario's initial state, command interval and gains, and a
    plant that is exactly the optimiser's model (no inertia error, no
    disturbance) — pass ``plant`` to fly a different vehicle.

    Every argument is checked first (:mod:`zpm.validation`, the command line's
    checks): a bad one raises :class:`~zpm.validation.ValidationError` naming it.
    """
    from zpm.control import nominal_commands
    from zpm.nominal.check import check_nominal_for

    interval, start, kp_, kd_ = _checked_flight(
        scenario, solution, x0, command_interval, plant, kp, kd
    )
    check_nominal_for(scenario, solution)  # NominalError: another scenario's, or not a solution
    plant_ = plant or PlantModel(
        inertia=np.asarray(scenario.inertia),
        orbit_rate=scenario.orbit_rate,
        h_sat=scenario.h_sat,
        torque_max=getattr(scenario, "torque_max", None),
    )
    commands = nominal_commands(solution, scenario.inertia, kd_, interval)
    target = Target(
        omega=np.asarray(scenario.final.omega),
        momentum=np.asarray(scenario.final.momentum),
        quaternion=np.asarray(scenario.final.quaternion),
    )
    return simulate(
        commands,
        start,
        solution.t0,
        solution.tf,
        plant_,
        scenario.inertia,
        kp_,
        kd_,
        target,
        command_interval=interval,
    )


class BatchUpdate(Protocol):
    """A guidance update of a batch: at ``time_s``, states (S, 10) → per-sample commands.

    ``commands`` returns quaternions (S, M, 4) and rates (S, M, 3) for the
    command times from ``time_s`` to the end of the maneuver, optionally a
    third array (S,) saying which samples take them (the others keep their
    commands), or a :class:`BatchCommands`.  An update whose
    ``needs_estimate`` attribute is true is called as
    ``commands(states, estimate)`` with the model-error estimate
    (:class:`zpm.correction.estimate.ModelError`) of the flight so far.
    """

    time_s: float

    def commands(self, states: FloatArray, *estimate: Any) -> Any: ...


@dataclass(frozen=True)
class BatchCommands:
    """What a batch update returns: commands, which samples take them, the planned peaks."""

    quaternions: FloatArray  # (S, M, 4)
    rates: FloatArray  # (S, M, 3)
    accepted: NDArray[np.bool_] | None = None  # (S,)
    planned_peak: FloatArray | None = None  # (S,) NaN where nothing was planned
    #: a refused sample takes its plan anyway when the guidance's model predicts that
    #: keeping its commands to the end saturates the CMGs (:func:`keep_peak`,
    #: :func:`plan_rescued`); needs ``planned_peak``
    keep_check: bool = False


def _batch_commands(result: Any) -> BatchCommands:
    if isinstance(result, BatchCommands):
        return result
    if len(result) == 3:
        return BatchCommands(result[0], result[1], np.asarray(result[2], dtype=bool))
    return BatchCommands(result[0], result[1])


@dataclass(frozen=True)
class BatchResult:
    """Many flown maneuvers at once: per-sample summaries, no histories.

    ``saturation_time_s`` is NaN where a sample never saturated;
    ``peak_momentum`` is ``h_sat`` where it did (docs/method.md §2).
    """

    h_sat: float
    peak_momentum: FloatArray
    saturated: NDArray[np.bool_]
    saturation_time_s: FloatArray
    final_states: FloatArray
    attitude_error_deg: FloatArray
    rate_error: FloatArray
    momentum_error: FloatArray
    step_s: float
    #: per sample, over the guidance updates: the largest planned peak |h| (NaN: no
    #: plan), the number of plans refused or failed, the last model-error estimate
    planned_peak: FloatArray | None = None
    updates_refused: FloatArray | None = None
    updates_fallback: FloatArray | None = None  # reopt: correction flown for a failed solve
    estimate_delta_inertia: FloatArray | None = None
    estimate_bias_torque: FloatArray | None = None

    @property
    def peak_momentum_pct(self) -> FloatArray:
        return 100.0 * self.peak_momentum / self.h_sat

    @property
    def rate_error_mdeg_s(self) -> FloatArray:
        return np.degrees(self.rate_error) * 1e3

    def __len__(self) -> int:
        return int(self.peak_momentum.size)


def _hermite_peak(p0: Any, p1: Any, m0: Any, m1: Any) -> Any:
    """Maximum over a step of the cubic Hermite interpolant of ``|h|²``.

    ``p0, p1`` are the end values and ``m0, m1`` the end slopes times the step;
    where the slope turns from + to − the peak lies inside the step, at a
    root of the interpolant's quadratic derivative ``a s² + b s + c``.
    """
    a = 6.0 * (p0 - p1) + 3.0 * (m0 + m1)
    b = 6.0 * (p1 - p0) - 4.0 * m0 - 2.0 * m1
    c = m0
    inside = (m0 > 0.0) & (m1 < 0.0)
    if not np.any(inside):
        return np.maximum(p0, p1)
    disc = np.sqrt(np.maximum(b * b - 4.0 * a * c, 0.0))
    safe_a = np.where(np.abs(a) > 1e-300, a, 1.0)
    linear = np.abs(a) <= 1e-12 * (np.abs(b) + np.abs(c))
    best = np.maximum(p0, p1)
    for root in ((-b + disc) / (2.0 * safe_a), (-b - disc) / (2.0 * safe_a)):
        sroot = np.clip(np.where(linear, -c / np.where(b != 0.0, b, 1.0), root), 0.0, 1.0)
        s2 = sroot * sroot
        s3 = s2 * sroot
        val = (
            (2 * s3 - 3 * s2 + 1) * p0
            + (s3 - 2 * s2 + sroot) * m0
            + (3 * s2 - 2 * s3) * p1
            + (s3 - s2) * m1
        )
        best = np.where(inside, np.maximum(best, val), best)
    return best


#: Default longest step of the batched RK4 (s).  The closed loop's fastest
#: modes are the PD loop's, ω_n = √K_p ≈ 0.011 rad/s and ζω_n ≈ 0.008 s⁻¹
#: (period ≈ 550 s), so a 10-s step (ω_n h ≈ 0.11) leaves RK4's O((ω_n h)⁴)
#: global error near 1e-5 relative; steps always end on command updates (the
#: right-hand side jumps there), and the peak |h| between step ends comes
#: from a cubic Hermite interpolant.  Measured against the adaptive single
#: run on 12A.1: peak momentum within 5e-6 relative, final attitude within
#: 1e-4 deg (tests/test_batch.py).
DEFAULT_BATCH_STEP_S = 10.0


def simulate_batch(
    commands: Commands,
    x0: ArrayLike,
    t0: float,
    tf: float,
    plant_inertia: ArrayLike,
    bias_torque: ArrayLike,
    orbit_rate: float,
    h_sat: float,
    controller_inertia: ArrayLike,
    kp: float,
    kd: float,
    target: Target,
    max_step: float = DEFAULT_BATCH_STEP_S,
    updates: Sequence[BatchUpdate] = (),
    torque_max: float | None = None,
    per_sample: tuple[FloatArray, FloatArray] | None = None,
) -> BatchResult:
    """Fly ``S`` initial states ``x0`` (S, 10) at once with fixed-step RK4.

    The same physics, controller, saturation and outputs as :func:`simulate`
    (one shared implementation, :func:`_loop_derivative`), vectorised over
    samples.  ``plant_inertia`` is (3, 3) or per sample (S, 3, 3);
    ``bias_torque`` (3,) or (S, 3).  Each command interval is split into
    equal RK4 steps no longer than ``max_step``; the quaternion is
    re-normalised at every command update, as in the single run.  The peak
    ``|h|`` and the saturation time are taken on the step grid (saturation
    time interpolated linearly in ``|h|²`` within the step).

    ``updates`` are guidance updates (docs/method.md §7.4) at command times: each
    maps the batch's states at its time to per-sample commands for that and
    every later command time, which replace the ones in force.  ``torque_max``
    is the CMG torque limit at which the commanded torque saturates
    (docs/method.md §10.4), as :class:`~zpm.dynamics.PlantModel`'s.
    ``per_sample`` optionally gives each sample its own commands from the
    start, quaternions (S, M, 4) and rates (S, M, 3) at ``commands.times``.
    """
    xs = np.asarray(x0, dtype=float)
    if xs.ndim != 2 or xs.shape[1] != 10:
        raise ValueError(f"batch initial states must be (S, 10), got shape {xs.shape}")
    if not np.all(np.isfinite(xs)):
        raise ValueError("batch initial states must be finite")
    if not tf > t0:
        raise ValueError(f"simulation needs tf > t0, got [{t0}, {tf}]")
    if not max_step > 0.0:
        raise ValueError(f"max_step must be positive, got {max_step}")
    # one sample flies on Python floats, as the single run does: NumPy's per-call
    # overhead on (1,) arrays would dominate (measured 5 µs against 240 µs per
    # derivative), and with only + − × ÷ and √ the numbers are the same bits
    scalar = xs.shape[0] == 1
    j_plant_ = np.asarray(plant_inertia, dtype=float)
    bias_ = np.asarray(bias_torque, dtype=float)
    if scalar:
        j_plant_ = j_plant_.reshape(-1, 3, 3)[0]
        bias_ = bias_.reshape(-1, 3)[0]
    prm = _loop_parameters(
        j_plant_,
        np.asarray(controller_inertia, dtype=float),
        kp,
        kd,
        orbit_rate,
        h_sat,
        bias_,
        _checked_torque_max(torque_max),
    )
    q_ = xs[:, QUATERNION]
    qn = np.sqrt(
        q_[:, 0] * q_[:, 0] + q_[:, 1] * q_[:, 1] + q_[:, 2] * q_[:, 2] + q_[:, 3] * q_[:, 3]
    )
    x: tuple[Any, ...] = tuple(np.ascontiguousarray(xs[:, i]) for i in range(6)) + tuple(
        np.ascontiguousarray(xs[:, i] / qn) for i in range(6, 10)
    )
    if scalar:
        x = tuple(float(c[0]) for c in x)
    hs2 = float(h_sat) ** 2
    hh = x[3] * x[3] + x[4] * x[4] + x[5] * x[5]
    peak2 = hh
    sat_time = np.where(hh >= hs2, t0, np.nan)
    where, both, root = (
        (_scalar_select, _scalar_and, math.sqrt) if scalar else (np.where, np.logical_and, np.sqrt)
    )

    def f(state: tuple[Any, ...], qc: tuple[Any, ...], wc: tuple[Any, ...]) -> tuple[Any, ...]:
        return _loop_derivative(state, qc, wc, prm, where, both, root)[0]

    def hh_rate(state: tuple[Any, ...], d: tuple[Any, ...]) -> Any:
        return 2.0 * (state[3] * d[3] + state[4] * d[4] + state[5] * d[5])  # d|h|²/dt

    bounds = np.concatenate([commands.times[(commands.times > t0) & (commands.times < tf)], [tf]])
    pending = sorted(updates, key=lambda u: u.time_s)
    for u in pending:
        k_u = commands.index_at(u.time_s)
        if not (np.isclose(commands.times[k_u], u.time_s) and t0 <= u.time_s < tf):
            raise ValueError(f"guidance update at {u.time_s} s is not a command time in [t0, tf)")
    n_samples = xs.shape[0]
    per_q: FloatArray | None = None  # per-sample commands once an update has happened
    per_w: FloatArray | None = None
    if per_sample is not None:
        per_q, per_w = (np.array(a, dtype=float) for a in per_sample)  # own copies
        m = commands.times.size
        if per_q.shape != (n_samples, m, 4) or per_w.shape != (n_samples, m, 3):
            raise ValueError(
                f"per-sample commands must be ({n_samples}, {m}, 4) and ({n_samples}, {m}, 3), "
                f"got {per_q.shape} and {per_w.shape}"
            )
    planned = np.full(n_samples, np.nan)
    refused = np.zeros(n_samples)
    acc = None
    estimate = None
    if any(getattr(u, "needs_estimate", False) for u in pending):
        from zpm.correction.estimate import DEFAULT_WINDOW_S, Accumulator, integrand

        acc = Accumulator(controller_inertia, orbit_rate, n_samples)
        acc.start(t0, np.column_stack(x))
    t_start = float(t0)
    for t_end in bounds:
        k_cmd = commands.index_at(t_start)
        while pending and pending[0].time_s <= t_start + 1e-9:
            upd = pending.pop(0)
            if per_q is None or per_w is None:
                per_q = np.repeat(commands.quaternions[None], n_samples, axis=0)
                per_w = np.repeat(commands.rates[None], n_samples, axis=0)
            if getattr(upd, "needs_estimate", False) and acc is not None:
                estimate = acc.estimate()
                out = _batch_commands(upd.commands(np.column_stack(x), estimate))
            else:
                out = _batch_commands(upd.commands(np.column_stack(x)))
            if out.keep_check and out.accepted is not None and out.planned_peak is not None:
                refused_now = np.flatnonzero(~out.accepted)
                if refused_now.size and per_q is not None and per_w is not None:
                    kept = keep_peak(
                        commands, per_q[refused_now], per_w[refused_now],
                        np.column_stack(x)[refused_now], t_start, tf, controller_inertia,
                        orbit_rate, h_sat, kp, kd, target, max_step, torque_max,
                    )  # fmt: skip
                    worse = plan_rescued(out.planned_peak[refused_now], kept, h_sat)
                    accepted = out.accepted.copy()
                    accepted[refused_now[worse]] = True
                    out = dataclasses.replace(out, accepted=accepted)
            if out.accepted is None:
                per_q[:, k_cmd:] = out.quaternions
                per_w[:, k_cmd:] = out.rates
            else:
                per_q[out.accepted, k_cmd:] = out.quaternions[out.accepted]
                per_w[out.accepted, k_cmd:] = out.rates[out.accepted]
                refused += ~out.accepted
            if out.planned_peak is not None:
                planned = np.fmax(planned, out.planned_peak)
        qc: tuple[Any, ...]
        wc: tuple[Any, ...]
        if per_q is None or per_w is None:
            qc = tuple(float(v) for v in commands.quaternions[k_cmd])
            wc = tuple(float(v) for v in commands.rates[k_cmd])
        elif scalar:
            qc = tuple(float(v) for v in per_q[0, k_cmd])
            wc = tuple(float(v) for v in per_w[0, k_cmd])
        else:
            qc = tuple(np.ascontiguousarray(per_q[:, k_cmd, i]) for i in range(4))
            wc = tuple(np.ascontiguousarray(per_w[:, k_cmd, i]) for i in range(3))
        n_sub = max(1, int(np.ceil((float(t_end) - t_start) / max_step - 1e-9)))
        h = (float(t_end) - t_start) / n_sub
        k1 = f(x, qc, wc)
        for i in range(n_sub):
            s2 = tuple(a + (0.5 * h) * b for a, b in zip(x, k1, strict=True))
            k2 = f(s2, qc, wc)
            s3 = tuple(a + (0.5 * h) * b for a, b in zip(x, k2, strict=True))
            k3 = f(s3, qc, wc)
            s4 = tuple(a + h * b for a, b in zip(x, k3, strict=True))
            k4 = f(s4, qc, wc)
            if acc is not None:  # the estimator's integrals with the same RK4 stages
                acc.add(
                    (h / 6.0)
                    * sum(
                        c * integrand(np.column_stack(st), orbit_rate)
                        for c, st in ((1.0, x), (2.0, s2), (2.0, s3), (1.0, s4))
                    )
                )
            x_new = tuple(
                a + (h / 6.0) * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
                for a, b1, b2, b3, b4 in zip(x, k1, k2, k3, k4, strict=True)
            )
            k1_new = f(x_new, qc, wc)  # reused as the next step's first stage
            hh_new = x_new[3] * x_new[3] + x_new[4] * x_new[4] + x_new[5] * x_new[5]
            peak2 = np.maximum(
                peak2, _hermite_peak(hh, hh_new, h * hh_rate(x, k1), h * hh_rate(x_new, k1_new))
            )
            crossed = np.isnan(sat_time) & (hh_new >= hs2)
            if crossed.any():
                frac = (hs2 - hh) / np.where(hh_new > hh, hh_new - hh, 1.0)
                t_cross = t_start + h * (i + np.clip(frac, 0.0, 1.0))
                sat_time = np.where(crossed, t_cross, sat_time)
            x, k1, hh = x_new, k1_new, hh_new
        qn = root(x[6] * x[6] + x[7] * x[7] + x[8] * x[8] + x[9] * x[9])
        x = x[:6] + tuple(c / qn for c in x[QUATERNION])
        t_start = float(t_end)
        if acc is not None and t_start - acc.window_start >= DEFAULT_WINDOW_S - 1e-9:
            acc.close(t_start, np.column_stack(x))
    final = np.column_stack(x)
    sat_time = np.atleast_1d(np.asarray(sat_time, dtype=float))
    peak2 = np.atleast_1d(np.asarray(peak2, dtype=float))
    saturated = ~np.isnan(sat_time)
    att = np.degrees(
        attitude.error_angle(np.asarray(target.quaternion)[None, :], final[:, QUATERNION])
    )
    return BatchResult(
        h_sat=float(h_sat),
        peak_momentum=np.where(saturated, float(h_sat), np.sqrt(peak2)),
        saturated=saturated,
        saturation_time_s=sat_time,
        final_states=final,
        attitude_error_deg=att,
        rate_error=np.linalg.norm(final[:, OMEGA] - np.asarray(target.omega), axis=1),
        momentum_error=np.linalg.norm(final[:, MOMENTUM] - np.asarray(target.momentum), axis=1),
        step_s=float(max_step),
        planned_peak=planned if updates else None,
        updates_refused=refused if updates else None,
        estimate_delta_inertia=None if estimate is None else estimate.delta_inertia,
        estimate_bias_torque=None if estimate is None else estimate.bias_torque,
    )


def keep_peak(
    commands: Commands,
    quaternions: FloatArray,
    rates: FloatArray,
    states: FloatArray,
    t_c: float,
    t_stop: float,
    inertia: ArrayLike,
    orbit_rate: float,
    h_sat: float,
    kp: float,
    kd: float,
    target: Target,
    max_step: float = DEFAULT_BATCH_STEP_S,
    torque_max: float | None = None,
) -> FloatArray:
    """Peak ``|h|`` predicted for keeping the commands in force, per sample (S,).

    The guidance's own model (``inertia`` known exactly, no disturbance) flies
    each sample's commands (``quaternions`` (S, M, 4), ``rates`` (S, M, 3) at
    ``commands.times``) from ``states`` (S, 10) over ``[t_c, t_stop]``; ``h_sat``
    where that flight saturates (:func:`plan_rescued` decides what it means for
    a refused plan).  The guidance predicts to the end of the maneuver: keeping
    the commands with no correction after this one, whatever the update
    schedule, so that more updates cannot make the decision worse.  One sample
    costs about 15 ms per 1,000 s of flight (one core).
    """
    pred = simulate_batch(
        commands, states, t_c, t_stop, inertia, np.zeros(3), orbit_rate, h_sat, inertia,
        kp, kd, target, max_step, torque_max=torque_max, per_sample=(quaternions, rates),
    )  # fmt: skip
    return pred.peak_momentum


def plan_rescued(planned_peak: ArrayLike, kept_peak: ArrayLike, h_sat: float) -> NDArray[np.bool_]:
    """Whether a plan the plan check refused is flown all the same (docs/corrections.md).

    Only when keeping the commands in force to the end of the maneuver is
    predicted to saturate the CMGs (``kept_peak`` from :func:`keep_peak` reaches
    ``h_sat``) while the plan itself stays below ``h_sat``: keeping them is then
    a failure in the guidance's own model, and the plan is the only chance.  A
    kept flight that merely peaks higher than the plan does not count, because
    a refused plan's peak is the linear model's and far from the nominal it is
    not to be trusted (measured: flying the plan whenever the kept peak was the
    higher failed 18 of 250 13A.1 rate samples with NOC, against 3 with no
    exception at all and 0 with this one).
    """
    kept = np.asarray(kept_peak, dtype=float)
    planned = np.asarray(planned_peak, dtype=float)
    return np.asarray((kept >= float(h_sat)) & (planned < float(h_sat)), dtype=bool)
