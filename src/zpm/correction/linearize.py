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
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from functools import lru_cache

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike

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


#: Stacked output width per node.
_WIDTH = sum(rows * cols for rows, cols in _BLOCKS)


class _Evaluator:
    """:func:`_derivatives` mapped over ``k`` nodes, called through CasADi's buffer API.

    The buffer interface reads the inputs from and writes the outputs to
    NumPy arrays in place (no ``DM`` round trip, which costs more than the
    derivatives themselves here).  A buffer is not reentrant, so each
    thread gets its own evaluators (:func:`_evaluator`).
    """

    def __init__(self, k: int) -> None:
        self._fn = _derivatives().map(k)
        self._buffer, self._call = self._fn.buffer()
        # column-major (rows, k) inputs are row-major (k, rows) arrays
        self.x = np.zeros((k, N_FULL))
        self.u = np.zeros((k, N_CONTROLS))
        self.lam = np.zeros((k, N_FULL))
        self.mu = np.zeros((k, 1))
        self.p = np.zeros((k, model.n_params("slack")))
        self.out = np.zeros((k, _WIDTH))
        # (the stubs list a size argument the Python binding does not take; it checks the
        # buffer's length itself)
        for i, arr in enumerate((self.x, self.u, self.lam, self.mu, self.p)):
            self._buffer.set_arg(i, arr.reshape(-1).data)  # type: ignore[call-arg]
        self._buffer.set_res(0, self.out.reshape(-1).data)  # type: ignore[call-arg]

    def __call__(
        self, x: FloatArray, u: FloatArray, lam: FloatArray, mu: FloatArray, p: FloatArray
    ) -> FloatArray:
        self.x[:] = x
        self.u[:] = u
        self.lam[:] = lam
        self.mu[:, 0] = mu
        self.p[:] = p
        self._call()
        if self._buffer.ret() != 0:
            raise RuntimeError("CasADi evaluation of the linearisation failed")
        return self.out.copy()


_local = threading.local()


def _evaluator(k: int) -> _Evaluator:
    cache: dict[int, _Evaluator] | None = getattr(_local, "evaluators", None)
    if cache is None:
        cache = _local.evaluators = {}
    ev = cache.get(k)
    if ev is None:
        if len(cache) >= 64:
            cache.clear()
        ev = cache[k] = _Evaluator(k)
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
