"""The command table: the time-tagged attitude and rate commands a nominal is flown with.

A nominal is flown as a table of commands ``(t_k, q_c, ω_c)`` held from ``t_k`` to
the next time tag (zero-order hold) through the PD law of docs/method.md §3.  This
module writes that table as a product (``commands.csv`` and ``commands.json`` next to
``nominal.json``), and flies a table in the plant; :mod:`zpm.command_reading` reads one
back (zpm's, or one written by hand or by another tool) with every row checked.  The format, its
units and conventions and the errors are documented in docs/commands.md.

Columns (CSV header names with their units in brackets; JSON: one object per row and
a ``units`` object):

* ``time`` — when the command takes effect (the scenario's time unit, s);
* ``q0..q3`` — commanded attitude, body relative to LVLH, scalar first (method.md §1);
* ``roll, pitch, yaw`` — the same attitude as yaw-pitch-roll Euler angles (deg);
* ``wx, wy, wz`` — commanded body rate ``ω_c`` (inertial, body axes), which for a
  torque-level nominal includes the feed-forward bias ``−(K_d J)⁻¹ u*`` of method.md §3
  and for a command-level design is the designed rate (§13) (mdeg/s);
* ``hx, hy, hz`` — CMG momentum the nominal expects at the time tag (scenario unit).

A table read back needs ``time``, the rate and the attitude (quaternion, Euler angles
or both; both must agree); the momentum is for review and is only checked to be
finite.  Every value is checked and a bad one raises :class:`CommandTableError`
naming the file, the row and the fix.
"""

from __future__ import annotations

import csv
import io
import math
import os
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from zpm import attitude
from zpm.control import Commands, Nominal, nominal_commands
from zpm.errors import ZpmError
from zpm.files import atomic_write_json, atomic_write_text
from zpm.state import MOMENTUM
from zpm.types import FloatArray

if TYPE_CHECKING:
    from zpm.plant.single import SimulationResult
    from zpm.scenario import Scenario

__all__ = [
    "COMMANDS_CSV",
    "COMMANDS_JSON",
    "EULER_TOL_DEG",
    "FORMAT_VERSION",
    "QUATERNION_TOL",
    "CommandTable",
    "CommandTableError",
    "command_table_paths",
    "fly_table",
    "nominal_table",
    "write_tables",
]

COMMANDS_CSV = "commands.csv"
COMMANDS_JSON = "commands.json"
#: Version of the table format (``format_version`` of ``commands.json``).
FORMAT_VERSION = 1
#: How far from 1 a row's quaternion norm may be (it is normalised when flown).
QUATERNION_TOL = 1e-6
#: How far (principal angle, deg) a row's Euler angles may be from its quaternion.
EULER_TOL_DEG = 1e-6
#: How far (in the time unit) the first time tag may be from the scenario's ``t0``.
START_TOL = 1e-6

#: The groups of a row: name -> its column names, in file order.
COLUMN_GROUPS: dict[str, tuple[str, ...]] = {
    "time": ("time",),
    "quaternion": ("q0", "q1", "q2", "q3"),
    "euler": ("roll", "pitch", "yaw"),
    "rate": ("wx", "wy", "wz"),
    "momentum": ("hx", "hy", "hz"),
}
#: The group of each column.
COLUMN_GROUP = {col: group for group, cols in COLUMN_GROUPS.items() for col in cols}
#: Rate and angle units a table may use, as factors to rad(/time).
ANGLE_UNITS = {"rad": 1.0, "deg": math.pi / 180.0, "mdeg": math.pi / 180.0e3}


class CommandTableError(ZpmError, ValueError):
    """A command table that cannot be flown, in one line: ``FILE: row R: problem; fix``.

    ``row`` is the 1-based data row (``None`` for a problem of the whole file).
    """

    def __init__(self, source: str, message: str, row: int | None = None) -> None:
        where = f"{source}: row {row}: " if row is not None else f"{source}: "
        super().__init__(where + message)
        self.row = row


@dataclass(frozen=True, eq=False)
class CommandTable:
    """A checked command table (SI-like: rad, rad/time), ready to fly.

    ``momentum`` is the expected CMG momentum at each time tag, when the table has it.
    """

    times: FloatArray  # (M,)
    quaternions: FloatArray  # (M, 4), unit norm
    rates: FloatArray  # (M, 3) rad per time unit
    momentum: FloatArray | None  # (M, 3)
    source: str = ""
    designed: bool = False  # the commands of a command-level design (method.md §13)

    def __len__(self) -> int:
        return int(self.times.size)

    def commands(self) -> Commands:
        """The table as the plant's :class:`zpm.control.Commands` (times, quaternions, rates)."""
        return Commands(times=self.times, quaternions=self.quaternions, rates=self.rates)

    def euler_deg(self) -> FloatArray:
        """(M, 3) ``(roll, pitch, yaw)`` of the commanded attitudes, deg."""
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # SciPy's gimbal-lock warning
            return np.degrees(attitude.to_euler(self.quaternions))

    def uniform_interval(self) -> float | None:
        """The spacing of the time tags when it is uniform (to 1e-9 relative), else None."""
        if self.times.size < 2:
            return None
        gaps = np.diff(self.times)
        return float(gaps.mean()) if np.ptp(gaps) <= 1e-9 * gaps.mean() else None

    def hold_interval(self, tf: float) -> float:
        """The command interval to report for a flight ending at ``tf``: the uniform
        spacing, else the longest hold (the last command holds until ``tf``).
        """
        uniform = self.uniform_interval()
        if uniform is not None:
            return uniform
        return float(np.diff(np.append(self.times, tf)).max())


# ---------------------------------------------------------------------------
# a nominal's table


def nominal_table(
    solution: Nominal, scenario: Scenario, interval: float | None = None
) -> CommandTable:
    """The commands :func:`zpm.nominal.flight.fly` flies ``solution`` with (the
    feed-forward rule of docs/method.md §3, every ``interval``, default the scenario's),
    and the nominal's momentum at each time tag.
    """
    dt = scenario.command_interval if interval is None else interval
    cmd = nominal_commands(solution, scenario.inertia, scenario.kd, dt)
    momentum = solution.state_at(cmd.times)[:, MOMENTUM]
    designed = callable(getattr(solution, "commands_every", None))
    return CommandTable(
        cmd.times, cmd.quaternions, cmd.rates, np.asarray(momentum, dtype=float), designed=designed
    )


def command_table_paths(out_dir: str | os.PathLike[str]) -> list[Path]:
    """The two files :func:`write_tables` writes into ``out_dir``."""
    return [Path(out_dir) / COMMANDS_CSV, Path(out_dir) / COMMANDS_JSON]


def _units(scenario: Scenario) -> dict[str, str]:
    t = scenario.units.time
    return {
        "time": t,
        "quaternion": "1",
        "euler": "deg",
        "rate": f"mdeg/{t}",
        "momentum": scenario.units.momentum,
    }


def _file_values(table: CommandTable) -> dict[str, FloatArray]:
    """The table's columns in the file's units, by group."""
    values = {
        "time": table.times[:, None],
        "quaternion": table.quaternions,
        "euler": table.euler_deg(),
        "rate": table.rates / ANGLE_UNITS["mdeg"],
    }
    if table.momentum is not None:
        values["momentum"] = table.momentum
    return values


def _conventions(scenario: Scenario, table: CommandTable) -> dict[str, str]:
    t = scenario.units.time
    rate = (
        "commanded body rate w_c (inertial, body axes), the command-level design's own "
        "(docs/method.md §13)"
        if table.designed
        else "commanded body rate w_c (inertial, body axes), including the "
        "feed-forward bias -(Kd J)^-1 u* of docs/method.md §3"
    )
    return {
        "quaternion": "attitude of the body frame relative to LVLH, scalar first "
        "[q0, q1, q2, q3] (docs/method.md §1)",
        "euler": "the same attitude as yaw-pitch-roll angles (yaw about z, pitch about "
        "the new y, roll about the new x), listed roll, pitch, yaw",
        "rate": rate,
        "momentum": "CMG momentum (body axes) the nominal expects at the time tag",
        "hold": f"each command holds from its time until the next one (zero-order hold), "
        f"the last until tf = {scenario.tf:g} {t}",
    }


def write_tables(
    out_dir: str | os.PathLike[str], scenario: Scenario, table: CommandTable
) -> list[Path]:
    """Write ``commands.csv`` and ``commands.json`` of ``table`` into ``out_dir``
    (atomically, overwriting); returns their paths.
    """
    csv_path, json_path = command_table_paths(out_dir)
    units = _units(scenario)
    values = _file_values(table)
    interval = table.uniform_interval()
    header = {
        "format_version": FORMAT_VERSION,
        "kind": "zpm command table",
        "scenario": scenario.name,
        "t0": float(scenario.t0),
        "tf": float(scenario.tf),
        "command_interval": interval,
        "rows": len(table),
    }
    lines = [f"# {key}: {'none' if v is None else v}" for key, v in header.items()]
    lines += [f"# {key}: {text}" for key, text in _conventions(scenario, table).items()]
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(_cell(col, units[group]) for group in values for col in COLUMN_GROUPS[group])
    for k in range(len(table)):
        writer.writerow(repr(float(v)) for group in values for v in values[group][k])
    atomic_write_text(csv_path, "\n".join(lines) + "\n" + buf.getvalue())
    rows = [
        {
            group: float(vals[k, 0]) if group == "time" else [float(v) for v in vals[k]]
            for group, vals in values.items()
        }
        for k in range(len(table))
    ]
    data = {
        **header,
        "units": {group: units[group] for group in values},
        "conventions": _conventions(scenario, table),
        "commands": rows,
    }
    atomic_write_json(json_path, data)
    return [csv_path, json_path]


def _cell(column: str, unit: str) -> str:
    return column if unit == "1" else f"{column} [{unit}]"


# ---------------------------------------------------------------------------
# flying


def fly_table(scenario: Scenario, table: CommandTable, x0: object = None) -> SimulationResult:
    """Fly ``table`` open loop in the plant, as :func:`zpm.nominal.flight.fly` flies a
    nominal: from the scenario's initial state (or ``x0``), with its gains, in a plant
    that is the optimiser's model, errors against the scenario's final state.
    """
    from zpm import validation
    from zpm.dynamics import PlantModel
    from zpm.plant.loop import Target
    from zpm.plant.single import simulate

    s = validation.check_scenario(scenario)
    start = s.initial.vector() if x0 is None else validation.check_state(x0, s)
    end = s.final
    return simulate(
        table.commands(),
        start,
        s.t0,
        s.tf,
        PlantModel(np.asarray(s.inertia), s.orbit_rate, s.h_sat, torque_max=s.torque_max),
        s.inertia,
        s.kp,
        s.kd,
        Target(*(np.asarray(v) for v in (end.omega, end.momentum, end.quaternion))),
        command_interval=table.hold_interval(s.tf),
    )
