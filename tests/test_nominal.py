"""Nominal solver: analytic costates, necessary conditions of optimality, bounds, convergence.

docs/method.md §5.5 asks for proof of the covector mapping (H2): stationarity at every
node, the interior adjoint rows to solver tolerance, and a match to an
analytic costate.  The checks below use formulas derived independently of
the solver (physical-unit H_u written out by hand, analytic solutions).
"""

from __future__ import annotations

import dataclasses

import casadi as ca
import numpy as np
import pytest
from ocp_cases import assert_interior_adjoint_rows, double_integrator, ocp_1d

from zpm import attitude, scenario
from zpm.nominal import ConvergenceError, Solution, model, solve
from zpm.nominal.problem import initial_slack, scaled_parameters
from zpm.nominal.transcription import Transcription, require_success


@pytest.mark.parametrize("order", [4, 10, 25])
def test_double_integrator_costates_are_exact(order: int) -> None:
    # min ∫u², x(0)=(0,0), x(1)=(1,0): u = 6 − 12t, λ1 = −24, λ2 = −12 + 24t (polynomial: exact)
    tr = Transcription(double_integrator(), order)
    t = tr.grid.times(0.0, 1.0)
    r = require_success(
        tr.solve(np.zeros(0), 1.0, np.zeros((order + 1, 2)), np.zeros((order + 1, 1)))
    )
    np.testing.assert_allclose(r.controls[:, 0], 6 - 12 * t, atol=1e-8)
    np.testing.assert_allclose(r.costates[:, 0], -24.0, atol=1e-7)
    np.testing.assert_allclose(r.costates[:, 1], -12 + 24 * t, atol=1e-7)
    assert r.cost == pytest.approx(12.0, rel=1e-10)
    # −ν_0 and +ν_N are the alternative endpoint estimates (docs/method.md §5.5)
    np.testing.assert_allclose(-r.nu_initial, r.costates[0], atol=1e-7)
    np.testing.assert_allclose(r.nu_terminal, r.costates[-1], atol=1e-7)


def test_exponential_costate_converges_spectrally() -> None:
    a, horizon = 1.5, 2.0
    # λ̇ = −aλ, u = −λ ⇒ λ = λ0 e^{−at}; x = C e^{at} + (λ0 / 2a) e^{−at} with x(0) = 1, x(T) = 0
    m = np.array([[1.0, 1.0 / (2 * a)], [np.exp(a * horizon), np.exp(-a * horizon) / (2 * a)]])
    c1, lam0 = np.linalg.solve(m, [1.0, 0.0])
    errors = []
    for order in (4, 8, 16):
        tr = Transcription(ocp_1d(a), order)
        t = tr.grid.times(0.0, horizon)
        r = require_success(
            tr.solve(np.zeros(0), horizon, np.ones((order + 1, 1)), np.zeros((order + 1, 1)))
        )
        lam_exact = lam0 * np.exp(-a * t)
        np.testing.assert_allclose(r.controls[:, 0], -r.costates[:, 0], atol=1e-9)  # H_u = 0
        errors.append(np.abs(r.costates[:, 0] - lam_exact).max() / abs(lam0))
    assert errors[-1] < 1e-8
    assert errors[1] < 1e-2 * errors[0] and errors[2] < 1e-3 * errors[1]  # faster than any power


def _physical_hu(sol: Solution, inertia: np.ndarray) -> np.ndarray:
    """∂H/∂u from the physical-unit costates, written out by hand (H1).

    Z: H = uᵀu + λᵀf + μ(hᵀh − h_max²)       → H_u = 2u − J⁻ᵀλ_ω + λ_h
    S: H = ½(uᵀu + u_a²) + λᵀf + μ(2hᵀu + a u_a)
       → H_u = u − J⁻ᵀλ_ω + λ_h + 2μh,   H_ua = u_a + λ_a + μ a
    """
    lam_w, lam_h = sol.costates[:, 0:3], sol.costates[:, 3:6]
    jinv_t = np.linalg.inv(inertia).T
    u = sol.controls[:, 0:3]
    if sol.formulation == "inequality":
        return 2 * u - lam_w @ jinv_t.T + lam_h
    mu = sol.path_multipliers[:, None]
    hu = u - lam_w @ jinv_t.T + lam_h + 2 * mu * sol.momentum
    hua = sol.controls[:, 3] + sol.costates[:, 10] + sol.path_multipliers * sol.states[:, 10]
    return np.column_stack([hu, hua])


NOMINALS = ["nominal12_z", "nominal12_s", "nominal13_z", "nominal13_s"]


@pytest.mark.parametrize("name", NOMINALS)
def test_stationarity_at_every_node_in_physical_units(
    name: str, request: pytest.FixtureRequest
) -> None:
    sol: Solution = request.getfixturevalue(name)
    sc = scenario.load(sol.scenario_name)
    hu = _physical_hu(sol, np.asarray(sc.inertia))
    torque_scale = np.abs(sol.controls).max()
    assert np.abs(hu).max() < 1e-6 * torque_scale


@pytest.mark.parametrize("name", NOMINALS)
def test_interior_adjoint_rows_hold(name: str, request: pytest.FixtureRequest) -> None:
    """(2/T) Σ_l D_kl λ_l = −H_x(x_k, u_k, λ_k, μ_k) at interior nodes (scaled units)."""
    sol: Solution = request.getfixturevalue(name)
    r = sol.nlp
    assert r is not None
    sc = scenario.load(sol.scenario_name)
    f = sol.formulation
    fns = model.model_functions(f)
    x, u = ca.SX.sym("x", model.n_states(f)), ca.SX.sym("u", model.n_controls(f))
    lam, mu = ca.SX.sym("lam", model.n_states(f)), ca.SX.sym("mu")
    p = ca.SX.sym("p", model.n_params(f))
    hx = ca.Function("hx", [x, u, lam, mu, p], [ca.gradient(fns.hamiltonian(x, u, lam, mu, p), x)])
    params = scaled_parameters(sc, f)
    # on a multi-segment mesh: each segment's interior rows, with its own (H2) values
    assert_interior_adjoint_rows(r, sol.grid, hx, params)


@pytest.mark.parametrize("name", ["nominal12_s", "nominal13_s"])
def test_hamiltonian_is_constant(name: str, request: pytest.FixtureRequest) -> None:
    """Autonomous problem, fixed final time: H is constant along the optimum.

    A sensitive test of costate convergence at the default order (it is what
    fixed 13A.1 at N = 80: at N = 56 the cost had converged but H still varied
    by 15 %).  Formulation Z is left out: its costates have corners where the
    bound becomes active, which a single polynomial resolves only slowly.
    """
    sol: Solution = request.getfixturevalue(name)
    h = sol.hamiltonian
    assert np.std(h) < 1e-2 * np.abs(h).mean()


@pytest.mark.parametrize("name", ["nominal12_z", "nominal13_z"])
def test_formulation_z_rides_on_the_bound(name: str, request: pytest.FixtureRequest) -> None:
    sol: Solution = request.getfixturevalue(name)
    assert sol.peak_momentum == pytest.approx(sol.h_max, rel=1e-6)
    mu = sol.path_multipliers
    assert mu.min() > -1e-8 * np.abs(mu).max()  # inequality multiplier is non-negative
    slack = sol.momentum_norm**2 - sol.h_max**2
    assert np.abs(mu * slack).max() < 1e-6 * np.abs(mu).max() * sol.h_max**2  # complementarity
    assert (mu > 1e-3 * mu.max()).any()


@pytest.mark.parametrize("name", ["nominal12_s", "nominal13_s"])
def test_formulation_s_stays_strictly_inside(name: str, request: pytest.FixtureRequest) -> None:
    sol: Solution = request.getfixturevalue(name)
    assert sol.peak_momentum < sol.h_max
    assert sol.peak_momentum_interpolated < sol.h_max
    # g = hᵀh − h_max² + ½a² stays 0 along the solution (from g(t0) = 0 and (S1))
    g = sol.momentum_norm**2 - sol.h_max**2 + 0.5 * sol.states[:, 10] ** 2
    assert np.abs(g).max() < 2e-3 * sol.h_max**2
    # a(t_f) is not imposed, yet it follows (docs/method.md §5.2)
    sc = scenario.load(sol.scenario_name)
    a_f = initial_slack(np.asarray(sc.final.momentum), sc.h_max)
    assert sol.states[-1, 10] == pytest.approx(float(a_f), rel=2e-3)


@pytest.mark.parametrize("name", NOMINALS)
def test_boundary_conditions_hold(name: str, request: pytest.FixtureRequest) -> None:
    sol: Solution = request.getfixturevalue(name)
    sc = scenario.load(sol.scenario_name)
    np.testing.assert_allclose(
        sol.states[0, :10], sc.initial.vector(), rtol=0, atol=1e-9 * sc.h_max
    )
    np.testing.assert_allclose(sol.omega[-1], sc.final.omega, atol=1e-9)
    np.testing.assert_allclose(sol.momentum[-1], sc.final.momentum, atol=1e-6 * sc.h_max)
    assert np.degrees(attitude.error_angle(sol.quaternion[-1], sc.final.quaternion)) < 1e-6


def test_unit_agnostic_si_equals_imperial(iss12: scenario.Scenario, nominal12_s: Solution) -> None:
    # slug·ft² → kg·m² and ft·lbf·s → N·m·s share the factor k; the solution must scale with it
    k = 1.3558179483314004
    si = dataclasses.replace(
        iss12,
        inertia=np.asarray(iss12.inertia) * k,
        h_sat=iss12.h_sat * k,
        h_max=iss12.h_max * k,
        initial=dataclasses.replace(iss12.initial, momentum=np.asarray(iss12.initial.momentum) * k),
        final=dataclasses.replace(iss12.final, momentum=np.asarray(iss12.final.momentum) * k),
    )
    s = solve(si, "slack")
    assert s.cost == pytest.approx(nominal12_s.cost * k**2, rel=1e-7)
    np.testing.assert_allclose(s.momentum, nominal12_s.momentum * k, atol=1e-6 * si.h_max)
    np.testing.assert_allclose(s.omega, nominal12_s.omega, atol=1e-12)
    lam_ratio = np.array([k**2] * 3 + [k] * 3 + [k**2] * 4 + [k])
    np.testing.assert_allclose(
        s.costates, nominal12_s.costates * lam_ratio, atol=1e-6 * np.abs(s.costates).max()
    )


@pytest.mark.parametrize("formulation", ["inequality", "slack"])
def test_default_order_is_converged_12a1(iss12: scenario.Scenario, formulation: str) -> None:
    base = solve(iss12, formulation)
    fine = solve(iss12, formulation, order=2 * iss12.nodes)
    assert abs(fine.cost / base.cost - 1) < 1e-3
    assert abs(fine.peak_momentum / base.peak_momentum - 1) < 1e-3


@pytest.mark.slow
@pytest.mark.parametrize("formulation", ["inequality", "slack"])
def test_default_order_is_converged_13a1(iss13: scenario.Scenario, formulation: str) -> None:
    base = solve(iss13, formulation)
    fine = solve(iss13, formulation, order=2 * iss13.nodes)
    assert abs(fine.cost / base.cost - 1) < 1e-3
    assert abs(fine.peak_momentum / base.peak_momentum - 1) < 1e-3


@pytest.mark.parametrize("formulation", ["inequality", "slack"])
def test_warm_start_from_perturbed_initial_state(
    iss12: scenario.Scenario, formulation: str, request: pytest.FixtureRequest
) -> None:
    nominal: Solution = request.getfixturevalue(
        f"nominal12_{'s' if formulation == 'slack' else 'z'}"
    )
    q0 = attitude.from_euler(*(iss12.initial.euler + np.radians([0.5, -0.4, 0.6])))
    perturbed = dataclasses.replace(
        iss12, initial=dataclasses.replace(iss12.initial, quaternion=q0)
    )
    cold = solve(perturbed, formulation)
    warm = solve(perturbed, formulation, warm_start=nominal)
    assert warm.cost == pytest.approx(cold.cost, rel=1e-6)
    np.testing.assert_allclose(warm.states, cold.states, atol=1e-5 * iss12.h_max)
    assert warm.iterations <= cold.iterations


def test_warm_start_on_another_grid_and_horizon(
    iss12: scenario.Scenario, nominal12_s: Solution
) -> None:
    # re-optimisation from mid-maneuver (method.md §7.4 benchmark): shorter horizon, other order
    t_c = 2000.0
    x_c = nominal12_s.state_at(t_c)[0]
    later = dataclasses.replace(
        iss12,
        t0=t_c,
        initial=scenario.BoundaryState(omega=x_c[0:3], momentum=x_c[3:6], quaternion=x_c[6:10]),
    )
    warm = solve(later, "slack", order=20, warm_start=nominal12_s)
    # Bellman: the tail of the optimum is optimal; the re-solve retraces the nominal
    np.testing.assert_allclose(
        warm.states[:, 3:6], nominal12_s.state_at(warm.times)[:, 3:6], atol=2e-3 * iss12.h_max
    )


def test_warm_start_of_other_formulation_is_rejected(
    iss12: scenario.Scenario, nominal12_z: Solution
) -> None:
    with pytest.raises(ValueError, match="formulation"):
        solve(iss12, "slack", warm_start=nominal12_z)


def test_non_convergence_raises() -> None:
    # double integrator that must reach x = 1 while |x| ≤ 0.1: infeasible
    base = double_integrator()
    x, u, p = ca.SX.sym("x", 2), ca.SX.sym("u", 1), ca.SX.sym("p", 0)
    ocp = dataclasses.replace(
        base,
        path=ca.Function("g", [x, u, p], [x[0] ** 2]),
        path_lower=(-np.inf,),
        path_upper=(0.01,),
    )
    tr = Transcription(ocp, 8)
    r = tr.solve(np.zeros(0), 1.0, np.zeros((9, 2)), np.zeros((9, 1)))
    assert not r.success
    with pytest.raises(ConvergenceError) as err:
        require_success(r)
    assert err.value.status == r.status and "did not converge" in str(err.value)


def test_unknown_formulation_rejected(iss12: scenario.Scenario) -> None:
    with pytest.raises(ValueError, match="formulation"):
        solve(iss12, "lqr")


def test_solution_json_round_trip(tmp_path, nominal12_s: Solution) -> None:  # type: ignore[no-untyped-def]
    path = tmp_path / "nominal.json"
    nominal12_s.save(path)
    back = Solution.load(path)
    np.testing.assert_array_equal(back.states, nominal12_s.states)
    np.testing.assert_array_equal(back.costates, nominal12_s.costates)
    t = np.linspace(back.t0, back.tf, 7)
    np.testing.assert_allclose(back.state_at(t), nominal12_s.state_at(t), rtol=1e-14)


def test_interpolation_outside_horizon_rejected(nominal12_z: Solution) -> None:
    with pytest.raises(ValueError, match="outside"):
        nominal12_z.state_at(nominal12_z.tf + 10.0)
