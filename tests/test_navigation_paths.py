"""The filter's two paths (docs/method.md §12.2): the attitude and bias arithmetic sample by
sample on Python floats (small batches) and on NumPy arrays (large ones) give the same
bits, every branch included (the small-angle series, the quaternion's sign flip, the held
gyro sample)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from zpm.attitude import from_scipy
from zpm.navigation import FLOAT_SAMPLES, Navigator, Sensing
from zpm.sensors import SensorModel

FINE = SensorModel(
    attitude_deg=0.01, rate_mdeg_s=0.05, gyro_bias_mdeg_s=0.01, momentum=10.0, rate_hz=1.0
)
COARSE = SensorModel(
    attitude_deg=0.1, rate_mdeg_s=0.5, gyro_bias_mdeg_s=0.1, momentum=10.0, rate_hz=1.0
)
# a perfect star tracker (the filter's floor σ) under a noisy gyro
GYRO_ONLY = SensorModel(rate_mdeg_s=0.5, gyro_bias_mdeg_s=0.1)


def _measurements(samples: int, count: int, seed: int) -> np.ndarray:
    """Measurements (S, K, 10) of tumbling samples: sample 0's measured quaternion has its
    sign flipped every other step; the last of two or more is at rest with a star tracker
    that reads the estimate exactly (the small-angle series of every map)."""
    rng = np.random.default_rng(seed)
    t = np.arange(count, dtype=float)
    rate = rng.normal(0.0, 2e-3, (samples, 3))
    turn = rate[:, None, :] * t[None, :, None]
    q0 = Rotation.random(samples, random_state=seed)
    q = np.stack([from_scipy(q0[s] * Rotation.from_rotvec(turn[s])) for s in range(samples)])
    z = np.empty((samples, count, 10))
    z[..., 0:3] = rate[:, None, :] + 1e-5 * rng.standard_normal((samples, count, 3))
    z[..., 3:6] = 100.0 * rng.standard_normal((samples, count, 3))
    z[..., 6:10] = q * np.exp(1e-4 * rng.standard_normal((samples, count, 1)))  # not unit
    z[0, 1::2, 6:10] *= -1.0
    if samples > 1:
        z[-1, :, 0:3] = 0.0
        z[-1, :, 6:10] = [1.0, 0.0, 0.0, 0.0]
    return z


def _bits(a: np.ndarray, b: np.ndarray) -> None:
    np.testing.assert_array_equal(a, b)
    assert a.tobytes() == b.tobytes()  # signed zeros too


@pytest.mark.parametrize("model", [FINE, COARSE, GYRO_ONLY], ids=["fine", "coarse", "gyro"])
@pytest.mark.parametrize("samples", [1, 3, FLOAT_SAMPLES + 1])
@pytest.mark.parametrize("orbit_rate", [0.0, 1.13e-3])
def test_float_and_numpy_paths_give_the_same_bits(
    model: SensorModel, samples: int, orbit_rate: float
) -> None:
    """With no orbit the sample at rest keeps q̂ = 1 exactly: zero innovations and turns."""
    z = _measurements(samples, 60, seed=samples)
    t = np.cumsum(np.r_[0.0, np.full(59, 1.0)])
    t[30:] += 0.5  # a longer interval once
    navs = [Navigator(model, orbit_rate, samples, floats=f) for f in (False, True)]
    runs = [nav.run(t, z) for nav in navs]
    for a, b in zip(runs[0], runs[1], strict=True):
        _bits(a, b)
    # the filter did something: its attitude is not the star tracker's
    assert np.all(np.abs(np.abs(runs[0][0][0, 1:, 6:10]) - np.abs(z[0, 1:, 6:10])) > 0.0)
    # propagation with the gyro sample held (no measurement given), then an update
    for nav in navs:
        nav.propagate(2.0)
        nav.update(z[:, 0])
    for name in ("q", "bias", "covariance", "_last"):
        _bits(getattr(navs[0], name), getattr(navs[1], name))
    _bits(navs[0].state(), navs[1].state())
    assert navs[0].updates == navs[1].updates == 60


@pytest.mark.parametrize("samples", [1, 3])
def test_sensing_gives_the_same_bits_on_either_path(samples: int) -> None:
    """:meth:`Sensing.observe_history` in pieces (the float path's own loop,
    :meth:`Navigator.filter_history`) and :meth:`Sensing.observe` one by one."""
    truth = _measurements(samples, 40, seed=9)
    truth[..., 6:10] /= np.linalg.norm(truth[..., 6:10], axis=-1, keepdims=True)
    got = []
    for floats in (False, True):
        sensing = Sensing(COARSE, 1.13e-3, "analytic", "paths", 2, range(samples))
        sensing.navigator = Navigator(COARSE, 1.13e-3, samples, floats=floats)
        a = sensing.observe_history(truth[:, :1])
        b = sensing.observe_history(truth[:, 1:25])
        nav = sensing.navigator
        after = (sensing.planning_state(), nav.q, nav.bias, nav._last, nav.covariance)
        c = [sensing.observe(truth[:, k]) for k in range(25, 40)]
        got.append((*a, *b, *after, np.array(c), nav.covariance, sensing.planning_state()))
    for a, b in zip(*got, strict=True):
        _bits(a, b)


def test_small_batches_take_the_float_path() -> None:
    assert Navigator(FINE, 1e-3, 1).floats
    assert Navigator(FINE, 1e-3, FLOAT_SAMPLES).floats
    assert not Navigator(FINE, 1e-3, FLOAT_SAMPLES + 1).floats
    assert not Navigator(FINE, 1e-3, 1, floats=False).floats
    sensing = Sensing(FINE, 1e-3, "analytic", "paths", 0, range(FLOAT_SAMPLES + 1))
    assert not sensing.navigator.floats
