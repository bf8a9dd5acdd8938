"""The recoverability oracle and the bias torque of the design model (docs/method.md §11).

Truths used: a zero bias leaves the NLP of before the bias bit for bit (rebuilt
here from the model's pieces); a plan designed with a bias satisfies (D1) with
that bias when integrated independently (SciPy, the NumPy plant physics); the
inertial angular momentum is conserved without external torque, and bounded by
the external torques' budget along any flight (the oracle's proof); every
verdict ``True`` is a flight that stays below h_sat and ends on target.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import casadi as ca
import numpy as np
import pytest
from scipy.integrate import solve_ivp

import zpm
from zpm import attitude, oracle, scenario
from zpm.dynamics import PlantModel, angular_momentum_lvlh, state_derivative
from zpm.nominal import Solution, model, solve
from zpm.nominal.problem import default_guess, scaled_parameters, scales_for, transcription
from zpm.nominal.transcription import OCP, Transcription
from zpm.plant.perturbation import perturbed_state
from zpm.state import MOMENTUM, OMEGA, QUATERNION


def _fly_plan(s: scenario.Scenario, plan: Solution, x0: Any = None) -> Any:
    """The adaptive single run (DOP853) of a plan's commands.  ``zpm.fly`` flies only a
    scenario's own nominals (zpm.nominal.check); an oracle plan solves another problem
    (its start, its bound), so its commands are flown through the plant directly."""
    from zpm.control import nominal_commands
    from zpm.dynamics import PlantModel
    from zpm.plant.loop import Target
    from zpm.plant.single import simulate

    commands = nominal_commands(plan, s.inertia, s.kd, s.command_interval)
    plant = PlantModel(
        inertia=np.asarray(s.inertia), orbit_rate=s.orbit_rate, h_sat=s.h_sat,
        torque_max=s.torque_max,
    )  # fmt: skip
    target = Target(
        omega=np.asarray(s.final.omega),
        momentum=np.asarray(s.final.momentum),
        quaternion=np.asarray(s.final.quaternion),
    )
    start = plan.states[0, :10] if x0 is None else np.asarray(x0, dtype=float)
    return simulate(
        commands, start, s.t0, s.tf, plant, s.inertia, s.kp, s.kd, target,
        command_interval=s.command_interval,
    )  # fmt: skip


def _plant(s: scenario.Scenario, **kwargs: object) -> PlantModel:
    return PlantModel(np.asarray(s.inertia), s.orbit_rate, s.h_sat, **kwargs)  # type: ignore[arg-type]


def _realtime_start(s: scenario.Scenario) -> np.ndarray:
    assert s.realtime_perturbation is not None
    return perturbed_state(s.initial.vector(), s.realtime_perturbation)


#: a 5 % inertia error of mixed signs and a bias torque (ft·lbf) of the campaigns' size
_DJ_SIGNS = np.array([[1.0, -1.0, 1.0], [-1.0, -1.0, 1.0], [1.0, 1.0, 1.0]])
_BIAS = np.array([0.4, -0.3, 0.5])


def _true_plant(s: scenario.Scenario) -> PlantModel:
    return _plant(s, inertia_error=0.05 * np.asarray(s.inertia) * _DJ_SIGNS, bias_torque=_BIAS)


# ---------------------------------------------------------------------------
# the bias torque τ_d of (D1) in the design model


def test_zero_bias_leaves_the_dynamics_bit_for_bit_and_a_bias_adds_j_inverse_tau() -> None:
    f = "inequality"
    fns = model.model_functions(f)
    x, u = ca.SX.sym("x", 10), ca.SX.sym("u", 3)
    p_old = ca.SX.sym("p", model.n_params(f) - 3)  # the layout before the bias
    par = model.unpack_params(ca.vertcat(p_old, ca.SX.zeros(3)), f)
    old = ca.Function("f_old", [x, u, p_old], [model.rigid_body_rhs(x, u, par["J"], par["Jinv"])])
    rng = np.random.default_rng(3)
    j = np.diag([0.8, 1.0, 1.3]) + 0.05 * np.ones((3, 3))
    bias = np.array([0.02, -0.01, 0.03])
    for _ in range(5):
        xv = np.concatenate([rng.normal(size=6), rng.normal(size=4)])
        xv[QUATERNION] /= np.linalg.norm(xv[QUATERNION])
        uv = rng.normal(size=3)
        p0 = model.pack_params(j, 2.0, rng.normal(size=10), rng.normal(size=10))
        f0 = np.asarray(fns.dynamics(xv, uv, p0)).ravel()
        assert np.array_equal(f0, np.asarray(old(xv, uv, p0[:-3])).ravel())
        fb = np.asarray(fns.dynamics(xv, uv, model.pack_params(j, 2.0, p0[19:29], p0[29:39], bias)))
        fb = fb.ravel()
        np.testing.assert_allclose(fb[OMEGA] - f0[OMEGA], np.linalg.solve(j, bias), rtol=1e-10)
        assert np.array_equal(fb[3:], f0[3:])  # ḣ = u and (A4) do not see τ_d


def test_parameter_layout_is_one_for_every_transcription_key(iss12: scenario.Scenario) -> None:
    """The bias is always in ``p`` (zero by default), so the NLP cache key needs no new entry."""
    for f in model.FORMULATIONS:
        n = model.n_params(f)
        assert scaled_parameters(iss12, f).size == n
        bias = np.array([1.0, -2.0, 3.0])
        packed = scaled_parameters(iss12, f, bias)
        sc = scales_for(iss12)
        np.testing.assert_array_equal(packed[-3:], bias / sc.torque)
        p = ca.SX.sym("p", n)
        read = ca.Function("b", [p], [model.unpack_params(p, f)["bias"]])
        np.testing.assert_array_equal(np.asarray(read(packed)).ravel(), bias / sc.torque)
        for limited in (False, True):
            tr = transcription(f, 10, limited)
            assert tr.ocp.n_params == n + (2 if limited else 0)  # τ̂_max², its row scale


def test_zero_bias_reproduces_the_nominal_solve(
    iss12: scenario.Scenario, nominal12_z: Solution
) -> None:
    """The NLP without the bias, rebuilt here, returns the nominal's cost and states."""
    f = "inequality"
    fns = model.model_functions(f)
    n_old = model.n_params(f) - 3
    x, u, p_old = ca.SX.sym("x", 10), ca.SX.sym("u", 3), ca.SX.sym("p", n_old)
    p_new = ca.vertcat(p_old, ca.SX.zeros(3))
    par = model.unpack_params(p_new, f)
    ocp = OCP(
        n_states=10,
        n_controls=3,
        n_params=n_old,
        dynamics=ca.Function(
            "f", [x, u, p_old], [model.rigid_body_rhs(x, u, par["J"], par["Jinv"])]
        ),
        running_cost=ca.Function("L", [x, u, p_old], [fns.running_cost(x, u, p_new)]),
        initial=ca.Function("b0", [x, p_old], [fns.initial(x, p_new)]),
        terminal=ca.Function("bN", [x, p_old], [fns.terminal(x, p_new)]),
        path=ca.Function("g", [x, u, p_old], [fns.path(x, u, p_new)]),
        path_lower=(-np.inf,),
        path_upper=(0.0,),
    )
    sc = scales_for(iss12)
    xs, us = default_guess(iss12, f, iss12.nodes)
    r = Transcription(ocp, iss12.nodes).solve(
        scaled_parameters(iss12, f)[:n_old],
        iss12.duration / sc.time,
        xs / sc.state(f),
        us / sc.control(f),
    )
    nom = nominal12_z.nlp
    assert r.success and nom is not None
    assert r.cost == pytest.approx(nom.cost, rel=1e-12, abs=0.0)
    np.testing.assert_allclose(r.states, nom.states, rtol=0.0, atol=1e-12)
    np.testing.assert_allclose(r.controls, nom.controls, rtol=0.0, atol=1e-12)


def test_a_plan_designed_with_a_bias_satisfies_the_biased_dynamics(
    iss12: scenario.Scenario, nominal12_z: Solution
) -> None:
    """Its controls, integrated in the NumPy plant physics, land on its end only with τ_d."""
    sol = solve(iss12, "inequality", warm_start=nominal12_z, bias_torque=_BIAS)
    j = np.asarray(iss12.inertia)

    def landing(tau: np.ndarray) -> np.ndarray:
        def rhs(t: float, xv: np.ndarray) -> np.ndarray:
            return state_derivative(xv, sol.control_at(np.array([t]))[0], j, iss12.orbit_rate, tau)

        out = solve_ivp(rhs, (iss12.t0, iss12.tf), sol.states[0], method="DOP853", rtol=1e-8)
        return np.asarray(out.y[:, -1])

    with_bias = landing(_BIAS)
    without = landing(np.zeros(3))
    miss_h = np.linalg.norm(with_bias[MOMENTUM] - sol.states[-1, MOMENTUM])
    miss_w = np.linalg.norm(with_bias[OMEGA] - sol.states[-1, OMEGA])
    assert miss_h < 1.0 and miss_w < 1e-7  # ft·lbf·s, rad/s: the transcription's accuracy
    assert np.linalg.norm(without[OMEGA] - sol.states[-1, OMEGA]) > 100 * miss_w
    assert not np.allclose(sol.states, nominal12_z.states, rtol=0.0, atol=1e-3)


def test_bias_torque_must_be_three_finite_numbers(iss12: scenario.Scenario) -> None:
    with pytest.raises(ValueError, match="bias_torque must be 3 finite numbers"):
        solve(iss12, "inequality", bias_torque=np.array([1.0, np.nan, 0.0]))


# ---------------------------------------------------------------------------
# the oracle


def test_nominal_start_is_recoverable_and_its_flight_ends_on_target(
    iss12: scenario.Scenario, nominal12_z: Solution
) -> None:
    r = zpm.recoverable(iss12, iss12.initial.vector(), nominal=nominal12_z)
    assert isinstance(r, zpm.Recoverability)
    assert r.recoverable is True and r.plan is not None and r.flight is not None
    assert (r.solves, r.continuation, r.margin) == (1, False, oracle.DEFAULT_MARGIN)
    h_o = (1.0 - oracle.DEFAULT_MARGIN) * iss12.h_sat
    assert r.plan.peak_momentum <= h_o * (1.0 + 1e-5)
    assert r.flight.ok and r.flight.peak_momentum < iss12.h_sat
    assert r.flight.attitude_error_deg <= oracle.FINAL_ATTITUDE_TOL_DEG
    # the adaptive single run (DOP853) agrees with the batched verification flight
    ref = _fly_plan(iss12, r.plan)
    assert not ref.saturated
    assert ref.peak_momentum == pytest.approx(r.flight.peak_momentum, rel=1e-3)
    assert ref.attitude_error_deg == pytest.approx(r.flight.attitude_error_deg, abs=1e-3)


def test_realtime_test_case_is_recoverable(iss12: scenario.Scenario, nominal12_z: Solution) -> None:
    x0 = _realtime_start(iss12)
    r = zpm.recoverable(iss12, x0, nominal=nominal12_z)
    assert r.recoverable is True and r.flight is not None and r.flight.ok
    assert r.plan is not None
    np.testing.assert_allclose(r.plan.states[0], x0, rtol=0.0, atol=1e-6)
    assert "recoverable: direct solve" in r.reason


def test_the_sign_of_the_start_quaternion_does_not_matter(
    iss12: scenario.Scenario, nominal12_z: Solution
) -> None:
    """q and −q are one attitude: the start is aligned with the nominal's sign first.

    Without that, (O1) fixes the other sign at t0 and every warm start is a half-turn of
    the quaternion away (measured on 13A.1 window samples 5, 11 and 47).
    """
    x0 = _realtime_start(iss12)
    flipped = x0.copy()
    flipped[QUATERNION] *= -1.0
    r = zpm.recoverable(iss12, flipped, nominal=nominal12_z)
    assert r.recoverable is True and r.solves == 1 and r.plan is not None
    np.testing.assert_allclose(r.plan.states[0], x0, rtol=0.0, atol=1e-6)


def test_the_true_plant_plan_flies_and_the_nominal_plant_plan_misses(
    iss12: scenario.Scenario, nominal12_z: Solution
) -> None:
    x0 = _realtime_start(iss12)
    true = _true_plant(iss12)
    r = zpm.recoverable(iss12, x0, true, nominal=nominal12_z)
    assert r.recoverable is True and r.plan is not None and r.flight is not None
    assert r.flight.ok
    wrong = zpm.recoverable(iss12, x0, nominal=nominal12_z)  # designed for the nominal plant
    assert wrong.plan is not None
    missed = oracle.fly_plan(iss12, wrong.plan, x0, true)
    assert not missed.ok  # flown in the true plant it misses the final state
    assert missed.momentum_error > 10 * r.flight.momentum_error
    assert np.abs(r.plan.states[:, MOMENTUM] - wrong.plan.states[:, MOMENTUM]).max() > 500.0


def test_a_start_at_saturation_is_unrecoverable_by_proof(
    iss12: scenario.Scenario, nominal12_z: Solution
) -> None:
    x0 = iss12.initial.vector()
    h = x0[MOMENTUM]
    x0[MOMENTUM] = h / np.linalg.norm(h) * iss12.h_sat
    r = zpm.recoverable(iss12, x0, nominal=nominal12_z)
    assert r.recoverable is False and r.plan is None and r.solves == 0
    assert r.reason.startswith("unrecoverable (proof): |h(t0)|")
    # by definition (docs/method.md §2): any flight from there has saturated at t0
    flight = zpm.fly(iss12, nominal12_z, x0=x0)
    assert flight.saturated and flight.saturation_time_s == iss12.t0


def test_inertial_momentum_is_conserved_without_external_torque(iss12: scenario.Scenario) -> None:
    """Isotropic inertia (no gravity gradient), no CMG torque: H_I constant.

    Neither the LVLH components nor the frame turned the other way are.
    """
    j = 3e7 * np.eye(3)
    x0 = iss12.initial.vector()
    x0[OMEGA] += np.array([2e-4, -1e-4, 3e-4])
    out = solve_ivp(
        lambda t, xv: state_derivative(xv, np.zeros(3), j, iss12.orbit_rate),
        (0.0, 6000.0),
        x0,
        method="DOP853",
        rtol=1e-11,
        atol=1e-13,
        dense_output=True,
    )
    t = np.linspace(0.0, 6000.0, 13)
    xs = out.sol(t).T
    h_i = oracle.inertial_momentum(xs, t, j, iss12.orbit_rate)
    h_l = angular_momentum_lvlh(xs, j)
    h_w = oracle.inertial_momentum(xs, t, j, -iss12.orbit_rate)  # the wrong sense of the turn
    scale = np.linalg.norm(h_i[0])
    assert np.abs(h_i - h_i[0]).max() < 1e-7 * scale
    assert np.abs(h_l - h_l[0]).max() > 0.2 * scale
    assert np.abs(h_w - h_w[0]).max() > 0.2 * scale


def test_the_momentum_budget_bounds_a_flight_and_proves_a_large_tumble_unrecoverable(
    iss12: scenario.Scenario, nominal12_z: Solution
) -> None:
    true = _true_plant(iss12)
    x0 = _realtime_start(iss12)
    flight = zpm.fly(iss12, nominal12_z, x0=x0, plant=true)  # any control: the PD loop's
    j = true.plant_inertia
    t = flight.times - iss12.t0
    h_i = oracle.inertial_momentum(flight.states, t, j, iss12.orbit_rate)
    _, supply = oracle.momentum_budget(iss12, x0, true)
    change = np.linalg.norm(h_i - h_i[0], axis=1)
    assert change.max() > 0.05 * supply  # gravity gradient does change H_I: not vacuous
    assert np.all(change <= supply * t / iss12.duration + 1e-9 * supply)
    tumble = iss12.initial.vector()
    tumble[OMEGA] += np.array([0.0, 0.0, 0.02])  # 1.1 deg/s about z: |J δω| ≈ 8e5 ft·lbf·s
    need, supply = oracle.momentum_budget(iss12, tumble, _plant(iss12))
    assert need > supply
    r = zpm.recoverable(iss12, tumble, nominal=nominal12_z)
    assert r.recoverable is False and r.solves == 0
    assert "the total angular momentum must change by" in r.reason


def test_a_plan_whose_flight_fails_is_refused_and_not_a_proof(
    iss12: scenario.Scenario, nominal12_z: Solution
) -> None:
    """With a 0.01 % margin the plan rides at h_sat, and its flight goes over."""
    r = zpm.recoverable(iss12, _realtime_start(iss12), nominal=nominal12_z, margin=1e-4)
    assert r.recoverable is None and r.plan is None
    assert r.flight is not None and not r.flight.ok
    assert r.flight.peak_momentum >= iss12.h_sat
    assert r.solves == 2 and r.margin == 2e-4  # the margin doubled once, then reported
    assert r.reason.startswith("not found (no proof of infeasibility)")
    assert "the plan's flight failed" in r.reason


def test_running_out_of_solves_is_undecided(
    iss12: scenario.Scenario, nominal12_z: Solution
) -> None:
    r = zpm.recoverable(
        iss12, _realtime_start(iss12), nominal=nominal12_z, margin=1e-4, max_solves=1
    )
    assert r.recoverable is None and r.solves == 1
    assert "the budget of 1 solves is spent" in r.reason


def _walker(iss12: scenario.Scenario, nominal: Solution, max_solves: int = 40) -> oracle._Search:
    return oracle._Search(iss12, _plant(iss12), iss12.initial.vector(), nominal, max_solves)


def test_continuation_halves_a_failed_step_and_grows_a_good_one(
    iss12: scenario.Scenario, nominal12_z: Solution
) -> None:
    """On a path where any step longer than 0.1 fails, the walk gets to 1 in short steps."""
    walk = _walker(iss12, nominal12_z)
    tried: list[tuple[float, bool]] = []
    at = {"s": 0.0}

    def step(s: float, warm: Solution) -> Solution | None:
        walk.solves += 1
        ok = s - at["s"] <= 0.1 + 1e-12
        tried.append((s, ok))
        if ok:
            at["s"] = s
        return warm if ok else None

    sol, reached, _ = walk.follow(step, nominal12_z, oracle.FIRST_STEP)
    assert sol is nominal12_z and reached == 1.0
    assert tried[:3] == [(0.25, False), (0.125, False), (0.0625, True)]
    assert tried[3] == (0.1875, False)  # doubled after the success, then halved again
    goods = [s for s, ok in tried if ok]
    assert np.all(np.diff([0.0, *goods]) <= 0.1 + 1e-12) and goods[-1] == 1.0


def test_continuation_stalls_below_the_smallest_step_and_within_the_budget(
    iss12: scenario.Scenario, nominal12_z: Solution
) -> None:
    walk = _walker(iss12, nominal12_z)

    def wall(s: float, warm: Solution) -> Solution | None:
        walk.solves += 1
        return warm if s <= 0.6 else None

    sol, reached, _ = walk.follow(wall, nominal12_z, oracle.FIRST_STEP)
    assert sol is None and 0.6 - oracle.MIN_STEP <= reached <= 0.6
    assert walk.solves <= 20  # each stall costs about log2(1 / MIN_STEP) solves
    tight = _walker(iss12, nominal12_z, max_solves=3)
    _, reached, _ = tight.follow(
        lambda s, w: (setattr(tight, "solves", tight.solves + 1), None)[1], nominal12_z, 0.5
    )
    assert reached == 0.0 and tight.solves == 3


def test_continuation_finds_a_plan_where_the_direct_solve_fails(
    iss12: scenario.Scenario, nominal12_z: Solution
) -> None:
    """12A.1 window sample 3 drawn at 30° and 25 mdeg/s (seed 0): 24° and 3.9 mdeg/s.

    Measured: the direct solve ends Infeasible_Problem_Detected after 117 iterations;
    the walk at the bound stalls near λ = 0.75; with the bound relaxed to 2 h_sat the
    rest of the walk and the tightening back to h_o find a plan (11 solves, 7 s on a
    quiet machine), which flies.
    """
    from zpm.campaign.perturbations import sample

    p = sample(
        iss12.name, "window", 0, [3], {"attitude_deg": 30.0, "rate_mdeg_s": 25.0}, iss12.inertia
    )
    x0 = iss12.initial.vector()
    euler = attitude.to_euler(x0[QUATERNION]) + p.attitude_rad[0]
    x0[QUATERNION] = attitude.from_euler(*euler)
    x0[OMEGA] += p.rate[0]
    r = zpm.recoverable(iss12, x0, nominal=nominal12_z)
    assert r.recoverable is True and r.continuation and r.solves > 2
    assert r.flight is not None and r.flight.ok
    assert r.reason.startswith("recoverable: continuation")
    ref = _fly_plan(iss12, r.plan, x0)  # the adaptive single run agrees: it flies
    assert not ref.saturated and ref.peak_momentum < iss12.h_sat


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"x0": np.zeros(9)}, "x0: must be 10 finite numbers"),
        ({"x0": np.r_[np.zeros(6), np.zeros(4)]}, "x0: the quaternion"),
        ({"plant": "disturbance"}, "plant: the oracle models a constant bias torque only"),
        ({"plant": "orbit"}, "plant: orbit_rate"),
        ({"margin": 0.5}, "margin: must be a fraction of h_sat"),
        ({"max_solves": 0}, "max_solves: must be a positive integer"),
        ({"nominal": "other"}, "nominal: solves 'iss-12a1-yaw90' on \\[0, 6000\\] s, not"),
    ],
)
def test_bad_input_names_the_field(
    iss12: scenario.Scenario, nominal12_z: Solution, change: dict[str, object], match: str
) -> None:
    kwargs: dict[str, object] = {"x0": iss12.initial.vector(), "plant": None}
    kwargs.update(change)
    if kwargs["plant"] == "disturbance":
        kwargs["plant"] = _plant(iss12, disturbance=lambda t, q: np.zeros(3))
    elif kwargs["plant"] == "orbit":
        kwargs["plant"] = dataclasses.replace(_plant(iss12), orbit_rate=2e-3)
    s = iss12
    if kwargs.pop("nominal", None) == "other":
        s = dataclasses.replace(iss12, tf=5000.0)
    x0 = kwargs.pop("x0")
    with pytest.raises(ValueError, match=match):
        zpm.recoverable(s, x0, nominal=nominal12_z, **kwargs)  # type: ignore[arg-type]
