"""Campaign half-widths are bounded by what one flight may start with.

``rate_mdeg_s = 1e300`` was once accepted by :func:`zpm.build_context` and drew
samples the plant cannot integrate; the per-axis bound is the single-flight limit
over √3, since a draw reaches ``±range`` on every axis at once.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import zpm
from zpm import validation
from zpm.campaign.perturbations import DEFAULT_RANGES, FACTOR_RANGES, sample


@pytest.fixture(scope="module")
def scenario() -> zpm.Scenario:
    return zpm.load_scenario("iss-12a1-yaw90")


def _limit(s: zpm.Scenario, key: str) -> float:
    r3 = math.sqrt(3.0)
    return {
        "attitude_deg": 360.0,
        "rate_mdeg_s": math.degrees(validation.rate_limit(s.h_sat, s.inertia)) * 1e3 / r3,
        "momentum": validation.momentum_limit(s.h_sat) / r3,
        "bias_torque": validation.PERTURBATION_SCALE * s.h_sat / s.duration / r3,
    }[key]


@pytest.mark.parametrize("key", ["attitude_deg", "rate_mdeg_s", "momentum", "bias_torque"])
def test_bound_is_sharp(scenario: zpm.Scenario, key: str) -> None:
    top = _limit(scenario, key)
    validation.check_ranges_for({key: top}, scenario)
    with pytest.raises(zpm.ValidationError, match=rf"^range: {key} = .* give a half-width <="):
        validation.check_ranges_for({key: top * (1 + 1e-9)}, scenario)


def test_defaults_and_scenario_ranges_pass(scenario: zpm.Scenario) -> None:
    validation.check_ranges_for(dict(DEFAULT_RANGES), scenario)
    for factor in FACTOR_RANGES:
        if factor == "inertia":
            continue
        validation.check_ranges_for(dict(scenario.campaign.for_factor(factor)), scenario)


def test_draws_at_the_bound_are_flyable_starts(scenario: zpm.Scenario) -> None:
    """Every state drawn at the largest accepted rate passes the single-flight check."""
    top = _limit(scenario, "rate_mdeg_s")
    p = sample(scenario.name, "rate", 3, np.arange(200), {"rate_mdeg_s": top}, scenario.inertia)
    rates = np.linalg.norm(p.rate, axis=1)
    assert rates.max() <= validation.rate_limit(scenario.h_sat, scenario.inertia)
