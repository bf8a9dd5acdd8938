"""Single-flight guidance updates: each mode's updater (docs/method.md §7.4).

The single-flight factories of :data:`zpm.modes.REGISTRY`
(:attr:`zpm.modes.Mode.single`) live here: each takes a :class:`FlightSetup` and
returns an :class:`Updater`, whose ``update(ask)`` (an :class:`UpdateRequest`: ``t_c, x,
times, reference, estimate, keep``) gives the :class:`Update` record and the commands to
fly from ``t_c`` (``None``: the previous commands stay).
:func:`zpm.correction.guidance.fly_guided` flies them.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
from numpy.typing import ArrayLike

from zpm.control import Commands, feedforward_commands
from zpm.correction.acceptance import PLAN_MARGIN, keep_peak, plan_accepted, plan_rescued
from zpm.correction.bounded import BoundedCorrector
from zpm.correction.command_replan import CommandPlan, CommandReplanError, CommandReplanner
from zpm.correction.corrector import Correction, Corrector, reference_state
from zpm.correction.estimate import ModelError
from zpm.correction.laws import CorrectionError
from zpm.correction.reopt import Reoptimiser
from zpm.correction.scp import ScpPlan, ScpPlanner
from zpm.modes import Mode
from zpm.nominal import Solution
from zpm.plant.batch import DEFAULT_BATCH_STEP_S, KeptCommands
from zpm.plant.loop import Target
from zpm.state import MOMENTUM, OMEGA, QUATERNION
from zpm.types import FloatArray

if TYPE_CHECKING:
    from zpm.scenario import Scenario


@dataclass(frozen=True)
class Update:
    """One guidance update: when, what it cost, what it produced.

    ``compute_time_s`` is the update's wall time: the correction, its commands
    and, for a linear plan the plan check refuses, the prediction of keeping the
    commands (:func:`zpm.correction.acceptance.keep_peak`).  ``planned_peak`` is the largest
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
    correction: Correction | Solution | CommandPlan | None
    planned_peak: float | None = None
    flown_peak: float | None = None
    estimate: ModelError | None = None
    fallback: bool = False

    def summary(self) -> dict[str, Any]:
        """The update as JSON values (its estimate included when it has one)."""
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
            sd = self.estimate.std
            if sd is not None:
                out["estimate"]["delta_inertia_std"] = _inertia_of(sd[0, 0:6])
                out["estimate"]["bias_torque_std"] = sd[0, 6:9].tolist()
            if self.estimate.posterior is not None:
                post = self.estimate.posterior[0]
                out["estimate"]["posterior_delta_inertia"] = _inertia_of(post[0:6])
                out["estimate"]["posterior_bias_torque"] = post[6:9].tolist()
        return out


def _inertia_of(elements: FloatArray) -> list[list[float]]:
    """(6,) elements xx, yy, zz, xy, xz, yz → the symmetric 3 × 3 matrix as lists."""
    xx, yy, zz, xy, xz, yz = (float(v) for v in elements)
    return [[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]]


@dataclass(frozen=True)
class FlightSetup:
    """What a mode's single-flight factory (:attr:`zpm.modes.Mode.single`) is built from.

    ``q``, ``r``, ``solver``: the linear laws' weights and TPBVP solver; ``gains``
    precomputed gains of a linear law; ``bounded``, ``reoptimiser``, ``scp`` a
    configured law to use instead of a fresh one (``replanner`` a prepared command
    re-planner); ``schedule`` the update times;
    ``command_interval`` the flight's hold (s; the scenario's when ``None``).
    """

    mode: Mode
    nominal: Solution
    scenario: Scenario
    schedule: FloatArray
    q: ArrayLike | None = None
    r: ArrayLike | None = None
    solver: str = "fast"
    gains: dict[float, Any] | None = None
    bounded: BoundedCorrector | None = None
    reoptimiser: Reoptimiser | None = None
    scp: ScpPlanner | None = None
    command_interval: float | None = None
    replanner: CommandReplanner | None = None


@dataclass(frozen=True)
class UpdateRequest:
    """What one update is asked: plan from ``x`` at ``t_c`` (s) for the command ``times``.

    ``reference`` the expected flight's state at ``t_c`` (``None``: the nominal's),
    ``estimate`` the model-error estimate of the flight so far, ``keep`` what keeping
    the commands in force would fly.
    """

    t_c: float
    x: FloatArray
    times: FloatArray
    reference: FloatArray | None
    estimate: ModelError | None
    keep: KeepPrediction


class Updater(Protocol):
    """One mode's single-flight updates: the plan from ``x`` at ``t_c`` and its commands."""

    def update(self, ask: UpdateRequest) -> tuple[Update, Commands | None]:
        """The update asked for and the commands to fly (``None``: the old ones stay)."""


@dataclass(frozen=True)
class _LinearUpdater:
    """``noc`` / ``mpc`` (and the thesis laws): a linear correction, its plan checked."""

    law: Corrector
    scenario: Scenario
    margin: float | None
    gains: dict[float, Any] | None

    def update(self, ask: UpdateRequest) -> tuple[Update, Commands | None]:
        """The linear law's correction, flown unless the plan check refuses it."""
        started = time.perf_counter()
        scenario, gains, t_c, x = self.scenario, self.gains, ask.t_c, ask.x
        h_meas = float(np.linalg.norm(x[MOMENTUM]))
        if gains is not None and t_c in gains:
            cmap = gains[t_c].command_map  # flight-software mode: one matrix–vector product
            if ask.reference is not None:  # measured against the expected flight, as below
                x_ref = reference_state(ask.reference, float(scenario.h_max))
                cmap = dataclasses.replace(cmap, x_star_c=x_ref)
            new = cmap.for_state(x)
            peak = float(cmap.planned_peaks(x[None])[0])
            linear: Correction | None = None
        else:
            linear = self.law.correct(t_c, x, reference=ask.reference)
            new = linear.commands(ask.times, scenario.inertia, scenario.kd)
            peak = float(np.linalg.norm(linear.states[:, MOMENTUM], axis=1).max())
        msg = "ok"
        if self.margin is not None and not plan_accepted(
            peak, h_meas, scenario.h_max, scenario.h_sat, self.margin
        ):
            kept = ask.keep.peak()
            if not plan_rescued(peak, kept, float(scenario.h_sat)):
                elapsed = time.perf_counter() - started
                refused = _refused(peak, scenario, kept)
                return Update(t_c, elapsed, False, refused, linear, peak), None
            msg = (
                f"ok, plan above the plan limit flown: planned peak |h| {peak:.6g}; keeping "
                "the commands is predicted to saturate the CMGs"
            )
        return Update(t_c, time.perf_counter() - started, True, msg, linear, peak), new


def linear_updater(setup: FlightSetup) -> _LinearUpdater:
    """A linear law's updates (``noc``, ``mpc``, the thesis laws)."""
    mode = setup.mode
    assert mode.law is not None
    law = Corrector(
        setup.nominal, setup.scenario, mode.law, q=setup.q, r=setup.r, solver=setup.solver
    )
    margin = None if mode.thesis else PLAN_MARGIN[mode.law]
    return _LinearUpdater(law, setup.scenario, margin, setup.gains)


@dataclass(frozen=True)
class _PlanningUpdater:
    """``bounded``, ``reopt``, ``scp``: the mode's plan recorded, its commands flown if any.

    ``plan`` maps the request to the :class:`Update` (``flown_peak`` still unset) whose
    ``correction`` flies: a :class:`Correction` by its own commands, a
    :class:`~zpm.nominal.Solution` by its feed-forward ones; ``None`` keeps the old ones.
    """

    plan: Callable[[UpdateRequest], Update]
    scenario: Scenario

    def update(self, ask: UpdateRequest) -> tuple[Update, Commands | None]:
        """The mode's plan at ``ask.t_c`` and the commands it flies."""
        update, s, times = self.plan(ask), self.scenario, ask.times
        flown = update.correction
        if flown is None:
            return update, None
        if isinstance(flown, CommandPlan):  # commands already: the plan is the table
            return update, flown.commands_at(times)
        if isinstance(flown, Solution):
            x, u = flown.state_at(times), flown.control_at(times)
            return update, feedforward_commands(
                times, x[:, QUATERNION], x[:, OMEGA], u[:, 0:3], s.inertia, s.kd
            )
        return update, flown.commands(times, s.inertia, s.kd)


def bounded_updater(setup: FlightSetup) -> _PlanningUpdater:
    """The bound-aware correction's updates (a configured corrector, or a fresh one)."""
    law = setup.bounded or BoundedCorrector(setup.nominal, setup.scenario)
    h_max = float(setup.scenario.h_max)

    def plan(ask: UpdateRequest) -> Update:
        out = law.correct(ask.t_c, ask.x, reference=ask.reference, error=ask.estimate)
        corr, peak = out.correction, out.planned_peak
        msg = "ok"
        if out.excess > 1e-6 * h_max:
            msg = f"ok, plan above h_max (soft bound): planned peak {peak:.6g}"
        return Update(ask.t_c, corr.compute_time_s, True, msg, corr, peak, None, ask.estimate)

    return _PlanningUpdater(plan, setup.scenario)


def reopt_updater(setup: FlightSetup) -> _PlanningUpdater:
    """Re-optimisation's updates; its capped IPOPT instance is built here (set-up).

    The re-optimised plan flies, else the bound-aware correction's (a fallback), else none.
    """
    law = setup.reoptimiser
    if law is None:
        corrector = setup.bounded or BoundedCorrector(setup.nominal, setup.scenario)
        law = Reoptimiser(setup.scenario, setup.nominal, corrector)
    law.prepare()  # set-up, not an update: the capped IPOPT instance

    def plan(ask: UpdateRequest) -> Update:
        t_c, estimate = ask.t_c, ask.estimate
        out = law.update(t_c, ask.x, reference=ask.reference, estimate=estimate)
        if isinstance(out.plan, Solution):
            return Update(t_c, out.compute_time_s, True, "ok", out.plan, out.planned_peak)
        if out.plan is None:
            msg = (
                f"re-optimisation failed ({out.reason}) and so did the correction "
                f"({out.correction_message}); previous commands kept"
            )
            return Update(t_c, out.compute_time_s, False, msg, None, None, None, estimate)
        msg = f"re-optimisation not flown ({out.reason}); bound-aware correction flown"
        corr = out.plan.correction
        return Update(
            t_c, out.compute_time_s, True, msg, corr, out.planned_peak, None, estimate, True
        )

    return _PlanningUpdater(plan, setup.scenario)


def scp_updater(setup: FlightSetup) -> _PlanningUpdater:
    """Sequential convex re-planning's updates; the subproblems' patterns built here.

    Each update re-plans warm from the plan in flight; the best verified iterate flies,
    else the previous commands stay.
    """
    planner = setup.scp if setup.scp is not None else ScpPlanner(setup.nominal, setup.scenario)
    planner.prepare(setup.schedule)  # set-up, not an update: the subproblems' patterns
    latest: ScpPlan | None = None  # the latest plan with a correction: the warm start

    def plan(ask: UpdateRequest) -> Update:
        nonlocal latest
        out = planner.plan(ask.t_c, ask.x, reference=ask.reference, error=ask.estimate, warm=latest)
        corr, t_c, estimate = out.correction, ask.t_c, ask.estimate
        if corr is None:
            return Update(t_c, out.compute_time_s, False, out.message, None, None, None, estimate)
        latest = out
        return Update(
            t_c, out.compute_time_s, True, out.message, corr, out.planned_peak, None, estimate,
            out.fallback,
        )  # fmt: skip

    return _PlanningUpdater(plan, setup.scenario)


def command_updater(setup: FlightSetup) -> _PlanningUpdater:
    """Re-planning through the PD loop on the flight's command grid
    (:mod:`zpm.correction.command_replan`); the NLP is built here (set-up).

    Each update re-plans the remaining commands warm from the latest re-plan.  A re-plan
    that fails (IPOPT, or its own flight's checks) does not fly: the sequential convex
    planner's update flies instead (``scp``, flagged as a fallback), else none.
    """
    s = setup.scenario
    interval = s.command_interval if setup.command_interval is None else setup.command_interval
    replanner: CommandReplanner | None = setup.replanner
    if replanner is None:
        replanner = CommandReplanner(s, setup.nominal, float(interval))
    elif abs(replanner.interval - float(interval)) > 1e-9 * float(interval):
        raise CorrectionError(
            f"replanner: designed for {replanner.interval:g}-s commands, the flight flies "
            f"{float(interval):g}-s ones; build it with command_interval={float(interval):g}"
        )
    unavailable = ""
    try:
        replanner.prepare()
    except CommandReplanError as failed:  # no design at this hold: every update falls back
        replanner, unavailable = None, failed.reason
    fallback = scp_updater(setup)
    latest: CommandPlan | None = None  # the latest re-plan flown: the warm start

    def plan(ask: UpdateRequest) -> Update:
        nonlocal latest
        started = time.perf_counter()
        try:
            if replanner is None:
                raise CommandReplanError(unavailable)
            out = replanner.plan(ask.t_c, ask.x, ask.estimate, warm=latest)
        except CommandReplanError as failed:
            other = fallback.plan(ask)
            msg = f"command re-plan not flown ({failed.reason}); sequential convex plan: "
            return dataclasses.replace(
                other,
                message=msg + other.message,
                compute_time_s=time.perf_counter() - started,
                fallback=other.correction is not None,
            )
        latest = out
        msg = "ok"
        if out.planned_peak > (1.0 + 1e-6) * float(s.h_max):
            msg = f"ok, plan above h_max (soft bound): planned peak {out.planned_peak:.6g}"
        elapsed = time.perf_counter() - started
        return Update(ask.t_c, elapsed, True, msg, out, out.planned_peak, None, ask.estimate)

    return _PlanningUpdater(plan, setup.scenario)


def _refused(peak: float, scenario: Scenario, kept: float | None = None) -> str:
    keep = "" if kept is None else f" (keeping them predicted to peak at {kept:.6g})"
    return (
        f"plan refused: planned peak |h| {peak:.6g} beyond the plan limit above h_max "
        f"{float(scenario.h_max):.6g}; previous commands kept{keep}"
    )


@dataclass(frozen=True)
class KeepPrediction:
    """What keeping the commands in force to ``t_stop`` would fly (the guidance's model)."""

    commands: Commands
    x: FloatArray
    t_c: float
    t_stop: float
    scenario: Scenario
    target: Target

    def peak(self) -> float:
        """Predicted peak ``|h|`` (:func:`zpm.correction.acceptance.keep_peak`, as campaigns do)."""
        s, c = self.scenario, self.commands
        kept = KeptCommands(
            np.array([0]), c, c.quaternions[None], c.rates[None], self.x[None], self.t_c,
            self.t_stop, np.asarray(s.inertia), s.orbit_rate, s.h_sat, s.kp, s.kd, self.target,
            DEFAULT_BATCH_STEP_S, s.torque_max,
        )  # fmt: skip
        return float(keep_peak(kept)[0])
