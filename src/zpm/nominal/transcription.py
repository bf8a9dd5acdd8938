"""Legendre pseudospectral transcription of a fixed-time optimal control problem (method.md §5.3).

A problem is given as CasADi functions of one node's state ``x`` (n),
control ``u`` (m) and a parameter vector ``p``:

* ``dynamics(x, u, p) -> f``: the right-hand side in the problem's own time;
* ``running_cost(x, u, p) -> L``;
* optional ``path(x, u, p) -> g`` with bounds, imposed at every node;
* ``initial(x0, p)`` and ``terminal(xN, p)``: boundary equalities ``= 0``.

At the LGL nodes of ``[t_a, t_b]`` (``T = t_b − t_a`` a parameter) the
NLP is

    minimise   (T/2) Σ_k w_k L(x_k, u_k)
    subject to c_k = Σ_l D_kl x_l − (T/2) f(x_k, u_k) = 0        (N1)
               path bounds at every node, boundary equalities.

CasADi's Lagrangian is ``J_N + λ_gᵀ g``, the convention of docs/method.md §5.5, so the
costates and path multipliers of the continuous problem follow from the
defect and path multipliers ``Λ_k``, ``M_k`` by the covector mapping (H2):

    λ_k = −Λ_k / w_k,      μ_k = 2 M_k / (T w_k).

One :class:`Transcription` is built per problem structure and order ``N``
and solved many times with different parameters (the NLP is parametric),
cold or warm started.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np

from zpm.errors import ZpmError
from zpm.lgl import Mesh, lgl, mesh
from zpm.types import FloatArray

_IPOPT_COMMON: dict[str, Any] = {
    "print_level": 0,
    "sb": "yes",
    "tol": 1e-10,
    "acceptable_tol": 1e-8,
    "acceptable_iter": 5,
    "max_iter": 500,
    "mu_strategy": "adaptive",
}
_IPOPT_WARM: dict[str, Any] = {
    "warm_start_init_point": "yes",
    "warm_start_bound_push": 1e-9,
    "warm_start_slack_bound_push": 1e-9,
    "warm_start_mult_bound_push": 1e-9,
    "mu_init": 1e-6,
}


class ConvergenceError(ZpmError, RuntimeError):
    """The NLP solver did not converge; carries its status and statistics.

    ``condition`` is set when the solver reported success but its result
    breaks a condition of the problem it claims to solve (see
    :mod:`zpm.nominal.verify`); it names that condition.
    """

    def __init__(
        self,
        status: str,
        iterations: int,
        message: str | None = None,
        condition: str | None = None,
    ) -> None:
        self.status = status
        self.iterations = iterations
        self.condition = condition
        if message is None and condition is not None:
            message = (
                f"NLP solver reported {status} after {iterations} iterations, "
                f"but the result violates {condition}"
            )
        elif message is None:
            message = f"NLP solver did not converge: {status} after {iterations} iterations"
        super().__init__(message)


@dataclass(frozen=True)
class OCP:
    """Structure of a fixed-time optimal control problem (see module docstring).

    ``path_lower`` / ``path_upper`` are the bounds of ``path`` (equal for an
    equality; ``-inf`` for a one-sided inequality).
    """

    n_states: int
    n_controls: int
    n_params: int
    dynamics: ca.Function
    running_cost: ca.Function
    initial: ca.Function
    terminal: ca.Function
    path: ca.Function | None = None
    path_lower: tuple[float, ...] = ()
    path_upper: tuple[float, ...] = ()
    #: free static parameters ``v`` (decision variables, not functions of time):
    #: the node functions then receive ``[p; v]``; ``free_cost(v, p)`` is added to
    #: the objective and ``free_constraint(v, p)`` bounded by ``free_lower/upper``
    n_free: int = 0
    free_cost: ca.Function | None = None
    free_constraint: ca.Function | None = None
    free_lower: tuple[float, ...] = ()
    free_upper: tuple[float, ...] = ()

    @property
    def n_path(self) -> int:
        return 0 if self.path is None else int(self.path.size1_out(0))


@dataclass(frozen=True)
class NLPResult:
    """Raw discrete solution on the LGL mesh, in the problem's own units.

    ``states`` is ``(K, n)``, ``controls`` ``(K, m)`` at the ``K`` distinct
    nodes; ``costates`` ``(K, n)`` and ``path_multipliers`` ``(K, n_path)``
    are the covector estimates (H2), (H2m); ``nu_initial`` / ``nu_terminal``
    the boundary multipliers; ``multipliers`` the full NLP dual vector (for
    warm starts); ``segment_costates`` each segment's own (H2) values
    ``−Λ^(s)/w^(s)`` on its ``N_s + 1`` nodes (they differ at a junction by
    the discretisation error; see ``docs/nominal.md``).
    """

    mesh: Mesh
    duration: float
    states: FloatArray
    controls: FloatArray
    costates: FloatArray
    path_multipliers: FloatArray
    nu_initial: FloatArray
    nu_terminal: FloatArray
    cost: float
    status: str
    success: bool
    iterations: int
    solve_time_s: float
    primal: FloatArray
    multipliers: FloatArray
    bound_multipliers: FloatArray
    segment_costates: tuple[FloatArray, ...] = ()
    free: FloatArray = field(default_factory=lambda: np.zeros(0))


def node_polynomial_slopes(order: int) -> FloatArray:
    """``ℓ'(τ_j)`` at the LGL nodes for ``ℓ(τ) = Π_i (τ − τ_i)``, which vanishes at every node.

    ``ℓ'(τ_j) = Π_{i ≠ j} (τ_j − τ_i)``.
    """
    tau = np.asarray(lgl(order).tau)
    diff = tau[:, None] - tau[None, :]
    np.fill_diagonal(diff, 1.0)
    return np.prod(diff, axis=1)


class Transcription:
    """The parametric LGL NLP of an :class:`OCP` on a mesh, with its IPOPT solvers.

    ``grid`` is an LGL order ``N`` (one segment, the NLP of the module
    docstring) or a multi-segment :class:`zpm.lgl.Mesh`.  On a mesh, segment
    ``s`` of length ``h_s`` collocates (N1) with its own differentiation
    matrix and time scale ``h_s/2``; neighbouring segments share the junction
    node (state and control), so both segments' collocation rows hold there
    and the state is continuous by construction.  The cost is the composite
    quadrature ``Σ_k W_k L_k``, the path constraint is imposed once per
    distinct node, and the covector mapping becomes, at every distinct node
    ``k`` (``W_k = Σ_s (h_s/2) w_j^(s)`` over the segments that hold it),

        λ_k = −Σ_s (h_s/2) Λ_j^(s) / W_k,      μ_k = M_k / W_k,        (H2m)

    which is (H2) inside a segment and, at a junction, the combination of
    both segments' defect multipliers derived in ``docs/nominal.md``: the
    only one that makes ``H_u = 0`` there.  The Jacobian is block sparse:
    each segment's rows touch only its own nodes.

    Each segment's state is ``x(τ) = Σ_j x_j ℓ_j(τ) + ξ_s ℓ(τ)`` with
    ``ℓ = Π_j (τ − τ_j)`` (zero at every node): one more, non-collocated
    coefficient ``ξ_s`` per segment and state (Zou & Jiang 2025, "augmented"
    LGL, equivalent to the integral form).  The node values, the control
    rows and the maps above are unchanged; stationarity in ``ξ_s`` adds
    ``Σ_j ℓ'(τ_j) Λ_j^(s) = 0``, which removes the null space of the LGL
    costate system (Garg et al. 2010) that otherwise lets the costates
    oscillate node to node near a junction.  The single segment keeps the
    plain LGL transcription (bit for bit).
    """

    def __init__(
        self, ocp: OCP, order: int | Mesh, ipopt_options: dict[str, Any] | None = None
    ) -> None:
        t_build = time.perf_counter()
        self.ocp = ocp
        self.mesh = order if isinstance(order, Mesh) else mesh(order)
        self.grid = lgl(self.mesh.orders[0]) if self.mesh.segments == 1 else None
        self._n_aug = 0
        n, m, k = ocp.n_states, ocp.n_controls, self.mesh.size
        self._shape = (n, m, k)
        x = ca.MX.sym("X", n, k)
        u = ca.MX.sym("U", m, k)
        p_in = ca.MX.sym("p", ocp.n_params - ocp.n_free)
        v = ca.MX.sym("v", ocp.n_free)
        p = ca.vertcat(p_in, v) if ocp.n_free else p_in  # what the node functions see
        half_t = ca.MX.sym("half_T")  # (t_b - t_a)/2 enters as the last parameter

        f_all = ocp.dynamics.map(k)(x, u, ca.repmat(p, 1, k))
        l_all = ocp.running_cost.map(k)(x, u, ca.repmat(p, 1, k))
        if self.grid is not None:
            d = ca.DM(np.asarray(self.grid.diff))
            w = ca.DM(np.asarray(self.grid.weights))
            defects = ca.mtimes(x, d.T) - half_t * f_all  # column k is c_k of (N1)
            parts = [ca.vec(defects)]
            cost = half_t * ca.mtimes(l_all, w)
        else:
            parts = []
            breaks = self.mesh.breaks
            # one non-collocated state coefficient ξ_s per segment (augmented LGL, see
            # the class docstring): it removes the null space of the LGL adjoint
            self._n_aug = n * self.mesh.segments
            xi = ca.MX.sym("Xi", n, self.mesh.segments)
            for s, order_s in enumerate(self.mesh.orders):
                a = self.mesh.offsets[s]
                d = ca.DM(np.asarray(lgl(order_s).diff))
                half_s = half_t * (breaks[s + 1] - breaks[s])  # h_s / 2
                seg = (
                    ca.mtimes(x[:, a : a + order_s + 1], d.T)
                    + ca.mtimes(xi[:, s], ca.DM(node_polynomial_slopes(order_s)).T)
                    - half_s * f_all[:, a : a + order_s + 1]
                )
                parts.append(ca.vec(seg))
            w = ca.DM(self.mesh.weights(0.0, 2.0))  # composite weights of a horizon of length 2
            cost = half_t * ca.mtimes(l_all, w)
        n_defects = n * (self.mesh.order + self.mesh.segments)
        lbg = [np.zeros(n_defects)]
        ubg = [np.zeros(n_defects)]
        if ocp.path is not None:
            g_all = ocp.path.map(k)(x, u, ca.repmat(p, 1, k))
            parts.append(ca.vec(g_all))
            lbg.append(np.tile(np.asarray(ocp.path_lower, dtype=float), k))
            ubg.append(np.tile(np.asarray(ocp.path_upper, dtype=float), k))
        b0 = ocp.initial(x[:, 0], p)
        bn = ocp.terminal(x[:, k - 1], p)
        parts += [b0, bn]
        lbg += [np.zeros(b0.numel()), np.zeros(bn.numel())]
        ubg += [np.zeros(b0.numel()), np.zeros(bn.numel())]
        self._n_b0, self._n_bn = int(b0.numel()), int(bn.numel())
        self._n_free_g = 0
        if ocp.n_free:
            if ocp.free_cost is not None:
                cost = cost + ocp.free_cost(v, p_in)
            if ocp.free_constraint is not None:
                fc = ocp.free_constraint(v, p_in)
                parts.append(fc)
                lbg.append(np.asarray(ocp.free_lower, dtype=float))
                ubg.append(np.asarray(ocp.free_upper, dtype=float))
                self._n_free_g = int(fc.numel())

        z = ca.veccat(x, u, v) if ocp.n_free else ca.veccat(x, u)
        if self._n_aug:
            z = ca.veccat(x, u, xi, v) if ocp.n_free else ca.veccat(x, u, xi)
        params = ca.vertcat(p_in, half_t)
        self._nlp = {"x": z, "p": params, "f": cost, "g": ca.vertcat(*parts)}
        self._lbg = np.concatenate(lbg)
        self._ubg = np.concatenate(ubg)
        self._options = {**_IPOPT_COMMON, **(ipopt_options or {})}
        self._solvers: dict[tuple[bool, int | None, float | None], ca.Function] = {}
        self._solver(warm=False)
        self.build_time_s = time.perf_counter() - t_build

    def _solver(
        self, warm: bool, max_iter: int | None = None, max_wall_time_s: float | None = None
    ) -> ca.Function:
        """IPOPT on this NLP; one instance per (warm start, iteration cap, wall-time budget)."""
        key = (warm, max_iter, max_wall_time_s)
        if key not in self._solvers:
            ipopt = {**self._options, **(_IPOPT_WARM if warm else {})}
            if max_iter is not None:
                ipopt["max_iter"] = int(max_iter)
            if max_wall_time_s is not None:
                ipopt["max_wall_time"] = float(max_wall_time_s)
            opts: dict[str, Any] = {"ipopt": ipopt, "print_time": False, "error_on_fail": False}
            opts["expand"] = True  # SX: the constraint Jacobian evaluates ~60x faster than MX
            self._solvers[key] = ca.nlpsol("lgl_nlp", "ipopt", self._nlp, opts)
        return self._solvers[key]

    def solver_for(
        self, warm: bool, max_iter: int | None = None, max_wall_time_s: float | None = None
    ) -> None:
        """Build (and cache) the IPOPT instance of these options now."""
        self._solver(warm, max_iter, max_wall_time_s)

    @property
    def n_decision(self) -> int:
        n, m, k = self._shape
        return (n + m) * k + self._n_aug + self.ocp.n_free

    def pack(
        self, states: FloatArray, controls: FloatArray, free: FloatArray | None = None
    ) -> FloatArray:
        """Decision vector from node arrays ``(K, n)``, ``(K, m)`` and the free parameters.

        On a mesh the segments' non-collocated coefficients ``ξ_s`` start at zero.
        """
        parts = [np.asarray(states, float).ravel(), np.asarray(controls, float).ravel()]
        if self._n_aug:
            parts.append(np.zeros(self._n_aug))
        if self.ocp.n_free:
            parts.append(np.zeros(self.ocp.n_free) if free is None else np.ravel(free))
        return np.concatenate(parts)

    def _unit_weights(self) -> FloatArray:
        """Composite weights ``W_k`` for a horizon of length 2 (``w_k`` on one segment)."""
        if self.grid is not None:
            return np.asarray(self.grid.weights)
        return self.mesh.weights(0.0, 2.0)

    def dual_vector(
        self,
        costates: FloatArray,
        path_multipliers: FloatArray,
        nu_initial: FloatArray,
        nu_terminal: FloatArray,
        duration: float,
    ) -> FloatArray:
        """The NLP multiplier vector whose covector map (H2m) gives these costates.

        The inverse of :meth:`solve`'s mapping, used to warm-start IPOPT's
        duals: each segment's defect multipliers are ``Λ_j^(s) = −w_j^(s) λ_k``
        (both segments get the junction's ``λ_k``, which (H2m) maps back to it)
        and ``M_k = (T/2) W_k μ_k``.
        """
        lam = np.asarray(costates, dtype=float)
        mu = np.asarray(path_multipliers, dtype=float).reshape(lam.shape[0], -1)
        if self.grid is not None:
            w = np.asarray(self.grid.weights)
            defect = [(-w[:, None] * lam).ravel()]
        else:
            defect = [
                (-np.asarray(lgl(order_s).weights)[:, None] * lam[self.mesh.indices(s)]).ravel()
                for s, order_s in enumerate(self.mesh.orders)
            ]
        path = (0.5 * duration * self._unit_weights()[:, None] * mu).ravel()
        extra = np.zeros(self._n_free_g)
        return np.concatenate([*defect, path, np.ravel(nu_initial), np.ravel(nu_terminal), extra])

    def solve(
        self,
        params: FloatArray,
        duration: float,
        states_guess: FloatArray,
        controls_guess: FloatArray,
        warm: NLPResult | None = None,
        free_guess: FloatArray | None = None,
        max_iter: int | None = None,
        max_wall_time_s: float | None = None,
    ) -> NLPResult:
        """Solve the NLP for parameters ``params`` on a horizon of length ``duration``.

        ``warm`` (a previous result of this transcription) supplies the
        multipliers and switches IPOPT to its warm-start initialisation;
        the primal guess is always ``states_guess`` / ``controls_guess``.
        ``max_iter`` and ``max_wall_time_s`` cap IPOPT's iterations and wall
        time (IPOPT's own ``max_iter`` and ``max_wall_time``); a capped solve
        that stops early reports ``Maximum_Iterations_Exceeded`` or
        ``Maximum_WallTime_Exceeded`` and is not a success.
        Returns the result whatever the solver status; callers check
        ``success`` (see :func:`require_success`).
        """
        n, m, k = self._shape
        z0 = self.pack(states_guess, controls_guess, free_guess)
        p = np.concatenate([np.asarray(params, dtype=float).ravel(), [duration / 2.0]])
        args: dict[str, Any] = {"x0": z0, "p": p, "lbg": self._lbg, "ubg": self._ubg}
        if warm is not None:
            args["lam_g0"] = warm.multipliers
            args["lam_x0"] = warm.bound_multipliers
        solver = self._solver(warm is not None, max_iter, max_wall_time_s)
        t0 = time.perf_counter()
        sol = solver(**args)
        elapsed = time.perf_counter() - t0
        stats = solver.stats()
        z = np.asarray(sol["x"]).ravel()
        lam = np.asarray(sol["lam_g"]).ravel()
        states = z[: n * k].reshape(k, n)
        controls = z[n * k : (n + m) * k].reshape(k, m)
        free = z[(n + m) * k + self._n_aug :]
        if self.grid is not None:
            w = np.asarray(self.grid.weights)
            lam_defect = lam[: n * k].reshape(k, n)
            costates = -lam_defect / w[:, None]  # (H2)
            segment_costates: tuple[FloatArray, ...] = (costates,)
            offset = n * k
        else:
            costates, segment_costates, offset = self._junction_costates(lam)
            w = self._unit_weights()
        n_path = self.ocp.n_path
        lam_path = lam[offset : offset + n_path * k].reshape(k, n_path)
        path_mult = 2.0 * lam_path / (duration * w[:, None])  # (H2), (H2m)
        offset += n_path * k
        nu0 = lam[offset : offset + self._n_b0]
        nun = lam[offset + self._n_b0 : offset + self._n_b0 + self._n_bn]
        status = str(stats.get("return_status", "unknown"))
        return NLPResult(
            mesh=self.mesh,
            duration=float(duration),
            states=states,
            controls=controls,
            costates=costates,
            path_multipliers=path_mult,
            nu_initial=nu0,
            nu_terminal=nun,
            cost=float(sol["f"]),
            status=status,
            success=bool(stats.get("success", False)),
            iterations=int(stats.get("iter_count", -1)),
            solve_time_s=elapsed,
            primal=z,
            multipliers=lam,
            bound_multipliers=np.asarray(sol["lam_x"]).ravel(),
            segment_costates=segment_costates,
            free=free,
        )

    def _junction_costates(self, lam: FloatArray) -> tuple[FloatArray, tuple[FloatArray, ...], int]:
        """(H2m): costates at the distinct nodes, each segment's own (H2) values, offset."""
        n = self.ocp.n_states
        breaks = self.mesh.breaks
        weighted = np.zeros((self.mesh.size, n))
        per_segment = []
        offset = 0
        for s, order_s in enumerate(self.mesh.orders):
            rows = (order_s + 1) * n
            big_lam = lam[offset : offset + rows].reshape(order_s + 1, n)
            offset += rows
            w_s = np.asarray(lgl(order_s).weights)
            per_segment.append(-big_lam / w_s[:, None])  # (H2) with the segment's own weights
            # (h_s/2) Λ for a horizon of length 2, where h_s/2 = b_{s+1} - b_s
            weighted[self.mesh.indices(s)] += (breaks[s + 1] - breaks[s]) * big_lam
        costates = -weighted / self.mesh.weights(0.0, 2.0)[:, None]  # (H2m)
        return costates, tuple(per_segment), offset


def require_success(result: NLPResult) -> NLPResult:
    """Raise :class:`ConvergenceError` unless the solver reported success."""
    if not result.success:
        raise ConvergenceError(result.status, result.iterations)
    return result
