"""Navigation: attitude, rate and gyro bias from the sensors (docs/method.md §12.2).

A multiplicative extended Kalman filter (Lefferts, Markley & Shuster 1982) for
``S`` samples at once (leading axis).  Its state is the small body-frame attitude
error and the gyro-bias error, ``δx = [δθ, δb]``, with the true attitude
``q = q̂ ⊗ δq(δθ)`` and the true bias ``b = b̂ + δb``.  The gyro is the process
input: between measurements ``k`` and ``k + 1`` (interval ``Δt``) the estimated
rate is ``ω̂ = (ω̃_k + ω̃_{k+1}) / 2 − b̂`` (``ω̃_k − b̂`` held when only the first is
given), and

* ``q̂ ← q̂ ⊗ exp(½ ω_r Δt)`` with ``ω_r`` the mean of the relative rates
  ``ω̂ − ω_LVLH`` at the step's start and at its predicted end (Heun's rule on the
  kinematics (A4) relative to LVLH; the step's rotation the exponential map of its
  rotation vector);
* ``P ← Φ P Φᵀ + Q``, ``Φ = expm(F Δt)``, ``F = [[−[ω̂×], −I], [0, 0]]`` (the
  linearised error dynamics), ``Q = diag(σ_ω² Δt² I, 0)``: the gyro's white noise,
  held over the step, turns the attitude by ``η_ω Δt``; the bias is constant.

A star-tracker measurement ``q̃`` gives the innovation
``z = rotvec(q̂* ⊗ q̃) = δθ + η_q`` (``H = [I 0]``, ``R = σ_q² I``); the gain
``K = P Hᵀ (H P Hᵀ + R)⁻¹`` gives ``δx = K z``, the covariance is updated in
Joseph form, and the reset moves ``δθ`` into ``q̂`` (``q̂ ← q̂ ⊗ δq(δθ)``) and ``δb``
into ``b̂`` so that the error state is zero again after each update.

The filter starts from the first star-tracker measurement with
``P₀ = diag(σ_q² I, σ_b² I)`` and ``b̂ = 0``.  Momentum needs no filter:
:meth:`Navigator.state` reports the telemetry ``h̃``.

A batch of at most :data:`FLOAT_SAMPLES` samples (a single flight, a small campaign
chunk) does the attitude, rate and bias arithmetic sample by sample on Python floats, a
larger one on ``(S, ·)`` arrays; the two give the same bits
(``tests/test_navigation_paths.py``, and the notes in :mod:`zpm.navigation_floats`).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from functools import lru_cache

import numpy as np
from numpy.typing import ArrayLike
from scipy.spatial.transform import Rotation

from zpm.attitude import conjugate, multiply, normalize
from zpm.navigation_floats import (
    _SMALL_ANGLE,
    _innovations_floats,
    _propagated_floats,
    _turned_floats,
)
from zpm.sensors import SensorModel
from zpm.state import MOMENTUM, OMEGA, QUATERNION
from zpm.types import FloatArray

__all__ = [
    "ATTITUDE_FLOOR_RAD",
    "FLOAT_SAMPLES",
    "PLANNING_RATE_WINDOW_S",
    "Navigator",
    "Sensing",
    "attitude_error",
    "transition",
]

#: The star tracker's σ in the filter is at least this (rad): a noise-free star
#: tracker with a noisy gyro would otherwise give a singular innovation covariance.
ATTITUDE_FLOOR_RAD = 1e-9

#: Span (s) of the gyro samples whose least-squares line gives the rate an update plans
#: from (:meth:`Navigator.planning_rate`, docs/method.md §12.4): half the PD loop's time
#: constant 1/K_d (63 s at the ISS gains), so the rate is close to a line over it.
PLANNING_RATE_WINDOW_S = 30.0


_DIAG = np.arange(3)
_CONJ = np.array([1.0, -1.0, -1.0, -1.0])


def _solve(a: FloatArray, b: FloatArray) -> FloatArray:
    """``np.linalg.solve(a, b)`` of stacked float64 matrices (S, n, n), (S, n, k).

    NumPy's public call, checks included: its private LAPACK gufunc would save about
    9 µs a step, not worth depending on a module NumPy may rename.
    """
    return np.asarray(np.linalg.solve(a, b), dtype=float)


def _symmetric(p: FloatArray) -> FloatArray:
    """``(P + Pᵀ) / 2`` of (S, 6, 6) matrices, as ``0.5 * (P + Pᵀ)`` (one array fewer)."""
    out = p + p.swapaxes(1, 2)
    out *= 0.5
    return out


def _qmul(a: FloatArray, b: FloatArray) -> FloatArray:
    """Hamilton product of (S, 4) quaternions, :func:`zpm.attitude.multiply` in fewer calls."""
    a0, a1, a2, a3 = a[:, 0], a[:, 1], a[:, 2], a[:, 3]
    b0, b1, b2, b3 = b[:, 0], b[:, 1], b[:, 2], b[:, 3]
    out = np.empty_like(a)
    out[:, 0] = a0 * b0 - a1 * b1 - a2 * b2 - a3 * b3
    out[:, 1] = a0 * b1 + a1 * b0 + a2 * b3 - a3 * b2
    out[:, 2] = a0 * b2 - a1 * b3 + a2 * b0 + a3 * b1
    out[:, 3] = a0 * b3 + a1 * b2 - a2 * b1 + a3 * b0
    return out


def _exp(v: FloatArray) -> FloatArray:
    """Unit quaternion ``[cos(θ/2), sin(θ/2) v/θ]`` of rotation vectors ``v`` (S, 3), θ = |v|.

    The quaternion SciPy's ``Rotation.from_rotvec`` gives (``test_guided_sensors``
    compares them), written out because a 1-sample SciPy call costs 50–100 µs and
    the filter makes several a measurement, 6000 measurements a flight.
    """
    theta = np.sqrt(v[:, 0] * v[:, 0] + v[:, 1] * v[:, 1] + v[:, 2] * v[:, 2])
    small = theta < _SMALL_ANGLE
    k = np.where(
        small, 0.5 - theta * theta / 48.0, np.sin(0.5 * theta) / np.where(small, 1.0, theta)
    )
    out = np.empty((v.shape[0], 4))
    out[:, 0] = np.cos(0.5 * theta)
    out[:, 1:] = k[:, None] * v
    return out


def _rotvec(e: FloatArray) -> FloatArray:
    """Rotation vector (S, 3) of unit quaternions (S, 4), the shorter way round."""
    e = np.where(e[:, :1] < 0.0, -e, e)
    vn = np.sqrt(e[:, 1] * e[:, 1] + e[:, 2] * e[:, 2] + e[:, 3] * e[:, 3])
    small = vn < 0.5 * _SMALL_ANGLE
    k = np.where(small, 2.0 / e[:, 0], 2.0 * np.arctan2(vn, e[:, 0]) / np.where(small, 1.0, vn))
    return np.asarray(k[:, None] * e[:, 1:], dtype=float)


def _lvlh_column(q: FloatArray) -> FloatArray:
    """``C₂(q)``, the second column of (A2): ``ω_LVLH(q) = −ω_orb C₂(q)`` (S, 3)."""
    c2 = np.empty((q.shape[0], 3))
    c2[:, 0] = 2.0 * (q[:, 1] * q[:, 2] + q[:, 0] * q[:, 3])
    c2[:, 1] = 1.0 - 2.0 * (q[:, 1] * q[:, 1] + q[:, 3] * q[:, 3])
    c2[:, 2] = 2.0 * (q[:, 2] * q[:, 3] - q[:, 0] * q[:, 1])
    return c2


def _turned(q: FloatArray, v: FloatArray) -> FloatArray:
    """``q ⊗ exp(v / 2)``, renormalised: a body-frame turn by rotation vectors ``v``."""
    out = _qmul(q, _exp(v))
    n = np.sqrt(np.sum(out * out, axis=1))
    return np.asarray(out / n[:, None], dtype=float)


def _rodrigues(v: FloatArray, vx: FloatArray, vx2: FloatArray) -> FloatArray:
    """Rotation matrix ``exp([v×])`` (S, 3, 3) of rotation vectors ``v`` (S, 3), given
    ``[v×]`` and ``[v×]²`` (Rodrigues' formula).
    """
    theta2 = v[:, 0] * v[:, 0] + v[:, 1] * v[:, 1] + v[:, 2] * v[:, 2]
    theta = np.sqrt(theta2)
    small = theta < _SMALL_ANGLE
    safe = np.where(small, 1.0, theta)
    a = np.where(small, 1.0 - theta2 / 6.0, np.sin(theta) / safe)
    b = np.where(small, 0.5 - theta2 / 24.0, (1.0 - np.cos(theta)) / (safe * safe))
    out = a[:, None, None] * vx + b[:, None, None] * vx2
    out[:, _DIAG, _DIAG] += 1.0
    return out


@lru_cache(maxsize=8)
def _line_end_weights(n: int) -> FloatArray:
    """Weights (n,) of ``n`` equally spaced samples, oldest first, whose sum is the value
    of their least-squares line at the latest sample.
    """
    x = np.arange(n, dtype=float) - (n - 1)
    design = np.column_stack([np.ones(n), x])
    weights = np.linalg.pinv(design)[0]
    weights.flags.writeable = False
    return weights


def attitude_error(q_est: ArrayLike, q_true: ArrayLike) -> FloatArray:
    """Body-frame rotation vector ``δθ`` with ``q_true = q_est ⊗ δq(δθ)``: (..., 4) → (..., 3)."""
    e = multiply(conjugate(np.asarray(q_est, dtype=float)), np.asarray(q_true, dtype=float))
    xyzw = np.concatenate([e[..., 1:], e[..., :1]], axis=-1).reshape(-1, 4)
    return np.asarray(Rotation.from_quat(xyzw).as_rotvec()).reshape(e.shape[:-1] + (3,))


def _cross_matrix(v: FloatArray) -> FloatArray:
    out = np.zeros(v.shape[:-1] + (3, 3))
    out[..., 0, 1], out[..., 0, 2] = -v[..., 2], v[..., 1]
    out[..., 1, 0], out[..., 1, 2] = v[..., 2], -v[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -v[..., 1], v[..., 0]
    return out


def transition(rate: ArrayLike, dt: float) -> FloatArray:
    """``Φ = expm(F Δt)`` of the error dynamics for held rates ``ω̂`` (S, 3): (S, 6, 6).

    ``Φ₁₁ = exp(−[ω̂×] Δt)`` is the step's rotation matrix (Rodrigues' formula);
    ``Φ₁₂ = −∫₀^Δt exp(−[ω̂×] s) ds = −Δt (I − [ω̂×] Δt / 2 + [ω̂×]² Δt² / 6)`` to
    within ``|ω̂|³ Δt⁴ / 24`` (ISS rates are below 4e-3 rad/s: below 3e-9 at 1 Hz);
    ``Φ₂₁ = 0``, ``Φ₂₂ = I``.  SciPy's ``expm`` of the stacked 6×6 matrices agrees
    (1.2e-9 at 1 Hz, rates of 3.5e-3 rad/s) but costs 0.5 s a step for 50 samples.
    """
    w = np.asarray(rate, dtype=float)
    wx = _cross_matrix(w)
    wx2 = wx @ wx
    phi = np.zeros(w.shape[:-1] + (6, 6))
    phi[..., :3, :3] = _rodrigues(-(w * dt), -dt * wx, (dt * dt) * wx2)
    phi[..., :3, 3:] = -dt * (np.eye(3) - wx * (dt / 2.0) + wx2 * (dt * dt / 6.0))
    phi[..., 3:, 3:] = np.eye(3)
    return phi


#: Largest batch whose attitude and bias arithmetic the filter does sample by sample on
#: Python floats (``Navigator(floats=None)``): below it NumPy's per-call overhead on
#: ``(S, 3)`` arrays costs more than the samples' own arithmetic
#: (``python benchmarks/sensors.py --paths`` measures both: on 2026-12-22 at a load average
#: of 3.4 a step of :meth:`Navigator.filter_history` cost 87 / 144 / 280 / 413 µs on floats
#: and 342 / 310 / 446 / 399 µs on arrays for 1 / 5 / 16 / 24 samples).
FLOAT_SAMPLES = 16


class Navigator:
    """The MEKF of ``S`` samples (module docstring) for sensors ``model``.

    Call :meth:`start` with the first measurement (S, 10), then, for every
    measurement after it, :meth:`step` with the interval since the previous one
    and the new measurement: it propagates with the previous gyro sample and
    updates with the new star-tracker sample (:meth:`filter_history`: several
    measurements in one call).  :meth:`state` gives the navigated
    state ``[ω̂, h̃, q̂]`` (S, 10) the guidance should see; ``q``, ``bias`` and
    ``covariance`` (S, 6, 6) are the filter's own.

    ``floats`` chooses how the attitude and bias arithmetic runs: sample by sample on
    Python floats (``True``) or on ``(S, ·)`` arrays (``False``); both give the same
    bits.  ``None``: floats for at most :data:`FLOAT_SAMPLES` samples.
    """

    def __init__(
        self, model: SensorModel, orbit_rate: float, samples: int, floats: bool | None = None
    ) -> None:
        self.model = model
        self.orbit_rate = float(orbit_rate)
        self.samples = int(samples)
        self.floats = self.samples <= FLOAT_SAMPLES if floats is None else bool(floats)
        sq = max(model.sigma_attitude, ATTITUDE_FLOOR_RAD)
        self._r = sq**2
        self.q = np.zeros((self.samples, 4))
        self.q[:, 0] = 1.0
        self.bias = np.zeros((self.samples, 3))
        self.covariance = np.zeros((self.samples, 6, 6))
        self._last = np.zeros((self.samples, 10))
        identity = np.broadcast_to(np.eye(6), (self.samples, 6, 6))
        # I − K H = [I₆[:, :3] − K, I₆[:, 3:]]: both halves fresh (S, 6, 3) arrays
        self._identity = (identity[:, :, :3].copy(), identity[:, :, 3:].copy())
        # S = P_θθ + R and P + Q as one addition each: their zeros are −0.0, which leaves
        # every number as it is (+0.0 and −0.0 included), as adding to the diagonal alone
        r_add = np.where(np.eye(3) > 0.0, self._r, -0.0)
        self._r_add = np.broadcast_to(r_add, (self.samples, 3, 3)).copy()  # (S, ·): faster
        self._q_add: tuple[float, FloatArray] | None = None
        self._phi = np.zeros((self.samples, 6, 6))  # Φ's last rows [0 I] (the float path)
        self._phi[:, 3:, 3:] = np.eye(3)
        self.updates = 0
        self._span = max(1, int(round(PLANNING_RATE_WINDOW_S / model.interval)))
        self._gyro: deque[FloatArray] = deque(maxlen=self._span)  # the latest gyro (S, 3)

    def start(self, measurement: ArrayLike) -> None:
        """Initialise the filter at ``measurement`` (S, 10), with a zero bias estimate."""
        z = np.asarray(measurement, dtype=float).reshape(self.samples, 10)
        self.q = normalize(z[:, QUATERNION])
        self.bias = np.zeros((self.samples, 3))
        p0 = np.zeros((6, 6))
        p0[:3, :3] = self._r * np.eye(3)
        p0[3:, 3:] = self.model.sigma_bias**2 * np.eye(3)
        self.covariance = np.broadcast_to(p0, (self.samples, 6, 6)).copy()
        self._last = z.copy()
        self._gyro.clear()
        self._gyro.append(self._last[:, OMEGA])

    @property
    def rate(self) -> FloatArray:
        """``ω̂ = ω̃ − b̂`` of the latest measurement (S, 3)."""
        return self._last[:, OMEGA] - self.bias

    def state(self) -> FloatArray:
        """The navigated state ``[ω̂, h̃, q̂]`` (S, 10)."""
        out = np.empty((self.samples, 10))
        out[:, OMEGA] = self.rate
        out[:, MOMENTUM] = self._last[:, MOMENTUM]
        out[:, QUATERNION] = self.q
        return out

    def planning_rate(self) -> FloatArray:
        """The rate an update plans from (S, 3): the least-squares line through the gyro
        samples of the last :data:`PLANNING_RATE_WINDOW_S`, at the latest, less ``b̂``.

        :attr:`rate` is one gyro sample, its white noise whole; a plan that starts from
        it steers out a rate error that is not there, the more the less time is left
        (docs/method.md §12.4).  The line's value at its end has the variance
        ``σ_ω² (4n − 2) / (n (n + 1))`` of ``n`` samples (0.13 σ_ω² for 30), and no lag
        while the rate changes linearly.  With one sample it is :attr:`rate`.
        """
        n = len(self._gyro)
        if n < 2:
            return self.rate
        # term by term, not a BLAS product: a sample's bits must not depend on its batch
        weights = _line_end_weights(n).tolist()
        total = weights[0] * self._gyro[0]
        for w, g in zip(weights[1:], list(self._gyro)[1:], strict=True):
            total = total + w * g
        return total - self.bias

    def planning_state(self) -> FloatArray:
        """The state an update plans from ``[ω̂_plan, h̃, q̂]`` (S, 10): :meth:`state`
        with :meth:`planning_rate`.
        """
        out = self.state()
        out[:, OMEGA] = self.planning_rate()
        return out

    def attitude_sigma(self) -> FloatArray:
        """The filter's σ of ``δθ`` per axis (S, 3), rad."""
        return np.sqrt(np.maximum(np.einsum("sii->si", self.covariance[:, :3, :3]), 0.0))

    def propagate(self, dt: float, measurement: ArrayLike | None = None) -> None:
        """Propagate over ``dt`` (module docstring): with the latest gyro sample held, or,
        given the ``measurement`` that ends the interval, with the mean of the two.
        """
        z = None if measurement is None else np.asarray(measurement, dtype=float)
        if self.floats:
            phi = self._propagate_floats(dt, z)
        else:
            w = self.rate
            if z is not None:
                z = z.reshape(self.samples, 10)
                w = 0.5 * (self._last[:, OMEGA] + z[:, OMEGA]) - self.bias
            # ω_LVLH(q̂) = −ω_orb C₂(q̂) turns with the attitude over the step: Heun's rule
            # (the relative rate at both ends; holding it leaves ~1e-6 rad a step at
            # 13A.1's rates, which the star tracker's small steady gain turns into several σ)
            q = self.q
            rel0 = w + self.orbit_rate * _lvlh_column(q)
            ahead = _turned(q, rel0 * dt)
            rel1 = w + self.orbit_rate * _lvlh_column(ahead)
            self.q = _turned(q, (0.5 * dt) * (rel0 + rel1))
            phi = transition(w, dt)
        self._propagate_covariance(phi, dt)

    def _propagate_covariance(self, phi: FloatArray, dt: float) -> None:
        """``P ← Φ P Φᵀ + Q``, symmetrised (both paths: the same NumPy calls)."""
        if self._q_add is None or self._q_add[0] != dt:
            # Q on δθ's diagonal, (0, 0), (1, 1), (2, 2); −0.0 elsewhere (see __init__)
            q = np.full((self.samples, 6, 6), -0.0)
            q[:, _DIAG, _DIAG] = (self.model.sigma_rate * dt) ** 2
            self._q_add = (dt, q)
        p = phi @ self.covariance @ phi.swapaxes(1, 2)
        p += self._q_add[1]
        self.covariance = _symmetric(p)

    def _propagate_floats(self, dt: float, z: FloatArray | None) -> FloatArray:
        """The attitude of :meth:`propagate` on Python floats; returns ``Φ``."""
        last, bias = self._last[:, OMEGA].tolist(), self.bias.tolist()
        if z is None:
            ws = [(a - d, b - e, c - f) for (a, b, c), (d, e, f) in zip(last, bias, strict=True)]
        else:
            new = z.reshape(self.samples, 10)[:, OMEGA].tolist()
            ws = [
                (0.5 * (a + g) - d, 0.5 * (b + h) - e, 0.5 * (c + i) - f)
                for (a, b, c), (g, h, i), (d, e, f) in zip(last, new, bias, strict=True)
            ]
        qs, phi = _propagated_floats(ws, self.q.tolist(), self.orbit_rate, dt, self._phi)
        self.q = np.array(qs)
        return phi

    def update(self, measurement: ArrayLike) -> None:
        """Star-tracker update and reset with measurement ``[ω̃, h̃, q̃]`` (S, 10)."""
        z = np.asarray(measurement, dtype=float).reshape(self.samples, 10)
        if self.floats:
            innovation = _innovations_floats(self.q.tolist(), z.tolist())
        else:
            innovation = _rotvec(_qmul(self.q * _CONJ, z[:, QUATERNION]))
        dx = self._update_covariance(innovation)
        if self.floats:
            self.q = np.array(_turned_floats(self.q.tolist(), dx[:, :3].tolist()))
        else:
            self.q = _turned(self.q, dx[:, :3])
        self.bias = self.bias + dx[:, 3:]
        self._last = z.copy()
        self._gyro.append(self._last[:, OMEGA])
        self.updates += 1

    def _update_covariance(self, innovation: FloatArray) -> FloatArray:
        """The gain and Joseph-form ``P`` of innovations (S, 3); returns ``δx = K z`` (S, 6)."""
        p = self.covariance
        gt = _solve(p[:, :3, :3] + self._r_add, p[:, :3, :])  # S⁻¹ H P = Kᵀ (P symmetric)
        gain = gt.swapaxes(1, 2)
        dx = (gain @ innovation[:, :, None])[:, :, 0]
        left, right = self._identity
        ikh = np.concatenate((left - gain, right), axis=2)
        p = ikh @ p @ ikh.swapaxes(1, 2) + self._r * (gain @ gt)
        self.covariance = _symmetric(p)
        return dx

    def filter_history(self, dt: float, measurements: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """:meth:`propagate` over ``dt`` and :meth:`update` for each of ``K`` measurements
        (S, K, 10) in turn; returns the navigated states (S, K, 10) and the attitude-error
        covariances (S, K, 3, 3) after each.  The same bits as step by step.
        """
        zs = np.asarray(measurements, dtype=float).reshape(self.samples, -1, 10)
        if self.floats:
            return self._history_floats(float(dt), zs)
        count = zs.shape[1]
        out = np.empty((self.samples, count, 10))
        cov = np.empty((self.samples, count, 3, 3))
        for j in range(count):
            self.propagate(dt, zs[:, j])
            self.update(zs[:, j])
            out[:, j] = self.state()
            cov[:, j] = self.covariance[:, :3, :3]
        return out, cov

    def _history_floats(self, dt: float, zs: FloatArray) -> tuple[FloatArray, FloatArray]:
        """:meth:`filter_history` on the float path, the filter's state on Python floats
        from the first measurement to the last (:meth:`propagate`'s and :meth:`update`'s
        arithmetic, in their order).
        """
        count = zs.shape[1]
        covs: list[FloatArray] = []
        rows = zs.tolist()
        qs: Sequence[Sequence[float]] = self.q.tolist()
        bias: Sequence[Sequence[float]] = self.bias.tolist()
        last: Sequence[Sequence[float]] = self._last[:, OMEGA].tolist()
        om = self.orbit_rate
        states: list[list[float]] = [[] for _ in range(self.samples)]  # flat, (K · 10,)
        for j in range(count):
            zj = [r[j] for r in rows]
            ws = [
                (0.5 * (a + z[0]) - d, 0.5 * (b + z[1]) - e, 0.5 * (c + z[2]) - f)
                for (a, b, c), z, (d, e, f) in zip(last, zj, bias, strict=True)
            ]
            qs, phi = _propagated_floats(ws, qs, om, dt, self._phi)
            self._propagate_covariance(phi, dt)
            dx = self._update_covariance(_innovations_floats(qs, zj)).tolist()
            qs = _turned_floats(qs, [d[:3] for d in dx])
            bias = [
                (b0 + d[3], b1 + d[4], b2 + d[5]) for (b0, b1, b2), d in zip(bias, dx, strict=True)
            ]
            last = [z[0:3] for z in zj]
            for out, z, (b0, b1, b2), q in zip(states, zj, bias, qs, strict=True):
                out.extend((z[0] - b0, z[1] - b1, z[2] - b2, z[3], z[4], z[5], *q))
            covs.append(self.covariance)
        if count:
            self.q = np.array(qs)
            self.bias = np.array(bias)
            self._last = zs[:, -1].copy()
            gyro = zs[:, -self._span :, OMEGA].copy()
            for j in range(gyro.shape[1]):
                self._gyro.append(gyro[:, j])
            self.updates += count
        cov = np.stack(covs, axis=1)[:, :, :3, :3] if count else np.empty((self.samples, 0, 3, 3))
        return np.array(states).reshape(self.samples, count, 10), cov

    def step(self, dt: float, measurement: ArrayLike) -> FloatArray:
        """Propagate over ``dt``, update with ``measurement``; returns :meth:`state`."""
        self.propagate(float(dt), measurement)
        self.update(measurement)
        return self.state()

    def run(self, times: ArrayLike, measurements: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Filter a whole measured history ``(K,)``, ``(S, K, 10)``.

        Returns the navigated states (S, K, 10) and the attitude-error covariances
        (S, K, 3, 3), both after each update (the first is the start).
        """
        t = np.asarray(times, dtype=float)
        zs = np.asarray(measurements, dtype=float).reshape(self.samples, t.size, 10)
        states = np.empty((self.samples, t.size, 10))
        cov = np.empty((self.samples, t.size, 3, 3))
        self.start(zs[:, 0])
        states[:, 0], cov[:, 0] = self.state(), self.covariance[:, :3, :3]
        for k in range(1, t.size):
            states[:, k] = self.step(t[k] - t[k - 1], zs[:, k])
            cov[:, k] = self.covariance[:, :3, :3]
        return states, cov


class Sensing:
    """Sensors and navigation of ``S`` samples together: what a flight loop calls.

    Call :meth:`observe` with the true states (S, 10) at every measurement time
    ``t_0 + k / rate_hz`` in order (``k = 0, 1, ...``); it measures them
    (:class:`zpm.sensors.SensorStream`, measurement ``k``), filters
    (:class:`Navigator`) and returns the navigated state ``[ω̂, h̃, q̂]`` (S, 10) the
    guidance, plan checks and the estimator should see.  With
    :meth:`SensorModel.none() <zpm.sensors.SensorModel.none>` it returns the true
    states themselves, bit for bit, and runs no filter.
    """

    def __init__(
        self,
        model: SensorModel,
        orbit_rate: float,
        scenario: str,
        factor: str,
        seed: int,
        indices: ArrayLike | range,
    ) -> None:
        self.model = model
        self.stream = model.stream(scenario, factor, seed, indices)
        self.samples = self.stream.samples
        self.navigator = Navigator(model, orbit_rate, self.samples)
        self.count = 0

    @property
    def interval(self) -> float:
        """Time between measurements (s)."""
        return self.model.interval

    def planning_state(self) -> FloatArray:
        """What an update plans from after the latest measurement (S, 10):
        :meth:`Navigator.planning_state`.  A noise-free model runs no filter: there the
        guidance plans from the true state, which the caller holds.
        """
        if self.model.is_zero:
            raise ValueError(
                "planning_state: noise-free sensors run no filter; plan from the true state"
            )
        return self.navigator.planning_state()

    def observe_history(self, states: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """:meth:`observe` of the next ``K`` measurements of true states (S, K, 10) at once.

        Returns the navigated states (S, K, 10) and the filter's attitude-error
        covariances (S, K, 3, 3) after each; the measurements are drawn together
        (:meth:`SensorStream.measure_history`), the same as one by one.
        """
        xs = np.asarray(states, dtype=float).reshape(self.samples, -1, 10)
        count = xs.shape[1]
        first = self.count
        self.count += count
        if self.model.is_zero:
            return xs.copy(), np.zeros((self.samples, count, 3, 3))
        z = self.stream.measure_history(xs, first=first)
        out = np.empty_like(xs)
        cov = np.empty((self.samples, count, 3, 3))
        nav = self.navigator
        j = 0
        if first == 0 and count:
            nav.start(z[:, 0])
            out[:, 0] = nav.state()
            cov[:, 0] = nav.covariance[:, :3, :3]
            j = 1
        out[:, j:], cov[:, j:] = nav.filter_history(self.interval, z[:, j:])
        return out, cov

    def observe(self, x_true: ArrayLike) -> FloatArray:
        """The navigated state after the next measurement of ``x_true`` (S, 10)."""
        x = np.asarray(x_true, dtype=float).reshape(self.samples, 10)
        k = self.count
        self.count += 1
        if self.model.is_zero:
            return x
        z = self.stream.measure(k, x)
        if k == 0:
            self.navigator.start(z)
            return self.navigator.state()
        return self.navigator.step(self.interval, z)
