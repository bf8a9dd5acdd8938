"""Rigid-body attitude dynamics with CMG momentum and gravity gradient (docs/method.md §2).

This is the *plant* physics, in NumPy, independent of the CasADi model the
optimiser uses (:mod:`zpm.nominal.model`); tests check that the two agree
where they should.  The plant may differ from the optimiser's model by an
inertia error and disturbance torques (:class:`PlantModel`), and it applies
the CMG saturation of docs/method.md §2.

State ``x = [ω (3), h (3), q (4)]``: body inertial rate, total CMG momentum
in body axes, attitude quaternion of body relative to LVLH (scalar first).
Units are whatever the caller uses consistently (the ISS scenarios are
imperial: slug·ft², ft·lbf·s, ft·lbf, s, rad/s).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

from zpm import attitude
from zpm.state import MOMENTUM, OMEGA, QUATERNION
from zpm.types import FloatArray

Disturbance = Callable[[float, FloatArray], FloatArray]


def gravity_gradient(q: ArrayLike, inertia: ArrayLike, orbit_rate: float) -> FloatArray:
    """Gravity-gradient torque ``τ_gg = 3 ω_orb² C3 × (J C3)`` (D3), body axes.

    ``C3`` is the nadir (LVLH z) direction in body axes, third column of (A2).
    Accepts stacked quaternions ``(..., 4)``.
    """
    c3 = attitude.dcm(q)[..., :, 2]
    jc3 = c3 @ np.asarray(inertia, dtype=float).T
    return 3.0 * orbit_rate**2 * np.cross(c3, jc3)


def saturate_torque(u: ArrayLike, h: ArrayLike, h_sat: float) -> FloatArray:
    """CMG torque actually produced when the array may be saturated (docs/method.md §2).

    While ``|h| ≥ h_sat`` and ``hᵀu > 0`` the commanded torque is projected
    onto the plane normal to ``h``: the array cannot grow its momentum.
    Works on stacks ``(..., 3)``.
    """
    u_arr = np.asarray(u, dtype=float)
    h_arr = np.asarray(h, dtype=float)
    hh = np.sum(h_arr * h_arr, axis=-1, keepdims=True)
    hu = np.sum(h_arr * u_arr, axis=-1, keepdims=True)
    active = (hh >= h_sat**2) & (hu > 0.0)
    safe_hh = np.where(hh > 0.0, hh, 1.0)
    return np.where(active, u_arr - (hu / safe_hh) * h_arr, u_arr)


def limit_torque(u: ArrayLike, torque_max: float | None) -> FloatArray:
    """Commanded CMG torque saturated at ``|u| ≤ τ_max`` (docs/method.md §10.4), direction kept.

    The array's gimbal-rate limit caps the torque it can produce; ``None`` is
    no limit.  Works on stacks ``(..., 3)``.
    """
    u_arr = np.asarray(u, dtype=float)
    if torque_max is None:
        return u_arr
    norm = np.sqrt(np.sum(u_arr * u_arr, axis=-1, keepdims=True))
    return np.where(
        norm > torque_max, u_arr * (torque_max / np.where(norm > 0.0, norm, 1.0)), u_arr
    )


@dataclass(frozen=True)
class PlantModel:
    """The simulated vehicle: what the optimiser assumed, plus what it did not see.

    Attributes
    ----------
    inertia : the optimiser's (nominal) inertia ``J`` (3, 3)
    orbit_rate : ``ω_orb`` (rad/s)
    h_sat : CMG momentum capacity
    inertia_error : additive error ``ΔJ`` (3, 3); the plant flies ``J + ΔJ``
        (must stay symmetric positive definite)
    bias_torque : constant disturbance torque in body axes (3,)
    disturbance : optional further disturbance ``τ_d(t, q)`` (D1), body axes
    torque_max : CMG torque limit (the commanded torque saturates at it), or ``None``
    """

    inertia: FloatArray
    orbit_rate: float
    h_sat: float
    inertia_error: FloatArray = field(default_factory=lambda: np.zeros((3, 3)))
    bias_torque: FloatArray = field(default_factory=lambda: np.zeros(3))
    disturbance: Disturbance | None = None
    torque_max: float | None = None

    def __post_init__(self) -> None:
        j = np.asarray(self.inertia, dtype=float) + np.asarray(self.inertia_error, dtype=float)
        if j.shape != (3, 3):
            raise ValueError(f"plant inertia must be 3x3, got shape {j.shape}")
        if not np.allclose(j, j.T, rtol=1e-9, atol=0.0):
            raise ValueError("plant inertia (inertia + inertia_error) must be symmetric")
        if np.linalg.eigvalsh(j).min() <= 0.0:
            raise ValueError("plant inertia (inertia + inertia_error) must be positive definite")
        if self.h_sat <= 0.0:
            raise ValueError(f"h_sat must be positive, got {self.h_sat}")
        if self.torque_max is not None and not (
            np.isfinite(self.torque_max) and self.torque_max > 0.0
        ):
            raise ValueError(f"torque_max must be positive and finite, got {self.torque_max}")
        if np.shape(self.bias_torque) != (3,):
            raise ValueError(
                f"bias_torque must have 3 components, got {np.shape(self.bias_torque)}"
            )

    @property
    def plant_inertia(self) -> FloatArray:
        """The inertia the plant actually flies, ``J + ΔJ``."""
        return np.asarray(self.inertia, dtype=float) + np.asarray(self.inertia_error, dtype=float)

    def disturbance_torque(self, t: float, q: FloatArray) -> FloatArray:
        """``τ_d(t, q)``: bias plus the optional disturbance function (D1)."""
        tau = np.asarray(self.bias_torque, dtype=float)
        if self.disturbance is not None:
            tau = tau + np.asarray(self.disturbance(t, q), dtype=float)
        return tau


def state_derivative(
    x: ArrayLike,
    u: ArrayLike,
    inertia: ArrayLike,
    orbit_rate: float,
    disturbance: ArrayLike | None = None,
) -> FloatArray:
    """``ẋ`` of (D1), (D2), (A4) for state ``[ω, h, q]`` and CMG torque ``u``.

    No saturation here (see :func:`saturate_torque`); ``disturbance`` is
    ``τ_d`` in body axes.  Works on stacks ``(..., 10)`` / ``(..., 3)``.
    """
    xa = np.asarray(x, dtype=float)
    ua = np.asarray(u, dtype=float)
    j = np.asarray(inertia, dtype=float)
    omega, h, q = xa[..., OMEGA], xa[..., MOMENTUM], xa[..., QUATERNION]
    torque = -np.cross(omega, omega @ j.T + h) - ua + gravity_gradient(q, j, orbit_rate)
    if disturbance is not None:
        torque = torque + np.asarray(disturbance, dtype=float)
    omega_dot = (
        np.linalg.solve(j, torque[..., None])[..., 0]
        if torque.ndim > 1
        else np.linalg.solve(j, torque)
    )
    q_dot = attitude.quat_rate(q, omega, orbit_rate)
    return np.concatenate([omega_dot, np.broadcast_to(ua, h.shape), q_dot], axis=-1)


def angular_momentum_lvlh(x: ArrayLike, inertia: ArrayLike) -> FloatArray:
    """Total angular momentum ``J ω + h`` expressed in LVLH axes, ``C(q)ᵀ (Jω + h)``.

    With ``ω_orb = 0`` (LVLH then inertial) and no external torque this is
    conserved: a test invariant of (D1)–(D2), (A4).
    """
    xa = np.asarray(x, dtype=float)
    omega, h, q = xa[..., OMEGA], xa[..., MOMENTUM], xa[..., QUATERNION]
    body = omega @ np.asarray(inertia, dtype=float).T + h
    return np.einsum("...ji,...j->...i", attitude.dcm(q), body)
