"""Multi-segment (hp) LGL transcription: mesh, costates on each segment and at junctions.

The junction covector map (H2m) of :class:`zpm.nominal.transcription.Transcription`
and the junction adjoint identity (J2) are derived in ``docs/nominal.md``; the
checks here use the same independent formulas as ``tests/test_nominal.py``
(hand-written physical H_u, analytic costates) on each segment and at the
junctions, plus the mesh's own algebra and the ``Solution`` interface the
corrections rely on.
"""

from __future__ import annotations

import dataclasses
import json
import subprocess

import casadi as ca
import numpy as np
import pytest
from helpers import zpm_here
from ocp_cases import assert_interior_adjoint_rows, double_integrator, ocp_1d

from zpm import scenario
from zpm.lgl import Mesh, lgl, mesh, to_tau
from zpm.nominal import Solution, model, solve
from zpm.nominal.problem import scaled_parameters
from zpm.nominal.transcription import Transcription, require_success

MESH12 = mesh([10, 8, 10], [0.3, 0.65])  # uneven on purpose: orders and lengths differ


# ---------------------------------------------------------------------------
# the mesh


def test_one_segment_mesh_is_the_lgl_grid_bit_for_bit() -> None:
    m, g = mesh(17), lgl(17)
    np.testing.assert_array_equal(m.times(3.0, 40.0), g.times(3.0, 40.0))
    np.testing.assert_array_equal(m.weights(3.0, 40.0), (37.0 / 2.0) * np.asarray(g.weights))
    t = np.linspace(3.0, 40.0, 23)
    np.testing.assert_array_equal(
        m.interpolation_matrix(t, 3.0, 40.0), g.interpolation_matrix(to_tau(t, 3.0, 40.0))
    )


def test_mesh_nodes_weights_and_interpolation_are_piecewise_lgl() -> None:
    m = MESH12
    t_a, t_b = 2.0, 12.0
    t = m.times(t_a, t_b)
    assert t.size == m.size == 10 + 8 + 10 + 1
    assert np.all(np.diff(t) > 0.0)  # a junction appears once
    b = m.bounds(t_a, t_b)
    np.testing.assert_allclose(b, [2.0, 5.0, 8.5, 12.0])
    for s, n in enumerate(m.orders):
        np.testing.assert_allclose(t[m.indices(s)], lgl(n).times(b[s], b[s + 1]), rtol=1e-15)
    # the composite quadrature integrates any piecewise polynomial of degree 2 N_s - 1 exactly
    w = m.weights(t_a, t_b)
    assert w.sum() == pytest.approx(t_b - t_a, rel=1e-14)
    assert w @ (t**15) == pytest.approx((t_b**16 - t_a**16) / 16.0, rel=1e-12)
    # interpolation: a piecewise polynomial of each segment's degree is reproduced; rows sum to 1
    kink = np.where(t < b[1], (t - b[1]) ** 2, -((t - b[1]) ** 3))
    at = np.linspace(t_a, t_b, 41)
    p_mat = m.interpolation_matrix(at, t_a, t_b)
    expect = np.where(at < b[1], (at - b[1]) ** 2, -((at - b[1]) ** 3))
    np.testing.assert_allclose(p_mat @ kink, expect, atol=1e-12)
    np.testing.assert_allclose(p_mat.sum(axis=1), 1.0, atol=1e-13)
    # at a node the row is the unit row (the junction included)
    np.testing.assert_allclose(m.interpolation_matrix(t, t_a, t_b), np.eye(m.size), atol=1e-13)


@pytest.mark.parametrize(
    ("orders", "breakpoints", "message"),
    [
        ([10, 1], None, "order"),
        ([10, 10], [0.5, 0.6], "breakpoints"),
        ([10, 10], [1.0], "increase"),
        ([10, 10, 10], [0.6, 0.4], "increase"),
        ([10.5, 10], None, "integers"),
    ],
)
def test_bad_meshes_are_refused(
    orders: list[float], breakpoints: list[float] | None, message: str
) -> None:
    with pytest.raises((ValueError, TypeError), match=message):
        mesh(orders, breakpoints)  # type: ignore[arg-type]


# ---------------------------------------------------------------------------
# analytic costates on a mesh


def test_double_integrator_costates_are_exact_on_every_segment_and_junction() -> None:
    # u = 6 − 12t, λ1 = −24, λ2 = −12 + 24t: polynomial, so exact on any mesh
    m = mesh([3, 6, 4], [0.2, 0.7])
    tr = Transcription(double_integrator(), m)
    t = m.times(0.0, 1.0)
    r = require_success(tr.solve(np.zeros(0), 1.0, np.zeros((m.size, 2)), np.zeros((m.size, 1))))
    np.testing.assert_allclose(r.controls[:, 0], 6 - 12 * t, atol=1e-9)
    np.testing.assert_allclose(r.costates[:, 0], -24.0, atol=1e-8)
    np.testing.assert_allclose(r.costates[:, 1], -12 + 24 * t, atol=1e-8)
    assert r.cost == pytest.approx(12.0, rel=1e-10)
    for s, lam_s in enumerate(r.segment_costates):  # each segment's own (H2) values
        np.testing.assert_allclose(lam_s[:, 1], -12 + 24 * t[m.indices(s)], atol=1e-8)
    np.testing.assert_allclose(-r.nu_initial, r.costates[0], atol=1e-8)
    np.testing.assert_allclose(r.nu_terminal, r.costates[-1], atol=1e-8)


def test_exponential_costate_on_a_mesh_converges_and_stationarity_holds_at_junctions() -> None:
    a, horizon = 1.5, 2.0
    mat = np.array([[1.0, 1.0 / (2 * a)], [np.exp(a * horizon), np.exp(-a * horizon) / (2 * a)]])
    _, lam0 = np.linalg.solve(mat, [1.0, 0.0])
    errors = []
    for order in (3, 5, 8):  # p-refinement of a three-segment mesh
        m = mesh([order] * 3, [0.25, 0.6])
        tr = Transcription(ocp_1d(a), m)
        t = m.times(0.0, horizon)
        r = require_success(
            tr.solve(np.zeros(0), horizon, np.ones((m.size, 1)), np.zeros((m.size, 1)))
        )
        np.testing.assert_allclose(r.controls[:, 0], -r.costates[:, 0], atol=1e-9)  # H_u = 0
        errors.append(np.abs(r.costates[:, 0] - lam0 * np.exp(-a * t)).max() / abs(lam0))
    assert errors[-1] < 1e-7
    assert errors[1] < 1e-2 * errors[0] and errors[2] < 1e-3 * errors[1]


# ---------------------------------------------------------------------------
# the ZPM problems on a mesh


@pytest.fixture(scope="module")
def iss12_mesh(iss12: scenario.Scenario) -> scenario.Scenario:
    return dataclasses.replace(iss12, segments=MESH12.orders, breakpoints=MESH12.breaks[1:-1])


@pytest.fixture(scope="module", params=["inequality", "slack"])
def meshed(request: pytest.FixtureRequest, iss12_mesh: scenario.Scenario) -> Solution:
    return solve(iss12_mesh, request.param)


def test_scenario_mesh_is_solved_on_that_mesh(meshed: Solution) -> None:
    assert meshed.segments == 3 and meshed.grid == MESH12
    assert meshed.order == 28 and meshed.times.shape == (29,)
    assert meshed.states.shape[0] == meshed.controls.shape[0] == meshed.costates.shape[0] == 29


def test_stationarity_at_every_node_and_junction(
    meshed: Solution, iss12: scenario.Scenario
) -> None:
    # the same hand-written physical-unit H_u as tests/test_nominal.py (H1)
    lam_w, lam_h = meshed.costates[:, 0:3], meshed.costates[:, 3:6]
    jinv = np.linalg.inv(np.asarray(iss12.inertia))
    u = meshed.controls[:, 0:3]
    if meshed.formulation == "inequality":
        hu = 2 * u - lam_w @ jinv + lam_h
    else:
        mu = meshed.path_multipliers[:, None]
        hu = np.column_stack(
            [
                u - lam_w @ jinv + lam_h + 2 * mu * meshed.momentum,
                meshed.controls[:, 3]
                + meshed.costates[:, 10]
                + meshed.path_multipliers * meshed.states[:, 10],
            ]
        )
    assert np.abs(hu).max() < 1e-6 * np.abs(meshed.controls).max()
    junctions = [MESH12.offsets[1], MESH12.offsets[2]]
    assert np.abs(hu[junctions]).max() < 1e-6 * np.abs(meshed.controls).max()


def _hx(formulation: str) -> ca.Function:
    fns = model.model_functions(formulation)
    x, u = (
        ca.SX.sym("x", model.n_states(formulation)),
        ca.SX.sym("u", model.n_controls(formulation)),
    )
    lam, mu = ca.SX.sym("lam", model.n_states(formulation)), ca.SX.sym("mu")
    p = ca.SX.sym("p", model.n_params(formulation))
    return ca.Function(
        "hx", [x, u, lam, mu, p], [ca.gradient(fns.hamiltonian(x, u, lam, mu, p), x)]
    )


def test_interior_adjoint_rows_hold_on_every_segment(
    meshed: Solution, iss12_mesh: scenario.Scenario
) -> None:
    """(2/h_s) Σ_l D_kl λ̃_l = −H_x at each segment's interior nodes (scaled units)."""
    r = meshed.nlp
    assert r is not None
    hx = _hx(meshed.formulation)
    params = scaled_parameters(iss12_mesh, meshed.formulation)
    for s in range(len(MESH12.orders)):
        idx = MESH12.indices(s)
        np.testing.assert_allclose(  # (H2) itself
            r.segment_costates[s][1:-1], r.costates[idx[1:-1]], rtol=1e-13
        )
    assert_interior_adjoint_rows(r, MESH12, hx, params)


def test_junction_adjoint_identity_holds(meshed: Solution, iss12_mesh: scenario.Scenario) -> None:
    """(J2) at every junction: a λ̇⁻ + b λ̇⁺ + (a + b) H_x(λ_J) = λ̃_N⁽ᵏ⁾ − λ̃_0⁽ᵏ⁺¹⁾."""
    r = meshed.nlp
    assert r is not None
    hx = _hx(meshed.formulation)
    params = scaled_parameters(iss12_mesh, meshed.formulation)
    b = MESH12.bounds(0.0, r.duration)
    for s in range(MESH12.segments - 1):
        left, right = r.segment_costates[s], r.segment_costates[s + 1]
        n_l, n_r = MESH12.orders[s], MESH12.orders[s + 1]
        h_l, h_r = b[s + 1] - b[s], b[s + 2] - b[s + 1]
        a_w = h_l / 2.0 * lgl(n_l).weights[-1]
        b_w = h_r / 2.0 * lgl(n_r).weights[0]
        # the junction costate is the quadrature-weighted mean of the one-sided values (H2m)
        j = MESH12.offsets[s + 1]
        np.testing.assert_allclose(
            r.costates[j], (a_w * left[-1] + b_w * right[0]) / (a_w + b_w), rtol=1e-12, atol=0
        )
        dl = (2.0 / h_l) * (np.asarray(lgl(n_l).diff)[-1] @ left)
        dr = (2.0 / h_r) * (np.asarray(lgl(n_r).diff)[0] @ right)
        h_x = np.asarray(
            hx(r.states[j], r.controls[j], r.costates[j], r.path_multipliers[j], params)
        ).ravel()
        lhs = a_w * dl + b_w * dr + (a_w + b_w) * h_x
        jump = left[-1] - right[0]
        scale = np.abs(a_w * dl).max() + np.abs(jump).max()
        assert np.abs(lhs - jump).max() < 1e-6 * scale


def test_mesh_solution_converges_to_the_single_segment_design(
    meshed: Solution, request: pytest.FixtureRequest
) -> None:
    single: Solution = request.getfixturevalue(
        f"nominal12_{'s' if meshed.formulation == 'slack' else 'z'}"
    )
    assert meshed.cost == pytest.approx(single.cost, rel=2e-3)
    assert meshed.peak_momentum == pytest.approx(single.peak_momentum, rel=2e-3)


def test_one_segment_mesh_solves_bit_for_bit_like_the_order(iss12: scenario.Scenario) -> None:
    a = solve(iss12, "slack", order=iss12.nodes)
    b = solve(iss12, "slack", mesh=mesh(iss12.nodes))
    for name in ("states", "controls", "costates", "path_multipliers", "times"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert a.cost == b.cost and b.mesh is None


def test_solution_interface_works_on_the_piecewise_mesh(meshed: Solution, tmp_path) -> None:  # type: ignore[no-untyped-def]
    t = np.linspace(meshed.t0, meshed.tf, 57)
    p_mat = meshed.interpolation_matrix(t)
    assert p_mat.shape == (57, meshed.times.size)
    np.testing.assert_allclose(meshed.state_at(meshed.times), meshed.states, atol=1e-9 * 1e4)
    np.testing.assert_allclose(meshed.control_at(t), p_mat @ meshed.controls, rtol=1e-14)
    # the composite quadrature of the torque is the effort; Z's cost is that integral
    if meshed.formulation == "inequality":
        assert meshed.effort == pytest.approx(meshed.cost, rel=1e-10)
    path = tmp_path / "nominal.json"
    meshed.save(path)
    back = Solution.load(path)
    assert back.grid == meshed.grid
    np.testing.assert_array_equal(back.states, meshed.states)
    np.testing.assert_allclose(back.state_at(t), meshed.state_at(t), rtol=1e-14)
    assert back.effort == meshed.effort


def test_warm_start_from_a_mesh_onto_another_mesh(
    meshed: Solution, iss12_mesh: scenario.Scenario
) -> None:
    cold = solve(iss12_mesh, meshed.formulation, mesh=mesh([9, 9, 9]))
    warm = solve(iss12_mesh, meshed.formulation, mesh=mesh([9, 9, 9]), warm_start=meshed)
    assert warm.cost == pytest.approx(cold.cost, rel=1e-6)
    assert warm.iterations <= cold.iterations


def test_order_and_mesh_are_exclusive(iss12: scenario.Scenario) -> None:
    with pytest.raises(ValueError, match="either order or mesh"):
        solve(iss12, "inequality", order=10, mesh=MESH12)


def test_mesh_type() -> None:
    assert isinstance(MESH12, Mesh) and MESH12.offsets == (0, 10, 18)


def test_mesh_convergence_reports_both_meshes(iss12: scenario.Scenario) -> None:
    from zpm.nominal.convergence import mesh_convergence, refined

    assert refined(MESH12).orders == (15, 12, 15) and refined(MESH12).breaks == MESH12.breaks
    with pytest.raises(ValueError, match="factor"):
        refined(MESH12, 1.0)
    c = mesh_convergence(iss12, "slack")
    assert c["chosen"]["segments"] == [iss12.nodes] and c["refined"]["segments"] == [36]
    # 12A.1's default single segment is converged: cost, peak and costates barely move
    assert c["cost_change"] < 1e-4 and c["peak_momentum_change"] < 1e-4
    assert c["costate_variation"] < 0.05
    assert c["chosen"]["hamiltonian_variation"] < 1e-2
    assert c["refined"]["hamiltonian_variation"] < c["chosen"]["hamiltonian_variation"]


@pytest.mark.parametrize("law", ["noc", "mpc"])
def test_corrections_work_unchanged_on_a_multi_segment_nominal(
    iss12: scenario.Scenario, law: str
) -> None:
    """The correction code reads the nominal only through its public interface."""
    from zpm.correction.corrector import Corrector
    from zpm.plant.perturbation import perturbed_state

    single = solve(iss12, "slack", order=48)
    multi = solve(iss12, "slack", mesh=mesh([24, 24]))
    x = perturbed_state(iss12.initial.vector(), np.radians([0.5, -0.4, 0.6]))
    t = np.linspace(iss12.t0, iss12.tf, 49)
    a = Corrector(single, iss12, law, solver="fast").correct(0.0, x)
    b = Corrector(multi, iss12, law, solver="fast").correct(0.0, x)
    change = np.abs(a.state_at(t)[:, 3:6] - single.state_at(t)[:, 3:6]).max()
    # measured 5.3e-5 (NOC, costates enter) and 4.2e-5 (MPC) of the correction itself;
    # without the segments' non-collocated coefficient NOC differed by 1.1e-3
    assert np.abs(a.state_at(t)[:, 3:6] - b.state_at(t)[:, 3:6]).max() < 5e-4 * change


@pytest.mark.parametrize(
    ("solver_toml", "field", "words"),
    [
        ("segments = [10, 3]", "solver.segments", "outside"),
        ("segments = [10, 10.0]", "solver.segments", "integer"),
        ("segments = []", "solver.segments", "non-empty"),
        ("segments = [150, 60]", "solver.segments", "add up"),
        ("segments = [10, 10]\nbreakpoints = [0.5, 0.7]", "solver.breakpoints", "entries"),
        ("segments = [10, 10]\nbreakpoints = [1.5]", "solver.breakpoints", "increase"),
        ("breakpoints = [0.5]", "solver.breakpoints", "needs solver.segments"),
    ],
)
def test_bad_mesh_keys_are_refused_with_one_line(
    iss12: scenario.Scenario, solver_toml: str, field: str, words: str
) -> None:
    text = scenario.to_toml(iss12).replace("[solver]\n", f"[solver]\n{solver_toml}\n")
    with pytest.raises(scenario.ScenarioError) as err:
        scenario.loads(text)
    assert err.value.field == field and words in str(err.value)
    assert "\n" not in str(err.value) and "fix:" in str(err.value)


def test_cli_solves_the_scenario_mesh_and_flies_the_saved_nominal(
    iss12: scenario.Scenario, tmp_path
) -> None:  # type: ignore[no-untyped-def]
    meshed = dataclasses.replace(iss12, name="meshed", segments=(12, 12, 12))
    path = tmp_path / "meshed.toml"
    path.write_text(scenario.to_toml(meshed))

    def zpm(*args: str) -> subprocess.CompletedProcess[str]:
        return zpm_here(*args, cwd=tmp_path)  # the mesh rule is the library's: in-process

    out = tmp_path / "nom"
    proc = zpm("solve", str(path), "--formulation", "slack", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    assert "3 LGL segments of orders [12, 12, 12] (37 nodes)" in proc.stderr
    data = json.loads((out / "nominal.json").read_text())
    assert data["segments"] == [12, 12, 12] and data["order"] == 36 and len(data["times"]) == 37
    assert data["effort"] > 0.0
    proc = zpm("simulate", str(path), "--nominal", str(out), "--out", str(tmp_path / "fly"))
    assert proc.returncode == 0, proc.stderr
