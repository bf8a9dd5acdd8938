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
cold or warm started.  Its functions and derivatives
(:mod:`zpm.nominal.nlp_functions`) are kept across processes by
:mod:`zpm.nominal.cache`, keyed by :meth:`Transcription.structure`; every IPOPT
instance (one per warm start and budget) is made from them in milliseconds.
"""

from __future__ import annotations

import hashlib
import time
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from zpm import lgl as lgl_module
from zpm.errors import ZpmError
from zpm.lgl import Mesh, lgl, mesh
from zpm.nominal import cache as nlp_cache
from zpm.nominal import nlp_functions
from zpm.nominal.nlp_functions import NLPFunctions
from zpm.nominal.ocp import OCP
from zpm.types import FloatArray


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


@lru_cache(maxsize=1)
def _source_hash() -> str:
    """SHA-256 of the code that turns a problem into the NLP's functions.

    This module (the rows and their bounds), :mod:`zpm.nominal.nlp_functions`
    (the functions and derivatives) and :mod:`zpm.lgl` (nodes, weights,
    differentiation matrices): a change to any of them is a new cache entry.
    """
    digest = hashlib.sha256()
    for module_file in (__file__, nlp_functions.__file__, lgl_module.__file__):
        digest.update(Path(str(module_file)).read_bytes())
    return digest.hexdigest()


@lru_cache(maxsize=64)
def _lgl_digest(orders: tuple[int, ...]) -> str:
    """SHA-256 of the LGL nodes, weights and differentiation matrices of ``orders`` (their bits)."""
    digest = hashlib.sha256()
    for order in orders:
        grid = lgl(order)
        for values in (grid.tau, grid.weights, grid.diff):
            digest.update(np.ascontiguousarray(values, dtype="<f8").tobytes())
    return digest.hexdigest()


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
        self,
        ocp: OCP,
        order: int | Mesh,
        ipopt_options: dict[str, Any] | None = None,
        cache: bool = True,
    ) -> None:
        t_build, cpu_build = time.perf_counter(), time.process_time()
        self.ocp = ocp
        self.mesh = order if isinstance(order, Mesh) else mesh(order)
        self.grid = lgl(self.mesh.orders[0]) if self.mesh.segments == 1 else None
        n, m, k = ocp.n_states, ocp.n_controls, self.mesh.size
        # one non-collocated state coefficient ξ_s per segment on a mesh (augmented LGL,
        # see the class docstring): it removes the null space of the LGL adjoint
        self._n_aug = 0 if self.grid is not None else n * self.mesh.segments
        self._shape = (n, m, k)
        self._layout()
        self._options = {**nlp_functions.IPOPT_OPTIONS, **(ipopt_options or {})}
        #: whether the NLP's functions came from the cross-process cache
        #: (:mod:`zpm.nominal.cache`) rather than being built here
        self.from_cache = False
        self._functions = self._load_or_build(cache)
        self._solvers: dict[tuple[bool, int | None, float | None], ca.Function] = {}
        self._solver(warm=False)
        #: wall and process CPU time (s) of building or loading the functions and the
        #: first IPOPT instance
        self.build_time_s = time.perf_counter() - t_build
        self.build_cpu_s = time.process_time() - cpu_build

    def _layout(self) -> None:
        """Constraint rows and their bounds: defects, path rows, boundary rows, free rows."""
        ocp = self.ocp
        n, _, k = self._shape
        n_defects = n * (self.mesh.order + self.mesh.segments)
        lbg = [np.zeros(n_defects)]
        ubg = [np.zeros(n_defects)]
        if ocp.path is not None:
            lbg.append(np.tile(np.asarray(ocp.path_lower, dtype=float), k))
            ubg.append(np.tile(np.asarray(ocp.path_upper, dtype=float), k))
        self._n_b0 = int(ocp.initial.numel_out(0))
        self._n_bn = int(ocp.terminal.numel_out(0))
        lbg += [np.zeros(self._n_b0), np.zeros(self._n_bn)]
        ubg += [np.zeros(self._n_b0), np.zeros(self._n_bn)]
        self._n_free_g = 0
        if ocp.n_free and ocp.free_constraint is not None:
            self._n_free_g = int(ocp.free_constraint.numel_out(0))
            lbg.append(np.asarray(ocp.free_lower, dtype=float))
            ubg.append(np.asarray(ocp.free_upper, dtype=float))
        self._lbg = np.concatenate(lbg)
        self._ubg = np.concatenate(ubg)

    def _build(self) -> NLPFunctions:
        """The NLP's functions, built here (:func:`zpm.nominal.nlp_functions.build`)."""
        functions = NLPFunctions.checked(
            nlp_functions.build(self.ocp, self.mesh).as_list(),
            self.n_decision,
            self.n_parameters,
            self._lbg.size,
        )
        if functions is None:  # the two layouts disagree: a bug, not a user error
            raise RuntimeError("the NLP's functions do not have the transcription's shapes")
        return functions

    def _load_or_build(self, use_cache: bool) -> NLPFunctions:
        """The functions from the cross-process cache if it holds this structure, else built."""
        if not use_cache:
            return self._build()
        description = self.structure()
        loaded = nlp_cache.load(description)
        if loaded is not None:
            functions = NLPFunctions.checked(
                loaded, self.n_decision, self.n_parameters, self._lbg.size
            )
            if functions is not None:
                self.from_cache = True
                return functions
            path = nlp_cache.entry_path(description)
            if path is not None:
                nlp_cache.report_unusable(path, "its functions do not fit this NLP's shapes")
        functions = self._build()
        nlp_cache.store(description, functions.as_list())
        return functions

    @property
    def n_parameters(self) -> int:
        """Length of the NLP's parameter vector: the problem's parameters and ``T/2``."""
        return self.ocp.n_params - self.ocp.n_free + 1

    def structure(self) -> dict[str, Any]:
        """Everything the NLP's functions are built from (the cache key, :mod:`zpm.nominal.cache`).

        The mesh and the bits of its LGL nodes, weights and differentiation
        matrices, the problem's dimensions and bounds, the SHA-256 of each
        serialized CasADi model function (its expression, constants included)
        and of the source that turns them into the NLP (:func:`_source_hash`).
        IPOPT's options are not in it: they are given to each solver, not built in.
        """
        ocp = self.ocp
        fns = {
            "dynamics": ocp.dynamics,
            "running_cost": ocp.running_cost,
            "initial": ocp.initial,
            "terminal": ocp.terminal,
            "path": ocp.path,
            "free_cost": ocp.free_cost,
            "free_constraint": ocp.free_constraint,
        }
        return {
            "kind": "lgl-transcription",
            "source": _source_hash(),
            "mesh": {
                "orders": [int(o) for o in self.mesh.orders],
                "breaks": [float(b).hex() for b in self.mesh.breaks],
            },
            # the numbers the build bakes in as constants: nodes, weights, differentiation
            "lgl": _lgl_digest(tuple(sorted({int(o) for o in self.mesh.orders}))),
            "dimensions": [ocp.n_states, ocp.n_controls, ocp.n_params, ocp.n_free],
            "bounds": {
                name: [float(b).hex() for b in values]
                for name, values in (
                    ("path_lower", ocp.path_lower),
                    ("path_upper", ocp.path_upper),
                    ("free_lower", ocp.free_lower),
                    ("free_upper", ocp.free_upper),
                )
            },
            "functions": {
                name: None if fn is None else hashlib.sha256(fn.serialize().encode()).hexdigest()
                for name, fn in fns.items()
            },
        }

    def _solver(
        self, warm: bool, max_iter: int | None = None, max_wall_time_s: float | None = None
    ) -> ca.Function:
        """IPOPT on this NLP; one instance per (warm start, iteration cap, wall-time budget).

        Every instance shares the NLP's functions: a new one costs milliseconds.
        """
        key = (warm, max_iter, max_wall_time_s)
        if key not in self._solvers:
            fns = self._functions
            self._solvers[key] = nlp_functions.ipopt_solver(
                "lgl_nlp",
                (fns.oracle, fns.grad_f, fns.jac_g, fns.hess_lag),
                {**self._options, **(nlp_functions.IPOPT_WARM if warm else {})},
                max_iter,
                max_wall_time_s,
            )
        return self._solvers[key]

    def solver_for(
        self, warm: bool, max_iter: int | None = None, max_wall_time_s: float | None = None
    ) -> None:
        """Build (and cache) the IPOPT instance of these options now."""
        self._solver(warm, max_iter, max_wall_time_s)

    @property
    def n_decision(self) -> int:
        """Length of the NLP's decision vector: states and controls at every node, on a mesh
        the segments' non-collocated coefficients, and the free parameters.
        """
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
