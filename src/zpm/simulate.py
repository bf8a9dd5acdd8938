"""Nonlinear plant simulation of a commanded maneuver (SPEC §2–3).

The plant is :mod:`zpm.dynamics` — rigid body, CMG momentum, gravity
gradient, optional inertia error and disturbance torques the optimiser did
not see — flown by the PD law of :mod:`zpm.control` on zero-order-held
commands, with CMG saturation.  Integration is SciPy's adaptive DOP853,
restarted at every command update (the right-hand side is discontinuous
there), with tight tolerances: this is the reference single-run simulation.

A run that reaches ``h_sat`` has lost control authority: it is reported as
failed, its peak momentum as 100 % of capacity, with the time it saturated
(SPEC §2).  The simulation still continues to ``t_f`` with the projected
torque, so that the histories show what happens next.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.integrate import solve_ivp

from zpm import attitude
from zpm.control import Commands, pd_torque
from zpm.dynamics import PlantModel, saturate_torque

FloatArray = NDArray[np.float64]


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


def _closed_loop_rhs(
    j_plant: FloatArray,
    j_ctrl: FloatArray,
    kp: float,
    kd: float,
    w_orb: float,
    h_sat: float,
    plant: PlantModel,
) -> Any:
    """Right-hand side of plant + PD law + saturation, in scalar arithmetic.

    The same equations as :func:`zpm.dynamics.state_derivative`,
    :func:`zpm.control.pd_torque` and :func:`zpm.dynamics.saturate_torque`
    (the vectorised reference, tested to agree), written out on Python
    floats: NumPy's per-call overhead on 3-vectors would dominate the
    single-run simulation otherwise.
    """
    (j11, j12, j13), (j21, j22, j23), (j31, j32, j33) = j_plant.tolist()
    (i11, i12, i13), (i21, i22, i23), (i31, i32, i33) = np.linalg.inv(j_plant).tolist()
    (c11, c12, c13), (c21, c22, c23), (c31, c32, c33) = j_ctrl.tolist()
    gg = 3.0 * w_orb**2
    hs2 = h_sat**2
    bias = [float(v) for v in plant.bias_torque]
    dist = plant.disturbance

    def rhs(t: float, x: FloatArray, q_c: FloatArray, w_c: FloatArray) -> FloatArray:
        wx, wy, wz, hx, hy, hz, q0, q1, q2, q3 = x.tolist()
        c0, cx, cy, cz = q_c.tolist()
        # (C1): q_e = q_c* ⊗ q, sign with q_e0 ≥ 0
        e0 = c0 * q0 + cx * q1 + cy * q2 + cz * q3
        ex = c0 * q1 - cx * q0 - cy * q3 + cz * q2
        ey = c0 * q2 - cy * q0 - cz * q1 + cx * q3
        ez = c0 * q3 - cz * q0 - cx * q2 + cy * q1
        s = 2.0 if e0 >= 0.0 else -2.0
        vx = kp * s * ex + kd * (wx - w_c[0])
        vy = kp * s * ey + kd * (wy - w_c[1])
        vz = kp * s * ez + kd * (wz - w_c[2])
        # (C2): u = J (K_p ε + K_d ω_e)
        ux = c11 * vx + c12 * vy + c13 * vz
        uy = c21 * vx + c22 * vy + c23 * vz
        uz = c31 * vx + c32 * vy + c33 * vz
        # SPEC §2 saturation: no torque that grows |h| once |h| ≥ h_sat
        hh = hx * hx + hy * hy + hz * hz
        hu = hx * ux + hy * uy + hz * uz
        if hh >= hs2 and hu > 0.0:
            k = hu / hh
            ux, uy, uz = ux - k * hx, uy - k * hy, uz - k * hz
        # (A2) columns C2 (LVLH y) and C3 (nadir) in body axes
        c2x = 2 * (q1 * q2 + q0 * q3)
        c2y = 1 - 2 * (q1 * q1 + q3 * q3)
        c2z = 2 * (q2 * q3 - q0 * q1)
        c3x = 2 * (q1 * q3 - q0 * q2)
        c3y = 2 * (q2 * q3 + q0 * q1)
        c3z = 1 - 2 * (q1 * q1 + q2 * q2)
        # (D3)
        jcx = j11 * c3x + j12 * c3y + j13 * c3z
        jcy = j21 * c3x + j22 * c3y + j23 * c3z
        jcz = j31 * c3x + j32 * c3y + j33 * c3z
        # (D1): J ω̇ = −ω × (Jω + h) − u + τ_gg + τ_d
        lx = j11 * wx + j12 * wy + j13 * wz + hx
        ly = j21 * wx + j22 * wy + j23 * wz + hy
        lz = j31 * wx + j32 * wy + j33 * wz + hz
        tx = -(wy * lz - wz * ly) - ux + gg * (c3y * jcz - c3z * jcy) + bias[0]
        ty = -(wz * lx - wx * lz) - uy + gg * (c3z * jcx - c3x * jcz) + bias[1]
        tz = -(wx * ly - wy * lx) - uz + gg * (c3x * jcy - c3y * jcx) + bias[2]
        if dist is not None:
            d = dist(t, x[6:10])
            tx, ty, tz = tx + float(d[0]), ty + float(d[1]), tz + float(d[2])
        # (A4) with ω − ω_LVLH = ω + ω_orb C2
        rx, ry, rz = wx + w_orb * c2x, wy + w_orb * c2y, wz + w_orb * c2z
        return np.array(
            [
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
            ]
        )

    return rhs


def final_errors(x: FloatArray, target: Target) -> tuple[float, float, float]:
    """(attitude error deg, rate error rad/s, momentum error) of state ``x`` vs ``target``."""
    att = float(np.degrees(attitude.error_angle(target.quaternion, x[6:10])))
    rate = float(np.linalg.norm(x[0:3] - target.omega))
    mom = float(np.linalg.norm(x[3:6] - target.momentum))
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
    commands : the zero-order-held attitude/rate commands (SPEC §3)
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
    x_init[6:10] = attitude.normalize(x_init[6:10])
    if not tf > t0:
        raise ValueError(f"simulation needs tf > t0, got [{t0}, {tf}]")
    j_plant = plant.plant_inertia
    j_ctrl = np.asarray(controller_inertia, dtype=float)
    h_sat = float(plant.h_sat)
    w_orb = float(plant.orbit_rate)
    if atol is None:
        rate_scale = max(w_orb, float(np.abs(x_init[0:3]).max()))
        atol_vec = np.concatenate(
            [np.full(3, 1e-10 * rate_scale), np.full(3, 1e-10 * h_sat), np.full(4, 1e-11)]
        )
    else:
        atol_vec = np.full(10, atol)

    rhs = _closed_loop_rhs(j_plant, j_ctrl, kp, kd, w_orb, h_sat, plant)

    def saturation_event(t: float, x: FloatArray, q_c: FloatArray, w_c: FloatArray) -> float:
        return float(x[3] ** 2 + x[4] ** 2 + x[5] ** 2 - h_sat**2)

    saturation_event.direction = 1.0  # type: ignore[attr-defined]

    bounds = np.concatenate([commands.times[(commands.times > t0) & (commands.times < tf)], [tf]])
    t_list, x_list = [np.array([t0])], [x_init[None, :]]
    k_list = [np.array([commands.index_at(t0)])]
    sat_time: float | None = None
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
            events=saturation_event if sat_time is None else None,
        )
        if not sol.success:
            raise RuntimeError(f"plant integration failed at t = {t_start} s: {sol.message}")
        if sat_time is None and sol.t_events is not None and sol.t_events[0].size:
            sat_time = float(sol.t_events[0][0])
        x = sol.y[:, -1].copy()
        x[6:10] /= np.linalg.norm(x[6:10])  # remove integration drift of |q| at each restart
        t_list.append(sol.t[1:])
        x_list.append(sol.y[:, 1:].T)
        k_list.append(np.full(sol.t.size - 1, k))
        t_start = float(t_end)
    times = np.concatenate(t_list)
    states = np.concatenate(x_list)
    h_norm = np.linalg.norm(states[:, 3:6], axis=1)
    if sat_time is None and h_norm.max() >= h_sat:
        sat_time = float(times[int(np.argmax(h_norm >= h_sat))])
    saturated = sat_time is not None
    idx = np.concatenate(k_list)  # the command flown over each output point
    torques = saturate_torque(
        pd_torque(
            states[:, 6:10],
            states[:, 0:3],
            commands.quaternions[idx],
            commands.rates[idx],
            j_ctrl,
            kp,
            kd,
        ),
        states[:, 3:6],
        h_sat,
    )
    att, rate, mom = final_errors(states[-1], target)
    return SimulationResult(
        times=times,
        states=states,
        torques=torques,
        h_sat=h_sat,
        peak_momentum=h_sat if saturated else float(h_norm.max()),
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
    """``x0 = [ω, h, q]`` with perturbations (SPEC §8).

    The attitude perturbation ``(roll, pitch, yaw)`` (rad) is *added to the
    Euler angles* of ``q``; rate and momentum perturbations add per axis.
    """
    x = np.asarray(x0, dtype=float).copy()
    euler = attitude.to_euler(x[6:10]) + np.asarray(attitude_rad, dtype=float)
    x[6:10] = attitude.from_euler(*euler)
    x[0:3] += np.asarray(rate, dtype=float)
    x[3:6] += np.asarray(momentum, dtype=float)
    return x


def fly(
    scenario: Any,
    solution: Any,
    x0: ArrayLike | None = None,
    command_interval: float | None = None,
    plant: PlantModel | None = None,
    kp: float | None = None,
    kd: float | None = None,
) -> SimulationResult:
    """Fly a nominal ``solution`` of ``scenario`` in the plant (open loop, SPEC §3).

    Defaults: the scenario's initial state, command interval and gains, and a
    plant that is exactly the optimiser's model (no inertia error, no
    disturbance) — pass ``plant`` to fly a different vehicle.
    """
    from zpm.control import nominal_commands

    interval = float(scenario.command_interval if command_interval is None else command_interval)
    kp_ = float(scenario.kp if kp is None else kp)
    kd_ = float(scenario.kd if kd is None else kd)
    plant_ = plant or PlantModel(
        inertia=np.asarray(scenario.inertia), orbit_rate=scenario.orbit_rate, h_sat=scenario.h_sat
    )
    commands = nominal_commands(solution, scenario.inertia, kd_, interval)
    start = scenario.initial.vector() if x0 is None else np.asarray(x0, dtype=float)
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
