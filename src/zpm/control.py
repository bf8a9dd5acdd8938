"""PD attitude controller and command generation from a nominal maneuver (docs/method.md §3).

The vehicle flies time-tagged attitude and rate commands ``q_c``, ``ω_c``
through the proportional-derivative law

    q_e = q_c* ⊗ q   (sign chosen with q_e0 ≥ 0),   ω_e = ω − ω_c        (C1)
    u = J (K_p ε + K_d ω_e),   ε = 2 q_e,vec                             (C2)

Command rule (feed-forward, docs/method.md §3).  (C2) has six unknowns for three
equations; zpm commands the nominal attitude and biases the rate command so
that the rate term alone produces the nominal torque:

    q_c = q*(t_k),   ω_c = ω*(t_k) − (K_d J)⁻¹ u*(t_k).

On the nominal state ``ε = 0`` and ``ω_e = (K_d J)⁻¹ u*``, so (C2) returns
``u*`` exactly (tested to round-off).  Commands are sampled at
``t_k = t_0 + k Δt`` and held (zero-order hold) until the next update.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike

from zpm import attitude
from zpm.state import OMEGA, QUATERNION
from zpm.types import FloatArray

#: Gains published for the ISS zero-propellant maneuvers (docs/method.md §3).
DEFAULT_KP = 1.28e-4  # s⁻²
DEFAULT_KD = 1.5846e-2  # s⁻¹


class Nominal(Protocol):
    """What the command rule reads of a nominal: its span (s) and its state and control
    histories.  A :class:`zpm.nominal.Solution` is one; this module sits below
    :mod:`zpm.nominal` and names no type of it.
    """

    @property
    def t0(self) -> float:
        """Start time, s."""

    @property
    def tf(self) -> float:
        """Final time, s."""

    def state_at(self, t: FloatArray) -> FloatArray:
        """States ``[ω, h, q, ...]`` (K, >= 10) at times ``t`` (K,), s."""

    def control_at(self, t: FloatArray) -> FloatArray:
        """Controls (K, >= 3) at times ``t`` (K,), s; the torque first."""


def attitude_error(q: ArrayLike, q_c: ArrayLike) -> FloatArray:
    """``q_e = q_c* ⊗ q`` with the sign chosen so that ``q_e0 ≥ 0`` (C1)."""
    qe = attitude.multiply(attitude.conjugate(q_c), q)
    return np.where(qe[..., :1] < 0.0, -qe, qe)


def pd_torque(
    q: ArrayLike,
    omega: ArrayLike,
    q_c: ArrayLike,
    omega_c: ArrayLike,
    inertia: ArrayLike,
    kp: float = DEFAULT_KP,
    kd: float = DEFAULT_KD,
) -> FloatArray:
    """Commanded CMG torque of the PD law (C1)–(C2); works on stacks ``(..., 4)``/``(..., 3)``.

    ``inertia`` is the controller's model of ``J`` (the optimiser's, not
    necessarily the plant's).  Torque in the units of ``inertia · rate / time``.
    """
    eps = 2.0 * attitude_error(q, q_c)[..., 1:]
    omega_e = np.asarray(omega, dtype=float) - np.asarray(omega_c, dtype=float)
    return (kp * eps + kd * omega_e) @ np.asarray(inertia, dtype=float).T


@dataclass(frozen=True)
class Commands:
    """Time-tagged attitude and rate commands, held between updates (zero-order hold).

    ``times[k]`` is when command ``k`` takes effect (s); it holds until
    ``times[k + 1]`` (the last one until the end of the maneuver).
    """

    times: FloatArray  # (M,)
    quaternions: FloatArray  # (M, 4)
    rates: FloatArray  # (M, 3) rad/s

    def __post_init__(self) -> None:
        if self.times.ndim != 1 or self.times.size == 0:
            raise ValueError("commands need at least one time tag")
        if np.any(np.diff(self.times) <= 0.0):
            raise ValueError("command times must be strictly increasing")
        if self.quaternions.shape != (self.times.size, 4) or self.rates.shape != (
            self.times.size,
            3,
        ):
            raise ValueError("command arrays must be (M, 4) quaternions and (M, 3) rates")

    @classmethod
    def trusted(cls, times: FloatArray, quaternions: FloatArray, rates: FloatArray) -> Commands:
        """Commands from arrays already known to satisfy the checks (no validation).

        For the flight-software update path, whose time tags and shapes are
        validated once when its gains are built; anything else should use
        the checking constructor.
        """
        obj = object.__new__(cls)
        object.__setattr__(obj, "times", times)
        object.__setattr__(obj, "quaternions", quaternions)
        object.__setattr__(obj, "rates", rates)
        return obj

    def __len__(self) -> int:
        return int(self.times.size)

    def index_at(self, t: float) -> int:
        """Index of the command in force at time ``t`` (the last one tagged ≤ t)."""
        return max(0, int(np.searchsorted(self.times, t, side="right")) - 1)

    def at(self, t: float) -> tuple[FloatArray, FloatArray]:
        """The command in force at time ``t`` (s): its quaternion (4,) and rate (3,) rad/s."""
        k = self.index_at(t)
        return self.quaternions[k], self.rates[k]

    def replaced_from(self, other: Commands, t: float) -> Commands:
        """These commands before ``t``, ``other``'s from ``t`` on (a guidance update)."""
        keep = self.times < t
        take = other.times >= t
        return Commands(
            times=np.concatenate([self.times[keep], other.times[take]]),
            quaternions=np.concatenate([self.quaternions[keep], other.quaternions[take]]),
            rates=np.concatenate([self.rates[keep], other.rates[take]]),
        )


def feedforward_commands(
    times: ArrayLike,
    quaternions: ArrayLike,
    rates: ArrayLike,
    torques: ArrayLike,
    inertia: ArrayLike,
    kd: float = DEFAULT_KD,
) -> Commands:
    """Commands that make (C2) return ``torques`` on the given trajectory (method.md §3 rule)."""
    j = np.asarray(inertia, dtype=float)
    u = np.asarray(torques, dtype=float)
    bias = u @ np.linalg.inv(kd * j).T  # (K_d J)⁻¹ u*: one 3×3 inverse for every time
    q = attitude.normalize(quaternions)
    return Commands(
        times=np.asarray(times, dtype=float).copy(),
        quaternions=np.where(q[:, :1] < 0.0, -q, q),
        rates=np.asarray(rates, dtype=float) - bias,
    )


def command_times(t0: float, tf: float, interval: float) -> FloatArray:
    """Update times ``t0, t0 + Δt, …`` strictly before ``tf``."""
    if not interval > 0.0:
        raise ValueError(f"command interval must be positive, got {interval}")
    count = int(np.ceil((tf - t0) / interval - 1e-9))
    return np.asarray(t0 + interval * np.arange(max(count, 1)), dtype=float)


def nominal_commands(solution: Nominal, inertia: ArrayLike, kd: float, interval: float) -> Commands:
    """Feed-forward commands sampled from a nominal solution every ``interval`` seconds.

    A command-level design (:class:`zpm.nominal.commands.CommandSolution`) gives its own
    commands instead: at each time tag the designed command in force.

    ``solution`` is any :class:`Nominal` (a :class:`zpm.nominal.Solution`).
    """
    designed = getattr(solution, "commands_every", None)
    if callable(designed):  # a command-level design flies its own commands (method.md §13)
        return designed(interval)
    t = command_times(solution.t0, solution.tf, interval)
    x = solution.state_at(t)
    u = solution.control_at(t)[:, 0:3]
    return feedforward_commands(t, x[:, QUATERNION], x[:, OMEGA], u, inertia, kd)
