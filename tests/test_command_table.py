"""The command table as a product (issue 21 item 2, docs/commands.md).

A nominal writes ``commands.csv`` and ``commands.json``; ``zpm simulate --commands``
flies such a table (the nominal's, or one written by hand) and a bad table exits 2
with one line naming the row.  The round trip — the written table flown — reproduces
the nominal's own open-loop flight to 1e-9.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest
from helpers import ISS12, assert_one_line_error, assert_png, zpm_here

from zpm import attitude, command_table, report, validation
from zpm.command_reading import read_table
from zpm.command_table import CommandTableError, fly_table, nominal_table
from zpm.control import nominal_commands
from zpm.nominal import Solution
from zpm.nominal.flight import fly
from zpm.report.command_figures import COMMAND_FIGURE, plot_commands
from zpm.scenario import Scenario

FLIGHT_NUMBERS = ("peak_momentum", "attitude_error_deg", "rate_error_mdeg_s", "momentum_error")


@pytest.fixture(scope="module")
def written12(
    tmp_path_factory: pytest.TempPathFactory, iss12: Scenario, nominal12_z: Solution
) -> Path:
    """A nominal of 12A.1 written as ``zpm solve`` writes it (with its command table)."""
    out = tmp_path_factory.mktemp("nominal12")
    report.write_nominal(out, iss12, nominal12_z)
    return out


def _csv_rows(path: Path) -> tuple[list[str], list[str], list[list[str]]]:
    """(comment lines, header, data rows) of a command CSV."""
    lines = path.read_text().splitlines()
    comments = [line for line in lines if line.startswith("#")]
    rows = list(csv.reader(line for line in lines if not line.startswith("#")))
    return comments, rows[0], rows[1:]


def _write_csv(path: Path, header: list[str], rows: list[list[str]]) -> Path:
    with path.open("w", newline="") as f:
        writer = csv.writer(f, lineterminator="\n")
        writer.writerow(header)
        writer.writerows(rows)
    return path


# -- what a nominal writes -------------------------------------------------------------------


def test_nominal_writes_both_tables_with_units(written12: Path, iss12: Scenario) -> None:
    comments, header, rows = _csv_rows(written12 / "commands.csv")
    assert header == [
        "time [s]",
        "q0",
        "q1",
        "q2",
        "q3",
        "roll [deg]",
        "pitch [deg]",
        "yaw [deg]",
        "wx [mdeg/s]",
        "wy [mdeg/s]",
        "wz [mdeg/s]",
        "hx [ft*lbf*s]",
        "hy [ft*lbf*s]",
        "hz [ft*lbf*s]",
    ]
    assert "# format_version: 1" in comments
    expected_rows = math.ceil(iss12.duration / iss12.command_interval)
    assert len(rows) == expected_rows == 600
    data = json.loads((written12 / "commands.json").read_text())
    assert data["format_version"] == command_table.FORMAT_VERSION
    assert data["units"] == {
        "time": "s",
        "quaternion": "1",
        "euler": "deg",
        "rate": "mdeg/s",
        "momentum": "ft*lbf*s",
    }
    assert data["command_interval"] == iss12.command_interval
    assert len(data["commands"]) == expected_rows
    first = data["commands"][0]
    assert set(first) == {"time", "quaternion", "euler", "rate", "momentum"}
    # the CSV and the JSON hold the same numbers
    assert [float(v) for v in rows[7]] == [
        data["commands"][7]["time"],
        *(
            v
            for key in ("quaternion", "euler", "rate", "momentum")
            for v in data["commands"][7][key]
        ),
    ]


def test_table_holds_the_commands_the_nominal_is_flown_with(
    written12: Path, iss12: Scenario, nominal12_z: Solution
) -> None:
    flown = nominal_commands(nominal12_z, iss12.inertia, iss12.kd, iss12.command_interval)
    for name in ("commands.csv", "commands.json"):
        table = read_table(written12 / name, iss12)
        assert np.array_equal(table.times, flown.times)
        assert np.array_equal(table.quaternions, flown.quaternions)
        # mdeg/s on disk: back to rad/s within one rounding of the unit factor
        np.testing.assert_allclose(table.rates, flown.rates, rtol=4e-16, atol=0.0)
        assert table.momentum is not None
        h = nominal12_z.state_at(flown.times)[:, 3:6]
        np.testing.assert_array_equal(table.momentum, h)
    euler = read_table(written12 / "commands.csv", iss12).euler_deg()
    q = attitude.from_euler(*np.radians(euler).T)
    assert np.degrees(attitude.error_angle(q, flown.quaternions)).max() < 1e-9


# -- the round trip ----------------------------------------------------------------------------


def _flight_numbers(path: Path) -> dict[str, float]:
    data = json.loads(path.read_text())
    return {key: float(data[key]) for key in FLIGHT_NUMBERS}


def test_round_trip_reproduces_the_nominal_flight(written12: Path, tmp_path: Path) -> None:
    """``zpm simulate --commands commands.csv`` on the table the nominal wrote flies the
    nominal's own open-loop flight: same peak and final errors to 1e-9."""
    own = zpm_here("simulate", ISS12, "--nominal", written12, "--out", "own", cwd=tmp_path)
    assert own.returncode == 0, own.stderr
    reference = _flight_numbers(tmp_path / "own" / "simulation.json")
    for name in ("commands.csv", "commands.json"):
        out = f"table-{name}"
        proc = zpm_here(
            "simulate",
            ISS12,
            "--nominal",
            written12,
            "--commands",
            written12 / name,
            "--out",
            out,
            cwd=tmp_path,
        )
        assert proc.returncode == 0, proc.stderr
        flown = _flight_numbers(tmp_path / out / "simulation.json")
        for key in FLIGHT_NUMBERS:
            assert flown[key] == pytest.approx(reference[key], rel=0.0, abs=1e-9), key
        data = json.loads((tmp_path / out / "simulation.json").read_text())
        assert data["commands"] == {
            "source": str(written12 / name),
            "rows": 600,
            "interval_s": 10.0,
        }
        assert data["command_interval_s"] == 10.0
        assert_png(tmp_path / out / COMMAND_FIGURE)
    assert_png(tmp_path / "own" / COMMAND_FIGURE)


def test_table_at_90_s_from_a_perturbed_start_flies_as_the_nominal(
    tmp_path: Path, iss12: Scenario, nominal12_z: Solution
) -> None:
    """At the flight's 90-s spacing and off the initial state the table flies exactly what
    :func:`zpm.nominal.flight.fly` flies, and the table read back from its file the same
    to the adaptive flight's accuracy.

    Not every rate in rad/s is a product of an mdeg/s number and the unit's factor, so a
    read-back rate may differ from the written one by one ulp; the adaptive integrator
    carries that to about 3e-11 of the 2,162 ft·lbf·s momentum error here (measured),
    inside ``rel=1e-9``.
    """
    x0 = iss12.initial.vector()
    x0[0:3] += np.radians([2.0, -1.0, 1.5]) * 1e-3  # mdeg/s
    table = nominal_table(nominal12_z, iss12, 90.0)
    command_table.write_tables(tmp_path, iss12, table)
    back = read_table(tmp_path / "commands.csv", iss12)
    assert len(back) == 67 and back.uniform_interval() == pytest.approx(90.0, rel=1e-12)
    mine = fly_table(iss12, back, x0=x0)
    ref = fly(iss12, nominal12_z, x0=x0, command_interval=90.0)
    same = fly_table(iss12, table, x0=x0)
    assert mine.command_interval == pytest.approx(90.0, rel=1e-12)
    for key in ("peak_momentum", "attitude_error_deg", "rate_error_mdeg_s", "momentum_error"):
        assert getattr(same, key) == getattr(ref, key), key
        assert getattr(mine, key) == pytest.approx(getattr(ref, key), rel=1e-9, abs=1e-9), key


# -- tables written by hand ------------------------------------------------------------------


def test_hand_written_tables_in_other_units_fly_the_same(
    written12: Path, tmp_path: Path, iss12: Scenario
) -> None:
    """Euler angles only (deg), rates in deg/s, no momentum, columns in another order,
    ``t`` for time: the same commands, flown to the precision the file gives them."""
    reference = read_table(written12 / "commands.csv", iss12)
    _, header, rows = _csv_rows(written12 / "commands.csv")
    index = {name.split(" ")[0]: k for k, name in enumerate(header)}
    hand = [
        [
            f"{float(row[index['wz']]) / 1e3:.15g}",
            f"{float(row[index['wy']]) / 1e3:.15g}",
            f"{float(row[index['wx']]) / 1e3:.15g}",
            row[index["yaw"]],
            row[index["pitch"]],
            row[index["roll"]],
            row[index["time"]],
        ]
        for row in rows
    ]
    path = _write_csv(
        tmp_path / "hand.csv",
        [
            "wz [deg/s]",
            "wy [deg/s]",
            "wx [deg/s]",
            "yaw [deg]",
            "pitch [deg]",
            "roll [deg]",
            "t [s]",
        ],
        hand,
    )
    table = read_table(path, iss12)
    assert table.momentum is None
    np.testing.assert_allclose(table.rates, reference.rates, rtol=1e-13, atol=1e-20)
    gap = attitude.error_angle(table.quaternions, reference.quaternions)
    assert np.degrees(gap).max() < 1e-9
    ref_flight = fly_table(iss12, reference)
    hand_flight = fly_table(iss12, table)
    assert hand_flight.peak_momentum == pytest.approx(ref_flight.peak_momentum, rel=1e-9)
    assert hand_flight.attitude_error_deg == pytest.approx(ref_flight.attitude_error_deg, rel=1e-6)


def test_short_json_table_written_by_hand(tmp_path: Path, iss12: Scenario) -> None:
    """Three commands: hold the initial attitude at zero rate, non-uniform spacing."""
    q0 = iss12.initial.quaternion.tolist()
    rows = [{"time": t, "quaternion": q0, "rate": [0.0, 0.0, 0.0]} for t in (0.0, 100.0, 1000.0)]
    path = tmp_path / "hold.json"
    path.write_text(
        json.dumps({"format_version": 1, "units": {"time": "s", "rate": "rad/s"}, "commands": rows})
    )
    table = read_table(path, iss12)
    assert len(table) == 3 and table.uniform_interval() is None
    assert table.hold_interval(iss12.tf) == iss12.tf - 1000.0
    fig = plot_commands(table.commands(), fly_table(iss12, table), title="hold")
    assert len(fig.axes) == 6


# -- bad tables --------------------------------------------------------------------------------


def _edited(written12: Path, tmp_path: Path, edit) -> Path:
    _, header, rows = _csv_rows(written12 / "commands.csv")
    header, rows = edit(header, [list(r) for r in rows])
    return _write_csv(tmp_path / "edited.csv", header, rows)


def _set(row: int, column: int, value: str):
    def edit(header: list[str], rows: list[list[str]]):
        rows[row - 1][column] = value
        return header, rows

    return edit


def _drop_column(column: int):
    def edit(header: list[str], rows: list[list[str]]):
        return header[:column] + header[column + 1 :], [r[:column] + r[column + 1 :] for r in rows]

    return edit


BAD_CSV = {
    # name: (edit, row named or None, words of the message)
    "non-unit quaternion": (_set(5, 1, "0.9"), 5, "quaternion norm"),
    "times not increasing": (_set(7, 0, "50.0"), 7, "strictly increasing"),
    "repeated time": (_set(8, 0, "60.0"), 8, "strictly increasing"),
    "nan": (_set(3, 9, "nan"), 3, "finite"),
    "inf": (_set(4, 12, "inf"), 4, "finite"),
    "not a number": (_set(6, 2, "abc"), 6, "not a number"),
    "wrong start time": (_set(1, 0, "5.0"), 1, "t0"),
    "after tf": (_set(600, 0, "6000.0"), 600, "tf"),
    "euler disagrees": (_set(9, 7, "10.0"), 9, "Euler"),
    "rate too large": (_set(2, 8, "1e12"), 2, "commanded rate"),
    "missing column": (_drop_column(3), None, "missing column q2"),
    "missing rate": (
        lambda h, r: (h[:8] + h[11:], [x[:8] + x[11:] for x in r]),
        None,
        "missing column rate",
    ),
    "rate without unit": (
        lambda h, r: (h[:8] + ["wx", "wy", "wz"] + h[11:], r),
        None,
        "rate has unit '1'",
    ),
    "unknown column": (lambda h, r: (h[:-1] + ["hq [ft*lbf*s]"], r), None, "unknown column"),
    "short row": (lambda h, r: (h, r[:10] + [r[10][:-1]] + r[11:]), 11, "values for 14"),
}


@pytest.mark.parametrize("case", list(BAD_CSV))
def test_bad_csv_table_exits_2_naming_the_row(case: str, written12: Path, tmp_path: Path) -> None:
    edit, row, words = BAD_CSV[case]
    path = _edited(written12, tmp_path, edit)
    proc = zpm_here(
        "simulate", ISS12, "--nominal", written12, "--commands", path, "--out", "o", cwd=tmp_path
    )
    line = assert_one_line_error(proc, 2)
    assert str(path) in line and words in line, line
    if row is not None:
        assert f"row {row}:" in line, line
    assert not (tmp_path / "o").exists()  # refused before any work


def test_too_many_rows_exits_2(
    written12: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(validation, "MAX_COMMANDS", 100)
    path = written12 / "commands.csv"
    proc = zpm_here("simulate", ISS12, "--commands", path, "--out", "o", cwd=tmp_path)
    line = assert_one_line_error(proc, 2)
    assert "row 101:" in line and "more than 100 commands" in line, line


BAD_JSON = {
    "nan row": (lambda d: d["commands"][4]["rate"].__setitem__(1, float("nan")), 5, "finite"),
    "missing key": (lambda d: d["commands"][2].pop("rate"), 3, "missing rate"),
    "wrong length": (
        lambda d: d["commands"][1].__setitem__("quaternion", [1.0, 0.0]),
        2,
        "4 numbers",
    ),
    "no units": (lambda d: d.pop("units"), None, "missing 'units'"),
    "format version": (lambda d: d.__setitem__("format_version", 7), None, "format_version"),
    "other scenario": (lambda d: d.__setitem__("scenario", "iss-13a1-recovery"), None, "scenario"),
    "not increasing": (lambda d: d["commands"][9].__setitem__("time", 0.0), 10, "increasing"),
}


@pytest.mark.parametrize("case", list(BAD_JSON))
def test_bad_json_table_exits_2_naming_the_row(case: str, written12: Path, tmp_path: Path) -> None:
    edit, row, words = BAD_JSON[case]
    data = json.loads((written12 / "commands.json").read_text())
    edit(data)
    path = tmp_path / "edited.json"
    path.write_text(json.dumps(data))
    proc = zpm_here("simulate", ISS12, "--commands", path, "--out", "o", cwd=tmp_path)
    line = assert_one_line_error(proc, 2)
    assert words in line, line
    if row is not None:
        assert f"row {row}:" in line, line


def test_library_error_carries_the_row(written12: Path, tmp_path: Path, iss12: Scenario) -> None:
    path = _edited(written12, tmp_path, _set(12, 0, "nan"))
    with pytest.raises(CommandTableError) as err:
        read_table(path, iss12)
    assert err.value.row == 12
    assert isinstance(err.value, ValueError)


@pytest.mark.parametrize(
    ("extra", "words"),
    [
        (("--guidance", "noc"), "drop --guidance"),
        (("--command-interval", "90"), "drop --command-interval"),
    ],
)
def test_commands_refuses_options_it_cannot_honour(
    written12: Path, tmp_path: Path, extra: tuple[str, str], words: str
) -> None:
    path = written12 / "commands.csv"
    proc = zpm_here("simulate", ISS12, "--commands", path, *extra, cwd=tmp_path)
    assert words in assert_one_line_error(proc, 2)


def test_an_existing_command_figure_is_not_overwritten(written12: Path, tmp_path: Path) -> None:
    (tmp_path / "o").mkdir()
    (tmp_path / "o" / COMMAND_FIGURE).write_bytes(b"mine")
    path = written12 / "commands.csv"
    proc = zpm_here(
        "simulate", ISS12, "--nominal", written12, "--commands", path, "--out", "o", cwd=tmp_path
    )
    assert "already exists" in assert_one_line_error(proc, 2)
    assert (tmp_path / "o" / COMMAND_FIGURE).read_bytes() == b"mine"


@pytest.mark.parametrize("name", ["table.txt", "absent.csv"])
def test_unreadable_table_exits_2(tmp_path: Path, name: str) -> None:
    if name.endswith(".txt"):
        (tmp_path / name).write_text("time [s]\n0\n")
    proc = zpm_here("simulate", ISS12, "--commands", tmp_path / name, cwd=tmp_path)
    assert name in assert_one_line_error(proc, 2)


# -- docs/commands.md ------------------------------------------------------------------------

DOC = Path(__file__).resolve().parents[1] / "docs" / "commands.md"


def _doc_line(start: str) -> str:
    (line,) = [ln[4:] for ln in DOC.read_text().splitlines() if ln.startswith("    " + start)]
    return line


def test_doc_header_and_error_are_what_zpm_writes_and_says(written12: Path, tmp_path: Path) -> None:
    _, header, _ = _csv_rows(written12 / "commands.csv")
    assert _doc_line("time [s],") == ",".join(header)
    path = _edited(written12, tmp_path, _set(5, 1, "0.95"))
    path = path.rename(tmp_path / "commands.csv")
    proc = zpm_here("simulate", ISS12, "--commands", "commands.csv", cwd=tmp_path)
    assert assert_one_line_error(proc, 2) == _doc_line("zpm: error: commands.csv: row 5:")
