"""Sensor model and measurement streams (docs/method.md §12.1)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import zpm
from zpm.attitude import from_scipy, multiply
from zpm.navigation import attitude_error
from zpm.sensors import BLOCK, SensorError, SensorModel

FINE = SensorModel(attitude_deg=0.01, rate_mdeg_s=0.05, gyro_bias_mdeg_s=0.01, momentum=10.0)


def _history(n: int) -> np.ndarray:
    t = np.arange(n, dtype=float)
    w = np.radians([0.05, -0.03, 0.08])
    x = np.zeros((n, 10))
    x[:, 0:3] = w
    x[:, 3:6] = [1000.0, -2000.0, 500.0]
    x[:, 6:10] = from_scipy(Rotation.from_rotvec(t[:, None] * w))
    return x


def test_from_items_parses_cli_pairs_and_names_bad_keys() -> None:
    m = SensorModel.from_items([("attitude_deg", "0.01"), ("rate_hz", 2), ("momentum", 10.0)])
    assert m == SensorModel(attitude_deg=0.01, momentum=10.0, rate_hz=2.0)
    assert SensorModel.from_mapping(m.as_dict()) == m
    assert issubclass(SensorError, zpm.ZpmError) and issubclass(SensorError, ValueError)
    with pytest.raises(SensorError, match="unknown key 'attitude'"):
        SensorModel.from_items([("attitude", 0.1)])
    with pytest.raises(SensorError, match="rate_mdeg_s is given twice"):
        SensorModel.from_items([("rate_mdeg_s", 0.1), ("rate_mdeg_s", 0.2)])
    with pytest.raises(SensorError, match="momentum must be a number"):
        SensorModel.from_items([("momentum", "ten")])
    with pytest.raises(SensorError, match="attitude_deg must be zero or positive"):
        SensorModel(attitude_deg=-0.1)
    with pytest.raises(SensorError, match="rate_hz must be between"):
        SensorModel(rate_hz=0.0)
    with pytest.raises(SensorError, match="gyro_bias_mdeg_s must be finite"):
        SensorModel(gyro_bias_mdeg_s=float("nan"))
    with pytest.raises(SensorError, match="attitude_deg = 1e\\+09 is beyond"):
        SensorModel(attitude_deg=1e9)
    for items in ([("x", 1.0)], [("momentum", 1.0)] * 2):
        with pytest.raises(SensorError) as info:
            SensorModel.from_items(items)
        assert "\n" not in str(info.value)


def test_no_noise_is_the_identity_bit_for_bit() -> None:
    x = _history(600)
    stream = SensorModel.none().stream("iss-12a1-yaw90", "attitude", 0, [0])
    assert SensorModel.none().is_zero and not FINE.is_zero
    assert np.array_equal(stream.measure_history(x), x)
    assert np.array_equal(stream.measure_one(17, x[17]), x[17])


def test_noise_has_the_modelled_statistics() -> None:
    s = 400
    x = _history(300)
    stream = FINE.stream("iss-12a1-yaw90", "window", 3, range(s))
    z = stream.measure_history(np.broadcast_to(x, (s,) + x.shape))
    dw = z[:, :, 0:3] - x[:, 0:3] - stream.gyro_bias[:, None, :]
    dh = z[:, :, 3:6] - x[:, 3:6]
    dq = attitude_error(np.broadcast_to(x[:, 6:10], z[..., 6:10].shape), z[..., 6:10])
    # 360,000 draws each: sample σ within 1 % of the model's
    assert np.std(dw) == pytest.approx(FINE.sigma_rate, rel=0.01)
    assert np.std(dh) == pytest.approx(FINE.sigma_momentum, rel=0.01)
    assert np.std(dq) == pytest.approx(FINE.sigma_attitude, rel=0.01)
    # 1,200 bias draws: σ within 6 % (4 standard errors)
    assert np.std(stream.gyro_bias) == pytest.approx(FINE.sigma_bias, rel=0.06)
    # the bias is constant over the flight
    assert np.allclose(dw.mean(axis=1), 0.0, atol=5 * FINE.sigma_rate / np.sqrt(300))
    assert np.allclose(np.linalg.norm(z[..., 6:10], axis=-1), 1.0, atol=1e-12)


def test_a_samples_noise_is_the_same_in_any_chunk_and_order() -> None:
    x = _history(2 * BLOCK + 10)
    xs = np.broadcast_to(x, (8,) + x.shape)
    whole = FINE.stream("iss-13a1-recovery", "bias", 5, range(8)).measure_history(xs)
    for chunk in ([5, 6, 7], [2], [7, 0, 3]):
        stream = FINE.stream("iss-13a1-recovery", "bias", 5, chunk)
        part = stream.measure_history(xs[: len(chunk)])
        assert np.array_equal(part, whole[chunk])
        # measurement by measurement, backwards, across blocks: the same bits
        for k in (2 * BLOCK + 9, BLOCK, BLOCK - 1, 0):
            assert np.array_equal(stream.measure(k, xs[: len(chunk), k]), whole[chunk, k])
    one = FINE.stream("iss-13a1-recovery", "bias", 5, [4])
    assert np.array_equal(one.measure_one(300, x[300]), whole[4, 300])
    other = FINE.stream("iss-13a1-recovery", "bias", 6, range(8)).measure_history(xs)
    assert not np.array_equal(other, whole)
    assert not np.array_equal(
        FINE.stream("iss-12a1-yaw90", "bias", 5, range(8)).measure_history(xs), whole
    )


@pytest.mark.parametrize(
    "model",
    [
        FINE,
        SensorModel(gyro_bias_mdeg_s=0.1),  # σ_ω = 0: the rate term is ±0.0, added all the same
        SensorModel(attitude_deg=0.1),
        SensorModel(momentum=3.0, rate_hz=2.0),
    ],
    ids=["fine", "bias", "attitude", "momentum"],
)
def test_measurements_are_the_documented_formula_of_the_noise_bit_for_bit(
    model: SensorModel,
) -> None:
    """``[ω + b + σ_ω η, h + σ_h η, q ⊗ δq(σ_q η)]`` of :meth:`SensorStream.noise`, with
    :func:`zpm.attitude.multiply` and SciPy's rotation vector: the stream's block-wise terms
    and written-out product give the same bits, whatever the measurements asked for."""
    x = _history(2 * BLOCK + 10)
    x[:40, 6:10] = [1.0, 0.0, 0.0, 0.0]  # exact zeros in the product
    x[:20, 0:6] = 0.0
    xs = np.stack([x, x[::-1]])
    stream = model.stream("iss-12a1-yaw90", "flight", 3, [4, 9])
    ks = np.arange(x.shape[0])
    eta = stream.noise(ks)
    want = xs.copy()
    if model.sigma_rate > 0.0 or model.sigma_bias > 0.0:
        want[..., 0:3] = (
            xs[..., 0:3] + stream.gyro_bias[:, None, :] + model.sigma_rate * eta[..., 3:6]
        )
    if model.sigma_momentum > 0.0:
        want[..., 3:6] = xs[..., 3:6] + model.sigma_momentum * eta[..., 6:9]
    if model.sigma_attitude > 0.0:
        rotvec = (model.sigma_attitude * eta[..., 0:3]).reshape(-1, 3)
        dq = from_scipy(Rotation.from_rotvec(rotvec)).reshape(xs.shape[:2] + (4,))
        want[..., 6:10] = multiply(xs[..., 6:10], dq)
    got = stream.measure_history(xs)
    assert got.tobytes() == want.tobytes()
    for first, count in ((BLOCK - 3, 7), (2 * BLOCK, 10), (5, 0)):
        part = stream.measure_history(xs[:, first : first + count], first=first)
        assert part.tobytes() == want[:, first : first + count].tobytes()
    for k in (2 * BLOCK + 9, BLOCK, 17, 0):
        assert stream.measure(k, xs[:, k]).tobytes() == want[:, k].tobytes()
