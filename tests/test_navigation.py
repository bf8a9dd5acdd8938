"""The multiplicative EKF (docs/method.md §12.2) on analytic rotations."""

from __future__ import annotations

import numpy as np
from scipy.linalg import expm
from scipy.spatial.transform import Rotation
from scipy.stats import chi2

from zpm.attitude import from_scipy
from zpm.navigation import Navigator, Sensing, _cross_matrix, attitude_error, transition
from zpm.sensors import SensorModel

FINE = SensorModel(attitude_deg=0.01, rate_mdeg_s=0.05, gyro_bias_mdeg_s=0.01, momentum=10.0)
RATE = np.radians([0.05, -0.03, 0.08])  # rad/s, about ISS maneuver rates


def _constant_rate(n: int, dt: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Exact states of a constant-rate rotation (no orbit): q(t) = q₀ ⊗ exp(ω t)."""
    t = np.arange(n) * dt
    q0 = Rotation.from_euler("xyz", [10.0, 20.0, 30.0], degrees=True)
    x = np.zeros((n, 10))
    x[:, 0:3] = RATE
    x[:, 3:6] = 1000.0
    x[:, 6:10] = from_scipy(q0 * Rotation.from_rotvec(t[:, None] * RATE))
    return t, x


def _filter(model: SensorModel, samples: int, n: int, seed: int = 0):  # type: ignore[no-untyped-def]
    t, x = _constant_rate(n)
    stream = model.stream("analytic", "navigation", seed, range(samples))
    z = stream.measure_history(np.broadcast_to(x, (samples,) + x.shape))
    nav = Navigator(model, 0.0, samples)
    est, cov = nav.run(t, z)
    err = attitude_error(est[..., 6:10], np.broadcast_to(x[:, 6:10], est[..., 6:10].shape))
    return nav, stream, est, cov, err


def test_transition_matches_the_matrix_exponential() -> None:
    w = np.random.default_rng(1).normal(size=(5, 3)) * 2e-3
    f = np.zeros((5, 6, 6))
    f[:, :3, :3] = -_cross_matrix(w)
    f[:, :3, 3:] = -np.eye(3)
    assert np.abs(expm(f * 1.0) - transition(w, 1.0)).max() < 1e-8


def test_filter_converges_on_a_constant_rate_rotation() -> None:
    """A gyro with a large bias and no white noise: the bias is found, the attitude follows."""
    model = SensorModel(attitude_deg=0.01, gyro_bias_mdeg_s=1.0)
    nav, stream, est, cov, err = _filter(model, 4, 1200)
    bias_err = np.abs(nav.bias - stream.gyro_bias)
    assert np.all(np.abs(stream.gyro_bias) > 0.0)
    assert bias_err.max() < 0.01 * np.abs(stream.gyro_bias).max()
    assert np.all(bias_err < 3.0 * np.sqrt(np.einsum("sii->si", nav.covariance[:, 3:, 3:])))
    # after 600 s the filtered attitude is better than one star-tracker sample
    late = np.abs(err[:, 600:])
    assert late.max() < 2.0 * model.sigma_attitude
    assert np.sqrt(np.mean(late**2)) < 0.5 * model.sigma_attitude
    # the navigated rate is the gyro less the estimated bias: the true rate
    assert np.abs(est[:, -1, 0:3] - RATE).max() < 0.01 * np.abs(stream.gyro_bias).max()


def test_nees_is_within_its_chi2_bounds_over_a_flight() -> None:
    s, n = 50, 1500
    nav, stream, _, cov, err = _filter(FINE, s, n, seed=11)
    nees = np.einsum("ski,skij,skj->sk", err, np.linalg.inv(cov), err).mean(axis=0)
    lo, hi = chi2.ppf([0.025, 0.975], 3 * s) / s
    inside = np.mean((nees >= lo) & (nees <= hi))
    # consecutive NEES are strongly correlated (the filter averages ~100 star-tracker
    # samples), so the fraction inside scatters widely around 95 %; the flight mean is
    # a much tighter statistic, held to the per-time bounds
    assert inside >= 0.8
    assert lo <= nees.mean() <= hi
    # final attitude knowledge error within 2 σ of the star tracker, every sample and axis
    assert np.abs(err[:, -1]).max() <= 2.0 * FINE.sigma_attitude
    # and within the filter's own 2 σ in about 95 % of samples and axes
    sigma = np.sqrt(np.einsum("sii->si", cov[:, -1]))
    assert np.mean(np.abs(err[:, -1]) <= 2.0 * sigma) >= 0.85
    # the gyro bias too: NEES of δb within the 99 % bounds at the end
    eb = nav.bias - stream.gyro_bias
    nees_b = np.einsum("si,sij,sj->s", eb, np.linalg.inv(nav.covariance[:, 3:, 3:]), eb).mean()
    assert chi2.ppf(0.005, 3 * s) / s <= nees_b <= chi2.ppf(0.995, 3 * s) / s


def test_zero_noise_navigation_is_the_truth() -> None:
    nav, _, est, _, err = _filter(SensorModel.none(), 2, 50)
    _, x = _constant_rate(50)
    assert np.abs(err).max() < 1e-12
    assert np.array_equal(est[:, :, 0:6], np.broadcast_to(x[:, 0:6], est[:, :, 0:6].shape))


def test_sensing_is_the_stream_and_filter_in_step_and_the_identity_without_noise() -> None:
    t, x = _constant_rate(30)
    xs = np.broadcast_to(x, (3,) + x.shape)
    sensing = Sensing(FINE, 0.0, "analytic", "navigation", 0, [4, 1, 7])
    got = np.stack([sensing.observe(xs[:, k]) for k in range(t.size)], axis=1)
    z = FINE.stream("analytic", "navigation", 0, [4, 1, 7]).measure_history(xs)
    expected, _ = Navigator(FINE, 0.0, 3).run(t, z)
    assert np.array_equal(got, expected)
    exact = Sensing(SensorModel.none(), 0.0, "analytic", "navigation", 0, [4, 1, 7])
    for k in range(5):
        assert np.array_equal(exact.observe(xs[:, k]), xs[:, k])


def _gyro_only(rates: np.ndarray, sigma_rate: float) -> Navigator:
    """A filter fed gyro samples ``rates`` (K, S, 3) at 1 Hz, star tracker at identity."""
    from zpm.navigation import PLANNING_RATE_WINDOW_S

    assert PLANNING_RATE_WINDOW_S >= 2.0
    model = SensorModel(attitude_deg=0.01, rate_mdeg_s=sigma_rate, rate_hz=1.0)
    k, samples, _ = rates.shape
    nav = Navigator(model, orbit_rate=0.0, samples=samples)
    z = np.zeros((samples, 10))
    z[:, 6] = 1.0
    for j in range(k):
        z[:, 0:3] = rates[j]
        if j == 0:
            nav.start(z)
        else:
            nav.propagate(1.0, z)
            nav.update(z)
    return nav


def test_the_planning_rate_is_the_gyros_line_at_the_latest_sample() -> None:
    # an exactly linear rate: the line fit returns it at the latest sample (no lag), while
    # the filter's own bias estimate is taken off both rates alike
    t = np.arange(100, dtype=float)
    truth = 1e-4 + 3e-7 * t
    rates = np.repeat(truth[:, None, None], 3, axis=2)
    nav = _gyro_only(rates, 0.05)
    np.testing.assert_allclose(nav.planning_rate() + nav.bias, truth[-1], rtol=1e-12, atol=0)
    np.testing.assert_allclose(nav.rate + nav.bias, truth[-1], rtol=1e-15, atol=0)
    # with one sample there is no line: the latest gyro sample
    first = _gyro_only(rates[:1], 0.05)
    np.testing.assert_array_equal(first.planning_rate(), first.rate)


def test_the_planning_rate_cuts_the_gyros_white_noise_by_the_lines_factor() -> None:
    from zpm.navigation import PLANNING_RATE_WINDOW_S

    n = int(round(PLANNING_RATE_WINDOW_S))  # samples in the window at 1 Hz
    rng = np.random.default_rng(5)
    sigma = 1e-5  # rad/s
    rates = sigma * rng.standard_normal((n + 10, 4000, 3))
    nav = _gyro_only(rates, np.degrees(sigma) * 1e3)
    line = (nav.planning_rate() + nav.bias).ravel() / sigma
    raw = (nav.rate + nav.bias).ravel() / sigma
    expected = np.sqrt((4 * n - 2) / (n * (n + 1)))  # the LS line's σ at its end, per σ_ω
    assert abs(np.std(raw) - 1.0) < 0.03
    assert abs(np.std(line) / expected - 1.0) < 0.03
