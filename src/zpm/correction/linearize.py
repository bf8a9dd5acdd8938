"""Linearisation of formulation S along a nominal (docs/method.md §6).

Jacobians ``A = ∂f/∂x``, ``B = ∂f/∂u`` (L1), the path-equality Jacobians
``g_x``, ``g_u`` of (S1) (L2) and the Hamiltonian Hessians ``H_xx``,
``H_xu``, ``H_uu`` of (H1) are computed by CasADi's algorithmic
differentiation of the same scaled model the nominal was optimised with
(:mod:`zpm.nominal.model`), evaluated on the nominal's interpolated states,
controls, costates and path multiplier.  Everything here is in the scaled
units of docs/method.md §5.4.

Quaternion variations (the choice docs/method.md §6 leaves open): zpm uses the
3-parameter attitude error ``δθ = 2·vec(q*⁻¹ ⊗ q)``, body axes, so the
variational state is ``δx = [δω, δh, δθ, δa]`` (n = 10) and the TPBVP is
full rank.  With ``E(q) = ½ T(q)[:, 1:4]`` (``δq = E δθ`` to first order,
``EᵀE = ¼ I``), ``P = diag(I₆, E, 1)`` and ``P⁺ = diag(I₆, 4Eᵀ, 1)``:

    A_r = P⁺ A P + Ṗ⁺ P,   B_r = P⁺ B,   g_x,r = g_x P,
    H_xx,r = Pᵀ H_xx P,    H_xu,r = Pᵀ H_xu,

where ``Ṗ⁺`` uses ``Ė = ½ T(q̇*)[:, 1:4]``.  (The normal component of δq is
of second order and drops out of the first-order correction.)

:class:`ChartModel` is the model the sequential convex planner
(:mod:`zpm.correction.scp`) linearises about any trajectory, not only the
nominal: the exact nonlinear dynamics of the reduced deviation
``z = [ω − ω*, h − h*, θ]`` from the nominal, with ``q = q* ⊗ δq(θ)``,
``δq(θ) = [√(1 − |θ|²/4), θ/2]`` (the inverse of ``θ = 2·vec(q*⁻¹ ⊗ q)``), the
plant's inertia ``J + ΔJ`` and a bias torque (docs/method.md §10.5).  Its
Jacobian at ``z = 0`` with no model error is the ``[ω, h, θ]`` block of ``A_r``
above (the two charts agree to first order about a trajectory of the model).
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from functools import lru_cache

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike, NDArray

from zpm import attitude
from zpm.nominal import model
from zpm.nominal.problem import scaled_parameters, scales_for
from zpm.nominal.solution import Solution
from zpm.state import QUATERNION, SLACK
from zpm.types import FloatArray

N_FULL = 11  # [ω, h, q, a]
N_REDUCED = 10  # [δω, δh, δθ, δa]
N_CONTROLS = 4  # [u, u_a]


@lru_cache(maxsize=1)
def _derivatives() -> ca.Function:
    fns = model.model_functions("slack")
    x = ca.SX.sym("x", N_FULL)
    u = ca.SX.sym("u", N_CONTROLS)
    lam = ca.SX.sym("lam", N_FULL)
    mu = ca.SX.sym("mu", 1)
    p = ca.SX.sym("p", model.n_params("slack"))
    f = fns.dynamics(x, u, p)
    g = fns.path(x, u, p)
    h = fns.hamiltonian(x, u, lam, mu, p)
    hx = ca.gradient(h, x)
    hu = ca.gradient(h, u)
    outs = [
        f,
        ca.jacobian(f, x),
        ca.jacobian(f, u),
        ca.jacobian(g, x),
        ca.jacobian(g, u),
        ca.jacobian(hx, x),
        ca.jacobian(hx, u),
        ca.jacobian(hu, u),
    ]
    # one dense column per node (row-major blocks, common subexpressions shared): the buffer
    # API below reads and writes NumPy arrays in place
    stacked = ca.cse(ca.densify(ca.vertcat(*[ca.vec(o.T) for o in outs])))
    return ca.Function("linearize", [x, u, lam, mu, p], [stacked])


#: (rows, cols) of the stacked outputs of :func:`_derivatives`, in order.
_BLOCKS = (
    (N_FULL, 1), (N_FULL, N_FULL), (N_FULL, N_CONTROLS), (1, N_FULL), (1, N_CONTROLS),
    (N_FULL, N_FULL), (N_FULL, N_CONTROLS), (N_CONTROLS, N_CONTROLS),
)  # fmt: skip


class _Evaluator:
    """A CasADi function mapped over ``k`` nodes, called through CasADi's buffer API.

    The buffer interface reads the inputs from and writes the outputs to
    NumPy arrays in place (no ``DM`` round trip, which costs more than the
    derivatives themselves here).  Inputs and the output are row-major
    ``(k, width)`` arrays (CasADi's column-major ``(width, k)``).  A buffer is
    not reentrant, so each thread gets its own evaluators (:func:`_evaluator`).
    """

    def __init__(self, fn: ca.Function, k: int) -> None:
        self._fn = fn.map(k)
        self._buffer, self._call = self._fn.buffer()
        self.args = [np.zeros((k, fn.size1_in(i))) for i in range(fn.n_in())]
        self.out = np.zeros((k, fn.size1_out(0)))
        # (the stubs list a size argument the Python binding does not take; it checks the
        # buffer's length itself)
        for i, arr in enumerate(self.args):
            self._buffer.set_arg(i, arr.reshape(-1).data)  # type: ignore[call-arg]
        self._buffer.set_res(0, self.out.reshape(-1).data)  # type: ignore[call-arg]

    def __call__(self, *inputs: FloatArray) -> FloatArray:
        for arr, value in zip(self.args, inputs, strict=True):
            # a (k,) input of a width-1 argument (the path multiplier) is a column
            arr[:] = value if np.ndim(value) != 1 or arr.shape[1] != 1 else value[:, None]
        self._call()
        if self._buffer.ret() != 0:
            raise RuntimeError(f"CasADi evaluation of {self._fn.name()} failed")
        return self.out.copy()


_local = threading.local()


def _evaluator(k: int, fn: ca.Function | None = None) -> _Evaluator:
    """The thread's evaluator of ``fn`` (default :func:`_derivatives`) over ``k`` nodes."""
    fn = _derivatives() if fn is None else fn
    cache: dict[tuple[str, int], _Evaluator] | None = getattr(_local, "evaluators", None)
    if cache is None:
        cache = _local.evaluators = {}
    key = (fn.name(), k)
    ev = cache.get(key)
    if ev is None:
        if len(cache) >= 64:
            cache.clear()
        ev = cache[key] = _Evaluator(fn, k)
    return ev


@dataclass(frozen=True)
class Linearization:
    """Reduced, scaled linear model at times ``t`` (K,) along the nominal.

    Shapes: ``A`` (K, 10, 10), ``B`` (K, 10, 4), ``gx`` (K, 1, 10), ``gu``
    (K, 1, 4), ``Hxx`` (K, 10, 10), ``Hxu`` (K, 10, 4), ``Huu`` (K, 4, 4);
    ``x``/``u``/``lam``/``mu`` the scaled nominal there.
    """

    t: FloatArray
    x: FloatArray
    u: FloatArray
    lam: FloatArray
    mu: FloatArray
    A: FloatArray
    B: FloatArray
    gx: FloatArray
    gu: FloatArray
    Hxx: FloatArray
    Hxu: FloatArray
    Huu: FloatArray


def attitude_map(q: ArrayLike) -> FloatArray:
    """``E(q) = ½ T(q)[:, 1:4]``: ``δq ≈ E δθ`` (stacked (K, 4, 3))."""
    return 0.5 * attitude.product_matrix(q)[..., :, 1:4]


def reduction(q: FloatArray, q_dot: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """``P`` (K, 11, 10), ``P⁺`` (K, 10, 11) and ``Ṗ⁺`` (K, 10, 11) of the module docstring."""
    k = q.shape[0]
    e = attitude_map(q)
    e_dot = 0.5 * attitude.product_matrix(q_dot)[..., :, 1:4]
    p = np.zeros((k, N_FULL, N_REDUCED))
    pp = np.zeros((k, N_REDUCED, N_FULL))
    pp_dot = np.zeros((k, N_REDUCED, N_FULL))
    idx = np.arange(6)
    p[:, idx, idx] = 1.0
    pp[:, idx, idx] = 1.0
    p[:, QUATERNION, 6:9] = e
    pp[:, 6:9, QUATERNION] = 4.0 * np.swapaxes(e, 1, 2)
    pp_dot[:, 6:9, QUATERNION] = 4.0 * np.swapaxes(e_dot, 1, 2)
    p[:, SLACK, 9] = 1.0
    pp[:, 9, SLACK] = 1.0
    return p, pp, pp_dot


class Linearizer:
    """:func:`linearize` for one nominal, with its units and model parameters computed once.

    ``Linearizer(nominal, scenario)(t)`` equals ``linearize(nominal, scenario, t)``; the
    real-time corrector keeps one so each correction only interpolates and differentiates.
    """

    def __init__(self, nominal: Solution, scenario: object) -> None:
        if nominal.formulation != "slack":
            raise ValueError(
                "corrections linearise formulation S: solve the nominal with formulation='slack'"
            )
        sc = scales_for(scenario)  # type: ignore[arg-type]
        self.nominal = nominal
        self._units = (
            sc.state("slack"),
            sc.control("slack"),
            sc.costate("slack"),
            sc.path_multiplier("slack"),
        )
        self._params = scaled_parameters(scenario, "slack")  # type: ignore[arg-type]

    def scaled_nominal(self, t: ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """Nominal ``(x̂, û, λ̂, μ̂)`` at times ``t`` in scaled units (barycentric interpolation)."""
        nom = self.nominal
        x_unit, u_unit, lam_unit, mu_unit = self._units
        interp = nom.interpolation_matrix(t)
        x = interp @ nom.states
        x[:, QUATERNION] = attitude.normalize(x[:, QUATERNION])
        x = x / x_unit
        u = (interp @ nom.controls) / u_unit
        lam = (interp @ nom.costates) / lam_unit
        mu = (interp @ nom.path_multipliers) / mu_unit
        return x, u, lam, mu

    def __call__(self, t: ArrayLike) -> Linearization:
        """The reduced, scaled linear model along the nominal at times ``t`` (s)."""
        ta = np.atleast_1d(np.asarray(t, dtype=float))
        x, u, lam, mu = self.scaled_nominal(ta)
        k = ta.size
        stacked = _evaluator(k)(x, u, lam, mu, self._params)
        blocks = []
        offset = 0
        for rows, cols in _BLOCKS:
            blocks.append(stacked[:, offset : offset + rows * cols].reshape(k, rows, cols))
            offset += rows * cols
        f = blocks[0][:, :, 0]
        a_f, b_f, gx_f, gu_f, hxx_f, hxu_f, huu_f = blocks[1:]
        p, pp, pp_dot = reduction(x[:, QUATERNION], f[:, QUATERNION])
        pt = np.swapaxes(p, 1, 2)
        return Linearization(
            t=ta,
            x=x,
            u=u,
            lam=lam,
            mu=mu,
            A=pp @ a_f @ p + pp_dot @ p,
            B=pp @ b_f,
            gx=gx_f @ p,
            gu=gu_f,
            Hxx=pt @ hxx_f @ p,
            Hxu=pt @ hxu_f,
            Huu=huu_f,
        )


def scaled_nominal(
    nominal: Solution, scenario: object, t: ArrayLike
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Nominal ``(x̂, û, λ̂, μ̂)`` at times ``t`` in scaled units (barycentric interpolation)."""
    return Linearizer(nominal, scenario).scaled_nominal(t)


def linearize(nominal: Solution, scenario: object, t: ArrayLike) -> Linearization:
    """Reduced scaled Jacobians and Hessians (docs/method.md §6) at times ``t`` along ``nominal``.

    ``nominal`` must be a formulation-S solution of ``scenario``.
    """
    return Linearizer(nominal, scenario)(t)


# -- the nominal's chart: dynamics of the deviation from it, about any trajectory ----------------

N_CHART = 9  # z = [ω − ω*, h − h*, θ] (scaled)
N_CHART_CONTROLS = 3  # v = u − u* (scaled)


def chart_rhs(
    z: ca.SX,
    v: ca.SX,
    xs: ca.SX,
    us: ca.SX,
    ws_dot: ca.SX,
    j: ca.SX,
    jinv: ca.SX,
    bias: ca.SX,
) -> ca.SX:
    """``F(z, v)`` of :class:`ChartModel`, symbolic (scaled units, ω_orb = 1).

    ``xs`` the nominal ``[ω*, h*, q*]``, ``us`` its ``u*``, ``ws_dot`` its ``ω̇*``;
    ``j``, ``jinv`` the plant's inertia and its inverse (column-major 9-vectors),
    ``bias`` the body-frame bias torque.
    """
    theta = z[6:9]
    dq = ca.vertcat(ca.sqrt(1.0 - 0.25 * ca.dot(theta, theta)), 0.5 * theta)
    q_star = xs[6:10]
    q = model._quat_product(q_star, dq)
    x = ca.vertcat(xs[0:3] + z[0:3], xs[3:6] + z[3:6], q)
    jm, jinvm = ca.reshape(j, 3, 3), ca.reshape(jinv, 3, 3)
    f = model.rigid_body_rhs(x, us + v, jm, jinvm)
    w_dot = f[0:3] + ca.mtimes(jinvm, bias)
    rel = ca.vertcat(0, x[0:3] + model._dcm_columns(q)[0])  # ω − ω_LVLH (A3), ω_orb = 1
    rel_star = ca.vertcat(0, xs[0:3] + model._dcm_columns(q_star)[0])
    # θ = 2 vec(δq) and δq̇ = ½ (δq ⊗ [0; rel] − [0; rel*] ⊗ δq), from q = q* ⊗ δq
    theta_dot = (model._quat_product(dq, rel) - model._quat_product(rel_star, dq))[1:4]
    return ca.vertcat(w_dot - ws_dot, v, theta_dot)


@lru_cache(maxsize=1)
def _chart_derivatives() -> ca.Function:
    """``F(z, v)`` and its Jacobians at one node, stacked (inputs of :func:`chart_rhs`)."""
    z = ca.SX.sym("z", N_CHART)
    v = ca.SX.sym("v", N_CHART_CONTROLS)
    xs = ca.SX.sym("xs", 10)
    us = ca.SX.sym("us", 3)
    ws_dot = ca.SX.sym("ws_dot", 3)
    j = ca.SX.sym("j", 9)
    jinv = ca.SX.sym("jinv", 9)
    bias = ca.SX.sym("bias", 3)
    big_f = chart_rhs(z, v, xs, us, ws_dot, j, jinv, bias)
    outs = [big_f, ca.jacobian(big_f, z), ca.jacobian(big_f, v)]
    stacked = ca.cse(ca.densify(ca.vertcat(*[ca.vec(o.T) for o in outs])))
    return ca.Function("chart", [z, v, xs, us, ws_dot, j, jinv, bias], [stacked])


@lru_cache(maxsize=1)
def chart_sparsity() -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
    """Structural non-zeros of ``∂F/∂z`` (9, 9) and ``∂F/∂v`` (9, 3), as booleans."""
    z = ca.SX.sym("z", N_CHART)
    v = ca.SX.sym("v", N_CHART_CONTROLS)
    big_f = chart_rhs(
        z, v, ca.SX.sym("xs", 10), ca.SX.sym("us", 3), ca.SX.sym("w", 3), ca.SX.sym("j", 9),
        ca.SX.sym("ji", 9), ca.SX.sym("b", 3),
    )  # fmt: skip
    masks = []
    for var in (z, v):
        sp_ = ca.jacobian(big_f, var).sparsity()
        mask = np.zeros((sp_.size1(), sp_.size2()), dtype=bool)
        for r, c in zip(*sp_.get_triplet(), strict=True):
            mask[r, c] = True
        mask.setflags(write=False)
        masks.append(mask)
    return masks[0], masks[1]


#: A model error in the chart's scaled units, ``(ΔĴ (3, 3), τ̂ (3,))``; ``None`` for a part
#: the estimate does not have (:meth:`zpm.correction.scp.ScpPlanner.scaled_error`).
ScaledError = tuple[FloatArray | None, FloatArray | None]
#: No model error.
NO_ERROR: ScaledError = (None, None)


@dataclass(frozen=True)
class ChartPoint:
    """``F`` (K, 9), ``∂F/∂z`` (K, 9, 9) and ``∂F/∂v`` (K, 9, 3) at K nodes (scaled)."""

    f: FloatArray
    fz: FloatArray
    fv: FloatArray


class ChartModel:
    """Dynamics of the deviation from the nominal, ``ż = F(z, v, t)``, with a model error.

    ``z = [ω − ω*, h − h*, θ]`` and ``v = u − u*`` in the scaled units of
    docs/method.md §5.4, ``q = q* ⊗ δq(θ)`` (module docstring).  ``F`` is exact
    (no linearisation): the ω rows are the plant's ``ω̇`` with inertia
    ``J + ΔJ`` and the bias torque, less the nominal's ``ω̇*`` in the model
    (zero error); ``ḣ − ḣ* = v``; the θ rows are the kinematics of the
    relative attitude.  ``nominal`` holds the nominal ``[ω*, h*, q*]`` (K, 10) and
    ``u*`` (K, 3) at the nodes, scaled.
    """

    def __init__(self, x_nominal: FloatArray, u_nominal: FloatArray, inertia: FloatArray) -> None:
        self.xs = np.ascontiguousarray(x_nominal, dtype=float)
        self.us = np.ascontiguousarray(u_nominal, dtype=float)
        self.k = self.xs.shape[0]
        self.j_model = np.asarray(inertia, dtype=float)
        zero = np.zeros((self.k, N_CHART))
        # ω̇* of the model itself: F's ω rows at z = 0, v = 0 with no error and ω̇* = 0
        self.ws_dot = np.zeros((self.k, 3))
        self.ws_dot = self.evaluate(zero, zero[:, :3]).f[:, 0:3].copy()

    def evaluate(self, z: FloatArray, v: FloatArray, error: ScaledError = NO_ERROR) -> ChartPoint:
        """``F`` and its Jacobians at ``z`` (K, 9), ``v`` (K, 3) with the model ``error``."""
        delta_inertia, bias = error
        j = self.j_model if delta_inertia is None else self.j_model + delta_inertia
        b = np.zeros(3) if bias is None else np.asarray(bias, dtype=float)
        k = self.k
        out = _evaluator(k, _chart_derivatives())(
            z, v, self.xs, self.us, self.ws_dot, j.ravel(order="F"),
            np.linalg.inv(j).ravel(order="F"), b,
        )  # fmt: skip
        n, m = N_CHART, N_CHART_CONTROLS
        return ChartPoint(
            f=out[:, 0:n],
            fz=out[:, n : n + n * n].reshape(k, n, n),
            fv=out[:, n + n * n :].reshape(k, n, m),
        )
