"""Lowest-peak designs ``[maneuver] peak_weight = w`` (issue 11 item 6, docs/method.md §10.4).

Objective ∫uᵀu dt + w γ with γ a free NLP variable, 0 ≤ γ ≤ h_max² and
|h|² ≤ γ at every node (formulation Z): a larger w buys a lower peak √γ*
with more effort.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from zpm import scenario
from zpm.nominal import Solution, solve, verify

WEIGHTS = (3e-3, 1e-2, 3e-2)  # (ft·lbf)²·s per (ft·lbf·s)²: where the bound starts to trade


@pytest.fixture(scope="module")
def sweep(iss12: scenario.Scenario) -> list[Solution]:
    return [solve(dataclasses.replace(iss12, peak_weight=w), "inequality") for w in WEIGHTS]


def test_larger_weight_gives_lower_peak_and_higher_effort(
    sweep: list[Solution], nominal12_z: Solution
) -> None:
    peaks = [s.peak_momentum for s in sweep]
    efforts = [s.effort for s in sweep]
    assert all(a > b for a, b in zip(peaks, peaks[1:], strict=False))
    assert all(a < b for a, b in zip(efforts, efforts[1:], strict=False))
    # every design is at or below the fixed-h_max design's peak, and costs at least its effort
    assert peaks[0] <= nominal12_z.peak_momentum * (1 + 1e-6)
    assert efforts[0] >= nominal12_z.effort * (1 - 1e-6)
    for s in sweep:
        assert s.gamma is not None and s.peak_weight is not None
        assert s.peak_momentum == pytest.approx(np.sqrt(s.gamma), rel=1e-6)  # rides on √γ
        assert s.cost == pytest.approx(s.effort + s.peak_weight * s.gamma, rel=1e-9)


def test_lowest_peak_effort_equals_the_fixed_bound_design(
    sweep: list[Solution], iss12: scenario.Scenario
) -> None:
    lowest = sweep[-1]
    assert lowest.gamma is not None
    fixed = solve(dataclasses.replace(iss12, h_max=float(np.sqrt(lowest.gamma))), "inequality")
    assert fixed.effort == pytest.approx(lowest.effort, rel=1e-8)
    np.testing.assert_allclose(fixed.momentum, lowest.momentum, atol=1e-6 * iss12.h_max)


def test_design_passes_its_check_and_round_trips(
    sweep: list[Solution], iss12: scenario.Scenario, tmp_path: Path
) -> None:
    sol = sweep[1]
    sc = dataclasses.replace(iss12, peak_weight=WEIGHTS[1])
    assert verify.violations(sc, sol) == []
    assert sol.gamma is not None
    bad = dataclasses.replace(sol, gamma=0.9 * sol.gamma)
    assert any("lowest-peak bound" in v for v in verify.violations(sc, bad))
    sol.save(tmp_path / "nominal.json")
    back = Solution.load(tmp_path / "nominal.json")
    assert back.gamma == sol.gamma and back.peak_weight == WEIGHTS[1]


def test_peak_weight_needs_formulation_z_and_a_positive_value(iss12: scenario.Scenario) -> None:
    with pytest.raises(ValueError, match="formulation inequality"):
        solve(dataclasses.replace(iss12, peak_weight=1e-2), "slack")
    for bad in (0.0, -1.0, float("inf")):
        with pytest.raises(scenario.ScenarioError, match="maneuver.peak_weight"):
            dataclasses.replace(iss12, peak_weight=bad)
    s = dataclasses.replace(iss12, peak_weight=1e-2, torque_max=150.0)
    assert scenario.loads(scenario.to_toml(s)) == s


def test_peak_weight_works_with_the_torque_limit(
    sweep: list[Solution], iss12: scenario.Scenario
) -> None:
    free = sweep[0]
    tau = 0.9 * float(np.linalg.norm(free.controls, axis=1).max())
    sc = dataclasses.replace(iss12, peak_weight=WEIGHTS[0], torque_max=tau)
    sol = solve(sc, "inequality")
    assert float(np.linalg.norm(sol.controls, axis=1).max()) <= tau * (1 + 1e-6)
    assert sol.cost > free.cost
    assert verify.violations(sc, sol) == []
