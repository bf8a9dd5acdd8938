"""The functions IPOPT evaluates for the LGL NLP of :mod:`zpm.nominal.transcription`.

The NLP's constraints are ``g = A z + g_nl(z, p)``: ``A z`` the collocation
sums ``Σ_l D_jl x_l`` (and ``ξ_s ℓ'(τ_j)`` on a mesh), linear with constant
coefficients, and ``g_nl`` the node functions (``−(h_s/2) f``, path rows)
plus the boundary and free rows.  Every nonlinear term of the NLP is a node
function of one node's ``w_k = (x_k, u_k)`` and the free parameters ``v``,
or a boundary/free function of ``x_0``, ``x_K`` and ``v``.  So:

* ``∂g/∂z = A + ∂g_nl/∂z``, and ``∂g_nl/∂z`` is assembled from the Jacobian
  of the node functions at each node (one small SX function, mapped over the
  nodes), scaled by ``−h_s/2`` for each segment that holds the node;
* ``∇²L`` (CasADi's Lagrangian ``σ f + λᵀ g``) is assembled from each node's
  Hessian of ``σ W_k (T/2) L + λ̃_kᵀ f + μ_kᵀ g_path``, whose dynamics
  multiplier ``λ̃_k = −Σ_s (h_s/2) Λ_j^(s)`` collects the defect multipliers of
  every segment holding node ``k``, plus the boundary and free terms;
  ``A z`` adds nothing to it;
* the cost, ``g`` and ``∇f`` are MX graphs over the mapped node functions
  (``∇f`` by CasADi's reverse mode: one direction through the map).

Each block's entries reach their place in the global pattern by one gather;
entries that land on one place (a free variable's Hessian entry from every
node, a boundary term on a node's block) are added by one constant sparse
product, and ``A`` is added to ``∂g_nl/∂z`` as a sparse sum.  Nothing is
expanded over the nodes: the functions hold one copy of each node derivative,
so they build in tens of milliseconds where differentiating the whole NLP at
once (one directional derivative per node and variable, because ``D`` couples
every node of a segment) and expanding it to SX took about a second on 12A.1.
They evaluate about as fast as that expansion (13A.1, ten segments: the
Jacobian 10 % faster, the Hessian 8 % slower, measured per call).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from functools import lru_cache
from typing import TYPE_CHECKING, Any

import casadi as ca
import numpy as np
import threadpoolctl
from numpy.typing import NDArray

from zpm.lgl import lgl
from zpm.types import FloatArray

if TYPE_CHECKING:
    from zpm.lgl import Mesh
    from zpm.nominal.ocp import OCP

IntArray = NDArray[np.int64]

#: IPOPT's settings for every NLP of zpm (torque level and command level): tight
#: tolerances, since the costates are read from the multipliers (docs/method.md §5.5).
IPOPT_OPTIONS: dict[str, Any] = {
    "print_level": 0,
    "sb": "yes",
    "tol": 1e-10,
    "acceptable_tol": 1e-8,
    "acceptable_iter": 5,
    "max_iter": 500,
    "mu_strategy": "adaptive",
}
#: Added for a warm start from a previous solution's primal and dual point.
IPOPT_WARM: dict[str, Any] = {
    "warm_start_init_point": "yes",
    "warm_start_bound_push": 1e-9,
    "warm_start_slack_bound_push": 1e-9,
    "warm_start_mult_bound_push": 1e-9,
    "mu_init": 1e-6,
}


@dataclass(frozen=True)
class NLPFunctions:
    """What IPOPT evaluates: the oracle ``(x, p) → (f, g)`` and its derivatives.

    These are what :mod:`zpm.nominal.cache` keeps; every IPOPT instance of a
    transcription is made from them (CasADi's ``grad_f``, ``jac_g`` and
    ``hess_lag`` options), so none differentiates the NLP again.
    """

    oracle: ca.Function
    grad_f: ca.Function
    jac_g: ca.Function
    hess_lag: ca.Function

    def as_list(self) -> list[ca.Function]:
        """The four functions, in the order :mod:`zpm.nominal.cache` stores them."""
        return [self.oracle, self.grad_f, self.jac_g, self.hess_lag]

    @classmethod
    def checked(
        cls, functions: list[ca.Function], n_x: int, n_p: int, n_g: int
    ) -> NLPFunctions | None:
        """``functions`` (as from :meth:`as_list`) if their names and shapes fit this NLP.

        ``None`` otherwise: the caller builds the functions instead.
        """
        expected = [  # name, number of inputs, output shapes, in the order of as_list
            ("nlp", 2, [(1, 1), (n_g, 1)]),
            ("nlp_grad_f", 2, [(1, 1), (n_x, 1)]),
            ("nlp_jac_g", 2, [(n_g, 1), (n_g, n_x)]),
            ("nlp_hess_l", 4, [(n_x, n_x)]),
        ]
        if len(functions) != len(expected):
            return None
        for fn, (name, n_in, shapes) in zip(functions, expected, strict=True):
            if (
                fn.name() != name
                or fn.n_in() != n_in
                or [fn.size_out(i) for i in range(fn.n_out())] != shapes
                or fn.size_in(0) != (n_x, 1)
                or fn.size_in(1) != (n_p, 1)
            ):
                return None
        return cls(*functions)


def ipopt_solver(
    name: str,
    functions: tuple[ca.Function, ca.Function, ca.Function, ca.Function],
    ipopt: dict[str, Any],
    max_iter: int | None = None,
    max_wall_time_s: float | None = None,
) -> ca.Function:
    """IPOPT on the NLP of ``functions`` (oracle, grad_f, jac_g, hess_lag), with the caps.

    Every instance built on the same functions shares them: a new one costs milliseconds.
    """
    options = dict(ipopt)
    if max_iter is not None:
        options["max_iter"] = int(max_iter)
    if max_wall_time_s is not None:
        options["max_wall_time"] = float(max_wall_time_s)
    oracle, grad_f, jac_g, hess_lag = functions
    opts: dict[str, Any] = {
        "ipopt": options,
        "print_time": False,
        "error_on_fail": False,
        "grad_f": grad_f,
        "jac_g": jac_g,
        "hess_lag": hess_lag,
        # the parameters' multipliers are not used; without them CasADi needs no
        # extra gradient function (f, g, the multipliers come from IPOPT)
        "calc_lam_p": False,
        "no_nlp_grad": True,
    }
    solver = ca.nlpsol(name, "ipopt", oracle, opts)
    _one_thread_for_casadi_blas()  # after nlpsol: IPOPT's plugin has loaded CasADi's BLAS
    return solver


class _CasadiOpenBLAS(threadpoolctl.OpenBLASController):
    """CasADi's own OpenBLAS, which its MUMPS factorises IPOPT's KKT systems with."""

    internal_api = "casadi-openblas"
    filename_prefixes = ("libcasadi-tp-openblas",)


#: Environment variables by which a user sets BLAS threads; zpm then leaves them alone.
BLAS_THREAD_VARIABLES = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS")


@lru_cache(maxsize=1)
def _one_thread_for_casadi_blas() -> None:
    """Run CasADi's BLAS on one thread, once per process, unless the user chose a number.

    zpm's KKT systems (up to about 2,500 rows, 13A.1) gain no wall time from a second
    BLAS thread, which spins and doubles the CPU a solve takes (13A.1 at order 100:
    0.60 s wall either way, 1.25 s against 0.61 s CPU; docs/nominal.md "Threads"), CPU
    that the other workers of a campaign or a test run need.
    """
    if any(name in os.environ for name in BLAS_THREAD_VARIABLES):
        return
    threadpoolctl.register(_CasadiOpenBLAS)
    controller = threadpoolctl.ThreadpoolController().select(internal_api="casadi-openblas")
    controller.limit(limits=1)


def node_polynomial_slopes(order: int) -> FloatArray:
    """``ℓ'(τ_j)`` at the LGL nodes for ``ℓ(τ) = Π_i (τ − τ_i)``, which vanishes at every node.

    ``ℓ'(τ_j) = Π_{i ≠ j} (τ_j − τ_i)``.
    """
    tau = np.asarray(lgl(order).tau)
    diff = tau[:, None] - tau[None, :]
    np.fill_diagonal(diff, 1.0)
    return np.prod(diff, axis=1)


class _Scatter:
    """Entries ``(row, col, value)`` of a sparse matrix, summed where they coincide."""

    def __init__(self, shape: tuple[int, int]) -> None:
        self.shape = shape
        self._rows: list[IntArray] = []
        self._cols: list[IntArray] = []
        self._values: list[ca.MX] = []

    def add(self, rows: IntArray, cols: IntArray, values: ca.MX | ca.DM) -> None:
        """Entries at ``rows``, ``cols`` with the values ``values`` (a column, one per entry)."""
        rows, cols = np.asarray(rows, dtype=np.int64), np.asarray(cols, dtype=np.int64)
        if rows.size == 0:
            return
        if rows.shape != cols.shape or values.numel() != rows.size:
            raise ValueError(f"{rows.size} rows, {cols.size} columns and {values.numel()} values")
        self._rows.append(rows)
        self._cols.append(cols)
        self._values.append(ca.vec(ca.MX(values) if isinstance(values, ca.DM) else values))

    def matrix(self) -> ca.MX:
        """The matrix: the CCS pattern of the distinct places, coinciding entries added."""
        n_row, n_col = self.shape
        if not self._rows:
            return ca.MX(n_row, n_col)
        rows, cols = np.concatenate(self._rows), np.concatenate(self._cols)
        flat = cols * n_row + rows  # column-major place: CasADi's nonzero order
        places, first, slot = np.unique(flat, return_index=True, return_inverse=True)
        colind = np.searchsorted(places // n_row, np.arange(n_col + 1))
        pattern = ca.Sparsity(n_row, n_col, colind.tolist(), (places % n_row).tolist())
        entries = ca.vertcat(*self._values)
        values = entries.nz[first.tolist()]  # one gather: each place's first entry
        extra = np.setdiff1d(np.arange(flat.size), first)
        if extra.size:  # the others add to it (one constant sparse product)
            add = ca.Sparsity.triplet(places.size, flat.size, slot[extra].tolist(), extra.tolist())
            values = values + ca.mtimes(ca.DM(add, 1.0), entries)
        return ca.sparsity_cast(ca.densify(values), pattern)


def _triplets(sp: ca.Sparsity) -> tuple[IntArray, IntArray]:
    rows, cols = sp.get_triplet()
    return np.asarray(rows, dtype=np.int64), np.asarray(cols, dtype=np.int64)


class _Index:
    """Where the decision variables and constraint rows of the NLP sit.

    ``z = [vec X (n·K), vec U (m·K), vec Ξ (n·S on a mesh), v]`` and
    ``g = [defects of each segment, path rows (n_path·K), b0, bN, free rows]``,
    the layout :class:`zpm.nominal.transcription.Transcription` reads its
    results and bounds in (it checks the built functions' shapes against its own).
    """

    def __init__(self, ocp: OCP, grid: Mesh) -> None:
        n, m, k = ocp.n_states, ocp.n_controls, grid.size
        self.n, self.m, self.k = n, m, k
        self.n_free = ocp.n_free
        self.n_path = ocp.n_path
        self.mesh = grid
        self.orders = tuple(int(o) for o in grid.orders)
        self.offsets = tuple(grid.offsets)  # first node of each segment
        self.single = grid.segments == 1
        #: first defect row of each segment
        sizes = [n * (o + 1) for o in self.orders]
        self.defect_rows = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
        self.n_defects = int(self.defect_rows[-1])
        self.path_row = self.n_defects
        self.b0_row = self.path_row + self.n_path * k
        self.bn_row = self.b0_row + int(ocp.initial.numel_out(0))
        self.free_row = self.bn_row + int(ocp.terminal.numel_out(0))
        n_free_rows = ocp.free_constraint.numel_out(0) if ocp.free_constraint is not None else 0
        self.n_g = self.free_row + int(n_free_rows)
        self.xi_col = (n + m) * k
        self.free_col = self.xi_col + (0 if self.single else n * grid.segments)
        self.n_x = self.free_col + self.n_free
        self.n_p = ocp.n_params - ocp.n_free + 1  # the problem's parameters and T/2

    def node_columns(self, node: IntArray, local: IntArray) -> IntArray:
        """Columns of ``(x_k, u_k, v)`` component ``local`` (node-function order) at ``node``."""
        n, m, k = self.n, self.m, self.k
        return np.where(
            local < n,
            node * n + local,
            np.where(local < n + m, n * k + node * m + (local - n), self.free_col + local - n - m),
        )

    def segment_scale(self, s: int) -> float:
        """``(h_s/2) / (T/2)``: the segment's share of the horizon (1 on a single segment)."""
        if self.single:
            return 1.0
        return float(self.mesh.breaks[s + 1] - self.mesh.breaks[s])

    def unit_weights(self) -> FloatArray:
        """Composite quadrature weights ``W_k`` for a horizon of length 2."""
        if self.single:
            return np.asarray(lgl(self.mesh.orders[0]).weights, dtype=float)
        return np.asarray(self.mesh.weights(0.0, 2.0), dtype=float)


def collocation_matrix(index: _Index) -> ca.DM:
    """``A``: the collocation sums ``Σ_l D_jl x_l + ξ_s ℓ'(τ_j)`` of every defect row."""
    n = index.n
    rows, cols, vals = [], [], []
    states = np.arange(n)
    for s, order_s in enumerate(index.orders):
        a = index.offsets[s]
        d = np.asarray(lgl(order_s).diff, dtype=float)
        j, col_node = np.meshgrid(np.arange(order_s + 1), np.arange(order_s + 1), indexing="ij")
        # row (s, j, i), column x_{a+l, i}: D_jl
        r = index.defect_rows[s] + j[..., None] * n + states
        c = (a + col_node)[..., None] * n + states
        rows.append(r.ravel())
        cols.append(c.ravel())
        vals.append(np.broadcast_to(d[..., None], r.shape).ravel())
        if not index.single:  # column ξ_{s, i}: ℓ'(τ_j)
            slopes = node_polynomial_slopes(order_s)
            jj = np.arange(order_s + 1)[:, None]
            rows.append((index.defect_rows[s] + jj * n + states).ravel())
            cols.append(np.broadcast_to(index.xi_col + s * n + states, (order_s + 1, n)).ravel())
            vals.append(np.broadcast_to(slopes[:, None], (order_s + 1, n)).ravel())
    r_all, c_all, v_all = np.concatenate(rows), np.concatenate(cols), np.concatenate(vals)
    return ca.DM(
        ca.Sparsity.triplet(index.n_g, index.n_x, r_all.tolist(), c_all.tolist()),
        v_all[np.lexsort((r_all, c_all))],
    )


def build(ocp: OCP, grid: Mesh) -> NLPFunctions:
    """The oracle, gradient, Jacobian and Hessian of the NLP of ``ocp`` on ``grid``.

    See the module docstring.
    """
    return _Builder(ocp, grid).functions()


@dataclass(frozen=True)
class _NodeFunctions:
    """SX functions of one node ``(x, u, p_in, v)``, and of the boundary and free rows.

    ``y = (x, u, v)`` are the variables a node function depends on.
    """

    cost: ca.Function  # L
    cost_gradient: ca.Function  # (L, ∇_y L)
    constraints: ca.Function  # (f, g_path)
    jacobian: ca.Function  # (f, g_path, ∂f/∂y, ∂g_path/∂y)
    hessian: ca.Function  # triu ∇²_yy (σ L + λᵀ f + μᵀ g_path); inputs (x, u, p_in, v, λ, μ, σ)
    initial: ca.Function  # (∂b0/∂(x, v), triu ∇²_(x,v) νᵀ b0); inputs (x, p_in, v, ν)
    terminal: ca.Function  # the same for bN
    free: ca.Function  # (∂c/∂v, triu ∇²_vv (σ J_v + νᵀ c), ∇_v J_v); inputs (v, p_in, ν, σ)


def _node_functions(ocp: OCP) -> _NodeFunctions:
    n, m, nv = ocp.n_states, ocp.n_controls, ocp.n_free
    x = ca.SX.sym("x", n)
    u = ca.SX.sym("u", m)
    p_in = ca.SX.sym("p", ocp.n_params - nv)
    v = ca.SX.sym("v", nv)
    p = ca.vertcat(p_in, v)
    y = ca.vertcat(x, u, v)
    f = ocp.dynamics(x, u, p)
    cost = ocp.running_cost(x, u, p)
    path = ocp.path(x, u, p) if ocp.path is not None else ca.SX(0, 1)
    lam = ca.SX.sym("lam", n)
    mu = ca.SX.sym("mu", path.numel())
    sigma = ca.SX.sym("sigma")
    lagrangian = sigma * cost + ca.dot(lam, f) + ca.dot(mu, path)
    inputs = [x, u, p_in, v]

    def boundary(fn: ca.Function) -> ca.Function:
        b = fn(x, p)
        nu = ca.SX.sym("nu", b.numel())
        xv = ca.vertcat(x, v)
        hess = ca.triu(ca.hessian(ca.dot(nu, b), xv)[0])
        return ca.Function(fn.name() + "_derivatives", [x, p_in, v, nu], [ca.jacobian(b, xv), hess])

    c = ocp.free_constraint(v, p_in) if ocp.free_constraint is not None else ca.SX(0, 1)
    cost_v = ocp.free_cost(v, p_in) if ocp.free_cost is not None else ca.SX(0)
    nu = ca.SX.sym("nu", c.numel())
    return _NodeFunctions(
        cost=ca.Function("node_cost", inputs, [cost]),
        cost_gradient=ca.Function("node_cost_gradient", inputs, [cost, ca.gradient(cost, y)]),
        constraints=ca.Function("node_constraints", inputs, [f, path]),
        jacobian=ca.Function(
            "node_jacobian", inputs, [f, path, ca.jacobian(f, y), ca.jacobian(path, y)]
        ),
        hessian=ca.Function(
            "node_hessian", [*inputs, lam, mu, sigma], [ca.triu(ca.hessian(lagrangian, y)[0])]
        ),
        initial=boundary(ocp.initial),
        terminal=boundary(ocp.terminal),
        free=ca.Function(
            "free_derivatives",
            [v, p_in, nu, sigma],
            [
                ca.jacobian(c, v),
                ca.triu(ca.hessian(sigma * cost_v + ca.dot(nu, c), v)[0]),
                ca.gradient(cost_v, v),
            ],
        ),
    )


class _Builder:
    """The MX graphs of the NLP's functions over the mapped node functions."""

    def __init__(self, ocp: OCP, grid: Mesh) -> None:
        self.ocp = ocp
        self.ix = ix = _Index(ocp, grid)
        self.node = _node_functions(ocp)
        n, m, k = ix.n, ix.m, ix.k
        self.z = z = ca.MX.sym("x", ix.n_x)
        self.p = p = ca.MX.sym("p", ix.n_p)
        self.x = ca.reshape(z[: n * k], n, k)
        self.u = ca.reshape(z[n * k : (n + m) * k], m, k)
        self.v = _column(z, ix.free_col, ix.n_x)
        self.p_in = _column(p, 0, ix.n_p - 1)
        self.half_t = p[ix.n_p - 1]
        self.p_node = ca.vertcat(self.p_in, self.v)
        self.node_args = (self.x, self.u, ca.repmat(self.p_in, 1, k), ca.repmat(self.v, 1, k))
        self.weights = ca.DM(ix.unit_weights()).T  # 1 × K
        self.scales = [ix.segment_scale(s) for s in range(len(ix.orders))]
        # one constant node, shared by g and ∂g/∂z (and stored once in the cache)
        self.collocation = ca.MX(collocation_matrix(ix))

    def functions(self) -> NLPFunctions:
        z, p = self.z, self.p
        lam_f = ca.MX.sym("lam_f")
        lam_g = ca.MX.sym("lam_g", self.ix.n_g)
        g, jac = self.jacobian()
        cost, grad = self.cost_gradient()
        names_x, names_l = ["x", "p"], ["x", "p", "lam_f", "lam_g"]
        return NLPFunctions(
            oracle=ca.Function(
                "nlp", [z, p], [self.cost(), self.constraints()], names_x, ["f", "g"]
            ),
            grad_f=ca.Function("nlp_grad_f", [z, p], [cost, grad], names_x, ["f", "grad_f_x"]),
            jac_g=ca.Function("nlp_jac_g", [z, p], [g, jac], names_x, ["g", "jac_g_x"]),
            hess_lag=ca.Function(
                "nlp_hess_l",
                [z, p, lam_f, lam_g],
                [self.hessian(lam_f, lam_g)],
                names_l,
                ["triu_hess_gamma_x_x"],
            ),
        )

    def _free_cost(self) -> ca.MX:
        ocp = self.ocp
        return ocp.free_cost(self.v, self.p_in) if ocp.free_cost is not None else ca.MX(0)

    def cost(self) -> ca.MX:
        """``(T/2) Σ_k W_k L_k + J_v``."""
        l_all = self.node.cost.map(self.ix.k)(*self.node_args)
        return self.half_t * ca.mtimes(l_all, self.weights.T) + self._free_cost()

    def cost_gradient(self) -> tuple[ca.MX, ca.MX]:
        """The cost and its (dense) gradient in ``z``."""
        ix = self.ix
        l_all, dl_all = self.node.cost_gradient.map(ix.k)(*self.node_args)
        cost = self.half_t * ca.mtimes(l_all, self.weights.T) + self._free_cost()
        ny = ix.n + ix.m + ix.n_free
        grad = _Scatter((ix.n_x, 1))
        nodes = np.arange(ix.k)[:, None]
        local = np.arange(ny)
        weighted = self.half_t * dl_all * ca.repmat(self.weights, ny, 1)  # ny × K
        grad.add(
            ix.node_columns(nodes, local).ravel(), np.zeros(ny * ix.k, dtype=np.int64), weighted
        )
        if ix.n_free:
            grad.add(
                ix.free_col + np.arange(ix.n_free),
                np.zeros(ix.n_free, dtype=np.int64),
                self._free_terms()[2],
            )
        return cost, ca.densify(grad.matrix())

    def _rows(self, f_all: ca.MX, path_all: ca.MX) -> ca.MX:
        """``g`` from the node values ``f``, ``g_path`` at every node."""
        ix, x, k = self.ix, self.x, self.ix.k
        parts = []
        for s, order_s in enumerate(ix.orders):
            a = ix.offsets[s]
            parts.append(ca.vec(-(self.half_t * self.scales[s]) * f_all[:, a : a + order_s + 1]))
        parts.append(ca.vec(path_all))
        parts += [
            self.ocp.initial(x[:, 0], self.p_node),
            self.ocp.terminal(x[:, k - 1], self.p_node),
        ]
        if self.ocp.free_constraint is not None:
            parts.append(self.ocp.free_constraint(self.v, self.p_in))
        return ca.mtimes(self.collocation, self.z) + ca.vertcat(*parts)

    def constraints(self) -> ca.MX:
        f_all, path_all = self.node.constraints.map(self.ix.k)(*self.node_args)
        return self._rows(f_all, path_all)

    def _free_terms(self, nu: ca.MX | None = None, sigma: ca.MX | float = 0.0) -> list[ca.MX]:
        fn = self.node.free
        nu = ca.MX(fn.size1_in(2), 1) if nu is None else nu
        return fn.call([self.v, self.p_in, nu, sigma])

    def jacobian(self) -> tuple[ca.MX, ca.MX]:
        """``g`` and ``A + ∂g_nl/∂z`` (see the module docstring)."""
        ix, node, x, k, n = self.ix, self.node, self.x, self.ix.k, self.ix.n
        f_all, path_all, jf_all, jg_all = node.jacobian.map(k)(*self.node_args)
        out = _Scatter((ix.n_g, ix.n_x))
        rf, cf = _triplets(node.jacobian.sparsity_out(2))
        for s, order_s in enumerate(ix.orders):
            a = ix.offsets[s]
            local = np.arange(order_s + 1)[:, None]
            values = jf_all.nz[a * rf.size : (a + order_s + 1) * rf.size]
            out.add(
                (ix.defect_rows[s] + local * n + rf).ravel(),
                ix.node_columns(a + local, cf).ravel(),
                -(self.half_t * self.scales[s]) * values,
            )
        rg, cg = _triplets(node.jacobian.sparsity_out(3))
        nodes = np.arange(k)[:, None]
        out.add(
            (ix.path_row + nodes * ix.n_path + rg).ravel(),
            ix.node_columns(nodes, cg).ravel(),
            jg_all.nz[:],
        )
        for fn, row, at in ((node.initial, ix.b0_row, 0), (node.terminal, ix.bn_row, k - 1)):
            jb = fn.call([x[:, at], self.p_in, self.v, ca.MX(fn.size1_in(3), 1)])[0]
            rb, cb = _triplets(fn.sparsity_out(0))
            out.add(row + rb, ix.node_columns(np.full(cb.shape, at), _xv_local(cb, ix)), jb.nz[:])
        if ix.n_free:
            rc, cc = _triplets(node.free.sparsity_out(0))
            out.add(ix.free_row + rc, ix.free_col + cc, self._free_terms()[0].nz[:])
        return self._rows(f_all, path_all), self.collocation + out.matrix()

    def hessian(self, lam_f: ca.MX, lam_g: ca.MX) -> ca.MX:
        """``triu ∇²(σ f + λᵀ g)`` (see the module docstring)."""
        ix, node, x, k, n = self.ix, self.node, self.x, self.ix.k, self.ix.n
        lam_nodes = ca.reshape(
            self.half_t * ca.mtimes(_defect_collector(ix, self.scales), lam_g[: ix.n_defects]),
            n,
            k,
        )
        mu = ca.reshape(_column(lam_g, ix.path_row, ix.b0_row), ix.n_path, k)
        sigma = (lam_f * self.half_t) * self.weights
        h_all = node.hessian.map(k)(*self.node_args, lam_nodes, mu, sigma)
        out = _Scatter((ix.n_x, ix.n_x))
        rh, ch = _triplets(node.hessian.sparsity_out(0))
        nodes = np.arange(k)[:, None]
        out.add(ix.node_columns(nodes, rh).ravel(), ix.node_columns(nodes, ch).ravel(), h_all.nz[:])
        for fn, row, at in ((node.initial, ix.b0_row, 0), (node.terminal, ix.bn_row, k - 1)):
            nu = _column(lam_g, row, row + fn.size1_in(3))
            hb = fn.call([x[:, at], self.p_in, self.v, nu])[1]
            rb, cb = _triplets(fn.sparsity_out(1))
            at_nodes = np.full(rb.shape, at)
            out.add(
                ix.node_columns(at_nodes, _xv_local(rb, ix)),
                ix.node_columns(at_nodes, _xv_local(cb, ix)),
                hb.nz[:],
            )
        if ix.n_free:
            nu = _column(lam_g, ix.free_row, ix.free_row + node.free.size1_in(2))
            rc, cc = _triplets(node.free.sparsity_out(1))
            out.add(ix.free_col + rc, ix.free_col + cc, self._free_terms(nu, lam_f)[1].nz[:])
        return out.matrix()


def _column(vector: ca.MX, start: int, stop: int) -> ca.MX:
    """Entries ``start:stop`` of an MX column as a column (CasADi makes an empty slice 1×0)."""
    return vector[start:stop] if stop > start else ca.MX(0, 1)


def _xv_local(cols: IntArray, ix: _Index) -> IntArray:
    """Local ``(x, v)`` columns of a boundary function in node-function ``(x, u, v)`` order."""
    return np.where(cols < ix.n, cols, cols + ix.m)


def _defect_collector(ix: _Index, scales: list[float]) -> ca.DM:
    """``C`` with ``λ̃ = (T/2) C Λ``.

    ``λ̃_k = −Σ_s (h_s/2)/(T/2) Λ_j^(s)`` over the segments ``s`` that hold node ``k``.
    """
    n = ix.n
    rows, cols, vals = [], [], []
    for s, order_s in enumerate(ix.orders):
        idx = np.arange((order_s + 1) * n)
        rows.append(ix.offsets[s] * n + idx)
        cols.append(ix.defect_rows[s] + idx)
        vals.append(np.full(idx.size, -scales[s]))
    r_all, c_all, v_all = np.concatenate(rows), np.concatenate(cols), np.concatenate(vals)
    return ca.DM(
        ca.Sparsity.triplet(n * ix.k, ix.n_defects, r_all.tolist(), c_all.tolist()),
        v_all[np.lexsort((r_all, c_all))],
    )
