"""The scenario file format, described once: every section and key of a scenario TOML file.

:data:`SECTIONS` and :data:`FIELDS` drive the reader and the writer
(:mod:`zpm.scenario.toml_io`: unknown and missing keys, the type of each value,
the defaults, the order and comments of :func:`~zpm.scenario.to_toml`), the
TOML paths that error messages name, and the key tables of
``docs/scenario-format.md`` (:mod:`zpm.scenario.schema_doc`).

A :class:`Field` is one key: its dotted TOML path, its :class:`Kind` (how a value
is read, checked and written), its default (or :data:`REQUIRED` / :data:`OPTIONAL`),
the attribute it fills, its unit and its meaning.  The checks that relate several
values (``h_max <= h_sat``, ``tf > t0``, the mesh, the scales) are in
:class:`zpm.scenario.Scenario` itself, so that :func:`dataclasses.replace` runs them too.
"""

from __future__ import annotations

import math
import unicodedata
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np

from zpm.scenario.checks import (
    _check_inertia,
    _check_integer,
    _check_label,
    _check_text,
    _finite_float,
    _float_array,
    _readonly,
    _unit_quaternion,
)
from zpm.types import FloatArray

__all__ = [
    "DEFAULT_CAMPAIGN",
    "DEFAULT_COMMAND_INTERVAL",
    "DEFAULT_KD",
    "DEFAULT_KP",
    "DEFAULT_NODES",
    "DEFAULT_UNITS",
    "FIELDS",
    "OPTIONAL",
    "REQUIRED",
    "SECTIONS",
    "Field",
    "Kind",
    "Section",
    "fields_of",
    "toml_path",
]

DEFAULT_NODES = 40
DEFAULT_KP = 1.28e-4  # s^-2, docs/method.md §3 published ISS gain
DEFAULT_KD = 1.5846e-2  # s^-1, docs/method.md §3 published ISS gain
DEFAULT_COMMAND_INTERVAL = 10.0  # s
#: ``[units]`` labels when absent.
DEFAULT_UNITS = {"inertia": "slug*ft^2", "momentum": "ft*lbf*s", "torque": "ft*lbf", "time": "s"}
#: ``[campaign]`` half-widths when absent (docs/method.md §8).
DEFAULT_CAMPAIGN = {
    "attitude_deg": 4.0,
    "rate_mdeg_s": 7.0,
    "momentum": 3000.0,
    "window_attitude_deg": 20.0,
    "window_rate_mdeg_s": 20.0,
    "inertia_frac": 0.05,
    "bias_torque": 0.5,
}


class _Marker:
    def __init__(self, name: str) -> None:
        self.name = name

    def __repr__(self) -> str:
        return self.name


#: Default of a key that must be given (in its section, when the section is present).
REQUIRED: Any = _Marker("REQUIRED")
#: Default of an optional key without a value: absent means ``None``.
OPTIONAL: Any = _Marker("OPTIONAL")


# ---------------------------------------------------------------------------
# TOML literals


def _toml_string(text: str) -> str:
    escapes = {
        '"': '\\"',
        "\\": "\\\\",
        "\b": "\\b",
        "\t": "\\t",
        "\n": "\\n",
        "\f": "\\f",
        "\r": "\\r",
    }
    out = []
    for c in text:
        if c in escapes:
            out.append(escapes[c])
        elif unicodedata.category(c) == "Cc":
            out.append(f"\\u{ord(c):04X}")
        else:
            out.append(c)
    return '"' + "".join(out) + '"'


def _toml_float(x: float) -> str:
    return repr(float(x))  # shortest round-trip repr; valid TOML for finite floats


def _toml_vector(values: Iterable[float]) -> str:
    return "[" + ", ".join(_toml_float(v) for v in values) + "]"


def _toml_matrix(rows: Iterable[Iterable[float]]) -> str:
    return "[\n" + "".join(f"    {_toml_vector(row)},\n" for row in rows) + "]"


def _toml_integers(values: Iterable[int]) -> str:
    return "[" + ", ".join(str(n) for n in values) + "]"


# ---------------------------------------------------------------------------
# kinds of values

#: ``read(value, field, source, example)``: the checked value (or a ScenarioError).
Reader = Callable[[Any, str, str, str], Any]


@dataclass(frozen=True)
class Kind:
    """How one kind of value is read from TOML, checked, written back and documented."""

    doc: str  # the type column of the docs
    read: Reader
    write: Callable[[Any], str]


def _number(v: Any, f: str, src: str, example: str) -> float:
    return _finite_float(v, f, src, f"use {example}")


def _vector3(v: Any, f: str, src: str, example: str) -> FloatArray:
    return _float_array(v, (3,), f, src, f"use {example}")


NAME = Kind("string", lambda v, f, src, ex: _check_text(v, f, src, name=True), _toml_string)
TEXT = Kind("string", lambda v, f, src, ex: _check_text(v, f, src), _toml_string)
LABEL = Kind("string", lambda v, f, src, ex: _check_label(v, f, src), _toml_string)
NUMBER = Kind("number", _number, _toml_float)
INTEGER = Kind("integer", lambda v, f, src, ex: _check_integer(v, f, src), str)
VECTOR3 = Kind("3 numbers", _vector3, _toml_vector)
QUATERNION = Kind("4 numbers", lambda v, f, src, ex: _unit_quaternion(v, f, src), _toml_vector)
INERTIA = Kind("3×3 list of lists", lambda v, f, src, ex: _check_inertia(v, f, src), _toml_matrix)
# The mesh lists are checked together, with the other fields, by Scenario.__post_init__.
ORDERS = Kind("list of integers", lambda v, f, src, ex: v, _toml_integers)
FRACTIONS = Kind("list of numbers", lambda v, f, src, ex: v, _toml_vector)


# ---------------------------------------------------------------------------
# the table


class _Dotted:
    """A dotted TOML path ``"maneuver.initial.omega"``: ``key`` ``"omega"``, ``parent``
    ``"maneuver.initial"`` (``""``: the top level).
    """

    path: str

    @property
    def key(self) -> str:
        return self.path.rpartition(".")[2]

    @property
    def parent(self) -> str:
        return self.path.rpartition(".")[0]


@dataclass(frozen=True)
class Section(_Dotted):
    """One TOML table (``""`` is the top level)."""

    path: str
    required: bool
    example: str  # what a missing required section's fix adds, e.g. "a [vehicle] section"
    comment: str = ""  # the comment to_toml writes after the header
    documented_with: str | None = None  # another section whose table documents this one


@dataclass(frozen=True)
class Field(_Dotted):
    """One key of a scenario file.

    ``attr`` is the attribute the value fills (of :class:`~zpm.scenario.Scenario`, or of
    :class:`~zpm.scenario.Units`, :class:`~zpm.scenario.BoundaryState`,
    :class:`~zpm.scenario.CampaignRanges` for their sections); ``load`` turns the
    checked file value into it and ``dump`` the attribute back into the file value.
    ``example`` is the fix for a missing or mistyped value; ``comment`` is what
    to_toml writes after the value, ``{inertia}``, ``{momentum}``, ``{torque}`` and
    ``{time}`` replaced by the scenario's unit labels (``comment_above`` writes it on
    the line before).
    """

    path: str
    kind: Kind
    doc: str
    example: str
    default: Any = REQUIRED
    unit: str = ""
    attr: str | None = None
    comment: str = ""
    comment_above: bool = False
    doc_default: str | None = None
    load: Callable[[Any], Any] | None = None
    dump: Callable[[Any], Any] | None = None

    @property
    def section(self) -> str:
        """The path of the section that holds the key."""
        return self.parent

    @property
    def name(self) -> str:
        """The attribute, or the key when they are the same."""
        return self.attr or self.key


def _rad(deg: FloatArray) -> FloatArray:
    return _readonly(np.deg2rad(deg))


def _deg_for(rad: FloatArray) -> list[float]:
    """Degrees ``d`` with ``deg2rad(d) == rad`` exactly, when a float within 8 ulp has it."""
    # Not always possible: near some values deg2rad steps over more than one ulp, so
    # the round trip of ``realtime_perturbation`` is exact only to 1 ulp.

    def one(target: float) -> float:
        first = float(np.rad2deg(target))
        for direction in (math.inf, -math.inf):
            c = first
            for _ in range(9):
                if float(np.deg2rad(c)) == target:
                    return c
                c = math.nextafter(c, direction)
        return first

    return [one(x) for x in np.asarray(rad, dtype=float).tolist()]


SECTIONS: tuple[Section, ...] = (
    Section("", True, ""),
    Section("units", False, "[units]", "labels only"),
    Section("vehicle", True, "a [vehicle] section"),
    Section("orbit", True, "an [orbit] section"),
    Section("maneuver", True, "a [maneuver] section"),
    Section("maneuver.initial", True, "a [maneuver.initial] section"),
    Section(
        "maneuver.final", True, "a [maneuver.final] section", documented_with="maneuver.initial"
    ),
    Section("solver", False, "[solver]"),
    Section("controller", False, "[controller]"),
    Section("realtime", False, "[realtime]"),
    Section("campaign", False, "[campaign]"),
)


def _boundary(end: str) -> tuple[Field, ...]:
    p = f"maneuver.{end}"
    one_of = "one of these two"
    return (
        Field(
            f"{p}.euler_deg",
            VECTOR3,
            "(roll, pitch, yaw), yaw-pitch-roll sequence LVLH → body (docs/method.md §1)",
            "euler_deg = [roll, pitch, yaw] (deg)",
            OPTIONAL,
            "deg",
            attr="euler",
            comment="(roll, pitch, yaw) deg, YPR",
            doc_default=one_of,
            dump=np.rad2deg,
        ),
        Field(
            f"{p}.quaternion",
            QUATERNION,
            "scalar first, body relative to LVLH",
            "quaternion = [q0, q1, q2, q3]",
            OPTIONAL,
            comment="scalar first, body rel. LVLH",
            doc_default=one_of,
        ),
        Field(
            f"{p}.omega",
            VECTOR3,
            "body inertial angular velocity, body axes",
            "omega = [wx, wy, wz] (rad/s)",
            unit="rad/time",
            comment="body inertial rate, rad/{time}",
        ),
        Field(
            f"{p}.momentum",
            VECTOR3,
            "CMG momentum, body axes; \\|h\\| < h_max",
            "momentum = [hx, hy, hz]",
            unit="momentum",
            comment="CMG momentum, {momentum}",
        ),
    )


def _units() -> tuple[Field, ...]:
    what = {"inertia": "inertia", "momentum": "momentum", "torque": "torque", "time": "time"}
    return tuple(
        Field(
            f"units.{key}",
            LABEL,
            f"label of the {what[key]} unit: non-empty, one line",
            f'{key} = "..."',
            default,
        )
        for key, default in DEFAULT_UNITS.items()
    )


def _campaign() -> tuple[Field, ...]:
    single = "single-factor: uniform per"
    rows = {
        "attitude_deg": ("deg", "per YPR angle, deg", f"{single} YPR angle in ±range, added to "
                         "the initial Euler angles"),
        "rate_mdeg_s": ("mdeg/s", "per body axis, mdeg/s", f"{single} body axis"),
        "momentum": ("momentum", "per body axis, {momentum}", f"{single} body axis"),
        "window_attitude_deg": ("deg", "magnitude, deg", "window: attitude-error magnitude "
                                "uniform in [0, range], random direction"),
        "window_rate_mdeg_s": ("mdeg/s", "magnitude, mdeg/s", "window: rate-error magnitude "
                               "uniform in [0, range], random direction"),
        "inertia_frac": ("", "each inertia element", "model error: each inertia element "
                         "(moments and products) scaled by 1 ± up to this, < 0.5; a draw "
                         "that is not a realisable inertia is drawn again (docs/campaigns.md)"),
        "bias_torque": ("torque", "per body axis, {torque}", "model error: constant "
                        "disturbance torque, uniform per body axis"),
    }  # fmt: skip
    return tuple(
        Field(
            f"campaign.{key}",
            NUMBER,
            doc,
            f"{key} = {DEFAULT_CAMPAIGN[key]}",
            DEFAULT_CAMPAIGN[key],
            unit,
            comment=comment,
        )
        for key, (unit, comment, doc) in rows.items()
    )


FIELDS: tuple[Field, ...] = (
    Field("name", NAME, "scenario name: non-empty, one line, no `/` or `\\`", 'name = "..."'),
    Field("description", TEXT, "one-line description", 'description = "..."', ""),
    *_units(),
    Field(
        "vehicle.inertia",
        INERTIA,
        "J in body axes: symmetric, positive definite, realisable",
        "inertia = [[...], [...], [...]]",
        unit="inertia",
        attr="inertia",
        comment="inertia, body axes, {inertia}",
        comment_above=True,
    ),
    Field(
        "vehicle.h_sat",
        NUMBER,
        "CMG array capacity, > 0",
        "h_sat = <CMG capacity>",
        unit="momentum",
        attr="h_sat",
        comment="CMG momentum capacity, {momentum}",
    ),
    Field(
        "orbit.rate",
        NUMBER,
        "circular-orbit rate ω_orb, > 0",
        "rate = <orbit rate, rad/s>",
        unit="rad/time",
        attr="orbit_rate",
        comment="rad/{time}",
    ),
    Field(
        "maneuver.t0",
        NUMBER,
        "start time",
        "t0 = <start time>",
        0.0,
        "time",
        attr="t0",
        comment="{time}",
    ),
    Field(
        "maneuver.tf",
        NUMBER,
        "final time, > t0",
        "tf = <final time>",
        unit="time",
        attr="tf",
        comment="{time}",
    ),
    Field(
        "maneuver.h_max",
        NUMBER,
        "design bound on \\|h\\| used by the optimiser, 0 < h_max ≤ h_sat",
        "h_max = <momentum bound>",
        unit="momentum",
        attr="h_max",
        comment="design bound on |h|, {momentum}",
    ),
    Field(
        "maneuver.torque_max",
        NUMBER,
        "CMG torque limit τ_max (gimbal-rate limit), \\|h_f − h_0\\| / (tf − t0) ≤ τ_max ≤ "
        "1e7 · h_sat / (tf − t0): the design keeps \\|u\\| ≤ τ_max at every node (both "
        "formulations, checked after the solve) and the plant saturates the commanded torque "
        "at it (`zpm simulate`, open loop)",
        "torque_max = <CMG torque limit>",
        OPTIONAL,
        "torque",
        attr="torque_max",
        comment="CMG torque limit, {torque}",
        doc_default="no limit",
    ),
    Field(
        "maneuver.peak_weight",
        NUMBER,
        "lowest-peak design w > 0 (formulation Z only): minimise ∫uᵀu dt + w γ with \\|h\\|² ≤ γ "
        "at every node and 0 ≤ γ ≤ h_max²; nominal.json reports `gamma` (γ*), `peak_bound` "
        "(√γ*) and `peak_weight`",
        "peak_weight = <w>",
        OPTIONAL,
        "cost/momentum²",
        attr="peak_weight",
        comment="lowest-peak design weight w",
        doc_default="off",
    ),
    *_boundary("initial"),
    *_boundary("final"),
    Field(
        "solver.nodes",
        INTEGER,
        "LGL order N (N + 1 nodes), 4 ≤ N ≤ 200",
        "nodes = 40",
        DEFAULT_NODES,
        attr="nodes",
        comment="LGL order N (N + 1 nodes)",
    ),
    Field(
        "solver.segments",
        ORDERS,
        "multi-segment LGL mesh: one order N_s per segment, each 4 ≤ N_s ≤ 200, Σ N_s ≤ 200; "
        "the NLP has Σ N_s + 1 nodes (junctions shared). When given, it replaces `nodes` for "
        "the nominal solve",
        "segments = [20, 20]",
        OPTIONAL,
        attr="segments",
        comment="LGL order per segment",
    ),
    Field(
        "solver.breakpoints",
        FRACTIONS,
        "with `segments` only: the K − 1 interior segment boundaries as fractions of "
        "`tf − t0`, strictly increasing inside (0, 1)",
        "breakpoints = [0.5]",
        OPTIONAL,
        attr="breakpoints",
        comment="fractions of tf - t0",
        doc_default="equal segments",
    ),
    Field(
        "controller.kp",
        NUMBER,
        "PD proportional gain K_p, > 0",
        f"kp = {DEFAULT_KP:g}",
        DEFAULT_KP,
        "1/time²",
        attr="kp",
        comment="1/{time}^2",
    ),
    Field(
        "controller.kd",
        NUMBER,
        "PD derivative gain K_d, > 0",
        f"kd = {DEFAULT_KD:g}",
        DEFAULT_KD,
        "1/time",
        attr="kd",
        comment="1/{time}",
    ),
    Field(
        "controller.command_interval",
        NUMBER,
        "zero-order-hold interval of the commands, 0 < Δ ≤ tf − t0",
        "command_interval = 10.0",
        DEFAULT_COMMAND_INTERVAL,
        "time",
        attr="command_interval",
        comment="{time}",
    ),
    Field(
        "realtime.perturbation_deg",
        VECTOR3,
        "(roll, pitch, yaw) added to the initial Euler angles: the real-time test case of "
        "docs/method.md §9.1",
        "perturbation_deg = [roll, pitch, yaw]",
        unit="deg",
        attr="realtime_perturbation",
        comment="(roll, pitch, yaw) deg",
        doc_default="R (if the section is present)",
        load=_rad,
        dump=_deg_for,
    ),
    *_campaign(),
)


def fields_of(section: str) -> tuple[Field, ...]:
    """The fields of one section (``""``: the top level), in file order."""
    return tuple(f for f in FIELDS if f.section == section)


def children_of(section: str) -> tuple[Section, ...]:
    """The sections directly inside ``section``."""
    return tuple(s for s in SECTIONS if s.path and s.parent == section)


def allowed_keys(section: str) -> tuple[str, ...]:
    """Every key a section may hold: its fields, then its sub-sections."""
    return tuple(f.key for f in fields_of(section)) + tuple(s.key for s in children_of(section))


_SCENARIO_SECTIONS = ("", "vehicle", "orbit", "maneuver", "solver", "controller", "realtime")
_PATHS = {f.name: f.path for f in FIELDS if f.section in _SCENARIO_SECTIONS}
_PATHS.update(
    {
        "units": "units",
        "campaign": "campaign",
        "initial": "maneuver.initial",
        "final": "maneuver.final",
    }
)


def toml_path(attr: str) -> str:
    """The dotted TOML path of a :class:`~zpm.scenario.Scenario` attribute."""
    return _PATHS[attr]
