"""Real-time corrections (method.md §6–7): linearisation, NOC to first order, MPC as an LQ problem,
the three TPBVP solvers against each other, the closed loop on the §9.1 case, bad input."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from zpm import attitude, scenario
from zpm.correction import tpbvp
from zpm.correction.corrector import RESIDUAL_LIMIT, Corrector, measured_error
from zpm.correction.guidance import GuidedFlight, fly_guided, timing_stats, update_schedule
from zpm.correction.laws import CorrectionError, check_weights
from zpm.correction.linearize import linearize
from zpm.correction.reopt import Reoptimiser
from zpm.lgl import lgl
from zpm.nominal import Solution, model, solve
from zpm.nominal.problem import scaled_parameters, scales_for
from zpm.plant.perturbation import perturbed_state


@pytest.fixture(scope="module")
def fine12(iss12: scenario.Scenario) -> Solution:
    """12A.1 formulation S at N = 40: costates converged well past the cost (see NOC test)."""
    return solve(iss12, "slack", order=40)


def _reduced(x_full_scaled: np.ndarray, x_ref_scaled: np.ndarray) -> np.ndarray:
    """Reduced variation [δω, δh, δθ, δa] of a scaled full state against a reference."""
    qe = attitude.multiply(
        attitude.conjugate(x_ref_scaled[6:10]), attitude.normalize(x_full_scaled[6:10])
    )
    qe = qe if qe[0] >= 0 else -qe
    return np.concatenate(
        [
            x_full_scaled[0:6] - x_ref_scaled[0:6],
            2 * qe[1:4],
            [x_full_scaled[10] - x_ref_scaled[10]],
        ]
    )


def test_linearisation_agrees_with_nonlinear_to_first_order(
    iss12: scenario.Scenario, nominal12_s: Solution
) -> None:
    """x_nl(ε) − x_nl(0) − ε δx_lin shrinks as ε² (scaled model, 1500 s arc)."""
    sc = scales_for(iss12)
    f = model.model_functions("slack").dynamics
    p = scaled_parameters(iss12, "slack")
    t_a, t_b = 1000.0 * sc.orbit_rate, 2500.0 * sc.orbit_rate  # scaled times

    def u_nom(th: float) -> np.ndarray:
        return nominal12_s.control_at(th / sc.orbit_rate)[0] / sc.control("slack")

    rng = np.random.default_rng(5)
    dx0 = rng.normal(size=10) * np.array([0.05] * 3 + [0.01] * 3 + [0.01] * 3 + [0.01])
    du = rng.normal(size=4) * 0.002
    x_start = nominal12_s.state_at(t_a / sc.orbit_rate)[0] / sc.state("slack")

    def start(eps: float) -> np.ndarray:
        x = x_start.copy()
        x[0:6] += eps * dx0[0:6]
        x[6:10] = attitude.normalize(
            attitude.multiply(x[6:10], np.concatenate([[1.0], 0.5 * eps * dx0[6:9]]))
        )
        x[10] += eps * dx0[9]
        return x

    def nonlinear(eps: float) -> np.ndarray:
        sol = solve_ivp(
            lambda th, x: np.asarray(f(x, u_nom(th) + eps * du, p)).ravel(),
            (t_a, t_b),
            start(eps),
            rtol=1e-12,
            atol=1e-14,
        )
        return sol.y[:, -1]

    def linear_rhs(th: float, z: np.ndarray) -> np.ndarray:
        lin = linearize(nominal12_s, iss12, [th / sc.orbit_rate])
        return lin.A[0] @ z + lin.B[0] @ du

    lin_end = solve_ivp(linear_rhs, (t_a, t_b), dx0, rtol=1e-10, atol=1e-13).y[:, -1]
    base = nonlinear(0.0)
    errors = []
    for eps in (0.2, 0.1, 0.05):
        errors.append(np.linalg.norm(_reduced(nonlinear(eps), base) - eps * lin_end))
    assert 3.3 < errors[0] / errors[1] < 4.7 and 3.3 < errors[1] / errors[2] < 4.7
    assert errors[-1] < 0.05 * 0.05 * np.linalg.norm(lin_end)


@pytest.mark.parametrize("direction", [0, 1, 2])
def test_noc_matches_reoptimisation_to_first_order(
    iss12: scenario.Scenario, fine12: Solution, direction: int
) -> None:
    """docs/method.md §7.2 decisive check: halving ε divides the NOC/re-optimisation gap by ~4.

    Measured at N = 24 (the default) the ratios fall from 3.7 to 3.1 as ε
    shrinks — a first-order floor from costates that are converged less
    tightly than the cost; at N = 40 they are 4.0–4.1.
    """
    rng = np.random.default_rng(100 + direction)
    d_att = np.radians(rng.uniform(-1, 1, 3))
    d_rate = np.radians(rng.uniform(-1, 1, 3) * 1e-3)
    d_mom = rng.uniform(-1, 1, 3) * 200.0
    corrector = Corrector(fine12, iss12, "noc", solver="reference", order=48)
    t = np.linspace(iss12.t0, iss12.tf, 61)
    gaps = []
    for eps in (1.0, 0.5, 0.25):
        x = perturbed_state(iss12.initial.vector(), eps * d_att, eps * d_rate, eps * d_mom)
        start = scenario.BoundaryState(omega=x[0:3], momentum=x[3:6], quaternion=x[6:10])
        reopt = solve(
            dataclasses.replace(iss12, initial=start), "slack", order=40, warm_start=fine12
        )
        noc = corrector.correct(iss12.t0, x)
        gaps.append(np.abs(reopt.state_at(t)[:, 3:6] - noc.state_at(t)[:, 3:6]).max())
        deviation = np.abs(reopt.state_at(t)[:, 3:6] - fine12.state_at(t)[:, 3:6]).max()
        assert gaps[-1] < 0.1 * deviation  # the correction captures the change
    assert 3.6 < gaps[0] / gaps[1] < 4.4
    assert 3.6 < gaps[1] / gaps[2] < 4.4


def _direct_lq(
    corr: Corrector, t_c: float, dx0: np.ndarray, q: np.ndarray, r: np.ndarray, order: int
):  # type: ignore[no-untyped-def]
    """Independent solution of the MPC problem (M1): transcribe first (direct LGL), then solve
    the equality-constrained QP's KKT system — a different route from the indirect TPBVP."""
    nom = corr.nominal
    sc = corr.scales
    grid = lgl(order)
    times = grid.times(t_c, nom.tf)
    lin = linearize(nom, corr.scenario, times)
    k, n, m = times.size, 10, 4
    half_t = 0.5 * (nom.tf - t_c) / sc.time
    w = np.asarray(grid.weights)
    nv = k * (n + m)
    hess = np.zeros((nv, nv))
    for j in range(k):
        xs = slice(j * n, (j + 1) * n)
        us = slice(k * n + j * m, k * n + (j + 1) * m)
        hess[xs, xs] = half_t * w[j] * q
        hess[us, us] = half_t * w[j] * r
    rows = []
    d = np.asarray(grid.diff)
    for j in range(k):  # defects Σ D δx − h (A δx + B δu) = 0
        for i in range(n):
            row = np.zeros(nv)
            row[np.arange(k) * n + i] += d[j]
            row[j * n : (j + 1) * n] -= half_t * lin.A[j, i]
            row[k * n + j * m : k * n + (j + 1) * m] -= half_t * lin.B[j, i]
            rows.append(row)
    for j in range(k):  # path (L2)
        row = np.zeros(nv)
        row[j * n : (j + 1) * n] = lin.gx[j, 0]
        row[k * n + j * m : k * n + (j + 1) * m] = lin.gu[j, 0]
        rows.append(row)
    rhs = [0.0] * len(rows)
    for i in range(n):  # δx_0 = δx_c
        row = np.zeros(nv)
        row[i] = 1.0
        rows.append(row)
        rhs.append(dx0[i])
    for i in range(n - 1):  # δx_N = 0 (δa(t_f) follows, docs/method.md §5.2)
        row = np.zeros(nv)
        row[(k - 1) * n + i] = 1.0
        rows.append(row)
        rhs.append(0.0)
    a_eq = np.array(rows)
    kkt = np.block([[hess, a_eq.T], [a_eq, np.zeros((a_eq.shape[0], a_eq.shape[0]))]])
    sol = np.linalg.lstsq(kkt, np.concatenate([np.zeros(nv), rhs]), rcond=None)[0]
    return times, sol[: k * n].reshape(k, n), sol[k * n : nv].reshape(k, m)


@pytest.mark.parametrize("q_diag", [0.0, 1.0])
def test_mpc_solves_its_lq_problem(
    iss12: scenario.Scenario, nominal12_s: Solution, q_diag: float
) -> None:
    q = np.eye(10) * q_diag
    r = np.eye(4)
    t_c = 1000.0
    corr = Corrector(nominal12_s, iss12, "mpc", q=q, r=r, solver="reference", order=40)
    x = nominal12_s.state_at(t_c)[0][:10].copy()
    x[0:3] += np.radians([1e-3, -2e-3, 1.5e-3])
    x[3:6] += [150.0, -100.0, 80.0]
    dx0 = measured_error(nominal12_s, iss12, t_c, x)
    # slack error consistent to first order (δg(t_c) = 0), so that both methods solve
    # the same feasible LQ problem; the measured slack differs at second order
    x_star = linearize(nominal12_s, iss12, [t_c]).x[0]  # scaled [ω, h, q, a]
    dx0[9] = -2.0 * (x_star[3:6] @ dx0[3:6]) / x_star[10]  # δg = 2h*ᵀδh + a*δa = 0
    indirect = corr.correct_error(t_c, dx0)
    times, dx_direct, du_direct = _direct_lq(corr, t_c, dx0, q, r, order=40)
    scale = np.abs(dx_direct).max(axis=0) + 1e-12
    np.testing.assert_allclose(indirect.dx / scale, dx_direct / scale, atol=2e-4)
    np.testing.assert_allclose(indirect.du, du_direct, atol=2e-4 * np.abs(du_direct).max())
    assert np.abs(indirect.dx[-1]).max() < 1e-8  # ends on the nominal target


@pytest.mark.parametrize("law", ["noc", "mpc"])
def test_fast_and_gain_solvers_agree_with_reference(
    iss12: scenario.Scenario, nominal12_s: Solution, law: str
) -> None:
    x = perturbed_state(iss12.initial.vector(), np.radians([0.5, -0.4, 0.6]))
    t = np.linspace(iss12.t0, iss12.tf, 49)
    ref = Corrector(nominal12_s, iss12, law, solver="reference", order=48).correct(0.0, x)
    fast_c = Corrector(nominal12_s, iss12, law, solver="fast")
    fast = fast_c.correct(0.0, x)
    dh = np.abs(fast.state_at(t)[:, 3:6] - ref.state_at(t)[:, 3:6]).max()
    change = np.abs(ref.state_at(t)[:, 3:6] - nominal12_s.state_at(t)[:, 3:6]).max()
    assert dh < 2e-3 * change  # discretisation error of the segmented grid
    fine = Corrector(nominal12_s, iss12, law, solver="fast", order=14).correct(0.0, x)
    assert np.abs(fine.state_at(t)[:, 3:6] - ref.state_at(t)[:, 3:6]).max() < dh / 3  # converges
    for t_c in (0.0, 3000.0):
        xm = (
            x
            if t_c == 0.0
            else nominal12_s.state_at(t_c)[0][:10] + np.r_[1e-5, 0, 0, 50.0, 0, 0, 0, 0, 0, 0]
        )
        gain = fast_c.gain(t_c)
        a, b = gain.correct(xm), fast_c.correct(t_c, xm)
        np.testing.assert_allclose(a.dx, b.dx, rtol=0, atol=1e-12 * np.abs(b.dx).max())
        np.testing.assert_allclose(a.states, b.states, rtol=1e-12)


def test_fast_solver_on_an_analytic_tpbvp() -> None:
    """Constant M: exact solution by the matrix exponential; spectral/segment convergence."""
    from scipy.linalg import expm

    rng = np.random.default_rng(1)
    n, horizon = 3, 5.0
    a = rng.normal(size=(n, n)) * 0.5
    m_c = np.block([[a, -np.eye(n)], [-np.eye(n), -a.T]])
    dx0 = rng.normal(size=n)
    phi = expm(m_c * horizon)
    z0 = np.concatenate([dx0, np.linalg.solve(phi[:n, n:], -phi[:n, :n] @ dx0)])
    errs = {}
    for segs, order in [(1, 16), (4, 8), (8, 8)]:
        mesh = tpbvp.Mesh(0.0, horizon, segs, order)
        m = np.broadcast_to(m_c, (mesh.size, 2 * n, 2 * n))
        exact = np.array([expm(m_c * t) @ z0 for t in mesh.times])
        fast = tpbvp.solve_fast(mesh, m, dx0)
        errs[(segs, order)] = np.abs(np.concatenate([fast.dx, fast.lam], 1) - exact).max()
        if segs == 1:
            ref = tpbvp.solve_reference(mesh, m, dx0)
            assert np.abs(np.concatenate([ref.dx, ref.lam], 1) - exact).max() < 1e-10
            assert ref.residual < 1e-10
    assert errs[(1, 16)] < 1e-10 and errs[(8, 8)] < 1e-9 and errs[(8, 8)] < errs[(4, 8)] / 100


def test_inconsistent_linear_problem_is_reported() -> None:
    """An uncontrollable system cannot reach δx(t_f) = 0: the least-squares residual says so."""
    n = 2
    a = np.array([[0.0, 1.0], [-1.0, 0.0]])
    m_c = np.block([[a, np.zeros((n, n))], [np.zeros((n, n)), -a.T]])  # B = 0
    for order in (16, 48):  # the weighted residual does not hide it at any order
        mesh = tpbvp.Mesh(0.0, 2.0, 1, order)
        ref = tpbvp.solve_reference(
            mesh, np.broadcast_to(m_c, (mesh.size, 4, 4)), np.array([1.0, 0.0])
        )
        assert ref.residual > 4 * RESIDUAL_LIMIT


def test_inconsistent_correction_is_not_flown(
    iss12: scenario.Scenario, nominal12_s: Solution, monkeypatch: pytest.MonkeyPatch
) -> None:
    real = tpbvp.solve_reference

    def inconsistent(mesh, m, dx0):  # type: ignore[no-untyped-def]
        sol = real(mesh, m, dx0)
        return dataclasses.replace(sol, residual=1.0)

    monkeypatch.setattr(tpbvp, "solve_reference", inconsistent)
    c = Corrector(nominal12_s, iss12, "noc", solver="reference", order=16)
    with pytest.raises(CorrectionError, match="inconsistent"):
        c.correct(0.0, iss12.initial.vector())


@pytest.fixture(scope="module")
def realtime_noc(iss12: scenario.Scenario, nominal12_s: Solution) -> GuidedFlight:
    """The §9.1 real-time case flown with NOC updated every 1000 s (full corrections)."""
    x0 = perturbed_state(iss12.initial.vector(), iss12.realtime_perturbation)
    return fly_guided(iss12, nominal12_s, "noc", 1000.0, x0=x0)


def test_realtime_case_all_modes(
    iss12: scenario.Scenario, nominal12_s: Solution, realtime_noc: GuidedFlight
) -> None:
    """method.md §9.1 real-time case: open loop saturates; corrected flights finish on target."""
    x0 = perturbed_state(iss12.initial.vector(), iss12.realtime_perturbation)
    open_loop = fly_guided(iss12, nominal12_s, "open", x0=x0).flight
    assert open_loop.saturated
    for guidance in ("noc", "mpc"):
        for interval in (1000.0, None):
            f = (
                realtime_noc
                if (guidance, interval) == ("noc", 1000.0)
                else fly_guided(iss12, nominal12_s, guidance, interval, x0=x0)
            )
            r = f.flight
            assert not r.saturated, (guidance, interval)
            assert r.attitude_error_deg < 0.05 and r.rate_error_mdeg_s < 1.0, (guidance, interval)
            assert all(u.ok for u in f.updates)
            assert len(f.updates) == (6 if interval else 1)
            if guidance == "noc" or interval is not None:
                assert r.peak_momentum < iss12.h_max, (guidance, interval, r.peak_momentum)
            print(guidance, interval, r.peak_momentum, r.attitude_error_deg, r.rate_error_mdeg_s)


def test_precomputed_gains_fly_like_full_corrections(
    iss12: scenario.Scenario, nominal12_s: Solution, realtime_noc: GuidedFlight
) -> None:
    x0 = perturbed_state(iss12.initial.vector(), iss12.realtime_perturbation)
    corrector = Corrector(nominal12_s, iss12, "noc")
    gains = {t: corrector.gain(t) for t in update_schedule(iss12.t0, iss12.tf, 1000.0)}
    with_gains = fly_guided(iss12, nominal12_s, "noc", 1000.0, x0=x0, gains=gains).flight
    full = realtime_noc.flight  # fly_guided(..., "noc", 1000.0, x0=x0): full corrections
    assert with_gains.peak_momentum == pytest.approx(full.peak_momentum, rel=1e-6)
    assert with_gains.attitude_error_deg == pytest.approx(
        full.attitude_error_deg, rel=1e-3, abs=1e-6
    )
    # the gain's commands equal the full correction's to first order
    t_c = 1000.0
    xm = nominal12_s.state_at(t_c)[0][:10] + np.r_[1e-5, -1e-5, 0, 200.0, -100.0, 50.0, 0, 0, 0, 0]
    cmd = gains[t_c].commands(xm)
    ref = corrector.correct(t_c, xm).commands(cmd.times, iss12.inertia, iss12.kd)
    np.testing.assert_allclose(cmd.quaternions, ref.quaternions, atol=1e-9)
    np.testing.assert_allclose(cmd.rates, ref.rates, rtol=0, atol=1e-12)


def test_reoptimisation_mode(iss12: scenario.Scenario, nominal12_s: Solution) -> None:
    x0 = perturbed_state(iss12.initial.vector(), iss12.realtime_perturbation)
    # the iteration cap only, as campaigns fly it: with the 0.3-s clock, a fresh-clone run
    # on the loaded machine fell back to the bound-aware plan and flew a peak above h_max
    law = Reoptimiser.for_scenario(iss12, nominal12_s, time_budget_s=None)
    f = fly_guided(iss12, nominal12_s, "reopt", None, x0=x0, reoptimiser=law)
    assert not f.updates[0].fallback, f.updates[0].message
    assert not f.flight.saturated and f.flight.peak_momentum < iss12.h_max
    assert isinstance(f.updates[0].correction, Solution)


def test_bad_correction_input(
    iss12: scenario.Scenario, nominal12_s: Solution, nominal12_z: Solution
) -> None:
    c = Corrector(nominal12_s, iss12, "noc")
    x = iss12.initial.vector()
    for t_c in (-1.0, iss12.tf, iss12.tf + 5.0, float("nan")):
        with pytest.raises(CorrectionError, match="outside the maneuver"):
            c.correct(t_c, x)
    bad = x.copy()
    bad[4] = np.inf
    with pytest.raises(CorrectionError, match="finite"):
        c.correct(0.0, bad)
    with pytest.raises(CorrectionError, match="formulation-S"):
        Corrector(nominal12_z, iss12, "noc")
    with pytest.raises(CorrectionError, match="positive semidefinite"):
        check_weights(-np.eye(10), None)
    with pytest.raises(CorrectionError, match="positive definite"):
        check_weights(None, np.zeros(4))
    with pytest.raises(CorrectionError, match="symmetric"):
        check_weights(np.triu(np.ones((10, 10))), None)
    with pytest.raises(CorrectionError, match="update interval"):
        update_schedule(0.0, 10.0, -5.0)
    with pytest.raises(CorrectionError, match="guidance"):
        fly_guided(iss12, nominal12_s, "lqr")


def test_timing_stats() -> None:
    s = timing_stats([1.0, 2.0, 3.0, 4.0])
    assert s["mean_s"] == 2.5 and s["count"] == 4 and s["median_s"] == 2.5
    assert s["std_s"] == pytest.approx(np.std([1, 2, 3, 4], ddof=1))
    assert timing_stats([])["count"] == 0


def test_mesh_interpolation_is_exact_for_piecewise_polynomials() -> None:
    """Each segment's order-p interpolant reproduces a continuous piecewise degree-p polynomial."""
    mesh = tpbvp.Mesh(-3.0, 5.0, 4, 6)
    rng = np.random.default_rng(3)
    coeffs = rng.normal(size=(mesh.segments, mesh.order + 1))
    bounds = mesh.bounds
    for s in range(1, mesh.segments):  # continuous at the junctions
        coeffs[s, -1] += np.polyval(coeffs[s - 1], bounds[s]) - np.polyval(coeffs[s], bounds[s])

    def piecewise(t: np.ndarray) -> np.ndarray:
        seg = np.clip(np.searchsorted(bounds, t, side="right") - 1, 0, mesh.segments - 1)
        return np.array([np.polyval(coeffs[s], ti) for s, ti in zip(seg, t, strict=True)])

    t = np.concatenate([rng.uniform(-3.0, 5.0, 200), bounds])
    interp = mesh.interpolation_matrix(t)
    assert np.all(np.count_nonzero(interp, axis=1) <= mesh.order + 1)  # its segment's nodes
    np.testing.assert_allclose(interp.sum(axis=1), 1.0, atol=1e-13)
    np.testing.assert_allclose(interp @ piecewise(mesh.times), piecewise(t), rtol=0, atol=1e-11)
    np.testing.assert_allclose(mesh.interpolation_matrix(mesh.times), np.eye(mesh.size), atol=1e-14)


def test_linearisation_buffer_evaluation_matches_casadi_call(
    iss12: scenario.Scenario, nominal12_s: Solution
) -> None:
    """The in-place buffer evaluation lays the derivatives out as CasADi's own call does,
    and gives the same numbers from concurrent threads."""
    import threading

    from zpm.correction import linearize as lin_mod

    t = np.linspace(iss12.t0, iss12.tf, 7)
    lin = linearize(nominal12_s, iss12, t)
    x, u, lam, mu = lin_mod.scaled_nominal(nominal12_s, iss12, t)
    params = scaled_parameters(iss12, "slack")
    fn = lin_mod._derivatives()
    buffered = lin_mod._evaluator(t.size)(x, u, lam, mu, params)
    for k in range(t.size):
        col = np.asarray(fn(x[k], u[k], lam[k], mu[k], params)).ravel()
        np.testing.assert_allclose(buffered[k], col)
    results: dict[int, np.ndarray] = {}

    def work(i: int) -> None:
        for _ in range(20):
            results[i] = linearize(nominal12_s, iss12, t).A

    threads = [threading.Thread(target=work, args=(i,)) for i in range(4)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    for a in results.values():
        np.testing.assert_array_equal(a, lin.A)


def test_gain_commands_are_fresh_and_validated(
    iss12: scenario.Scenario, nominal12_s: Solution
) -> None:
    cmap = Corrector(nominal12_s, iss12, "noc").gain(1000.0).command_map
    x = nominal12_s.state_at(1000.0)[0][:10]
    a = cmap.for_state(x + np.r_[1e-5, 0, 0, 100.0, 0, 0, 0, 0, 0, 0])
    a_q = a.quaternions.copy()
    b = cmap.for_state(x - np.r_[1e-5, 0, 0, 100.0, 0, 0, 0, 0, 0, 0])
    np.testing.assert_array_equal(a.quaternions, a_q)  # a second update leaves the first alone
    assert not np.array_equal(a.rates, b.rates)
    np.testing.assert_allclose(np.linalg.norm(a.quaternions, axis=1), 1.0, atol=1e-15)
    assert not a.times.flags.writeable  # shared time tags cannot be changed through a result
    with pytest.raises(ValueError, match="do not match"):
        dataclasses.replace(cmap, w_nominal=cmap.w_nominal[1:])
    with pytest.raises(ValueError, match="increasing"):
        dataclasses.replace(cmap, times=cmap.times[::-1].copy())
    with pytest.raises(CorrectionError, match="finite"):
        cmap.for_state(np.full(10, np.nan))
