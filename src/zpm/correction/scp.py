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
the cap only so that results do not depend on the machine's load), or when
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

import math
import threading
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, ClassVar

import clarabel
import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike, NDArray

from zpm.control import command_times
from zpm.correction import tpbvp
from zpm.correction.bounded import (
    DEFAULT_EXCESS_WEIGHT,
    DEFAULT_ORDER,
    DEFAULT_SEGMENTS,
    DEFAULT_TERMINAL_WEIGHT,
    N_U,
    N_X,
    RESIDUAL_TOLERANCE,
    BoundedCorrector,
    IntArray,
    _Grid,
    collocation_pattern,
)
from zpm.correction.corrector import (
    Correction,
    _measured_state,
    _single_thread_blas,
    _state_error,
    reference_state,
)
from zpm.correction.estimate import Accumulator, ModelError
from zpm.correction.laws import CorrectionError
from zpm.correction.linearize import ChartModel, chart_sparsity
from zpm.lgl import interpolation_matrix, radau
from zpm.nominal.solution import Solution
from zpm.state import MOMENTUM, OMEGA, QUATERNION
from zpm.types import FloatArray

if TYPE_CHECKING:
    from zpm.plant.batch import EstimatorFactory
    from zpm.scenario import Scenario

#: Hard cap on the planned |h| as a fraction of h_sat.  The plan's nodes are tens of
#: seconds apart (a 4 × 8 grid on 13A.1: 65–375 s) and the PD loop lags the plan it flies,
#: so the flight can peak above the planned nodes; 5 % of h_sat (720 ft·lbf·s on both
#: built-in scenarios) leaves room for both.  The recoverability oracle plans with 3 %.
DEFAULT_CAP_FRACTION = 0.95
#: The cap is also imposed at this many times in each interval between nodes after node 1:
#: the plan's |h| bulges between its nodes where it rides the cap (12A.1 window campaign,
#: seed 0, sample 3: own peak 14,551 at the command times with the cap at the nodes only,
#: above h_sat; 13,947 with one point between the nodes).
CAP_POINTS = 1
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
#: Trust radius of iteration 0, which has none in effect: 10 scaled units of ω and θ is
#: far beyond any plan that can fly (CHART_LIMIT), and small enough not to loosen the
#: solver's tolerances, which are relative to the data (a radius of 1e6 moved the plan
#: by 3e-7, against 6e-10 at 10, on 12A.1).
_NO_TRUST = 10.0
#: The components the trust region and the virtual control act on: ω and θ.
_NONLINEAR = np.array([0, 1, 2, 6, 7, 8])


@dataclass(frozen=True)
class ScpStep:
    """One convex subproblem of an update (iteration 0 is the step from the reference)."""

    iteration: int
    radius: float  # trust radius (inf: none)
    merit: float  # of the iterate it started from
    predicted: float  # predicted merit decrease
    actual: float  # actual merit decrease (NaN when the solve failed)
    ratio: float
    accepted: bool
    defect: float  # of the step's point
    step: float  # largest node change of (ω, θ), scaled
    solver_status: str
    solver_iterations: int


@dataclass(frozen=True)
class ScpPlan:
    """What an update planned and what flies.

    ``correction`` is the plan flown (``None``: refused, the previous commands stay);
    ``planned_peak`` its own peak |h| at the nodes 1..K−1 and the command times
    (momentum unit), ``excess`` its excess over h_max, ``defect`` its largest
    collocation residual (scaled); ``flown_iteration`` which iterate flies,
    ``converged`` whether the defect tolerance was met, ``stop`` why the
    iterations stopped, ``message`` what was refused and why.  ``times``, ``z``,
    ``v``, ``bounds`` and ``order`` hold the plan in the nominal's chart on its
    Radau nodes (the next update's warm start).
    """

    correction: Correction | None
    node_momentum: FloatArray | None
    planned_peak: float | None
    excess: float
    defect: float
    verified: bool
    converged: bool
    flown_iteration: int | None
    latest_iteration: int | None
    stop: str
    message: str
    steps: tuple[ScpStep, ...]
    compute_time_s: float
    t_c: float
    times: FloatArray | None = None
    z: FloatArray | None = None
    v: FloatArray | None = None
    bounds: FloatArray | None = None
    order: int = DEFAULT_ORDER

    @property
    def iterations(self) -> int:
        return len(self.steps)

    @property
    def fallback(self) -> bool:
        """An earlier iterate flies because the latest did not pass the checks."""
        return self.correction is not None and self.flown_iteration != self.latest_iteration


@dataclass
class _Iterate:
    z: FloatArray  # (K, 9)
    v: FloatArray  # (K − 1, 3)
    f: Any  # ChartPoint at the collocation nodes
    residual: FloatArray  # (K − 1, 9) nonlinear collocation residual
    merit: float
    defect: float
    sigma: float
    iteration: int
    linear_residual: float = 0.0


@dataclass
class _ScpGrid:
    """The subproblem (Q2) of one update time, everything but the iterate's values."""

    base: _Grid
    chart: ChartModel
    k: int
    order: int
    segments: int
    h_node: FloatArray  # (K − 1,) h_s of each stage
    diff: FloatArray  # (p, p + 1) Radau rows 1..p
    seg_nodes: IntArray  # (S, p + 1) node indices of each segment
    n_rows: int
    n_vars: int
    n_eq: int
    i_sigma: int
    i_t: int
    offsets: dict[str, int]  # first row of each cone block
    n_between: int  # cap cones between the nodes
    values: FloatArray  # triplet values, the A/B slots filled per iteration
    slots: IntArray  # triplet indices of the masked A, B entries
    mask_a: NDArray[np.bool_]  # (81,)
    mask_b: NDArray[np.bool_]  # (27,)
    position: IntArray  # triplet → CSC data index
    indices: IntArray
    indptr: IntArray
    nnz: int
    p_mat: sp.csc_matrix
    p_sym: sp.csc_matrix  # symmetric [z, v] block (merit)
    q_vec: FloatArray
    b0: FloatArray
    check: FloatArray  # LGL mesh → command times (own-peak check)


class ScpPlanner:
    """Sequential convex re-planning about the latest plan (see the module docstring).

    Parameters
    ----------
    terminal_weight, q, r, h_bound, excess_weight, order, segments :
        as :class:`~zpm.correction.bounded.BoundedCorrector` (same cost, grid, cone)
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

    def __init__(
        self,
        nominal: Solution,
        scenario: Scenario,
        terminal_weight: ArrayLike = DEFAULT_TERMINAL_WEIGHT,
        q: ArrayLike | None = None,
        r: ArrayLike | None = None,
        h_bound: float | None = None,
        excess_weight: float = DEFAULT_EXCESS_WEIGHT,
        order: int = DEFAULT_ORDER,
        segments: int = DEFAULT_SEGMENTS,
        h_cap: float | None = None,
        defect_weight: float = DEFAULT_DEFECT_WEIGHT,
        radius: float = DEFAULT_RADIUS,
        max_iter: int = DEFAULT_MAX_ITER,
        time_budget_s: float | None = DEFAULT_TIME_BUDGET_S,
        tolerance: float = DEFAULT_TOLERANCE,
        step_tolerance: float | None = None,
        defect_limit: float = DEFAULT_DEFECT_LIMIT,
    ) -> None:
        self.bounded = BoundedCorrector(
            nominal, scenario, terminal_weight=terminal_weight, q=q, r=r, h_bound=h_bound,
            excess_weight=excess_weight, order=order, segments=segments,
        )  # fmt: skip
        self.nominal = nominal
        self.scenario = scenario
        self.h_sat = float(scenario.h_sat)
        cap = DEFAULT_CAP_FRACTION * self.h_sat if h_cap is None else float(h_cap)
        if not (math.isfinite(cap) and self.bounded.h_bound < cap < self.h_sat):
            raise CorrectionError(
                f"h_cap must lie between the plan's bound {self.bounded.h_bound:g} and "
                f"h_sat {self.h_sat:g}, got {h_cap}"
            )
        self.h_cap = cap
        for name, value in (
            ("defect_weight", defect_weight),
            ("radius", radius),
            ("tolerance", tolerance),
            ("defect_limit", defect_limit),
        ):
            if not (math.isfinite(value) and value > 0.0):
                raise CorrectionError(f"{name} must be a positive number, got {value}")
        if step_tolerance is not None and not (
            math.isfinite(step_tolerance) and step_tolerance > 0.0
        ):
            raise CorrectionError(f"step_tolerance must be a positive number, got {step_tolerance}")
        if isinstance(max_iter, bool) or not isinstance(max_iter, int) or max_iter < 1:
            raise CorrectionError(f"max_iter must be a positive integer, got {max_iter!r}")
        if time_budget_s is not None and not (math.isfinite(time_budget_s) and time_budget_s > 0.0):
            raise CorrectionError(
                f"time_budget_s must be a positive number of seconds or None, got {time_budget_s}"
            )
        self.defect_weight = float(defect_weight)
        self.radius = float(radius)
        self.max_iter = int(max_iter)
        self.time_budget_s = None if time_budget_s is None else float(time_budget_s)
        self.tolerance = float(tolerance)
        self.step_tolerance = None if step_tolerance is None else float(step_tolerance)
        self.defect_limit = float(defect_limit)
        self.scales = self.bounded.scales
        self._lock = threading.Lock()
        self._grids: dict[float, _ScpGrid] = {}

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()  # the grids travel with it (see BoundedCorrector)
        state["_lock"] = None
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._lock = threading.Lock()

    def prepare(self, times: ArrayLike) -> None:
        """Build the subproblems of the update times ``times`` now (flight-software set-up)."""
        for t_c in np.atleast_1d(np.asarray(times, dtype=float)):
            self._grid(float(t_c))

    # -- the subproblem of one update time ------------------------------------------------------
    def _grid(self, t_c: float) -> _ScpGrid:
        key = float(t_c)
        with self._lock:
            grid = self._grids.get(key)
        if grid is None:
            grid = self._build(key)
            with self._lock:
                if len(self._grids) > 64:
                    self._grids.clear()
                self._grids[key] = grid
        return grid

    def _build(self, t_c: float) -> _ScpGrid:
        bc = self.bounded
        base = bc._grid(t_c)
        sc = self.scales
        k = base.times.size
        p, segs = base.mesh.order, base.mesh.segments
        rd = radau(p)
        hs = base.mesh.half_lengths
        j_model = np.asarray(self.scenario.inertia, dtype=float) / sc.inertia
        chart = ChartModel(base.lin.x[1:, :10], base.lin.u[1:, :3], j_model)  # the stages
        nc = k - 1  # collocation nodes (and controls)
        mask_a, mask_b = chart_sparsity()
        pattern = collocation_pattern(k, p, segs)
        # variables: [z (9K), v (3(K−1)), σ, ν (6(K−1)), t (K−1)]
        i_sigma = k * N_X + nc * N_U
        i_nu = i_sigma + 1
        i_t = i_nu + 6 * nc
        n_vars = i_t + nc
        keep = np.ones(pattern.rows.size, dtype=bool)
        keep[pattern.a_slice] = np.tile(mask_a.ravel(), nc)
        keep[pattern.b_slice] = np.tile(mask_b.ravel(), nc)
        rows = [pattern.rows[keep]]
        cols = [pattern.cols[keep]]
        values = np.zeros(pattern.rows.size)
        values[: pattern.n_fixed] = pattern.fixed_values(rd.diff)
        vals = [values[keep]]
        slots = np.arange(int(keep.sum()))[pattern.n_fixed :]  # the A, B entries kept
        g = np.arange(1, k)
        # ν on the ω and θ rows of every stage
        rows.append((N_X * g[:, None] + _NONLINEAR[None, :]).ravel())
        cols.append((i_nu + 6 * (g[:, None] - 1) + np.arange(6)[None, :]).ravel())
        vals.append(-np.ones(6 * nc))
        n_eq = pattern.n_rows
        if bc.hard_terminal:  # z_N = 0
            rows.append(n_eq + np.arange(N_X))
            cols.append(N_X * (k - 1) + np.arange(N_X))
            vals.append(np.ones(N_X))
            n_eq += N_X
        offsets: dict[str, int] = {}
        row = n_eq
        # soft bound s = [h_b + σ; ĥ*_k + z_h,k]; cap s = [ĥ_cap; ĥ*_k + z_h,k]
        for name in ("bound", "cap"):
            offsets[name] = row
            base_rows = row + 4 * (g - 1)
            if name == "bound":
                rows.append(base_rows)
                cols.append(np.full(nc, i_sigma))
                vals.append(-np.ones(nc))
            rows.append((base_rows[:, None] + 1 + np.arange(3)[None, :]).ravel())
            cols.append((N_X * g[:, None] + 3 + np.arange(3)[None, :]).ravel())
            vals.append(-np.ones(3 * nc))
            row += 4 * nc
        # the cap between the nodes as well, at CAP_POINTS times in each interval after
        # node 1, on the plan as it flies: the LGL mesh's interpolant of h* + z_h
        mesh = tpbvp.Mesh(float(t_c), float(self.nominal.tf), segs, p)
        frac = np.arange(1, CAP_POINTS + 1) / (CAP_POINTS + 1)
        t_nodes = base.times
        t_mid = (t_nodes[1:-1, None] + frac[None, :] * np.diff(t_nodes[1:])[:, None]).ravel()
        lgl_mid = mesh.interpolation_matrix(t_mid)
        c_mid = lgl_mid @ base.to_lgl_x  # (M, K): Radau node values → h at t_mid
        h_mid = lgl_mid @ base.x_nom_lgl[:, MOMENTUM] / sc.momentum
        n_mid = t_mid.size
        offsets["between"] = row
        m_idx, node_idx = np.nonzero(c_mid)
        for i in range(3):
            rows.append(row + 4 * m_idx + 1 + i)
            cols.append(N_X * node_idx + 3 + i)
            vals.append(-c_mid[m_idx, node_idx])
        row += 4 * n_mid
        # trust region s = [r; (z_k − z̄_k)_{ω,θ}] at every node k ≥ 1
        offsets["trust"] = row
        base_rows = row + 7 * (g - 1)
        rows.append((base_rows[:, None] + 1 + np.arange(6)[None, :]).ravel())
        cols.append((N_X * g[:, None] + _NONLINEAR[None, :]).ravel())
        vals.append(-np.ones(6 * nc))
        row += 7 * nc
        # virtual control s = [t_g; ν_g] at every stage
        offsets["virtual"] = row
        base_rows = row + 7 * (g - 1)
        rows.append(base_rows)
        cols.append(i_t + g - 1)
        vals.append(-np.ones(nc))
        rows.append((base_rows[:, None] + 1 + np.arange(6)[None, :]).ravel())
        cols.append((i_nu + 6 * (g[:, None] - 1) + np.arange(6)[None, :]).ravel())
        vals.append(-np.ones(6 * nc))
        row += 7 * nc
        offsets["sigma"] = row  # σ ≥ 0
        rows.append(np.array([row]))
        cols.append(np.array([i_sigma]))
        vals.append(-np.ones(1))
        n_rows = row + 1
        all_rows = np.concatenate(rows).astype(np.int64)
        all_cols = np.concatenate(cols).astype(np.int64)
        all_vals = np.concatenate(vals)
        # CSC positions of the triplets (duplicates — D and A on a diagonal — add up)
        key = all_cols * n_rows + all_rows
        uniq, position = np.unique(key, return_inverse=True)
        indices = (uniq % n_rows).astype(np.int64)
        indptr = np.searchsorted(uniq // n_rows, np.arange(n_vars + 1)).astype(np.int64)
        # cost: the bound-aware correction's on [z, v, σ], then 0 on ν and t
        n_extra = n_vars - i_sigma - 1
        p_mat = sp.block_diag([base.p_mat, sp.csc_matrix((n_extra, n_extra))], format="csc")
        p_zv = base.p_mat[:i_sigma, :i_sigma]
        p_sym = (p_zv + p_zv.T - sp.diags(p_zv.diagonal())).tocsc()
        q_vec = np.zeros(n_vars)
        q_vec[i_sigma] = bc.excess_weight
        q_vec[i_t:] = self.defect_weight
        b0 = np.zeros(n_rows)
        hb = bc.h_bound / sc.momentum
        h_nom = base.h_nom[1:]
        b0[offsets["bound"] : offsets["bound"] + 4 * nc] = np.column_stack(
            [np.full(nc, hb), h_nom]
        ).ravel()
        b0[offsets["cap"] : offsets["cap"] + 4 * nc] = np.column_stack(
            [np.full(nc, self.h_cap / sc.momentum), h_nom]
        ).ravel()
        b0[offsets["between"] : offsets["between"] + 4 * n_mid] = np.column_stack(
            [np.full(n_mid, self.h_cap / sc.momentum), h_mid]
        ).ravel()
        times = command_times(float(t_c), float(self.nominal.tf), self.scenario.command_interval)
        seg_nodes = p * np.arange(segs)[:, None] + np.arange(p + 1)[None, :]
        return _ScpGrid(
            base=base,
            chart=chart,
            k=k,
            order=p,
            segments=segs,
            h_node=np.repeat(hs, p),
            diff=np.array(rd.diff[1:]),
            seg_nodes=seg_nodes,
            n_rows=n_rows,
            n_vars=n_vars,
            n_eq=n_eq,
            i_sigma=i_sigma,
            i_t=i_t,
            offsets=offsets,
            n_between=n_mid,
            values=all_vals,
            slots=slots,
            mask_a=mask_a.ravel(),
            mask_b=mask_b.ravel(),
            position=position.astype(np.int64),
            indices=indices,
            indptr=indptr,
            nnz=int(uniq.size),
            p_mat=sp.triu(p_mat, format="csc"),
            p_sym=p_sym,
            q_vec=q_vec,
            b0=b0,
            check=mesh.interpolation_matrix(times[1:]),
        )

    # -- pieces of an iteration -----------------------------------------------------------------
    def _point(
        self, grid: _ScpGrid, z: FloatArray, v: FloatArray, error: tuple[Any, Any], it: int
    ) -> _Iterate:
        """The iterate ``(z, v)`` with its model evaluation, residual and merit."""
        pt = grid.chart.evaluate(z[1:], v, *error)
        zs = z[grid.seg_nodes]  # (S, p + 1, 9)
        slope = np.einsum("jl,slc->sjc", grid.diff, zs).reshape(grid.k - 1, N_X)
        residual = slope - grid.h_node[:, None] * pt.f
        norms = np.sqrt(np.einsum("gi,gi->g", residual, residual))
        hb = self.bounded.h_bound / self.scales.momentum
        h = grid.base.h_nom[1:] + z[1:, 3:6]
        sigma = max(0.0, float(np.sqrt(np.einsum("ki,ki->k", h, h)).max()) - hb)
        zv = np.concatenate([z.ravel(), v.ravel()])
        cost = 0.5 * float(zv @ (grid.p_sym @ zv)) + self.bounded.excess_weight * sigma
        merit = cost + self.defect_weight * float(norms.sum())
        return _Iterate(z, v, pt, residual, merit, float(norms.max()), sigma, it)

    def _subproblem_data(
        self, grid: _ScpGrid, it: _Iterate, z0: FloatArray, radius: float
    ) -> tuple[FloatArray, FloatArray]:
        """CSC values of (Q2)'s matrix and its right-hand side about iterate ``it``."""
        nc = grid.k - 1
        fz, fv = it.f.fz, it.f.fv
        hn = grid.h_node[:, None, None]
        block = np.concatenate(
            [(-hn * fz).reshape(nc, -1)[:, grid.mask_a].ravel(),
             (-hn * fv).reshape(nc, -1)[:, grid.mask_b].ravel()]
        )  # fmt: skip
        vals = grid.values.copy()
        vals[grid.slots] = block  # the pattern's order: every node's A, then every node's B
        data = np.asarray(np.bincount(grid.position, weights=vals, minlength=grid.nnz), dtype=float)
        b = grid.b0.copy()
        b[0:N_X] = z0
        affine = it.f.f - np.einsum("gij,gj->gi", fz, it.z[1:]) - np.einsum("gij,gj->gi", fv, it.v)
        b[N_X : N_X * grid.k] = (grid.h_node[:, None] * affine).ravel()
        tr = np.zeros((nc, 7))
        tr[:, 0] = radius
        tr[:, 1:] = -it.z[1:, _NONLINEAR]
        b[grid.offsets["trust"] : grid.offsets["trust"] + 7 * nc] = tr.ravel()
        return data, b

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
        x_ref = self.nominal.state_at(t_c)[0]
        if reference is not None:
            x_ref = reference_state(reference, self.bounded.h_max)
        dx0 = _state_error(x_ref, x, self.bounded.h_max, self.bounded._units)[:N_X]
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
        d = np.asarray(dx0, dtype=float).ravel()
        if d.size not in (N_X, N_X + 1) or not np.all(np.isfinite(d)):
            raise CorrectionError(f"state error must be {N_X} finite numbers")
        with _single_thread_blas():
            return self._plan(float(t_c), d[:N_X], error, warm, started)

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
        if warm is not None and warm.z is not None and warm.t_c <= t_c:
            z_ref, v_ref = _resample(warm, grid.base.times)
        else:
            z_ref, v_ref = np.zeros((k, N_X)), np.zeros((k - 1, N_U))
        z_ref[0] = dx0
        current = self._point(grid, z_ref, v_ref, err, -1)
        settings = _settings()
        solver: Any = None
        steps: list[ScpStep] = []
        accepted: list[_Iterate] = []
        radius = self.radius
        stop = "iteration cap"
        times: list[float] = []
        for j in range(self.max_iter):
            t_it = time.perf_counter()
            if self.time_budget_s is not None and j > 0:
                spent = t_it - started
                if spent + float(np.median(times)) > self.time_budget_s:
                    stop = "latency budget"
                    break
            r_j = _NO_TRUST if j == 0 else radius
            data, b = self._subproblem_data(grid, current, dx0, r_j)
            if solver is None:
                a_mat = sp.csc_matrix((data, grid.indices, grid.indptr), (grid.n_rows, grid.n_vars))
                solver = clarabel.DefaultSolver(
                    grid.p_mat, grid.q_vec, a_mat, b, _cones(grid), settings
                )
            else:
                solver.update(A=data, b=b)
            sol = solver.solve()
            status = str(sol.status)
            xs = np.asarray(sol.x, dtype=float)
            good = "Solved" in status and "Almost" not in status and bool(np.all(np.isfinite(xs)))
            lin_res = np.inf
            if good:
                a_eq = sp.csc_matrix((data, grid.indices, grid.indptr), (grid.n_rows, grid.n_vars))
                eq = a_eq[: grid.n_eq] @ xs - b[: grid.n_eq]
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
            predicted_merit = _objective(grid, xs)
            trial = self._point(grid, z, v, err, j)
            trial.linear_residual = lin_res
            predicted = current.merit - predicted_merit
            actual = current.merit - trial.merit
            dz = z[1:, _NONLINEAR] - current.z[1:, _NONLINEAR]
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
                if trial.defect <= self.tolerance and (
                    self.step_tolerance is None or (j > 0 and step <= self.step_tolerance)
                ):
                    stop = "converged"
                    break
            if radius < MIN_RADIUS:
                stop = "trust region collapsed"
                break
        return self._choose(grid, t_c, accepted, steps, stop, started)

    def _choose(
        self,
        grid: _ScpGrid,
        t_c: float,
        accepted: list[_Iterate],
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

    def _refusal(self, grid: _ScpGrid, it: _Iterate) -> str | None:
        """Why iterate ``it`` may not fly (before its peak is checked), or ``None``."""
        if not (np.all(np.isfinite(it.z)) and np.all(np.isfinite(it.v))):
            return "not finite"
        theta = float(np.sqrt(np.einsum("ki,ki->k", it.z[:, 6:9], it.z[:, 6:9])).max())
        if theta > CHART_LIMIT:
            return f"attitude {theta:.3g} from the nominal (beyond {CHART_LIMIT:g})"
        if not it.defect <= self.defect_limit:
            return f"defect {it.defect:.2e} above {self.defect_limit:.0e}"
        return None


def _objective(grid: _ScpGrid, xs: FloatArray) -> float:
    """``½ xᵀ P x + qᵀ x`` of (Q2) (P stored upper-triangular)."""
    n = grid.i_sigma
    zv = xs[:n]
    return 0.5 * float(zv @ (grid.p_sym @ zv)) + float(grid.q_vec @ xs)


def _with_time(corr: Correction, elapsed: float) -> Correction:
    from dataclasses import replace

    return replace(corr, compute_time_s=elapsed)


_SETTINGS: list[Any] = []


def _settings() -> Any:
    """Clarabel's settings of the subproblems, built once (the solver copies them)."""
    if not _SETTINGS:
        _SETTINGS.append(_new_settings())
    return _SETTINGS[0]


def _new_settings() -> Any:
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    settings.max_threads = 1
    settings.direct_solve_method = "qdldl"
    # iterative refinement of the KKT solves: without it, 13A.1 window sample 7 (4.6°,
    # 11.5 mdeg/s) ended its first trust-region step "AlmostSolved" (with it: Solved in
    # 14 iterations, the plan converged in 5 steps)
    settings.iterative_refinement_enable = True
    settings.presolve_enable = False  # data updates need it off
    settings.input_sparse_dropzeros = False
    settings.max_iter = 100
    settings.time_limit = 1.0
    return settings


def _cones(grid: _ScpGrid) -> list[Any]:
    nc = grid.k - 1
    return [
        clarabel.ZeroConeT(grid.n_eq),
        *[clarabel.SecondOrderConeT(4) for _ in range(2 * nc + grid.n_between)],  # bound, cap
        *[clarabel.SecondOrderConeT(7) for _ in range(2 * nc)],  # trust, virtual control
        clarabel.NonnegativeConeT(1),
    ]


def _resample(plan: ScpPlan, times: FloatArray) -> tuple[FloatArray, FloatArray]:
    """The plan's chart state at ``times`` (K,) and its controls at ``times[1:]``.

    Each Radau segment's polynomials: the state's of degree p through the segment's
    start and its p stages, the control's of degree p − 1 through the stages.
    """
    assert plan.z is not None and plan.v is not None and plan.bounds is not None
    p = plan.order
    rd = radau(p)
    b = plan.bounds
    t = np.clip(np.asarray(times, dtype=float), b[0], b[-1])
    seg = np.clip(np.searchsorted(b, t, side="right") - 1, 0, b.size - 2)
    tau = 2.0 * (t - b[seg]) / (b[seg + 1] - b[seg]) - 1.0
    ex = interpolation_matrix(rd.tau, tau)  # (K, p + 1)
    eu = interpolation_matrix(rd.tau[1:], tau[1:])  # (K − 1, p)
    z_nodes = plan.z[seg[:, None] * p + np.arange(p + 1)[None, :]]  # (K, p + 1, 9)
    v_nodes = plan.v[seg[1:, None] * p + np.arange(p)[None, :]]  # (K − 1, p, 3)
    z = np.einsum("kl,klc->kc", ex, z_nodes)
    v = np.einsum("kl,klc->kc", eu, v_nodes)
    return z, v


# -- guidance ----------------------------------------------------------------------------------


@dataclass
class ScpFlight:
    """One flight's re-planning: the planner and the plan in flight (the warm start)."""

    planner: ScpPlanner
    latest: ScpPlan | None = None

    def update(
        self,
        t_c: float,
        x: ArrayLike,
        reference: ArrayLike | None = None,
        estimate: ModelError | None = None,
    ) -> ScpPlan:
        plan = self.planner.plan(t_c, x, reference=reference, error=estimate, warm=self.latest)
        if plan.correction is not None:
            self.latest = plan
        return plan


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
        self._local.plans = [None] * samples

    def plans(self, samples: int) -> list[ScpPlan | None]:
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
        mesh = grid.base.mesh
        phys = tpbvp.Mesh(self.time_s, float(self.planner.nominal.tf), mesh.segments, mesh.order)
        self.command_interp = phys.interpolation_matrix(self.command_times)

    def commands(self, states: FloatArray, estimate: ModelError | None = None) -> Any:
        from zpm.plant.batch import BatchCommands

        pl = self.planner
        n, m = states.shape[0], self.command_times.size
        if self.first:
            self.memory.reset(n)
        plans = self.memory.plans(n)
        q = np.zeros((n, m, 4))
        w = np.zeros((n, m, 3))
        accepted = np.zeros(n, dtype=bool)
        planned = np.full(n, np.nan)
        interp = self.command_interp
        kd_j_inv = np.linalg.inv(float(pl.scenario.kd) * np.asarray(pl.scenario.inertia))
        for i in range(n):
            err = None if estimate is None else estimate.sample(i)
            try:
                plan = pl.plan(
                    self.time_s, states[i], reference=self.reference, error=err, warm=plans[i]
                )
            except CorrectionError:
                continue
            if plan.correction is None:
                continue
            plans[i] = plan
            corr = plan.correction
            x = np.einsum("mk,kj->mj", interp, corr.states)
            u = np.einsum("mk,kj->mj", interp, corr.controls[:, 0:3])
            qi = (
                x[:, QUATERNION]
                / np.sqrt(np.einsum("mj,mj->m", x[:, QUATERNION], x[:, QUATERNION]))[:, None]
            )
            q[i] = np.where(qi[:, :1] < 0.0, -qi, qi)
            w[i] = x[:, OMEGA] - np.einsum("ij,mj->mi", kd_j_inv, u)
            accepted[i] = True
            planned[i] = plan.planned_peak
        return BatchCommands(q, w, accepted, planned)
