"""Guidance that knows the bound: the expected-flight reference, the bound-aware convex
correction (docs/corrections.md) against an independent TPBVP, the model-error estimator
against known plant errors, refused and failed plans kept off the flight."""

from __future__ import annotations

import numpy as np
import pytest

from zpm import scenario
from zpm.correction import bounded as bd
from zpm.correction import tpbvp
from zpm.correction.acceptance import plan_accepted
from zpm.correction.bounded import BoundedCorrector, PlanSettings
from zpm.correction.corrector import measured_error
from zpm.correction.estimate import estimate_flight
from zpm.correction.guidance import fly_guided
from zpm.correction.laws import CorrectionError
from zpm.correction.linearize import Linearizer
from zpm.dynamics import PlantModel
from zpm.nominal import Solution
from zpm.nominal.flight import fly
from zpm.plant.perturbation import perturbed_state
from zpm.plant.single import SimulationResult

#: The real-time case of 12A.1 (docs/method.md §9.1): attitude perturbation (rad).
ATT = np.radians([2.23, -2.48, -2.98])


@pytest.fixture(scope="module")
def bc12(iss12: scenario.Scenario, nominal12_s: Solution) -> BoundedCorrector:
    return BoundedCorrector(nominal12_s, iss12)


def _nodes_momentum(plan: bd.BoundedPlan) -> np.ndarray:
    """Planned |h| at the plan's collocation nodes (its first node is the measurement)."""
    return plan.node_momentum[1:]


@pytest.mark.parametrize("t_c", [0.0, 2000.0, 4000.0])
def test_every_planned_node_satisfies_the_cone(
    iss12: scenario.Scenario, nominal12_s: Solution, bc12: BoundedCorrector, t_c: float
) -> None:
    """Errors that the unbounded laws would correct beyond h_max are planned inside it."""
    rng = np.random.default_rng(int(t_c))
    for _ in range(3):
        x = nominal12_s.state_at(t_c)[0][:10].copy()
        x[0:3] += rng.uniform(-1, 1, 3) * np.radians(5e-3)  # ±5 mdeg/s
        plan = bc12.correct(t_c, x)
        bound = iss12.h_max + plan.excess
        assert np.all(_nodes_momentum(plan) <= bound * (1 + 1e-7))
        if plan.excess == 0.0:
            assert np.all(_nodes_momentum(plan) <= iss12.h_max * (1 + 1e-7))


def test_the_bound_binds_where_the_unbounded_plan_breaks_it(
    iss12: scenario.Scenario, nominal12_s: Solution, bc12: BoundedCorrector
) -> None:
    """A rate error whose minimum-effort correction (no bound) plans above h_max: with the
    cone, the same error is planned at h_max exactly (the constraint is active)."""
    x = nominal12_s.state_at(0.0)[0][:10].copy()
    x[0:3] += np.radians([5e-3, -5e-3, 5e-3])
    free = BoundedCorrector(nominal12_s, iss12, PlanSettings(h_bound=1e9, attitude_limit=10.0))
    assert free.correct(0.0, x).planned_peak > iss12.h_max * 1.001
    exact = PlanSettings(excess_weight=1e6)  # an exact penalty
    stiff = BoundedCorrector(nominal12_s, iss12, exact)
    plan = stiff.correct(0.0, x)
    assert plan.planned_peak == pytest.approx(iss12.h_max, rel=1e-5)
    assert plan.excess == 0.0
    # the default soft bound may trade a planned excess for less effort, never the reverse
    soft = bc12.correct(0.0, x)
    assert soft.planned_peak <= iss12.h_max + soft.excess + 1e-6 * iss12.h_max
    effort = [float(np.sum(p.correction.du[:, :3] ** 2)) for p in (plan, soft)]
    assert effort[1] <= effort[0] * (1 + 1e-6)


def test_zero_error_gives_zero_correction(nominal12_s: Solution, bc12: BoundedCorrector) -> None:
    for t_c in (0.0, 3000.0):
        plan = bc12.correct(t_c, nominal12_s.state_at(t_c)[0][:10])
        # zero to the interior-point tolerance (real corrections are O(1e-3 … 1e-1) here)
        assert np.abs(plan.correction.dx[:, :9]).max() < 1e-6
        assert np.abs(plan.correction.du).max() < 1e-6
        np.testing.assert_allclose(
            plan.correction.controls[:, :3],
            nominal12_s.control_at(plan.correction.times)[:, :3],
            atol=1e-6 * np.abs(nominal12_s.controls[:, :3]).max(),  # the IPM tolerance
        )


def test_bound_inactive_hard_terminal_equals_mpc_from_its_necessary_conditions(
    iss12: scenario.Scenario, nominal12_s: Solution
) -> None:
    """Cone relaxed, P = ∞: the SOCP is MPC (M1) on [ω, h, q] with Q = 0, R = I.  Its
    independent solution: the TPBVP of the necessary conditions (δu = −Bᵀλ) by the fast
    multiple-shooting solver on a fine LGL mesh.  The Radau transcription converges to it
    as its grid is refined (measured 5e-4, 3e-5, 9e-7 at orders 3, 4, 6 × 15 segments)."""
    x0 = perturbed_state(iss12.initial.vector(), ATT)
    sc_t = 1.0 / iss12.orbit_rate
    mesh = tpbvp.Mesh(0.0, iss12.tf / sc_t, 12, 10)
    times = mesh.times * sc_t
    times[-1] = iss12.tf
    lin = Linearizer(nominal12_s, iss12)(times)
    a, b = lin.A[:, :9, :9], lin.B[:, :9, :3]
    m = np.zeros((a.shape[0], 18, 18))
    m[:, :9, :9] = a
    m[:, :9, 9:] = -b @ np.swapaxes(b, 1, 2)
    m[:, 9:, 9:] = -np.swapaxes(a, 1, 2)
    ref = tpbvp.solve_fast(mesh, m, measured_error(nominal12_s, iss12, 0.0, x0)[:9])
    t = np.linspace(0.0, iss12.tf, 601)
    out = tpbvp.Mesh(0.0, iss12.tf, 12, 10).interpolation_matrix(t)
    dx_ref = out @ ref.dx
    du_ref = out @ -np.einsum("kji,kj->ki", b, ref.lam)
    errors = []
    for order in (3, 4, 6):
        hard = PlanSettings(
            terminal_weight=float("inf"), h_bound=1e9, attitude_limit=10.0, order=order,
            segments=15,
        )  # fmt: skip
        bc = BoundedCorrector(nominal12_s, iss12, hard)
        plan = bc.correct(0.0, x0)
        at = plan.correction.mesh.interpolation_matrix(t)
        errors.append(np.abs(at @ plan.correction.dx[:, :9] - dx_ref).max())
        assert np.abs(plan.correction.dx[-1, :9]).max() < 1e-7  # hard terminal reached
    scale = np.abs(dx_ref).max()
    assert errors[0] > errors[1] > errors[2]
    assert errors[2] < 1e-5 * scale
    du = at @ plan.correction.du[:, :3]
    assert np.abs(du - du_ref).max() < 1e-4 * np.abs(du_ref).max()


def test_unperturbed_flight_with_frequent_updates_is_the_open_loop_flight(
    iss12: scenario.Scenario, nominal12_s: Solution, flight12_s: SimulationResult
) -> None:
    """The PD loop's tracking lag is not re-planned: no error, no correction, however often
    the guidance updates.  The thesis variant, measured against the nominal, plans above
    capacity (it once flew those plans and saturated); those plans are refused now."""
    open_loop = flight12_s  # fly(iss12, nominal12_s), once per session (tests/conftest.py)
    for mode in ("noc", "mpc", "bounded"):
        g = fly_guided(iss12, nominal12_s, mode, 500.0)
        assert not g.flight.saturated
        assert g.flight.attitude_error_deg < 0.05
        assert g.flight.rate_error_mdeg_s < 1.0
        assert g.flight.peak_momentum == pytest.approx(open_loop.peak_momentum, rel=2e-3)
    thesis = fly_guided(iss12, nominal12_s, "noc-thesis", 100.0)
    over = [
        u for u in thesis.updates if u.planned_peak is not None and u.planned_peak >= iss12.h_sat
    ]
    assert over and all(not u.ok and "reaches h_sat" in u.message for u in over)
    assert not thesis.flight.saturated


def test_estimator_recovers_a_known_inertia_error_and_bias(
    iss12: scenario.Scenario, nominal12_s: Solution
) -> None:
    j = np.asarray(iss12.inertia)
    rng = np.random.default_rng(3)
    dj = j * rng.uniform(-0.05, 0.05, (3, 3))
    dj = (dj + dj.T) / 2
    bias = np.array([0.8, -0.5, 1.0])  # ft·lbf
    for d_j, tau in ((dj, np.zeros(3)), (np.zeros((3, 3)), bias)):
        plant = PlantModel(
            inertia=j,
            orbit_rate=iss12.orbit_rate,
            h_sat=iss12.h_sat,
            inertia_error=d_j,
            bias_torque=tau,
        )
        f = fly(iss12, nominal12_s, plant=plant)
        est = estimate_flight(f.times, f.states, j, iss12.orbit_rate)
        assert est.trusted[0]
        if np.any(d_j):
            assert np.abs(est.delta_inertia[0] - d_j).max() <= 0.05 * np.abs(d_j).max()
        else:
            assert np.abs(est.delta_inertia[0]).max() <= 1e-3 * np.trace(j) / 3
        assert np.linalg.norm(est.bias_torque[0] - tau) <= 0.05 * max(np.linalg.norm(tau), 1.0)


def test_a_failed_convex_solve_is_reported_and_the_previous_commands_fly(
    iss12: scenario.Scenario, nominal12_s: Solution, monkeypatch: pytest.MonkeyPatch
) -> None:
    x0 = perturbed_state(iss12.initial.vector(), ATT)
    reference = fly_guided(iss12, nominal12_s, "open", None, x0=x0)

    def broken(self: BoundedCorrector, *args: object, **kwargs: object) -> None:
        raise CorrectionError("bounded correction at t = 0.0 s: convex solver status Failed")

    monkeypatch.setattr(BoundedCorrector, "_solve", broken)
    g = fly_guided(iss12, nominal12_s, "bounded", 2000.0, x0=x0)
    assert [u.ok for u in g.updates] == [False, False, False]
    assert all("not flown" in u.message or "Failed" in u.message for u in g.updates)
    assert g.summary()["updates_failed"]
    # nothing was replaced: the flight is the open-loop flight from the same start
    assert g.flight.peak_momentum == pytest.approx(reference.flight.peak_momentum, rel=1e-9)


def test_linear_plans_that_break_the_bound_are_refused() -> None:
    # limit h_max + ½(h_sat − h_max) = 12,200
    assert plan_accepted(12_150.0, 9_000.0, 10_000.0, 14_400.0, 0.5)
    assert not plan_accepted(12_250.0, 9_000.0, 10_000.0, 14_400.0, 0.5)
    assert plan_accepted(12_400.0, 12_500.0, 10_000.0, 14_400.0, 0.5)  # already above
    assert not plan_accepted(10_500.0, 9_000.0, 10_000.0, 14_400.0, 0.1)  # limit 10,440


def test_guided_summary_records_planned_and_flown_peaks(
    iss12: scenario.Scenario, nominal12_s: Solution
) -> None:
    x0 = perturbed_state(iss12.initial.vector(), ATT)
    g = fly_guided(iss12, nominal12_s, "bounded", 2000.0, x0=x0)
    rows = g.summary()["updates"]
    assert [r["time_s"] for r in rows] == [0.0, 2000.0, 4000.0]
    for r in rows:
        assert r["planned_peak_momentum"] <= iss12.h_max * (1 + 1e-6)
        assert 0.0 < r["flown_peak_momentum"] < iss12.h_sat
    assert "estimate" in rows[1] and rows[1]["estimate"]["windows"] >= 19


def test_bad_weights_are_refused(iss12: scenario.Scenario, nominal12_s: Solution) -> None:
    with pytest.raises(CorrectionError, match="terminal weight P"):
        BoundedCorrector(nominal12_s, iss12, PlanSettings(terminal_weight=-1.0))
    with pytest.raises(CorrectionError, match="attitude limit"):
        BoundedCorrector(nominal12_s, iss12, PlanSettings(attitude_limit=0.0))
    with pytest.raises(CorrectionError, match="momentum bound"):
        BoundedCorrector(nominal12_s, iss12, PlanSettings(h_bound=float("nan")))
