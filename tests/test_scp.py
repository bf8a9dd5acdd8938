"""Re-planning by sequential convex programming (docs/corrections.md): one iteration is the
bound-aware correction, the converged plan is IPOPT's optimum of the same transcription,
the trust region rejects bad steps, a plan above h_sat never flies, a start above h_max is
re-planned, and with the true model error the plan is what the plant flies."""

from __future__ import annotations

import casadi as ca
import clarabel
import numpy as np
import pytest

from zpm import attitude, scenario
from zpm.control import command_times
from zpm.correction import scp as scp_mod
from zpm.correction.bounded import BoundedCorrector, PlanSettings
from zpm.correction.estimate import ModelError
from zpm.correction.guidance import fly_guided
from zpm.correction.laws import CorrectionError
from zpm.correction.linearize import N_CHART, N_CHART_CONTROLS, chart_rhs
from zpm.correction.scp import ScpPlanner, ScpSettings
from zpm.correction.scp_problem import ScpPlan
from zpm.dynamics import PlantModel
from zpm.nominal import Solution
from zpm.plant.loop import Target
from zpm.plant.single import simulate
from zpm.state import MOMENTUM, OMEGA, QUATERNION


def _perturbed(nominal: Solution, t_c: float, rate_mdeg_s: list[float]) -> np.ndarray:
    x = nominal.state_at(t_c)[0][:10].copy()
    x[OMEGA] += np.radians(np.asarray(rate_mdeg_s) * 1e-3)
    return x


def _estimate(delta_inertia: np.ndarray, bias: np.ndarray) -> ModelError:
    return ModelError(delta_inertia[None], bias[None], 12, np.ones(1), np.ones(1, dtype=bool))


@pytest.fixture(scope="module")
def tight12(iss12: scenario.Scenario, nominal12_s: Solution) -> ScpPlanner:
    """Iterated to the convex solver's accuracy: defect 1e-10, last step 1e-7 (no clock)."""
    return ScpPlanner(
        nominal12_s,
        iss12,
        ScpSettings(time_budget_s=None, max_iter=30, tolerance=1e-10, step_tolerance=1e-7),
    )


def test_one_iteration_about_the_nominal_is_the_bounded_correction(
    iss12: scenario.Scenario, nominal12_s: Solution, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Iteration 0 about the nominal, its trust region and cap inactive, solves the
    bound-aware correction's program on the same grid: the same plan to the solver's
    tolerance."""
    # the bound-aware correction's program solved tightly: its real-time settings (no
    # iterative refinement) leave up to 4e-5 of the largest δu here, the planner's 5e-6
    defaults = clarabel.DefaultSettings

    def tight() -> clarabel.DefaultSettings:
        st = defaults()
        st.tol_gap_abs = st.tol_gap_rel = st.tol_feas = 1e-10
        st.iterative_refinement_enable = True
        return st

    monkeypatch.setattr(clarabel, "DefaultSettings", tight)
    # no trust region; the planner's grid (graded toward the update time)
    bounded = BoundedCorrector(
        nominal12_s, iss12, PlanSettings(attitude_limit=10.0, grading=scp_mod.DEFAULT_GRADING)
    )
    one = ScpPlanner(nominal12_s, iss12, ScpSettings(time_budget_s=None, max_iter=1))
    for t_c, rate in ((0.0, [1.0, -1.0, 1.0]), (2000.0, [-2.0, 0.5, 1.5])):
        x = _perturbed(nominal12_s, t_c, rate)
        ref = bounded.correct(t_c, x)
        with monkeypatch.context() as m:
            m.setattr(clarabel, "DefaultSettings", defaults)  # the planner as it flies
            plan = one.plan(t_c, x)
        assert plan.correction is not None and plan.iterations == 1
        dx_ref = ref.correction.dx[:, :9]
        scale = float(np.abs(dx_ref).max())
        assert scale > 1e-3  # a real correction
        np.testing.assert_allclose(plan.correction.dx[:, :9], dx_ref, rtol=0, atol=2e-5 * scale)
        du = ref.correction.du
        np.testing.assert_allclose(
            plan.correction.du, du, rtol=0, atol=5e-5 * float(np.abs(du).max())
        )
        assert plan.node_momentum is not None
        np.testing.assert_allclose(plan.node_momentum, ref.node_momentum, rtol=2e-6)
        # the attitude is the chart's exact point: it differs from the bound-aware
        # correction's first-order map by O(|δθ|²) only
        dq = plan.correction.states[:, QUATERNION] - ref.correction.states[:, QUATERNION]
        assert float(np.abs(dq).max()) < float(np.abs(dx_ref[:, 6:9]).max()) ** 2


def _ipopt_replan(
    planner: ScpPlanner, t_c: float, dx0: np.ndarray, error: tuple[np.ndarray, np.ndarray]
) -> tuple[np.ndarray, np.ndarray, float]:
    """The same transcription (S1) as one NLP, solved by IPOPT from the nominal."""
    grid = planner._grid(t_c)
    k, p, segs = grid.k, grid.order, grid.segments
    nc = k - 1
    chart = grid.chart
    dj, bias = error
    j = chart.j_model + dj
    z = ca.SX.sym("z", k * N_CHART)
    v = ca.SX.sym("v", nc * N_CHART_CONTROLS)
    sigma = ca.SX.sym("sigma")
    zk = ca.reshape(z, N_CHART, k).T  # row g: node g
    vk = ca.reshape(v, N_CHART_CONTROLS, nc).T
    cons, lbg, ubg = [zk[0, :].T - dx0], [0.0] * N_CHART, [0.0] * N_CHART
    for s in range(segs):
        for jj in range(p):
            g = s * p + jj + 1
            f = chart_rhs(
                zk[g, :].T, vk[g - 1, :].T, chart.xs[g - 1], chart.us[g - 1],
                chart.ws_dot[g - 1], j.ravel(order="F"), np.linalg.inv(j).ravel(order="F"), bias,
            )  # fmt: skip
            slope = sum(grid.diff[jj, ll] * zk[s * p + ll, :].T for ll in range(p + 1))
            cons.append(slope - grid.h_node[g - 1] * f)
            lbg += [0.0] * N_CHART
            ubg += [0.0] * N_CHART
    bc = planner.bounded
    hb = bc.h_bound / planner.scales.momentum
    cap = planner.h_cap / planner.scales.momentum
    for g in range(1, k):
        h = grid.base.h_nom[g] + zk[g, 3:6].T
        cons += [ca.dot(h, h) - (hb + sigma) ** 2, ca.dot(h, h) - cap**2]
        lbg += [-ca.inf, -ca.inf]
        ubg += [0.0, 0.0]
    zv = ca.vertcat(z, v)
    p_sym = grid.p_sym.toarray()
    cost = 0.5 * ca.dot(zv, ca.mtimes(ca.DM(p_sym), zv)) + bc.excess_weight * sigma
    nlp = {"x": ca.vertcat(zv, sigma), "f": cost, "g": ca.vertcat(*cons)}
    solver = ca.nlpsol(
        "replan", "ipopt", nlp,
        {"print_time": False, "ipopt": {"print_level": 0, "tol": 1e-12, "max_iter": 500}},
    )  # fmt: skip
    lbx = [-ca.inf] * (zv.numel()) + [0.0]
    x_guess = np.zeros(zv.numel() + 1)
    x_guess[:N_CHART] = dx0
    sol = solver(x0=x_guess, lbx=lbx, ubx=[ca.inf] * (zv.numel() + 1), lbg=lbg, ubg=ubg)
    assert solver.stats()["success"], solver.stats()["return_status"]
    xs = np.asarray(sol["x"]).ravel()
    zs = xs[: k * N_CHART].reshape(k, N_CHART)
    vs = xs[k * N_CHART : -1].reshape(nc, N_CHART_CONTROLS)
    return zs, vs, float(xs[-1])


def test_converged_plan_is_ipopts_optimum_of_the_same_transcription(
    iss12: scenario.Scenario, nominal12_s: Solution, tight12: ScpPlanner
) -> None:
    """From a perturbed state, with a model error, where the soft bound is active:
    the converged iterate is the NLP's optimum (IPOPT, an independent solver)."""
    t_c = 0.0
    x = _perturbed(nominal12_s, t_c, [8.0, -8.0, 8.0])
    j = np.asarray(iss12.inertia)
    dj = np.diag([0.04, -0.03, 0.05]) * j
    bias = np.array([0.05, -0.08, 0.03])
    est = _estimate(dj, bias)
    plan = tight12.plan(t_c, x, error=est)
    assert plan.converged and plan.verified and plan.z is not None and plan.v is not None
    assert plan.excess > 1.0  # the soft bound binds: h_max is exceeded by a priced amount
    dx0 = plan.z[0]
    zs, vs, sigma = _ipopt_replan(tight12, t_c, dx0, tight12.scaled_error(est))
    # to the convex solver's tolerance: measured 4e-6 of the largest entry with Clarabel's
    # default tolerances (1e-8), 1e-6 with 1e-10
    scale = float(np.abs(zs).max())
    np.testing.assert_allclose(plan.z, zs, rtol=0, atol=2e-5 * scale)
    np.testing.assert_allclose(plan.v, vs, rtol=0, atol=2e-5 * float(np.abs(vs).max()))
    assert plan.excess / tight12.scales.momentum == pytest.approx(sigma, rel=1e-4)
    # and the plan is far from the first-order one: the iterations did something
    first = plan.steps[0]
    assert first.defect > 1e3 * plan.defect


def test_iterations_decrease_the_merit_and_the_defect_fast(
    iss12: scenario.Scenario, nominal12_s: Solution, tight12: ScpPlanner
) -> None:
    """Every accepted step lowers the merit; the defect falls by at least 10× per step."""
    x = _perturbed(nominal12_s, 0.0, [8.0, -8.0, 8.0])
    plan = tight12.plan(0.0, x)
    steps = [s for s in plan.steps if s.accepted]
    assert len(steps) >= 3
    merits = [s.merit for s in steps] + [steps[-1].merit - steps[-1].actual]
    assert all(b < a for a, b in zip(merits, merits[1:], strict=False))
    defects = [s.defect for s in steps]
    assert all(b < 0.1 * a for a, b in zip(defects, defects[1:], strict=False) if a > 1e-9)
    # the linear model predicts the trust-region steps well (actual / predicted ≈ 1),
    # until the predicted decrease is the solver's round-off
    meaningful = [s for s in steps[1:] if s.predicted > 1e-6 * s.merit]
    assert meaningful and all(abs(s.ratio - 1.0) < 0.1 for s in meaningful)


def test_trust_region_rejects_a_step_the_model_mispredicts_and_shrinks(
    iss13: scenario.Scenario, nominal13_s: Solution
) -> None:
    """Trust radius 1 (60° of attitude) from 17.7° and 11.5 mdeg/s (13A.1): the linear
    model promises steps the nonlinear merit does not deliver; they are rejected, the
    radius halves below the rejected step, the iterate stays, and the plan converges."""
    pl = ScpPlanner(nominal13_s, iss13, ScpSettings(time_budget_s=None, radius=1.0, max_iter=20))
    x = nominal13_s.state_at(0.0)[0][:10].copy()
    euler = attitude.to_euler(x[QUATERNION]) + np.radians([16.49471897, -6.32325796, -1.54122164])
    x[QUATERNION] = attitude.from_euler(*euler)
    x[OMEGA] += np.radians([2.89815529, -10.74206866, 3.08098573]) * 1e-3
    plan = pl.plan(0.0, x)
    rejected = [s for s in plan.steps if s.iteration > 0 and not s.accepted]
    assert rejected, [(s.ratio, s.accepted) for s in plan.steps]
    for bad in rejected:
        assert bad.ratio < scp_mod.ETA_REJECT
        after = plan.steps[bad.iteration + 1]
        assert after.radius <= 0.5 * min(bad.radius, bad.step) * (1 + 1e-12)
        assert after.merit == bad.merit  # the rejected step did not move the iterate
    merits = [s.merit for s in plan.steps]
    assert all(b <= a for a, b in zip(merits, merits[1:], strict=False))
    assert plan.verified and plan.converged


def test_a_plan_above_h_sat_is_refused_and_the_previous_commands_fly(
    iss12: scenario.Scenario, nominal12_s: Solution
) -> None:
    """Measured |h| = 1.05 h_sat: any plan from there peaks above h_sat on its way down
    (its nodes obey the cap, its first command times do not).  It is refused, the
    update is reported, and the flight is the one of the commands already in force."""
    x = nominal12_s.state_at(0.0)[0][:10].copy()
    x[MOMENTUM] *= 1.05 * iss12.h_sat / float(np.linalg.norm(x[MOMENTUM]))
    # on equal segments (first stage 66 s after t_c); the default graded grid, first stage
    # 16 s after t_c, brings this start under the cap by the first command time
    pl = ScpPlanner(
        nominal12_s, iss12, ScpSettings(plan=PlanSettings(grading=1.0), time_budget_s=None)
    )
    plan = pl.plan(0.0, x)
    assert plan.correction is None and not plan.verified
    assert "reaches h_sat" in plan.message and "previous commands kept" in plan.message
    guided = fly_guided(iss12, nominal12_s, "scp", None, x0=x, scp=pl)
    (update,) = guided.updates
    assert not update.ok and "reaches h_sat" in update.message
    open_loop = fly_guided(iss12, nominal12_s, "open", x0=x)
    np.testing.assert_array_equal(guided.flight.states, open_loop.flight.states)


def test_a_start_above_h_max_is_replanned(iss12: scenario.Scenario, nominal12_s: Solution) -> None:
    """|h| = 1.05 h_max at t_c, where formulation S has no start: a verified plan under
    the cap, which brings |h| back under h_max."""
    t_c = 1000.0
    x = nominal12_s.state_at(t_c)[0][:10].copy()
    x[MOMENTUM] *= 1.05 * iss12.h_max / float(np.linalg.norm(x[MOMENTUM]))
    pl = ScpPlanner(nominal12_s, iss12, ScpSettings(time_budget_s=None))
    plan = pl.plan(t_c, x)
    assert plan.verified and plan.correction is not None and plan.node_momentum is not None
    assert plan.node_momentum[0] == pytest.approx(1.05 * iss12.h_max, rel=1e-12)
    assert plan.planned_peak is not None and plan.planned_peak < pl.h_cap
    assert plan.node_momentum[-1] < iss12.h_max


def test_with_the_true_model_error_the_plant_flies_the_plan(
    iss12: scenario.Scenario, nominal12_s: Solution
) -> None:
    """A 5 % inertia error and a bias: planned with the true error, the plant (PD loop,
    10-s commands) follows the plan's momentum to within 2 % of h_max all the way;
    planned without it, the plan is several times further from the flight."""
    j = np.asarray(iss12.inertia)
    dj = np.diag([0.05, -0.05, 0.05]) * j
    bias = np.array([0.1, -0.1, 0.05])
    x = _perturbed(nominal12_s, 0.0, [3.0, -3.0, 3.0])
    plant = PlantModel(
        inertia=j, orbit_rate=iss12.orbit_rate, h_sat=iss12.h_sat, inertia_error=dj,
        bias_torque=bias,
    )  # fmt: skip
    target = Target(
        omega=np.asarray(iss12.final.omega),
        momentum=np.asarray(iss12.final.momentum),
        quaternion=np.asarray(iss12.final.quaternion),
    )
    pl = ScpPlanner(nominal12_s, iss12, ScpSettings(time_budget_s=None))
    times = command_times(iss12.t0, iss12.tf, iss12.command_interval)
    gaps = []
    for est in (_estimate(dj, bias), None):
        plan = pl.plan(0.0, x, error=est)
        assert plan.verified and plan.correction is not None
        cmds = plan.correction.commands(times, iss12.inertia, iss12.kd)
        flown = simulate(
            cmds, x, iss12.t0, iss12.tf, plant, iss12.inertia, iss12.kp, iss12.kd, target,
            command_interval=iss12.command_interval,
        )  # fmt: skip
        h_plan = plan.correction.state_at(flown.times)[:, MOMENTUM]
        gaps.append(float(np.abs(flown.states[:, MOMENTUM] - h_plan).max()))
    assert gaps[0] < 0.02 * iss12.h_max
    assert gaps[1] > 3.0 * gaps[0]


def test_warm_start_from_the_plan_in_flight(
    iss12: scenario.Scenario, nominal12_s: Solution
) -> None:
    """At the next update from exactly the state the plan predicted, the warm start is
    already the answer: the first step changes nothing to the solver's tolerance."""
    pl = ScpPlanner(nominal12_s, iss12, ScpSettings(time_budget_s=None, tolerance=1e-9))
    x = _perturbed(nominal12_s, 0.0, [4.0, -4.0, 4.0])
    first = pl.plan(0.0, x)
    assert first.converged and first.correction is not None
    x1 = first.correction.state_at([1000.0])[0][:10]
    second = pl.plan(1000.0, x1, warm=first)
    cold = pl.plan(1000.0, x1)
    assert second.verified and cold.verified
    assert second.steps[0].defect < 1e-2 * cold.steps[0].defect
    assert isinstance(second, ScpPlan) and second.iterations <= cold.iterations


def test_bad_settings_are_refused(iss12: scenario.Scenario, nominal12_s: Solution) -> None:
    with pytest.raises(CorrectionError, match="h_cap"):
        ScpPlanner(nominal12_s, iss12, ScpSettings(h_cap=iss12.h_sat))
    with pytest.raises(CorrectionError, match="max_iter"):
        ScpPlanner(nominal12_s, iss12, ScpSettings(max_iter=0))
    with pytest.raises(CorrectionError, match="time_budget_s"):
        ScpPlanner(nominal12_s, iss12, ScpSettings(time_budget_s=-1.0))


def test_the_latency_budget_never_ends_an_update_without_a_plan(
    iss12: scenario.Scenario, nominal12_s: Solution
) -> None:
    """A budget that has run out before the first iteration ends stops the iterations only
    once an iterate may fly: from 8 mdeg/s per axis, iteration 0's plan has a defect above
    the flight limit, so the planner iterates once more, then stops at the budget."""
    x = _perturbed(nominal12_s, 0.0, [8.0, -8.0, 8.0])
    tiny = ScpPlanner(nominal12_s, iss12, ScpSettings(time_budget_s=1e-9))
    plan = tiny.plan(0.0, x)
    assert plan.steps[0].defect > tiny.defect_limit  # iteration 0 alone could not fly
    assert plan.verified and plan.correction is not None
    assert plan.stop == "latency budget" and plan.iterations == 2
    assert plan.defect <= tiny.defect_limit


def _body_rate_mismatch(corr: object, t: float, orbit_rate: float) -> float:
    """|ω implied by the plan's attitude − the plan's ω| at ``t`` (mdeg/s): the body rate
    ``2 q⁻¹ q̇`` of the flown attitude (forward difference) against its kinematics."""
    x = corr.state_at([t, t + 0.5])[:, :10]  # type: ignore[attr-defined]
    q = x[0, QUATERNION]
    conj = q * np.array([1.0, -1.0, -1.0, -1.0])
    from_attitude = 2.0 * attitude.multiply(conj, (x[1, QUATERNION] - q) / 0.5)[1:4]
    from_rate = 2.0 * attitude.multiply(conj, attitude.quat_rate(q, x[0, OMEGA], orbit_rate))[1:4]
    return float(np.degrees(np.linalg.norm(from_attitude - from_rate)) * 1e3)


def test_graded_segments_collocate_a_large_errors_fast_start(
    iss12: scenario.Scenario, nominal12_s: Solution
) -> None:
    """12A.1 window sample 3 (seed 0): 16° and 3.1 mdeg/s at t0.  On equal segments the
    first stage is 66 s after t_c and the flown plan's attitude moves 17 mdeg/s off its
    own rate there (the PD loop's answer saturated the flight); on the graded segments
    the plan is its own motion at t_c to a fraction of a mdeg/s."""
    x = nominal12_s.state_at(0.0)[0][:10].copy()
    euler = attitude.to_euler(x[QUATERNION]) + np.radians([9.353, -13.004, -0.133])
    x[QUATERNION] = attitude.from_euler(*euler)
    x[OMEGA] += np.radians(np.array([0.041, -3.135, -0.256]) * 1e-3)
    mismatch = {}
    for grading in (1.0, scp_mod.DEFAULT_GRADING):
        pl = ScpPlanner(
            nominal12_s,
            iss12,
            ScpSettings(plan=PlanSettings(grading=grading), time_budget_s=None, defect_limit=1.0),
        )
        plan = pl.plan(0.0, x)
        assert plan.correction is not None
        mismatch[grading] = _body_rate_mismatch(plan.correction, 0.0, iss12.orbit_rate)
    assert mismatch[1.0] > 10.0
    assert mismatch[scp_mod.DEFAULT_GRADING] < 1.0
