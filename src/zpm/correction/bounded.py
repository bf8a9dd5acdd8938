"""Bound-aware correction: a convex program on the remaining horizon (docs/method.md §10.1).

The linear corrections (NOC, MPC) re-target the exact final state and know
nothing of the momentum bound.  This one poses the correction as a
second-order cone program (SOCP) on the remaining horizon ``[t_c, t_f]``:

    minimise   ½ Σ_k W_k δu_kᵀ R δu_k + ½ Σ_k W_k δx_kᵀ Q δx_k + ½ δx_Nᵀ P δx_N + ρ σ
    subject to collocation of δẋ = A δx + B δu + d,   δx_0 = δx_c,
               ‖h*(t_k) + δh_k‖ ≤ h_max + σ,   ‖δθ_k‖ ≤ θ_max   at every node k ≥ 1,
               σ ≥ 0                                                            (B1)

on the reduced, scaled variation ``δx = [δω̂, δĥ, δθ]`` (no slack state: the
bound is imposed directly, exact in ``h``).  ``A``, ``B`` are the
linearisation of :mod:`zpm.correction.linearize` (its ``[ω, h, q]`` rows),
``d`` the defect of the nominal under the estimated model error
(:mod:`zpm.correction.estimate`; zero without one).  The dynamics are
collocated by Radau IIA on flipped Legendre–Gauss–Radau points
(:func:`zpm.lgl.radau`) and ``W_k`` are its quadrature weights: every stage
carries a positive weight and a segment's end is a stage, which a direct
transcription needs (with LGL rows 1..p a state's slope at a segment's first
node escapes the dynamics; docs/corrections.md).  ``P`` is a soft terminal
weight (``P = inf`` imposes the hard terminal condition of (M1)); ``σ`` is
the planned excess over ``h_max`` at a price (a soft bound), so the program
is always feasible; ``θ_max`` a trust region of the linearisation.  Solved
by Clarabel (an interior-point conic solver); a solve that does not report
``Solved``, or whose collocation equations are off, raises
:class:`~zpm.correction.laws.CorrectionError` and is not flown.
"""

from __future__ import annotations

import abc
import math
import threading
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Generic, TypeVar

import clarabel
import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike

from zpm import attitude
from zpm.correction import tpbvp
from zpm.correction.collocation import N_U, N_X, collocation_pattern
from zpm.correction.corrector import (
    Correction,
    _given_error,
    _measured_state,
    _single_thread_blas,
    _start_error,
    error_units,
    first_order_attitude,
    varied_states,
)
from zpm.correction.estimate import ModelError
from zpm.correction.laws import CorrectionError
from zpm.correction.linearize import Linearizer
from zpm.lgl import interpolation_matrix, lgl, radau
from zpm.nominal.problem import initial_slack, scales_for
from zpm.nominal.solution import Solution
from zpm.state import MOMENTUM, OMEGA, QUATERNION, SLACK
from zpm.types import FloatArray

if TYPE_CHECKING:
    from zpm.scenario import Scenario


#: Terminal weight ``P = p I``: near the target with the model right, no chase under model error.
#: Measured: docs/experiments/2026-12-22-tuned-constants.md#default_terminal_weight.
DEFAULT_TERMINAL_WEIGHT = 1e4
#: Exact-penalty weight of the excess ``σ`` over ``h_max``: a soft bound the linear model can keep.
#: Measured: docs/experiments/2026-12-22-tuned-constants.md#default_excess_weight.
DEFAULT_EXCESS_WEIGHT = 1.0
#: Trust region (rad) of the plan's attitude deviation, where the first-order model still predicts.
#: Measured: docs/experiments/2026-12-22-tuned-constants.md#default_attitude_limit.
DEFAULT_ATTITUDE_LIMIT = 0.1
#: Relative tolerance of the collocation equations in a reported solution.
RESIDUAL_TOLERANCE = 1e-6
#: Grid: Radau order per segment and segments per maneuver, the fastest that matches finer grids.
#: Measured: docs/experiments/2026-12-22-tuned-constants.md#default_order.
DEFAULT_ORDER = 4
DEFAULT_SEGMENTS = 8
#: Wall-time limit of one convex solve in real-time use (s); the solves take a few ms
#: (p99 ≤ 18 ms, docs/corrections.md).  Campaigns pass ``None`` (no clock, the iteration
#: cap alone), so that a sample's flight does not depend on the machine's load.
DEFAULT_TIME_LIMIT_S = 1.0


@dataclass(frozen=True)
class BoundedPlan:
    """What a bound-aware correction planned, beside its :class:`Correction`."""

    correction: Correction
    node_momentum: FloatArray  # |h| at the plan's nodes (momentum unit; node 0 measured)
    planned_peak: float  # its maximum over the planned nodes 1..K−1
    excess: float  # σ: planned bound excess over h_max (momentum unit), 0 when met
    status: str  # Clarabel's status
    iterations: int


GridT = TypeVar("GridT")


class GridCache(abc.ABC, Generic[GridT]):
    """What a planner precomputes per update time, built on first use and kept.

    A subclass gives ``_build(t_c)`` and calls :meth:`_init_grids` in its constructor;
    :meth:`_grid` is thread-safe and keeps at most :attr:`MAX_GRIDS` (then starts
    afresh).  Campaigns ship a planner to worker processes and store it for resume:
    the grids built so far travel with it, so every process flies the same numbers
    (a rebuilt grid differs in the last bits: BLAS sums in an order that depends on
    alignment).
    """

    MAX_GRIDS = 64
    _lock: threading.Lock
    _grids: dict[float, GridT]

    def _init_grids(self) -> None:
        self._lock = threading.Lock()
        self._grids = {}

    @abc.abstractmethod
    def _build(self, t_c: float) -> GridT:
        """Everything of update time ``t_c`` that does not depend on the measured state."""

    def _grid(self, t_c: float) -> GridT:
        key = float(t_c)
        with self._lock:
            grid = self._grids.get(key)
        if grid is None:
            grid = self._build(key)
            with self._lock:
                if len(self._grids) > self.MAX_GRIDS:
                    self._grids.clear()
                self._grids[key] = grid
        return grid

    def prepare(self, times: ArrayLike) -> None:
        """Build the grids of the update times ``times`` now (flight-software set-up)."""
        for t_c in np.atleast_1d(np.asarray(times, dtype=float)):
            self._grid(float(t_c))

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_lock"] = None
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._lock = threading.Lock()


@dataclass
class _Grid:
    """Everything of one update time that does not depend on the measured state.

    The plan lives on the Radau nodes (``K = S p + 1``: the start and each segment's
    ``p`` collocation points); ``to_lgl_x`` / ``to_lgl_u`` carry it to the LGL mesh
    of the same segments, on which the :class:`Correction` and its commands are.
    """

    mesh: tpbvp.Mesh  # LGL output mesh (scaled time)
    times: FloatArray  # Radau node times (s)
    lin: Any
    x_nom: FloatArray  # (K, 11) physical, Radau nodes
    u_nom: FloatArray  # (K, 4)
    h_nom: FloatArray  # (K, 3) scaled
    lgl_times: FloatArray  # (K, ) LGL node times (s)
    x_nom_lgl: FloatArray
    u_nom_lgl: FloatArray
    to_lgl_x: FloatArray  # (K, K)
    to_lgl_u: FloatArray  # (K, K − 1)
    a_mat: sp.csc_matrix  # constraints, Clarabel's A
    p_mat: sp.csc_matrix
    n_eq: int


@dataclass(frozen=True)
class PlanSettings:
    """The bound-aware plan's settings: its cost, grid and cone, each with its default.

    :class:`BoundedCorrector` plans with them, and so does the sequential convex planner
    (:attr:`zpm.correction.scp.ScpSettings.plan`); the corrector checks them when built.

    terminal_weight : ``P`` (scalar → ``p I``, 9-vector → diagonal, or 9×9; ``inf``: the
        hard terminal condition ``δx_N = 0``)
    q, r : state and effort weights on the scaled reduced variables (default 0, I)
    h_bound : the bound the plan keeps (default the scenario's ``h_max``)
    attitude_limit : largest planned attitude deviation from the nominal (rad)
    excess_weight : exact-penalty weight of the planned excess σ over the bound
        (scaled momentum); a small one trades excess against effort
    order, segments : Radau order per segment, segments per maneuver
    time_limit_s : Clarabel's wall-time limit per solve (s); ``None``: none
    grading : segment grading toward the update time (:class:`~zpm.correction.tpbvp.Mesh`;
        1: equal segments, this mode's; the sequential convex planner grades)
    """

    terminal_weight: ArrayLike = DEFAULT_TERMINAL_WEIGHT
    q: ArrayLike | None = None
    r: ArrayLike | None = None
    h_bound: float | None = None
    attitude_limit: float = DEFAULT_ATTITUDE_LIMIT
    excess_weight: float = DEFAULT_EXCESS_WEIGHT
    order: int = DEFAULT_ORDER
    segments: int = DEFAULT_SEGMENTS
    time_limit_s: float | None = DEFAULT_TIME_LIMIT_S
    grading: float = 1.0


class BoundedCorrector(GridCache[_Grid]):
    """Bound-aware correction about a formulation-S nominal (see module docstring).

    ``settings`` (:class:`PlanSettings`, default its defaults) are the plan's cost, grid
    and cone; a bad one raises :class:`CorrectionError` naming it.
    """

    def __init__(
        self, nominal: Solution, scenario: Scenario, settings: PlanSettings | None = None
    ) -> None:
        st = PlanSettings() if settings is None else settings
        if nominal.formulation != "slack":
            raise CorrectionError("corrections need a formulation-S nominal (formulation 'slack')")
        self.nominal = nominal
        self.scenario = scenario
        self.order = int(st.order)
        lgl(self.order)
        if int(st.segments) < 1:
            raise CorrectionError(f"segments must be at least 1, got {st.segments}")
        self.segments = int(st.segments)
        if not (math.isfinite(st.grading) and st.grading >= 1.0):
            raise CorrectionError(f"grading must be a number >= 1, got {st.grading}")
        self.grading = float(st.grading)
        self.scales = scales_for(scenario)
        # P = inf: the hard terminal condition δx_N = 0 of (M1), as equality rows
        self.hard_terminal = bool(np.ndim(st.terminal_weight) == 0 and np.isinf(st.terminal_weight))
        self.terminal = (
            np.zeros((N_X, N_X))
            if self.hard_terminal
            else _matrix(st.terminal_weight, N_X, "terminal weight P", psd=True)
        )
        self.q = _matrix(0.0 if st.q is None else st.q, N_X, "state weight Q", psd=True)
        self.r = _matrix(1.0 if st.r is None else st.r, N_U, "effort weight R", psd=True, pd=True)
        self.h_max = float(scenario.h_max)
        bound = self.h_max if st.h_bound is None else float(st.h_bound)
        if not (math.isfinite(bound) and bound > 0.0):
            raise CorrectionError(f"momentum bound must be a positive number, got {st.h_bound}")
        self.h_bound = bound
        if not (math.isfinite(st.attitude_limit) and st.attitude_limit > 0.0):
            raise CorrectionError(
                f"attitude limit must be a positive angle in rad, got {st.attitude_limit}"
            )
        self.attitude_limit = float(st.attitude_limit)
        if not (math.isfinite(st.excess_weight) and st.excess_weight > 0.0):
            raise CorrectionError(
                f"excess weight must be a positive number, got {st.excess_weight}"
            )
        self.excess_weight = float(st.excess_weight)
        limit = st.time_limit_s
        if limit is not None and not (math.isfinite(limit) and limit > 0.0):
            raise CorrectionError(
                f"time limit must be a positive number of seconds or None, got {limit}"
            )
        self.time_limit_s = None if limit is None else float(limit)
        self._linearizer = Linearizer(nominal, scenario)
        self._units = error_units(scenario)
        self._x_unit = self.scales.state("slack")
        self._u_unit = self.scales.control("slack")
        self._init_grids()

    @property
    def settings(self) -> PlanSettings:
        """The settings as checked (weights as matrices, ``inf`` for the hard terminal)."""
        return PlanSettings(
            np.inf if self.hard_terminal else self.terminal, self.q, self.r, self.h_bound,
            self.attitude_limit, self.excess_weight, self.order, self.segments,
            self.time_limit_s, self.grading,
        )  # fmt: skip

    # -- grid of one update time -------------------------------------------------------------
    def mesh(self, t_c: float) -> tpbvp.Mesh:
        """The mesh of update time ``t_c`` (s) in scaled time, ``[t_c, t_f]`` with the
        segments in proportion to the horizon left (at least one), each of ``order``.

        :class:`CorrectionError` when ``t_c`` is outside ``[t0, tf)``.
        """
        nom = self.nominal
        if not np.isfinite(t_c) or not (nom.t0 <= t_c < nom.tf):
            raise CorrectionError(
                f"correction time {t_c} s is outside the maneuver [{nom.t0}, {nom.tf}) s"
            )
        segs = max(1, int(np.ceil(self.segments * (nom.tf - t_c) / (nom.tf - nom.t0) - 1e-9)))
        return tpbvp.Mesh(
            t_c / self.scales.time, nom.tf / self.scales.time, segs, self.order, self.grading
        )

    def _build(self, t_c: float) -> _Grid:
        mesh = self.mesh(t_c)
        p, segs = mesh.order, mesh.segments
        hs = mesh.half_lengths
        rd = radau(p)
        # Radau node times: the start, then each segment's collocation points
        local = (mesh.bounds[:-1, None] + hs[:, None] * (rd.tau[None, 1:] + 1.0)).ravel()
        times = np.concatenate([[mesh.t_a], local]) * self.scales.time
        times[0], times[-1] = t_c, self.nominal.tf
        lin = self._linearizer(times)
        k = times.size
        a_r = lin.A[:, :N_X, :N_X]
        b_r = lin.B[:, :N_X, :N_U]
        n_v = k * N_X + (k - 1) * N_U + 1
        ix = np.arange(k * N_X).reshape(k, N_X)
        i_sigma = n_v - 1
        # (a) δx_0 = δx_c, (b) the Radau IIA rows of the dynamics
        pattern = collocation_pattern(k, p, segs)
        rows = [pattern.rows]
        cols = [pattern.cols]
        vals = [pattern.values(hs, rd.diff, a_r, b_r)]
        n_eq = pattern.n_rows
        if self.hard_terminal:  # δx_N = 0
            rows.append(n_eq + np.arange(N_X, dtype=np.int64))
            cols.append(ix[-1].astype(np.int64))
            vals.append(np.ones(N_X))
            n_eq += N_X
        # (c) cones at the collocation nodes: s = [hb + σ; ĥ*_k + δh_k]
        c_rows, c_cols, c_vals = [], [], []
        for kk in range(1, k):
            base = n_eq + 4 * (kk - 1)
            c_rows.append(base)
            c_cols.append(i_sigma)
            c_vals.append(-1.0)
            for i in range(3):
                c_rows.append(base + 1 + i)
                c_cols.append(ix[kk, 3 + i])
                c_vals.append(-1.0)
        n_cone = n_eq + 4 * (k - 1)
        # (c') trust region of the linearisation: s = [θ_max; δθ_k]
        for kk in range(1, k):
            base = n_cone + 4 * (kk - 1)
            for i in range(3):
                c_rows.append(base + 1 + i)
                c_cols.append(ix[kk, 6 + i])
                c_vals.append(-1.0)
        n_cone += 4 * (k - 1)
        # (d) σ ≥ 0
        c_rows.append(n_cone)
        c_cols.append(i_sigma)
        c_vals.append(-1.0)
        all_rows = np.concatenate(rows + [np.array(c_rows, dtype=np.int64)])
        all_cols = np.concatenate(cols + [np.array(c_cols, dtype=np.int64)])
        all_vals = np.concatenate(vals + [np.array(c_vals)])
        a_mat = sp.csc_matrix((all_vals, (all_rows, all_cols)), shape=(n_cone + 1, n_v))
        # Radau quadrature: each collocation node its segment's weight, the start none
        weights = np.concatenate([[0.0], (hs[:, None] * rd.weights[None, :]).ravel()])
        p_diag = sp.block_diag(
            [
                sp.kron(sp.diags(weights), sp.csc_matrix(self.q)),
                sp.kron(sp.diags(weights[1:]), sp.csc_matrix(self.r)),
                sp.csc_matrix((1, 1)),
            ],
            format="lil",
        )
        p_diag[ix[-1, 0] : ix[-1, -1] + 1, ix[-1, 0] : ix[-1, -1] + 1] += self.terminal
        p_mat = sp.triu(p_diag.tocsc(), format="csc")
        # output on the LGL mesh: states by the segment's degree-p interpolant, controls
        # by the degree-(p−1) one through its collocation points (a junction takes the
        # stage of the segment it ends)
        tau_lgl = np.asarray(lgl(p).tau)
        ex = interpolation_matrix(rd.tau, tau_lgl)  # (p+1, p+1)
        eu = interpolation_matrix(rd.tau[1:], tau_lgl)  # (p+1, p)
        to_x = np.zeros((k, k))
        to_u = np.zeros((k, k - 1))
        for seg in range(segs):
            to_x[seg * p : seg * p + p + 1, seg * p : seg * p + p + 1] = ex
            first = 0 if seg == 0 else 1
            to_u[seg * p + first : seg * p + p + 1, seg * p : seg * p + p] = eu[first:]
        lgl_times = mesh.times * self.scales.time
        lgl_times[0], lgl_times[-1] = t_c, self.nominal.tf
        x_l, u_l, _, _ = self._linearizer.scaled_nominal(lgl_times)
        return _Grid(
            mesh=mesh,
            times=times,
            lin=lin,
            x_nom=lin.x * self._x_unit,
            u_nom=lin.u * self._u_unit,
            h_nom=lin.x[:, MOMENTUM].copy(),
            lgl_times=lgl_times,
            x_nom_lgl=x_l * self._x_unit,
            u_nom_lgl=u_l * self._u_unit,
            to_lgl_x=to_x,
            to_lgl_u=to_u,
            a_mat=a_mat,
            p_mat=p_mat,
            n_eq=n_eq,
        )

    # -- defect of the nominal under a model error ---------------------------------------------
    def defect(self, grid: _Grid, error: ModelError | None) -> FloatArray:
        """``d_k`` (K, 9), scaled: ``f_plant(x*, u*) − f_model(x*, u*)`` of the ω rows."""
        out = np.zeros((grid.times.size, N_X))
        if error is None or not bool(error.trusted[0]):
            return out
        j_model = np.asarray(self.scenario.inertia, dtype=float)
        j_plant = j_model + error.delta_inertia[0]
        x = grid.x_nom
        w, h, q = x[:, OMEGA], x[:, MOMENTUM], x[:, QUATERNION]
        u = grid.u_nom[:, 0:3]
        w_orb = float(self.scenario.orbit_rate)

        def wdot(j: FloatArray, bias: FloatArray) -> FloatArray:
            c3 = attitude.dcm(q)[:, :, 2]
            jw = np.einsum("ij,kj->ki", j, w)
            jc = np.einsum("ij,kj->ki", j, c3)
            torque = -np.cross(w, jw + h) - u + 3.0 * w_orb**2 * np.cross(c3, jc) + bias
            return np.asarray(np.einsum("ij,kj->ki", np.linalg.inv(j), torque), dtype=float)

        diff = wdot(j_plant, error.bias_torque[0]) - wdot(j_model, np.zeros(3))
        out[:, 0:3] = diff * self.scales.time / self.scales.rate
        return out

    # -- the real-time call -------------------------------------------------------------------
    def correct(
        self,
        t_c: float,
        x_meas: ArrayLike,
        reference: ArrayLike | None = None,
        error: ModelError | None = None,
    ) -> BoundedPlan:
        """Plan from the measured ``[ω, h, q]`` at ``t_c`` (physical units).

        ``reference`` is the state the flight was expected to have at ``t_c``
        (default the nominal's; see :func:`zpm.correction.reference.expected_flight`),
        ``error`` the estimated model error fed into the dynamics.
        """
        started = time.perf_counter()
        x = _measured_state(x_meas)
        x_ref = self.nominal.state_at(t_c)[0]
        dx0 = _start_error(x_ref, x, reference, self.h_max, self._units)
        with _single_thread_blas():
            return self._solve(float(t_c), dx0, error, started)

    def correct_error(
        self, t_c: float, dx0: ArrayLike, error: ModelError | None = None
    ) -> BoundedPlan:
        """Plan for a given scaled reduced error ``δx_c`` (9 or 10 numbers; δa ignored)."""
        started = time.perf_counter()
        d = _given_error(dx0)
        with _single_thread_blas():
            return self._solve(float(t_c), d, error, started)

    def _solve(
        self, t_c: float, dx0: FloatArray, error: ModelError | None, started: float
    ) -> BoundedPlan:
        grid = self._grid(t_c)
        k = grid.times.size
        p, segs = grid.mesh.order, grid.mesh.segments
        hs = grid.mesh.half_lengths
        dk = self.defect(grid, error)
        b = np.zeros(grid.a_mat.shape[0])
        b[0:N_X] = dx0
        rhs = (hs[:, None, None] * dk[1:].reshape(segs, p, N_X)).ravel()
        b[N_X : N_X + rhs.size] = rhs
        hb = self.h_bound / self.scales.momentum
        cone_b = np.concatenate([np.full((k - 1, 1), hb), grid.h_nom[1:]], axis=1).ravel()
        b[grid.n_eq : grid.n_eq + 4 * (k - 1)] = cone_b
        trust = np.zeros((k - 1, 4))
        trust[:, 0] = self.attitude_limit
        b[grid.n_eq + 4 * (k - 1) : grid.n_eq + 8 * (k - 1)] = trust.ravel()
        q_vec = np.zeros(grid.a_mat.shape[1])
        q_vec[-1] = self.excess_weight
        cones = [
            clarabel.ZeroConeT(grid.n_eq),
            *[clarabel.SecondOrderConeT(4) for _ in range(2 * (k - 1))],
            clarabel.NonnegativeConeT(1),
        ]
        settings = clarabel.DefaultSettings()
        settings.verbose = False
        settings.max_threads = 1
        settings.direct_solve_method = "qdldl"
        # iterative refinement of each KKT solve: measured 25 % of the time for nothing the
        # collocation-residual check below (1e-6) would notice
        settings.iterative_refinement_enable = False
        settings.max_iter = 100
        settings.time_limit = math.inf if self.time_limit_s is None else self.time_limit_s
        solver = clarabel.DefaultSolver(grid.p_mat, q_vec, grid.a_mat, b, cones, settings)
        sol = solver.solve()
        status = str(sol.status)
        if "Solved" not in status or "Almost" in status:
            raise CorrectionError(
                f"bounded correction at t = {t_c:.1f} s: convex solver status {status}; not flown"
            )
        v = np.asarray(sol.x, dtype=float)
        dx = v[: k * N_X].reshape(k, N_X)
        du = v[k * N_X : -1].reshape(k - 1, N_U)
        # σ within the solver's tolerance of zero is zero: the bound is met
        sigma = float(v[-1]) if float(v[-1]) > 1e-7 * hb else 0.0
        eq = grid.a_mat[: grid.n_eq] @ v - b[: grid.n_eq]
        # relative to the boundary data, with a floor of 1e-3 scaled units (a zero error has
        # zero data; the solver leaves ~1e-12 absolute)
        residual = float(np.linalg.norm(eq) / max(float(np.linalg.norm(b[: grid.n_eq])), 1e-3))
        if not residual <= RESIDUAL_TOLERANCE or not np.all(np.isfinite(v)):
            raise CorrectionError(
                f"bounded correction at t = {t_c:.1f} s: collocation residual {residual:.1e}; "
                "not flown"
            )
        corr, node_momentum = self._assemble(grid, t_c, dx, du, residual, started)
        peak = float(node_momentum[1:].max())  # node 0 is the measurement, not the plan
        return BoundedPlan(
            correction=corr,
            node_momentum=node_momentum,
            planned_peak=peak,
            excess=sigma * self.scales.momentum,
            status=status,
            iterations=int(sol.iterations),
        )

    def _assemble(
        self,
        grid: _Grid,
        t_c: float,
        dx: FloatArray,
        du: FloatArray,
        residual: float,
        started: float,
        law: str = "bounded",
        exact_chart: bool = False,
    ) -> tuple[Correction, FloatArray]:
        """The plan on the LGL output mesh, and its |h| at its own (Radau) nodes.

        The attitude is ``q* + E(q*) δθ`` normalised (first order in δθ), or with
        ``exact_chart`` ``q* ⊗ δq(δθ)``, the exact inverse of ``δθ = 2·vec(q*⁻¹ ⊗ q)``
        (:func:`chart_quaternion`; the sequential convex planner's state).
        """
        sc = self.scales
        node_h = grid.x_nom[:, MOMENTUM] + dx[:, 3:6] * sc.momentum
        node_momentum = np.asarray(np.linalg.norm(node_h, axis=1), dtype=float)
        # einsum's own loops, not BLAS, here and below: a campaign sample must get the same
        # bits in any process and batch (BLAS sums in an order that depends on alignment)
        dx_l = np.einsum("ij,jk->ik", grid.to_lgl_x, dx)
        du_l = np.einsum("ij,jk->ik", grid.to_lgl_u, du)
        x_nom = grid.x_nom_lgl
        states = varied_states(
            x_nom, dx_l, sc, chart_quaternion if exact_chart else first_order_attitude
        )
        states[:, SLACK] = initial_slack(states[:, MOMENTUM], self.h_max)
        controls = grid.u_nom_lgl.copy()
        controls[:, 0:3] += du_l * sc.torque
        dx_full = np.concatenate(
            [dx_l, ((states[:, SLACK] - x_nom[:, SLACK]) / sc.momentum)[:, None]], axis=1
        )
        du_full = np.concatenate([du_l, np.zeros((du_l.shape[0], 1))], axis=1)
        corr = Correction(
            law=law,
            t_c=float(t_c),
            tf=float(self.nominal.tf),
            mesh=grid.mesh.spanning(float(t_c), float(self.nominal.tf)),
            times=grid.lgl_times,
            states=states,
            controls=controls,
            dx=dx_full,
            du=du_full,
            residual=residual,
            compute_time_s=time.perf_counter() - started,
        )
        return corr, node_momentum


def chart_quaternion(q_nominal: ArrayLike, theta: ArrayLike) -> FloatArray:
    """``q* ⊗ δq(θ)``, ``δq(θ) = [√(1 − |θ|²/4), θ/2]``: the attitude whose error is θ.

    The exact inverse of ``θ = 2·vec(q*⁻¹ ⊗ q)`` (docs/method.md §6) on rotations under
    180° from ``q*``; stacked ``(K, 4)``, ``(K, 3)``.
    """
    th = np.asarray(theta, dtype=float)
    s2 = 1.0 - 0.25 * np.einsum("...i,...i->...", th, th)
    if np.any(s2 < 0.0):
        raise CorrectionError("attitude deviation beyond 180 degrees of the nominal")
    dq = np.concatenate([np.sqrt(s2)[..., None], 0.5 * th], axis=-1)
    return attitude.multiply(q_nominal, dq)


def _matrix(value: ArrayLike, n: int, name: str, psd: bool = False, pd: bool = False) -> FloatArray:
    """A weight as an n×n symmetric matrix (scalar → multiple of I, vector → diagonal)."""
    m = np.asarray(value, dtype=float)
    if m.ndim == 0:
        m = float(m) * np.eye(n)
    elif m.ndim == 1 and m.size == n:
        m = np.diag(m)
    if m.shape != (n, n) or not np.all(np.isfinite(m)):
        raise CorrectionError(f"{name} must be a finite number, {n} numbers or an {n}x{n} matrix")
    if not np.allclose(m, m.T, rtol=1e-12, atol=0.0):
        raise CorrectionError(f"{name} must be symmetric")
    eig = np.linalg.eigvalsh(m)
    if psd and eig.min() < -1e-12 * max(1.0, float(np.abs(m).max())):
        raise CorrectionError(f"{name} must be positive semidefinite")
    if pd and eig.min() <= 0.0:
        raise CorrectionError(f"{name} must be positive definite")
    return np.array(m)
