"""Re-planning by sequential convex programming about the latest plan (docs/method.md §10.5).

The bound-aware correction (:mod:`zpm.correction.bounded`) solves one convex
program linearised about the nominal.  On large errors its plan is far from
where that linearisation holds.  The planner here re-plans about where the
vehicle is: it linearises the model, with the estimated model error, about
its own latest iterate and solves the convex subproblem again until the plan
satisfies the nonlinear dynamics.

**The problem** (one fixed, finite-dimensional nonlinear program).  The
state is the deviation from the nominal in the nominal's chart,
``z = [ω − ω*, h − h*, θ]``, ``q = q* ⊗ δq(θ)`` with ``θ = 2·vec(q*⁻¹ ⊗ q)``
(:func:`zpm.correction.bounded.chart_quaternion`), the control ``v = u − u*``,
both scaled (docs/method.md §5.4).  Its dynamics ``ż = F(z, v, t; ΔĴ, τ̂)``
(:class:`zpm.correction.linearize.ChartModel`) are exact, with the plant
inertia ``J + ΔĴ`` and bias ``τ̂`` of the estimate.  On the Radau nodes of the
bound-aware correction (same grid, same weights ``W``):

    minimise   ½ Σ_k W_k (v_kᵀ R v_k + z_kᵀ Q z_k) + ½ z_Nᵀ P z_N + ρ σ
    subject to Σ_l D_jl z_{sp+l} = h_s F(z_g, v_g)        (Radau IIA, every stage g)
               z_0 = δx_c                                  (the measured error)
               ‖h*_k + δh_k‖ ≤ h_max + σ,  σ ≥ 0          (soft bound, k ≥ 1)
               ‖h*_k + δh_k‖ ≤ h_cap < h_sat               (hard cap, k ≥ 1)        (Q1)

The cost, the cone, the cap and the terminal weight are exact in ``z``; only
the dynamics are nonlinear.  ``δx_c`` is the bound-aware correction's
measured error (against the expected flight, so the PD loop's lag is not
re-planned).

**One iteration** about the iterate ``(z̄, v̄)`` linearises ``F`` there
(CasADi Jacobians, :class:`ChartModel`) and solves, with Clarabel,

    (Q1) with  Σ_l D_jl z_l − h_s (F̄_z z_g + F̄_v v_g) − ν_g = h_s (F̄ − F̄_z z̄_g − F̄_v v̄_g),
               + μ Σ_g ‖ν_g‖   in the cost  (virtual control: ν on the ω and θ rows),
               ‖(z_k − z̄_k)_{ω,θ}‖ ≤ r        at every node k ≥ 1 (trust region)     (Q2)

``ν`` keeps (Q2) feasible whatever the radius; the ``h`` rows are linear
(``ḣ = u``) and need neither.  The merit of an iterate is the cost of (Q1)
plus ``μ Σ_g ‖r_g‖``, ``r_g`` the nonlinear collocation residual of stage
``g``; (Q2)'s optimum is its prediction, so the ratio of the actual to the
predicted decrease accepts or rejects the step and grows or shrinks ``r``.
The residual, not an integration of the model, is the defect: it is what
the linear model predicts, so the ratio measures the linearisation alone,
and it vanishes at a solution of (Q1).

**Iteration 0** is the step from the reference — the previous update's plan
(warm start) or the nominal — with no trust region: it takes the plan to
the measured state (the reference starts elsewhere, so no radius smaller
than that jump is feasible without ν), and it is always taken.  About the
nominal it is exactly the bound-aware correction with the cap added (its
linearisation is the nominal's, its defect the estimate's).  Later
iterations keep the trust region.

**Stopping and what flies.**  The iterations stop when an accepted
iterate's defect (largest ``‖r_g‖``) is under :attr:`ScpPlanner.tolerance`,
at the iteration cap, at the wall-time budget (single flights; campaigns use
the cap only so that results do not depend on the machine's load; the budget
stops nothing before an accepted iterate passes the defect and chart checks
below, so the clock alone never leaves an update without a plan), or when
the radius collapses.  The accepted iterates are verified, best (latest)
first: Clarabel ``Solved`` and the linear equations met to 1e-6, a finite
plan inside the chart, a defect under :attr:`ScpPlanner.defect_limit` (the
plan is then its model's flight, to that accuracy), and its own peak ``|h|``
— at the nodes and at the command times in between — below ``h_sat``.  The
first that passes flies.  When none passes the plan is refused and the
previous commands stay: a plan whose own peak reaches ``h_sat`` is never
flown.

There is always a start: node 0 is the measurement and is not bounded, the
cones and the cap begin at node 1, and the plan's model has no torque limit,
so (Q2) is feasible for any measured ``|h|`` (also above ``h_max`` or
``h_cap``).
"""

from __future__ import annotations

import dataclasses
import math
import threading
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import clarabel
import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike

from zpm.correction.bounded import (
    N_U,
    N_X,
    RESIDUAL_TOLERANCE,
    BoundedCorrector,
    GridCache,
    PlanSettings,
)
from zpm.correction.corrector import (
    Correction,
    _given_error,
    _measured_state,
    _single_thread_blas,
    _start_error,
)
from zpm.correction.estimate import ModelError
from zpm.correction.laws import CorrectionError
from zpm.correction.scp_problem import (
    NONLINEAR,
    Iterate,
    ScpGrid,
    ScpPlan,
    ScpStep,
    build_grid,
    capped_b0,
    cones,
    evaluate_point,
    objective,
    resample,
    solver_settings,
    subproblem_data,
)
from zpm.correction.uncertainty import momentum_margin
from zpm.modes import DEFAULT_UPDATE_INTERVAL_S
from zpm.nominal.solution import Solution
from zpm.state import MOMENTUM
from zpm.types import FloatArray

if TYPE_CHECKING:
    from zpm.scenario import Scenario

#: Hard cap on planned |h| over h_sat: room for the flight to peak between nodes and lag the plan.
#: Measured: docs/experiments/2026-12-22-tuned-constants.md#default_cap_fraction.
DEFAULT_CAP_FRACTION = 0.95
#: Exact-penalty weight ``μ`` of the collocation residual (per stage, 2-norm, scaled
#: state units) in the merit and of the virtual control in the subproblem.  It must
#: exceed the collocation rows' multipliers for the penalty to be exact; with P = 1e4
#: they are O(1–10) on the built-in scenarios.
DEFAULT_DEFECT_WEIGHT = 1e3
#: Initial trust radius after iteration 0 (scaled ω and θ, per node) and its largest value.
DEFAULT_RADIUS = 0.1
MAX_RADIUS = 1.0
#: Below this radius the trust region has collapsed: no step is predicted to help.
MIN_RADIUS = 1e-7
#: Defect at which the iterations stop (largest stage residual, scaled state units):
#: about 1e-4 rad (0.006°) of attitude or 0.007 mdeg/s of rate over a segment, well
#: under what the PD loop tracks.
DEFAULT_TOLERANCE = 1e-4
#: Largest defect of a plan that is flown: beyond it the plan is not its model's flight.
DEFAULT_DEFECT_LIMIT = 1e-2
#: Largest planned attitude deviation from the nominal, |θ| (2 sin 30°: 60°): the chart
#: is exact to 180°, but a plan this far from the nominal is no recovery.
CHART_LIMIT = 1.0
#: Grading of the plan's segments toward the update time (:class:`zpm.correction.tpbvp.Mesh`):
#: segment lengths 1 : 3 : 5 : 7 over a whole maneuver.  A plan that absorbs a large error
#: starts with a fast transient, and Radau IIA collocates the dynamics at the stages only,
#: not at the update time: on equal 1500-s segments (12A.1, first stage 66 s after t_c) the
#: flown plan's attitude disagreed with its own rate by 7–20 mdeg/s at t_c in the seven
#: window samples scp lost that the oracle flies, and the PD loop's answer to that saturated
#: them (docs/experiments/2026-12-22-scp-at-the-limit.md).
DEFAULT_GRADING = 2.0
#: Convex subproblems per update (iteration 0 included) and the wall-time budget (s) of a
#: single flight's update; campaigns use the cap only.
DEFAULT_MAX_ITER = 8
DEFAULT_TIME_BUDGET_S = 0.08
#: A predicted merit decrease below this fraction of the merit is the convex solver's
#: round-off (its tolerances are 1e-8): nothing is left to gain.
PREDICTED_FLOOR = 1e-9
#: Trust-region ratio thresholds: reject below ETA_REJECT, shrink below ETA_SHRINK, grow
#: above ETA_GROW when the step reached the radius.
ETA_REJECT = 0.1
ETA_SHRINK = 0.25
ETA_GROW = 0.75
#: Trust radius of iteration 0: beyond any plan that flies, not so large it loosens tolerances.
#: Measured: docs/experiments/2026-12-22-tuned-constants.md#_no_trust.
_NO_TRUST = 10.0


@dataclass(frozen=True)
class ScpSettings:
    """The sequential convex planner's settings, each with its default.

    plan : the bound-aware plan's cost, grid and cone
        (:class:`~zpm.correction.bounded.PlanSettings`; graded by :data:`DEFAULT_GRADING`
        toward the update time, 1: the bound-aware correction's equal segments)
    h_cap : hard cap on the planned |h| at every node k ≥ 1 (momentum unit; default
        :data:`DEFAULT_CAP_FRACTION` · h_sat); must lie in (h_bound, h_sat)
    defect_weight : μ, exact-penalty weight of the collocation residual
    radius : trust radius of iteration 1 (scaled ω, θ per node)
    max_iter : convex subproblems per update (≥ 1)
    time_budget_s : wall-time budget of an update (s), ``None`` for none (campaigns)
    tolerance : defect at which the iterations stop
    step_tolerance : with it, also stop only when the last step is this small
    defect_limit : largest defect of a plan that flies
    """

    plan: PlanSettings = field(default_factory=lambda: PlanSettings(grading=DEFAULT_GRADING))
    h_cap: float | None = None
    defect_weight: float = DEFAULT_DEFECT_WEIGHT
    radius: float = DEFAULT_RADIUS
    max_iter: int = DEFAULT_MAX_ITER
    time_budget_s: float | None = DEFAULT_TIME_BUDGET_S
    tolerance: float = DEFAULT_TOLERANCE
    step_tolerance: float | None = None
    defect_limit: float = DEFAULT_DEFECT_LIMIT


class ScpPlanner(GridCache[ScpGrid]):
    """Sequential convex re-planning about the latest plan (see the module docstring).

    ``settings`` (:class:`ScpSettings`, default its defaults; callers set one or two:
    zpm.campaign.setup, zpm.correction.timing); a bad one raises :class:`CorrectionError`.
    """

    #: How long along the plan the cap's margin grows (s; docs/method.md §12.5): the time
    #: to the next update, which re-plans with a narrower posterior.  A campaign sets its
    #: update interval (zpm.campaign.setup) before the grids are built.
    margin_horizon_s: float = DEFAULT_UPDATE_INTERVAL_S

    def __init__(
        self, nominal: Solution, scenario: Scenario, settings: ScpSettings | None = None
    ) -> None:
        st = ScpSettings() if settings is None else settings
        self.bounded = BoundedCorrector(nominal, scenario, st.plan)
        self.nominal = nominal
        self.scenario = scenario
        self.h_sat = float(scenario.h_sat)
        cap = DEFAULT_CAP_FRACTION * self.h_sat if st.h_cap is None else float(st.h_cap)
        if not (math.isfinite(cap) and self.bounded.h_bound < cap < self.h_sat):
            raise CorrectionError(
                f"h_cap must lie between the plan's bound {self.bounded.h_bound:g} and "
                f"h_sat {self.h_sat:g}, got {st.h_cap}"
            )
        self.h_cap = cap
        for name, value in (
            ("defect_weight", st.defect_weight),
            ("radius", st.radius),
            ("tolerance", st.tolerance),
            ("defect_limit", st.defect_limit),
        ):
            if not (math.isfinite(value) and value > 0.0):
                raise CorrectionError(f"{name} must be a positive number, got {value}")
        step, budget = st.step_tolerance, st.time_budget_s
        if step is not None and not (math.isfinite(step) and step > 0.0):
            raise CorrectionError(f"step_tolerance must be a positive number, got {step}")
        if isinstance(st.max_iter, bool) or not isinstance(st.max_iter, int) or st.max_iter < 1:
            raise CorrectionError(f"max_iter must be a positive integer, got {st.max_iter!r}")
        if budget is not None and not (math.isfinite(budget) and budget > 0.0):
            raise CorrectionError(
                f"time_budget_s must be a positive number of seconds or None, got {budget}"
            )
        self.defect_weight = float(st.defect_weight)
        self.radius = float(st.radius)
        self.max_iter = int(st.max_iter)
        self.time_budget_s = None if budget is None else float(budget)
        self.tolerance = float(st.tolerance)
        self.step_tolerance = None if step is None else float(step)
        self.defect_limit = float(st.defect_limit)
        self.scales = self.bounded.scales
        self._init_grids()
        self._solvers = threading.local()

    def __getstate__(self) -> dict[str, Any]:
        state = super().__getstate__()  # the grids travel with it (GridCache)
        state["_solvers"] = None
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        super().__setstate__(state)
        self._solvers = threading.local()

    def prepare(self, times: ArrayLike) -> None:
        """Build the subproblems of the update times ``times`` now (flight-software set-up).

        With a latency budget (the real-time planner) also the convex solver of each, on
        this thread: its symbolic factorisation is then not part of an update's time.
        """
        for t_c in np.atleast_1d(np.asarray(times, dtype=float)):
            grid = self._grid(float(t_c))
            if self.time_budget_s is not None:
                self._kept_solver(grid)

    def _kept_solver(self, grid: ScpGrid) -> Any:
        """The real-time planner's convex solver of ``grid`` on this thread.

        Built once per update time and thread with the data of a zero error about the
        nominal, then given each subproblem's data (the pattern never changes): a solver
        keeps the equilibration of the data it was built with, so these are always the
        same data and a plan does not depend on what the planner solved before.  (It
        differs from a fresh solver's by the equilibration only: at most 6e-7 scaled
        units in 18 updates of 12A.1.)  Campaigns (no latency budget) build a fresh solver
        per update, as they always have.
        """
        kept: dict[float, Any] | None = getattr(self._solvers, "by_time", None)
        if kept is None:
            kept = self._solvers.by_time = {}
        key = float(grid.base.times[0])
        solver = kept.get(key)
        if solver is None:
            z = np.zeros((grid.k, N_X))
            point = self._point(grid, z, np.zeros((grid.k - 1, N_U)), (None, None), -1)
            data, b = subproblem_data(grid, point, z[0], _NO_TRUST)
            if len(kept) > 64:
                kept.clear()
            solver = kept[key] = _new_solver(grid, data, b)
        return solver

    # -- the subproblem of one update time ------------------------------------------------------
    def _build(self, t_c: float) -> ScpGrid:
        return build_grid(self.bounded, t_c, self.h_cap, self.defect_weight, self.margin_horizon_s)

    # -- pieces of an iteration -----------------------------------------------------------------
    def _point(
        self, grid: ScpGrid, z: FloatArray, v: FloatArray, error: tuple[Any, Any], it: int
    ) -> Iterate:
        """The iterate ``(z, v)`` with its model evaluation, residual and merit."""
        return evaluate_point(grid, self.bounded, self.defect_weight, z, v, error, it)

    # -- the real-time call ---------------------------------------------------------------------
    def plan(
        self,
        t_c: float,
        x_meas: ArrayLike,
        reference: ArrayLike | None = None,
        error: ModelError | None = None,
        warm: ScpPlan | None = None,
    ) -> ScpPlan:
        """Re-plan from the measured ``[ω, h, q]`` at ``t_c`` (physical units).

        ``reference`` the expected flight's state at ``t_c`` (default the nominal's),
        ``error`` the estimated model error, ``warm`` the plan in flight (its
        remaining part is the first reference; the nominal without one).
        """
        started = time.perf_counter()
        x = _measured_state(x_meas)
        x_ref = self._grid(float(t_c)).x_start
        dx0 = _start_error(x_ref, x, reference, self.bounded.h_max, self.bounded._units)
        with _single_thread_blas():
            return self._plan(float(t_c), dx0, error, warm, started)

    def plan_error(
        self,
        t_c: float,
        dx0: ArrayLike,
        error: ModelError | None = None,
        warm: ScpPlan | None = None,
    ) -> ScpPlan:
        """:meth:`plan` for a given scaled reduced error ``δx_c`` (9 numbers)."""
        started = time.perf_counter()
        d = _given_error(dx0)
        with _single_thread_blas():
            return self._plan(float(t_c), d, error, warm, started)

    def scaled_error(self, error: ModelError | None) -> tuple[Any, Any]:
        """``(ΔĴ, τ̂)`` of a trusted estimate in scaled units, else ``(None, None)``."""
        if error is None or not bool(error.trusted[0]):
            return None, None
        sc = self.scales
        return error.delta_inertia[0] / sc.inertia, error.bias_torque[0] / sc.torque

    def _plan(
        self,
        t_c: float,
        dx0: FloatArray,
        error: ModelError | None,
        warm: ScpPlan | None,
        started: float,
    ) -> ScpPlan:
        grid = self._grid(t_c)
        k = grid.k
        err = self.scaled_error(error)
        # the cap less the momentum error the estimate's uncertainty implies (§12.5)
        margin = np.zeros(0)
        if grid.sensitivity is not None:
            margin = momentum_margin(error, grid.sensitivity)
        b0 = capped_b0(grid, self.bounded, self.h_cap, margin)
        if warm is not None and warm.z is not None and warm.t_c <= t_c:
            z_ref, v_ref = resample(warm.z, warm.v, warm.bounds, warm.order, grid.base.times)
        else:
            z_ref, v_ref = np.zeros((k, N_X)), np.zeros((k - 1, N_U))
        z_ref[0] = dx0
        current = self._point(grid, z_ref, v_ref, err, -1)
        solver: Any = None
        steps: list[ScpStep] = []
        accepted: list[Iterate] = []
        radius = self.radius
        stop = "iteration cap"
        times: list[float] = []
        # the budget stops the iterations only once an iterate may fly (defect, chart): an
        # update does not end without a plan because the clock ran out first
        flyable = False
        for j in range(self.max_iter):
            t_it = time.perf_counter()
            if self.time_budget_s is not None and j > 0 and flyable:
                spent = t_it - started
                if spent + float(np.median(times)) > self.time_budget_s:
                    stop = "latency budget"
                    break
            r_j = _NO_TRUST if j == 0 else radius
            data, b = subproblem_data(grid, current, dx0, r_j, b0)
            if solver is None and self.time_budget_s is None:
                solver = _new_solver(grid, data, b)
            else:
                solver = solver or self._kept_solver(grid)
                solver.update(A=data, b=b)
            sol = solver.solve()
            status = str(sol.status)
            xs = np.asarray(sol.x, dtype=float)
            good = "Solved" in status and "Almost" not in status and bool(np.all(np.isfinite(xs)))
            lin_res = np.inf
            if good:
                a_mat = sp.csc_matrix((data, grid.indices, grid.indptr), (grid.n_rows, grid.n_vars))
                eq = (a_mat @ xs)[: grid.n_eq] - b[: grid.n_eq]
                floor = max(float(np.linalg.norm(b[: grid.n_eq])), 1e-3)
                lin_res = float(np.linalg.norm(eq)) / floor
                good = lin_res <= RESIDUAL_TOLERANCE
            if not good:
                steps.append(
                    ScpStep(j, r_j if j else math.inf, current.merit, math.nan, math.nan,
                            math.nan, False, math.nan, math.nan, status, int(sol.iterations))
                )  # fmt: skip
                if j == 0:  # nothing to fly: the step to the measured state failed
                    stop = f"convex solver status {status}"
                    if math.isfinite(lin_res):
                        stop += f", collocation residual {lin_res:.1e}"
                    break
                radius *= 0.5  # a smaller step may solve; the iterate stays
                continue
            z = xs[: k * N_X].reshape(k, N_X)
            v = xs[k * N_X : grid.i_sigma].reshape(k - 1, N_U)
            predicted_merit = objective(grid, xs)
            trial = self._point(grid, z, v, err, j)
            trial.linear_residual = lin_res
            predicted = current.merit - predicted_merit
            actual = current.merit - trial.merit
            dz = z[1:, NONLINEAR] - current.z[1:, NONLINEAR]
            node_steps = np.sqrt(np.einsum("ki,ki->k", dz, dz))
            step = float(node_steps.max())
            if j == 0:
                ratio, take = math.nan, True
            elif predicted <= PREDICTED_FLOOR * max(1.0, abs(current.merit)):
                ratio, take = math.nan, False  # nothing left to gain: converged or stuck
            else:
                ratio = actual / predicted
                take = ratio >= ETA_REJECT
            steps.append(
                ScpStep(j, r_j if j else math.inf, current.merit, predicted, actual, ratio, take,
                        trial.defect, step, status, int(sol.iterations))
            )  # fmt: skip
            times.append(time.perf_counter() - t_it)
            if j > 0:
                if not math.isfinite(ratio):
                    stop = (
                        "converged" if current.defect <= self.tolerance else "no predicted decrease"
                    )
                    break
                if ratio < ETA_REJECT:
                    radius = 0.5 * min(radius, step)
                elif ratio < ETA_SHRINK:
                    radius = 0.5 * radius
                elif ratio > ETA_GROW and step >= 0.9 * radius:
                    radius = min(2.0 * radius, MAX_RADIUS)
            if take:
                current = trial
                accepted.append(trial)
                flyable = flyable or self._refusal(grid, trial) is None
                if trial.defect <= self.tolerance and (
                    self.step_tolerance is None or (j > 0 and step <= self.step_tolerance)
                ):
                    stop = "converged"
                    break
            if radius < MIN_RADIUS:
                stop = "trust region collapsed"
                break
        plan = self._choose(grid, t_c, accepted, steps, stop, started)
        if margin.size and float(margin.max()) > 0.0:
            top = float(margin.max())
            plan = dataclasses.replace(
                plan, margin=top, message=f"{plan.message}; cap lowered by up to {top:.4g}"
            )
        return plan

    def _choose(
        self,
        grid: ScpGrid,
        t_c: float,
        accepted: list[Iterate],
        steps: list[ScpStep],
        stop: str,
        started: float,
    ) -> ScpPlan:
        """Verify the accepted iterates, best first, and fly the first that passes."""
        sc = self.scales
        reasons: list[str] = []
        latest = accepted[-1].iteration if accepted else None
        converged = stop == "converged"
        for it in reversed(accepted):
            why = self._refusal(grid, it)
            corr, node_momentum = self.bounded._assemble(
                grid.base, t_c, it.z, it.v, it.linear_residual, started, law="scp",
                exact_chart=True,
            ) if why is None else (None, None)  # fmt: skip
            peak = math.nan
            if corr is not None and node_momentum is not None:
                h = np.einsum("mk,kj->mj", grid.check, corr.states[:, MOMENTUM])
                peak = max(
                    float(node_momentum[1:].max()),
                    float(np.sqrt(np.einsum("mj,mj->m", h, h)).max()),
                )
                if not peak < self.h_sat:
                    why = f"its own peak |h| {peak:.6g} reaches h_sat {self.h_sat:g}"
            if why is not None:
                reasons.append(f"iterate {it.iteration}: {why}")
                continue
            assert corr is not None
            elapsed = time.perf_counter() - started
            corr = _with_time(corr, elapsed)
            message = (
                "ok" if not reasons else "ok, an earlier iterate flies (" + "; ".join(reasons) + ")"
            )
            if it.sigma > 1e-7 * self.bounded.h_bound / sc.momentum:
                message += f"; plan above h_max (soft bound): planned peak {peak:.6g}"
            return ScpPlan(
                correction=corr,
                node_momentum=node_momentum,
                planned_peak=peak,
                excess=it.sigma * sc.momentum,
                defect=it.defect,
                verified=True,
                converged=converged and it is accepted[-1],
                flown_iteration=it.iteration,
                latest_iteration=latest,
                stop=stop,
                message=message,
                steps=tuple(steps),
                compute_time_s=elapsed,
                t_c=t_c,
                times=grid.base.times.copy(),
                z=it.z.copy(),
                v=it.v.copy(),
                bounds=grid.base.mesh.bounds * sc.time,
                order=grid.order,
            )
        if not accepted:
            reasons.append(stop)
        return ScpPlan(
            correction=None,
            node_momentum=None,
            planned_peak=None,
            excess=0.0,
            defect=math.nan if not accepted else accepted[-1].defect,
            verified=False,
            converged=False,
            flown_iteration=None,
            latest_iteration=latest,
            stop=stop,
            message="plan refused: " + "; ".join(reasons) + "; previous commands kept",
            steps=tuple(steps),
            compute_time_s=time.perf_counter() - started,
            t_c=t_c,
        )

    def _refusal(self, grid: ScpGrid, it: Iterate) -> str | None:
        """Why iterate ``it`` may not fly (before its peak is checked), or ``None``."""
        if not (np.all(np.isfinite(it.z)) and np.all(np.isfinite(it.v))):
            return "not finite"
        theta = float(np.sqrt(np.einsum("ki,ki->k", it.z[:, 6:9], it.z[:, 6:9])).max())
        if theta > CHART_LIMIT:
            return f"attitude {theta:.3g} from the nominal (beyond {CHART_LIMIT:g})"
        if not it.defect <= self.defect_limit:
            return f"defect {it.defect:.2e} above {self.defect_limit:.0e}"
        return None


def _new_solver(grid: ScpGrid, data: FloatArray, b: FloatArray) -> Any:
    """A Clarabel solver of ``grid``'s subproblem (Q2) with these matrix values and ``b``."""
    a_mat = sp.csc_matrix((data, grid.indices, grid.indptr), (grid.n_rows, grid.n_vars))
    return clarabel.DefaultSolver(grid.p_mat, grid.q_vec, a_mat, b, cones(grid), solver_settings())


def _with_time(corr: Correction, elapsed: float) -> Correction:
    from dataclasses import replace

    return replace(corr, compute_time_s=elapsed)
