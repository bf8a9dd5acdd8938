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

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike
from scipy.integrate import solve_ivp

from zpm import attitude
from zpm.control import Commands, pd_torque
from zpm.dynamics import PlantModel, limit_torque, saturate_torque
from zpm.plant.loop import Target, final_errors, loop_derivative, loop_parameters
from zpm.state import MOMENTUM, OMEGA, QUATERNION
from zpm.types import FloatArray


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
    #: states at the ``sample_times`` :func:`simulate` was asked for (dense output), or None
    samples: FloatArray | None = None

    @property
    def peak_momentum_pct(self) -> float:
        """Peak momentum, % of ``h_sat``."""
        return 100.0 * self.peak_momentum / self.h_sat

    @property
    def rate_error_mdeg_s(self) -> float:
        """Final rate error ``|ω(t_f) − ω_f|``, mdeg/s."""
        return float(np.degrees(self.rate_error) * 1e3)

    @property
    def final_state(self) -> FloatArray:
        """State ``[ω, h, q]`` at the last output time."""
        return self.states[-1]

    def summary(self, units: dict[str, str] | None = None) -> dict[str, Any]:
        """The flight's results as JSON values, with ``units`` (field name → unit) if given."""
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
    """``rhs(t, x, q_c, w_c)`` of the single-run simulation (scalar :func:`loop_derivative`)."""
    prm = loop_parameters(
        j_plant, j_ctrl, kp, kd, w_orb, h_sat, plant.bias_torque, plant.torque_max
    )
    dist = plant.disturbance
    jinv = np.linalg.inv(j_plant)

    def rhs(t: float, x: FloatArray, q_c: FloatArray, w_c: FloatArray) -> FloatArray:
        dx, _ = loop_derivative(tuple(x.tolist()), tuple(q_c.tolist()), tuple(w_c.tolist()), prm)
        out = np.array(dx)
        if dist is not None:
            out[OMEGA] += jinv @ np.asarray(dist(t, x[QUATERNION]), dtype=float)
        return out

    return rhs


# 13 parameters: the integrator's inputs, called positionally from correction/ and tests.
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
    sample_times: ArrayLike | None = None,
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
    sample_times : optional times in ``[t0, tf]`` (increasing) at which the true
        state is also wanted (the sensors' measurement times): taken from the
        integrator's dense output, which leaves its steps unchanged, and returned
        as ``samples`` (quaternions normalised)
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
    wanted = None if sample_times is None else np.asarray(sample_times, dtype=float)
    got: list[FloatArray] = []
    if wanted is not None and wanted.size and wanted[0] <= t0:
        got.append(np.repeat(x_init[None], int(np.sum(wanted <= t0)), axis=0))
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
            dense_output=wanted is not None,
        )
        if not sol.success:
            raise RuntimeError(f"plant integration failed at t = {t_start} s: {sol.message}")
        if wanted is not None and sol.sol is not None:
            inside = wanted[(wanted > t_start) & (wanted <= float(t_end))]
            if inside.size:
                got.append(np.asarray(sol.sol(inside), dtype=float).T)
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
    samples = None if wanted is None else _normalized_samples(got)
    return _flown(
        times, states, torques, h_sat, peak_norm, sat_time, target, command_interval, samples
    )


def joined(pieces: Sequence[SimulationResult], target: Target, interval: float) -> SimulationResult:
    """One flight of consecutive ``pieces`` (each starting where the one before ended)."""
    times = np.concatenate([pieces[0].times] + [p.times[1:] for p in pieces[1:]])
    states = np.concatenate([pieces[0].states] + [p.states[1:] for p in pieces[1:]])
    torques = np.concatenate([pieces[0].torques] + [p.torques[1:] for p in pieces[1:]])
    sat = [float(p.saturation_time_s) for p in pieces if p.saturation_time_s is not None]
    peak = max(p.peak_momentum for p in pieces)
    h_sat = pieces[0].h_sat
    return _flown(times, states, torques, h_sat, peak, sat[0] if sat else None, target, interval)


# 9 parameters: the record's measured fields; the rest are derived here, in one place.
def _flown(
    times: FloatArray,
    states: FloatArray,
    torques: FloatArray,
    h_sat: float,
    peak: float,
    sat_time: float | None,
    target: Target,
    command_interval: float | None,
    samples: FloatArray | None = None,
) -> SimulationResult:
    """The :class:`SimulationResult` of a flight: its peak ``h_sat`` when it saturated (at
    ``sat_time``), its final errors against ``target``.
    """
    att, rate, mom = final_errors(states[-1], target)
    saturated = sat_time is not None
    return SimulationResult(
        times=times,
        states=states,
        torques=torques,
        h_sat=h_sat,
        peak_momentum=h_sat if saturated else peak,
        saturated=saturated,
        saturation_time_s=sat_time,
        attitude_error_deg=att,
        rate_error=rate,
        momentum_error=mom,
        command_interval=command_interval,
        samples=samples,
    )


def _normalized_samples(got: list[FloatArray]) -> FloatArray:
    out = np.concatenate(got) if got else np.empty((0, 10))
    out[:, QUATERNION] /= np.linalg.norm(out[:, QUATERNION], axis=1, keepdims=True)
    return out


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
    (:mod:`zpm.validation`): ``(command interval s, initial state, kp, kd)``.
    """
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
