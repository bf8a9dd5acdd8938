"""Quaternion algebra, frames and Euler angles (docs/method.md §1).

Conventions (docs/method.md §1):

* quaternions are scalar first, ``q = [q0, q1, q2, q3]``, unit norm, and
  describe the body frame relative to LVLH;
* the product is Hamilton's, ``q ⊗ p = T(q) p`` with ``T`` of (A1);
* ``C(q)`` of (A2) maps LVLH components to body components;
* Euler angles are the yaw-pitch-roll sequence from LVLH to body and are
  passed and returned in the table order ``(roll, pitch, yaw)``, in radians.

Conversions go through :class:`scipy.spatial.transform.Rotation` (which is
scalar *last*); the functions here only reorder components.  All functions
accept a single quaternion ``(4,)`` or a stack ``(..., 4)``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike
from scipy.spatial.transform import Rotation, Slerp

from zpm.types import FloatArray


def _as_quat(q: ArrayLike) -> FloatArray:
    arr = np.asarray(q, dtype=float)
    if arr.shape[-1] != 4:
        raise ValueError(f"quaternion must have 4 components (scalar first), got shape {arr.shape}")
    return arr


def normalize(q: ArrayLike) -> FloatArray:
    """Unit quaternion(s) along ``q``; raises on a zero quaternion."""
    arr = _as_quat(q)
    n = np.linalg.norm(arr, axis=-1, keepdims=True)
    if np.any(n == 0.0):
        raise ValueError("cannot normalise a zero quaternion")
    return arr / n


def conjugate(q: ArrayLike) -> FloatArray:
    """Conjugate ``q*`` (inverse for a unit quaternion)."""
    arr = _as_quat(q).copy()
    arr[..., 1:] *= -1.0
    return arr


def product_matrix(q: ArrayLike) -> FloatArray:
    """``T(q)`` of (A1): ``q ⊗ p = T(q) @ p``."""
    q0, q1, q2, q3 = np.moveaxis(_as_quat(q), -1, 0)
    rows = [
        [q0, -q1, -q2, -q3],
        [q1, q0, -q3, q2],
        [q2, q3, q0, -q1],
        [q3, -q2, q1, q0],
    ]
    return np.moveaxis(np.array(rows, dtype=float), (0, 1), (-2, -1))


def multiply(q: ArrayLike, p: ArrayLike) -> FloatArray:
    """Hamilton product ``q ⊗ p`` (docs/method.md §1)."""
    qa, pa = _as_quat(q), _as_quat(p)
    # q₀p₀ − q_v·p_v and q₀p_v + p₀q_v + q_v × p_v written out: the dot product summed
    # left to right and the cross product's a₁b₂ − a₂b₁, the bits of np.sum and np.cross
    # without their per-call overhead (the plant calls this at every derivative)
    a0, a1, a2, a3 = qa[..., 0], qa[..., 1], qa[..., 2], qa[..., 3]
    b0, b1, b2, b3 = pa[..., 0], pa[..., 1], pa[..., 2], pa[..., 3]
    out = np.empty(np.broadcast_shapes(qa.shape, pa.shape))
    out[..., 0] = a0 * b0 - (a1 * b1 + a2 * b2 + a3 * b3)
    out[..., 1] = a0 * b1 + b0 * a1 + (a2 * b3 - a3 * b2)
    out[..., 2] = a0 * b2 + b0 * a2 + (a3 * b1 - a1 * b3)
    out[..., 3] = a0 * b3 + b0 * a3 + (a1 * b2 - a2 * b1)
    return out


def dcm(q: ArrayLike) -> FloatArray:
    """Direction-cosine matrix ``C(q)`` of (A2), LVLH to body: ``v_b = C v_L``."""
    q0, q1, q2, q3 = np.moveaxis(_as_quat(q), -1, 0)
    rows = [
        [1 - 2 * (q2**2 + q3**2), 2 * (q1 * q2 + q0 * q3), 2 * (q1 * q3 - q0 * q2)],
        [2 * (q1 * q2 - q0 * q3), 1 - 2 * (q1**2 + q3**2), 2 * (q2 * q3 + q0 * q1)],
        [2 * (q1 * q3 + q0 * q2), 2 * (q2 * q3 - q0 * q1), 1 - 2 * (q1**2 + q2**2)],
    ]
    return np.moveaxis(np.array(rows, dtype=float), (0, 1), (-2, -1))


def to_scipy(q: ArrayLike) -> Rotation:
    """SciPy rotation whose matrix is ``C(q)ᵀ`` (body axes expressed in LVLH)."""
    arr = normalize(q)
    return Rotation.from_quat(np.concatenate([arr[..., 1:], arr[..., :1]], axis=-1))


def from_scipy(rot: Rotation) -> FloatArray:
    """Scalar-first quaternion(s) of a SciPy rotation, with ``q0 ≥ 0``."""
    xyzw = np.asarray(rot.as_quat())
    q = np.concatenate([xyzw[..., 3:], xyzw[..., :3]], axis=-1)
    return np.where(q[..., :1] < 0.0, -q, q)


def from_euler(roll: ArrayLike, pitch: ArrayLike, yaw: ArrayLike) -> FloatArray:
    """Quaternion of the YPR sequence ``q_z(ψ) ⊗ q_y(θ) ⊗ q_x(φ)`` (docs/method.md §1), radians."""
    angles = np.stack(np.broadcast_arrays(yaw, pitch, roll), axis=-1).astype(float)
    return from_scipy(Rotation.from_euler("ZYX", angles))


def to_euler(q: ArrayLike) -> FloatArray:
    """``(roll, pitch, yaw)`` in radians of the YPR sequence (docs/method.md §1)."""
    ypr = np.asarray(to_scipy(q).as_euler("ZYX"))
    return ypr[..., ::-1].copy()


def lvlh_rate(q: ArrayLike, orbit_rate: float) -> FloatArray:
    """Inertial rate of LVLH in body axes, ``ω_LVLH(q) = −ω_orb C2(q)`` (A3)."""
    return -orbit_rate * dcm(q)[..., :, 1]


def quat_rate(q: ArrayLike, omega: ArrayLike, orbit_rate: float) -> FloatArray:
    """Kinematics ``q̇ = ½ T(q) [0; ω − ω_LVLH(q)]`` (A4)."""
    qa = _as_quat(q)
    rel = np.asarray(omega, dtype=float) - lvlh_rate(qa, orbit_rate)
    pure = np.concatenate([np.zeros(rel.shape[:-1] + (1,)), rel], axis=-1)
    return 0.5 * multiply(qa, pure)


def error_angle(qa: ArrayLike, qb: ArrayLike) -> FloatArray:
    """Principal angle (rad) of ``qa* ⊗ qb``: ``2 atan2(|vec|, |scalar|)`` (docs/method.md §1)."""
    e = multiply(conjugate(qa), qb)
    return 2.0 * np.arctan2(np.linalg.norm(e[..., 1:], axis=-1), np.abs(e[..., 0]))


def slerp(times: ArrayLike, quats: ArrayLike, at: ArrayLike) -> FloatArray:
    """Spherical linear interpolation of scalar-first quaternions (SciPy's Slerp)."""
    interp = Slerp(np.asarray(times, dtype=float), to_scipy(quats))
    return from_scipy(interp(np.asarray(at, dtype=float)))
