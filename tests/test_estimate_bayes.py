"""The Bayesian model-error estimate (docs/method.md §12.3) from simulated noisy flights."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.interpolate import CubicSpline
from scipy.stats import chi2

from zpm import fly, scenario
from zpm.correction.estimate import (
    Accumulator,
    ModelPrior,
    estimate_flight,
)
from zpm.correction.laws import CorrectionError
from zpm.dynamics import PlantModel
from zpm.navigation import Navigator
from zpm.nominal.solution import Solution
from zpm.sensors import SensorModel

#: issue 20's fine sensors; the gyro bias is left to the navigation test below
FINE = SensorModel(attitude_deg=0.01, rate_mdeg_s=0.05, momentum=10.0)
ELEMENTS = ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))


@pytest.fixture(scope="module")
def flown(
    iss12: scenario.Scenario, nominal12_s: Solution
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A flight of a plant with a known ±5 % inertia error and bias, true states at 1 Hz."""
    j = np.asarray(iss12.inertia)
    rng = np.random.default_rng(7)
    r = rng.uniform(-0.05, 0.05, (3, 3))
    dj = j * (r + r.T) / 2.0
    tau = rng.uniform(-0.5, 0.5, 3)
    plant = PlantModel(
        inertia=j, orbit_rate=iss12.orbit_rate, h_sat=iss12.h_sat, inertia_error=dj, bias_torque=tau
    )
    f = fly(iss12, nominal12_s, plant=plant)
    times, first = np.unique(f.times, return_index=True)
    t = np.arange(0.0, times[-1] + 1e-9, FINE.interval)
    x = CubicSpline(times, f.states[first])(t)
    x[:, 6:10] /= np.linalg.norm(x[:, 6:10], axis=1, keepdims=True)
    truth = np.concatenate([[dj[r_, c] for r_, c in ELEMENTS], tau])
    return t, x, j, truth


def test_prior_is_checked_and_is_the_estimate_before_any_window() -> None:
    with pytest.raises(CorrectionError, match="prior: inertia_frac must be positive"):
        ModelPrior(inertia_frac=0.0)
    with pytest.raises(CorrectionError, match="prior: bias_torque must be a number"):
        ModelPrior(bias_torque="1")  # type: ignore[arg-type]
    j = np.diag([2.0e7, 3.0e7, 4.0e7])
    est = Accumulator(j, 1.1e-3, 2, noise=FINE).estimate()
    assert est.windows == 0 and not est.trusted.any()
    sd = ModelPrior().std(j)
    # a diagonal model: the products of inertia get the floor, 1 % of J_ref, not zero
    assert sd[3:6] == pytest.approx(0.1 * 0.01 * 3.0e7)
    assert est.std is not None
    assert est.std[0] == pytest.approx(sd, rel=1e-9)
    assert np.array_equal(est.parameters, np.zeros((2, 9)))


def test_without_noise_the_least_squares_is_unchanged(
    flown: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray], iss12: scenario.Scenario
) -> None:
    t, x, j, _ = flown
    plain = estimate_flight(t, x, j, iss12.orbit_rate)
    assert plain.covariance is None and plain.std is None and plain.delta_inertia_std is None
    # the batched (S, T, 10) form is the same regression
    batched = estimate_flight(t, np.stack([x, x]), j, iss12.orbit_rate)
    assert np.allclose(batched.parameters, plain.parameters, rtol=1e-9, atol=1e-9)


def test_posterior_recovers_a_known_error_from_a_noisy_flight(
    flown: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray], iss12: scenario.Scenario
) -> None:
    t, x, j, truth = flown
    z = FINE.stream(iss12.name, "inertia", 0, [0]).measure_history(x)
    est = estimate_flight(t, z, j, iss12.orbit_rate, noise=FINE)
    assert est.trusted[0] and est.std is not None
    assert est.delta_inertia_std is not None and est.bias_torque_std is not None
    assert est.bias_torque_std[0] == pytest.approx(est.std[0, 6:9])
    dev = est.parameters[0] - truth
    zscore = dev / est.std[0]
    assert np.all(np.abs(zscore) <= 3.0)  # each element (a 9-element 2σ would fail 37 %)
    cov = est.covariance
    assert cov is not None
    assert dev @ np.linalg.solve(cov[0], dev) <= chi2.ppf(0.99, 9)
    # the data, not the prior, set the estimate: every σ well inside the prior's
    assert np.all(est.std[0] < 0.8 * ModelPrior().std(j))


def test_posterior_standard_deviations_are_consistent_over_seeds(
    flown: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray], iss12: scenario.Scenario
) -> None:
    t, x, j, truth = flown
    s = 40
    z = FINE.stream(iss12.name, "inertia", 1, range(s)).measure_history(
        np.broadcast_to(x, (s,) + x.shape)
    )
    est = estimate_flight(t, z, j, iss12.orbit_rate, noise=FINE)
    assert est.std is not None
    zscore = (est.parameters - truth) / est.std
    assert np.mean(np.abs(zscore) <= 2.0) >= 0.90
    # and not by overstated σ: the scatter of the estimates is most of the reported σ
    ratio = np.std(est.parameters, axis=0) / np.median(est.std, axis=0)
    assert np.all(ratio > 0.5) and np.all(ratio < 1.5)


def test_coarse_sensors_stay_consistent(
    flown: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray], iss12: scenario.Scenario
) -> None:
    """Issue 20's coarse gyro: the regressors' own noise is removed (errors in variables)."""
    t, x, j, truth = flown
    s = 40
    coarse = SensorModel(attitude_deg=0.1, rate_mdeg_s=0.5, momentum=10.0)
    z = coarse.stream(iss12.name, "inertia", 4, range(s)).measure_history(
        np.broadcast_to(x, (s,) + x.shape)
    )
    est = estimate_flight(t, z, j, iss12.orbit_rate, noise=coarse)
    assert est.std is not None
    zscore = (est.parameters - truth) / est.std
    assert np.mean(np.abs(zscore) <= 2.0) >= 0.90
    # no systematic pull: the mean z of every element within 4 standard errors of 0
    assert np.all(np.abs(zscore.mean(axis=0)) <= 4.0 / np.sqrt(s))


@pytest.mark.slow
def test_navigated_states_give_a_consistent_estimate(
    flown: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray], iss12: scenario.Scenario
) -> None:
    """The whole chain: sensors with a gyro bias, the MEKF, then the estimate."""
    t, x, j, truth = flown
    s = 20
    model = SensorModel(attitude_deg=0.01, rate_mdeg_s=0.05, gyro_bias_mdeg_s=0.01, momentum=10.0)
    z = model.stream(iss12.name, "inertia", 2, range(s)).measure_history(
        np.broadcast_to(x, (s,) + x.shape)
    )
    navigated, _ = Navigator(model, iss12.orbit_rate, s).run(t, z)
    est = estimate_flight(t, navigated, j, iss12.orbit_rate, noise=model)
    assert est.std is not None
    assert np.mean(np.abs((est.parameters - truth) / est.std) <= 2.0) >= 0.90
