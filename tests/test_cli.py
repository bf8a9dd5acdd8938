"""End-to-end tests of the ``zpm`` command.

Exit status: 0 success, 1 solver failure, 2 bad input; every error is one
``zpm: error: ...`` line on stderr and never a traceback.  The command as a user
runs it (a subprocess: ``helpers.zpm``) solves and flies once each, fails to
converge and refuses bad input; the rules of options, outputs and nominal files,
which live in the library, run in this process (``helpers.zpm_here``: the same exit
status and stderr, no interpreter start and no NLP build per test), and so do the
listing, the help and the version (Click's text, the same bytes in either: an
interpreter start was all of their cost).  The 13A.1 solves (several seconds each)
appear only in the one ``zpm demo`` test.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
import shutil
import subprocess
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from helpers import (
    ISS12,
    assert_clean_stderr,
    assert_one_line_error,
    assert_png,
    no_temp_files,
    zpm,
    zpm_here,
)

from zpm import attitude, cli, scenario
from zpm.nominal import ConvergenceError, Solution

NOMINAL_FIGURES = ("euler.png", "rates.png", "momentum.png")
FLIGHT_FIGURES = ("flight-euler.png", "flight-rates.png", "flight-momentum.png")
SUMMARY_KEYS = {
    "status",
    "formulation",
    "nodes",
    "cost",
    "peak_momentum",
    "solve_time_s",
    "iterations",
    "units",
}
FLIGHT_KEYS = {
    "peak_momentum",
    "peak_momentum_pct",
    "saturated",
    "saturation_time_s",
    "attitude_error_deg",
    "rate_error_mdeg_s",
    "momentum_error",
    "units",
    "perturbation",
    "command_interval_s",
    "scenario",
}

# ---------------------------------------------------------------------------
# fixtures: one 12A.1 solve shared by the tests of this module


@pytest.fixture(scope="module")
def solved12(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Directory written by ``zpm solve iss-12a1-yaw90 --out DIR``."""
    root = tmp_path_factory.mktemp("solve12")
    out = root / "nominal"
    proc = zpm("solve", ISS12, "--out", out, cwd=root)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == f"Nominal: {out / 'nominal.json'}"
    return out


@pytest.fixture(scope="module")
def nominal12_data(solved12: Path) -> dict[str, object]:
    return json.loads((solved12 / "nominal.json").read_text())


# ---------------------------------------------------------------------------
# scenarios, help


def test_scenarios_lists_builtins_with_descriptions(tmp_path: Path) -> None:
    proc = zpm_here("scenarios", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.strip().splitlines()
    assert len(lines) == len(scenario.builtins())
    for (name, description), line in zip(scenario.builtins(), lines, strict=True):
        assert line.split()[0] == name
        assert line.endswith(description)
    assert proc.stderr == ""


def test_help_documents_nodes_as_lgl_order(tmp_path: Path) -> None:
    proc = zpm_here("solve", "--help", cwd=tmp_path)
    assert proc.returncode == 0
    text = " ".join(proc.stdout.split())
    assert "LGL order N" in text and "N+1 nodes" in text
    sim = " ".join(zpm_here("simulate", "--help", cwd=tmp_path).stdout.split())
    assert "mdeg/s" in sim and "deg" in sim


def test_version(tmp_path: Path) -> None:
    proc = zpm_here("--version", cwd=tmp_path)
    assert proc.returncode == 0
    assert "zpm" in proc.stdout


# ---------------------------------------------------------------------------
# solve


def test_solve_writes_summary_node_data_and_figures(
    solved12: Path, nominal12_data: dict[str, object]
) -> None:
    data = nominal12_data
    assert SUMMARY_KEYS <= data.keys()
    assert data["status"] == "Solve_Succeeded"
    assert data["formulation"] == "inequality"
    iss12 = scenario.load(ISS12)
    assert data["order"] == iss12.nodes
    assert data["nodes"] == iss12.nodes + 1
    assert isinstance(data["cost"], float) and data["cost"] > 0
    assert isinstance(data["iterations"], int) and data["iterations"] > 0
    assert isinstance(data["solve_time_s"], float) and data["solve_time_s"] > 0
    assert data["units"] == {
        "inertia": "slug*ft^2",
        "momentum": "ft*lbf*s",
        "torque": "ft*lbf",
        "time": "s",
        "rate": "rad/s",
        "angle": "deg",
    }
    # both peak measures; the NLP bounds the nodes, the interpolant may overshoot slightly
    node, interp = data["peak_momentum_node"], data["peak_momentum_interpolated"]
    assert isinstance(node, float) and isinstance(interp, float)
    assert node <= iss12.h_max * (1 + 1e-6)
    assert interp >= node
    # the full node data, readable back as a Solution
    sol = Solution.load(solved12 / "nominal.json")
    assert sol.states.shape == (iss12.nodes + 1, 10)
    assert sol.times[0] == iss12.t0 and sol.times[-1] == iss12.tf
    assert math.isclose(float(sol.momentum_norm.max()), node, rel_tol=1e-12)
    for name in NOMINAL_FIGURES:
        assert_png(solved12 / name)
    assert no_temp_files(solved12)


def test_solve_default_out_dir_and_nodes_option(tmp_path: Path) -> None:
    proc = zpm_here("solve", ISS12, "--formulation", "slack", "--order", "12", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    out = tmp_path / "zpm-out" / f"{ISS12}-slack"
    assert proc.stdout.strip() == f"Nominal: {Path('zpm-out') / f'{ISS12}-slack' / 'nominal.json'}"
    data = json.loads((out / "nominal.json").read_text())
    assert data["formulation"] == "slack"
    assert data["order"] == 12 and data["nodes"] == 13
    assert len(data["times"]) == 13
    assert len(data["states"][0]) == 11  # slack state a
    for name in NOMINAL_FIGURES:
        assert_png(out / name)
    assert "zpm: solving" in proc.stderr  # progress goes to stderr


def test_solve_accepts_a_scenario_file(tmp_path: Path) -> None:
    path = tmp_path / "mine.toml"
    path.write_text(scenario.to_toml(dataclasses.replace(scenario.load(ISS12), name="mine")))
    proc = zpm_here("solve", path, "--nodes", "10", cwd=tmp_path)  # the deprecated alias of --order
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr.startswith("zpm: warning: --nodes is deprecated; use --order")
    data = json.loads((tmp_path / "zpm-out" / "mine-inequality" / "nominal.json").read_text())
    assert data["scenario"] == "mine" and data["status"] == "Solve_Succeeded"


def test_solve_refuses_to_overwrite_without_force(solved12: Path, tmp_path: Path) -> None:
    before = {name: (solved12 / name).read_bytes() for name in ("nominal.json", *NOMINAL_FIGURES)}
    proc = zpm_here("solve", ISS12, "--out", solved12, cwd=tmp_path)
    line = assert_one_line_error(proc, 2)
    assert "already exists" in line and "--force" in line
    after = {name: (solved12 / name).read_bytes() for name in before}
    assert after == before


def test_solve_force_overwrites(tmp_path: Path) -> None:
    out = tmp_path / "n"
    assert zpm_here("solve", ISS12, "--order", "8", "--out", out, cwd=tmp_path).returncode == 0
    first = json.loads((out / "nominal.json").read_text())
    proc = zpm_here("solve", ISS12, "--order", "10", "--out", out, "--force", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    second = json.loads((out / "nominal.json").read_text())
    assert (first["order"], second["order"]) == (8, 10)


def test_solver_failure_exits_1_with_the_status(tmp_path: Path) -> None:
    # 90° of yaw in 300 s cannot be done within h_max: IPOPT reports infeasibility.
    fast = dataclasses.replace(scenario.load(ISS12), name="too-fast", tf=300.0, nodes=8)
    path = tmp_path / "too-fast.toml"
    path.write_text(scenario.to_toml(fast))
    out = tmp_path / "out"
    proc = zpm("solve", path, "--out", out, cwd=tmp_path)
    line = assert_one_line_error(proc, 1)
    assert "too-fast" in line and "did not converge" in line and "IPOPT status" in line
    assert not out.exists()  # nothing written, not even the (empty) directory
    assert proc.stdout == ""


def test_convergence_error_maps_to_exit_1_in_process(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The exit-1 path regardless of what IPOPT does on a given machine."""

    def fail(*args: object, **kwargs: object) -> Solution:
        raise ConvergenceError("Maximum_Iterations_Exceeded", 500)

    monkeypatch.setattr("zpm.nominal.solve", fail)
    code = cli.run(["simulate", ISS12, "--out", str(tmp_path / "x")])
    err = capsys.readouterr().err
    assert_clean_stderr(err)
    assert code == 1
    assert err.strip().splitlines()[-1].startswith("zpm: error: ")
    assert "Maximum_Iterations_Exceeded" in err and "500 iterations" in err


# ---------------------------------------------------------------------------
# simulate


@pytest.fixture(scope="module")
def flown12(
    solved12: Path, tmp_path_factory: pytest.TempPathFactory
) -> tuple[Path, subprocess.CompletedProcess[str]]:
    """``zpm simulate iss-12a1-yaw90 --nominal SOLVED --out DIR`` as a user runs it: (DIR, run)."""
    root = tmp_path_factory.mktemp("flight12")
    out = root / "flight"
    return out, zpm("simulate", ISS12, "--nominal", solved12, "--out", out, cwd=root)


def test_simulate_flies_a_saved_nominal(
    solved12: Path, flown12: tuple[Path, subprocess.CompletedProcess[str]]
) -> None:
    out, proc = flown12
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == f"Simulation: {out / 'simulation.json'}"
    data = json.loads((out / "simulation.json").read_text())
    assert FLIGHT_KEYS <= data.keys()
    iss12 = scenario.load(ISS12)
    assert data["scenario"] == ISS12
    assert data["command_interval_s"] == iss12.command_interval
    assert data["perturbation"] == {
        "attitude_deg": [0.0, 0.0, 0.0],
        "rate_mdeg_s": [0.0, 0.0, 0.0],
        "momentum": [0.0, 0.0, 0.0],
    }
    assert data["nominal"]["source"] == str(solved12 / "nominal.json")
    assert data["initial_state"] == iss12.initial.vector().tolist()
    assert data["saturated"] is False and data["saturation_time_s"] is None
    assert math.isclose(data["peak_momentum_pct"], 100 * data["peak_momentum"] / iss12.h_sat)
    assert data["units"]["momentum"] == "ft*lbf*s"
    # the flown history is in the file and consistent with the summary
    states = np.asarray(data["states"])
    assert states.shape == (len(data["times"]), 10)
    history_peak = float(np.linalg.norm(states[:, 3:6], axis=1).max())
    assert history_peak <= data["peak_momentum"] * (1 + 1e-12)  # the peak may fall between steps
    assert history_peak >= 0.99 * data["peak_momentum"]
    for name in FLIGHT_FIGURES:
        assert_png(out / name)
    assert no_temp_files(out)


def test_simulate_next_to_its_nominal_and_with_the_json_file(
    solved12: Path, tmp_path: Path
) -> None:
    # --nominal may name the file; --out may be the nominal's own directory (distinct names)
    nominal_dir = tmp_path / "n"
    nominal_dir.mkdir()
    for name in ("nominal.json", *NOMINAL_FIGURES):
        (nominal_dir / name).write_bytes((solved12 / name).read_bytes())
    proc = zpm_here(
        "simulate",
        ISS12,
        "--nominal",
        nominal_dir / "nominal.json",
        "--out",
        nominal_dir,
        "--command-interval",
        "90",
        cwd=tmp_path,
    )
    assert proc.returncode == 0, proc.stderr
    data = json.loads((nominal_dir / "simulation.json").read_text())
    assert data["command_interval_s"] == 90.0
    assert (nominal_dir / "nominal.json").read_bytes() == (solved12 / "nominal.json").read_bytes()


def test_simulate_with_perturbations(solved12: Path, tmp_path: Path) -> None:
    out = tmp_path / "perturbed"
    proc = zpm_here(
        "simulate",
        ISS12,
        "--nominal",
        solved12,
        "--out",
        out,
        "--perturb-attitude",
        "2.23,-2.48,-2.98",
        "--perturb-rate",
        "1,-0.5,0",
        "--perturb-momentum=-100,0,50",
        cwd=tmp_path,
    )
    assert proc.returncode == 0, proc.stderr
    data = json.loads((out / "simulation.json").read_text())
    assert data["perturbation"] == {
        "attitude_deg": [2.23, -2.48, -2.98],
        "rate_mdeg_s": [1.0, -0.5, 0.0],
        "momentum": [-100.0, 0.0, 50.0],
    }
    iss12 = scenario.load(ISS12)
    x0 = np.asarray(data["initial_state"])
    # rates given in mdeg/s are applied in rad/s
    np.testing.assert_allclose(
        x0[0:3] - iss12.initial.omega, np.radians([1.0, -0.5, 0.0]) * 1e-3, rtol=0, atol=1e-15
    )
    np.testing.assert_allclose(x0[3:6] - iss12.initial.momentum, [-100.0, 0.0, 50.0], atol=1e-9)
    # attitude is added to the initial Euler angles (roll, pitch, yaw)
    np.testing.assert_allclose(
        np.degrees(attitude.to_euler(x0[6:10]) - attitude.to_euler(iss12.initial.quaternion)),
        [2.23, -2.48, -2.98],
        atol=1e-9,
    )
    # a saturated flight is a result (exit 0), reported as 100 % with its time
    if data["saturated"]:
        assert data["peak_momentum_pct"] == 100.0
        assert 0.0 <= data["saturation_time_s"] <= iss12.tf
    else:
        assert data["saturation_time_s"] is None
    for name in FLIGHT_FIGURES:
        assert_png(out / name)


def test_simulate_solves_first_without_nominal(tmp_path: Path) -> None:
    proc = zpm_here("simulate", ISS12, "--formulation", "slack", "--order", "10", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    out = tmp_path / "zpm-out" / f"{ISS12}-slack-flight"
    data = json.loads((out / "simulation.json").read_text())
    assert data["nominal"]["formulation"] == "slack"
    assert data["nominal"]["order"] == 10
    assert "solved by this run" in data["nominal"]["source"]
    assert not (out / "nominal.json").exists()


def test_simulate_refuses_to_overwrite(
    solved12: Path, flown12: tuple[Path, subprocess.CompletedProcess[str]], tmp_path: Path
) -> None:
    # a copy of the flight these very arguments wrote (flown12), not a flight of its own
    out = tmp_path / "f"
    assert flown12[1].returncode == 0, flown12[1].stderr
    shutil.copytree(flown12[0], out)
    args = ("simulate", ISS12, "--nominal", solved12, "--out", out)
    line = assert_one_line_error(zpm_here(*args, cwd=tmp_path), 2)
    assert "simulation.json already exists" in line and "--force" in line
    assert zpm_here(*args, "--force", cwd=tmp_path).returncode == 0


# ---------------------------------------------------------------------------
# bad input: exit 2, one line


BAD_OPTIONS = [
    pytest.param(["solve", "no-such-scenario"], "unknown scenario", id="unknown-scenario"),
    pytest.param(["solve", ISS12, "--order", "3"], "--order", id="order-too-small"),
    pytest.param(["solve", ISS12, "--order", "201"], "--order", id="order-too-large"),
    pytest.param(["solve", ISS12, "--order", "ten"], "--order", id="order-not-integer"),
    pytest.param(["solve", ISS12, "--nodes", "3"], "--nodes", id="deprecated-nodes-checked"),
    pytest.param(["solve", ISS12, "--formulation", "qp"], "--formulation", id="formulation"),
    pytest.param(["solve"], "SCENARIO", id="missing-scenario"),
    pytest.param(["frobnicate"], "frobnicate", id="unknown-command"),
    pytest.param(["simulate", ISS12, "--perturb-attitude", "1,2"], "three", id="attitude-2"),
    pytest.param(["simulate", ISS12, "--perturb-attitude", "1,2,3,4"], "three", id="attitude-4"),
    pytest.param(["simulate", ISS12, "--perturb-rate", "a,b,c"], "--perturb-rate", id="rate-nan"),
    pytest.param(["simulate", ISS12, "--perturb-rate", "1,nan,0"], "finite", id="rate-nan-value"),
    pytest.param(["simulate", ISS12, "--perturb-momentum", "inf,0,0"], "finite", id="mom-inf"),
    pytest.param(["simulate", ISS12, "--command-interval", "0"], "> 0", id="interval-zero"),
    pytest.param(["simulate", ISS12, "--command-interval", "-10"], "> 0", id="interval-neg"),
    pytest.param(["simulate", ISS12, "--command-interval", "nan"], "> 0", id="interval-nan"),
    pytest.param(["simulate", ISS12, "--command-interval", "x"], "number", id="interval-text"),
]


@pytest.mark.parametrize(("args", "expected"), BAD_OPTIONS)
def test_bad_options_exit_2_with_one_line(tmp_path: Path, args: list[str], expected: str) -> None:
    proc = zpm_here(*args, cwd=tmp_path)
    line = assert_one_line_error(proc, 2)
    assert expected in line
    assert not (tmp_path / "zpm-out").exists()  # failed fast: nothing solved, nothing written


@pytest.mark.parametrize(
    ("args", "expected"),
    [p for p in BAD_OPTIONS if p.id in ("unknown-scenario", "order-not-integer", "rate-nan-value")],
)
def test_bad_options_exit_2_in_a_process_of_their_own(
    tmp_path: Path, args: list[str], expected: str
) -> None:
    """The same rules as a user meets them: the exit status of a real process, no traceback."""
    line = assert_one_line_error(zpm(*args, cwd=tmp_path), 2)
    assert expected in line
    assert not (tmp_path / "zpm-out").exists()


def test_bad_scenario_file_exits_2(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    text = scenario.to_toml(scenario.load(ISS12)).replace("h_max = 10000.0", "h_max = 20000.0")
    assert "h_max = 20000.0" in text
    bad.write_text(text)
    line = assert_one_line_error(zpm_here("solve", bad, cwd=tmp_path), 2)
    assert "maneuver.h_max" in line
    broken = tmp_path / "broken.toml"
    broken.write_text("name = [unclosed\n")
    assert_one_line_error(zpm_here("solve", broken, cwd=tmp_path), 2)


def _edited_nominal(solved12: Path, tmp_path: Path, edit: object) -> Path:
    data = json.loads((solved12 / "nominal.json").read_text())
    out = tmp_path / "edited"
    out.mkdir()
    text = edit(data) if callable(edit) else edit
    (out / "nominal.json").write_text(text if isinstance(text, str) else json.dumps(text))
    return out


def _set(key: str, value: object) -> Callable[[dict[str, object]], dict[str, object]]:
    def edit(d: dict[str, object]) -> dict[str, object]:
        return {**d, key: value}

    return edit


def _drop(key: str) -> Callable[[dict[str, object]], dict[str, object]]:
    def edit(d: dict[str, object]) -> dict[str, object]:
        return {k: v for k, v in d.items() if k != key}

    return edit


BAD_NOMINALS = [
    pytest.param("{not json", "not a usable nominal", id="corrupt-json"),
    pytest.param("[1, 2, 3]", "not a usable nominal", id="not-an-object"),
    pytest.param(_set("status", "Infeasible_Problem_Detected"), "failed solve", id="failed"),
    pytest.param(_set("scenario", "iss-13a1-recovery"), "iss-13a1-recovery", id="other-scenario"),
    pytest.param(_set("format_version", 99), "format_version", id="format-version"),
    pytest.param(_drop("states"), "states", id="missing-states"),
    pytest.param(_set("times", [0.0, 1.0]), "malformed", id="wrong-shape"),
    pytest.param(_set("tf", 5000.0), "tf", id="other-horizon"),
]


@pytest.mark.parametrize(("edit", "expected"), BAD_NOMINALS)
def test_bad_nominal_exits_2(solved12: Path, tmp_path: Path, edit: object, expected: str) -> None:
    nominal_dir = _edited_nominal(solved12, tmp_path, edit)
    out = tmp_path / "flight"
    proc = zpm_here("simulate", ISS12, "--nominal", nominal_dir, "--out", out, cwd=tmp_path)
    line = assert_one_line_error(proc, 2)
    assert expected in line
    assert not out.exists()


def test_a_bad_nominal_exits_2_in_a_process_of_its_own(solved12: Path, tmp_path: Path) -> None:
    nominal_dir = _edited_nominal(solved12, tmp_path, _set("status", "Infeasible_Problem_Detected"))
    out = tmp_path / "flight"
    proc = zpm("simulate", ISS12, "--nominal", nominal_dir, "--out", out, cwd=tmp_path)
    assert "failed solve" in assert_one_line_error(proc, 2)
    assert not out.exists()


def test_nominal_dir_without_nominal_json_exits_2(tmp_path: Path) -> None:
    empty = tmp_path / "empty"
    empty.mkdir()
    line = assert_one_line_error(zpm_here("simulate", ISS12, "--nominal", empty, cwd=tmp_path), 2)
    assert "no nominal.json" in line
    line = assert_one_line_error(
        zpm_here("simulate", ISS12, "--nominal", tmp_path / "absent", cwd=tmp_path), 2
    )
    assert "absent" in line


def test_nominal_options_conflicts_exit_2(solved12: Path, tmp_path: Path) -> None:
    args = ("simulate", ISS12, "--nominal", solved12)
    line = assert_one_line_error(zpm_here(*args, "--formulation", "slack", cwd=tmp_path), 2)
    assert "formulation" in line
    line = assert_one_line_error(zpm_here(*args, "--order", "10", cwd=tmp_path), 2)
    assert "--order" in line


def test_unwritable_out_exits_2_before_solving(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("x")
    proc = zpm_here("solve", ISS12, "--out", blocker / "sub", cwd=tmp_path)
    assert_one_line_error(proc, 2)
    assert "solving" not in proc.stderr


# ---------------------------------------------------------------------------
# demo: the whole study, once.  It takes 4-7 min on this machine, a third of the suite:
# it runs with the benchmarks (make bench); tests/test_demo.py flies every step of the
# demo with a few samples in the suite.


@pytest.mark.slow
def test_demo_writes_report_with_tables_figures_and_flights(tmp_path: Path) -> None:
    out = tmp_path / "demo"
    proc = zpm("demo", "--out", out, cwd=tmp_path, timeout=900)
    assert proc.returncode == 0, proc.stderr
    report = out / "report.md"
    assert proc.stdout.strip().splitlines()[-1] == f"Report: {report}"
    text = report.read_text()
    # progress per step on stderr
    assert "[1/" in proc.stderr and "writing" in proc.stderr
    # summary tables: every scenario x formulation, every flight
    for name in ("iss-12a1-yaw90", "iss-13a1-recovery"):
        for form in ("inequality", "slack"):
            assert f"| {name} | {form} |" in text
            data = json.loads((out / f"{name}-{form}" / "nominal.json").read_text())
            assert data["status"] == "Solve_Succeeded"
            flight = json.loads((out / f"{name}-{form}-flight" / "simulation.json").read_text())
            assert flight["perturbation"]["attitude_deg"] == [0.0, 0.0, 0.0]
            for fig in NOMINAL_FIGURES:
                assert_png(out / f"{name}-{form}" / fig)
            for fig in FLIGHT_FIGURES:
                assert_png(out / f"{name}-{form}-flight" / fig)
    slow = json.loads(
        (out / "iss-12a1-yaw90-inequality-flight-90s" / "simulation.json").read_text()
    )
    assert slow["command_interval_s"] == 90.0
    realtime = json.loads(
        (out / "iss-12a1-yaw90-inequality-flight-realtime" / "simulation.json").read_text()
    )
    np.testing.assert_allclose(realtime["perturbation"]["attitude_deg"], [2.23, -2.48, -2.98])
    assert "peak |h| interpolated" in text.replace("\\|", "|")
    assert "% of h_sat" in text
    # the docs/method.md §8 reference campaigns of the 12A.1 zpm nominal, open loop, seed 0
    assert "## Robustness campaigns" in text
    lines = text.splitlines()
    for factor, samples, ranges in (
        ("attitude", 250, {"attitude_deg": 4.0}),
        ("rate", 250, {"rate_mdeg_s": 7.0}),
        ("momentum", 250, {"momentum": 3000.0}),
        ("window", 500, None),  # the scenario's window ranges
    ):
        d = out / f"iss-12a1-yaw90-campaign-{factor}"
        data = json.loads((d / "campaign.json").read_text())
        assert (data["samples"], data["seed"]) == (samples, 0)
        assert data["ranges"] == ranges or set(data["ranges"]) == {"attitude_deg", "rate_mdeg_s"}
        assert data["guidance"] == "open" and data["nominal"]["formulation"] == "inequality"
        assert data["executor"] == "local"
        assert_png(d / ("window.png" if factor == "window" else "peak-momentum.png"))
        row = next(line for line in lines if line.startswith(f"| {factor} | iss-12a1-yaw90 |"))
        assert f"| {samples} |" in row and f"| {data['failures']} |" in row
        assert f"| {data['failure_fraction']:.3f} |" in row
        if factor == "window":
            assert "window" in data and " deg × " in row
        else:
            limit = data["tolerance_limit"][next(iter(data["tolerance_limit"]))]
            assert limit["bounded"] and limit["unit"] in row  # ±4°, ±7 mdeg/s, ±3000 all fail some
    # the docs/method.md §9.1 real-time case with corrections, the timing table, the reduced studies
    assert "## Real-time corrections" in text and "## Correction compute time" in text
    rt = json.loads((out / "iss-12a1-yaw90-realtime" / "realtime.json").read_text())
    assert set(rt["flights"]) == {
        "open",
        "noc",
        "mpc",
        "reopt",
        "noc-initial",
        "mpc-initial",
        "reopt-initial",
    }
    assert rt["flights"]["open"]["saturated"]
    for key in ("noc", "mpc", "reopt"):
        assert not rt["flights"][key]["saturated"]
        assert len(rt["flights"][key]["update_times_s"]) == 6
        assert len(rt["flights"][f"{key}-initial"]["update_times_s"]) == 1
        assert rt["flights"][key]["correction_compute_time"]["count"] == 6
    for fig in ("guidance-variations.png", "guidance-momentum.png"):
        assert_png(out / "iss-12a1-yaw90-realtime" / fig)
    assert any(line.startswith("| NOC every 1000 s |") for line in lines)
    assert any(line.startswith("| re-optimisation (<= 12 iterations") for line in lines)
    timing = json.loads((out / "iss-12a1-yaw90-timing" / "timing.json").read_text())
    methods = {"noc", "mpc", "noc_gain", "mpc_gain", "bounded", "reopt", "scp"}
    assert set(timing["methods"]) == methods
    for name in ("iss-12a1-yaw90", "iss-13a1-recovery"):
        study = json.loads((out / f"{name}-study" / "study.json").read_text())
        assert study["settings"]["samples"] == 60
        assert study["settings"]["window_samples"] == 120
        assert len(study["campaigns"]) == 28  # the demo's 4 modes × 7 campaigns
        assert study["recommended_mode"] is not None
        assert (out / f"{name}-study" / "report.html").is_file()
        assert f"Study report ({name}): {out / f'{name}-study' / 'report.html'}" in proc.stdout
        assert f"({name}-study/report.html)" in text
    assert "(studies.html)" in text and (out / "studies.html").is_file()
    # every link in the report resolves to a file next to it
    links = re.findall(r"\]\(<?([^)>]+)>?\)", text)
    assert len(links) >= 4 * 3 + 6 * 3 + 4 * 2
    for link in links:
        assert (out / link).is_file(), link
    assert no_temp_files(out)
    # and it refuses to run over its own results
    again = zpm("demo", "--out", out, cwd=tmp_path)
    line = assert_one_line_error(again, 2)
    assert "--force" in line
