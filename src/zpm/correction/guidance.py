"""Closed loop with real-time corrections, two degrees of freedom (docs/method.md §7.4).

Feed-forward: the nominal commands (docs/method.md §3).  Feedback: at each update
time ``t_c`` the plant state is measured, a correction is computed on
``[t_c, t_f]`` and the remaining commands are replaced by those of the
corrected trajectory.  Guidance modes (:data:`GUIDANCE`):

* ``open`` — no update: the nominal commands all the way;
* ``noc`` / ``mpc`` — neighboring optimal control / linear MPC about the
  original nominal, the error measured against the *expected flight*
  (:mod:`zpm.correction.reference`), so the PD loop's own tracking lag is not
  re-planned at every update;
* ``bounded`` — the bound-aware convex correction
  (:mod:`zpm.correction.bounded`): momentum bound at every node, soft
  terminal, the model error estimated from the flight so far
  (:mod:`zpm.correction.estimate`) fed into its dynamics;
* ``reopt`` — re-optimisation of formulation S from the measured state with
  bounded latency (:mod:`zpm.correction.reopt`): warm-started from the
  bound-aware correction's trajectory and the latest optimal plan's
  multipliers, capped in iterations and wall time, and the correction's
  plan flown (and reported as a fallback) when it does not converge;
* ``scp`` — sequential convex re-planning about the plan in flight
  (:mod:`zpm.correction.scp`): the model-error estimate in its dynamics, a
  hard cap below h_sat, a trust region; the best verified iterate flies, and
  an update with none keeps the previous commands;
* ``noc-thesis`` / ``mpc-thesis`` — the thesis's exact laws, the error
  measured against the nominal itself (reference variants).

Updates every ``update_interval`` seconds from ``t_0`` (default 1000 s), or
at ``t_0`` only (``update_interval=None``).  The flight is the nonlinear
plant of :mod:`zpm.simulate`, integrated segment by segment between updates.
Every update records the peak ``|h|`` its plan expects (``planned_peak``) and
the peak flown until the next update (``flown_peak``).
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from zpm.control import Commands, command_times, nominal_commands
from zpm.correction.acceptance import PLAN_MARGIN, keep_peak, plan_accepted, plan_rescued
from zpm.correction.bounded import BoundedCorrector
from zpm.correction.corrector import Correction, Corrector, reference_state
from zpm.correction.estimate import DEFAULT_WINDOW_S, ModelError, estimate_flight
from zpm.correction.laws import CorrectionError
from zpm.correction.reference import expected_flight
from zpm.correction.reopt import Reoptimiser
from zpm.correction.scp import ScpFlight, ScpPlanner
from zpm.dynamics import PlantModel
from zpm.modes import DEFAULT_UPDATE_INTERVAL_S, GUIDANCE, LINEAR_LAWS, THESIS_MODES
from zpm.nominal import ConvergenceError, Solution
from zpm.nominal.check import check_nominal_for
from zpm.plant.loop import Target, final_errors
from zpm.plant.single import SimulationResult, simulate
from zpm.state import MOMENTUM, OMEGA, QUATERNION

if TYPE_CHECKING:
    from zpm.scenario import Scenario

from zpm.types import FloatArray


@dataclass(frozen=True)
class Update:
    """One guidance update: when, what it cost, what it produced.

    ``compute_time_s`` is the update's wall time: the correction, its commands
    and, for a linear plan the plan check refuses, the prediction of keeping the
    commands (:func:`zpm.simulate.keep_peak`).  ``planned_peak`` is the largest
    ``|h|`` of the plan at its nodes (momentum unit; ``None`` when nothing was
    planned), ``flown_peak`` the largest ``|h|`` flown from this update to
    the next; ``estimate`` the model error the plan used (``bounded``,
    ``reopt``'s correction); ``fallback`` is true when a re-optimisation
    did not converge in its budget and the correction's plan flew instead
    (``scp``: when an earlier iterate flew because the latest failed its checks).
    """

    time_s: float
    compute_time_s: float
    ok: bool
    message: str
    correction: Correction | Solution | None
    planned_peak: float | None = None
    flown_peak: float | None = None
    estimate: ModelError | None = None
    fallback: bool = False

    def summary(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "time_s": self.time_s,
            "ok": self.ok,
            "fallback": self.fallback,
            "message": self.message,
            "compute_time_s": self.compute_time_s,
            "planned_peak_momentum": self.planned_peak,
            "flown_peak_momentum": self.flown_peak,
        }
        if self.estimate is not None:
            out["estimate"] = {
                "delta_inertia": self.estimate.delta_inertia[0].tolist(),
                "bias_torque": self.estimate.bias_torque[0].tolist(),
                "trusted": bool(self.estimate.trusted[0]),
                "windows": int(self.estimate.windows),
                "condition": float(self.estimate.condition[0]),
            }
        return out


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
                "updates_fallback": [
                    {"time_s": u.time_s, "message": u.message} for u in self.updates if u.fallback
                ],
                "correction_compute_time": self.timing_summary(),
                "updates": [u.summary() for u in self.updates],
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


def _checked_arguments(
    scenario: object,
    nominal: object,
    guidance: object,
    update_interval: object,
    x0: object,
    plant: object,
    command_interval: object,
    q: object,
    r: object,
    solver: object,
) -> tuple[float, FloatArray]:
    """:func:`fly_guided`'s arguments checked: ``(command interval s, initial state)``."""
    from zpm import validation
    from zpm.plant.single import _checked_flight

    if not isinstance(guidance, str) or guidance not in GUIDANCE:
        raise CorrectionError(f"guidance: must be one of {', '.join(GUIDANCE)}, got {guidance!r}")
    interval, x, _, _ = _checked_flight(
        scenario, nominal, x0, command_interval, plant, nominal_name="nominal"
    )
    if getattr(nominal, "formulation", None) != "slack":
        raise CorrectionError(
            "nominal: guided flight needs a formulation-S nominal (formulation 'slack')"
        )
    if guidance != "open":
        duration = validation.check_scenario(scenario).duration
        validation.check_update_interval(update_interval, interval, duration)
    validation.check_weights_apply(guidance, q, r)
    validation.check_solver(solver, guidance)
    return interval, x


def fly_guided(
    scenario: Scenario,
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
    bounded: BoundedCorrector | None = None,
    reoptimiser: Reoptimiser | None = None,
    reference: FloatArray | None = None,
    scp: ScpPlanner | None = None,
) -> GuidedFlight:
    """Fly ``nominal`` (formulation S) in the plant with guidance updates (docs/method.md §7.4).

    ``gains`` optionally maps update times to precomputed gains
    (:meth:`Corrector.gain`, built for this command grid), the
    flight-software mode of the linear laws: an update is then a
    matrix–vector product (:meth:`PrecomputedGain.commands`).  ``bounded``
    optionally supplies a configured :class:`BoundedCorrector` (default
    weights otherwise), ``reoptimiser`` a configured :class:`Reoptimiser`
    (iteration cap, time budget; a fresh one, warm-started from ``nominal``,
    otherwise); ``reference`` the expected flight at the update times
    (:func:`~zpm.correction.reference.expected_flight` of the nominal
    commands; computed when ``None``).  A correction that fails
    (inconsistent linear problem, convex solve not converged, plan refused)
    is recorded in the update list and not flown: the previous commands
    stay.  A re-optimisation that does not converge flies its bound-aware
    correction instead, recorded as a fallback.

    Every argument is checked first (:mod:`zpm.validation`, the command line's
    checks): a bad one raises :class:`~zpm.validation.ValidationError` or
    :class:`CorrectionError` naming it.
    """
    interval, x = _checked_arguments(
        scenario, nominal, guidance, update_interval, x0, plant, command_interval, q, r, solver
    )
    check_nominal_for(scenario, nominal)  # NominalError: another scenario's, or not a solution
    plant_ = plant or PlantModel(
        inertia=np.asarray(scenario.inertia),
        orbit_rate=scenario.orbit_rate,
        h_sat=scenario.h_sat,
        torque_max=scenario.torque_max,
    )
    target = Target(
        omega=np.asarray(scenario.final.omega),
        momentum=np.asarray(scenario.final.momentum),
        quaternion=np.asarray(scenario.final.quaternion),
    )
    commands = nominal_commands(nominal, scenario.inertia, scenario.kd, interval)
    grid = commands.times
    t0, tf = nominal.t0, nominal.tf
    updates: list[Update] = []
    law: Corrector | BoundedCorrector | Reoptimiser | ScpFlight | None = None
    if guidance in LINEAR_LAWS:
        law = Corrector(nominal, scenario, LINEAR_LAWS[guidance], q=q, r=r, solver=solver)
    elif gains is not None:
        raise CorrectionError("precomputed gains apply to the linear laws (noc, mpc) only")
    if guidance == "bounded":
        law = bounded if bounded is not None else BoundedCorrector(nominal, scenario)
    if guidance == "reopt":
        law = reoptimiser
        if law is None:
            corrector = bounded if bounded is not None else BoundedCorrector(nominal, scenario)
            law = Reoptimiser(scenario, nominal, corrector)
        law.prepare()  # set-up, not an update: the capped IPOPT instance
    schedule = update_schedule(t0, tf, update_interval) if guidance != "open" else np.array([])
    if guidance == "scp":
        law = ScpFlight(scp if scp is not None else ScpPlanner(nominal, scenario))
        law.planner.prepare(schedule)  # set-up, not an update: the subproblems' patterns
    if guidance not in ("noc", "mpc", "bounded", "reopt", "scp") or not schedule.size:
        reference = None
    elif reference is None:
        reference = expected_flight(scenario, commands, schedule)
    elif np.shape(reference) != (schedule.size, 10):
        raise CorrectionError(
            f"reference must hold one state [ω, h, q] per update time ({schedule.size} × 10), "
            f"got shape {np.shape(reference)}"
        )
    stops = np.concatenate([schedule[schedule > t0], [tf]])
    pieces: list[SimulationResult] = []
    t_now = t0
    for t_next in np.concatenate([[t0], stops])[1:]:
        pending: Update | None = None
        if guidance != "open" and np.any(np.isclose(schedule, t_now)):
            ref = None
            if reference is not None:
                ref = reference[int(np.argmin(np.abs(schedule - t_now)))]
            estimate = None
            if guidance in ("bounded", "reopt", "scp") and pieces:
                history = _join(pieces, target, interval)
                estimate = estimate_flight(
                    history.times, history.states, scenario.inertia, scenario.orbit_rate,
                    DEFAULT_WINDOW_S,
                )  # fmt: skip
            keep = _KeepPrediction(commands, x, t_now, tf, scenario, target)
            pending, new = _update(
                guidance, law, gains, nominal, scenario, t_now, x, grid, ref, estimate, keep
            )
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
        if pending is not None:
            updates.append(dataclasses.replace(pending, flown_peak=float(piece.peak_momentum)))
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
    law: Corrector | BoundedCorrector | Reoptimiser | ScpFlight | None,
    gains: dict[float, Any] | None,
    nominal: Solution,
    scenario: Scenario,
    t_c: float,
    x: FloatArray,
    grid: FloatArray,
    reference: FloatArray | None,
    estimate: ModelError | None,
    keep: _KeepPrediction | None = None,
) -> tuple[Update, Commands | None]:
    started = time.perf_counter()
    times = np.concatenate([[t_c], grid[grid > t_c + 1e-9]])
    try:
        if isinstance(law, Reoptimiser):
            return _reoptimised(law, scenario, t_c, x, times, reference, estimate)
        if isinstance(law, ScpFlight):
            return _replanned(law, scenario, t_c, x, times, reference, estimate)
        if isinstance(law, BoundedCorrector):
            plan = law.correct(t_c, x, reference=reference, error=estimate)
            corr = plan.correction
            new = corr.commands(times, scenario.inertia, scenario.kd)
            msg = "ok"
            if plan.excess > 1e-6 * float(scenario.h_max):
                msg = f"ok, plan above h_max (soft bound): planned peak {plan.planned_peak:.6g}"
            return (
                Update(
                    t_c, corr.compute_time_s, True, msg, corr, plan.planned_peak, None, estimate
                ),
                new,
            )
        assert law is not None
        margin = None if guidance in THESIS_MODES else PLAN_MARGIN[LINEAR_LAWS[guidance]]
        h_meas = float(np.linalg.norm(x[MOMENTUM]))
        if gains is not None and t_c in gains:
            cmap = gains[t_c].command_map  # flight-software mode: one matrix–vector product
            if reference is not None:  # measured against the expected flight, as below
                x_ref = reference_state(reference, float(scenario.h_max))
                cmap = dataclasses.replace(cmap, x_star_c=x_ref)
            new = cmap.for_state(x)
            peak = float(cmap.planned_peaks(x[None])[0])
            linear: Correction | None = None
        else:
            linear = law.correct(t_c, x, reference=reference)
            new = linear.commands(times, scenario.inertia, scenario.kd)
            peak = float(np.linalg.norm(linear.states[:, MOMENTUM], axis=1).max())
        msg = "ok"
        if margin is not None and not plan_accepted(
            peak, h_meas, scenario.h_max, scenario.h_sat, margin
        ):
            kept = keep.peak() if keep is not None else None
            if kept is None or not plan_rescued(peak, kept, float(scenario.h_sat)):
                elapsed = time.perf_counter() - started
                refused = _refused(peak, scenario, kept)
                return Update(t_c, elapsed, False, refused, linear, peak), None
            msg = (
                f"ok, plan above the plan limit flown: planned peak |h| {peak:.6g}; keeping "
                "the commands is predicted to saturate the CMGs"
            )
        return Update(t_c, time.perf_counter() - started, True, msg, linear, peak), new
    except (CorrectionError, ConvergenceError, ValueError) as err:
        msg = str(err).splitlines()[0] if str(err) else type(err).__name__
        return Update(t_c, time.perf_counter() - started, False, msg, None), None


def _reoptimised(
    law: Reoptimiser,
    scenario: Scenario,
    t_c: float,
    x: FloatArray,
    times: FloatArray,
    reference: FloatArray | None,
    estimate: ModelError | None,
) -> tuple[Update, Commands | None]:
    """A ``reopt`` update: the re-optimised plan, else the correction's, else none."""
    out = law.update(t_c, x, reference=reference, estimate=estimate)
    if isinstance(out.plan, Solution):
        sol = out.plan
        new = _commands_from(times, sol.state_at(times), sol.control_at(times), scenario)
        return Update(t_c, out.compute_time_s, True, "ok", sol, out.planned_peak), new
    if out.plan is None:
        msg = (
            f"re-optimisation failed ({out.reason}) and so did the correction "
            f"({out.correction_message}); previous commands kept"
        )
        return Update(t_c, out.compute_time_s, False, msg, None, None, None, estimate), None
    corr = out.plan.correction
    msg = f"re-optimisation not flown ({out.reason}); bound-aware correction flown"
    return (
        Update(t_c, out.compute_time_s, True, msg, corr, out.planned_peak, None, estimate, True),
        corr.commands(times, scenario.inertia, scenario.kd),
    )


def _replanned(
    law: ScpFlight,
    scenario: Scenario,
    t_c: float,
    x: FloatArray,
    times: FloatArray,
    reference: FloatArray | None,
    estimate: ModelError | None,
) -> tuple[Update, Commands | None]:
    """An ``scp`` update: the best verified iterate flies, else the previous commands stay."""
    plan = law.update(t_c, x, reference=reference, estimate=estimate)
    corr = plan.correction
    if corr is None:
        return (
            Update(t_c, plan.compute_time_s, False, plan.message, None, None, None, estimate),
            None,
        )
    update = Update(
        t_c, plan.compute_time_s, True, plan.message, corr, plan.planned_peak, None, estimate,
        plan.fallback,
    )  # fmt: skip
    return update, corr.commands(times, scenario.inertia, scenario.kd)


def _refused(peak: float, scenario: Scenario, kept: float | None = None) -> str:
    keep = "" if kept is None else f" (keeping them predicted to peak at {kept:.6g})"
    return (
        f"plan refused: planned peak |h| {peak:.6g} beyond the plan limit above h_max "
        f"{float(scenario.h_max):.6g}; previous commands kept{keep}"
    )


@dataclass(frozen=True)
class _KeepPrediction:
    """What keeping the commands in force to ``t_stop`` would fly (the guidance's model)."""

    commands: Commands
    x: FloatArray
    t_c: float
    t_stop: float
    scenario: Scenario
    target: Target

    def peak(self) -> float:
        """Predicted peak ``|h|`` (:func:`zpm.simulate.keep_peak`, as campaigns do)."""
        s, c = self.scenario, self.commands
        return float(
            keep_peak(
                c, c.quaternions[None], c.rates[None], self.x[None], self.t_c, self.t_stop,
                s.inertia, s.orbit_rate, s.h_sat, s.kp, s.kd, self.target,
                torque_max=s.torque_max,
            )[0]
        )  # fmt: skip


def _commands_from(times: FloatArray, x: FloatArray, u: FloatArray, scenario: Scenario) -> Commands:
    from zpm.control import feedforward_commands

    return feedforward_commands(
        times, x[:, QUATERNION], x[:, OMEGA], u[:, 0:3], scenario.inertia, scenario.kd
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
