"""Re-optimisation with bounded latency and a correction to fall back on (docs/method.md §7.4).

A guidance update in mode ``reopt`` solves formulation S again on
``[t_c, t_f]`` from the measured state.  For this to fly in real time it
must always return something within a known time, so each update:

1. computes the bound-aware correction (:mod:`zpm.correction.bounded`,
   a few ms) about the plan being flown — the nominal until a
   re-optimisation has converged, the latest converged re-optimisation
   after that: the plan on hand, and the fallback.  (A correction about the
   original nominal is no fallback once re-optimised plans have taken the
   flight away from it: measured on 13A.1, a rate error of 6 mdeg/s, the
   nominal's correction at 3000 s planned a peak of 18,806 ft·lbf·s after
   two re-optimised segments, and the flight saturated.)  The error is
   measured against the expected flight of the nominal's commands while
   the nominal flies (:mod:`zpm.correction.reference`), against the
   re-optimised plan itself afterwards;
2. re-optimises, warm-started from the best plan on hand — the primal
   guess is the correction's trajectory (it starts at the measured state),
   the multipliers are those of the latest optimal plan (the previous
   re-optimisation when it converged, else the nominal);
3. caps IPOPT at :attr:`Reoptimiser.max_iter` iterations and the update at
   :attr:`Reoptimiser.time_budget_s` seconds of wall time (IPOPT's clock gets
   that less :data:`IPOPT_RESERVE_S`);
4. flies the re-optimised plan when IPOPT converged and the plan passed
   :mod:`zpm.nominal.verify`, else the correction's plan, and reports the
   fallback with the reason (IPOPT's status, the violated condition, or a
   measured ``|h| ≥ h_max``, from which formulation S has no start).

Only when the correction fails too are the previous commands kept.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from zpm.correction.bounded import BoundedCorrector, BoundedPlan
from zpm.correction.estimate import ModelError
from zpm.correction.laws import CorrectionError
from zpm.nominal import ConvergenceError, Solution, solve
from zpm.nominal.problem import prepare_solver
from zpm.state import MOMENTUM, OMEGA, QUATERNION

if TYPE_CHECKING:
    from zpm.scenario import Scenario

from zpm.types import FloatArray

#: IPOPT iteration cap of a real-time re-optimisation: no solve that converges needs more.
#: Measured: docs/experiments/2026-12-22-tuned-constants.md#default_max_iter.
DEFAULT_MAX_ITER = 12
#: Wall-time budget of a whole real-time update (s): the correction, the capped
#: re-optimisation and its checks.  Campaigns leave it out (``None``) so that a
#: flight does not depend on the machine's load, and rely on the iteration cap.
DEFAULT_TIME_BUDGET_S = 0.3
#: The status of an update not re-optimised because formulation S has no start
NO_START = "no start: |h| >= h_max"
#: Part of the update budget (s) IPOPT's clock does not get: the correction and its last iteration.
#: Measured: docs/experiments/2026-12-22-tuned-constants.md#ipopt_reserve_s.
IPOPT_RESERVE_S = 0.1


@dataclass(frozen=True)
class ReoptOutcome:
    """One re-optimisation update: the plan to fly and how it was obtained.

    ``plan`` is the re-optimised :class:`Solution` (``fallback`` false) or
    the correction's plan (``fallback`` true); ``None`` when both failed.
    ``reason`` says why the re-optimisation was not flown (empty when it was),
    ``cause`` the same in a word: IPOPT's status, ``"refused by the checks"``
    or ``"no start: |h| >= h_max"``.
    ``reopt_time_s`` and ``correction_time_s`` are the two wall times;
    their sum is the update's latency.
    """

    plan: Solution | BoundedPlan | None
    fallback: bool
    reason: str
    reopt_time_s: float
    correction_time_s: float
    correction_message: str = ""
    cause: str = ""

    @property
    def compute_time_s(self) -> float:
        """The update's latency, s: the re-optimisation's and the correction's wall times."""
        return self.reopt_time_s + self.correction_time_s

    @property
    def planned_peak(self) -> float | None:
        """Peak ``|h|`` the plan to fly expects (momentum unit); ``None`` without a plan."""
        if isinstance(self.plan, Solution):
            return float(self.plan.peak_momentum)
        if isinstance(self.plan, BoundedPlan):
            return float(self.plan.planned_peak)
        return None


@dataclass
class Reoptimiser:
    """Real-time re-optimisation of formulation S with the bound-aware correction as fallback.

    ``max_iter`` caps each IPOPT solve, ``time_budget_s`` the whole update
    (``None``: no cap, the benchmark's unlimited re-optimisation).  ``latest`` is the
    latest optimal plan (initially the nominal), whose multipliers seed
    the next solve.
    """

    scenario: Scenario
    nominal: Solution
    correction: BoundedCorrector
    max_iter: int | None = DEFAULT_MAX_ITER
    time_budget_s: float | None = DEFAULT_TIME_BUDGET_S
    latest: Solution | None = None
    _latest_correction: BoundedCorrector | None = dataclasses.field(default=None, repr=False)

    def __post_init__(self) -> None:
        if self.nominal.formulation != "slack":
            raise CorrectionError("re-optimisation needs a formulation-S nominal ('slack')")
        if self.max_iter is not None and not (isinstance(self.max_iter, int) and self.max_iter > 0):
            raise CorrectionError(f"max_iter must be a positive integer, got {self.max_iter!r}")
        if self.time_budget_s is not None and not (
            np.isfinite(self.time_budget_s) and self.time_budget_s > IPOPT_RESERVE_S
        ):
            raise CorrectionError(
                f"time_budget_s must be a number of seconds above the {IPOPT_RESERVE_S:g}-s "
                f"reserve for the correction, got {self.time_budget_s}"
            )
        if self.latest is None:
            self.latest = self.nominal

    @classmethod
    def for_scenario(cls, scenario: Scenario, nominal: Solution, **kwargs: Any) -> Reoptimiser:
        """A re-optimiser of ``nominal`` with the default bound-aware correction as fallback;
        ``kwargs`` set the other fields.
        """
        return cls(scenario, nominal, BoundedCorrector(nominal, scenario), **kwargs)

    def update(
        self,
        t_c: float,
        x: FloatArray,
        reference: FloatArray | None = None,
        estimate: ModelError | None = None,
    ) -> ReoptOutcome:
        """Plan from the measured ``[ω, h, q]`` at ``t_c``; see the module docstring."""
        started = time.perf_counter()
        corr: BoundedPlan | None = None
        corr_msg = ""
        try:
            law = self.fallback_correction()
            ref = reference if law is self.correction else None
            corr = law.correct(t_c, x, reference=ref, error=estimate)
        except CorrectionError as err:
            corr_msg = _first_line(err)
        corr_time = time.perf_counter() - started
        started = time.perf_counter()
        try:
            sol = self.solve(t_c, x, corr)
        except (ConvergenceError, ValueError) as err:
            return ReoptOutcome(
                corr, True, _first_line(err), time.perf_counter() - started, corr_time,
                corr_msg, _cause(err),
            )  # fmt: skip
        self.latest = sol
        return ReoptOutcome(sol, False, "", time.perf_counter() - started, corr_time, corr_msg)

    def fallback_correction(self) -> BoundedCorrector:
        """The bound-aware correction about the plan being flown (built once per plan)."""
        if self.latest is self.nominal:
            return self.correction
        law = self._latest_correction
        if law is None or law.nominal is not self.latest:
            assert self.latest is not None
            law = BoundedCorrector(self.latest, self.scenario, self.correction.settings)
            self._latest_correction = law
        return law

    def solve(self, t_c: float, x: FloatArray, guess: BoundedPlan | None = None) -> Solution:
        """The capped re-optimisation alone (raises :class:`ConvergenceError` or ``ValueError``)."""
        from zpm.scenario import BoundaryState

        h = float(np.linalg.norm(x[MOMENTUM]))
        h_max = float(self.scenario.h_max)
        if not h < h_max:
            raise ConvergenceError(
                NO_START,
                0,
                message=(
                    f"not re-optimised: measured |h| = {h:.6g} is not below h_max = {h_max:g}, "
                    "where formulation S has no start"
                ),
            )
        q = np.asarray(x[QUATERNION], dtype=float)
        warm = self.latest if self.latest is not None else self.nominal
        q_warm = np.asarray(warm.state_at(float(t_c)), dtype=float).reshape(-1)[QUATERNION]
        if float(q @ q_warm) < 0.0:
            # q and -q are one attitude, but the re-planned start fixes all four components:
            # a measured q of the other sign than the warm start's leaves IPOPT a half-turn
            # of the quaternion to travel, and it fails (13A.1 window samples 5, 11 and 47
            # fell back on the correction at every update; docs/method.md §11 does the same)
            q = -q
        start = BoundaryState(omega=x[OMEGA], momentum=x[MOMENTUM], quaternion=q)
        tail = dataclasses.replace(self.scenario, t0=float(t_c), initial=start)
        return solve(
            tail,
            "slack",
            warm_start=self.latest,
            guess=None if guess is None else guess.correction,
            max_iter=self.max_iter,
            time_budget_s=self.ipopt_budget_s,
        )

    @property
    def ipopt_budget_s(self) -> float | None:
        """IPOPT's own wall-time budget: the update's less :data:`IPOPT_RESERVE_S`."""
        return None if self.time_budget_s is None else self.time_budget_s - IPOPT_RESERVE_S

    def prepare(self) -> None:
        """Build the capped IPOPT instance now (flight-software set-up, up to ~1 s)."""
        prepare_solver(self.scenario, "slack", self.max_iter, self.ipopt_budget_s)


def _cause(err: BaseException) -> str:
    if isinstance(err, ConvergenceError):
        return "refused by the checks" if err.condition else err.status
    return type(err).__name__


def _first_line(err: BaseException) -> str:
    text = str(err)
    return text.splitlines()[0] if text else type(err).__name__
