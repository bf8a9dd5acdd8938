"""The convex subproblem (Q2) of the sequential convex re-planning (docs/method.md §10.5).

:func:`build_grid` assembles, once per update time, everything of (Q2) but the
iterate's values: the Radau collocation pattern of the bound-aware grid, the soft
bound, the hard cap at the nodes and between them, the trust region and the virtual
control as second-order cones (Clarabel's), the cost.  :func:`subproblem_data` fills in
the linearisation about an iterate, :func:`evaluate_point` evaluates an iterate's model,
residual and merit.  The iterations themselves are :class:`zpm.correction.scp.ScpPlanner`'s.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import clarabel
import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from zpm.control import command_times
from zpm.correction.bounded import DEFAULT_ORDER, BoundedCorrector, _Grid
from zpm.correction.collocation import N_U, N_X, IntArray, collocation_pattern
from zpm.correction.corrector import Correction
from zpm.correction.linearize import ChartModel, chart_sparsity
from zpm.correction.uncertainty import momentum_sensitivity
from zpm.lgl import interpolation_matrix, radau
from zpm.modes import DEFAULT_UPDATE_INTERVAL_S
from zpm.state import MOMENTUM
from zpm.types import FloatArray

#: Extra cap points per node interval after node 1: the plan's |h| bulges between its nodes.
#: Measured: docs/experiments/2026-12-22-tuned-constants.md#cap_points.
CAP_POINTS = 1
#: The components the trust region and the virtual control act on: ω and θ.
NONLINEAR = np.array([0, 1, 2, 6, 7, 8])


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
    margin: float = 0.0  # largest margin taken off the cap (momentum unit; 0 without sensors)

    @property
    def iterations(self) -> int:
        """Convex subproblems solved."""
        return len(self.steps)

    @property
    def fallback(self) -> bool:
        """An earlier iterate flies because the latest did not pass the checks."""
        return self.correction is not None and self.flown_iteration != self.latest_iteration


@dataclass
class Iterate:
    """One SCP iterate: states, virtual control, chart point and residual at the nodes."""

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
class ScpGrid:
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
    x_start: FloatArray  # the nominal's [ω, h, q, a] at t_c (the default reference)
    #: Φ (K − 1 + n_between, 3, 9) of the cap's points, nodes then between, over the
    #: margin's horizon (:func:`zpm.correction.uncertainty.momentum_sensitivity`)
    sensitivity: FloatArray | None = None


#: Step (s) of the nominal samples the margin's sensitivity is integrated on.
MARGIN_STEP_S = 10.0


def build_grid(
    bc: BoundedCorrector,
    t_c: float,
    h_cap: float,
    defect_weight: float,
    margin_horizon_s: float = DEFAULT_UPDATE_INTERVAL_S,
) -> ScpGrid:
    """The subproblem (Q2) of the update at ``t_c`` about the bound-aware grid of ``bc``.

    ``margin_horizon_s``: the cap's margin grows along the plan for this long (the time
    to the next update, which re-plans with a narrower posterior), then stays.
    """
    base = bc._grid(t_c)
    sc = bc.scales
    k = base.times.size
    p, segs = base.mesh.order, base.mesh.segments
    rd = radau(p)
    hs = base.mesh.half_lengths
    j_model = np.asarray(bc.scenario.inertia, dtype=float) / sc.inertia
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
    rows.append((N_X * g[:, None] + NONLINEAR[None, :]).ravel())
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
    mesh = base.mesh.spanning(float(t_c), float(bc.nominal.tf))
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
    cols.append((N_X * g[:, None] + NONLINEAR[None, :]).ravel())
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
    q_vec[i_t:] = defect_weight
    b0 = np.zeros(n_rows)
    hb = bc.h_bound / sc.momentum
    h_nom = base.h_nom[1:]
    b0[offsets["bound"] : offsets["bound"] + 4 * nc] = np.column_stack(
        [np.full(nc, hb), h_nom]
    ).ravel()
    b0[offsets["cap"] : offsets["cap"] + 4 * nc] = np.column_stack(
        [np.full(nc, h_cap / sc.momentum), h_nom]
    ).ravel()
    b0[offsets["between"] : offsets["between"] + 4 * n_mid] = np.column_stack(
        [np.full(n_mid, h_cap / sc.momentum), h_mid]
    ).ravel()
    times = command_times(float(t_c), float(bc.nominal.tf), bc.scenario.command_interval)
    seg_nodes = p * np.arange(segs)[:, None] + np.arange(p + 1)[None, :]
    return ScpGrid(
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
        x_start=np.asarray(bc.nominal.state_at(float(t_c))[0], dtype=float),
        sensitivity=_cap_sensitivity(
            bc, float(t_c), np.concatenate([t_nodes[1:], t_mid]), margin_horizon_s
        ),
    )


def _cap_sensitivity(
    bc: BoundedCorrector, t_c: float, t_cap: FloatArray, horizon_s: float
) -> FloatArray:
    """Φ (M, 3, 9) at the cap's times ``t_cap``, each clipped to ``t_c + horizon_s``."""
    t_end = min(t_c + float(horizon_s), float(bc.nominal.tf))
    ts = np.union1d(np.arange(t_c, t_end, MARGIN_STEP_S), [t_end])
    phi = momentum_sensitivity(ts, bc.nominal.state_at(ts), float(bc.scenario.orbit_rate))
    flat = phi.reshape(ts.size, -1)
    tq = np.clip(t_cap, t_c, t_end)
    out = np.column_stack([np.interp(tq, ts, flat[:, j]) for j in range(flat.shape[1])])
    return out.reshape(t_cap.size, 3, -1)


def capped_b0(grid: ScpGrid, bc: BoundedCorrector, h_cap: float, margin: FloatArray) -> FloatArray:
    """(Q2)'s constant right-hand side with the cap lowered by ``margin`` (momentum unit).

    ``margin`` holds one value per cap point (nodes 1..K−1, then the points between);
    the cap never goes below the soft bound ``h_bound``.  Zero margin gives ``grid.b0``.
    """
    if not np.any(margin > 0.0):
        return grid.b0
    sc = bc.scales
    nc = grid.k - 1
    cap = np.maximum(h_cap - margin, bc.h_bound) / sc.momentum
    b0 = grid.b0.copy()
    b0[grid.offsets["cap"] : grid.offsets["cap"] + 4 * nc : 4] = cap[:nc]
    b0[grid.offsets["between"] : grid.offsets["between"] + 4 * grid.n_between : 4] = cap[nc:]
    return b0


def evaluate_point(
    grid: ScpGrid,
    bc: BoundedCorrector,
    defect_weight: float,
    z: FloatArray,
    v: FloatArray,
    error: tuple[Any, Any],
    it: int,
) -> Iterate:
    """The iterate ``(z, v)`` with its model evaluation, residual and merit."""
    pt = grid.chart.evaluate(z[1:], v, error)
    zs = z[grid.seg_nodes]  # (S, p + 1, 9)
    slope = np.einsum("jl,slc->sjc", grid.diff, zs).reshape(grid.k - 1, N_X)
    residual = slope - grid.h_node[:, None] * pt.f
    norms = np.sqrt(np.einsum("gi,gi->g", residual, residual))
    hb = bc.h_bound / bc.scales.momentum
    h = grid.base.h_nom[1:] + z[1:, 3:6]
    sigma = max(0.0, float(np.sqrt(np.einsum("ki,ki->k", h, h)).max()) - hb)
    zv = np.concatenate([z.ravel(), v.ravel()])
    cost = 0.5 * float(zv @ (grid.p_sym @ zv)) + bc.excess_weight * sigma
    merit = cost + defect_weight * float(norms.sum())
    return Iterate(z, v, pt, residual, merit, float(norms.max()), sigma, it)


def subproblem_data(
    grid: ScpGrid, it: Iterate, z0: FloatArray, radius: float, b0: FloatArray | None = None
) -> tuple[FloatArray, FloatArray]:
    """CSC values of (Q2)'s matrix and its right-hand side about iterate ``it``.

    ``b0`` replaces the grid's constant right-hand side (the cap with a margin,
    :func:`capped_b0`).
    """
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
    b = (grid.b0 if b0 is None else b0).copy()
    b[0:N_X] = z0
    affine = it.f.f - np.einsum("gij,gj->gi", fz, it.z[1:]) - np.einsum("gij,gj->gi", fv, it.v)
    b[N_X : N_X * grid.k] = (grid.h_node[:, None] * affine).ravel()
    tr = np.zeros((nc, 7))
    tr[:, 0] = radius
    tr[:, 1:] = -it.z[1:, NONLINEAR]
    b[grid.offsets["trust"] : grid.offsets["trust"] + 7 * nc] = tr.ravel()
    return data, b


def objective(grid: ScpGrid, xs: FloatArray) -> float:
    """``½ xᵀ P x + qᵀ x`` of (Q2) (P stored upper-triangular)."""
    n = grid.i_sigma
    zv = xs[:n]
    return 0.5 * float(zv @ (grid.p_sym @ zv)) + float(grid.q_vec @ xs)


_SETTINGS: list[Any] = []


def solver_settings() -> Any:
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
    # 14 iterations, the plan converged in 5 steps).  (Refining to 1e-10 instead of
    # Clarabel's 1e-13 saved 17 % of the solve time but moved plans by up to 1.5e-8, and
    # that sent 12A.1 window sample 220 (21°, 17 mdeg/s) down another SCP path that
    # saturates: docs/experiments/2026-12-22-scp-at-the-limit.md.)
    settings.iterative_refinement_enable = True
    settings.presolve_enable = False  # data updates need it off
    settings.input_sparse_dropzeros = False
    settings.max_iter = 100
    settings.time_limit = 1.0
    return settings


def cones(grid: ScpGrid) -> list[Any]:
    """Clarabel's cones of the subproblem on ``grid``, in its row order."""
    nc = grid.k - 1
    return [
        clarabel.ZeroConeT(grid.n_eq),
        *[clarabel.SecondOrderConeT(4) for _ in range(2 * nc + grid.n_between)],  # bound, cap
        *[clarabel.SecondOrderConeT(7) for _ in range(2 * nc)],  # trust, virtual control
        clarabel.NonnegativeConeT(1),
    ]


def resample(
    z: FloatArray, v: FloatArray | None, bounds: FloatArray | None, order: int, times: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """A plan's chart state ``z`` at ``times`` (K,) and its controls ``v`` at ``times[1:]``.

    ``bounds`` are the plan's segment bounds, ``order`` its Radau order.

    Each Radau segment's polynomials: the state's of degree p through the segment's
    start and its p stages, the control's of degree p − 1 through the stages.
    """
    assert v is not None and bounds is not None
    p = order
    rd = radau(p)
    b = bounds
    t = np.clip(np.asarray(times, dtype=float), b[0], b[-1])
    seg = np.clip(np.searchsorted(b, t, side="right") - 1, 0, b.size - 2)
    tau = 2.0 * (t - b[seg]) / (b[seg + 1] - b[seg]) - 1.0
    ex = interpolation_matrix(rd.tau, tau)  # (K, p + 1)
    eu = interpolation_matrix(rd.tau[1:], tau[1:])  # (K − 1, p)
    z_nodes = z[seg[:, None] * p + np.arange(p + 1)[None, :]]  # (K, p + 1, 9)
    v_nodes = v[seg[1:, None] * p + np.arange(p)[None, :]]  # (K − 1, p, 3)
    return np.einsum("kl,klc->kc", ex, z_nodes), np.einsum("kl,klc->kc", eu, v_nodes)
