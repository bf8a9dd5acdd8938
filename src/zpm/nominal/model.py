"""CasADi model of the ZPM optimal control problems, in scaled units (docs/method.md §2, §5).

Scaling (docs/method.md §5.4): with ``J_ref`` a representative inertia (the mean
principal moment) the problem is written in

* time ``t̂ = ω_orb t``, rate ``ω̂ = ω / ω_orb``,
* inertia ``Ĵ = J / J_ref``, momentum and slack ``ĥ = h / (J_ref ω_orb)``,
* torque ``û = u / (J_ref ω_orb²)``,

in which (D1)–(D3), (A4) keep their form with ``ω̂_orb = 1``.  The parameter
vector of every function here is ``p = [vec Ĵ (9), vec Ĵ⁻¹ (9), ĥ_max²,
x̂_0 (n), x̂_f (10), τ̂_d (3)]`` so one transcription serves every scenario;
``τ̂_d = τ_d / (J_ref ω_orb²)`` is the constant body-frame disturbance torque of
(D1), zero in a nominal design (docs/method.md §9) and the true plant's bias in the
recoverability oracle (docs/method.md §11).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import casadi as ca
import numpy as np

from zpm.state import MOMENTUM, OMEGA, QUATERNION, SLACK
from zpm.types import FloatArray

#: The formulations, by their canonical names: ``"inequality"`` (formulation Z, the
#: momentum bound ``|h| <= h_max`` as an inequality path constraint at every node) and
#: ``"slack"`` (formulation S, slack state ``a`` with the path equality ``|h|² + a² = h_max²``).
FORMULATIONS = ("inequality", "slack")
#: Older names still accepted everywhere a formulation is named: ``"zpm"`` is formulation Z.
FORMULATION_ALIASES = {"zpm": "inequality"}


def canonical_formulation(name: str) -> str:
    """The canonical name of formulation ``name`` (an alias such as ``"zpm"`` accepted).

    Raises ``ValueError`` for a name that is neither a formulation nor an alias.
    """
    canonical = FORMULATION_ALIASES.get(name, name)
    if canonical not in FORMULATIONS:
        names = ", ".join(repr(f) for f in (*FORMULATIONS, *FORMULATION_ALIASES))
        raise ValueError(f"formulation must be one of {names}, got {name!r}")
    return canonical


@dataclass(frozen=True)
class Scales:
    """Reference units of the scaled problem (docs/method.md §5.4), in the caller's units."""

    inertia: float  # J_ref
    orbit_rate: float  # ω_orb, also the rate unit

    @property
    def time(self) -> float:
        """Time unit ``1/ω_orb``."""
        return 1.0 / self.orbit_rate

    @property
    def rate(self) -> float:
        """Rate unit ``ω_orb``."""
        return self.orbit_rate

    @property
    def momentum(self) -> float:
        """Momentum unit ``J_ref ω_orb``."""
        return self.inertia * self.orbit_rate

    @property
    def torque(self) -> float:
        """Torque unit ``J_ref ω_orb²``."""
        return self.inertia * self.orbit_rate**2

    def state(self, formulation: str) -> FloatArray:
        """Unit of each state component: ``x = x̂ · state``."""
        base = [self.rate] * 3 + [self.momentum] * 3 + [1.0] * 4
        return np.array(base + ([self.momentum] if formulation == "slack" else []))

    def control(self, formulation: str) -> FloatArray:
        """Unit of each control component: ``u = û · control``."""
        return np.full(4 if formulation == "slack" else 3, self.torque)

    def cost(self, formulation: str) -> float:
        """Unit of the cost functional (torque² · time)."""
        return self.torque**2 * self.time

    def costate(self, formulation: str) -> FloatArray:
        """Unit of each costate component: ``λ = λ̂ · costate`` (cost per state unit)."""
        return self.cost(formulation) / self.state(formulation)

    def path_multiplier(self, formulation: str) -> float:
        """Unit of the path multiplier ``μ`` (H1): cost per time per path unit."""
        return self.cost(formulation) / (self.time * self.path(formulation))

    def torque_multiplier(self, formulation: str) -> float:
        """Unit of the multiplier of ``uᵀu − τ_max² ≤ 0``: cost per time per torque²."""
        return self.cost(formulation) / (self.time * self.torque**2)

    def path(self, formulation: str) -> float:
        """Unit of the path function: ``hᵀh`` for Z, ``ġ = 2hᵀu + a u_a`` for S."""
        if formulation == "slack":
            return self.momentum * self.torque
        return self.momentum**2


def torque_row(scales: Scales, torque_max: float) -> tuple[float, float]:
    """``(σ, σ τ̂_max²)`` with ``σ = 1/max(1, τ̂_max²)``: the parameters of the torque row
    ``σ ûᵀû − σ τ̂_max² ≤ 0``, the limit ``|u| ≤ τ_max`` of docs/method.md §10.4 in scaled units.

    Written as ``ûᵀû − τ̂_max² ≤ 0`` the row has the value ``≈ −τ̂_max²`` when the
    limit is loose (``τ_max`` = 10⁶ ft·lbf on the ISS: ``τ̂_max² ≈ 7·10⁸``).  IPOPT's
    slack of the row then starts near ``τ̂_max²`` with multiplier 1, that
    complementarity dominates the adaptive barrier update, the barrier parameter
    jumps to 10⁶ at the first iterations and the solve never recovers
    (``Maximum_Iterations_Exceeded``).  Divided by ``τ̂_max²`` the row lies in
    ``[−1, 0]`` wherever it holds, whatever ``τ_max``.  A limit below the torque unit
    (``τ̂_max ≤ 1``, every binding ISS limit) already gives a row of order one; it is
    left as it is (``σ = 1``), like IPOPT's own gradient scaling that scales rows
    down and never up: dividing it by ``τ̂_max² < 1`` would start its multiplier
    ``ν̂`` at ``1/τ̂_max²`` and took 13A.1 (Z) with a limit of 0.8 and 0.9 of its
    unlimited peak from 50 to 79 and 101 iterations.  ``σ`` is
    continuous in ``τ_max`` and computed as ``(J_ref ω_orb² / τ_max)²``, so even an
    absurd ``τ_max`` gives no overflow.
    """
    inv2 = (scales.torque / float(torque_max)) ** 2  # 1/τ̂_max²
    return (inv2, 1.0) if inv2 < 1.0 else (1.0, 1.0 / inv2)


def torque_multiplier_factor(scales: Scales, formulation: str, torque_max: float) -> float:
    """``ν / μ̂_σ``: the multiplier ``ν`` of ``uᵀu − τ_max² ≤ 0`` (physical units) per
    unit of the NLP's multiplier ``μ̂_σ`` of the scaled row of :func:`torque_row`.

    ``μ̂_σ (σ ûᵀû − σ τ̂_max²) = (σ μ̂_σ)(ûᵀû − τ̂_max²)``, so ``ν̂ = σ μ̂_σ`` and
    ``ν = ν̂ ·`` :meth:`Scales.torque_multiplier`.
    """
    return torque_row(scales, torque_max)[0] * scales.torque_multiplier(formulation)


def n_states(formulation: str) -> int:
    """Number of states: 10 ``[ω, h, q]`` for formulation Z, 11 with the slack ``a`` for S."""
    return 11 if formulation == "slack" else 10


def n_controls(formulation: str) -> int:
    """Number of controls: the CMG torque ``u`` (3) for formulation Z, and ``u_a`` for S."""
    return 4 if formulation == "slack" else 3


def n_params(formulation: str) -> int:
    """Length of the parameter vector of :func:`pack_params` (without the torque-limit
    and lowest-peak entries): ``J``, ``J⁻¹``, ``h_max²``, ``x0``, ``xf``, ``τ_d``.
    """
    return 9 + 9 + 1 + n_states(formulation) + 10 + 3


def _quat_product(q: ca.SX, p: ca.SX) -> ca.SX:
    """Hamilton product (docs/method.md §1), symbolic."""
    q0, qv = q[0], q[1:4]
    p0, pv = p[0], p[1:4]
    return ca.vertcat(q0 * p0 - ca.dot(qv, pv), q0 * pv + p0 * qv + ca.cross(qv, pv))


#: The Hamilton product of docs/method.md §1 on symbolic quaternions (public name).
quat_product = _quat_product


def _dcm_columns(q: ca.SX) -> tuple[ca.SX, ca.SX]:
    """Columns C2 and C3 of (A2)."""
    q0, q1, q2, q3 = q[0], q[1], q[2], q[3]
    c2 = ca.vertcat(2 * (q1 * q2 + q0 * q3), 1 - 2 * (q1**2 + q3**2), 2 * (q2 * q3 - q0 * q1))
    c3 = ca.vertcat(2 * (q1 * q3 - q0 * q2), 2 * (q2 * q3 + q0 * q1), 1 - 2 * (q1**2 + q2**2))
    return c2, c3


def unpack_params(p: ca.SX, formulation: str) -> dict[str, ca.SX]:
    """Named parts of the symbolic parameter vector ``p`` laid out as by :func:`pack_params`."""
    n = n_states(formulation)
    return {
        "J": ca.reshape(p[0:9], 3, 3),
        "Jinv": ca.reshape(p[9:18], 3, 3),
        "hmax2": p[18],
        "x0": p[19 : 19 + n],
        "xf": p[19 + n : 29 + n],
        "bias": p[29 + n : 32 + n],
    }


def pack_params(
    inertia: FloatArray,
    h_max: float,
    x0: FloatArray,
    xf: FloatArray,
    bias: FloatArray | None = None,
) -> FloatArray:
    """Parameter vector in scaled units (column-major vec, as CasADi reshapes).

    ``bias`` is the scaled constant disturbance torque ``τ̂_d`` (3,), zero when omitted.
    """
    j = np.asarray(inertia, dtype=float)
    tau = np.zeros(3) if bias is None else np.asarray(bias, dtype=float).reshape(3)
    return np.concatenate(
        [j.ravel(order="F"), np.linalg.inv(j).ravel(order="F"), [h_max**2], x0, xf, tau]
    )


def rigid_body_rhs(x: ca.SX, u: ca.SX, j: ca.SX, jinv: ca.SX, bias: ca.SX | None = None) -> ca.SX:
    """(D1), (D2), (A4) with ``ω_orb = 1`` for ``x = [ω, h, q]``, ``u`` the CMG torque.

    ``bias`` is the constant disturbance ``τ̂_d`` of (D1) (none when omitted).
    """
    omega, h, q = x[OMEGA], x[MOMENTUM], x[QUATERNION]
    c2, c3 = _dcm_columns(q)
    tau_gg = 3.0 * ca.cross(c3, ca.mtimes(j, c3))  # (D3)
    torque = -ca.cross(omega, ca.mtimes(j, omega) + h) - u + tau_gg
    if bias is not None:
        torque = torque + bias  # τ_d; adding an exact zero leaves a nominal's bits unchanged
    omega_dot = ca.mtimes(jinv, torque)  # (D1)
    rel = omega + c2  # ω − ω_LVLH, (A3) with ω_orb = 1
    q_dot = 0.5 * _quat_product(q, ca.vertcat(0, rel))  # (A4)
    return ca.vertcat(omega_dot, u, q_dot)  # (D2): ḣ = u


@dataclass(frozen=True)
class ModelFunctions:
    """The CasADi functions of one formulation (:func:`model_functions`), scaled units.

    ``dynamics`` ``f(x, u, p)``, ``running_cost`` ``L(x, u, p)``, ``path`` ``g(x, u, p)``,
    the boundary residuals ``initial(x, p)`` and ``terminal(x, p)``, and the
    ``hamiltonian`` ``H(x, u, λ, μ, p)`` of (H1).
    """

    dynamics: ca.Function
    running_cost: ca.Function
    path: ca.Function
    initial: ca.Function
    terminal: ca.Function
    hamiltonian: ca.Function


def model_functions(
    formulation: str, torque_limit: bool = False, peak: bool = False
) -> ModelFunctions:
    """CasADi functions of formulation ``"inequality"`` (Z, docs/method.md §5.1) or ``"slack"``
    (S, §5.2); the alias ``"zpm"`` is formulation Z.

    With ``torque_limit`` the parameter vector has two more entries, ``σ`` and
    ``σ τ̂_max²`` (:func:`torque_row`), and the path function a second row
    ``σ ûᵀû − σ τ̂_max² ≤ 0``, the CMG torque limit ``|u| ≤ τ_max`` of
    docs/method.md §10.4 scaled to order one (see :func:`torque_row` for why); ``μ`` in
    the Hamiltonian then has two entries, the second the multiplier of this row
    (:func:`torque_multiplier_factor` maps it to the multiplier of ``uᵀu − τ_max² ≤ 0``).
    With ``peak`` (lowest-peak design, formulation Z only) two more entries
    follow, the weight ``ŵ`` and the free bound ``γ̂``, and the momentum row
    becomes ``ĥᵀĥ − γ̂ ≤ 0`` (docs/method.md §10.4).
    """
    formulation = canonical_formulation(formulation)
    n, m = n_states(formulation), n_controls(formulation)
    x = ca.SX.sym("x", n)
    u = ca.SX.sym("u", m)
    if peak and formulation != "inequality":
        raise ValueError("the lowest-peak design (peak_weight) is a formulation Z problem")
    n_p = n_params(formulation)
    p = ca.SX.sym("p", n_p + (2 if torque_limit else 0) + (2 if peak else 0))
    lam = ca.SX.sym("lam", n)
    mu = ca.SX.sym("mu", 2 if torque_limit else 1)
    par = unpack_params(p, formulation)
    rb = rigid_body_rhs(x[0:10], u[0:3], par["J"], par["Jinv"], par["bias"])
    h = x[MOMENTUM]
    if formulation == "slack":
        f = ca.vertcat(rb, u[3])  # ȧ = u_a
        lagrangian = 0.5 * ca.sumsqr(u)  # (S)
        path = 2.0 * ca.dot(h, u[0:3]) + x[SLACK] * u[3]  # ġ of (S1)
    else:
        f = rb
        lagrangian = ca.sumsqr(u)  # (Z)
        bound = p[p.numel() - 1] if peak else par["hmax2"]  # γ̂ (free) or ĥ_max²
        path = ca.sumsqr(h) - bound  # hᵀh − h_max² ≤ 0, or hᵀh − γ ≤ 0
    x0 = par["x0"]
    xf = par["xf"]
    qf_conj = ca.vertcat(xf[6], -xf[7:10])
    # method.md §5.3
    terminal = ca.vertcat(x[0:6] - xf[0:6], _quat_product(qf_conj, x[QUATERNION])[1:4])
    if torque_limit:
        path = ca.vertcat(path, p[n_p] * ca.sumsqr(u[0:3]) - p[n_p + 1])  # σ(ûᵀû − τ̂²) ≤ 0
        ham = lagrangian + ca.dot(lam, f) + ca.dot(mu, path)  # (H1)
    else:
        ham = lagrangian + ca.dot(lam, f) + mu * path  # (H1)
    return ModelFunctions(
        dynamics=ca.Function("f", [x, u, p], [f], ["x", "u", "p"], ["f"]),
        running_cost=ca.Function("L", [x, u, p], [lagrangian], ["x", "u", "p"], ["L"]),
        path=ca.Function("g", [x, u, p], [path], ["x", "u", "p"], ["g"]),
        initial=ca.Function("b0", [x, p], [x - x0], ["x", "p"], ["b0"]),
        terminal=ca.Function("bN", [x, p], [terminal], ["x", "p"], ["bN"]),
        hamiltonian=ca.Function(
            "H", [x, u, lam, mu, p], [ham], ["x", "u", "lam", "mu", "p"], ["H"]
        ),
    )


@lru_cache(maxsize=8)
def model_functions_cached(
    formulation: str, torque_limit: bool = False, peak: bool = False
) -> ModelFunctions:
    """:func:`model_functions`, built once per formulation and options."""
    return model_functions(formulation, torque_limit, peak)
