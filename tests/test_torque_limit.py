"""Optional CMG torque limit ``[maneuver] torque_max`` (issue 11 item 4, docs/method.md §10.4).

|u| ≤ τ_max at every node in both formulations, checked after the solve;
the plant saturates the commanded torque at the same limit.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from helpers import zpm_here

from zpm import scenario
from zpm.dynamics import limit_torque
from zpm.nominal import Solution, solve, verify
from zpm.nominal.flight import fly
from zpm.scenario.checks import MAX_TORQUE_SWEEP

ISS12 = "iss-12a1-yaw90"


def _peak_torque(sol: Solution) -> float:
    return float(np.linalg.norm(sol.controls[:, 0:3], axis=1).max())


@pytest.fixture(scope="module")
def limits(iss12: scenario.Scenario) -> dict[str, tuple[scenario.Scenario, Solution, Solution]]:
    out = {}
    for formulation in ("inequality", "slack"):
        free = solve(iss12, formulation)
        tight = dataclasses.replace(iss12, torque_max=0.8 * _peak_torque(free))
        out[formulation] = (tight, free, solve(tight, formulation))
    return out


@pytest.mark.parametrize("formulation", ["inequality", "slack"])
def test_every_node_respects_the_limit_and_the_design_pays_for_it(
    formulation: str, limits: dict[str, tuple[scenario.Scenario, Solution, Solution]]
) -> None:
    sc, free, sol = limits[formulation]
    assert sc.torque_max is not None
    assert _peak_torque(free) > sc.torque_max  # the limit binds
    assert _peak_torque(sol) <= sc.torque_max * (1 + 1e-6)
    assert verify.violations(sc, sol) == []
    assert sol.cost > free.cost  # a tighter feasible set never lowers the optimum
    if formulation == "inequality":
        assert sol.effort > free.effort  # Z's objective is the effort
    nu = sol.torque_multipliers
    assert nu is not None and sol.torque_max == sc.torque_max
    assert nu.min() > -1e-8 * nu.max() and (nu > 1e-3 * nu.max()).any()
    slack = np.sum(sol.controls[:, 0:3] ** 2, axis=1) - sc.torque_max**2
    assert np.abs(nu * slack).max() < 1e-6 * nu.max() * sc.torque_max**2  # complementarity


def test_stationarity_includes_the_torque_multiplier(
    limits: dict[str, tuple[scenario.Scenario, Solution, Solution]],
) -> None:
    # Z: H = uᵀu + λᵀf + μ(hᵀh − h_max²) + ν(uᵀu − τ²)  →  H_u = 2u − J⁻ᵀλ_ω + λ_h + 2νu
    sc, _, sol = limits["inequality"]
    assert sol.torque_multipliers is not None
    jinv = np.linalg.inv(np.asarray(sc.inertia))
    u = sol.controls
    hu = 2 * u - sol.costates[:, 0:3] @ jinv + sol.costates[:, 3:6]
    hu += 2 * sol.torque_multipliers[:, None] * u
    assert np.abs(hu).max() < 1e-6 * np.abs(u).max()


def test_check_flags_a_plan_above_the_limit(
    nominal12_z: Solution, iss12: scenario.Scenario
) -> None:
    tight = dataclasses.replace(iss12, torque_max=0.5 * _peak_torque(nominal12_z))
    found = verify.violations(tight, nominal12_z)
    assert len(found) == 1 and "torque limit" in found[0]


def test_the_flight_stays_within_the_limit(
    limits: dict[str, tuple[scenario.Scenario, Solution, Solution]],
) -> None:
    sc, free, sol = limits["inequality"]
    assert sc.torque_max is not None
    flight = fly(sc, sol)
    assert np.linalg.norm(flight.torques, axis=1).max() <= sc.torque_max * (1 + 1e-12)
    # the same commands in an unlimited plant ask for more than the limit at times
    unlimited = fly(dataclasses.replace(sc, torque_max=None), sol)
    assert np.linalg.norm(unlimited.torques, axis=1).max() > sc.torque_max


def test_limit_torque_keeps_direction_and_small_torques() -> None:
    u = np.array([[3.0, 4.0, 0.0], [0.3, 0.4, 0.0], [0.0, 0.0, 0.0]])
    out = limit_torque(u, 2.0)
    np.testing.assert_allclose(out[0], [1.2, 1.6, 0.0], rtol=1e-15)
    np.testing.assert_array_equal(out[1:], u[1:])
    np.testing.assert_array_equal(limit_torque(u, None), u)


def test_json_round_trip_keeps_the_limit(
    limits: dict[str, tuple[scenario.Scenario, Solution, Solution]], tmp_path: Path
) -> None:
    _, _, sol = limits["slack"]
    sol.save(tmp_path / "nominal.json")
    back = Solution.load(tmp_path / "nominal.json")
    assert back.torque_max == sol.torque_max
    assert back.torque_multipliers is not None and sol.torque_multipliers is not None
    np.testing.assert_array_equal(back.torque_multipliers, sol.torque_multipliers)


def test_scenario_key_round_trips(iss12: scenario.Scenario) -> None:
    s = dataclasses.replace(iss12, torque_max=200.0)
    assert scenario.loads(scenario.to_toml(s)) == s
    assert scenario.loads(scenario.to_toml(iss12)).torque_max is None


LOOSE = 1e6  # ft*lbf: 4.8e4 times 12A.1's unlimited peak torque, 8.6e4 times 13A.1's


@pytest.mark.parametrize("formulation", ["inequality", "slack"])
def test_a_loose_limit_changes_nothing_12a1(
    formulation: str,
    iss12: scenario.Scenario,
    nominal12_z: Solution,
    nominal12_s: Solution,
) -> None:
    """Issue 17 item 4: Z ran into Maximum_Iterations_Exceeded (500) with this limit."""
    free = nominal12_z if formulation == "inequality" else nominal12_s
    sc = dataclasses.replace(iss12, torque_max=LOOSE)
    sol = solve(sc, formulation)  # raises unless IPOPT converged and the result checks
    assert sol.cost == pytest.approx(free.cost, rel=1e-6)
    assert sol.iterations <= free.iterations + 3  # measured: Z 10 (free 9), S 7 (7)
    np.testing.assert_allclose(sol.controls, free.controls, rtol=0, atol=1e-5 * _peak_torque(free))
    np.testing.assert_allclose(
        sol.costates, free.costates, rtol=1e-4, atol=1e-6 * np.abs(free.costates).max()
    )
    # complementarity: a slack of ~τ² leaves the multiplier no weight in the Hamiltonian
    nu = sol.torque_multipliers
    assert nu is not None and nu.min() >= -1e-12 * free.cost / sc.duration / LOOSE**2
    assert nu.max() * LOOSE**2 < 1e-6 * free.cost / sc.duration


@pytest.mark.parametrize("formulation", ["inequality", "slack"])
def test_a_loose_limit_changes_nothing_13a1(
    formulation: str,
    iss13: scenario.Scenario,
    nominal13_z: Solution,
    nominal13_s: Solution,
) -> None:
    free = nominal13_z if formulation == "inequality" else nominal13_s
    sol = solve(dataclasses.replace(iss13, torque_max=LOOSE), formulation)
    assert sol.cost == pytest.approx(free.cost, rel=1e-6)
    assert sol.iterations <= free.iterations + 10  # measured: Z 52 (free 48), S 39 (39)


def test_torque_multipliers_do_not_depend_on_the_row_scale(
    limits: dict[str, tuple[scenario.Scenario, Solution, Solution]],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """ν of ``uᵀu − τ² ≤ 0`` is the same whatever σ scales the NLP's row σ(ûᵀû − τ̂²) ≤ 0.

    12A.1's binding limit is below the torque unit (σ = 1); force σ = 1/τ̂² (≈ 5.4)
    so that the map ν̂ = σ μ̂ of :func:`zpm.nominal.model.torque_multiplier_factor`
    carries a factor, and compare with the σ = 1 solve.
    """
    from zpm.nominal import model

    monkeypatch.setattr(model, "torque_row", lambda sc, tau: ((sc.torque / tau) ** 2, 1.0))
    for formulation in ("inequality", "slack"):
        sc, _, ref = limits[formulation]
        assert sc.torque_max is not None
        sol = solve(sc, formulation)
        assert ref.torque_multipliers is not None and sol.torque_multipliers is not None
        scale = float(ref.torque_multipliers.max())
        np.testing.assert_allclose(
            sol.torque_multipliers, ref.torque_multipliers, rtol=0, atol=1e-5 * scale
        )
        error = np.abs(sol.costates - ref.costates).max(axis=0)
        assert np.all(error <= 1e-6 * np.abs(ref.costates).max(axis=0))  # per component
        assert sol.cost == pytest.approx(ref.cost, rel=1e-8)


def test_the_row_scale_keeps_a_limit_below_the_torque_unit_and_divides_a_larger_one(
    iss12: scenario.Scenario,
) -> None:
    from zpm.nominal import model, problem

    units = problem.scales_for(iss12)
    assert model.torque_row(units, 0.5 * units.torque) == (1.0, 0.25)
    sigma, offset = model.torque_row(units, 1e4 * units.torque)
    assert sigma == pytest.approx(1e-8, rel=1e-12) and offset == pytest.approx(1.0, rel=1e-12)
    # continuous at the torque unit; finite for any finite limit (1e300, refused at load,
    # would give the row 0·ûᵀû − 1 ≤ 0 instead of an OverflowError)
    assert model.torque_row(units, units.torque) == (1.0, 1.0)
    assert model.torque_row(units, 1e300) == (0.0, 1.0)


@pytest.mark.parametrize(
    "value", ["0.0", "-5.0", "-1.0", "inf", "nan", '"200"', "1e300", "1e8", "0.5"]
)
def test_bad_torque_limits_are_refused_with_one_line(
    iss12: scenario.Scenario, value: str, tmp_path: Path
) -> None:
    """1e300 was an OverflowError (exit 1); above 1e7·h_sat/(tf − t0) = 2.4e7 a limit
    limits nothing; below |h_f − h_0|/(tf − t0) = 0.864 no design meets it."""
    text = scenario.to_toml(iss12).replace("[maneuver]\n", f"[maneuver]\ntorque_max = {value}\n")
    with pytest.raises(scenario.ScenarioError) as err:
        scenario.loads(text)
    assert err.value.field == "maneuver.torque_max"
    assert "\n" not in str(err.value) and "fix:" in str(err.value)
    if value in ("0.0", "-1.0", "inf", "nan", "1e300"):  # and through the CLI: one line, exit 2
        # (the refusal is the library's and the CLI's exit-status mapping: in this process,
        # like the other refusals of absurd scales, tests/test_reliability.py)
        path = tmp_path / "bad.toml"
        path.write_text(text)
        proc = zpm_here("solve", path, "--out", tmp_path / "o", cwd=tmp_path, timeout=120)
        assert proc.returncode == 2, proc.stderr
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and "maneuver.torque_max" in lines[0]


def test_campaign_plant_saturates_the_torque_like_the_single_run(
    limits: dict[str, tuple[scenario.Scenario, Solution, Solution]],
) -> None:
    """The batched campaign plant applies ``torque_max`` as the single run does."""
    from zpm.campaign.evaluate import evaluate
    from zpm.campaign.runner import build_context
    from zpm.plant.perturbation import perturbed_state

    sc, _, sol = limits["inequality"]
    assert sc.torque_max is not None
    ctx = build_context(sc, sol, "attitude", 0)
    assert ctx.torque_max == sc.torque_max
    cols = evaluate(ctx, [0, 1])
    free = evaluate(dataclasses.replace(ctx, torque_max=None), [0, 1])
    assert not np.allclose(cols["peak_momentum"], free["peak_momentum"], rtol=1e-6, atol=0)
    for row in range(2):
        att = np.radians([cols[f"d_{a}_deg"][row] for a in ("roll", "pitch", "yaw")])
        single = fly(sc, sol, x0=perturbed_state(sc.initial.vector(), att, np.zeros(3)))
        assert cols["peak_momentum"][row] == pytest.approx(single.peak_momentum, rel=1e-3)
        assert cols["attitude_error_deg"][row] == pytest.approx(
            single.attitude_error_deg, rel=2e-2, abs=2e-3
        )


@pytest.mark.parametrize("value", [0.0, -1.0, math.inf, math.nan, 1e300, 2.5e7, 0.8])
def test_the_library_refuses_what_the_file_does(iss12: scenario.Scenario, value: float) -> None:
    with pytest.raises(scenario.ScenarioError) as err:
        dataclasses.replace(iss12, torque_max=value)
    assert err.value.field == "maneuver.torque_max" and "\n" not in str(err.value)


def test_the_bounds_of_the_limit_are_accepted(iss12: scenario.Scenario) -> None:
    top = MAX_TORQUE_SWEEP * iss12.h_sat / iss12.duration
    dh = float(np.linalg.norm(iss12.final.momentum - iss12.initial.momentum))
    assert dataclasses.replace(iss12, torque_max=top).torque_max == top
    assert dataclasses.replace(iss12, torque_max=dh / iss12.duration).torque_max is not None
    with pytest.raises(scenario.ScenarioError, match="limits nothing"):
        dataclasses.replace(iss12, torque_max=top * (1 + 1e-12))
    with pytest.raises(scenario.ScenarioError, match="no torque history"):
        dataclasses.replace(iss12, torque_max=0.999 * dh / iss12.duration)
