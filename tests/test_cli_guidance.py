"""End-to-end tests of guided flights, timing and guided campaigns.

A guided flight, the timing and a guided campaign run as a user runs them (a
subprocess); the rules of guidance options and nominals run in this process
(``helpers.zpm_here``).  Guidance needs the formulation-slack nominal of 12A.1
(a fast solve).  The study command runs end to end in tests/test_study.py.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from helpers import ISS12, assert_only_error, assert_png, zpm, zpm_here

REALTIME = "2.23,-2.48,-2.98"
TIMING_KEYS = {"mean_s", "std_s", "p99_s", "count"}


def test_simulate_noc_real_time_case(tmp_path: Path) -> None:
    out = tmp_path / "noc"
    proc = zpm(
        "simulate",
        ISS12,
        "--guidance",
        "noc",
        "--perturb-attitude",
        REALTIME,
        "--out",
        out,
        cwd=tmp_path,
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == f"Simulation: {out / 'simulation.json'}"
    data = json.loads((out / "simulation.json").read_text())
    assert data["guidance"] == "noc"
    assert data["update_interval_s"] == 1000.0
    assert data["update_times_s"] == [0.0, 1000.0, 2000.0, 3000.0, 4000.0, 5000.0]
    assert TIMING_KEYS <= set(data["correction_compute_time"])
    assert data["correction_compute_time"]["count"] == 6
    assert data["updates_failed"] == []
    assert not data["saturated"]
    assert data["nominal"]["formulation"] == "slack"
    for fig in (
        "guidance-variations.png", "guidance-momentum.png", "guidance-updates.png",
        "flight-momentum.png",
    ):  # fmt: skip
        assert_png(out / fig)
    assert "open loop: flying" in proc.stderr and "6 updates (0 failed)" in proc.stderr
    # the per-update diagnosis: the plan's peak at its nodes, the peak flown until the next
    rows = data["updates"]
    assert [r["time_s"] for r in rows] == data["update_times_s"]
    for r in rows:
        assert r["ok"] and 0.0 < r["planned_peak_momentum"] < data["h_sat"]
        assert 0.0 < r["flown_peak_momentum"] <= data["peak_momentum"] * (1 + 1e-12)


def test_simulate_initial_only_mpc_one_update(tmp_path: Path) -> None:
    out = tmp_path / "mpc"
    proc = zpm_here(
        "simulate",
        ISS12,
        "--guidance",
        "mpc",
        "--update-interval",
        "initial",
        "--mpc-r",
        "1,1,1,1",
        "--perturb-attitude",
        REALTIME,
        "--out",
        out,
        cwd=tmp_path,
    )
    assert proc.returncode == 0, proc.stderr
    data = json.loads((out / "simulation.json").read_text())
    assert data["guidance"] == "mpc"
    assert data["update_interval_s"] is None
    assert data["update_times_s"] == [0.0]


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (("--guidance", "noc", "--formulation", "zpm"), "--formulation slack"),
        (("--guidance", "noc", "--update-interval", "-5"), "update-interval"),
        (("--guidance", "noc", "--update-interval", "abc"), "update-interval"),
        (("--guidance", "mpc", "--mpc-r", "0"), "positive definite"),
        (("--guidance", "mpc", "--mpc-q", "1,2"), "10"),
        (("--guidance", "noc", "--mpc-r", "2"), "--guidance mpc"),
        (("--guidance", "fly"), "guidance"),
    ],
)
def test_simulate_bad_guidance_input(tmp_path: Path, args: tuple[str, ...], needle: str) -> None:
    proc = zpm_here("simulate", ISS12, *args, "--out", tmp_path / "x", cwd=tmp_path)
    line = assert_only_error(proc, 2)
    assert needle in line
    assert not (tmp_path / "x").exists()


def test_simulate_guidance_refuses_zpm_nominal(tmp_path: Path) -> None:
    nominal = tmp_path / "nom"
    assert zpm_here("solve", ISS12, "--out", nominal, cwd=tmp_path).returncode == 0
    proc = zpm_here(
        "simulate",
        ISS12,
        "--nominal",
        nominal,
        "--guidance",
        "noc",
        "--out",
        tmp_path / "f",
        cwd=tmp_path,
    )
    line = assert_only_error(proc, 2)
    assert "formulation-slack" in line and "'inequality'" in line


def test_timing_writes_json_and_table(tmp_path: Path) -> None:
    out = tmp_path / "timing"
    proc = zpm("timing", ISS12, "--cases", "1", "--out", out, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    data = json.loads((out / "timing.json").read_text())
    assert set(data["methods"]) == {"noc", "mpc", "noc_gain", "mpc_gain", "bounded", "reopt", "scp"}
    for stats in data["methods"].values():
        assert TIMING_KEYS <= set(stats)
        assert stats["count"] > 0
    assert "ratio_to_reopt_median" in data
    assert "median / reopt" in proc.stdout and "re-optimisation" in proc.stdout
    assert proc.stdout.strip().splitlines()[-1] == f"Timing: {out / 'timing.json'}"
    again = zpm_here("timing", ISS12, "--cases", "1", "--out", out, cwd=tmp_path)
    assert "--force" in assert_only_error(again, 2)


def test_campaign_with_noc_guidance(tmp_path: Path) -> None:
    out = tmp_path / "camp"
    proc = zpm(
        "campaign",
        ISS12,
        "--factor",
        "attitude",
        "--samples",
        "30",
        "--guidance",
        "noc",
        "--out",
        out,
        cwd=tmp_path,
    )
    assert proc.returncode == 0, proc.stderr
    data = json.loads((out / "campaign.json").read_text())
    assert data["guidance"] == "noc"
    assert data["guidance_label"] == "NOC"
    assert data["nominal"]["formulation"] == "slack"
    assert "noc guidance" in proc.stderr
    bad = zpm_here(
        "campaign",
        ISS12,
        "--factor",
        "attitude",
        "--samples",
        "3",
        "--guidance",
        "mpc",
        "--formulation",
        "zpm",
        "--out",
        tmp_path / "bad",
        cwd=tmp_path,
    )
    assert "--formulation slack" in assert_only_error(bad, 2)
