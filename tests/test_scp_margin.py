"""The cap's margin from the estimate's uncertainty (docs/method.md §12.5)."""

from __future__ import annotations

import numpy as np
import pytest

from zpm import scenario
from zpm.correction.estimate import ModelError
from zpm.correction.scp import ScpPlanner, ScpSettings
from zpm.correction.scp_problem import capped_b0
from zpm.correction.uncertainty import momentum_margin, momentum_sensitivity
from zpm.nominal.solution import Solution

T_C = 1000.0


def _estimate(bias_std: float, momentum_std: float, inertia_std: float = 0.0) -> ModelError:
    cov = np.diag(np.concatenate([np.full(6, inertia_std**2), np.full(3, bias_std**2)]))
    return ModelError(
        np.zeros((1, 3, 3)), np.zeros((1, 3)), 10, np.ones(1), np.ones(1, dtype=bool),
        cov[None], None, momentum_std,
    )  # fmt: skip


@pytest.fixture(scope="module")
def planner(iss12: scenario.Scenario, nominal12_s: Solution) -> ScpPlanner:
    pl = ScpPlanner(nominal12_s, iss12, ScpSettings(time_budget_s=None))
    pl.prepare([T_C])
    return pl


def test_no_uncertainty_no_margin_and_the_same_plan(planner: ScpPlanner) -> None:
    grid = planner._grid(T_C)
    assert grid.sensitivity is not None
    lsq = ModelError.zero(1)  # least squares: no covariance, no telemetry σ
    assert not np.any(momentum_margin(lsq, grid.sensitivity))
    assert not np.any(momentum_margin(None, grid.sensitivity))
    assert capped_b0(grid, planner.bounded, planner.h_cap, np.zeros(3)) is grid.b0
    x = grid.x_start[:10].copy()
    x[0] += 2e-5  # a rate error to correct
    a = planner.plan(T_C, x)
    b = planner.plan(T_C, x, error=lsq)
    assert a.margin == 0.0 and b.margin == 0.0
    assert np.array_equal(a.z, b.z) and a.planned_peak == b.planned_peak


def test_a_bias_sigma_lowers_the_cap_as_its_momentum_grows(planner: ScpPlanner) -> None:
    grid = planner._grid(T_C)
    assert grid.sensitivity is not None
    sigma_tau, sigma_h = 0.3, 10.0
    margin = momentum_margin(_estimate(sigma_tau, sigma_h), grid.sensitivity)
    # bias only: e = −(t − t_c) δτ exactly, so 2 sqrt(3 σ_h² + 3 σ_τ² Δt²), Δt ≤ the horizon
    nc = grid.k - 1
    t_mid_free = grid.sensitivity[nc:, 0, 6]  # −Δt of the points between the nodes
    dt = np.concatenate([np.minimum(grid.base.times[1:] - T_C, 1000.0), -t_mid_free])
    expected = 2.0 * np.sqrt(3.0 * sigma_h**2 + 3.0 * sigma_tau**2 * dt**2)
    assert np.allclose(margin, expected, rtol=1e-12)
    assert margin.max() == pytest.approx(2.0 * np.sqrt(300.0 + 3 * 0.09 * 1000.0**2))
    b0 = capped_b0(grid, planner.bounded, planner.h_cap, margin)
    sc = planner.bounded.scales
    caps = b0[grid.offsets["cap"] : grid.offsets["cap"] + 4 * nc : 4] * sc.momentum
    assert np.allclose(caps, planner.h_cap - margin[:nc])
    assert np.all(caps < planner.h_cap)
    # a plan with the uncertainty reports its margin and keeps under the lowered cap
    x = grid.x_start[:10].copy()
    x[0] += 2e-5
    plan = planner.plan(T_C, x, error=_estimate(sigma_tau, sigma_h))
    assert plan.margin == pytest.approx(margin.max())
    assert plan.node_momentum is not None
    assert np.all(plan.node_momentum[1:] <= caps + 1e-6 * planner.h_sat)


def test_the_cap_never_drops_below_the_soft_bound(planner: ScpPlanner) -> None:
    grid = planner._grid(T_C)
    assert grid.sensitivity is not None
    margin = momentum_margin(_estimate(5.0, 0.0), grid.sensitivity)  # 5 ft·lbf: wild
    b0 = capped_b0(grid, planner.bounded, planner.h_cap, margin)
    sc = planner.bounded.scales
    nc = grid.k - 1
    caps = b0[grid.offsets["cap"] : grid.offsets["cap"] + 4 * nc : 4] * sc.momentum
    assert caps.min() == pytest.approx(planner.bounded.h_bound)


def test_the_sensitivity_is_the_window_regressor(
    iss12: scenario.Scenario, nominal12_s: Solution
) -> None:
    from zpm.correction.estimate import Accumulator

    ts = np.linspace(1000.0, 1500.0, 51)
    xs = nominal12_s.state_at(ts)[:, :10]
    phi = momentum_sensitivity(ts, xs, iss12.orbit_rate)
    acc = Accumulator(iss12.inertia, iss12.orbit_rate, 1)
    acc.start(ts[0], xs[0])
    acc.add_samples(ts, xs)
    acc.close(ts[-1], xs[-1])
    scale = np.concatenate([np.full(6, acc.j_ref), np.full(3, acc.j_ref * iss12.orbit_rate**2)])
    # the accumulator's normal matrix of one window is (Φ s)ᵀ (Φ s)
    expected = (phi[-1] * scale).T @ (phi[-1] * scale)
    assert np.allclose(acc.normal[0], expected, rtol=1e-10, atol=1e-12 * np.abs(expected).max())


def test_before_the_first_window_only_the_telemetry_counts(planner: ScpPlanner) -> None:
    """The batched plant asks for an estimate at t0 too: no window, the prior's covariance."""
    grid = planner._grid(T_C)
    assert grid.sensitivity is not None
    prior = _estimate(1.0, 10.0)
    prior = ModelError(
        prior.delta_inertia, prior.bias_torque, 0, prior.condition, np.zeros(1, dtype=bool),
        prior.covariance, None, 10.0,
    )  # fmt: skip
    margin = momentum_margin(prior, grid.sensitivity)
    assert np.allclose(margin, 2.0 * np.sqrt(3.0) * 10.0)
