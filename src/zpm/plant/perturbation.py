"""Perturbations of a flight's initial state (docs/method.md §8)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from zpm import attitude
from zpm.state import MOMENTUM, OMEGA, QUATERNION
from zpm.types import FloatArray


def perturbed_state(
    x0: ArrayLike,
    attitude_rad: ArrayLike = (0.0, 0.0, 0.0),
    rate: ArrayLike = (0.0, 0.0, 0.0),
    momentum: ArrayLike = (0.0, 0.0, 0.0),
) -> FloatArray:
    """``x0 = [ω, h, q]`` with perturbations (docs/method.md §8).

    The attitude perturbation ``(roll, pitch, yaw)`` (rad) is *added to the
    Euler angles* of ``q``; rate and momentum perturbations add per axis.
    """
    x = np.asarray(x0, dtype=float).copy()
    euler = attitude.to_euler(x[QUATERNION]) + np.asarray(attitude_rad, dtype=float)
    x[QUATERNION] = attitude.from_euler(*euler)
    x[OMEGA] += np.asarray(rate, dtype=float)
    x[MOMENTUM] += np.asarray(momentum, dtype=float)
    return x


def _triple(values: Sequence[float], what: str) -> tuple[float, float, float]:
    out = tuple(float(v) for v in values)
    if len(out) != 3 or not all(math.isfinite(v) for v in out):
        raise ValueError(f"{what} must be three finite numbers, got {list(values)!r}")
    return out


@dataclass(frozen=True)
class Perturbation:
    """Initial-state perturbation of a flight (docs/method.md §8), in the units users give it.

    ``attitude_deg``: (roll, pitch, yaw) deg added to the initial Euler angles;
    ``rate_mdeg_s``: body rate per axis, mdeg/s; ``momentum``: CMG momentum per
    axis, scenario momentum unit.
    """

    attitude_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rate_mdeg_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    momentum: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        set_(self, "attitude_deg", _triple(self.attitude_deg, "attitude perturbation"))
        set_(self, "rate_mdeg_s", _triple(self.rate_mdeg_s, "rate perturbation"))
        set_(self, "momentum", _triple(self.momentum, "momentum perturbation"))

    @property
    def is_zero(self) -> bool:
        """No perturbation in any component."""
        return not any(self.attitude_deg + self.rate_mdeg_s + self.momentum)

    def initial_state(self, x0: Any) -> Any:
        """``x0 = [ω, h, q]`` perturbed; ``x0`` itself (a copy) when there is no perturbation."""
        if self.is_zero:
            return np.array(x0, dtype=float)
        return perturbed_state(
            x0,
            attitude_rad=np.radians(self.attitude_deg),
            rate=np.radians(self.rate_mdeg_s) * 1e-3,
            momentum=self.momentum,
        )

    def describe(self, momentum_unit: str) -> str:
        """Short text, e.g. ``attitude (2.23, -2.48, -2.98) deg``; ``none`` if zero."""
        parts = []
        fmt = lambda v: "(" + ", ".join(f"{x:g}" for x in v) + ")"  # noqa: E731
        if any(self.attitude_deg):
            parts.append(f"attitude {fmt(self.attitude_deg)} deg")
        if any(self.rate_mdeg_s):
            parts.append(f"rate {fmt(self.rate_mdeg_s)} mdeg/s")
        if any(self.momentum):
            parts.append(f"momentum {fmt(self.momentum)} {momentum_unit}")
        return "; ".join(parts) if parts else "none"

    def to_json_dict(self) -> dict[str, list[float]]:
        """The perturbation as JSON lists, under its field names."""
        return {
            "attitude_deg": list(self.attitude_deg),
            "rate_mdeg_s": list(self.rate_mdeg_s),
            "momentum": list(self.momentum),
        }
