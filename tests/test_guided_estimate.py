"""The noise-free estimator of a guided single flight reads the true state every second.

Its window integrals are trapezoid sums.  On the integrator's own steps, up to 36 s
apart between 90-s commands, they were far off (13A.1: ΔJ 10 % of J wrong, a bias of
1.8 ft·lbf where there is none; docs/experiments/2026-12-22-replan-commands.md §1).
"""

from __future__ import annotations

import numpy as np
import pytest

import zpm
from zpm import scenario
from zpm.correction.estimate import DEFAULT_WINDOW_S, estimate_flight
from zpm.correction.guidance import ESTIMATE_SAMPLE_S, estimate_times, fly_guided
from zpm.dynamics import PlantModel

DJ = np.diag([-6.0e5, 4.0e5, 9.0e5])


@pytest.fixture(scope="module")
def s12() -> scenario.Scenario:
    return scenario.load("iss-12a1-yaw90")


def test_estimate_times_cover_a_piece_every_sample_spacing() -> None:
    t = estimate_times(900.0, 1803.5)
    assert t[0] == 900.0 and t[-1] == 1803.5
    steps = np.diff(t)
    assert np.all(steps > 0.0) and np.all(steps <= ESTIMATE_SAMPLE_S * (1.0 + 1e-12))


def test_a_guided_flight_at_90_s_commands_estimates_its_inertia_error(
    s12: scenario.Scenario,
) -> None:
    """Bound-aware guidance at 90-s commands on a plant with an inertia error: the last
    update's estimate is ΔJ to 1e-4 of J and no bias, as the same history sampled every
    second gives it; the flight's own integrator steps are much longer than that."""
    nominal = zpm.solve(s12, formulation="slack")
    j = np.asarray(s12.inertia, dtype=float)
    plant = PlantModel(j, s12.orbit_rate, s12.h_sat, inertia_error=DJ)
    flight = fly_guided(s12, nominal, "bounded", 1800.0, plant=plant, command_interval=90.0)
    last = flight.updates[-1].estimate
    assert last is not None and bool(last.trusted[0])
    j_ref = float(np.trace(j) / 3.0)
    assert np.abs(last.delta_inertia[0] - DJ).max() <= 1e-4 * j_ref
    assert np.abs(last.bias_torque[0]).max() <= 1e-3
    t_last = flight.updates[-1].time_s
    steps = np.diff(flight.flight.times[flight.flight.times <= t_last])
    assert steps.max() > 10.0 * ESTIMATE_SAMPLE_S  # what the estimator no longer reads
    early = flight.flight.times <= t_last
    on_steps = estimate_flight(
        flight.flight.times[early], flight.flight.states[early], j, s12.orbit_rate,
        DEFAULT_WINDOW_S,
    )  # fmt: skip
    assert (
        np.abs(on_steps.delta_inertia[0] - DJ).max()
        > 10.0 * np.abs(last.delta_inertia[0] - DJ).max()
    )
