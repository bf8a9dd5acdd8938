"""Report layer: figures, result files (atomic), Markdown report with working links."""

from __future__ import annotations

import json
import math
import os
import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from zpm import attitude, report
from zpm import files as report_files
from zpm.nominal import Solution
from zpm.nominal.flight import fly
from zpm.plant.perturbation import Perturbation
from zpm.plant.single import SimulationResult
from zpm.report.figures import FLIGHT_FIGURES, NOMINAL_FIGURES
from zpm.scenario import Scenario

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def assert_png(path: Path) -> None:
    data = path.read_bytes()
    assert data[:8] == PNG_MAGIC, path
    assert len(data) > 10_000, path


def leftovers(root: Path) -> list[Path]:
    return [p for p in root.rglob("*") if p.name.endswith(".tmp")]


@pytest.fixture(scope="module")
def flight12(flight12_z: SimulationResult) -> SimulationResult:
    return flight12_z  # fly(iss12, nominal12_z), once per session (tests/conftest.py)


@pytest.fixture(scope="module")
def saturated12(iss12: Scenario, nominal12_z: Solution) -> tuple[SimulationResult, object]:
    """A flight that saturates: a large momentum perturbation towards h_sat."""
    pert = Perturbation(momentum=(0.0, 0.0, -9000.0))
    x0 = pert.initial_state(iss12.initial.vector())
    result = fly(iss12, nominal12_z, x0=x0)
    assert result.saturated
    return result, pert


# ---------------------------------------------------------------------------
# figures


def test_nominal_figures_write_three_pngs(
    iss12: Scenario, nominal12_z: Solution, tmp_path: Path
) -> None:
    labels = report.FigureLabels(title=iss12.name, h_sat=iss12.h_sat, momentum_unit="ft*lbf*s")
    paths = report.nominal_figures(nominal12_z, tmp_path, labels)
    assert set(paths) == {"euler", "rates", "momentum"}
    for key, path in paths.items():
        assert path == tmp_path / NOMINAL_FIGURES[key]
        assert_png(path)
    assert not leftovers(tmp_path)


def test_nominal_figures_of_the_slack_formulation(
    iss12: Scenario, nominal12_s: Solution, tmp_path: Path
) -> None:
    labels = report.FigureLabels(title="slack", h_sat=iss12.h_sat, momentum_unit="ft*lbf*s")
    paths = report.nominal_figures(nominal12_s, tmp_path, labels)
    for path in paths.values():
        assert_png(path)


@pytest.mark.parametrize("which", ["nominal", "saturated"])
def test_flight_figures_write_three_pngs(
    iss12: Scenario,
    nominal12_z: Solution,
    flight12: SimulationResult,
    saturated12: tuple[SimulationResult, object],
    tmp_path: Path,
    which: str,
) -> None:
    result = flight12 if which == "nominal" else saturated12[0]
    labels = report.FigureLabels(title=iss12.name, h_sat=iss12.h_sat, momentum_unit="u")
    paths = report.flight_figures(nominal12_z, result, tmp_path, labels)
    assert set(paths) == {"euler", "rates", "momentum"}
    for key, path in paths.items():
        assert path == tmp_path / FLIGHT_FIGURES[key]
        assert_png(path)
    assert not leftovers(tmp_path)


def test_figure_names_do_not_collide() -> None:
    # a flight may be written into its nominal's directory
    assert not set(NOMINAL_FIGURES.values()) & set(FLIGHT_FIGURES.values())
    assert report.NOMINAL_JSON != report.FLIGHT_JSON


def test_euler_unwrapping_keeps_angles_continuous() -> None:
    from zpm.report.figures import _align_deg, _euler_deg

    yaw = np.radians(np.linspace(170.0, 190.0, 41))  # crosses ±180°
    q = attitude.from_euler(np.zeros_like(yaw), np.zeros_like(yaw), yaw)
    deg = _euler_deg(q)
    assert np.max(np.abs(np.diff(deg[:, 2]))) < 1.0
    np.testing.assert_allclose(deg[:, 2], np.linspace(170.0, 190.0, 41), atol=1e-9)
    shifted = _align_deg(deg - 360.0, deg[0])
    np.testing.assert_allclose(shifted, deg, atol=1e-9)


# ---------------------------------------------------------------------------
# result files


def test_units_of(iss12: Scenario) -> None:
    assert report.units_of(iss12) == {
        "inertia": "slug*ft^2",
        "momentum": "ft*lbf*s",
        "torque": "ft*lbf",
        "time": "s",
        "rate": "rad/s",
        "angle": "deg",
    }


def test_peak_momentum_measures(nominal12_z: Solution) -> None:
    node = report.peak_momentum_node(nominal12_z)
    interp = report.peak_momentum_interpolated(nominal12_z)
    assert node == float(nominal12_z.momentum_norm.max())
    assert interp >= node
    t = np.linspace(nominal12_z.t0, nominal12_z.tf, 5001)
    dense = float(np.linalg.norm(nominal12_z.state_at(t)[:, 3:6], axis=1).max())
    assert interp == pytest.approx(dense, rel=1e-4)


def test_write_nominal_round_trips_through_solution_load(
    iss12: Scenario, nominal12_z: Solution, tmp_path: Path
) -> None:
    written = report.write_nominal(tmp_path / "n", iss12, nominal12_z)
    assert written.json == tmp_path / "n" / "nominal.json"
    paths = [written.json, *written.figures.values(), *written.commands]
    assert paths == report.nominal_paths(tmp_path / "n")
    data = json.loads(written.json.read_text())
    for key in ("status", "formulation", "nodes", "cost", "peak_momentum", "solve_time_s"):
        assert key in data
    assert data["h_sat"] == iss12.h_sat
    assert data["units"] == report.units_of(iss12)
    back = Solution.load(written.json)
    np.testing.assert_array_equal(back.states, nominal12_z.states)
    np.testing.assert_array_equal(back.controls, nominal12_z.controls)
    np.testing.assert_array_equal(back.costates, nominal12_z.costates)
    assert back.cost == nominal12_z.cost and back.order == nominal12_z.order


def test_write_flight_records_what_was_flown(
    iss12: Scenario,
    nominal12_z: Solution,
    saturated12: tuple[SimulationResult, Perturbation],
    tmp_path: Path,
) -> None:
    result, pert = saturated12
    x0 = pert.initial_state(iss12.initial.vector())
    written = report.write_flight(
        tmp_path,
        iss12,
        nominal12_z,
        result,
        report.FlightProvenance(pert, "x", x0),
    )
    assert [written.json, *written.figures.values()] == report.flight_paths(tmp_path)
    data = json.loads(written.json.read_text())
    assert data["saturated"] is True
    assert data["peak_momentum_pct"] == 100.0
    assert data["saturation_time_s"] == result.saturation_time_s
    assert data["perturbation"]["momentum"] == [0.0, 0.0, -9000.0]
    assert data["initial_state"] == x0.tolist()
    assert data["nominal"]["source"] == "x"
    assert data["nominal"]["order"] == nominal12_z.order
    assert np.asarray(data["states"]).shape == result.states.shape


# ---------------------------------------------------------------------------
# perturbation


def test_perturbation_units_and_zero(iss12: Scenario) -> None:
    x0 = iss12.initial.vector()
    zero = Perturbation()
    assert zero.is_zero and zero.describe("u") == "none"
    np.testing.assert_array_equal(zero.initial_state(x0), x0)
    p = Perturbation(
        attitude_deg=(1.0, -2.0, 3.0), rate_mdeg_s=(7.0, 0.0, -7.0), momentum=(3000.0, 0.0, 0.0)
    )
    x = p.initial_state(x0)
    np.testing.assert_allclose(x[0:3] - x0[0:3], np.radians([7.0, 0.0, -7.0]) / 1000.0, atol=1e-16)
    np.testing.assert_allclose(x[3:6] - x0[3:6], [3000.0, 0.0, 0.0])
    np.testing.assert_allclose(
        np.degrees(attitude.to_euler(x[6:10]) - attitude.to_euler(x0[6:10])),
        [1.0, -2.0, 3.0],
        atol=1e-9,
    )
    text = p.describe("ft*lbf*s")
    assert "attitude (1, -2, 3) deg" in text
    assert "rate (7, 0, -7) mdeg/s" in text
    assert "momentum (3000, 0, 0) ft*lbf*s" in text


@pytest.mark.parametrize("bad", [(1.0, 2.0), (1.0, 2.0, 3.0, 4.0), (0.0, math.nan, 0.0)])
def test_perturbation_rejects_bad_values(bad: tuple[float, ...]) -> None:
    with pytest.raises(ValueError, match="three finite numbers"):
        Perturbation(attitude_deg=bad)  # type: ignore[arg-type]


# ---------------------------------------------------------------------------
# atomic writes


def test_atomic_write_leaves_old_content_when_replace_fails(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    target = tmp_path / "result.json"
    report.atomic_write_json(target, {"a": 1})

    def broken(src: str, dst: str) -> None:
        raise OSError("disk full")

    monkeypatch.setattr(report_files.os, "replace", broken)
    with pytest.raises(OSError, match="disk full"):
        report.atomic_write_json(target, {"a": 2})
    assert json.loads(target.read_text()) == {"a": 1}
    assert not leftovers(tmp_path)


def test_atomic_write_json_is_strict_and_writes_nothing_on_nan(tmp_path: Path) -> None:
    with pytest.raises(ValueError):
        report.atomic_write_json(tmp_path / "x.json", {"a": math.nan})
    assert not (tmp_path / "x.json").exists()
    assert not leftovers(tmp_path)


def test_dumps_json_round_trips_and_puts_rows_on_lines() -> None:
    data = {"status": "ok", "states": [[1.0, 2.0], [3.0, 4.0]], "units": {"a": "b"}, "n": None}
    text = report_files.dumps_json(data)
    assert json.loads(text) == data
    assert text.splitlines()[1] == ' "status": "ok",'
    assert "  [1.0, 2.0]," in text.splitlines()


def test_written_files_are_readable_by_others(tmp_path: Path) -> None:
    path = report.atomic_write_text(tmp_path / "r.md", "x")
    assert os.stat(path).st_mode & 0o044 == 0o044


# ---------------------------------------------------------------------------
# Markdown report


@pytest.fixture(scope="module")
def report_inputs(
    iss12: Scenario,
    nominal12_z: Solution,
    flight12: SimulationResult,
    saturated12: tuple[SimulationResult, Perturbation],
    tmp_path_factory: pytest.TempPathFactory,
) -> tuple[Path, list[report.NominalRow], list[report.FlightRow]]:
    """A nominal and two flights written with their figures, once for the module: the
    tests read them and write only their own report (``report.md``) beside them."""
    root = tmp_path_factory.mktemp("report-inputs") / "study"
    nom = report.write_nominal(root / "nominal", iss12, nominal12_z)
    nominal_rows = [report.nominal_row(nominal12_z, iss12, json_path=nom.json, figures=nom.figures)]
    flight_rows = []
    for label, (result, pert) in {
        "plain": (flight12, Perturbation()),
        "saturating | case": saturated12,
    }.items():
        x0 = pert.initial_state(iss12.initial.vector())
        files = report.write_flight(
            root / label.split()[0],
            iss12,
            nominal12_z,
            result,
            report.FlightProvenance(pert, str(nom.json), x0),
        )
        flight_rows.append(
            report.flight_row(
                result,
                iss12,
                nominal12_z,
                label=label,
                perturbation=pert,
                json_path=files.json,
                figures=files.figures,
                note=f"note on {label}",
            )
        )
    return root, nominal_rows, flight_rows


def test_report_has_tables_and_links_that_resolve(
    report_inputs: tuple[Path, list[report.NominalRow], list[report.FlightRow]],
    nominal12_z: Solution,
) -> None:
    root, nominals, flights = report_inputs
    path = report.write_report(root / "report.md", nominals, flights, title="T", intro="Intro.")
    text = path.read_text()
    assert text.startswith("# T\n\nIntro.\n")
    assert "## Nominal maneuvers" in text and "## Flights" in text and "## Figures" in text
    lines = text.splitlines()
    nominal_header = next(line for line in lines if line.startswith("| scenario | formulation"))
    assert (
        "peak \\|h\\| at nodes" in nominal_header and "peak \\|h\\| interpolated" in nominal_header
    )
    assert "iterations" in nominal_header and "solve time (s)" in nominal_header
    row = next(line for line in lines if line.startswith("| iss-12a1-yaw90 | inequality |"))
    assert f"| {nominal12_z.iterations} |" in row
    assert f"{report.peak_momentum_node(nominal12_z):,.0f}" in row
    flight_header = next(line for line in lines if line.startswith("| flight |"))
    for column in (
        "peak \\|h\\|",
        "% of h_sat",
        "saturated",
        "final attitude error (deg)",
        "final rate error (mdeg/s)",
        "final momentum error",
    ):
        assert column in flight_header
    plain = next(line for line in lines if line.startswith("| plain |"))
    assert "| no |" in plain
    saturating = next(line for line in lines if line.startswith("| saturating \\| case |"))
    assert "**yes**, at t = " in saturating and "| 100.0 |" in saturating
    assert "* saturating | case: note on saturating | case" in text
    # the tables keep their column count (escaped pipes do not split cells)
    for table_row in (nominal_header, row, flight_header, plain, saturating):
        assert len(re.split(r"(?<!\\)\|", table_row)) in {13, 14}
    links = re.findall(r"\]\(<?([^)>]+)>?\)", text)
    images = re.findall(r"!\[[^\]]*\]\(<?([^)>]+)>?\)", text)
    assert len(images) == 3 * (1 + 2)
    for link in links:
        assert not Path(link).is_absolute()
        assert (root / link).is_file(), link


def test_report_links_are_relative_to_the_report_not_the_cwd(
    report_inputs: tuple[Path, list[report.NominalRow], list[report.FlightRow]],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    root, nominals, flights = report_inputs
    sub = root / "reports" / "deep"
    monkeypatch.chdir(root.parent)
    text = report.render_report(sub / "r.md", nominals, flights)
    links = re.findall(r"\]\(<?([^)>]+)>?\)", text)
    assert links and all(link.startswith("../../") for link in links)
    for link in links:
        assert (sub / link).resolve().is_file()


def test_empty_report_is_just_a_title(tmp_path: Path) -> None:
    text = report.render_report(tmp_path / "r.md", [], [], title="Nothing")
    assert text.startswith("# Nothing\n")
    assert "|" not in text


# ---------------------------------------------------------------------------
# robustness campaigns (synthetic columns: the figures and texts, not the flights)


def synthetic_columns(factor: str, n: int = 80, seed: int = 5) -> dict[str, np.ndarray]:
    """Campaign-like columns: failures (saturated, 100 %) above a magnitude threshold."""
    rng = np.random.default_rng(seed)
    a = rng.uniform(0.0, 6.0, n)
    r = rng.uniform(0.0, 11.0, n)
    m = rng.uniform(0.0, 5000.0, n)
    score = {"attitude": a / 6.0, "window": (a / 6.0 + r / 11.0) / 2.0, "momentum": m / 5000.0}
    failed = score[factor] > 0.7
    pct = np.where(failed, 100.0, 60.0 + 35.0 * score[factor])
    return {
        "attitude_deg": a,
        "rate_mdeg_s": r,
        "momentum_norm": m,
        "peak_momentum_pct": pct,
        "saturated": failed.astype(float),
    }


def synthetic_result(factor: str, columns: dict[str, np.ndarray], **settings: object) -> Any:
    """Stand-in for a :class:`zpm.campaign.runner.CampaignResult` (summary + columns)."""
    from types import SimpleNamespace

    from zpm.campaign import analysis
    from zpm.campaign.evaluate import MAGNITUDE
    from zpm.campaign.perturbations import DEFAULT_RANGES, FACTOR_RANGES, RANGE_UNITS

    summary = analysis.summarize(factor, columns, MAGNITUDE[factor])
    ranges = {k: DEFAULT_RANGES[k] for k in FACTOR_RANGES[factor]}
    summary.update(
        {
            "scenario": "iss-12a1-yaw90",
            "factor": factor,
            "seed": 7,
            "ranges": ranges,
            "range_units": {k: RANGE_UNITS[k] for k in ranges},
            "wall_time_s": 0.5,
            "chunks_computed": 1,
            "chunks_reused": 0,
            "files": {"summary": "campaign.json", "samples": "samples.csv", "store": "store"},
            **settings,
        }
    )
    return SimpleNamespace(summary=summary, columns=columns)


def test_peak_momentum_figure_overlays_several_series(tmp_path: Path) -> None:
    from zpm.report.campaign_figures import plot_peak_momentum

    series = [
        ("open loop", synthetic_columns("attitude", seed=1)),
        ("NOC", synthetic_columns("attitude", seed=2)),
        ("MPC", {**synthetic_columns("attitude", seed=3), "saturated": np.zeros(80)}),
    ]
    path = plot_peak_momentum(
        series,
        tmp_path / "p.png",
        magnitude="attitude_deg",
        magnitude_label="attitude perturbation, principal angle",
        unit="deg",
        title="three guidance modes",
        h_max_pct=69.4,
    )
    assert_png(path)
    with pytest.raises(ValueError, match="no column 'attitude_deg'"):
        plot_peak_momentum(
            [("x", {"peak_momentum_pct": [1.0], "saturated": [0.0]})],
            tmp_path / "q.png",
            magnitude="attitude_deg",
            magnitude_label="a",
            unit="deg",
            title="t",
        )
    assert not (tmp_path / "q.png").exists()
    assert not leftovers(tmp_path)


def test_window_figure_single_and_several_series(tmp_path: Path) -> None:
    from zpm.report.campaign_figures import plot_campaign_window

    one = synthetic_columns("window")
    assert_png(plot_campaign_window([("", one)], tmp_path / "w1.png", title="one"))
    two = [("open loop", one), ("MPC", synthetic_columns("window", seed=9))]
    assert_png(plot_campaign_window(two, tmp_path / "w2.png", title="two"))


@pytest.mark.parametrize("factor", ["attitude", "momentum", "window"])
def test_write_campaign_adds_units_and_the_figure(
    iss12: Scenario, nominal12_z: Solution, tmp_path: Path, factor: str
) -> None:
    from zpm.report.campaign import format_tolerance, format_window

    result = synthetic_result(factor, synthetic_columns(factor))
    files = report.write_campaign(tmp_path, iss12, nominal12_z, result)
    data = json.loads(files.json.read_text())
    assert data == files.summary
    figure = "window.png" if factor == "window" else "peak-momentum.png"
    assert data["files"]["figures"] == {"window" if factor == "window" else "peak_momentum": figure}
    assert_png(tmp_path / figure)
    assert [p.name for p in report.campaign_paths(tmp_path)] == [
        "campaign.json", "samples.csv", "store", "oracle.csv", "peak-momentum.png",
        "window.png",
    ]  # fmt: skip
    unit = {"attitude": "deg", "momentum": "ft*lbf*s", "window": "deg"}[factor]
    first = next(iter(data["tolerance_limit"].values()))
    assert first["unit"] == unit and first["bounded"] is True
    assert data["h_max_pct"] == pytest.approx(100.0 * iss12.h_max / iss12.h_sat)
    assert data["nominal"]["order"] == nominal12_z.order
    assert (data["guidance"], data["guidance_label"]) == ("open", "open loop")
    assert "momentum unit" not in json.dumps(data["range_units"])
    text = report.describe_campaign(data)
    assert f"{data['failures']} of 80 samples failed" in text and "Wall time 0.50 s" in text
    if factor == "window":
        assert data["window"]["units"]["rate_mdeg_s"] == "mdeg/s"
        assert "Uncertainty window:" in text and format_window(data) != "—"
    else:
        assert "window" not in data
        assert f"Tolerance limit: {format_tolerance(data)}" in text
        assert format_tolerance(data).endswith(unit) and format_window(data) == "—"


def test_campaign_texts_when_nothing_failed(iss12: Scenario, nominal12_z: Solution) -> None:
    from zpm.report.campaign import campaign_json, format_ranges, format_tolerance

    cols = synthetic_columns("attitude")
    cols["saturated"] = np.zeros(80)
    data = campaign_json(synthetic_result("attitude", cols).summary, iss12, nominal12_z)
    assert format_tolerance(data) == f"> {cols['attitude_deg'].max():.3g} deg (no failure)"
    assert "no failure, so above the largest magnitude sampled" in report.describe_campaign(data)
    assert format_ranges(data) == "±4 deg per axis"


def test_report_campaign_section_links_resolve(
    iss12: Scenario, nominal12_z: Solution, tmp_path: Path
) -> None:
    rows = []
    for factor in ("attitude", "window"):
        d = tmp_path / f"c-{factor}"
        files = report.write_campaign(
            d, iss12, nominal12_z, synthetic_result(factor, synthetic_columns(factor))
        )
        rows.append(report.campaign_row(files.summary, json_path=files.json, figures=files.figures))
    text = report.render_report(tmp_path / "r.md", [], [], campaigns=rows)
    assert "## Robustness campaigns" in text and "## Figures" in text
    lines = text.splitlines()
    header = next(line for line in lines if line.startswith("| factor |"))
    for column in ("samples", "failures", "failure fraction", "tolerance limit", "window"):
        assert f"| {column} |" in header
    att = next(line for line in lines if line.startswith("| attitude |"))
    assert f"| {rows[0].tolerance_limit} |" in att and rows[0].tolerance_limit.endswith(" deg")
    win = next(line for line in lines if line.startswith("| window |"))
    assert " deg × " in win and "mdeg/s" in win
    assert len(re.split(r"(?<!\\)\|", header)) == len(re.split(r"(?<!\\)\|", att))
    images = re.findall(r"!\[[^\]]*\]\(<?([^)>]+)>?\)", text)
    assert sorted(Path(i).name for i in images) == ["peak-momentum.png", "window.png"]
    for link in re.findall(r"\]\(<?([^)>]+)>?\)", text):
        assert (tmp_path / link).is_file(), link
