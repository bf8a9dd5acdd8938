"""The bias torque of the design model (docs/method.md §11).

Truths used: a zero bias leaves the NLP of before the bias bit for bit (rebuilt
here from the model's pieces); a plan designed with a bias satisfies (D1) with
that bias when integrated independently (SciPy, the NumPy plant physics).
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from zpm import scenario
from zpm.dynamics import PlantModel, state_derivative
from zpm.nominal import Solution, model, solve
from zpm.nominal.problem import default_guess, scaled_parameters, scales_for, transcription
from zpm.nominal.transcription import OCP, Transcription
from zpm.simulate import perturbed_state
from zpm.state import MOMENTUM, OMEGA, QUATERNION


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
            assert tr.ocp.n_params == n + (1 if limited else 0)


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
