"""Re-planning the command table through the PD loop, mode ``commands`` (docs/method.md §13.5).

One re-planner of 12A.1 at 90-s commands serves the tests: the NLP's closed loop with
the plant's inertia apart from the controller's, the principle of optimality (a re-plan
from the design's own state is the rest of the design), a re-plan under a model error
against the plant's flight of its commands, the refusals, and the mode's flight.
"""

from __future__ import annotations

import numpy as np
import pytest

import zpm
from zpm import scenario
from zpm.control import Commands
from zpm.correction.command_replan import CommandReplanError, CommandReplanner
from zpm.correction.estimate import ModelError
from zpm.correction.guidance import fly_guided
from zpm.dynamics import PlantModel
from zpm.nominal import commands
from zpm.plant.loop import Target, loop_derivative, loop_parameters
from zpm.plant.single import simulate
from zpm.state import MOMENTUM, OMEGA

INTERVAL = 90.0
#: A plant inertia error of a few % on the diagonal and a product of inertia (slug·ft²).
DJ = np.diag([-6.0e5, 4.0e5, 9.0e5])
DJ[0, 2] = DJ[2, 0] = 5.0e4


@pytest.fixture(scope="module")
def s12() -> scenario.Scenario:
    return scenario.load("iss-12a1-yaw90")


@pytest.fixture(scope="module")
def z12(s12: scenario.Scenario) -> zpm.Solution:
    return zpm.solve(s12, formulation="inequality")


@pytest.fixture(scope="module")
def replanner(s12: scenario.Scenario, z12: zpm.Solution) -> CommandReplanner:
    law = CommandReplanner(s12, z12, INTERVAL)
    law.prepare()
    return law


def _target(s: scenario.Scenario) -> Target:
    end = s.final
    return Target(*(np.asarray(v) for v in (end.omega, end.momentum, end.quaternion)))


def _error(dj: np.ndarray, bias: np.ndarray) -> ModelError:
    return ModelError(dj[None], bias[None], 10, np.ones(1), np.ones(1, dtype=bool))


def test_the_nlps_loop_flies_the_plants_inertia_under_the_controllers(
    s12: scenario.Scenario,
) -> None:
    """(C1)–(C2), (D1) of the NLP with J + ΔJ in the dynamics and J in the PD law, against
    the plant's loop (physical, NumPy) with the same two inertias and a bias."""
    rng = np.random.default_rng(5)
    j = np.asarray(s12.inertia, dtype=float)
    bias = np.array([0.3, -0.2, 0.1])
    x = s12.initial.vector()[None, :].repeat(4, axis=0)
    x[:, 0:3] += rng.normal(0.0, 2e-4, (4, 3))
    x[:, 3:6] += rng.normal(0.0, 2000.0, (4, 3))
    q_c = zpm.attitude.normalize(x[:, 6:10] + rng.normal(0.0, 0.02, (4, 4)))
    w_c = x[:, 0:3] + rng.normal(0.0, 1e-4, (4, 3))
    sc = commands.scales_for(s12)
    su = sc.state("inequality")
    pm = commands.model_parameters(s12, plant_inertia=j + DJ, bias_torque=bias)
    c_hat = (s12.kd / sc.orbit_rate) * w_c / sc.rate
    f, _, _ = commands.loop_function().map(4)((x / su).T, c_hat.T, q_c.T, np.tile(pm, (4, 1)).T)
    f = np.asarray(f).T * su * sc.orbit_rate
    prm = loop_parameters(j + DJ, j, s12.kp, s12.kd, s12.orbit_rate, s12.h_sat, bias, None)
    for k in range(4):
        dx, _ = loop_derivative(tuple(x[k]), tuple(q_c[k]), tuple(w_c[k]), prm)
        np.testing.assert_allclose(f[k], dx, rtol=1e-11, atol=1e-14 * np.abs(dx).max())


def test_a_replan_from_the_designs_own_state_is_the_rest_of_the_design(
    s12: scenario.Scenario, z12: zpm.Solution, replanner: CommandReplanner
) -> None:
    """The principle of optimality: from the design's state at an update time, with no
    model error, the best remaining commands are the design's own (its h ≤ h_max holds,
    so the soft bound's excess is zero)."""
    design = commands.solve_commands(s12, INTERVAL, nominal=z12)
    assert design.commands is not None
    scale = float(np.abs(design.commands.rates).max())
    for t_c in (900.0, 3600.0):
        plan = replanner.plan(t_c, design.state_at(np.array([t_c]))[0])
        k = int(round(t_c / INTERVAL))
        np.testing.assert_allclose(plan.commands.times, design.commands.times[k:])
        assert np.abs(plan.commands.rates - design.commands.rates[k:]).max() <= 1e-6 * scale
        assert plan.planned_peak <= (1.0 + 1e-6) * s12.h_max


def test_a_replan_under_a_model_error_is_what_the_plant_flies(
    s12: scenario.Scenario, z12: zpm.Solution, replanner: CommandReplanner
) -> None:
    """From a perturbed state, with the plant's inertia error and bias as the estimate,
    the plant's own flight of the re-planned commands (DOP853, outside the planner) is the
    plan: the same node momenta, and the final state the scenario's."""
    t_c = 1800.0
    x = z12.state_at(np.array([t_c]))[0].copy()
    x[OMEGA] += np.array([2e-5, -1e-5, 1.5e-5])
    x[MOMENTUM] += np.array([300.0, -200.0, 250.0])
    bias = np.array([0.1, -0.05, 0.08])
    plan = replanner.plan(t_c, x, _error(DJ, bias))
    j = np.asarray(s12.inertia, dtype=float)
    plant = PlantModel(j, s12.orbit_rate, s12.h_sat, inertia_error=DJ, bias_torque=bias)
    flown = simulate(
        plan.commands, x, t_c, s12.tf, plant, j, s12.kp, s12.kd, _target(s12),
        sample_times=plan.times,
    )  # fmt: skip
    got = np.asarray(flown.samples)
    assert np.abs(got[:, MOMENTUM] - plan.states[:, MOMENTUM]).max() <= 1e-3 * s12.h_max
    assert flown.peak_momentum <= 1.002 * plan.planned_peak
    assert flown.attitude_error_deg <= 1e-3
    assert flown.rate_error <= 1e-8


def test_updates_off_the_command_grid_and_failed_designs_are_refused(
    s12: scenario.Scenario, z12: zpm.Solution, replanner: CommandReplanner
) -> None:
    x = z12.state_at(np.array([950.0]))[0]
    with pytest.raises(CommandReplanError, match="950 s is not a command time of the 90-s"):
        replanner.plan(950.0, x)
    capped = CommandReplanner(s12, z12, INTERVAL, max_iter=1)
    with pytest.raises(CommandReplanError, match="the command design: IPOPT: Maximum_Iter"):
        capped.prepare()


def test_the_mode_flies_its_plans_and_an_accurate_estimate(
    s12: scenario.Scenario, replanner: CommandReplanner
) -> None:
    """Mode ``commands`` at 90-s commands with an inertia error: every update re-plans
    (no fallback), each flies within 0.5 % of its plan's peak, the noise-free estimator
    (1-s samples) finds ΔJ to 1e-4 of J, and the flight ends on the target."""
    nominal = zpm.solve(s12, formulation="slack")
    law = CommandReplanner(s12, nominal, INTERVAL)
    j = np.asarray(s12.inertia, dtype=float)
    plant = PlantModel(j, s12.orbit_rate, s12.h_sat, inertia_error=DJ)
    flight = fly_guided(
        s12, nominal, "commands", 1800.0, plant=plant, command_interval=INTERVAL, replanner=law
    )
    assert [u.ok and not u.fallback for u in flight.updates] == [True] * len(flight.updates)
    for u in flight.updates[1:]:  # the first plan has no estimate yet
        assert u.flown_peak is not None and u.planned_peak is not None
        assert u.flown_peak <= 1.005 * u.planned_peak
    last = flight.updates[-1].estimate
    assert last is not None
    j_ref = float(np.trace(j) / 3.0)
    assert np.abs(last.delta_inertia[0] - DJ).max() <= 1e-4 * j_ref
    assert flight.flight.attitude_error_deg <= 1e-3
    assert not flight.flight.saturated


def test_a_replanner_of_another_interval_is_refused(
    s12: scenario.Scenario, replanner: CommandReplanner
) -> None:
    nominal = zpm.solve(s12, formulation="slack")
    with pytest.raises(zpm.CorrectionError, match="designed for 90-s commands, the flight"):
        fly_guided(s12, nominal, "commands", 1800.0, command_interval=30.0, replanner=replanner)


def test_a_plan_gives_the_command_in_force_at_any_time(replanner: CommandReplanner) -> None:
    plan = replanner.design
    assert plan is not None
    asked = plan.commands_at(np.array([0.0, 45.0, 90.0, 179.9]))
    assert isinstance(asked, Commands)
    np.testing.assert_array_equal(asked.rates[[0, 1]], plan.commands.rates[[0, 0]])
    np.testing.assert_array_equal(asked.rates[[2, 3]], plan.commands.rates[[1, 1]])
    np.testing.assert_array_equal(asked.quaternions[2], plan.commands.quaternions[1])
