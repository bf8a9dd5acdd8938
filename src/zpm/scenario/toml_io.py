"""Scenario TOML text: :func:`loads` reads it, :func:`to_toml` writes it, both from the schema.

The sections, keys, defaults, value checks, order and comments are those of
:mod:`zpm.scenario.schema`; what is here turns them into a :class:`Scenario`
(and back).  The reader checks the structure first (missing sections, unknown
keys at any level), then every value in file order, then what relates values
(the attitude of a boundary, the campaign ranges, and the checks of
``Scenario.__post_init__``); only the first problem found is reported.
"""

from __future__ import annotations

import tomllib
from collections.abc import Mapping
from typing import Any

import numpy as np

from zpm import attitude
from zpm.scenario.checks import _fail, _short, _unit_quaternion
from zpm.scenario.model import (
    BoundaryState,
    CampaignRanges,
    Scenario,
    Units,
    check_campaign_ranges,
)
from zpm.scenario.schema import (
    OPTIONAL,
    REQUIRED,
    SECTIONS,
    Field,
    Section,
    allowed_keys,
    fields_of,
)

__all__ = ["EULER_QUATERNION_TOL_DEG", "loads", "to_toml"]

EULER_QUATERNION_TOL_DEG = 0.05


# ---------------------------------------------------------------------------
# reader


def _where(section: str) -> str:
    return f"[{section}]" if section else "the top level"


def _tables(data: Mapping[str, Any], source: str) -> dict[str, Mapping[str, Any]]:
    """Every section present, by path, after the structure checks (missing, not a table,
    unknown keys).
    """
    found: dict[str, Mapping[str, Any]] = {"": data}
    for section in SECTIONS:
        if section.path:
            parent = found.get(section.parent)
            if parent is None:
                continue
            value = parent.get(section.key)
            if value is None:
                if section.required:
                    raise _fail(
                        section.path,
                        "missing required section",
                        f"add {section.example} to {_where(section.parent)}",
                        source,
                    )
                continue
            if not isinstance(value, dict):
                raise _fail(
                    section.path,
                    f"must be a table, got {_short(value)}",
                    f"write it as a [{section.path}] section",
                    source,
                )
            found[section.path] = value
        allowed = allowed_keys(section.path)
        for key in found[section.path]:
            if key not in allowed:
                raise _fail(
                    f"{section.path}.{key}" if section.path else key,
                    "unknown key",
                    f"remove it or use one of: {', '.join(allowed)}",
                    source,
                )
    return found


def _value(table: Mapping[str, Any], field: Field, source: str) -> Any:
    if field.key not in table:
        if field.default is REQUIRED:
            raise _fail(
                field.path,
                "missing required key",
                f"add {field.example} to {_where(field.section)}",
                source,
            )
        return None if field.default is OPTIONAL else field.default
    return field.kind.read(table[field.key], field.path, source, field.example)


def _boundary(table: Mapping[str, Any], section: Section, source: str) -> BoundaryState:
    """A boundary state; the attitude rules of the format are checked before the rates."""
    fields = {f.key: f for f in fields_of(section.path)}
    euler_deg = _value(table, fields["euler_deg"], source)
    quat = _value(table, fields["quaternion"], source)
    if euler_deg is None and quat is None:
        raise _fail(
            section.path,
            "no attitude given",
            "add quaternion = [q0, q1, q2, q3] (scalar first) or euler_deg = [roll, pitch, yaw]",
            source,
        )
    if euler_deg is not None:
        from_euler = attitude.from_euler(*np.deg2rad(euler_deg))
        if quat is None:
            quat = _unit_quaternion(from_euler, f"{section.path}.euler_deg", source)
        else:
            angle = float(np.rad2deg(attitude.error_angle(quat, from_euler)))
            if not angle <= EULER_QUATERNION_TOL_DEG:
                raise _fail(
                    f"{section.path}.euler_deg",
                    f"differs from {section.path}.quaternion by {angle:.4g} deg "
                    f"(limit {EULER_QUATERNION_TOL_DEG} deg)",
                    "correct one of them (euler_deg is (roll, pitch, yaw), yaw-pitch-roll "
                    "sequence) or give only the quaternion",
                    source,
                )
    omega = _value(table, fields["omega"], source)
    momentum = _value(table, fields["momentum"], source)
    return BoundaryState(omega=omega, momentum=momentum, quaternion=quat)


def _parse(data: Mapping[str, Any], source: str) -> Scenario:
    tables = _tables(data, source)
    kwargs: dict[str, Any] = {"units": Units()}  # Scenario has no default units
    for section in SECTIONS:
        table = tables.get(section.path)
        if table is None:
            continue
        if section.path.startswith("maneuver."):
            kwargs[section.key] = _boundary(table, section, source)
            continue
        given = {f.key: _value(table, f, source) for f in fields_of(section.path)}
        if section.path == "units":
            kwargs["units"] = Units(**given)
        elif section.path == "campaign":
            kwargs["campaign"] = CampaignRanges(**check_campaign_ranges(given, source))
        else:
            for f in fields_of(section.path):
                value = given[f.key]
                kwargs[f.name] = f.load(value) if f.load is not None else value
    return Scenario(**kwargs, source=source)


def loads(text: str, source: str = "<string>") -> Scenario:
    """Parse and validate scenario TOML ``text``; ``source`` labels error messages."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise _fail(
            None, f"not valid TOML ({exc})", "correct the TOML syntax (see the TOML spec)", source
        ) from exc
    return _parse(data, source)


# ---------------------------------------------------------------------------
# writer


def _holder(s: Scenario, section: str) -> Any:
    """The object whose attributes the fields of ``section`` write."""
    if section == "units":
        return s.units
    if section == "campaign":
        return s.campaign
    if section.startswith("maneuver."):
        return getattr(s, section.rpartition(".")[2])
    return s


def _lines(field: Field, value: Any, labels: dict[str, str]) -> list[str]:
    text = f"{field.key} = {field.kind.write(value)}"
    comment = field.comment.format(**labels)
    if not comment:
        return [text]
    if field.comment_above:
        return [f"# {comment}", text]
    return [f"{text}  # {comment}"]


def to_toml(s: Scenario) -> str:
    """Scenario as TOML text that :func:`loads` reads back to ``s``.

    The round trip is exact (``loads(to_toml(s)) == s``; ``source`` is not
    compared) except that ``realtime_perturbation``, written in degrees, can
    come back 1 ulp off.  ``euler_deg`` is written for readability (from the
    quaternion, which stays authoritative).  Every key is written, defaults
    included; an optional key without a value (and ``[realtime]`` without a
    perturbation) is left out.
    """
    labels = {
        "inertia": s.units.inertia,
        "momentum": s.units.momentum,
        "torque": s.units.torque,
        "time": s.units.time,
    }
    lines = ["# zpm scenario (format: docs/scenario-format.md)"]
    for section in SECTIONS:
        if section.path == "realtime" and s.realtime_perturbation is None:
            continue
        if section.path:
            comment = f"  # {section.comment}" if section.comment else ""
            lines += ["", f"[{section.path}]{comment}"]
        holder = _holder(s, section.path)
        for field in fields_of(section.path):
            value = getattr(holder, field.name)
            if value is None:
                continue
            lines += _lines(field, field.dump(value) if field.dump is not None else value, labels)
    return "\n".join(lines) + "\n"
