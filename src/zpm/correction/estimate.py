"""Model-error estimation from the flight so far (docs/method.md §10.2).

The rigid-body equation with gravity gradient (D1)–(D3) is linear in the
inertia ``J`` and in a constant body-frame disturbance ``τ_d``.  Integrated
over a window ``[t_a, t_b]`` (no numerical differentiation of ``ω``):

    J (ω_b − ω_a) + ∫ [ω × (J ω) − 3 ω_orb² c₃ × (J c₃)] dt − τ_d (t_b − t_a)
        = −(h_b − h_a) − ∫ ω × h dt

With ``J = J_model + ΔJ`` the known model part moves to the right-hand side
and each window gives three equations linear in the nine unknowns
``θ = [ΔJ_xx, ΔJ_yy, ΔJ_zz, ΔJ_xy, ΔJ_xz, ΔJ_yz, τ_x, τ_y, τ_z]``.  The
windows flown so far are combined by least squares through their normal
equations, accumulated window by window (so a campaign keeps 90 numbers per
sample, not its history).

The integrals come from the caller: the batched plant integrates them with
the same RK4 stages as the state (:func:`zpm.plant.batch.simulate_batch`), a
single flight by the trapezoid rule on its dense output
(:func:`window_integrals`).  Everything is vectorised over samples
(leading axis ``S``).

Given the sensors' noise (:class:`zpm.sensors.SensorModel`) the regression is
Bayesian (docs/method.md §12.3): a prior ``θ ~ N(0, Σ₀)`` (:class:`ModelPrior`), the
window equations weighted by the noise they carry, and the posterior mean and
covariance (:attr:`ModelError.covariance`, standard deviations
:attr:`ModelError.delta_inertia_std` and :attr:`ModelError.bias_torque_std`).
Without a noise model the least squares and its results are unchanged.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from zpm.correction.laws import CorrectionError
from zpm.state import MOMENTUM, OMEGA, QUATERNION
from zpm.types import FloatArray

if TYPE_CHECKING:
    from zpm.sensors import SensorModel

#: Symmetric basis of the inertia error: xx, yy, zz, xy, xz, yz.
BASIS = np.zeros((6, 3, 3))
for _i, (_r, _c) in enumerate(((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))):
    BASIS[_i, _r, _c] = BASIS[_i, _c, _r] = 1.0
BASIS.setflags(write=False)

#: Integrand rows: six inertia-basis rows, then ``ω × h``.
N_INTEGRANDS = 7
N_PARAMETERS = 9

#: Window length (s) of the estimator's equations.  Short windows keep the
#: equations many and the integrals accurate; the least squares combines them.
DEFAULT_WINDOW_S = 100.0

#: Estimates are not trusted (zero is used) while the regression matrix is this badly
#: conditioned in the scaled unknowns.
CONDITION_LIMIT = 1e8


def nadir(q: FloatArray) -> FloatArray:
    """``c₃``: the LVLH z axis (nadir) in body axes, third column of (A2); (..., 4) → (..., 3)."""
    q0, q1, q2, q3 = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack(
        [2.0 * (q1 * q3 - q0 * q2), 2.0 * (q2 * q3 + q0 * q1), 1.0 - 2.0 * (q1 * q1 + q2 * q2)],
        axis=-1,
    )


def integrand(x: ArrayLike, orbit_rate: float) -> FloatArray:
    """Rows ``ω × (E_i ω) − 3 ω_orb² c₃ × (E_i c₃)`` (i = 1..6) and ``ω × h``: (..., 7, 3)."""
    xs = np.asarray(x, dtype=float)
    w, h = xs[..., OMEGA], xs[..., MOMENTUM]
    q = xs[..., QUATERNION] / np.linalg.norm(xs[..., QUATERNION], axis=-1, keepdims=True)
    c3 = nadir(q)
    ew = _basis_times(w)  # (..., 6, 3): E_i ω
    ec = _basis_times(c3)
    gyro = np.cross(w[..., None, :], ew)
    grav = np.cross(c3[..., None, :], ec)
    rows = gyro - 3.0 * orbit_rate**2 * grav
    return np.concatenate([rows, np.cross(w, h)[..., None, :]], axis=-2)


def _basis_times(v: FloatArray) -> FloatArray:
    """``E_i v`` for the six basis matrices, (..., 3) → (..., 6, 3).

    Written as explicit sums in a fixed order (no einsum, no BLAS), like every
    reduction over samples here: a campaign sample must get the same bits whatever
    the size of the batch it is flown in.
    """
    out = np.zeros(v.shape[:-1] + (6, 3))
    for k in range(3):
        out += BASIS[:, :, k] * v[..., None, None, k]
    return out


def window_integrals(times: ArrayLike, states: ArrayLike, orbit_rate: float) -> FloatArray:
    """Trapezoid integral of :func:`integrand` over a sampled flight ``(T,)``, ``(T, 10)``."""
    t = np.asarray(times, dtype=float)
    g = integrand(states, orbit_rate)
    return np.asarray(np.trapezoid(g, t, axis=0), dtype=float)


#: Off-diagonal (and diagonal) inertia elements smaller than this fraction of
#: ``J_ref`` get the prior width of one this size: a model with a zero product of
#: inertia must not be told that its error there is exactly zero.
PRIOR_ELEMENT_FLOOR = 0.01

#: The window equations' noise floor (momentum units, per axis): with every sensor
#: noise zero the Bayesian weights would be infinite.
EQUATION_NOISE_FLOOR = 1e-3


@dataclass(frozen=True)
class ModelPrior:
    """The prior ``θ ~ N(0, Σ₀)`` of the Bayesian regression (docs/method.md §12.3).

    ``Σ₀`` is diagonal: each inertia element's error has σ ``inertia_frac · |J_ij|``
    (at least ``inertia_frac · PRIOR_ELEMENT_FLOOR · J_ref``), each bias axis σ
    ``bias_torque`` (torque units).  The defaults, 10 % and 1 torque unit, are wide
    against what zpm's campaigns draw (±5 % uniform, σ 2.9 %; ±0.5 uniform, σ 0.29)
    so that the data, not the prior, set the estimate once the maneuver has excited
    it, and narrow against a wild first estimate: the 5–64 ft·lbf biases of issue 20's
    failures sit 5 to 64 prior σ out.
    """

    inertia_frac: float = 0.1
    bias_torque: float = 1.0

    def __post_init__(self) -> None:
        for name in ("inertia_frac", "bias_torque"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float | np.number):
                raise CorrectionError(f"prior: {name} must be a number, got {value!r}")
            if not (np.isfinite(value) and value > 0.0):
                raise CorrectionError(f"prior: {name} must be positive and finite, got {value}")

    def std(self, model_inertia: ArrayLike) -> FloatArray:
        """Prior σ of ``θ`` (9,), physical units, for the model inertia."""
        j = np.asarray(model_inertia, dtype=float)
        j_ref = float(np.trace(j) / 3.0)
        elements = np.array([j[r, c] for r, c in ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))])
        inertia = self.inertia_frac * np.maximum(np.abs(elements), PRIOR_ELEMENT_FLOOR * j_ref)
        return np.concatenate([inertia, np.full(3, float(self.bias_torque))])


def _inertia_matrix(theta6: FloatArray) -> FloatArray:
    """(S, 6) element values → (S, 3, 3) symmetric matrices."""
    out = np.zeros(theta6.shape[:-1] + (3, 3))
    for i in range(6):
        out += theta6[..., i, None, None] * BASIS[i]
    return out


@dataclass(frozen=True)
class ModelError:
    """Estimated plant-minus-model error: inertia ``delta_inertia`` (S, 3, 3) and bias (S, 3).

    ``windows`` counts the equations' windows, ``condition`` the regression
    matrix's condition number (scaled unknowns); ``trusted`` says the estimate is
    used (enough windows, condition below :data:`CONDITION_LIMIT`; a Bayesian
    estimate is trusted from its first window, its prior keeping it bounded).
    ``covariance`` (S, 9, 9) is the Bayesian posterior covariance of
    ``θ = [ΔJ_xx, ΔJ_yy, ΔJ_zz, ΔJ_xy, ΔJ_xz, ΔJ_yz, τ_x, τ_y, τ_z]`` (physical units),
    ``None`` for the plain least squares.  ``posterior`` (S, 9) is the posterior
    mean ``θ̂`` when the values are :meth:`significant`'s shrunk ones, else ``None``.
    ``momentum_std`` is the per-axis σ of the measured momentum the plans start from
    (the sensors' telemetry noise; 0 without sensors), for
    :func:`zpm.correction.uncertainty.momentum_margin`.
    """

    delta_inertia: FloatArray
    bias_torque: FloatArray
    windows: int
    condition: FloatArray
    trusted: NDArray[np.bool_]
    covariance: FloatArray | None = None
    posterior: FloatArray | None = None
    momentum_std: float = 0.0

    def significant(self) -> ModelError:
        """The estimate as far as it is significant (docs/method.md §12.4).

        Each parameter's posterior mean ``θ̂_i`` is scaled by
        ``θ̂_i² / (θ̂_i² + σ_i²)``: half of it at one posterior σ, 80 % at two,
        nothing of a value lost in its own uncertainty, so that an estimate the
        data do not yet support does not move the plan.  The covariance is kept and
        ``posterior`` holds ``θ̂``.  A plain least-squares estimate (no covariance)
        is returned unchanged.
        """
        sd = self.std
        if sd is None:
            return self
        theta = self.parameters
        power = theta**2
        total = power + sd**2
        factor = np.divide(power, total, out=np.zeros_like(power), where=total > 0.0)
        used = theta * factor
        return ModelError(
            _inertia_matrix(used[:, 0:6]),
            used[:, 6:9].copy(),
            self.windows,
            self.condition,
            self.trusted,
            self.covariance,
            theta if self.posterior is None else self.posterior,
            self.momentum_std,
        )

    @classmethod
    def zero(cls, samples: int = 1) -> ModelError:
        """No error (zero inertia and bias, no window) for ``samples`` samples."""
        return cls(
            np.zeros((samples, 3, 3)),
            np.zeros((samples, 3)),
            0,
            np.full(samples, np.inf),
            np.zeros(samples, dtype=bool),
        )

    @property
    def parameters(self) -> FloatArray:
        """``θ`` (S, 9) in the order of :attr:`covariance`."""
        dj = self.delta_inertia
        elements = [dj[:, r, c] for r, c in ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))]
        return np.concatenate([np.stack(elements, axis=-1), self.bias_torque], axis=-1)

    @property
    def std(self) -> FloatArray | None:
        """Posterior σ of ``θ`` (S, 9), or ``None`` without a covariance."""
        if self.covariance is None:
            return None
        return np.sqrt(np.maximum(np.einsum("sii->si", self.covariance), 0.0))

    @property
    def delta_inertia_std(self) -> FloatArray | None:
        """Posterior σ of each inertia element (S, 3, 3), or ``None``."""
        sd = self.std
        return None if sd is None else _inertia_matrix(sd[:, 0:6])

    @property
    def bias_torque_std(self) -> FloatArray | None:
        """Posterior σ of each bias axis (S, 3), or ``None``."""
        sd = self.std
        return None if sd is None else sd[:, 6:9]

    def sample(self, i: int) -> ModelError:
        """The estimate of sample ``i`` as a one-sample estimate."""
        return ModelError(
            self.delta_inertia[i : i + 1],
            self.bias_torque[i : i + 1],
            self.windows,
            self.condition[i : i + 1],
            self.trusted[i : i + 1],
            None if self.covariance is None else self.covariance[i : i + 1],
            None if self.posterior is None else self.posterior[i : i + 1],
            self.momentum_std,
        )


def _cross(v: FloatArray) -> FloatArray:
    """``[v×]`` (..., 3) → (..., 3, 3)."""
    out = np.zeros(v.shape + (3,))
    out[..., 0, 1], out[..., 0, 2] = -v[..., 2], v[..., 1]
    out[..., 1, 0], out[..., 1, 2] = v[..., 2], -v[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -v[..., 1], v[..., 0]
    return out


def integral_noise(
    weights: ArrayLike,
    states: ArrayLike,
    model_inertia: ArrayLike,
    orbit_rate: float,
    noise: SensorModel,
) -> FloatArray:
    """Covariance (…, 3, 3) the measurement noise gives a window's integrals, to first order.

    ``states`` (…, K, 10) are the measured samples of the window and ``weights``
    (K,) their quadrature weights (trapezoid).  At each sample the equation's
    integrand moves by ``A_ω δω + A_h δh + A_θ δθ`` with
    ``A_ω = [ω×] J − [(J ω)×] − [h×]``, ``A_h = [ω×]``,
    ``A_θ = −3 ω_orb² ([c₃×] J − [(J c₃)×]) [c₃×]`` (``δc₃ = [c₃×] δθ``), and the
    samples' noises are independent: ``Σ_k w_k² (σ_ω² A_ω A_ωᵀ + σ_h² A_h A_hᵀ +
    σ_q² A_θ A_θᵀ)``.
    """
    x = np.asarray(states, dtype=float)
    w = np.asarray(weights, dtype=float)
    j = np.asarray(model_inertia, dtype=float)
    om, h = x[..., OMEGA], x[..., MOMENTUM]
    q = x[..., QUATERNION] / np.linalg.norm(x[..., QUATERNION], axis=-1, keepdims=True)
    c3 = nadir(q)
    a_w = _cross(om) @ j - _cross(om @ j.T) - _cross(h)
    a_h = _cross(om)
    a_q = -3.0 * orbit_rate**2 * (_cross(c3) @ j - _cross(c3 @ j.T)) @ _cross(c3)
    per = (
        noise.sigma_rate**2 * a_w @ np.swapaxes(a_w, -1, -2)
        + noise.sigma_momentum**2 * a_h @ np.swapaxes(a_h, -1, -2)
        + noise.sigma_attitude**2 * a_q @ np.swapaxes(a_q, -1, -2)
    )
    return np.asarray(np.sum((w**2)[:, None, None] * per, axis=-3), dtype=float)


def trapezoid_weights(times: ArrayLike) -> FloatArray:
    """Trapezoid-rule weights of samples at ``times`` (K,)."""
    t = np.asarray(times, dtype=float)
    w = np.zeros(t.size)
    d = np.diff(t)
    w[:-1] += d / 2.0
    w[1:] += d / 2.0
    return w


class Accumulator:
    """Normal equations of the window equations for ``S`` samples.

    Call :meth:`start` at the beginning of a window, :meth:`add` with integral
    increments as the flight goes on, :meth:`close` at the window's end;
    :meth:`estimate` solves the least squares of all closed windows.
    Unknowns are scaled by ``J_ref`` and ``J_ref ω_orb²`` so that their
    magnitudes are comparable.

    With ``noise`` (the sensors the measured states come from) or ``prior`` the
    estimate is Bayesian (docs/method.md §12.3).  Adjacent windows share their end
    points, so their equations' end-point noise ``n`` (``J δω + δh`` of a measured
    state, covariance ``Σ_n = σ_ω² J Jᵀ + σ_h² I``) is correlated: window ``k`` carries
    ``n_k − n_{k−1}``.  The sums of the equations of the first ``k`` windows,
    ``Y_k = Ψ_k θ + n_k − n_0``, carry independent noises once the start's ``n_0`` is an
    unknown of its own (prior ``N(0, Σ_n)``, marginalised away); each ``Y_k`` is
    weighted by ``(Σ_n + Σ_I,k)⁻¹``, ``Σ_I,k`` the noise of the integrals summed so far
    (:func:`integral_noise`, from :meth:`add_samples`).  The gyro noise the
    measured ``Δω`` brings into the inertia columns themselves (errors in variables)
    is removed from the normal equations on average.  :meth:`add` and
    :meth:`add_rk4` carry no integral noise (the plant's true states).
    """

    #: window length (s): the batched plant closes a window at the first command
    #: update this long after the last
    window_s: float = DEFAULT_WINDOW_S

    def __init__(
        self,
        model_inertia: ArrayLike,
        orbit_rate: float,
        samples: int,
        *,
        prior: ModelPrior | None = None,
        noise: SensorModel | None = None,
    ) -> None:
        self.j_model = np.asarray(model_inertia, dtype=float)
        self.orbit_rate = float(orbit_rate)
        self.j_ref = float(np.trace(self.j_model) / 3.0)
        self.samples = int(samples)
        self.theta_model = np.array(
            [self.j_model[r, c] for r, c in ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))]
        )
        self.normal = np.zeros((samples, N_PARAMETERS, N_PARAMETERS))
        self.rhs = np.zeros((samples, N_PARAMETERS))
        self.windows = 0
        self._t_a = 0.0
        self._x_a = np.zeros((samples, 10))
        self._integral = np.zeros((samples, N_INTEGRANDS, 3))
        self._open = False
        self.bayesian = prior is not None or noise is not None
        self.prior = prior if prior is not None else ModelPrior()
        self.noise = noise
        self._scale = np.concatenate(
            [np.full(6, self.j_ref), np.full(3, self.j_ref * self.orbit_rate**2)]
        )
        if self.bayesian:
            s_w = 0.0 if noise is None else noise.sigma_rate
            s_h = 0.0 if noise is None else noise.sigma_momentum
            self.endpoint_cov = s_w**2 * self.j_model @ self.j_model.T + (
                s_h**2 + EQUATION_NOISE_FLOOR**2
            ) * np.eye(3)
            self._window_cov = np.zeros((samples, 3, 3))
            self._summed_cov = np.zeros((samples, 3, 3))
            self._psi = np.zeros((samples, 3, N_PARAMETERS))
            self._y_sum = np.zeros((samples, 3))
            self._b_normal = np.zeros((samples, N_PARAMETERS + 3, N_PARAMETERS + 3))
            self._b_rhs = np.zeros((samples, N_PARAMETERS + 3))

    @property
    def window_start(self) -> float:
        """Start time of the open window, s."""
        return self._t_a

    def start(self, t: float, x: ArrayLike) -> None:
        """Open a window at ``t`` (s) at states ``x`` (S, 10), clearing its integrals."""
        self._t_a = float(t)
        self._x_a = np.array(x, dtype=float).reshape(self.samples, 10)
        self._integral[:] = 0.0
        if self.bayesian:
            self._window_cov[:] = 0.0
        self._open = True

    def add_rk4(self, h: float, stages: Sequence[FloatArray]) -> None:
        """Add one RK4 step of length ``h`` from its four stage states (each (S, 10)).

        The integrals take the same stages as the state (the batched plant's), with
        RK4's weights ``(1, 2, 2, 1) h / 6``.
        """
        self.add(
            (h / 6.0)
            * sum(
                c * integrand(st, self.orbit_rate)
                for c, st in zip((1.0, 2.0, 2.0, 1.0), stages, strict=True)
            )
        )

    def add(self, increment: ArrayLike) -> None:
        """Add ``∫ integrand dt`` over a piece of the open window, (S, 7, 3)."""
        self._integral += np.asarray(increment, dtype=float).reshape(self._integral.shape)

    def add_samples(self, times: ArrayLike, states: ArrayLike) -> None:
        """Add the trapezoid integral of measured samples ``(K,)``, ``(S, K, 10)`` of the window.

        A one-sample accumulator also takes ``(K, 10)``.  With a noise model the
        samples' integral noise (:func:`integral_noise`) is added to the window's.
        Consecutive calls should share their end samples (each call integrates
        between its own first and last times).  A flight loop may call it once per
        measurement with the pair ``[t_{k−1}, t_k]``: the integrals are the same, and
        the integral noise of each shared sample is counted at half its variance,
        which matters little: on 12A.1 with issue 20's coarse sensors a 100-s
        window's integral noise has σ 1.4 to 1.7 against 269 for the end points
        (momentum units, rms per axis).
        """
        t = np.asarray(times, dtype=float)
        x = np.asarray(states, dtype=float).reshape(self.samples, t.size, 10)
        if t.size < 2:
            return
        g = integrand(x, self.orbit_rate)  # (S, K, 7, 3)
        self.add(np.trapezoid(g, t, axis=1))
        if self.bayesian and self.noise is not None:
            self._window_cov += integral_noise(
                trapezoid_weights(t), x, self.j_model, self.orbit_rate, self.noise
            )

    def close(self, t: float, x: ArrayLike) -> None:
        """End the open window at ``t`` with states ``x`` (S, 10) and add its equations."""
        if not self._open:
            raise ValueError("estimator window closed before it was started")
        xb = np.asarray(x, dtype=float).reshape(self.samples, 10)
        dt = float(t) - self._t_a
        if dt > 0.0:
            dw = xb[:, OMEGA] - self._x_a[:, OMEGA]
            dh = xb[:, MOMENTUM] - self._x_a[:, MOMENTUM]
            ints = self._integral
            # Φ (S, 3, 9): columns E_i Δω + I_i, then −Δt I (the bias)
            # fixed-order sums over the small axes (see _basis_times): batch-independent bits
            phi = np.empty((self.samples, 3, N_PARAMETERS))
            phi[:, :, 0:6] = np.swapaxes(_basis_times(dw) + ints[:, 0:6], 1, 2)
            phi[:, :, 6:9] = -dt * np.eye(3)
            model = np.zeros((self.samples, 3))
            for k in range(3):
                model += dw[:, k, None] * self.j_model[None, :, k]
            for i in range(6):
                model += self.theta_model[i] * ints[:, i]
            y = -dh - ints[:, 6] - model
            scale = np.concatenate(
                [np.full(6, self.j_ref), np.full(3, self.j_ref * self.orbit_rate**2)]
            )
            phi_s = phi * scale
            for r in range(3):
                self.normal += phi_s[:, r, :, None] * phi_s[:, r, None, :]
                self.rhs += phi_s[:, r, :] * y[:, r, None]
            if self.bayesian:
                self._close_bayesian(phi_s, y)
            self.windows += 1
        self.start(t, xb)

    def _close_bayesian(self, phi_s: FloatArray, y: FloatArray) -> None:
        """Add the summed equations ``Y_k = Ψ_k θ − n_0 + n_k`` of the windows so far."""
        self._psi += phi_s
        self._y_sum += y
        self._summed_cov += self._window_cov
        a = np.concatenate([self._psi, -np.broadcast_to(np.eye(3), (self.samples, 3, 3))], axis=2)
        weight = np.linalg.inv(self.endpoint_cov + self._summed_cov)
        aw = np.swapaxes(a, 1, 2) @ weight
        self._b_normal += aw @ a
        self._b_rhs += (aw @ self._y_sum[..., None])[..., 0]
        rate_var = 0.0 if self.noise is None else self.noise.sigma_rate**2
        if rate_var > 0.0:
            # errors in variables: the inertia columns hold the measured E_i (ω_k − ω_0),
            # the right-hand side −J (ω_k − ω_0); the noise of ω_k they share adds
            # σ_ω² tr(E_i W E_j) and −σ_ω² tr(E_i W J) to the normal equations on
            # average, which is removed (the corrected score; ω_0's noise is part of
            # the unknown n_0).  Left in, it pulled ΔJ's diagonal 2σ low with issue
            # 20's coarse gyro (0.5 mdeg/s).
            sc = self._scale[:6]
            nn = rate_var * np.einsum("iab,sbc,jca->sij", BASIS, weight, BASIS)
            nr = -rate_var * np.einsum("iab,sbc,ca->si", BASIS, weight, self.j_model)
            self._b_normal[:, :6, :6] -= nn * np.outer(sc, sc)
            self._b_rhs[:, :6] -= nr * sc

    def _posterior(self) -> tuple[FloatArray, FloatArray]:
        """Posterior mean (S, 9) and covariance (S, 9, 9) of ``θ``, physical units."""
        std = self.prior.std(self.j_model) / self._scale
        info = np.zeros((N_PARAMETERS + 3, N_PARAMETERS + 3))
        info[:N_PARAMETERS, :N_PARAMETERS] = np.diag(1.0 / std**2)
        info[N_PARAMETERS:, N_PARAMETERS:] = np.linalg.inv(self.endpoint_cov)
        total = self._b_normal + info
        d = 1.0 / np.sqrt(np.einsum("sii->si", total))
        inv = np.linalg.inv(total * d[:, :, None] * d[:, None, :]) * d[:, :, None] * d[:, None, :]
        mean = (inv @ self._b_rhs[..., None])[..., 0][:, :N_PARAMETERS] * self._scale
        cov = inv[:, :N_PARAMETERS, :N_PARAMETERS] * np.outer(self._scale, self._scale)
        return mean, 0.5 * (cov + np.swapaxes(cov, 1, 2))

    def estimate(self) -> ModelError:
        """Least-squares estimate of all closed windows (zero where not trusted)."""
        if self.bayesian:
            return self._estimate_bayesian()
        if self.windows == 0:
            return ModelError.zero(self.samples)
        diag = np.maximum(np.einsum("sii->si", self.normal), 1e-300)
        d = 1.0 / np.sqrt(diag)  # Jacobi scaling before judging the condition
        nrm = self.normal * d[:, :, None] * d[:, None, :]
        eig = np.linalg.eigvalsh(nrm)
        cond = np.sqrt(np.maximum(eig[:, -1], 0.0) / np.maximum(eig[:, 0], 1e-300))
        trusted = (cond < CONDITION_LIMIT) & (3 * self.windows >= N_PARAMETERS)
        safe = np.where(trusted[:, None, None], nrm, np.eye(N_PARAMETERS))
        theta = np.linalg.solve(safe, (self.rhs * d)[..., None])[..., 0] * d
        theta = np.where(trusted[:, None], theta, 0.0)
        dj = np.zeros((self.samples, 3, 3))
        for i in range(6):
            dj += (theta[:, i] * self.j_ref)[:, None, None] * BASIS[i]
        tau = theta[:, 6:9] * self.j_ref * self.orbit_rate**2
        return ModelError(dj, tau, self.windows, cond, trusted)

    def _condition(self) -> FloatArray:
        """The data's normal matrix's condition number (Jacobi-scaled), as :meth:`estimate`."""
        diag = np.maximum(np.einsum("sii->si", self.normal), 1e-300)
        d = 1.0 / np.sqrt(diag)
        eig = np.linalg.eigvalsh(self.normal * d[:, :, None] * d[:, None, :])
        return np.asarray(
            np.sqrt(np.maximum(eig[:, -1], 0.0) / np.maximum(eig[:, 0], 1e-300)), dtype=float
        )

    def _estimate_bayesian(self) -> ModelError:
        mean, cov = self._posterior()
        cond = self._condition() if self.windows else np.full(self.samples, np.inf)
        return ModelError(
            _inertia_matrix(mean[:, 0:6]),
            mean[:, 6:9].copy(),
            self.windows,
            cond,
            np.full(self.samples, self.windows > 0),
            cov,
            momentum_std=0.0 if self.noise is None else float(self.noise.sigma_momentum),
        )


def estimate_flight(
    times: ArrayLike,
    states: ArrayLike,
    model_inertia: ArrayLike,
    orbit_rate: float,
    window_s: float = DEFAULT_WINDOW_S,
    *,
    prior: ModelPrior | None = None,
    noise: SensorModel | None = None,
) -> ModelError:
    """Estimate the model error of a flown history ``times`` (T,), ``states`` (T, 10).

    ``states`` may also be (S, T, 10): ``S`` histories sampled at the same times.
    With ``noise`` (the sensors the states were measured with, see
    :class:`Accumulator`) or ``prior`` the estimate is Bayesian and carries its
    posterior covariance; without either, the plain least squares.
    """
    t = np.asarray(times, dtype=float)
    x = np.asarray(states, dtype=float)
    single = x.ndim == 2
    xs = x[None] if single else x
    acc = Accumulator(model_inertia, orbit_rate, xs.shape[0], prior=prior, noise=noise)
    edges = np.arange(t[0], t[-1] + 1e-9, window_s)
    if edges[-1] < t[-1] - 1e-9:
        edges = np.append(edges, t[-1])
    acc.start(t[0], xs[:, 0])
    for a, b in zip(edges[:-1], edges[1:], strict=True):
        m = (t >= a - 1e-9) & (t <= b + 1e-9)
        if m.sum() < 2:
            continue
        if single and not acc.bayesian:
            acc.add(window_integrals(t[m], x[m], orbit_rate)[None])
        else:
            acc.add_samples(t[m], xs[:, m])
        acc.close(float(t[m][-1]), xs[:, m][:, -1])
    return acc.estimate()
