"""Closed loop with real-time corrections, two degrees of freedom (SPEC §7.4).

Feed-forward: the nominal commands (SPEC §3).  Feedback: at each update
time ``t_c`` the plant state is measured, a correction is computed on
``[t_c, t_f]`` and the remaining commands are replaced by those of the
corrected trajectory.  Guidance modes:

* ``open`` — no update: the nominal commands all the way;
* ``noc`` / ``mpc`` — neighboring optimal control / linear MPC, each
  computed against the *original* nominal (:class:`~zpm.correction.corrector.Corrector`);
* ``reopt`` — the benchmark: a full re-optimisation of formulation S from
  the measured state, warm-started from the nominal.

Updates every ``update_interval`` seconds from ``t_0`` (default 1000 s), or
at ``t_0`` only (``update_interval=None``).  The flight is the nonlinear
plant of :mod:`zpm.simulate`, integrated segment by segment between updates.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from zpm.control import Commands, command_times, nominal_commands
from zpm.correction.corrector import Correction, Corrector
from zpm.correction.laws import CorrectionError
from zpm.dynamics import PlantModel
from zpm.nominal import ConvergenceError, Solution, solve
from zpm.simulate import SimulationResult, Target, final_errors, simulate

FloatArray = NDArray[np.float64]

GUIDANCE = ("open", "mpc", "noc", "reopt")
DEFAULT_UPDATE_INTERVAL_S = 1000.0


@dataclass(frozen=True)
class Update:
    """One guidance update: when, what it cost, what it produced."""

    time_s: float
    compute_time_s: float
    ok: bool
    message: str
    correction: Correction | Solution | None


@dataclass(frozen=True)
class GuidedFlight:
    """A flown maneuver with its guidance updates."""

    guidance: str
    update_interval_s: float | None
    flight: SimulationResult
    updates: tuple[Update, ...]

    @property
    def update_times(self) -> list[float]:
        return [u.time_s for u in self.updates]

    @property
    def compute_times_s(self) -> FloatArray:
        return np.array([u.compute_time_s for u in self.updates if u.ok])

    def timing_summary(self) -> dict[str, float | int | None]:
        return timing_stats(self.compute_times_s)

    def summary(self, units: dict[str, str] | None = None) -> dict[str, Any]:
        out = self.flight.summary(units)
        out.update(
            {
                "guidance": self.guidance,
                "update_interval_s": self.update_interval_s,
                "update_times_s": self.update_times,
                "updates_failed": [
                    {"time_s": u.time_s, "message": u.message} for u in self.updates if not u.ok
                ],
                "correction_compute_time": self.timing_summary(),
            }
        )
        return out


def timing_stats(samples: ArrayLike) -> dict[str, float | int | None]:
    """``mean_s``, ``std_s``, ``p99_s``, ``median_s`` and ``count`` of compute times."""
    x = np.asarray(samples, dtype=float)
    if x.size == 0:
        return {"mean_s": None, "std_s": None, "p99_s": None, "median_s": None, "count": 0}
    return {
        "mean_s": float(x.mean()),
        "std_s": float(x.std(ddof=1)) if x.size > 1 else 0.0,
        "p99_s": float(np.percentile(x, 99)),
        "median_s": float(np.median(x)),
        "count": int(x.size),
    }


def update_schedule(t0: float, tf: float, interval: float | None) -> FloatArray:
    """Update times: ``t0, t0 + Δ, …`` before ``tf``; ``[t0]`` for initial-time only."""
    if interval is None:
        return np.array([float(t0)])
    if not (np.isfinite(interval) and interval > 0.0):
        raise CorrectionError(
            f"update interval must be a positive number of seconds, got {interval}"
        )
    return command_times(t0, tf, interval)


def _reoptimise(nominal: Solution, scenario: Any, t_c: float, x: FloatArray) -> Solution:
    from zpm.scenario import BoundaryState

    start = BoundaryState(omega=x[0:3], momentum=x[3:6], quaternion=x[6:10])
    tail = dataclasses.replace(scenario, t0=float(t_c), initial=start)
    return solve(tail, "slack", order=scenario.nodes, warm_start=nominal)


def fly_guided(
    scenario: Any,
    nominal: Solution,
    guidance: str = "noc",
    update_interval: float | None = DEFAULT_UPDATE_INTERVAL_S,
    x0: ArrayLike | None = None,
    plant: PlantModel | None = None,
    command_interval: float | None = None,
    q: ArrayLike | None = None,
    r: ArrayLike | None = None,
    solver: str = "fast",
    gains: dict[float, Any] | None = None,
) -> GuidedFlight:
    """Fly ``nominal`` (formulation S) in the plant with guidance updates (SPEC §7.4).

    ``gains`` optionally maps update times to precomputed gains
    (:meth:`Corrector.gain`, built for this command grid), the
    flight-software mode of NOC/MPC: an update is then a matrix–vector
    product (:meth:`PrecomputedGain.commands`).
    A correction that fails (inconsistent linear problem, non-convergent
    re-optimisation, measured momentum outside what the scenario admits)
    is recorded in the update list and not flown: the previous commands stay.
    """
    if guidance not in GUIDANCE:
        raise CorrectionError(f"guidance must be one of {', '.join(GUIDANCE)}, got {guidance!r}")
    if nominal.formulation != "slack":
        raise CorrectionError("guided flight needs a formulation-S nominal (formulation 'slack')")
    interval = float(scenario.command_interval if command_interval is None else command_interval)
    plant_ = plant or PlantModel(
        inertia=np.asarray(scenario.inertia), orbit_rate=scenario.orbit_rate, h_sat=scenario.h_sat
    )
    target = Target(
        omega=np.asarray(scenario.final.omega),
        momentum=np.asarray(scenario.final.momentum),
        quaternion=np.asarray(scenario.final.quaternion),
    )
    commands = nominal_commands(nominal, scenario.inertia, scenario.kd, interval)
    grid = commands.times
    x = scenario.initial.vector() if x0 is None else np.asarray(x0, dtype=float).copy()
    t0, tf = nominal.t0, nominal.tf
    updates: list[Update] = []
    corrector = None
    if guidance in ("mpc", "noc"):
        corrector = Corrector(nominal, scenario, guidance, q=q, r=r, solver=solver)
    elif gains is not None:
        raise CorrectionError("precomputed gains apply to guidance 'noc' or 'mpc' only")
    schedule = update_schedule(t0, tf, update_interval) if guidance != "open" else np.array([])
    stops = np.concatenate([schedule[schedule > t0], [tf]])
    pieces: list[SimulationResult] = []
    t_now = t0
    for t_next in np.concatenate([[t0], stops])[1:]:
        if guidance != "open" and np.any(np.isclose(schedule, t_now)):
            update, new = _update(
                guidance, corrector, gains, nominal, scenario, t_now, x, grid, interval
            )
            updates.append(update)
            if new is not None:
                commands = commands.replaced_from(new, t_now)
        piece = simulate(
            commands,
            x,
            t_now,
            float(t_next),
            plant_,
            scenario.inertia,
            scenario.kp,
            scenario.kd,
            target,
            command_interval=interval,
        )
        pieces.append(piece)
        x = piece.final_state.copy()
        t_now = float(t_next)
    return GuidedFlight(
        guidance=guidance,
        update_interval_s=update_interval if guidance != "open" else None,
        flight=_join(pieces, target, interval),
        updates=tuple(updates),
    )


def _update(
    guidance: str,
    corrector: Corrector | None,
    gains: dict[float, Any] | None,
    nominal: Solution,
    scenario: Any,
    t_c: float,
    x: FloatArray,
    grid: FloatArray,
    interval: float,
) -> tuple[Update, Commands | None]:
    started = time.perf_counter()
    times = np.concatenate([[t_c], grid[grid > t_c + 1e-9]])
    try:
        if guidance == "reopt":
            sol = _reoptimise(nominal, scenario, t_c, x)
            x_new = sol.state_at(times)
            new = _commands_from(times, x_new, sol.control_at(times), scenario)
            return Update(t_c, time.perf_counter() - started, True, "ok", sol), new
        assert corrector is not None
        if gains is not None and t_c in gains:
            new = gains[t_c].commands(x)  # flight-software mode: one matrix–vector product
            return Update(t_c, time.perf_counter() - started, True, "ok", None), new
        corr = corrector.correct(t_c, x)
        new = corr.commands(times, scenario.inertia, scenario.kd)
        return Update(t_c, corr.compute_time_s, True, "ok", corr), new
    except (CorrectionError, ConvergenceError, ValueError) as err:
        msg = str(err).splitlines()[0] if str(err) else type(err).__name__
        return Update(t_c, time.perf_counter() - started, False, msg, None), None


def _commands_from(times: FloatArray, x: FloatArray, u: FloatArray, scenario: Any) -> Commands:
    from zpm.control import feedforward_commands

    return feedforward_commands(
        times, x[:, 6:10], x[:, 0:3], u[:, 0:3], scenario.inertia, scenario.kd
    )


def _join(pieces: list[SimulationResult], target: Target, interval: float) -> SimulationResult:
    times = np.concatenate([pieces[0].times] + [p.times[1:] for p in pieces[1:]])
    states = np.concatenate([pieces[0].states] + [p.states[1:] for p in pieces[1:]])
    torques = np.concatenate([pieces[0].torques] + [p.torques[1:] for p in pieces[1:]])
    sat = [float(p.saturation_time_s) for p in pieces if p.saturation_time_s is not None]
    h_sat = pieces[0].h_sat
    att, rate, mom = final_errors(states[-1], target)
    return SimulationResult(
        times=times,
        states=states,
        torques=torques,
        h_sat=h_sat,
        peak_momentum=h_sat if sat else max(p.peak_momentum for p in pieces),
        saturated=bool(sat),
        saturation_time_s=sat[0] if sat else None,
        attitude_error_deg=att,
        rate_error=rate,
        momentum_error=mom,
        command_interval=interval,
    )
