"""Shared fixtures: the built-in scenarios and their nominal solutions (solved once per session)."""

from __future__ import annotations

import pytest

from zpm import scenario
from zpm.nominal import Solution, solve


@pytest.fixture(scope="session")
def iss12() -> scenario.Scenario:
    return scenario.load("iss-12a1-yaw90")


@pytest.fixture(scope="session")
def iss13() -> scenario.Scenario:
    return scenario.load("iss-13a1-recovery")


@pytest.fixture(scope="session")
def nominal12_z(iss12: scenario.Scenario) -> Solution:
    return solve(iss12, "inequality")


@pytest.fixture(scope="session")
def nominal12_s(iss12: scenario.Scenario) -> Solution:
    return solve(iss12, "slack")


@pytest.fixture(scope="session")
def nominal13_z(iss13: scenario.Scenario) -> Solution:
    return solve(iss13, "inequality")


@pytest.fixture(scope="session")
def nominal13_s(iss13: scenario.Scenario) -> Solution:
    return solve(iss13, "slack")
