"""The public API (``zpm.__all__``) and the example scripts under ``examples/``.

Each example's ``main()`` returns its key numbers; they are checked here
against facts computed independently (the library called directly, the
scenario's own data, physical invariants), never against recorded output.
"""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest

import zpm
from zpm import attitude, scenario
from zpm.campaign.evaluate import COLUMNS
from zpm.nominal import solve

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"


def _example(name: str) -> ModuleType:
    path = EXAMPLES / f"{name}.py"
    spec = importlib.util.spec_from_file_location(f"zpm_example_{name}", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


# ---------------------------------------------------------------------------
# the public API


def test_import_zpm_loads_neither_casadi_nor_matplotlib() -> None:
    code = (
        "import sys, zpm; "
        "heavy = [m for m in ('casadi', 'matplotlib', 'scipy', 'dask') if m in sys.modules]; "
        "print(','.join(heavy))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=60
    )
    assert out.stdout.strip() == ""


def test_every_public_name_resolves_to_the_object_where_it_is_defined() -> None:
    assert len(set(zpm.__all__)) == len(zpm.__all__)
    assert set(zpm.__all__) == {"__version__", *zpm._EXPORTS}
    for name in zpm.__all__:
        assert getattr(zpm, name) is not None, name
    assert zpm.load_scenario is scenario.load
    assert zpm.scenario_to_toml is scenario.to_toml
    assert zpm.Scenario is scenario.Scenario
    assert zpm.solve is solve
    from zpm.correction.guidance import fly_guided
    from zpm.nominal.flight import fly
    from zpm.plant.perturbation import Perturbation

    assert (zpm.fly, zpm.fly_guided, zpm.Perturbation) == (fly, fly_guided, Perturbation)
    for err in ("ScenarioError", "ConvergenceError", "CorrectionError", "CampaignError"):
        assert issubclass(getattr(zpm, err), Exception), err
    assert set(zpm.__all__) <= set(dir(zpm))


def test_unknown_attribute_is_an_attribute_error() -> None:
    with pytest.raises(AttributeError, match="no attribute 'nonesuch'"):
        zpm.nonesuch  # noqa: B018
    assert not hasattr(zpm, "solve_fast")


def test_quick_start_of_the_readme(iss12: scenario.Scenario, nominal12_z: zpm.Solution) -> None:
    s = zpm.load_scenario("iss-12a1-yaw90")
    assert s == iss12
    flight = zpm.fly(s, nominal12_z)
    # the flown peak sits at the nominal's bound (formulation Z rides on h_max)
    assert flight.peak_momentum == pytest.approx(s.h_max, rel=0.02)
    assert not flight.saturated


# ---------------------------------------------------------------------------
# examples/


def test_design_and_fly_12a1_matches_the_library_called_directly(
    iss12: scenario.Scenario, nominal12_z: zpm.Solution, flight12_z: zpm.SimulationResult
) -> None:
    out = _example("design_and_fly_12a1").main()
    assert out["order"] == iss12.nodes
    assert out["cost"] == pytest.approx(nominal12_z.cost, rel=1e-8)
    assert out["nominal_peak_momentum"] == pytest.approx(nominal12_z.peak_momentum, rel=1e-8)
    # formulation Z rides on the bound at the nodes, to the solver's tolerance
    assert out["nominal_peak_momentum"] == pytest.approx(iss12.h_max, rel=1e-6)
    flight = flight12_z  # zpm.fly(iss12, nominal12_z), once per session (tests/conftest.py)
    assert out["flown_peak_momentum"] == pytest.approx(flight.peak_momentum, rel=1e-8)
    assert out["flown_peak_momentum_pct"] == pytest.approx(
        100.0 * out["flown_peak_momentum"] / iss12.h_sat
    )
    assert not out["saturated"]
    # the unperturbed flight reaches the target: well below the 0.05-deg table rounding
    assert out["final_attitude_error_deg"] < 0.01
    assert out["final_rate_error_mdeg_s"] < 1.0


def test_monte_carlo_campaign_writes_one_row_per_sample(tmp_path: Path) -> None:
    samples = 40
    out = _example("monte_carlo_campaign").main(tmp_path / "campaign", samples=samples)
    assert out["samples"] == samples
    lines = out["csv"].read_text().splitlines()
    header = lines[0].split(",")
    assert header == list(COLUMNS)
    assert len(lines) == samples + 1
    rows = np.array([[float(v) for v in line.split(",")] for line in lines[1:]])
    csv = dict(zip(header, rows.T, strict=True))
    assert np.array_equal(csv["index"], np.arange(samples))
    assert out["failures"] == int(csv["saturated"].sum())
    assert out["failure_fraction"] == pytest.approx(out["failures"] / samples)
    # every sampled attitude error lies inside the ±4 deg box on each Euler angle
    box = np.abs(np.column_stack([csv["d_roll_deg"], csv["d_pitch_deg"], csv["d_yaw_deg"]]))
    assert box.max() <= 4.0
    failed = csv["saturated"] == 1
    if out["tolerance_limit_bounded"]:
        assert out["tolerance_limit_deg"] == pytest.approx(csv["attitude_deg"][failed].min())
        assert np.all(csv["peak_momentum_pct"][failed] == 100.0)
    else:
        assert not failed.any()
    assert np.all(csv["peak_momentum_pct"][~failed] < 100.0)


def test_corrected_flight_noc_keeps_the_real_time_case_off_saturation(
    iss12: scenario.Scenario, nominal12_s: zpm.Solution
) -> None:
    out = _example("corrected_flight").main()
    # the perturbed start is the scenario's real-time case, built independently here
    assert iss12.realtime_perturbation is not None
    q = attitude.from_euler(*(iss12.initial.euler + iss12.realtime_perturbation))
    assert np.allclose(out["x0"][6:10], q, atol=1e-12)
    assert np.array_equal(out["x0"][:6], iss12.initial.vector()[:6])
    assert out["update_times_s"] == [0.0, 1000.0, 2000.0, 3000.0, 4000.0, 5000.0]
    assert all(out["updates_ok"])
    assert out["open_peak_momentum"] == pytest.approx(
        zpm.fly(iss12, nominal12_s, x0=out["x0"]).peak_momentum, rel=1e-9
    )
    assert not out["noc_saturated"]
    assert out["noc_peak_momentum"] < iss12.h_sat
    assert out["noc_peak_momentum"] < out["open_peak_momentum"]
    assert out["noc_final_attitude_error_deg"] < 0.01


def test_custom_vehicle_file_round_trips_and_flies(tmp_path: Path) -> None:
    out = _example("custom_vehicle").main(tmp_path)
    s = out["scenario"]
    assert out["path"].is_file()
    assert s == zpm.loads_scenario(zpm.scenario_to_toml(s))
    assert s == zpm.load_scenario(out["path"])
    # boundary rates written into the file are the zero-relative-rate rates of (A3)
    for end in (s.initial, s.final):
        assert np.allclose(end.omega, attitude.lvlh_rate(end.quaternion, s.orbit_rate), atol=1e-15)
    yaw = np.degrees(attitude.error_angle(s.initial.quaternion, s.final.quaternion))
    assert float(yaw) == pytest.approx(60.0, abs=1e-9)
    # the design bound is active and respected; the flight follows it
    assert out["nominal_peak_momentum"] == pytest.approx(s.h_max, rel=1e-6)
    assert out["flown_peak_momentum"] < 1.01 * s.h_max
    assert not out["saturated"]
    assert out["final_attitude_error_deg"] < 0.01
    assert out["final_momentum_error"] < 0.02 * s.h_max


def _script(name: str, *args: str | Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, str(EXAMPLES / f"{name}.py"), *map(str, args)],
        capture_output=True,
        text=True,
        timeout=120,
    )


def _one_line_error(proc: subprocess.CompletedProcess[str]) -> str:
    assert proc.returncode == 1, proc.stderr
    assert "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    return lines[0]


@pytest.mark.parametrize("name", ["monte_carlo_campaign", "custom_vehicle"])
def test_example_scripts_refuse_bad_arguments_in_one_line(name: str) -> None:
    assert _one_line_error(_script(name)).startswith(f"usage: python examples/{name}.py OUT_DIR")
    assert _one_line_error(_script(name, "a", "b", "c")).startswith("usage:")


def test_example_script_errors_are_one_line(tmp_path: Path) -> None:
    # a campaign directory that already holds a store is refused, not overwritten
    _example("monte_carlo_campaign").main(tmp_path / "c", samples=3)
    line = _one_line_error(_script("monte_carlo_campaign", tmp_path / "c", "3"))
    assert line.startswith("monte_carlo_campaign.py: error: out: ")
    assert "already holds a campaign store" in line
    # an output directory that is a file
    (tmp_path / "file").write_text("")
    line = _one_line_error(_script("custom_vehicle", tmp_path / "file"))
    assert line.startswith("custom_vehicle.py: error: ")
