"""A campaign's guidance set-up: each mode's batched updates (docs/method.md §7.4, §8).

The campaign factories of :data:`zpm.modes.REGISTRY` (:attr:`zpm.modes.Mode.batch`)
live here.  Each takes a :class:`BatchSetup` and returns ``(updates, per-sample
problem)``: the batch updates :func:`zpm.plant.batch.simulate_batch` applies to every
sample at once, or, for a mode flown sample by sample, ``()`` and what each
sample's single flight needs.  Campaigns give the convex solves no clock: a sample
must not depend on the load.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from zpm import control, modes, validation
from zpm.campaign.perturbations import CampaignError
from zpm.modes import Mode
from zpm.plant.batch import DEFAULT_BATCH_STEP_S
from zpm.types import FloatArray

if TYPE_CHECKING:
    from zpm.nominal import Solution
    from zpm.scenario import Scenario

#: What :func:`guidance_setup` returns: the batch updates, and a per-sample problem.
Prepared = tuple[tuple[Any, ...], tuple[Any, ...] | None]


@dataclass(frozen=True)
class BatchSetup:
    """What a mode's campaign factory is built from.

    ``schedule`` the update times; ``reference`` the expected flight at them
    (``None`` for the thesis laws); ``times`` the command times.
    """

    mode: Mode
    scenario: Scenario
    nominal: Solution
    schedule: FloatArray
    reference: FloatArray | None
    times: FloatArray
    command_interval: float | None = None

    def times_from(self, t_c: float) -> FloatArray:
        """The command times from ``t_c`` on."""
        return self.times[self.times >= t_c - 1e-9]


def guidance_setup(
    scenario: Scenario,
    nominal: Solution,
    guidance: str,
    update_interval: float | None,
    command_interval: float,
    step_s: float = DEFAULT_BATCH_STEP_S,
) -> Prepared:
    """The updates of a campaign flown with ``guidance`` (its mode's batch factory)."""
    from zpm.correction.guidance import update_schedule
    from zpm.correction.laws import CorrectionError
    from zpm.correction.reference import expected_flight

    try:
        mode = modes.get(guidance)
    except modes.ModeError as err:
        raise CampaignError(str(err)) from None
    if not mode.corrects:
        return (), None
    if mode.needs_slack and getattr(nominal, "formulation", None) != "slack":
        raise CampaignError(
            f"formulation: guidance {guidance!r} corrects a formulation-S nominal; "
            "solve the nominal with formulation 'slack'"
        )
    try:
        validation.check_update_interval(update_interval, command_interval, scenario.duration)
    except validation.ValidationError as err:
        raise CampaignError(str(err)) from None
    try:
        schedule = update_schedule(scenario.t0, scenario.tf, update_interval)
    except CorrectionError as err:
        raise CampaignError(f"update_interval: {err}") from None
    step = command_interval
    times = scenario.t0 + step * np.arange(int(np.ceil((scenario.tf - scenario.t0) / step - 1e-9)))
    reference = None
    if mode.uses_reference:
        nominal_cmds = control.nominal_commands(nominal, scenario.inertia, scenario.kd, step)
        # a mode flown sample by sample flies the adaptive single run: its reference is that run's
        reference = expected_flight(
            scenario, nominal_cmds, schedule, None if mode.per_sample else step_s
        )
    setup = BatchSetup(mode, scenario, nominal, schedule, reference, times, float(step))
    return mode.batch_factory()(setup)


def linear_updates(setup: BatchSetup) -> Prepared:
    """A linear law's precomputed gains, one per update time, with the plan margin."""
    from zpm.correction.acceptance import PLAN_MARGIN
    from zpm.correction.corrector import Corrector
    from zpm.correction.laws import CorrectionError

    mode = setup.mode
    assert mode.law is not None
    corrector = Corrector(setup.nominal, setup.scenario, mode.law)
    margin = None if mode.thesis else PLAN_MARGIN[mode.law]
    updates: list[Any] = []
    for i, t_c in enumerate(setup.schedule):
        try:
            ref = None if setup.reference is None else setup.reference[i]
            cmap = corrector.gain(float(t_c), setup.times_from(t_c), ref).command_map
        except CorrectionError as err:
            raise CampaignError(f"guidance: {err}") from None
        updates.append(dataclasses.replace(cmap, plan_margin=margin))
    return tuple(updates), None


def bounded_updates(setup: BatchSetup) -> Prepared:
    """The bound-aware correction: one convex solve per sample and update, no clock."""
    from zpm.correction.bounded import BoundedCorrector, PlanSettings
    from zpm.correction.plan_updates import BoundedBatchUpdate

    bounded = BoundedCorrector(setup.nominal, setup.scenario, PlanSettings(time_limit_s=None))
    bounded.prepare(setup.schedule)  # stored with the context: every worker flies these grids
    assert setup.reference is not None
    return tuple(
        BoundedBatchUpdate(float(t_c), bounded, ref, setup.times_from(t_c))
        for t_c, ref in zip(setup.schedule, setup.reference, strict=True)
    ), None


def scp_updates(setup: BatchSetup) -> Prepared:
    """Per-sample re-planning, an iteration cap and no clock."""
    from zpm.correction.plan_updates import PlanMemory, ScpBatchUpdate
    from zpm.correction.scp import ScpPlanner, ScpSettings

    planner = ScpPlanner(setup.nominal, setup.scenario, ScpSettings(time_budget_s=None))
    if setup.schedule.size > 1:  # the cap's margin covers the flight to the next update
        planner.margin_horizon_s = float(np.diff(setup.schedule).max())
    planner.prepare(setup.schedule)  # stored with the context: every worker flies these
    memory = PlanMemory()
    assert setup.reference is not None
    return tuple(
        ScpBatchUpdate(float(t_c), planner, ref, setup.times_from(t_c), memory, first=i == 0)
        for i, (t_c, ref) in enumerate(zip(setup.schedule, setup.reference, strict=True))
    ), None


@dataclass(frozen=True)
class SampleLaw:
    """What each sample's single flight of a mode flown sample by sample is given, built
    once per campaign and shared (it keeps nothing of a flight; pickled to the workers).

    ``fallback``: re-optimisation's bound-aware correction (grids prepared), each sample
    gets its own :class:`~zpm.correction.reopt.Reoptimiser` about it.  ``replanner`` and
    ``scp``: the command re-plan (its design solved) and its sequential convex fallback.
    """

    fallback: Any = None
    replanner: Any = None
    scp: Any = None

    def flight_arguments(self, scenario: Scenario, nominal: Solution) -> dict[str, Any]:
        """The keyword arguments of :func:`zpm.correction.guidance.fly_guided` for one sample."""
        if self.replanner is not None:
            return {"replanner": self.replanner, "scp": self.scp}
        from zpm.correction import reopt

        law = reopt.Reoptimiser(
            scenario, nominal, self.fallback, max_iter=reopt.DEFAULT_MAX_ITER, time_budget_s=None
        )
        return {"reoptimiser": law}


def reopt_updates(setup: BatchSetup) -> Prepared:
    """Re-optimisation flies sample by sample: its fallback correction, grids built once."""
    from zpm.correction.bounded import BoundedCorrector, PlanSettings

    fallback = BoundedCorrector(setup.nominal, setup.scenario, PlanSettings(time_limit_s=None))
    fallback.prepare(setup.schedule)
    return (), (setup.scenario, setup.nominal, SampleLaw(fallback=fallback), setup.reference)


def command_updates(setup: BatchSetup) -> Prepared:
    """The command re-plan flies sample by sample: its design solved once (seconds), its
    sequential convex fallback without a clock.  A design that does not converge at this
    command interval is a campaign error: no sample could re-plan.
    """
    from zpm.correction.command_replan import CommandReplanError, CommandReplanner
    from zpm.correction.scp import ScpPlanner, ScpSettings

    interval = float(setup.times[1] - setup.times[0]) if setup.times.size > 1 else None
    replanner = CommandReplanner(
        setup.scenario, setup.nominal, setup.command_interval or interval or 0.0
    )
    try:
        replanner.prepare()
    except CommandReplanError as err:
        raise CampaignError(f"guidance: command re-plan unavailable: {err.reason}") from None
    planner = ScpPlanner(setup.nominal, setup.scenario, ScpSettings(time_budget_s=None))
    planner.prepare(setup.schedule)
    law = SampleLaw(replanner=replanner, scp=planner)
    return (), (setup.scenario, setup.nominal, law, setup.reference)


__all__ = [
    "BatchSetup",
    "SampleLaw",
    "bounded_updates",
    "command_updates",
    "guidance_setup",
    "linear_updates",
    "reopt_updates",
    "scp_updates",
]
