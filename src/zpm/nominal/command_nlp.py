"""The NLP of the command-level design: the PD loop inside the transcription (method.md §13).

Decision variables, in the scaled units of docs/method.md §5.4:

* the states ``x̂_k = [ω̂, ĥ, q]`` at the distinct nodes of a multi-segment LGL mesh
  whose segment boundaries include every command time ``t_i = t_0 + iΔ``;
* one command ``c_i = (v_i, ω̂_c,i)`` per command interval, held on ``[t_i, t_{i+1})``:
  the attitude command is a 3-parameter (Gibbs-vector) increment about a reference
  attitude ``q_r,i`` (the torque-level nominal's ``q*(t_i)``),
  ``q_c,i = q_r,i ⊗ [1; v_i] / √(1 + |v_i|²)``, unit by construction, so no norm
  equality and no sign gauge;
* each segment's non-collocated state coefficient ``ξ_s`` (augmented LGL, the
  transcription's on a mesh): with it the collocation of an ODE whose right-hand side
  has no free control is square per segment (Lobatto IIIA), and the trajectory is
  determined by ``x_0`` and the commands alone;
* with a lowest-peak scenario, the free bound ``γ̂`` of (P).

The dynamics are (D1)–(D3), (A4) with the CMG torque the controller's output,
``û = Ĵ (K̂_p · 2 vec(q_c,i* ⊗ q) + K̂_d (ω̂ − ω̂_c,i))`` (C1)–(C2), ``K̂_p = K_p/ω_orb²``,
``K̂_d = K_d/ω_orb``.  The torque limit is not modelled as a saturation: the design is
constrained to ``|u| ≤ τ_max`` at every node of every segment (each side of a command
time), so the plant's saturation is the identity on it and the flight is the design.

One NLP is built per structure (intervals, sub-segments, order, options) and solved for
any scenario: the inertia, gains, boundary states, segment lengths and reference
attitudes are parameters.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from zpm.lgl import lgl
from zpm.nominal import model, nlp_functions
from zpm.nominal.nlp_functions import ipopt_solver, node_polynomial_slopes
from zpm.state import OMEGA, QUATERNION
from zpm.types import FloatArray

IntArray = NDArray[np.int64]

#: Length of the model part of the parameter vector: :func:`zpm.nominal.model.pack_params`
#: of formulation Z (the plant's J, J⁻¹, h_max², x0, xf, τ_d), the scaled gains K̂_p, K̂_d
#: and the controller's inertia J_c (column-major): the PD law (C2) is the flight
#: software's, with the nominal J, while a re-plan's dynamics carry the estimated J + ΔĴ
#: (:mod:`zpm.correction.command_replan`); a design has J_c = J.
N_MODEL = model.n_params("inequality") + 2 + 9
#: Where the gains and the controller's inertia start in the model part.
_GAINS = model.n_params("inequality")
N_COMMAND = 3  # K̂_d ω̂_c


def rate_command(c: Any, kd: Any) -> Any:
    """``ω̂_c`` of the NLP's command variable ``c = K̂_d ω̂_c`` (the (C2) term it makes).

    The variable is the rate term of (C2) per unit inertia, in scaled torque units: a
    change of it moves the controller's torque by its own size.
    """
    return c / kd


@lru_cache(maxsize=4)
def loop_function() -> ca.Function:
    """``(x̂, c, q_r, p_model) → (f, û)``: the scaled closed-loop right-hand side (C1)–(C2), (D1)."""
    x = ca.SX.sym("x", 10)
    c = ca.SX.sym("c", N_COMMAND)
    q_ref = ca.SX.sym("q_ref", 4)
    pm = ca.SX.sym("p", N_MODEL)
    par = model.unpack_params(pm, "inequality")
    kp, kd = pm[_GAINS], pm[_GAINS + 1]
    j_c = ca.reshape(pm[_GAINS + 2 : _GAINS + 11], 3, 3)
    omega_c = rate_command(c, kd)
    q_e = model.quat_product(ca.vertcat(q_ref[0], -q_ref[1:4]), x[QUATERNION])
    eps = 2.0 * q_e[1:4]  # (C2), with q_e0 > 0 (checked on the result)
    u = ca.mtimes(j_c, kp * eps + kd * (x[OMEGA] - omega_c))
    f = model.rigid_body_rhs(x, u, par["J"], par["Jinv"], par["bias"])
    return ca.Function("loop", [x, c, q_ref, pm], [f, u, q_e[0]], ["x", "c", "q_ref", "p"],
                       ["f", "u", "qe0"])  # fmt: skip


@dataclass(frozen=True)
class Layout:
    """Where things sit in the decision vector ``z`` and the parameter vector ``p``.

    ``z = [vec X (10 K), vec C (6 M), vec Ξ (10 S), γ̂?]``,
    ``p = [p_model (N_MODEL), h_s/2 (S), vec Q_r (4 M), σ, σ τ̂² (torque limit)?, ŵ (peak)?]``.
    """

    intervals: int  # M
    sub: int  # segments per command interval
    order: int  # LGL order of every segment
    torque_limit: bool
    peak: bool

    @property
    def segments(self) -> int:
        """Number of segments ``S = M · sub``."""
        return self.intervals * self.sub

    @property
    def nodes(self) -> int:
        """Number of distinct nodes ``K = S N + 1``."""
        return self.segments * self.order + 1

    @property
    def n_z(self) -> int:
        """Length of the decision vector."""
        return 10 * self.nodes + N_COMMAND * self.intervals + 10 * self.segments + int(self.peak)

    @property
    def n_p(self) -> int:
        """Length of the parameter vector."""
        return N_MODEL + self.segments + 4 * self.intervals + 2 * self.torque_limit + self.peak

    def segment_nodes(self) -> IntArray:
        """(S, N+1) indices of each segment's nodes among the distinct nodes."""
        base = np.arange(self.segments)[:, None] * self.order
        return base + np.arange(self.order + 1)[None, :]

    def unpack(self, z: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """``(X (K, 10), C (M, 6), Ξ (S, 10), γ̂ (0 or 1,))`` of a decision vector."""
        k, m, s = self.nodes, self.intervals, self.segments
        a, b, c = 10 * k, 10 * k + N_COMMAND * m, 10 * k + N_COMMAND * m + 10 * s
        return (
            z[:a].reshape(k, 10),
            z[a:b].reshape(m, N_COMMAND),
            z[b:c].reshape(s, 10),
            z[c:],
        )


@dataclass(frozen=True)
class Rows:
    """The constraint rows: defects, momentum rows, torque rows, b0, bN, γ row, and bounds."""

    n_defects: int
    n_momentum: int
    n_torque: int
    lbg: FloatArray
    ubg: FloatArray

    @property
    def momentum(self) -> slice:
        """Rows of the momentum bound: the ``K`` nodes, then the points between them."""
        return slice(self.n_defects, self.n_defects + self.n_momentum)

    @property
    def torque(self) -> slice:
        """Rows of the torque limit (every node of every segment), empty without one."""
        start = self.n_defects + self.n_momentum
        return slice(start, start + self.n_torque)

    @property
    def initial(self) -> slice:
        """Rows of the initial state (10)."""
        start = self.n_defects + self.n_momentum + self.n_torque
        return slice(start, start + 10)

    @property
    def terminal(self) -> slice:
        """Rows of the final state (ω, h, and the vector part of ``q_f* ⊗ q_N``)."""
        start = self.initial.stop
        return slice(start, start + 9)


@dataclass
class CommandNLP:
    """The built NLP of one :class:`Layout`: IPOPT instances (cold, warm) and helpers."""

    layout: Layout
    rows: Rows
    functions: list[ca.Function]  # oracle, grad_f, jac_g, hess_lag (cache.py's layout)
    build_time_s: float
    node_outputs: ca.Function  # (z, p) → (U (3, S(N+1)), qe0 (1, S(N+1)))
    _solvers: dict[tuple[bool, int | None, float | None], ca.Function]

    def solver(
        self, warm: bool, max_iter: int | None = None, max_wall_time_s: float | None = None
    ) -> ca.Function:
        """IPOPT on this NLP, one instance per (warm, caps), all sharing its functions."""
        key = (warm, max_iter, max_wall_time_s)
        if key not in self._solvers:
            oracle, grad_f, jac_g, hess_lag = self.functions
            self._solvers[key] = ipopt_solver(
                "command_nlp",
                (oracle, grad_f, jac_g, hess_lag),
                {**nlp_functions.IPOPT_OPTIONS, **(nlp_functions.IPOPT_WARM if warm else {})},
                max_iter,
                max_wall_time_s,
            )
        return self._solvers[key]


#: Points between consecutive nodes where the momentum bound is imposed too (see
#: :func:`between_matrix`): with one (the midpoint) 13A.1 at 90-s commands flew 0.8 % over
#: the bound, its |h| peaking inside a gap next to a command time.
BETWEEN_POINTS = 3


def between_matrix(order: int, points: int = BETWEEN_POINTS) -> FloatArray:
    """(N·points, N+2): the segment's state polynomial at ``points`` evenly spaced points
    inside each gap between consecutive LGL nodes.

    Columns ``0..N`` are the Lagrange basis ``L_j(τ_e)``, the last ``ℓ(τ_e) = Π_i (τ_e − τ_i)``,
    the factor of the non-collocated coefficient ``ξ_s``.
    """
    grid = lgl(order)
    tau = np.asarray(grid.tau)
    frac = np.arange(1, points + 1) / (points + 1)
    mid = (tau[:-1, None] + (tau[1:] - tau[:-1])[:, None] * frac[None, :]).ravel()
    basis = grid.interpolation_matrix(mid)
    ell = np.prod(mid[:, None] - tau[None, :], axis=1)
    return np.hstack([basis, ell[:, None]])


def _build(layout: Layout) -> CommandNLP:
    import time

    t_start = time.perf_counter()
    big_k, m, s_count, n = layout.nodes, layout.intervals, layout.segments, layout.order
    z = ca.SX.sym("z", layout.n_z)
    p = ca.SX.sym("p", layout.n_p)
    x = ca.reshape(z[: 10 * big_k], 10, big_k)
    c = ca.reshape(z[10 * big_k : 10 * big_k + N_COMMAND * m], N_COMMAND, m)
    xi_start = 10 * big_k + N_COMMAND * m
    xi = ca.reshape(z[xi_start : xi_start + 10 * s_count], 10, s_count)
    gamma = z[layout.n_z - 1] if layout.peak else None
    pm = p[:N_MODEL]
    half = p[N_MODEL : N_MODEL + s_count]
    q_ref = ca.reshape(p[N_MODEL + s_count : N_MODEL + s_count + 4 * m], 4, m)
    extra = N_MODEL + s_count + 4 * m
    par = model.unpack_params(pm, "inequality")

    idx = layout.segment_nodes()
    interval_of = np.repeat(np.arange(m), layout.sub)  # each segment's command
    cols: list[int] = [int(v) for v in idx.ravel()]
    seg_cols: list[int] = [int(v) for v in np.repeat(interval_of, n + 1)]
    x_seg = x[:, cols]
    fm = loop_function().map(s_count * (n + 1))
    f_all, u_all, qe0_all = fm(
        x_seg, c[:, seg_cols], q_ref[:, seg_cols], ca.repmat(pm, 1, len(cols))
    )
    grid = lgl(n)
    d_t = ca.DM(np.asarray(grid.diff).T)
    w = ca.DM(np.asarray(grid.weights))
    slopes = ca.DM(node_polynomial_slopes(n)).T  # 1 × (N+1)
    defects, cost_terms = [], []
    for s in range(s_count):
        block = slice(s * (n + 1), (s + 1) * (n + 1))
        xs = x_seg[:, block]
        defects.append(
            ca.vec(ca.mtimes(xs, d_t) + ca.mtimes(xi[:, s], slopes) - half[s] * f_all[:, block])
        )
        cost_terms.append(half[s] * ca.mtimes(ca.sum1(u_all[:, block] ** 2), w))
    cost = ca.sum1(ca.vertcat(*cost_terms))
    h = x[3:6, :]
    bound = gamma if gamma is not None else par["hmax2"]
    # the bound at the nodes and between them, on the segment's state polynomial
    # Σ_j L_j(τ) x_j + ξ_s ℓ(τ) at points between consecutive nodes
    between = between_matrix(n)  # (N·points, N+1) interpolation, then ℓ(τ_e)
    h_between = []
    for s in range(s_count):
        hs = x_seg[3:6, s * (n + 1) : (s + 1) * (n + 1)]
        h_between.append(
            ca.mtimes(hs, ca.DM(between[:, :-1]).T) + ca.mtimes(xi[3:6, s], ca.DM(between[:, -1]).T)
        )
    h_all = ca.horzcat(h, *h_between)
    n_momentum = big_k + s_count * between.shape[0]
    g = [*defects, ca.sum1(h_all**2).T - bound]
    lbg = [np.zeros(10 * s_count * (n + 1)), np.full(n_momentum, -np.inf)]
    ubg = [np.zeros(10 * s_count * (n + 1)), np.zeros(n_momentum)]
    n_torque = 0
    if layout.torque_limit:
        sigma, sigma_tau2 = p[extra], p[extra + 1]
        g.append(sigma * ca.sum1(u_all**2).T - sigma_tau2)
        n_torque = s_count * (n + 1)
        lbg.append(np.full(n_torque, -np.inf))
        ubg.append(np.zeros(n_torque))
        extra += 2
    x0, xf = par["x0"], par["xf"]
    qf_conj = ca.vertcat(xf[6], -xf[7:10])
    g.append(x[:, 0] - x0)
    g.append(ca.vertcat(x[0:6, big_k - 1] - xf[0:6],
                        model.quat_product(qf_conj, x[6:10, big_k - 1])[1:4]))  # fmt: skip
    lbg += [np.zeros(10), np.zeros(9)]
    ubg += [np.zeros(10), np.zeros(9)]
    if gamma is not None:
        cost = cost + p[extra] * gamma
        g.append(ca.vertcat(gamma, gamma - par["hmax2"]))
        lbg.append(np.array([0.0, -np.inf]))
        ubg.append(np.array([np.inf, 0.0]))
    rows = Rows(
        n_defects=10 * s_count * (n + 1),
        n_momentum=n_momentum,
        n_torque=n_torque,
        lbg=np.concatenate(lbg),
        ubg=np.concatenate(ubg),
    )
    outputs = ca.Function("node_outputs", [z, p], [u_all, qe0_all])
    built = CommandNLP(layout, rows, _functions(z, p, cost, ca.vertcat(*g)), 0.0, outputs, {})
    built.solver(warm=False)
    built.build_time_s = time.perf_counter() - t_start
    return built


def _functions(z: ca.SX, p: ca.SX, cost: ca.SX, g: ca.SX) -> list[ca.Function]:
    """The oracle and its exact derivatives, once: every IPOPT instance shares them."""
    lam_f = ca.SX.sym("lam_f")
    lam_g = ca.SX.sym("lam_g", g.numel())
    hess = ca.triu(ca.hessian(lam_f * cost + ca.dot(lam_g, g), z)[0])
    names = ["x", "p"]
    return [
        ca.Function("nlp", [z, p], [cost, g], names, ["f", "g"]),
        ca.Function("nlp_grad_f", [z, p], [cost, ca.gradient(cost, z)], names, ["f", "grad"]),
        ca.Function("nlp_jac_g", [z, p], [g, ca.jacobian(g, z)], names, ["g", "jac"]),
        ca.Function(
            "nlp_hess_l", [z, p, lam_f, lam_g], [hess], [*names, "lam_f", "lam_g"], ["hess"]
        ),
    ]


@lru_cache(maxsize=8)
def command_nlp(layout: Layout) -> CommandNLP:
    """The NLP of ``layout``, built once per process (kept in memory, not on disk)."""
    return _build(layout)
