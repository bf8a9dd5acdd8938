"""Closed loop with real-time corrections, two degrees of freedom (docs/method.md §7.4).

Feed-forward: the nominal commands (docs/method.md §3).  Feedback: at each update
time ``t_c`` the plant state is measured, a correction is computed on
``[t_c, t_f]`` and the remaining commands are replaced by those of the
corrected trajectory.  Guidance modes (:data:`zpm.modes.REGISTRY`):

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
plant of :mod:`zpm.plant.single`, integrated segment by segment between updates.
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

from zpm import modes
from zpm.control import Commands, command_times, nominal_commands
from zpm.correction.acceptance import below_capacity, capacity_refusal
from zpm.correction.bounded import BoundedCorrector
from zpm.correction.command_replan import CommandReplanner
from zpm.correction.estimate import DEFAULT_WINDOW_S, ModelError, estimate_flight
from zpm.correction.laws import CorrectionError
from zpm.correction.reference import expected_flight
from zpm.correction.reopt import Reoptimiser
from zpm.correction.scp import ScpPlanner
from zpm.correction.updates import FlightSetup, KeepPrediction, Update, Updater, UpdateRequest
from zpm.dynamics import PlantModel
from zpm.modes import DEFAULT_UPDATE_INTERVAL_S, GUIDANCE, RECOMMENDED
from zpm.navigation import Sensing, attitude_error
from zpm.nominal import ConvergenceError, Solution
from zpm.nominal.check import check_nominal_for
from zpm.plant.loop import Target
from zpm.plant.single import SimulationResult, joined, simulate
from zpm.sensors import SensorModel

if TYPE_CHECKING:
    from zpm.scenario import Scenario

from zpm.state import OMEGA, QUATERNION
from zpm.types import FloatArray


@dataclass(frozen=True)
class Navigation:
    """What the guidance knew of a flight flown with sensors (docs/method.md §12.4).

    At every measurement time ``times`` (K,): the navigated state ``states``
    (K, 10) ``[ω̂, h̃, q̂]``, the true state ``truth`` (K, 10) and the filter's
    attitude-error covariance ``attitude_covariance`` (K, 3, 3), rad².
    """

    sensors: SensorModel
    times: FloatArray
    states: FloatArray
    truth: FloatArray
    attitude_covariance: FloatArray

    @property
    def attitude_errors(self) -> FloatArray:
        """``δθ`` (K, 3) with ``q_true = q̂ ⊗ δq(δθ)``, rad."""
        return attitude_error(self.states[:, QUATERNION], self.truth[:, QUATERNION])

    @property
    def nees(self) -> FloatArray:
        """Attitude NEES ``δθᵀ P⁻¹ δθ`` at each measurement after the first (K − 1,)."""
        e = self.attitude_errors[1:]
        sol = np.linalg.solve(self.attitude_covariance[1:], e[..., None])[..., 0]
        return np.asarray(np.sum(e * sol, axis=1), dtype=float)

    def summary(self) -> dict[str, Any]:
        """Navigation accuracy: final attitude error and σ (deg), rate error (mdeg/s), NEES."""
        e = self.attitude_errors
        sd = np.sqrt(np.einsum("kii->ki", self.attitude_covariance))
        nees = self.nees
        return {
            "measurements": int(self.times.size),
            "final_attitude_error_deg": float(np.degrees(np.linalg.norm(e[-1]))),
            "final_attitude_sigma_deg": np.degrees(sd[-1]).tolist(),
            "final_rate_error_mdeg_s": float(
                np.degrees(np.linalg.norm(self.states[-1, OMEGA] - self.truth[-1, OMEGA])) * 1e3
            ),
            "attitude_nees_mean": float(nees.mean()) if nees.size else None,
        }


@dataclass(frozen=True)
class GuidedFlight:
    """A flown maneuver with its guidance updates (``navigation``: flown with sensors)."""

    guidance: str
    update_interval_s: float | None
    flight: SimulationResult
    updates: tuple[Update, ...]
    navigation: Navigation | None = None

    @property
    def update_times(self) -> list[float]:
        """Times of the guidance updates, s."""
        return [u.time_s for u in self.updates]

    @property
    def compute_times_s(self) -> FloatArray:
        """Wall time of each successful update, s."""
        return np.array([u.compute_time_s for u in self.updates if u.ok])

    def timing_summary(self) -> dict[str, float | int | None]:
        """Statistics of :attr:`compute_times_s`, s."""
        return timing_stats(self.compute_times_s)

    def summary(self, units: dict[str, str] | None = None) -> dict[str, Any]:
        """The flight's summary with its guidance, updates and navigation (JSON values)."""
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
        if self.navigation is not None:
            out["sensors"] = self.navigation.sensors.as_dict()
            out["navigation"] = self.navigation.summary()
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


# 10 parameters: fly_guided's arguments, checked in one place before any work.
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
    if modes.get(guidance).corrects:
        duration = validation.check_scenario(scenario).duration
        validation.check_update_interval(update_interval, interval, duration)
    validation.check_weights_apply(guidance, q, r)
    validation.check_solver(solver, guidance)
    return interval, x


# 17 parameters: the documented public call (docs/corrections.md); all but three optional.
def fly_guided(
    scenario: Scenario,
    nominal: Solution,
    guidance: str = RECOMMENDED,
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
    sensors: SensorModel | Sensing | None = None,
    replanner: CommandReplanner | None = None,
) -> GuidedFlight:
    """Fly ``nominal`` (formulation S) in the plant with guidance updates (docs/method.md §7.4).

    ``guidance`` is a mode of :data:`zpm.modes.REGISTRY` (default the recommended
    one, :data:`zpm.modes.RECOMMENDED`).  ``gains`` optionally maps update times to
    precomputed gains (:meth:`Corrector.gain`, built for this command grid), the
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
    correction instead, recorded as a fallback.  ``replanner`` optionally supplies a
    prepared :class:`~zpm.correction.command_replan.CommandReplanner` (mode
    ``commands``; built and its design solved per flight otherwise), ``scp`` a
    configured :class:`ScpPlanner` (``scp``, and the fallback of ``commands``).

    ``sensors`` (docs/method.md §12.4) is what the guidance knows of the plant:
    a :class:`~zpm.sensors.SensorModel` (its noise seeded as sample 0 of the
    ``"flight"`` stream of ``scenario``) or a :class:`~zpm.navigation.Sensing`
    (the caller's seeding, e.g. a campaign sample's).  The plant and its PD loop
    keep the true state; updates, plan checks, keep predictions and the
    model-error estimate see the navigated states only, and the estimate is the
    Bayesian one, shrunk to what is significant (:meth:`ModelError.significant`).
    ``None`` or a noise-free model flies exactly the noise-free flight.

    Every argument is checked first (:mod:`zpm.validation`, the command line's
    checks): a bad one raises :class:`~zpm.validation.ValidationError` or
    :class:`CorrectionError` naming it.
    """
    interval, x = _checked_arguments(
        scenario, nominal, guidance, update_interval, x0, plant, command_interval, q, r, solver
    )
    sensing = _sensing(sensors, scenario)
    check_nominal_for(scenario, nominal)  # NominalError: another scenario's, or not a solution
    mode = modes.get(guidance)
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
    if gains is not None and mode.law is None:
        raise CorrectionError("precomputed gains apply to the linear laws (noc, mpc) only")
    schedule = update_schedule(t0, tf, update_interval) if mode.corrects else np.array([])
    law: Updater | None = None
    if mode.corrects:
        setup = FlightSetup(
            mode, nominal, scenario, schedule, q, r, solver, gains, bounded, reoptimiser, scp,
            command_interval=interval, replanner=replanner,
        )  # fmt: skip
        law = mode.single_factory()(setup)
    if not mode.uses_reference or not schedule.size:
        reference = None
    elif reference is None:
        reference = expected_flight(scenario, commands, schedule)
    elif np.shape(reference) != (schedule.size, 10):
        raise CorrectionError(
            f"reference must hold one state [ω, h, q] per update time ({schedule.size} × 10), "
            f"got shape {np.shape(reference)}"
        )
    stops = np.concatenate([schedule[schedule > t0], [tf]])
    nav = None if sensing is None else _Navigated(sensing, t0, tf, x)
    # without sensors the estimator reads the true state every ESTIMATE_SAMPLE_S s
    history: _History | None = _History() if nav is None and mode.estimator else None
    pieces: list[SimulationResult] = []
    t_now = t0
    for t_next in stops:
        pending: Update | None = None
        if law is not None and np.any(np.isclose(schedule, t_now)):
            known = x if nav is None else nav.planning_state()  # what the guidance knows
            ref = None
            if reference is not None:
                ref = reference[int(np.argmin(np.abs(schedule - t_now)))]
            estimate = None
            if mode.estimator:
                estimate = _estimate(history, nav, scenario)
            keep = KeepPrediction(commands, known, t_now, tf, scenario, target)
            times = np.concatenate([[t_now], grid[grid > t_now + 1e-9]])
            pending, new = _update(law, UpdateRequest(t_now, known, times, ref, estimate, keep))
            if new is not None:
                commands = commands.replaced_from(new, t_now)
        inside = None
        if nav is not None:
            inside = nav.times_in(t_now, float(t_next))
        elif history is not None:
            inside = estimate_times(t_now, float(t_next))
        piece = simulate(
            commands, x, t_now, float(t_next), plant_, scenario.inertia, scenario.kp,
            scenario.kd, target, command_interval=interval, sample_times=inside,
        )  # fmt: skip
        if nav is not None:
            nav.observe(inside, piece.samples)
        elif history is not None and inside is not None and piece.samples is not None:
            history.add(inside, piece.samples)
        pieces.append(piece)
        if pending is not None:
            updates.append(dataclasses.replace(pending, flown_peak=float(piece.peak_momentum)))
        x = piece.final_state.copy()
        t_now = float(t_next)
    return GuidedFlight(
        guidance=guidance,
        update_interval_s=update_interval if mode.corrects else None,
        flight=joined(pieces, target, interval),
        updates=tuple(updates),
        navigation=None if nav is None else nav.record(),
    )


#: Spacing (s) of the true states a noise-free flight's estimator reads, from the
#: integrator's dense output (its steps unchanged).  The window integrals are trapezoid
#: sums: on the integrator's own steps, which reach 36 s between 90-s commands, 13A.1's
#: ΔJ came out 10 % of J off and its bias 1.8 ft·lbf; at 1 s, 1e-5 and 0.0006
#: (docs/experiments/2026-12-22-replan-commands.md).  The sensors' default rate is 1 Hz too.
ESTIMATE_SAMPLE_S = 1.0


def estimate_times(t_a: float, t_b: float) -> FloatArray:
    """The estimator's sample times in ``[t_a, t_b]``: every :data:`ESTIMATE_SAMPLE_S` s
    from ``t_a``, and ``t_b``.
    """
    n = int(np.floor((t_b - t_a) / ESTIMATE_SAMPLE_S + 1e-9))
    t = t_a + ESTIMATE_SAMPLE_S * np.arange(n + 1)
    return t if t[-1] >= t_b - 1e-9 else np.append(t, t_b)


class _History:
    """The true states a noise-free estimator reads: consecutive pieces' samples joined."""

    def __init__(self) -> None:
        self.times: list[FloatArray] = []
        self.states: list[FloatArray] = []

    def add(self, times: FloatArray, states: FloatArray) -> None:
        skip = 1 if self.times else 0  # a piece starts where the one before ended
        self.times.append(np.asarray(times, dtype=float)[skip:])
        self.states.append(np.asarray(states, dtype=float)[skip:])


def _estimate(
    history: _History | None, nav: _Navigated | None, scenario: Scenario
) -> ModelError | None:
    """The model-error estimate at an update: from the sampled true history without
    sensors, the Bayesian one of the navigated history (shrunk to what is significant)
    with them.
    """
    if nav is None:
        if history is None or not history.times:
            return None
        return estimate_flight(
            np.concatenate(history.times), np.concatenate(history.states),
            scenario.inertia, scenario.orbit_rate, DEFAULT_WINDOW_S,
        )  # fmt: skip
    if len(nav.times) < 2:
        return None
    return estimate_flight(
        np.array(nav.times), np.array(nav.states), scenario.inertia, scenario.orbit_rate,
        DEFAULT_WINDOW_S, noise=nav.sensing.model,
    ).significant()  # fmt: skip


def _sensing(sensors: object, scenario: Scenario) -> Sensing | None:
    """The flight's sensors and navigation, or ``None`` for the noise-free flight."""
    if sensors is None:
        return None
    if isinstance(sensors, SensorModel):
        sensing = Sensing(sensors, scenario.orbit_rate, scenario.name, "flight", 0, [0])
    elif isinstance(sensors, Sensing):
        if sensors.samples != 1 or sensors.count != 0:
            raise CorrectionError(
                "sensors: a Sensing for fly_guided must be fresh (nothing observed yet) and "
                f"of one sample; got {sensors.samples} samples, {sensors.count} observed"
            )
        sensing = sensors
    else:
        raise CorrectionError(
            f"sensors: must be a zpm.sensors.SensorModel, a zpm.navigation.Sensing or None, "
            f"got {type(sensors).__name__}"
        )
    return None if sensing.model.is_zero else sensing


class _Navigated:
    """What a flight with sensors knows (docs/method.md §12.4): the plant is integrated
    with the true state (the PD loop flies on it); at each measurement time
    ``t_0 + k / rate_hz`` its true state (the integrator's dense output) is measured and
    filtered, and an update plans from the navigated state of the latest measurement.
    """

    def __init__(self, sensing: Sensing, t0: float, tf: float, x0: FloatArray) -> None:
        self.sensing = sensing
        dt = sensing.interval
        count = int(np.floor((tf - t0) / dt * (1.0 + 1e-12))) + 1
        self.measured = t0 + dt * np.arange(count)
        self.times: list[float] = []
        self.states: list[FloatArray] = []
        self.truth: list[FloatArray] = []
        self.covariances: list[FloatArray] = []
        self.observe(self.measured[:1], x0[None])

    @property
    def state(self) -> FloatArray:
        """The navigated state of the latest measurement, ``[ω̂, h̃, q̂]``."""
        return self.states[-1]

    def planning_state(self) -> FloatArray:
        """What an update plans from: the latest measurement's navigated state with the
        rate of :meth:`~zpm.navigation.Navigator.planning_rate` (docs/method.md §12.4).
        """
        return self.sensing.planning_state()[0]

    def times_in(self, t_a: float, t_b: float) -> FloatArray:
        """The measurement times in ``(t_a, t_b]``."""
        return self.measured[(self.measured > t_a) & (self.measured <= t_b)]

    def observe(self, times: FloatArray | None, truth: FloatArray | None) -> None:
        """Measure and filter the true states ``truth`` at ``times``."""
        if times is None or truth is None or not times.size:
            return
        navigated, cov = self.sensing.observe_history(truth[None])
        self.times.extend(float(t) for t in times)
        self.states.extend(navigated[0])
        self.truth.extend(np.asarray(truth, dtype=float))
        self.covariances.extend(cov[0])

    def record(self) -> Navigation:
        """The flight's :class:`Navigation`."""
        return Navigation(
            self.sensing.model,
            np.array(self.times),
            np.array(self.states),
            np.array(self.truth),
            np.array(self.covariances),
        )


def _update(law: Updater, ask: UpdateRequest) -> tuple[Update, Commands | None]:
    """One update of ``law``; a failed correction is recorded, the previous commands stay."""
    started = time.perf_counter()
    try:
        update, commands = law.update(ask)
    except (CorrectionError, ConvergenceError, ValueError) as err:
        msg = str(err).splitlines()[0] if str(err) else type(err).__name__
        return Update(ask.t_c, time.perf_counter() - started, False, msg, None), None
    h_sat = float(ask.keep.scenario.h_sat)
    if commands is not None and update.planned_peak is not None:
        if not below_capacity(update.planned_peak, h_sat):
            refused = dataclasses.replace(
                update, ok=False, message=capacity_refusal(update.planned_peak, h_sat)
            )
            return refused, None
    return update, commands
