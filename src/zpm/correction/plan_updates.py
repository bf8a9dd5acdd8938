"""Campaign updates of the planning modes: a bound-aware or SCP plan per sample (method.md §10).

Each is a batch update of :func:`zpm.plant.batch.simulate_batch`, with the model-error
estimate of each sample's flight so far: it plans every sample from its state and flies
the plan as attitude and rate commands at the command times (:func:`_commands`, the
docs/method.md §3 rule).  A sample whose plan fails or is refused keeps its commands.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from zpm.correction.bounded import BoundedCorrector
from zpm.correction.corrector import Correction
from zpm.correction.estimate import Accumulator, ModelError
from zpm.correction.laws import CorrectionError
from zpm.correction.scp import ScpPlanner
from zpm.correction.scp_problem import ScpPlan
from zpm.plant.batch import BatchCommands, EstimatorFactory
from zpm.state import OMEGA, QUATERNION
from zpm.types import FloatArray


def _commands(corr: Correction, interp: FloatArray, kd_j_inv: Any) -> tuple[FloatArray, FloatArray]:
    """A plan's commands at the command times: quaternions (M, 4), rates (M, 3).

    The docs/method.md §3 rule of :func:`zpm.control.feedforward_commands`,
    ``ω_c = ω − (K_d J)⁻¹ u``, in einsum loops (each sample's bits whatever the batch).
    """
    x = np.einsum("mk,kj->mj", interp, corr.states)
    u = np.einsum("mk,kj->mj", interp, corr.controls[:, 0:3])
    qi = (
        x[:, QUATERNION]
        / np.sqrt(np.einsum("mj,mj->m", x[:, QUATERNION], x[:, QUATERNION]))[:, None]
    )
    return np.where(qi[:, :1] < 0.0, -qi, qi), x[:, OMEGA] - np.einsum("ij,mj->mi", kd_j_inv, u)


def _batch(
    states: FloatArray,
    estimate: ModelError | None,
    interp: FloatArray,
    scenario: Any,
    plan_one: Callable[[int, ModelError | None], tuple[Correction, float | None] | None],
) -> BatchCommands:
    """Plan every sample (``plan_one(i, its estimate)``: its plan and planned peak, or None)
    and fly the plans: a sample whose plan fails (:class:`CorrectionError`) or is refused
    keeps its commands.
    """
    n, m = states.shape[0], interp.shape[0]
    q = np.zeros((n, m, 4))
    w = np.zeros((n, m, 3))
    accepted = np.zeros(n, dtype=bool)
    planned = np.full(n, np.nan)
    kd_j_inv = np.linalg.inv(float(scenario.kd) * np.asarray(scenario.inertia))
    for i in range(n):
        err = None if estimate is None else estimate.sample(i)
        try:
            got = plan_one(i, err)
        except CorrectionError:
            continue
        if got is None:
            continue
        q[i], w[i] = _commands(got[0], interp, kd_j_inv)
        accepted[i] = True
        planned[i] = got[1]
    return BatchCommands(q, w, accepted, planned)


@dataclass
class BoundedBatchUpdate:
    """A campaign's bound-aware update at ``time_s``: one convex solve per sample.

    Implements the batch-update protocol of :func:`zpm.plant.batch.simulate_batch`
    (with the model-error estimate of each sample's flight so far).  A sample
    whose solve fails keeps its commands; the failure is counted.
    """

    time_s: float
    corrector: BoundedCorrector
    reference: FloatArray  # expected [ω, h, q] at time_s
    command_times: FloatArray
    #: the plant estimates the model error for this update (docs/method.md §7.5)
    estimator: ClassVar[EstimatorFactory] = Accumulator
    #: interpolation from the plan's LGL nodes to the command times, built once here and
    #: shipped with the update (a rebuilt one may differ in the last bits, see __getstate__)
    command_interp: FloatArray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        mesh = self.corrector._grid(self.time_s).mesh
        phys = mesh.spanning(self.time_s, float(self.corrector.nominal.tf))
        self.command_interp = phys.interpolation_matrix(self.command_times)

    def commands(self, states: FloatArray, estimate: ModelError | None = None) -> Any:
        """Each sample's commands from its state ``states`` (S, 10) and model-error estimate."""
        c = self.corrector

        def plan_one(i: int, err: ModelError | None) -> tuple[Correction, float]:
            plan = c.correct(self.time_s, states[i], reference=self.reference, error=err)
            return plan.correction, plan.planned_peak

        return _batch(states, estimate, self.command_interp, c.scenario, plan_one)


class PlanMemory:
    """Each sample's plan in flight during one batched flight, per thread.

    A campaign's batch updates are shared by every chunk a process flies; a chunk's
    flight calls them in time order from the same thread, the first update starting
    afresh, so a thread-local table keyed by the sample's place in the batch holds
    exactly that flight's plans.
    """

    def __init__(self) -> None:
        self._local = threading.local()

    def __getstate__(self) -> dict[str, Any]:
        return {}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self._local = threading.local()

    def reset(self, samples: int) -> None:
        """Forget every plan: a new batch of ``samples`` flights starts."""
        self._local.plans = [None] * samples

    def plans(self, samples: int) -> list[ScpPlan | None]:
        """This thread's plan in flight per sample (reset if the batch size changed)."""
        plans: list[ScpPlan | None] | None = getattr(self._local, "plans", None)
        if plans is None or len(plans) != samples:
            self.reset(samples)
            plans = self._local.plans
        assert plans is not None
        return plans


@dataclass
class ScpBatchUpdate:
    """A campaign's re-planning update at ``time_s``: one SCP per sample.

    Implements the batch-update protocol of :func:`zpm.plant.batch.simulate_batch`
    (with each sample's model-error estimate).  ``first`` marks the flight's
    first update, which forgets the plans of the previous batch.  A sample whose
    plan is refused keeps its commands and is counted.
    """

    time_s: float
    planner: ScpPlanner
    reference: FloatArray  # expected [ω, h, q] at time_s
    command_times: FloatArray
    memory: PlanMemory
    first: bool = False
    #: the plant estimates the model error for this update (docs/method.md §7.5)
    estimator: ClassVar[EstimatorFactory] = Accumulator
    command_interp: FloatArray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        grid = self.planner._grid(self.time_s)
        phys = grid.base.mesh.spanning(self.time_s, float(self.planner.nominal.tf))
        self.command_interp = phys.interpolation_matrix(self.command_times)

    def commands(self, states: FloatArray, estimate: ModelError | None = None) -> Any:
        """Each sample's re-planned commands from ``states`` (S, 10), warm from its last plan."""
        pl = self.planner
        if self.first:
            self.memory.reset(states.shape[0])
        plans = self.memory.plans(states.shape[0])

        def plan_one(i: int, err: ModelError | None) -> tuple[Correction, float | None] | None:
            plan = pl.plan(
                self.time_s, states[i], reference=self.reference, error=err, warm=plans[i]
            )
            if plan.correction is None:
                return None
            plans[i] = plan
            return plan.correction, plan.planned_peak

        return _batch(states, estimate, self.command_interp, pl.scenario, plan_one)
