"""Reading and checking a command table written by zpm, by hand or by another tool.

:func:`read_table` reads ``commands.csv`` or ``commands.json`` (by extension; format:
docs/commands.md, written by :mod:`zpm.command_table`) and checks every row before
anything flies: a bad table raises :class:`~zpm.command_table.CommandTableError`
naming the row and the fix.
"""

from __future__ import annotations

import csv
import json
import math
import os
import re
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from zpm import attitude
from zpm.command_table import (
    ANGLE_UNITS,
    COLUMN_GROUP,
    COLUMN_GROUPS,
    EULER_TOL_DEG,
    FORMAT_VERSION,
    QUATERNION_TOL,
    START_TOL,
    CommandTable,
    CommandTableError,
)
from zpm.types import FloatArray

if TYPE_CHECKING:
    from zpm.scenario import Scenario

__all__ = ["read_table"]

_EULER_UNITS = ("deg", "rad")
_HEADER_CELL = re.compile(r"^\s*(?P<name>[A-Za-z_][A-Za-z0-9_]*)\s*(?:\[(?P<unit>[^\]]*)\])?\s*$")


@dataclass(frozen=True)
class _Raw:
    """A table as read from its file, before the checks: rows of groups of raw values."""

    source: str
    units: Mapping[str, str]
    rows: list[dict[str, list[object]]]
    lines: list[int] | None = None  # CSV: the file line of each row
    scenario: object = None


def read_table(path: str | os.PathLike[str], scenario: Scenario) -> CommandTable:
    """Read and check a command table (``.csv`` or ``.json``, by extension) for
    ``scenario``; :class:`CommandTableError` naming the row and the fix if it is bad.
    """
    from zpm.validation import MAX_COMMANDS

    file = Path(path)
    source = str(file)
    suffix = file.suffix.lower()
    if suffix not in (".csv", ".json"):
        raise CommandTableError(source, "unknown table format; give a .csv or .json file")
    try:
        text = file.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        what = getattr(err, "strerror", None) or str(err)
        raise CommandTableError(source, f"cannot read the command table: {what}") from None
    raw = _read_csv(source, text) if suffix == ".csv" else _read_json(source, text)
    if not raw.rows:
        raise CommandTableError(source, "the table has no rows; give one command per row")
    if len(raw.rows) > MAX_COMMANDS:
        raise CommandTableError(
            source,
            f"more than {MAX_COMMANDS:,} commands (zpm.validation.MAX_COMMANDS); thin the table",
            row=MAX_COMMANDS + 1,
        )
    if raw.scenario is not None and raw.scenario != scenario.name:
        raise CommandTableError(
            source,
            f"the table is for scenario {raw.scenario!r}, not {scenario.name!r}; fly it with "
            "that scenario or change its 'scenario'",
        )
    return _checked(raw, scenario)


def _read_csv(source: str, text: str) -> _Raw:
    numbered = [(n, line) for n, line in enumerate(text.splitlines(), 1)]
    body = [(n, line) for n, line in numbered if line.strip() and not line.lstrip().startswith("#")]
    if not body:
        raise CommandTableError(source, "no header line; the first line names the columns")
    reader = csv.reader(line for _, line in body)
    header = next(reader)
    columns, units = _parse_header(source, header)
    rows: list[dict[str, list[object]]] = []
    lines: list[int] = []
    for (n, _), cells in zip(body[1:], reader, strict=True):
        row = len(rows) + 1
        if len(cells) != len(columns):
            raise CommandTableError(
                source,
                f"(line {n}) has {len(cells)} values for {len(columns)} columns; give one "
                "value per column",
                row,
            )
        grouped: dict[str, list[object]] = {}
        for col, cell in zip(columns, cells, strict=True):  # any column order in the file
            group = COLUMN_GROUP[col]
            slots = grouped.setdefault(group, [None] * len(COLUMN_GROUPS[group]))
            slots[COLUMN_GROUPS[group].index(col)] = cell
        rows.append(grouped)
        lines.append(n)
    return _Raw(source, units, rows, lines)


def _parse_header(source: str, header: list[str]) -> tuple[list[str], dict[str, str]]:
    """Column names in the order of the file (each known, none twice, every group
    complete) and the unit of each group (``"1"`` when none is given).
    """
    columns: list[str] = []
    units: dict[str, str] = {}
    for cell in header:
        found = _HEADER_CELL.match(cell)
        name = found.group("name").lower() if found else ""
        if name == "t":
            name = "time"
        if name not in COLUMN_GROUP:
            raise CommandTableError(
                source,
                f"unknown column {cell.strip()!r}; the columns are "
                f"{', '.join(COLUMN_GROUP)} with units in brackets (docs/commands.md)",
            )
        if name in columns:
            raise CommandTableError(source, f"column {name!r} appears twice; keep one")
        group = COLUMN_GROUP[name]
        unit = (found.group("unit") or "").strip() if found else ""
        if units.setdefault(group, unit or "1") != (unit or "1"):
            raise CommandTableError(
                source,
                f"column {name!r} has unit {unit!r}, another {group} column "
                f"{units[group]!r}; give every {group} column the same unit",
            )
        columns.append(name)
    for group, cols in COLUMN_GROUPS.items():
        have = [c for c in cols if c in columns]
        if have and len(have) != len(cols):
            missing = ", ".join(c for c in cols if c not in columns)
            raise CommandTableError(
                source, f"missing column {missing} (the {group} needs {', '.join(cols)})"
            )
    return columns, units


def _read_json(source: str, text: str) -> _Raw:
    try:
        data = json.loads(text)
    except ValueError as err:
        raise CommandTableError(source, f"not valid JSON ({err}); fix the file") from None
    if not isinstance(data, dict):
        raise CommandTableError(source, "expected a JSON object with 'units' and 'commands'")
    version = data.get("format_version")
    if version != FORMAT_VERSION:
        raise CommandTableError(
            source,
            f"format_version is {version!r}; this zpm reads format_version {FORMAT_VERSION}",
        )
    units, rows = data.get("units"), data.get("commands")
    if not isinstance(units, dict) or not all(isinstance(v, str) for v in units.values()):
        raise CommandTableError(
            source, 'missing \'units\' object (e.g. {"time": "s", "rate": "mdeg/s"})'
        )
    if not isinstance(rows, list):
        raise CommandTableError(source, "missing 'commands' list (one object per command)")
    grouped = [_json_row(source, k, row) for k, row in enumerate(rows, 1)]
    return _Raw(source, dict(units), grouped, scenario=data.get("scenario"))


def _json_row(source: str, row: int, value: object) -> dict[str, list[object]]:
    if not isinstance(value, dict):
        raise CommandTableError(source, 'expected an object {"time": ..., ...}', row)
    out: dict[str, list[object]] = {}
    for key, item in value.items():
        if key not in COLUMN_GROUPS:
            raise CommandTableError(
                source, f"unknown key {key!r}; the keys are {', '.join(COLUMN_GROUPS)}", row
            )
        size = len(COLUMN_GROUPS[key])
        items = [item] if size == 1 and not isinstance(item, list) else item
        if not isinstance(items, list) or len(items) != size:
            raise CommandTableError(
                source, f"{key} must be {size} numbers, got {_short(item)}", row
            )
        out[key] = items
    return out


def _short(value: object) -> str:
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


def _checked(raw: _Raw, scenario: Scenario) -> CommandTable:
    groups: set[str] = set().union(*(row.keys() for row in raw.rows))
    _check_groups(raw, groups)
    factors = _unit_factors(raw, groups, scenario)
    values = {group: _numbers(raw, group, factors.get(group, 1.0)) for group in sorted(groups)}
    times = values["time"][:, 0]
    quaternions = _attitudes(raw, values)
    rates = values["rate"]
    _check_rates(raw, rates, scenario)
    _check_times(raw, times, scenario)
    return CommandTable(times, quaternions, rates, values.get("momentum"), raw.source)


def _check_groups(raw: _Raw, groups: set[str]) -> None:
    missing = [g for g in ("time", "rate") if g not in groups]
    if not {"quaternion", "euler"} & groups:
        missing.append("quaternion (or euler)")
    if missing:
        raise CommandTableError(
            raw.source,
            f"missing column {' and '.join(missing)}; a table needs time, the attitude "
            "(q0..q3 or roll, pitch, yaw) and the rate wx, wy, wz (docs/commands.md)",
        )
    if raw.lines is None:  # JSON: every row has the same keys
        for k, row in enumerate(raw.rows, 1):
            absent = sorted(groups - set(row))
            if absent:
                raise CommandTableError(
                    raw.source, f"missing {', '.join(absent)}; give them as the other rows do", k
                )


def _unit_factors(raw: _Raw, groups: Iterable[str], scenario: Scenario) -> dict[str, float]:
    """Factors from the file's units to rad and rad per time; refuses unknown units."""
    t = scenario.units.time
    units = {g: raw.units.get(g, "1") for g in groups}
    if units["time"] != t:
        raise CommandTableError(
            raw.source, f"time has unit {units['time']!r}; give times in {t} ('time [{t}]')"
        )
    rate_units = {f"{a}/{t}": f for a, f in ANGLE_UNITS.items()}
    if units["rate"] not in rate_units:
        raise CommandTableError(
            raw.source,
            f"rate has unit {units['rate']!r}; give one of {', '.join(rate_units)} "
            f"(e.g. 'wx [mdeg/{t}]')",
        )
    factors = {"rate": rate_units[units["rate"]]}
    if "euler" in units:
        if units["euler"] not in _EULER_UNITS:
            raise CommandTableError(
                raw.source, f"Euler angles have unit {units['euler']!r}; give deg or rad"
            )
        factors["euler"] = ANGLE_UNITS[units["euler"]]
    if "quaternion" in units and units["quaternion"] not in ("1", ""):
        raise CommandTableError(
            raw.source, f"quaternion has unit {units['quaternion']!r}; a quaternion has none"
        )
    if "momentum" in units and units["momentum"] != scenario.units.momentum:
        raise CommandTableError(
            raw.source,
            f"momentum has unit {units['momentum']!r}; give it in the scenario's "
            f"{scenario.units.momentum!r} or drop the momentum columns",
        )
    return factors


def _numbers(raw: _Raw, group: str, factor: float) -> FloatArray:
    """(M, n) finite floats of ``group``, times ``factor``."""
    out = np.empty((len(raw.rows), len(COLUMN_GROUPS[group])))
    for k, row in enumerate(raw.rows):
        for j, value in enumerate(row[group]):
            number = _float(value)
            name = COLUMN_GROUPS[group][j] if group != "time" else "time"
            if number is None:
                raise CommandTableError(
                    raw.source, f"{name} is {_short(value)}, not a number; give a number", k + 1
                )
            if not math.isfinite(number):
                raise CommandTableError(
                    raw.source, f"{name} is {number}; give a finite number", k + 1
                )
            out[k, j] = number
    return out if factor == 1.0 else out * factor


def _float(value: object) -> float | None:
    if isinstance(value, bool):
        return None
    if isinstance(value, int | float):
        return float(value)
    if isinstance(value, str):
        try:
            return float(value)
        except ValueError:
            return None
    return None


def _refuse_first(raw: _Raw, bad: NDArray[np.bool_], message: Callable[[int], str]) -> None:
    """:class:`CommandTableError` naming the first row ``k`` where ``bad`` holds, with
    ``message(k)`` (``k`` 0-based; the error names row ``k + 1``).
    """
    rows = np.flatnonzero(bad)
    if rows.size:
        k = int(rows[0])
        raise CommandTableError(raw.source, message(k), k + 1)


def _attitudes(raw: _Raw, values: Mapping[str, FloatArray]) -> FloatArray:
    """Unit quaternions of the rows: the quaternion columns (within
    :data:`QUATERNION_TOL` of unit norm), else the Euler angles; both must agree.
    """
    q = values.get("quaternion")
    euler = values.get("euler")
    from_euler = None
    if euler is not None:
        from_euler = attitude.from_euler(euler[:, 0], euler[:, 1], euler[:, 2])
    if q is None:
        assert from_euler is not None
        return from_euler
    norms = np.linalg.norm(q, axis=1)
    _refuse_first(
        raw,
        ~(np.abs(norms - 1.0) <= QUATERNION_TOL),
        lambda k: (
            f"quaternion norm {norms[k]:.9g} is more than {QUATERNION_TOL:g} from 1; "
            "give a unit quaternion q0..q3 (scalar first)"
        ),
    )
    # a quaternion within round-off of unit norm is flown as written (bit for bit)
    unit = np.where(np.abs(norms[:, None] - 1.0) <= 1e-12, q, q / norms[:, None])
    if from_euler is not None:
        gap = np.degrees(attitude.error_angle(unit, from_euler))
        _refuse_first(
            raw,
            gap > EULER_TOL_DEG,
            lambda k: (
                f"the Euler angles are {gap[k]:.3g} deg from the quaternion (more "
                f"than {EULER_TOL_DEG:g}); edit both, or drop the roll, pitch, yaw columns"
            ),
        )
    return unit


def _check_rates(raw: _Raw, rates: FloatArray, scenario: Scenario) -> None:
    from zpm.validation import PERTURBATION_SCALE, rate_limit

    mdeg = 1.0 / ANGLE_UNITS["mdeg"]
    limit = rate_limit(scenario.h_sat, scenario.inertia) * mdeg
    norms = np.linalg.norm(rates, axis=1) * mdeg
    _refuse_first(
        raw,
        norms > limit,
        lambda k: (
            f"commanded rate norm {norms[k]:.3g} mdeg/s exceeds {limit:.3g} mdeg/s "
            f"({PERTURBATION_SCALE:g} times the rate the CMGs can absorb, h_sat / J_min); "
            "check the rate's unit"
        ),
    )


def _check_times(raw: _Raw, times: FloatArray, scenario: Scenario) -> None:
    t = scenario.units.time
    _refuse_first(
        raw,
        np.array([not abs(times[0] - scenario.t0) <= START_TOL]),
        lambda k: (
            f"the first command is at {times[0]:g} {t}, not at the scenario's t0 = "
            f"{scenario.t0:g} {t}; start the table at t0"
        ),
    )
    _refuse_first(
        raw,
        np.concatenate([[False], ~(np.diff(times) > 0.0)]),
        lambda k: (
            f"time {times[k]:g} {t} is not after the previous row's "
            f"{times[k - 1]:g} {t}; times must be strictly increasing"
        ),
    )
    _refuse_first(
        raw,
        times >= scenario.tf,
        lambda k: (
            f"time {times[k]:g} {t} is not before the scenario's tf = "
            f"{scenario.tf:g} {t}; drop the rows at or after tf"
        ),
    )
