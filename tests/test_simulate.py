"""Tests of the nonlinear plant simulation of a commanded maneuver (docs/method.md §2–3, §8–9)."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from zpm import attitude, control, dynamics
from zpm.dynamics import PlantModel
from zpm.nominal.flight import fly
from zpm.plant import loop, single
from zpm.plant.perturbation import perturbed_state

KP, KD = control.DEFAULT_KP, control.DEFAULT_KD


def _plant(scn, **kwargs) -> PlantModel:
    return PlantModel(
        inertia=np.asarray(scn.inertia), orbit_rate=scn.orbit_rate, h_sat=scn.h_sat, **kwargs
    )


def _wrap(a: np.ndarray) -> np.ndarray:
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi


def _hermite_peak(res: single.SimulationResult) -> float:
    """Independent estimate of max |h(t)|: cubic Hermite interpolation of |h|² between
    output points, with d|h|²/dt = 2 hᵀu from the produced torques (ḣ = u, D2)."""
    t = res.times
    hh = np.sum(res.states[:, 3:6] ** 2, axis=1)
    dhh = 2.0 * np.sum(res.states[:, 3:6] * res.torques, axis=1)
    s = np.linspace(0.0, 1.0, 201)[:, None]
    dt = np.diff(t)
    p = (
        (2 * s**3 - 3 * s**2 + 1) * hh[:-1]
        + (s**3 - 2 * s**2 + s) * dt * dhh[:-1]
        + (-2 * s**3 + 3 * s**2) * hh[1:]
        + (s**3 - s**2) * dt * dhh[1:]
    )
    return float(np.sqrt(max(p.max(), hh.max())))


# -- the scalar fast path equals the vectorised reference --------------------------------------


@pytest.mark.parametrize("with_errors", [False, True])
def test_closed_loop_rhs_matches_vectorised_reference(iss12, with_errors: bool) -> None:
    j = np.asarray(iss12.inertia)
    extra = {}
    if with_errors:
        extra = {
            "inertia_error": np.diag([3e5, -2e5, 1e5]) + 4e4 * (np.ones((3, 3)) - np.eye(3)),
            "bias_torque": np.array([0.3, -0.2, 0.1]),
            "disturbance": lambda t, q: 0.5 * np.array([np.sin(1e-3 * t), q[1], -q[3]]),
        }
    plant = _plant(iss12, **extra)
    kp, kd = 1.3 * KP, 0.9 * KD
    rhs = single._closed_loop_rhs(
        plant.plant_inertia, j, kp, kd, plant.orbit_rate, plant.h_sat, plant
    )
    rng = np.random.default_rng(2024)
    saturated = unsaturated_at_capacity = 0
    for _ in range(600):
        w = rng.normal(size=3) * 1e-3
        h = rng.normal(size=3)
        h *= rng.uniform(0.0, 1.3) * plant.h_sat / np.linalg.norm(h)
        # slightly non-unit q, as between integrator restarts
        q = attitude.normalize(rng.normal(size=4)) * (1.0 + 1e-7 * rng.normal())
        q_c = attitude.normalize(rng.normal(size=4))
        w_c = rng.normal(size=3) * 1e-3
        t = float(rng.uniform(0.0, 6000.0))
        x = np.concatenate([w, h, q])
        u_cmd = control.pd_torque(q, w, q_c, w_c, j, kp, kd)
        if h @ h >= plant.h_sat**2:
            if h @ u_cmd > 0.0:
                saturated += 1
            else:
                unsaturated_at_capacity += 1
        u = dynamics.saturate_torque(u_cmd, h, plant.h_sat)
        ref = dynamics.state_derivative(
            x, u, plant.plant_inertia, plant.orbit_rate, plant.disturbance_torque(t, q)
        )
        got = rhs(t, x, q_c, w_c)
        for block in (slice(0, 3), slice(3, 6), slice(6, 10)):
            err = np.linalg.norm(got[block] - ref[block])
            assert err <= 1e-14 * np.linalg.norm(ref[block]), (block, err)
    assert saturated > 30 and unsaturated_at_capacity > 30  # both saturation branches exercised


# -- flying the 12A.1 nominal ----------------------------------------------------------------


@pytest.mark.parametrize("which", ["nominal12_z", "nominal12_s"])
def test_fly_12a1_nominal(which: str, request, iss12) -> None:
    nominal = request.getfixturevalue(which)
    res = request.getfixturevalue(which.replace("nominal", "flight"))  # fly(iss12, nominal)
    node_peak = float(nominal.momentum_norm.max())
    track = np.abs(res.states[:, 3:6] - nominal.state_at(res.times)[:, 3:6]).max()
    print(
        f"\n{which}: attitude error {res.attitude_error_deg:.5f} deg, "
        f"rate error {res.rate_error_mdeg_s:.4f} mdeg/s, momentum error {res.momentum_error:.1f}, "
        f"peak {res.peak_momentum:.1f} vs nominal node peak {node_peak:.1f} "
        f"({100 * (res.peak_momentum / node_peak - 1):+.2f} %), max |h - h*| {track:.1f}"
    )
    assert res.times[0] == nominal.t0 and res.times[-1] == nominal.tf
    assert res.command_interval == iss12.command_interval == 10.0
    assert not res.saturated and res.saturation_time_s is None
    assert res.attitude_error_deg < 0.02
    assert res.rate_error_mdeg_s < 0.4
    assert res.momentum_error < 300.0
    assert abs(res.peak_momentum - node_peak) <= 0.02 * node_peak
    assert res.peak_momentum_pct < 100.0
    # reported numbers are consistent with the histories
    # the peak is that of the continuous history, not just of the output points
    h_norm = np.linalg.norm(res.states[:, 3:6], axis=1)
    assert res.peak_momentum >= h_norm.max()
    assert res.peak_momentum == pytest.approx(_hermite_peak(res), rel=1e-5)
    assert res.peak_momentum_pct == pytest.approx(100.0 * res.peak_momentum / iss12.h_sat)
    assert res.rate_error_mdeg_s == pytest.approx(np.degrees(res.rate_error) * 1e3)
    err = loop.final_errors(res.final_state, _target(iss12))
    assert err == pytest.approx((res.attitude_error_deg, res.rate_error, res.momentum_error))
    assert_allclose(np.linalg.norm(res.states[:, 6:10], axis=1), 1.0, atol=1e-8)


def _target(scn) -> loop.Target:
    return loop.Target(
        omega=np.asarray(scn.final.omega),
        momentum=np.asarray(scn.final.momentum),
        quaternion=np.asarray(scn.final.quaternion),
    )


@pytest.mark.parametrize("which", ["nominal12_z", "nominal12_s"])
def test_fly_tolerance_study(which: str, request, iss12) -> None:
    """The nominal flown from its own start is converged in the integrator tolerance."""
    nominal = request.getfixturevalue(which)
    cmds = control.nominal_commands(nominal, iss12.inertia, iss12.kd, iss12.command_interval)
    plant = _plant(iss12)
    x0 = nominal.states[0, :10]
    runs = {
        rtol: single.simulate(
            cmds,
            x0,
            nominal.t0,
            nominal.tf,
            plant,
            iss12.inertia,
            iss12.kp,
            iss12.kd,
            _target(iss12),
            rtol=rtol,
        )
        for rtol in (5e-11, 1e-10, 2e-10)
    }
    ref = runs[1e-10]
    for rtol in (5e-11, 2e-10):
        r = runs[rtol]
        xa, xb = r.final_state, ref.final_state
        d_att = float(np.degrees(attitude.error_angle(xa[6:10], xb[6:10])))
        d_rate = float(np.linalg.norm(xa[0:3] - xb[0:3]))
        d_mom = float(np.linalg.norm(xa[3:6] - xb[3:6]))
        print(f"\n{which} rtol {rtol:g}: Δatt {d_att:.1e} deg, Δω {d_rate:.1e}, Δh {d_mom:.1e}")
        assert d_att < 1e-8
        assert d_rate < 1e-13
        assert d_mom < 1e-5
        assert abs(r.peak_momentum - ref.peak_momentum) < 1e-5
    # from the nominal's own start the flown maneuver matches the scenario-start run
    flown = request.getfixturevalue(which.replace("nominal", "flight"))  # fly(iss12, nominal)
    assert abs(flown.attitude_error_deg - ref.attitude_error_deg) < 1e-6


# -- saturation -------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "perturbation",
    [
        {"momentum": (-3000.0, -3000.0, -3000.0)},
        {"attitude_rad": tuple(np.deg2rad([4.0, 4.0, 4.0]))},
    ],
)
def test_saturating_run(perturbation: dict, iss12, nominal12_z) -> None:
    x0 = perturbed_state(iss12.initial.vector(), **perturbation)
    res = fly(iss12, nominal12_z, x0=x0)
    h_sat = iss12.h_sat
    h_norm = np.linalg.norm(res.states[:, 3:6], axis=1)
    print(
        f"\n{perturbation}: saturated at {res.saturation_time_s:.1f} s, "
        f"max |h| - h_sat = {h_norm.max() - h_sat:.2e}"
    )
    assert res.saturated
    assert res.peak_momentum == h_sat
    assert res.peak_momentum_pct == 100.0
    assert res.saturation_time_s is not None
    assert nominal12_z.t0 < res.saturation_time_s < nominal12_z.tf
    assert res.times[-1] == nominal12_z.tf  # the run continues after saturation
    # the first time |h| reaches h_sat
    assert h_norm[res.times < res.saturation_time_s - 1e-6].max() < h_sat
    assert h_norm[res.times > res.saturation_time_s].max() >= h_sat * (1.0 - 1e-9)
    # projection works: |h| never grows beyond h_sat (beyond integration round-off)
    assert h_norm.max() <= h_sat * (1.0 + 1e-7)
    at_cap = h_norm >= h_sat
    hu = np.sum(res.states[at_cap, 3:6] * res.torques[at_cap], axis=1)
    scale = h_norm[at_cap] * np.linalg.norm(res.torques[at_cap], axis=1)
    assert np.all(hu <= 1e-12 * scale)


def test_unsaturated_perturbed_run_reports_true_peak(iss12, nominal12_z) -> None:
    x0 = perturbed_state(iss12.initial.vector(), momentum=(3000.0, 3000.0, 3000.0))
    res = fly(iss12, nominal12_z, x0=x0)
    h_norm = np.linalg.norm(res.states[:, 3:6], axis=1)
    print(f"\n+3000 momentum: peak {res.peak_momentum_pct:.1f} % of h_sat")
    assert not res.saturated
    assert res.peak_momentum >= h_norm.max()
    assert res.peak_momentum == pytest.approx(_hermite_peak(res), rel=1e-5)
    assert res.peak_momentum < iss12.h_sat


# -- perturbed_state and argument checks -----------------------------------------------------


@pytest.mark.parametrize("scn_name", ["iss12", "iss13"])
def test_perturbed_state(scn_name: str, request) -> None:
    scn = request.getfixturevalue(scn_name)
    x0 = scn.initial.vector()
    x0_copy = x0.copy()
    rng = np.random.default_rng(5)
    for _ in range(20):
        att = rng.uniform(-np.deg2rad(4.0), np.deg2rad(4.0), size=3)
        rate = np.deg2rad(rng.uniform(-7e-3, 7e-3, size=3))  # ±7 mdeg/s
        mom = rng.uniform(-3000.0, 3000.0, size=3)
        x = perturbed_state(x0, attitude_rad=att, rate=rate, momentum=mom)
        assert_allclose(x0, x0_copy, atol=0)  # input untouched
        assert_allclose(
            _wrap(attitude.to_euler(x[6:10]) - attitude.to_euler(x0[6:10]) - att), 0.0, atol=1e-9
        )
        assert abs(np.linalg.norm(x[6:10]) - 1.0) < 1e-14
        assert_allclose(x[0:3], x0[0:3] + rate, rtol=0, atol=1e-18)
        assert_allclose(x[3:6], x0[3:6] + mom, rtol=0, atol=1e-9)
    # no perturbation: same attitude
    same = perturbed_state(x0)
    assert attitude.error_angle(same[6:10], x0[6:10]) < 1e-9
    assert_allclose(same[0:6], x0[0:6], atol=0)


@pytest.mark.parametrize(
    "x0",
    [
        np.zeros(9),
        np.zeros(11),
        np.array([0, 0, 0, 0, 0, 0, 1.0, 0, 0, np.nan]),
        np.array([0, 0, np.inf, 0, 0, 0, 1.0, 0, 0, 0]),
        np.zeros(10),  # zero quaternion
    ],
)
def test_bad_initial_state_raises(x0: np.ndarray, iss12, nominal12_z) -> None:
    with pytest.raises(ValueError):
        fly(iss12, nominal12_z, x0=x0)


def test_bad_horizon_raises(iss12, nominal12_z) -> None:
    cmds = control.nominal_commands(nominal12_z, iss12.inertia, iss12.kd, 10.0)
    with pytest.raises(ValueError):
        single.simulate(
            cmds,
            iss12.initial.vector(),
            100.0,
            100.0,
            _plant(iss12),
            iss12.inertia,
            iss12.kp,
            iss12.kd,
            _target(iss12),
        )


# -- 13A.1 -------------------------------------------------------------------------------------


@pytest.mark.parametrize("which", ["nominal13_z", "nominal13_s"])
def test_fly_13a1_nominal(which: str, request, iss13) -> None:
    nominal = request.getfixturevalue(which)
    res = fly(iss13, nominal)
    node_peak = float(nominal.momentum_norm.max())
    print(
        f"\n{which}: attitude error {res.attitude_error_deg:.5f} deg, "
        f"rate error {res.rate_error_mdeg_s:.4f} mdeg/s, momentum error {res.momentum_error:.1f}, "
        f"peak {res.peak_momentum:.1f} vs nominal node peak {node_peak:.1f} "
        f"({100 * (res.peak_momentum / node_peak - 1):+.2f} %)"
    )
    assert not res.saturated
    assert np.isfinite([res.attitude_error_deg, res.rate_error, res.momentum_error]).all()
    assert np.all(np.isfinite(res.states))


# -- plant differing from the optimiser's model --------------------------------------------


def test_fly_with_unmodelled_inertia_error_and_bias(iss12, nominal12_z, flight12_z) -> None:
    """The plant flies J + ΔJ and a bias torque; the PD law keeps the optimiser's J."""
    exact = flight12_z  # fly(iss12, nominal12_z)
    same = fly(iss12, nominal12_z, plant=_plant(iss12))
    # (equal to round-off only: the commands come from BLAS-evaluated interpolation)
    assert same.attitude_error_deg == pytest.approx(exact.attitude_error_deg, rel=1e-8)
    assert same.peak_momentum == pytest.approx(exact.peak_momentum, rel=1e-12)
    j = np.asarray(iss12.inertia)
    plant = _plant(iss12, inertia_error=0.05 * j, bias_torque=np.array([0.5, -0.5, 0.5]))
    res = fly(iss12, nominal12_z, plant=plant)
    print(
        f"\n+5 % inertia, 0.5 ft·lbf bias: attitude error {res.attitude_error_deg:.4f} deg, "
        f"momentum error {res.momentum_error:.1f}, peak {res.peak_momentum_pct:.1f} %"
    )
    assert np.all(np.isfinite(res.states))
    assert res.momentum_error > exact.momentum_error + 100.0  # the bias was felt
    # torques reported are the PD law with the controller's (nominal) inertia
    cmds = control.nominal_commands(nominal12_z, j, iss12.kd, iss12.command_interval)
    # away from command updates (a point at an update is the end of the previous hold)
    phase = res.times / iss12.command_interval
    inner = (res.times < nominal12_z.tf - 1.0) & (np.abs(phase - np.round(phase)) > 1e-6)
    k = np.array([cmds.index_at(t) for t in res.times[inner]])
    s = res.states[inner]
    u = control.pd_torque(
        s[:, 6:10], s[:, 0:3], cmds.quaternions[k], cmds.rates[k], j, iss12.kp, iss12.kd
    )
    u = dynamics.saturate_torque(u, s[:, 3:6], iss12.h_sat)
    assert_allclose(res.torques[inner], u, rtol=1e-12, atol=1e-12 * np.abs(u).max())


def test_start_above_capacity_is_saturated_at_t0(iss12, nominal12_z) -> None:
    """A run that starts at |h| > h_sat is saturated from t0 (docs/method.md §2: "the time it
    saturated" is the first time |h| ≥ h_sat; SimulationResult: "first time it did")."""
    x0 = iss12.initial.vector().copy()
    x0[3:6] *= 1.01 * iss12.h_sat / np.linalg.norm(x0[3:6])
    res = fly(iss12, nominal12_z, x0=x0)
    h_norm = np.linalg.norm(res.states[:, 3:6], axis=1)
    assert res.saturated
    assert res.saturation_time_s == nominal12_z.t0
    assert res.peak_momentum == iss12.h_sat and res.peak_momentum_pct == 100.0
    assert h_norm.max() <= h_norm[0] * (1.0 + 1e-7)  # cannot grow beyond where it started
