"""The command-level design, formulation ``"commands"`` (docs/method.md §13).

One design of 12A.1 at 90-s commands (the flight's spacing) serves every test: the PD loop
of the NLP against the plant, the zero-order-hold segment boundaries, the necessary
conditions (stationarity in every command, the interior adjoint rows), the design against
its own flight, and the command table's round trip.
"""

from __future__ import annotations

import json
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
from helpers import zpm_here

import zpm
from zpm import scenario
from zpm.command_reading import read_table
from zpm.command_table import CommandTable, fly_table, nominal_table, write_tables
from zpm.control import command_times, pd_torque
from zpm.lgl import lgl
from zpm.nominal import commands
from zpm.nominal.command_nlp import N_MODEL, between_matrix, command_nlp, loop_function
from zpm.nominal.scaling import scales_for
from zpm.plant.loop import loop_derivative, loop_parameters
from zpm.validation import ValidationError

INTERVAL = 90.0


@pytest.fixture(scope="module")
def s12() -> scenario.Scenario:
    return scenario.load("iss-12a1-yaw90")


@pytest.fixture(scope="module")
def design(s12: scenario.Scenario) -> commands.CommandSolution:
    sol = zpm.solve(s12, formulation="commands", command_interval=INTERVAL)
    assert isinstance(sol, commands.CommandSolution)
    return sol


def test_loop_function_is_the_plants_pd_loop(s12: scenario.Scenario) -> None:
    """The NLP's closed loop (scaled, CasADi) against the plant's (physical, NumPy)."""
    rng = np.random.default_rng(3)
    x = s12.initial.vector()[None, :].repeat(5, axis=0)
    x[:, 0:3] += rng.normal(0.0, 2e-4, (5, 3))
    x[:, 3:6] += rng.normal(0.0, 2000.0, (5, 3))
    q_c = zpm.attitude.normalize(x[:, 6:10] + rng.normal(0.0, 0.02, (5, 4)))
    w_c = x[:, 0:3] + rng.normal(0.0, 1e-4, (5, 3))
    f, u, qe0 = commands.loop_outputs(s12, x, q_c, w_c)
    j = np.asarray(s12.inertia)
    prm = loop_parameters(j, j, s12.kp, s12.kd, s12.orbit_rate, s12.h_sat, np.zeros(3), None)
    for k in range(5):
        dx, _ = loop_derivative(tuple(x[k]), tuple(q_c[k]), tuple(w_c[k]), prm)
        np.testing.assert_allclose(f[k], dx, rtol=1e-12, atol=1e-15 * np.abs(dx).max())
        u_plant = pd_torque(x[k, 6:10], x[k, 0:3], q_c[k], w_c[k], j, s12.kp, s12.kd)
        np.testing.assert_allclose(u[k], u_plant, rtol=1e-12, atol=1e-12)
    assert np.all(qe0 > 0.0)


def test_segment_boundaries_are_the_command_times(
    s12: scenario.Scenario, design: commands.CommandSolution
) -> None:
    """Zero-order hold: a segment boundary at every command time, one command per
    segment, the torque jumping there by exactly the change of command."""
    tc = command_times(s12.t0, s12.tf, INTERVAL)
    bounds = design.grid.bounds(s12.t0, s12.tf)
    assert design.commands is not None
    np.testing.assert_array_equal(design.commands.times, tc)
    assert np.all(np.isin(np.round(tc, 9), np.round(bounds, 9)))
    assert bounds.size == tc.size + 1  # one segment per command (the last one 60 s)
    assert bounds[-1] - bounds[-2] == pytest.approx(s12.tf - tc[-1])
    u_seg = design.segment_torques
    assert u_seg is not None
    j = np.asarray(s12.inertia)
    junction = design.states[np.asarray(design.grid.offsets[1:])]
    cmd = design.commands
    left = pd_torque(junction[:, 6:10], junction[:, 0:3], cmd.quaternions[:-1], cmd.rates[:-1],
                     j, s12.kp, s12.kd)  # fmt: skip
    right = pd_torque(junction[:, 6:10], junction[:, 0:3], cmd.quaternions[1:], cmd.rates[1:],
                      j, s12.kp, s12.kd)  # fmt: skip
    np.testing.assert_allclose(u_seg[:-1, -1], left, atol=1e-9 * np.abs(left).max())
    np.testing.assert_allclose(u_seg[1:, 0], right, atol=1e-9 * np.abs(right).max())
    assert np.abs(left - right).max() > 1.0  # ft*lbf: the hold makes the torque jump
    # control_at: the command in force, the new one at a command time
    np.testing.assert_allclose(design.control_at(tc[1:]), right, rtol=1e-6, atol=1e-6)


def test_design_is_its_own_flight(s12: scenario.Scenario, design: commands.CommandSolution) -> None:
    """Flown at 90 s (and at 10 s, a divisor: the same commands), the plan is the flight."""
    err = commands.flight_agreement(s12, design)
    assert err[0:3].max() < 1e-8  # rad/s
    assert err[3:6].max() < 0.2  # ft*lbf*s (h_max 10,000; measured 0.05)
    assert err[6:10].max() < 1e-6
    for interval in (INTERVAL, 10.0):
        flown = commands.fly_design(s12, design, interval)
        assert flown.peak_momentum <= 1.005 * s12.h_max
        assert flown.attitude_error_deg <= 0.005
        assert flown.rate_error_mdeg_s <= 0.3
    assert design.momentum_norm.max() <= (1 + 1e-5) * s12.h_max
    assert commands.violations(s12, design) == []


def _hamiltonian_derivatives() -> ca.Function:
    """``(H_x, H_c)`` of ``H = |û|² + λᵀ f + μ (|ĥ|² − ĥ_max²)``, scaled (one node)."""
    x = ca.SX.sym("x", 10)
    c = ca.SX.sym("c", 3)
    q = ca.SX.sym("q", 4)
    pm = ca.SX.sym("p", N_MODEL)
    lam = ca.SX.sym("lam", 10)
    mu = ca.SX.sym("mu")
    f, u, _ = loop_function()(x, c, q, pm)
    h = ca.sumsqr(u) + ca.dot(lam, f) + mu * (ca.sumsqr(x[3:6]) - pm[18])
    return ca.Function("dH", [x, c, q, pm, lam, mu], [ca.gradient(h, x), ca.gradient(h, c)])


def test_necessary_conditions(s12: scenario.Scenario, design: commands.CommandSolution) -> None:
    """From the segment costates (H2): ∫ H_c dt = 0 over every command interval (the
    stationarity of a held control), and the interior adjoint rows
    ``(2/h_s) Σ_l D_jl λ_l = −H_x``, H_x with the bound's terms (nodes and between)."""
    sc = scales_for(s12)
    su = sc.state("inequality")
    n = design.grid.orders[0]
    grid = lgl(n)
    w, d = np.asarray(grid.weights), np.asarray(grid.diff)
    half = 0.5 * np.diff(design.grid.bounds(s12.t0, s12.tf)) * sc.orbit_rate
    cmd = design.commands
    assert cmd is not None and design.segment_costates is not None and design.duals is not None
    lam_seg = design.segment_costates / sc.costate("inequality")
    c_hat = (s12.kd / sc.orbit_rate) * cmd.rates / sc.rate
    pm = commands.model_parameters(s12)
    dh = _hamiltonian_derivatives()
    layout = commands.Layout(len(cmd), 1, n, False, False)
    nlp = command_nlp(layout)
    m_rows = design.duals[0][nlp.rows.momentum]
    k_nodes = design.times.size
    m_node, m_between = m_rows[:k_nodes], m_rows[k_nodes:].reshape(len(cmd), -1)
    b_mat = between_matrix(n)
    assert design.primal is not None
    xi = layout.unpack(design.primal)[2]
    worst_c, worst_x = 0.0, 0.0
    for s in range(len(cmd)):
        idx = design.grid.indices(s)
        x_hat = design.states[idx] / su
        g_c = np.zeros(3)
        hx = np.zeros((n + 1, 10))
        for j in range(n + 1):
            mu = m_node[idx[j]] / (half[s] * w[j]) if 0 < j < n else 0.0
            gx, gc = dh(x_hat[j], c_hat[s], cmd.quaternions[s], pm, lam_seg[s, j], mu)
            g_c += half[s] * w[j] * np.asarray(gc).ravel()
            hx[j] = np.asarray(gx).ravel()
        worst_c = max(worst_c, float(np.abs(g_c).max()))
        # the bound between the nodes: M_e ∂|h_e|²/∂x_j, h_e = Σ_j B_ej h_j + ℓ_e ξ_h
        h_e = b_mat[:, :-1] @ x_hat[:, 3:6] + np.outer(b_mat[:, -1], xi[s, 3:6])
        extra = 2.0 * (b_mat[:, :-1].T @ (m_between[s][:, None] * h_e))  # (N+1, 3)
        rows = d @ lam_seg[s] / half[s] + hx
        rows[:, 3:6] += extra / (half[s] * w[:, None])
        scale = np.abs(hx[1:-1]).max()
        worst_x = max(worst_x, float(np.abs(rows[1:-1]).max() / scale))
    assert worst_c < 1e-10  # measured 4e-15 (scaled cost units)
    assert worst_x < 1e-9  # measured 2e-12 relative to |H_x|


def test_command_table_round_trip(
    tmp_path: Path, s12: scenario.Scenario, design: commands.CommandSolution
) -> None:
    """solve → commands.csv / commands.json → read back → flown: the design's own flight."""
    import dataclasses

    s90 = dataclasses.replace(s12, command_interval=INTERVAL)
    table = nominal_table(design, s90)
    assert len(table) == 67
    out = tmp_path
    write_tables(out, s90, table)
    direct = commands.fly_design(s12, design)
    for name in ("commands.csv", "commands.json"):
        back = read_table(out / name, s12)
        np.testing.assert_array_equal(back.times, table.times)
        flown = fly_table(s12, CommandTable(back.times, back.quaternions, back.rates, None))
        assert abs(flown.peak_momentum - direct.peak_momentum) <= 1e-9 * s12.h_max
        assert abs(flown.attitude_error_deg - direct.attitude_error_deg) <= 1e-9
        assert abs(flown.rate_error_mdeg_s - direct.rate_error_mdeg_s) <= 1e-9


def test_warm_start_and_bad_arguments(
    s12: scenario.Scenario, design: commands.CommandSolution
) -> None:
    warm = zpm.solve(s12, formulation="commands", command_interval=INTERVAL, warm_start=design)
    assert warm.iterations <= 3
    assert warm.effort == pytest.approx(design.effort, rel=1e-8)
    with pytest.raises(ValidationError, match="^warm_start: a command design of another"):
        zpm.solve(s12, formulation="commands", command_interval=120.0, warm_start=design)
    with pytest.raises(ValidationError, match="^command_interval: applies to formulation"):
        zpm.solve(s12, command_interval=INTERVAL)
    with pytest.raises(ValidationError, match="^command_interval: must be in"):
        zpm.solve(s12, formulation="commands", command_interval=-1.0)
    with pytest.raises(ValidationError, match="^order: must be an integer LGL order per command"):
        zpm.solve(s12, formulation="commands", order=1)
    with pytest.raises(ValidationError, match="^mesh: not used by formulation 'commands'"):
        zpm.solve(s12, formulation="commands", mesh=zpm.lgl.mesh([4, 4]))
    # the library call below zpm.solve is given its torque-level guess, or refuses
    with pytest.raises(ValidationError, match="^nominal: a command design without a warm_start"):
        commands.solve_commands(s12, INTERVAL)


def test_cli_solve_then_simulate_the_table(
    tmp_path: Path, s12: scenario.Scenario, design: commands.CommandSolution
) -> None:
    """``zpm solve --formulation commands`` → commands.csv → ``zpm simulate --commands``:
    the flight reported is the design's own (peak and final errors to 1e-9)."""
    out = tmp_path / "design"
    proc = zpm_here(
        "solve", s12.name, "--formulation", "commands", "--command-interval", "90",
        "--out", out, cwd=tmp_path,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert "formulation commands, 90-s commands" in proc.stderr
    proc = zpm_here(
        "simulate", s12.name, "--commands", out / "commands.csv", "--out", tmp_path / "flight",
        cwd=tmp_path,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    flown = json.loads((tmp_path / "flight" / "simulation.json").read_text())
    direct = commands.fly_design(s12, design)
    assert abs(flown["peak_momentum"] - direct.peak_momentum) <= 1e-9 * s12.h_max
    assert abs(flown["attitude_error_deg"] - direct.attitude_error_deg) <= 1e-9
    assert abs(flown["rate_error_mdeg_s"] - direct.rate_error_mdeg_s) <= 1e-9
    assert flown["command_interval_s"] == INTERVAL
    text = (out / "commands.csv").read_text()
    assert "the command-level design's own" in text and "feed-forward bias" not in text
    proc = zpm_here("simulate", s12.name, "--nominal", out, "--out", tmp_path / "n", cwd=tmp_path)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert "command-level design" in proc.stderr and "--commands DIR/commands.csv" in proc.stderr
    proc = zpm_here("solve", s12.name, "--command-interval", "90", "--out", tmp_path / "x",
                    cwd=tmp_path)  # fmt: skip
    assert proc.returncode == 2
    assert "--command-interval applies only with --formulation commands" in proc.stderr


def test_command_mesh_with_several_segments_per_command() -> None:
    """``sub`` equal segments per hold: every command time is still a boundary, and the
    last, shorter hold is split too."""
    grid = commands.command_mesh(0.0, 6000.0, 90.0, 4, sub=2)
    bounds = grid.bounds(0.0, 6000.0)
    tc = command_times(0.0, 6000.0, 90.0)
    assert grid.segments == 2 * tc.size
    np.testing.assert_allclose(bounds[::2][:-1], tc, rtol=0, atol=1e-9)
    np.testing.assert_allclose(bounds[-3:], [5940.0, 5970.0, 6000.0], rtol=0, atol=1e-9)
    assert grid.size == 4 * grid.segments + 1


def test_torque_limit_and_lowest_peak(
    s12: scenario.Scenario, design: commands.CommandSolution
) -> None:
    """The torque limit bounds the controller's output on both sides of every command time
    (so the plant never saturates the torque); the lowest-peak weight lowers the bound γ."""
    import dataclasses

    assert design.segment_torques is not None
    u_max = float(np.linalg.norm(design.segment_torques, axis=2).max())
    limited = dataclasses.replace(s12, torque_max=0.98 * u_max)
    sol = zpm.solve(limited, formulation="commands", command_interval=INTERVAL)
    assert isinstance(sol, commands.CommandSolution) and sol.segment_torques is not None
    u = np.linalg.norm(sol.segment_torques, axis=2)
    assert u.max() <= (1 + 1e-6) * limited.torque_max
    assert u.max() >= (1 - 1e-3) * limited.torque_max  # it binds
    flown = commands.fly_design(limited, sol)
    assert flown.peak_momentum <= 1.005 * s12.h_max
    assert flown.attitude_error_deg <= 0.005
    low = dataclasses.replace(s12, peak_weight=0.05)
    sol = zpm.solve(low, formulation="commands", command_interval=INTERVAL)
    assert sol.gamma is not None
    bound = float(np.sqrt(sol.gamma))
    assert bound < 0.9 * s12.h_max  # measured 8,344 ft*lbf*s
    assert sol.momentum_norm.max() <= (1 + 1e-5) * bound
    assert commands.fly_design(low, sol).peak_momentum <= 1.005 * bound
    assert sol.effort > design.effort  # a lower peak costs effort
