"""The closed loop of the plant, written once for the single flight and the batch.

The rigid body and CMG momentum of :mod:`zpm.dynamics`, the PD law of
:mod:`zpm.control` and CMG saturation (docs/method.md §2–3), component by
component (:func:`loop_derivative`), so that :mod:`zpm.plant.single` (Python
floats) and :mod:`zpm.plant.batch` (``(S,)`` arrays) fly the same equations;
:func:`batch_derivative` takes a small batch sample by sample on Python floats, with
the same bits as on arrays.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from zpm import attitude
from zpm.state import MOMENTUM, OMEGA, QUATERNION
from zpm.types import FloatArray


@dataclass(frozen=True)
class Target:
    """Where the maneuver should end: ``[ω_f, h_f, q_f]`` at ``t_f``."""

    omega: FloatArray
    momentum: FloatArray
    quaternion: FloatArray


@dataclass(frozen=True)
class LoopParameters:
    """Constants of the closed loop, as scalars or per-sample ``(S,)`` arrays."""

    j: tuple[Any, ...]  # plant inertia, row-major (9)
    jinv: tuple[Any, ...]  # its inverse (9)
    jc: tuple[float, ...]  # controller's inertia (9)
    kp: float
    kd: float
    orbit_rate: float
    h_sat2: float
    bias: tuple[Any, ...]  # (3)
    torque_max: float | None = None  # CMG torque limit (docs/method.md §10.4)


def loop_parameters(
    j_plant: FloatArray,
    j_ctrl: FloatArray,
    kp: float,
    kd: float,
    orbit_rate: float,
    h_sat: float,
    bias: FloatArray,
    torque_max: float | None = None,
) -> LoopParameters:
    """``j_plant`` (3, 3) or (S, 3, 3) and ``bias`` (3,) or (S, 3) give scalars or arrays."""
    jp = np.asarray(j_plant, dtype=float)
    b = np.asarray(bias, dtype=float)
    jinv = inverse3(jp)

    def unpack(m: FloatArray) -> tuple[Any, ...]:
        if m.ndim == 2:
            return tuple(float(v) for v in m.ravel())
        return tuple(np.ascontiguousarray(m[:, i, k]) for i in range(3) for k in range(3))

    return LoopParameters(
        j=unpack(jp),
        jinv=unpack(jinv),
        jc=tuple(float(v) for v in np.asarray(j_ctrl, dtype=float).ravel()),
        kp=float(kp),
        kd=float(kd),
        orbit_rate=float(orbit_rate),
        h_sat2=float(h_sat) ** 2,
        bias=tuple(float(v) for v in b)
        if b.ndim == 1
        else tuple(np.ascontiguousarray(b[:, i]) for i in range(3)),
        torque_max=None if torque_max is None else float(torque_max),
    )


def inverse3(m: FloatArray) -> FloatArray:
    """Inverse of (3, 3) or (S, 3, 3) matrices by cofactors, with only ``+ − × ÷``.

    On the CI machine a batch of one flew 1e-13 (relative) away from the same
    sample in a batch of 13, which this machine never showed.  Three steps of
    that path were not element-wise and may round differently by shape and CPU:
    LAPACK's inverse of one matrix against a stack (OpenBLAS picks its kernels
    by CPU), NumPy's sum for the initial quaternion norm (its reduction order
    depends on shape and SIMD width) and ``** 0.5`` on Python floats (libm's
    ``pow``, not a correctly rounded root).  All three are now element-wise or
    correctly rounded, which gives the same bits in NumPy and in Python floats
    on any CPU.  An inertia matrix is symmetric positive definite and well
    conditioned, so the cofactor formula loses nothing against LU.
    """
    a, b, c = m[..., 0, 0], m[..., 0, 1], m[..., 0, 2]
    d, e, f = m[..., 1, 0], m[..., 1, 1], m[..., 1, 2]
    g, h, i = m[..., 2, 0], m[..., 2, 1], m[..., 2, 2]
    c11, c12, c13 = e * i - f * h, f * g - d * i, d * h - e * g
    det = a * c11 + b * c12 + c * c13
    if not np.all(np.isfinite(det)) or np.any(det == 0.0):
        raise ValueError("inertia matrix is singular; give a positive-definite inertia")
    adj = np.stack(
        [
            np.stack([c11, c * h - b * i, b * f - c * e], axis=-1),
            np.stack([c12, a * i - c * g, c * d - a * f], axis=-1),
            np.stack([c13, b * g - a * h, a * e - b * d], axis=-1),
        ],
        axis=-2,
    )
    return np.asarray(adj / np.asarray(det)[..., None, None], dtype=float)


def checked_torque_max(torque_max: float | None) -> float | None:
    """The CMG torque limit ``torque_max`` as a float, or ``None``; refused unless > 0, finite."""
    if torque_max is None:
        return None
    if not (np.isfinite(torque_max) and torque_max > 0.0):
        raise ValueError(f"torque_max must be positive and finite, got {torque_max}")
    return float(torque_max)


def scalar_select(cond: Any, a: Any, b: Any) -> Any:
    """``a`` if ``cond`` else ``b``: the scalar form of ``np.where``."""
    return a if cond else b


def scalar_and(a: Any, b: Any) -> Any:
    """``a and b``: the scalar form of ``np.logical_and``."""
    return a and b


def loop_derivative(
    x: tuple[Any, ...],
    qc: tuple[Any, ...],
    wc: tuple[Any, ...],
    p: LoopParameters,
    select: Any = scalar_select,
    both: Any = scalar_and,
    sqrt: Any = math.sqrt,
) -> tuple[tuple[Any, ...], tuple[Any, ...]]:
    """Plant + PD law + saturation: ``(ẋ, u)`` component by component.

    The same equations as :func:`zpm.dynamics.state_derivative`,
    :func:`zpm.control.pd_torque` and :func:`zpm.dynamics.saturate_torque`
    (the vectorised reference; tests check they agree), written out on
    components so that one implementation serves both the single run
    (Python floats: NumPy's per-call overhead on 3-vectors would dominate)
    and the batch (``(S,)`` arrays, ``select = np.where``, ``both =
    np.logical_and``, ``sqrt = np.sqrt``).  Only ``+ − × ÷`` (and, with a
    torque limit, a correctly rounded square root) appear: each sample's
    result is bit-for-bit independent of the other samples in its batch, and
    a batch of one (Python floats) gives the bits of the same sample in any batch.
    """
    wx, wy, wz, hx, hy, hz, q0, q1, q2, q3 = x
    c0, cx, cy, cz = qc
    j11, j12, j13, j21, j22, j23, j31, j32, j33 = p.j
    i11, i12, i13, i21, i22, i23, i31, i32, i33 = p.jinv
    k11, k12, k13, k21, k22, k23, k31, k32, k33 = p.jc
    w_orb, kp, kd = p.orbit_rate, p.kp, p.kd
    # (C1): q_e = q_c* ⊗ q, sign chosen with q_e0 ≥ 0; ε = 2 q_e,vec
    e0 = c0 * q0 + cx * q1 + cy * q2 + cz * q3
    ex = c0 * q1 - cx * q0 - cy * q3 + cz * q2
    ey = c0 * q2 - cy * q0 - cz * q1 + cx * q3
    ez = c0 * q3 - cz * q0 - cx * q2 + cy * q1
    sg = select(e0 >= 0.0, 2.0 * kp, -2.0 * kp)
    vx = sg * ex + kd * (wx - wc[0])
    vy = sg * ey + kd * (wy - wc[1])
    vz = sg * ez + kd * (wz - wc[2])
    # (C2): u = J (K_p ε + K_d ω_e), with the controller's J
    ux = k11 * vx + k12 * vy + k13 * vz
    uy = k21 * vx + k22 * vy + k23 * vz
    uz = k31 * vx + k32 * vy + k33 * vz
    if p.torque_max is not None:  # docs/method.md §10.4: the commanded torque saturates at τ_max
        uu = ux * ux + uy * uy + uz * uz
        f = select(
            uu > p.torque_max * p.torque_max, p.torque_max / sqrt(select(uu > 0.0, uu, 1.0)), 1.0
        )
        ux, uy, uz = f * ux, f * uy, f * uz
    # docs/method.md §2 saturation: no torque that grows |h| while |h| ≥ h_sat
    hh = hx * hx + hy * hy + hz * hz
    hu = hx * ux + hy * uy + hz * uz
    k = select(both(hh >= p.h_sat2, hu > 0.0), hu / select(hh > 0.0, hh, 1.0), 0.0)
    ux, uy, uz = ux - k * hx, uy - k * hy, uz - k * hz
    # (A2): columns C2 (LVLH y) and C3 (nadir) in body axes
    c2x = 2.0 * (q1 * q2 + q0 * q3)
    c2y = 1.0 - 2.0 * (q1 * q1 + q3 * q3)
    c2z = 2.0 * (q2 * q3 - q0 * q1)
    c3x = 2.0 * (q1 * q3 - q0 * q2)
    c3y = 2.0 * (q2 * q3 + q0 * q1)
    c3z = 1.0 - 2.0 * (q1 * q1 + q2 * q2)
    # (D3): τ_gg = 3 ω_orb² C3 × (J C3)
    gg = 3.0 * w_orb * w_orb
    jcx = j11 * c3x + j12 * c3y + j13 * c3z
    jcy = j21 * c3x + j22 * c3y + j23 * c3z
    jcz = j31 * c3x + j32 * c3y + j33 * c3z
    # (D1): J ω̇ = −ω × (Jω + h) − u + τ_gg + τ_d
    lx = j11 * wx + j12 * wy + j13 * wz + hx
    ly = j21 * wx + j22 * wy + j23 * wz + hy
    lz = j31 * wx + j32 * wy + j33 * wz + hz
    tx = (wz * ly - wy * lz) - ux + gg * (c3y * jcz - c3z * jcy) + p.bias[0]
    ty = (wx * lz - wz * lx) - uy + gg * (c3z * jcx - c3x * jcz) + p.bias[1]
    tz = (wy * lx - wx * ly) - uz + gg * (c3x * jcy - c3y * jcx) + p.bias[2]
    # (A4) with ω − ω_LVLH = ω + ω_orb C2
    rx, ry, rz = wx + w_orb * c2x, wy + w_orb * c2y, wz + w_orb * c2z
    dx = (
        i11 * tx + i12 * ty + i13 * tz,
        i21 * tx + i22 * ty + i23 * tz,
        i31 * tx + i32 * ty + i33 * tz,
        ux,
        uy,
        uz,
        0.5 * (-q1 * rx - q2 * ry - q3 * rz),
        0.5 * (q0 * rx + q2 * rz - q3 * ry),
        0.5 * (q0 * ry + q3 * rx - q1 * rz),
        0.5 * (q0 * rz + q1 * ry - q2 * rx),
    )
    return dx, (ux, uy, uz)


#: Largest batch whose derivative is taken sample by sample on Python floats
#: (:func:`batch_derivative`): below it NumPy's per-call overhead on ``(S,)`` arrays costs
#: more than the samples' own arithmetic (``python benchmarks/plant.py`` measures both).
SMALL_BATCH = 24

Derivative = Callable[[tuple[Any, ...], tuple[Any, ...], tuple[Any, ...]], tuple[Any, ...]]


def batch_derivative(p: LoopParameters, samples: int) -> Derivative:
    """``ẋ = f(x, q_c, ω_c)`` of a batch of ``samples`` samples: :func:`loop_derivative` on arrays.

    ``x`` is ten ``(S,)`` arrays, ``q_c`` and ``ω_c`` floats (one command for all) or
    ``(S,)`` arrays; ``p`` scalar or per sample (:func:`loop_parameters`).  A batch of
    at most :data:`SMALL_BATCH` samples is flown sample by sample on Python floats,
    a larger one on NumPy arrays; both take only ``+ − × ÷`` and correctly rounded
    square roots, so either gives each sample the same bits.  A batch of one is all
    Python floats, ``x`` too (:func:`zpm.plant.batch.simulate_batch`'s, as the single run).
    """
    if samples == 1:

        def floats(x: tuple[Any, ...], qc: tuple[Any, ...], wc: tuple[Any, ...]) -> Any:
            return loop_derivative(x, qc, wc, p)[0]

        return floats
    if samples > SMALL_BATCH:

        def vectorised(x: tuple[Any, ...], qc: tuple[Any, ...], wc: tuple[Any, ...]) -> Any:
            return loop_derivative(x, qc, wc, p, np.where, np.logical_and, np.sqrt)[0]

        return vectorised
    return _PerSample(p, samples)


class _PerSample:
    """:func:`loop_derivative` of a small batch, one sample at a time on Python floats."""

    def __init__(self, p: LoopParameters, samples: int) -> None:
        def one(values: tuple[Any, ...], s: int) -> tuple[Any, ...]:
            return tuple(float(np.broadcast_to(v, (samples,))[s]) for v in values)

        self._params = [
            dataclasses.replace(p, j=one(p.j, s), jinv=one(p.jinv, s), bias=one(p.bias, s))
            for s in range(samples)
        ]
        self._samples = samples
        self._commands: tuple[Any, Any] | None = None  # (q_c, ω_c) of the last call
        self._per_sample: list[tuple[tuple[float, ...], tuple[float, ...]]] = []

    def _commands_of(self, qc: tuple[Any, ...], wc: tuple[Any, ...]) -> list[Any]:
        # the plant calls with one (q_c, ω_c) over a command interval: split them once
        last = self._commands
        if last is None or last[0] is not qc or last[1] is not wc:
            n = self._samples
            cols = np.array([np.broadcast_to(v, (n,)) for v in (*qc, *wc)]).T.tolist()
            self._per_sample = [(tuple(c[:4]), tuple(c[4:])) for c in cols]
            self._commands = (qc, wc)
        return self._per_sample

    def __call__(self, x: tuple[Any, ...], qc: tuple[Any, ...], wc: tuple[Any, ...]) -> Any:
        out = [
            loop_derivative(tuple(r), c[0], c[1], p)[0]
            for r, c, p in zip(
                np.array(x).T.tolist(), self._commands_of(qc, wc), self._params, strict=True
            )
        ]
        return tuple(np.ascontiguousarray(np.array(out).T))


def final_errors(x: FloatArray, target: Target) -> tuple[float, float, float]:
    """(attitude error deg, rate error rad/s, momentum error) of state ``x`` vs ``target``."""
    att = float(np.degrees(attitude.error_angle(target.quaternion, x[QUATERNION])))
    rate = float(np.linalg.norm(x[OMEGA] - target.omega))
    mom = float(np.linalg.norm(x[MOMENTUM] - target.momentum))
    return att, rate, mom
