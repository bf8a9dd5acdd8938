"""The scenario dataclasses: :class:`Scenario`, :class:`BoundaryState`, :class:`Units`,
:class:`CampaignRanges`.

Their ``__post_init__`` runs every check of the file format again (errors still
name the TOML field, :func:`zpm.scenario.schema.toml_path`), so
:func:`dataclasses.replace` cannot build an invalid scenario.  Arrays are
read-only float64 copies; equality and hashing compare the content and ignore
``source``.
"""

from __future__ import annotations

import math
import warnings
from abc import ABC, abstractmethod
from dataclasses import dataclass, fields
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from zpm import attitude
from zpm.scenario.checks import (
    MAX_COMMANDS,
    NODES_RANGE,
    _check_inertia,
    _check_label,
    _check_text,
    _fail,
    _finite_float,
    _float_array,
    _readonly,
    _short,
    _unit_quaternion,
    check_torque_max,
)
from zpm.scenario.schema import (
    DEFAULT_CAMPAIGN,
    DEFAULT_COMMAND_INTERVAL,
    DEFAULT_KD,
    DEFAULT_KP,
    DEFAULT_NODES,
    DEFAULT_UNITS,
    toml_path,
)
from zpm.state import MOMENTUM, OMEGA, QUATERNION
from zpm.types import FloatArray

#: Largest rate-times-duration products accepted (dimensionless): sqrt(kp)·T and kd·T
#: (controller time constants per maneuver) and orbit_rate·T (radians the orbit turns);
#: the ISS scenarios have about 70, 95 and 7.  Larger finite values only make the
#: plant integration overflow or run for hours.
MAX_RATE_PRODUCT = 1e7
#: Largest (h_sat / J_min)·T accepted: the radians the CMG momentum could turn the
#: body over the maneuver (ISS: 0.7).  A vanishing inertia (1e-300·I) overflows.
MAX_MOMENTUM_TURN = 1e15


def _check_scales(s: Any, duration: float, source: str) -> None:
    """Refuse finite but absurd scales, naming the field (see MAX_RATE_PRODUCT)."""
    products = (
        ("kp", math.sqrt(s.kp) * duration, "sqrt(kp) * (tf - t0)"),
        ("kd", s.kd * duration, "kd * (tf - t0)"),
        ("orbit_rate", s.orbit_rate * duration, "orbit_rate * (tf - t0)"),
    )
    for attr, product, what in products:
        if product > MAX_RATE_PRODUCT:
            raise _fail(
                toml_path(attr),
                f"{getattr(s, attr):g} is out of scale: {what} = {product:.3g} exceeds "
                f"{MAX_RATE_PRODUCT:g}",
                "check the value and its unit (ISS: kp 1.28e-4 1/s^2, kd 1.5846e-2 1/s, "
                "orbit rate 1.1481e-3 rad/s)",
                source,
            )
    commands = math.ceil(duration / s.command_interval - 1e-9)
    if commands > MAX_COMMANDS:
        raise _fail(
            toml_path("command_interval"),
            f"{s.command_interval:g} gives {commands:,} commands over tf - t0 = {duration:g}, "
            f"more than {MAX_COMMANDS:,}",
            f"use command_interval >= {duration / MAX_COMMANDS:.3g}",
            source,
        )
    turn = s.h_sat / float(np.linalg.eigvalsh(s.inertia).min()) * duration
    if not turn <= MAX_MOMENTUM_TURN:
        raise _fail(
            toml_path("inertia"),
            f"out of scale for vehicle.h_sat = {s.h_sat:g}: (h_sat / J_min) * (tf - t0) = "
            f"{turn:.3g} exceeds {MAX_MOMENTUM_TURN:g}",
            "check the inertia and its unit (ISS: about 1e7 to 1e8 slug*ft^2)",
            source,
        )


# ---------------------------------------------------------------------------
# dataclasses


class _ContentEquality(ABC):
    """Equality and hash by ``_key()``, the record's content as plain tuples (its arrays
    compared by value, which the dataclass's own ``__eq__`` cannot do); the dataclasses
    using it are declared ``eq=False`` so that these are kept.
    """

    @abstractmethod
    def _key(self) -> tuple[Any, ...]:
        """The record's content as plain, hashable tuples."""

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, type(self)):
            return NotImplemented
        return self._key() == other._key()

    def __hash__(self) -> int:
        return hash(self._key())


@dataclass(frozen=True, eq=False)
class BoundaryState(_ContentEquality):
    """State at one end of the maneuver, docs/method.md §2 order ``x = [ω; h; q]``.

    ``omega``: body inertial angular velocity (rad/s, body axes);
    ``momentum``: CMG momentum (body axes, the scenario's momentum unit);
    ``quaternion``: unit, scalar first, body relative to LVLH (normalised on
    construction; rejected if its norm is further than 0.01 from one).
    """

    omega: FloatArray
    momentum: FloatArray
    quaternion: FloatArray

    def __post_init__(self) -> None:
        hint = "give three finite numbers"
        set_ = object.__setattr__
        set_(self, "omega", _float_array(self.omega, (3,), "omega", None, hint))
        set_(self, "momentum", _float_array(self.momentum, (3,), "momentum", None, hint))
        set_(self, "quaternion", _unit_quaternion(self.quaternion, "quaternion", None))

    @classmethod
    def from_vector(cls, x: ArrayLike) -> BoundaryState:
        """Inverse of :meth:`vector`: ``x = [ω (3), h (3), q (4)]``."""
        arr = np.asarray(x, dtype=float)
        if arr.shape != (10,):
            raise ValueError(f"state vector must have shape (10,), got {arr.shape}")
        return cls(omega=arr[OMEGA], momentum=arr[MOMENTUM], quaternion=arr[QUATERNION])

    def vector(self) -> FloatArray:
        """``(10,)`` state ``[ω, h, q]`` (docs/method.md §2 order), a new writable array."""
        return np.concatenate([self.omega, self.momentum, self.quaternion])

    @property
    def euler(self) -> FloatArray:
        """``(roll, pitch, yaw)`` in rad, yaw-pitch-roll sequence (docs/method.md §1)."""
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # SciPy's gimbal-lock warning
            return _readonly(attitude.to_euler(self.quaternion))

    def _key(self) -> tuple[tuple[float, ...], ...]:
        return (
            tuple(self.omega.tolist()),
            tuple(self.momentum.tolist()),
            tuple(self.quaternion.tolist()),
        )


@dataclass(frozen=True)
class Units:
    """Unit labels for reports and plots; the mathematics is unit-agnostic."""

    inertia: str = DEFAULT_UNITS["inertia"]
    momentum: str = DEFAULT_UNITS["momentum"]
    torque: str = DEFAULT_UNITS["torque"]
    time: str = DEFAULT_UNITS["time"]

    def __post_init__(self) -> None:
        for f in fields(self):
            _check_label(getattr(self, f.name), f"units.{f.name}", None)


def check_campaign_ranges(values: dict[str, Any], source: str | None = None) -> dict[str, float]:
    """The ``[campaign]`` half-widths as floats, or the ScenarioError of the first bad one.

    The one check of the ranges, for the file reader (``source`` given) and for
    :class:`CampaignRanges`: each a positive finite number, ``inertia_frac`` below 0.5.
    """
    out = {}
    for name, v in values.items():
        if isinstance(v, bool) or not isinstance(v, int | float) or not np.isfinite(v) or v <= 0:
            raise _fail(
                f"campaign.{name}",
                f"must be a positive finite number, got {_short(v)}",
                f"give a positive half-width, e.g. {DEFAULT_CAMPAIGN[name]}",
                source,
            )
        out[name] = float(v)
    if out["inertia_frac"] >= 0.5:
        raise _fail(
            "campaign.inertia_frac",
            f"{out['inertia_frac']:g} is not below 0.5",
            "give a fraction of each inertia element below 0.5",
            source,
        )
    return out


@dataclass(frozen=True)
class CampaignRanges:
    """Default robustness-campaign half-widths of a scenario (docs/method.md §8), ``[campaign]``.

    Single-factor draws are uniform per axis in ``±range``; window draws have
    uniform magnitude in ``[0, window_*]``.  The window ranges should reach
    well beyond the widest corrected window, so that every guidance mode's
    window is bounded by failures, not by the sampled range.
    """

    attitude_deg: float = DEFAULT_CAMPAIGN["attitude_deg"]  # per YPR angle, deg
    rate_mdeg_s: float = DEFAULT_CAMPAIGN["rate_mdeg_s"]  # per body axis, mdeg/s
    momentum: float = DEFAULT_CAMPAIGN["momentum"]  # per body axis, momentum unit
    window_attitude_deg: float = DEFAULT_CAMPAIGN["window_attitude_deg"]  # magnitude, deg
    window_rate_mdeg_s: float = DEFAULT_CAMPAIGN["window_rate_mdeg_s"]  # magnitude, mdeg/s
    inertia_frac: float = DEFAULT_CAMPAIGN["inertia_frac"]  # each inertia element, fraction
    bias_torque: float = DEFAULT_CAMPAIGN["bias_torque"]  # per body axis, torque unit

    def __post_init__(self) -> None:
        checked = check_campaign_ranges({f.name: getattr(self, f.name) for f in fields(self)})
        for name, value in checked.items():
            object.__setattr__(self, name, value)

    def for_factor(self, factor: str) -> dict[str, float]:
        """The range keys of a campaign factor (``zpm.campaign.perturbations``)."""
        table = {
            "attitude": {"attitude_deg": self.attitude_deg},
            "rate": {"rate_mdeg_s": self.rate_mdeg_s},
            "momentum": {"momentum": self.momentum},
            "window": {
                "attitude_deg": self.window_attitude_deg,
                "rate_mdeg_s": self.window_rate_mdeg_s,
            },
            "inertia": {"inertia_frac": self.inertia_frac},
            "bias": {"bias_torque": self.bias_torque},
        }
        if factor not in table:
            raise ValueError(f"unknown campaign factor {factor!r}")
        return dict(table[factor])


@dataclass(frozen=True, eq=False)
class Scenario(_ContentEquality):
    """A maneuver design problem (docs/method.md §9); build with :func:`load` / :func:`loads`.

    Units follow :attr:`units` (labels only); angles and rates are radians.
    ``realtime_perturbation`` is the real-time test case of docs/method.md §9.1, ``(roll,
    pitch, yaw)`` rad to add to the initial Euler angles, or ``None``.
    All checks of the file format run again in ``__post_init__``, so
    ``dataclasses.replace(s, tf=...)`` returns a validated scenario (or
    raises :class:`ScenarioError` naming the TOML field).
    """

    name: str
    description: str
    units: Units
    inertia: FloatArray
    orbit_rate: float
    h_sat: float
    h_max: float
    t0: float
    tf: float
    initial: BoundaryState
    final: BoundaryState
    nodes: int = DEFAULT_NODES
    torque_max: float | None = None
    peak_weight: float | None = None
    segments: tuple[int, ...] | None = None
    breakpoints: tuple[float, ...] | None = None
    kp: float = DEFAULT_KP
    kd: float = DEFAULT_KD
    command_interval: float = DEFAULT_COMMAND_INTERVAL
    realtime_perturbation: FloatArray | None = None
    campaign: CampaignRanges = CampaignRanges()
    source: str = "<python>"

    def __post_init__(self) -> None:
        src = self.source
        if not isinstance(src, str):
            raise TypeError(f"Scenario.source must be a string, got {_short(src)}")
        set_ = object.__setattr__
        set_(self, "name", _check_text(self.name, "name", src, name=True))
        set_(self, "description", _check_text(self.description, "description", src))
        if not isinstance(self.units, Units):
            raise _fail("units", f"must be a Units, got {_short(self.units)}", "use Units()", src)
        set_(self, "inertia", _check_inertia(self.inertia, toml_path("inertia"), src))

        def positive(attr: str, hint: str) -> float:
            value = _finite_float(getattr(self, attr), toml_path(attr), src, hint)
            if value <= 0.0:
                raise _fail(toml_path(attr), f"must be > 0, got {value:g}", hint, src)
            set_(self, attr, value)
            return value

        positive("orbit_rate", "give the orbit rate in rad/s (ISS: 1.1481e-3)")
        h_sat = positive("h_sat", "give the CMG momentum capacity (ISS: 14400 ft*lbf*s)")
        h_max = positive("h_max", "give a momentum bound with 0 < h_max <= vehicle.h_sat")
        if h_max > h_sat:
            raise _fail(
                toml_path("h_max"),
                f"{h_max:g} exceeds vehicle.h_sat = {h_sat:g}",
                "use 0 < h_max <= vehicle.h_sat",
                src,
            )
        t0 = _finite_float(self.t0, toml_path("t0"), src, "give the start time as a number")
        tf = _finite_float(self.tf, toml_path("tf"), src, "give the final time as a number")
        if tf <= t0:
            raise _fail(
                toml_path("tf"), f"{tf:g} is not after maneuver.t0 = {t0:g}", "use tf > t0", src
            )
        set_(self, "t0", t0)
        set_(self, "tf", tf)

        for end in ("initial", "final"):
            state = getattr(self, end)
            if not isinstance(state, BoundaryState):
                raise _fail(
                    toml_path(end),
                    f"must be a BoundaryState, got {_short(state)}",
                    "use BoundaryState(omega, momentum, quaternion)",
                    src,
                )
            h_norm = float(np.linalg.norm(state.momentum))
            if not h_norm < h_max:
                raise _fail(
                    f"{toml_path(end)}.momentum",
                    f"|h| = {h_norm:.6g} is not below maneuver.h_max = {h_max:g}",
                    "give a boundary momentum strictly inside the design bound",
                    src,
                )

        nodes = self.nodes
        lo, hi = NODES_RANGE
        hint = f"give an integer LGL order N in [{lo}, {hi}]"
        if not isinstance(nodes, int | np.integer) or isinstance(nodes, bool | np.bool_):
            raise _fail(toml_path("nodes"), f"must be an integer, got {_short(nodes)}", hint, src)
        if not lo <= int(nodes) <= hi:
            raise _fail(toml_path("nodes"), f"{int(nodes)} is outside [{lo}, {hi}]", hint, src)
        set_(self, "nodes", int(nodes))
        if self.torque_max is not None:
            dh = float(np.linalg.norm(self.final.momentum - self.initial.momentum))
            set_(
                self,
                "torque_max",
                check_torque_max(self.torque_max, h_sat, tf - t0, dh, toml_path("torque_max"), src),
            )
        if self.peak_weight is not None:
            positive(
                "peak_weight",
                "give the weight w > 0 of w * gamma (cost per momentum^2) or drop the key",
            )
        segments, breakpoints = _check_mesh(self.segments, self.breakpoints, src)
        set_(self, "segments", segments)
        set_(self, "breakpoints", breakpoints)

        positive("kp", f"give a positive gain in 1/s^2 (default {DEFAULT_KP:g})")
        positive("kd", f"give a positive gain in 1/s (default {DEFAULT_KD:g})")
        dt = positive("command_interval", "give a positive hold interval <= tf - t0")
        if dt > tf - t0:
            raise _fail(
                toml_path("command_interval"),
                f"{dt:g} exceeds the maneuver duration tf - t0 = {tf - t0:g}",
                "use 0 < command_interval <= tf - t0",
                src,
            )
        _check_scales(self, tf - t0, src)
        if self.realtime_perturbation is not None:
            set_(
                self,
                "realtime_perturbation",
                _float_array(
                    self.realtime_perturbation,
                    (3,),
                    toml_path("realtime_perturbation"),
                    src,
                    "give three finite angles (roll, pitch, yaw)",
                ),
            )

    @property
    def duration(self) -> float:
        """``tf − t0``."""
        return self.tf - self.t0

    def _key(self) -> tuple[Any, ...]:
        """Content equality: every field but ``source``."""
        out: list[Any] = []
        for f in fields(self):
            if f.name == "source":
                continue
            value = getattr(self, f.name)
            if isinstance(value, np.ndarray):
                value = (value.shape, tuple(value.ravel().tolist()))
            out.append(value)
        return tuple(out)


def _check_mesh(
    segments: object, breakpoints: object, source: str | None
) -> tuple[tuple[int, ...] | None, tuple[float, ...] | None]:
    """``solver.segments`` (one LGL order per segment) and ``solver.breakpoints``."""
    lo, hi = NODES_RANGE
    seg_field, bp_field = toml_path("segments"), toml_path("breakpoints")
    if segments is None:
        if breakpoints is not None:
            raise _fail(
                bp_field,
                "needs solver.segments",
                "give segments = [N1, N2, ...] (one LGL order per segment) or drop breakpoints",
                source,
            )
        return None, None
    hint = f"give a list of integer LGL orders, one per segment, each in [{lo}, {hi}]"
    if isinstance(segments, np.ndarray):
        segments = segments.tolist()
    if not isinstance(segments, list | tuple) or not segments:
        raise _fail(seg_field, f"must be a non-empty list, got {_short(segments)}", hint, source)
    orders: list[int] = []
    for i, n in enumerate(segments):
        if not isinstance(n, int | np.integer) or isinstance(n, bool | np.bool_):
            raise _fail(
                seg_field, f"entry {i + 1} must be an integer, got {_short(n)}", hint, source
            )
        if not lo <= int(n) <= hi:
            raise _fail(
                seg_field, f"entry {i + 1} = {int(n)} is outside [{lo}, {hi}]", hint, source
            )
        orders.append(int(n))
    if sum(orders) > hi:
        raise _fail(
            seg_field,
            f"the orders add up to {sum(orders)}, above {hi}",
            f"use fewer or lower-order segments (total order at most {hi})",
            source,
        )
    k = len(orders)
    if breakpoints is None:
        return tuple(orders), None
    bp_hint = (
        f"give {k - 1} increasing fractions of the horizon strictly between 0 and 1 "
        f"(one per junction of the {k} segments), or drop breakpoints for equal segments"
    )
    if isinstance(breakpoints, np.ndarray):
        breakpoints = breakpoints.tolist()
    if not isinstance(breakpoints, list | tuple):
        raise _fail(bp_field, f"must be a list, got {_short(breakpoints)}", bp_hint, source)
    if len(breakpoints) != k - 1:
        raise _fail(bp_field, f"has {len(breakpoints)} entries, not {k - 1}", bp_hint, source)
    fractions = [_finite_float(b, bp_field, source, bp_hint) for b in breakpoints]
    full = [0.0, *fractions, 1.0]
    if not all(a < b for a, b in zip(full[:-1], full[1:], strict=True)):
        raise _fail(
            bp_field, f"{fractions} do not increase strictly inside (0, 1)", bp_hint, source
        )
    return tuple(orders), tuple(fractions)
