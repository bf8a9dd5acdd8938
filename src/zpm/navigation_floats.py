"""The navigation filter's arithmetic on Python floats (:class:`zpm.navigation.Navigator`).

For one or a few samples NumPy's per-call overhead on ``(S, 3)`` arrays costs more
than the samples' own arithmetic, so :class:`~zpm.navigation.Navigator` does the
attitude, rate and bias arithmetic of a batch of at most
:data:`zpm.navigation.FLOAT_SAMPLES` samples here, sample by sample, with the same bits
as its array path (``tests/test_navigation_paths.py``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from zpm.types import FloatArray

#: Below this angle (rad) the exponential and logarithm maps use their series.
_SMALL_ANGLE = 1e-6

# The float path (``Navigator(floats=True)``) gives the NumPy path's bits: its own
# arithmetic is ``+ − × ÷`` and correctly rounded square roots in the same order (NumPy's
# sum of four squares is sequential, left to right), its sines, cosines and arctangents
# are NumPy's on ``(S,)`` arrays laid out as the NumPy path's, and everything that goes
# through BLAS or LAPACK (``[ω̂×]²``, ``Φ P Φᵀ``, the gain's solve, the Joseph form)
# is the same NumPy call on the same arrays: OpenBLAS's small products use fused
# multiply-adds, which Python floats cannot reproduce.

Quat = tuple[float, float, float, float]


def _sincos(angles: list[float]) -> tuple[list[float], list[float]]:
    """NumPy's sines and cosines of ``angles``, one (n,) array each."""
    a = np.array(angles)
    return np.sin(a).tolist(), np.cos(a).tolist()


def _turned_floats(qs: Sequence[Sequence[float]], vs: Sequence[Sequence[float]]) -> list[Quat]:
    """:func:`_turned` of ``S`` samples on Python floats (NumPy's sine and cosine)."""
    theta = [math.sqrt(x * x + y * y + z * z) for x, y, z in vs]
    return _turned_by(qs, vs, theta, *_sincos([0.5 * t for t in theta]))


def _turned_by(
    qs: Sequence[Sequence[float]],
    vs: Sequence[Sequence[float]],
    theta: list[float],
    sines: list[float],
    cosines: list[float],
) -> list[Quat]:
    """:func:`_turned_floats` given each ``θ = |v|`` and the sine and cosine of ``θ / 2``;
    :func:`_exp` and :func:`_qmul` written out (a call per sample costs more than the
    sample's arithmetic).
    """
    out: list[Quat] = []
    for (a0, a1, a2, a3), (x, y, z), t, s, b0 in zip(qs, vs, theta, sines, cosines, strict=True):
        k = 0.5 - t * t / 48.0 if t < _SMALL_ANGLE else s / t
        b1, b2, b3 = k * x, k * y, k * z
        o0 = a0 * b0 - a1 * b1 - a2 * b2 - a3 * b3
        o1 = a0 * b1 + a1 * b0 + a2 * b3 - a3 * b2
        o2 = a0 * b2 - a1 * b3 + a2 * b0 + a3 * b1
        o3 = a0 * b3 + a1 * b2 - a2 * b1 + a3 * b0
        n = math.sqrt(o0 * o0 + o1 * o1 + o2 * o2 + o3 * o3)
        out.append((o0 / n, o1 / n, o2 / n, o3 / n))
    return out


def _propagated_floats(
    ws: Sequence[Sequence[float]],
    qs: Sequence[Sequence[float]],
    orbit_rate: float,
    dt: float,
    template: FloatArray,
) -> tuple[list[Quat], FloatArray]:
    """The attitude ``q̂`` propagated over ``dt`` with the held rates ``ws`` (Heun's rule on
    the LVLH-relative rate, as :meth:`zpm.navigation.Navigator.propagate`) and ``Φ``
    (:func:`_transition_floats`).

    The predictor's turn and ``Φ``'s rotation take their sines and cosines from one
    NumPy call (each element's value is its own, whatever the array around it).
    """
    samples = len(ws)
    rel0, steps, theta, halves = [], [], [], []
    om = orbit_rate
    for (w0, w1, w2), (q0, q1, q2, q3) in zip(ws, qs, strict=True):
        # ω̂ + ω_orb C₂(q̂) (:func:`_lvlh_column`), written out as in the loop below
        r0 = w0 + om * (2.0 * (q1 * q2 + q0 * q3))
        r1 = w1 + om * (1.0 - 2.0 * (q1 * q1 + q3 * q3))
        r2 = w2 + om * (2.0 * (q2 * q3 - q0 * q1))
        rel0.append((r0, r1, r2))
        s0, s1, s2 = r0 * dt, r1 * dt, r2 * dt
        steps.append((s0, s1, s2))
        t = math.sqrt(s0 * s0 + s1 * s1 + s2 * s2)
        theta.append(t)
        halves.append(0.5 * t)
    theta2_phi, theta_phi = _rotation_angles(ws, dt)
    sines, cosines = _sincos(halves + theta_phi)
    ahead = _turned_by(qs, steps, theta, sines[:samples], cosines[:samples])
    half = 0.5 * dt
    turn = []
    for (w0, w1, w2), (q0, q1, q2, q3), (a0, a1, a2) in zip(ws, ahead, rel0, strict=True):
        b0 = w0 + om * (2.0 * (q1 * q2 + q0 * q3))
        b1 = w1 + om * (1.0 - 2.0 * (q1 * q1 + q3 * q3))
        b2 = w2 + om * (2.0 * (q2 * q3 - q0 * q1))
        turn.append((half * (a0 + b0), half * (a1 + b1), half * (a2 + b2)))
    phi = _transition_floats(
        ws, dt, template, (theta2_phi, theta_phi, sines[samples:], cosines[samples:])
    )
    return _turned_floats(qs, turn), phi


def _rotvec_shorter(es: Sequence[Sequence[float]], vn: list[float]) -> FloatArray:
    """:func:`_rotvec` on Python floats (NumPy's arctangent) of unit quaternions ``es``
    with ``e₀ ≥ 0`` and their ``|e₁:₃|``.
    """
    # the arctangent's arguments laid out as the NumPy path's: a fresh (S,) array and
    # the first column of an (S, 4) one
    atan = np.arctan2(np.array(vn), np.array(es)[:, 0]).tolist()
    out = []
    for (a, b, c, d), n, t in zip(es, vn, atan, strict=True):
        k = 2.0 / a if n < 0.5 * _SMALL_ANGLE else 2.0 * t / n
        out.append((k * b, k * c, k * d))
    return np.array(out)


def _innovations_floats(
    qs: Sequence[Sequence[float]], seen: Sequence[Sequence[float]]
) -> FloatArray:
    """The star tracker's innovations ``rotvec(q̂* ⊗ q̃)`` (S, 3) of estimates ``qs`` and
    measurements ``seen`` (each ``[ω̃, h̃, q̃]``) on Python floats: :func:`_qmul` of the
    conjugate written out, the shorter way round, :func:`_rotvec_shorter`.
    """
    es = []
    vn = []
    for (a0, a1, a2, a3), z in zip(qs, seen, strict=True):
        b0, b1, b2, b3 = z[6], z[7], z[8], z[9]
        a1, a2, a3 = -a1, -a2, -a3
        e0 = a0 * b0 - a1 * b1 - a2 * b2 - a3 * b3
        e1 = a0 * b1 + a1 * b0 + a2 * b3 - a3 * b2
        e2 = a0 * b2 - a1 * b3 + a2 * b0 + a3 * b1
        e3 = a0 * b3 + a1 * b2 - a2 * b1 + a3 * b0
        if e0 < 0.0:
            e0, e1, e2, e3 = -e0, -e1, -e2, -e3
        es.append((e0, e1, e2, e3))
        vn.append(math.sqrt(e1 * e1 + e2 * e2 + e3 * e3))
    return _rotvec_shorter(es, vn)


def _rotation_angles(ws: Sequence[Sequence[float]], dt: float) -> tuple[list[float], list[float]]:
    """``θ²`` and ``θ`` of the rotation vectors ``v = −ω̂ Δt`` of :func:`_transition_floats`."""
    theta2 = []
    for x, y, z in ws:
        vx, vy, vz = -(x * dt), -(y * dt), -(z * dt)
        theta2.append(vx * vx + vy * vy + vz * vz)
    return theta2, [math.sqrt(t2) for t2 in theta2]


def _transition_floats(
    ws: Sequence[Sequence[float]],
    dt: float,
    template: FloatArray,
    angles: tuple[list[float], list[float], list[float], list[float]] | None = None,
) -> FloatArray:
    """:func:`transition` of ``S`` held rates on Python floats, ``[ω̂×]²`` NumPy's;
    ``template`` (S, 6, 6) is zero but for the identity of ``Φ₂₂``.  ``angles``: the
    rotation's ``θ²``, ``θ`` (:func:`_rotation_angles`) and NumPy's ``sin θ`` and ``cos θ``
    if already computed.
    """
    samples = len(ws)
    # arrays from flat lists (half the cost of nested ones), C-ordered as the NumPy path's
    flat: list[float] = []
    for x, y, z in ws:
        flat.extend((0.0, -z, y, z, 0.0, -x, -y, x, 0.0))
    wx = np.array(flat).reshape(samples, 3, 3)
    wx2 = (wx @ wx).reshape(samples, 9).tolist()
    if angles is None:
        theta2, theta = _rotation_angles(ws, dt)
        sines, cosines = _sincos(theta)
    else:
        theta2, theta, sines, cosines = angles
    ndt, dt2, half, sixth = -dt, dt * dt, dt / 2.0, dt * dt / 6.0
    out: list[float] = []  # flat (half the cost of nested rows as an array)
    for (x, y, z), q, t2, t, s, c in zip(ws, wx2, theta2, theta, sines, cosines, strict=True):
        if t < _SMALL_ANGLE:
            a, b = 1.0 - t2 / 6.0, 0.5 - t2 / 24.0
        else:
            a, b = s / t, (1.0 - c) / (t * t)
        q00, q01, q02, q10, q11, q12, q20, q21, q22 = q
        # [v×] = −Δt [ω̂×] of v = −ω̂ Δt, entry by entry: Rodrigues' a [v×] + b [v×]², + I on
        # the diagonal, where a [v×]'s zero (a · −Δt · 0.0, a signed zero) leaves b [v×]² + 1.0
        # as it is; then Φ₁₂ = −Δt (I − [ω̂×] Δt / 2 + [ω̂×]² Δt² / 6), whose diagonal
        # 1.0 − 0.0 · Δt / 2 is 1.0 and whose 0.0 − (−w) Δt / 2 is 0.0 + w Δt / 2
        nx, ny, nz = ndt * x, ndt * y, ndt * z
        mx, my, mz = ndt * -x, ndt * -y, ndt * -z
        out.extend(
            (
                b * (dt2 * q00) + 1.0, a * mz + b * (dt2 * q01), a * ny + b * (dt2 * q02),
                ndt * (1.0 + q00 * sixth), ndt * (0.0 + z * half + q01 * sixth),
                ndt * (0.0 - y * half + q02 * sixth),
                a * nz + b * (dt2 * q10), b * (dt2 * q11) + 1.0, a * mx + b * (dt2 * q12),
                ndt * (0.0 - z * half + q10 * sixth), ndt * (1.0 + q11 * sixth),
                ndt * (0.0 + x * half + q12 * sixth),
                a * my + b * (dt2 * q20), a * nx + b * (dt2 * q21), b * (dt2 * q22) + 1.0,
                ndt * (0.0 + y * half + q20 * sixth), ndt * (0.0 - x * half + q21 * sixth),
                ndt * (1.0 + q22 * sixth),
            )
        )  # fmt: skip
    # the first three rows; the last three, [0 I], are a copy's (+0.0 and 1.0 as np.zeros
    # and np.eye give them)
    phi = template.copy()
    phi[:, :3, :] = np.array(out).reshape(samples, 3, 6)
    return phi
