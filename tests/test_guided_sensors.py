"""Guided flights with sensors (docs/method.md §12.4): what the guidance sees is navigated."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from zpm import scenario
from zpm.correction.estimate import ModelError
from zpm.correction.guidance import GuidedFlight, fly_guided
from zpm.correction.laws import CorrectionError
from zpm.dynamics import PlantModel
from zpm.navigation import Sensing, _cross_matrix, _exp, _rodrigues, _rotvec
from zpm.nominal.solution import Solution
from zpm.sensors import SensorModel

FINE = SensorModel(
    attitude_deg=0.01, rate_mdeg_s=0.05, gyro_bias_mdeg_s=0.01, momentum=10.0, rate_hz=1.0
)


def _plant(s: scenario.Scenario, seed: int) -> tuple[PlantModel, np.ndarray]:
    """A vehicle with a known ±5 % inertia error and ±0.5 bias; also θ (9,)."""
    j = np.asarray(s.inertia)
    rng = np.random.default_rng(seed)
    r = rng.uniform(-0.05, 0.05, (3, 3))
    dj = j * (r + r.T) / 2.0
    tau = rng.uniform(-0.5, 0.5, 3)
    plant = PlantModel(
        inertia=j, orbit_rate=s.orbit_rate, h_sat=s.h_sat, inertia_error=dj, bias_torque=tau
    )
    elements = [dj[a, b] for a, b in ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))]
    return plant, np.concatenate([elements, tau])


def _same(a: GuidedFlight, b: GuidedFlight) -> None:
    assert np.array_equal(a.flight.times, b.flight.times)
    assert np.array_equal(a.flight.states, b.flight.states)
    assert np.array_equal(a.flight.torques, b.flight.torques)
    assert [u.planned_peak for u in a.updates] == [u.planned_peak for u in b.updates]
    for ua, ub in zip(a.updates, b.updates, strict=True):
        assert (ua.estimate is None) == (ub.estimate is None)
        if ua.estimate is not None and ub.estimate is not None:
            assert np.array_equal(ua.estimate.parameters, ub.estimate.parameters)


def test_zero_noise_flies_the_noise_free_flight_bit_for_bit(
    iss12: scenario.Scenario, nominal12_s: Solution
) -> None:
    plant, _ = _plant(iss12, 3)
    today = fly_guided(iss12, nominal12_s, "bounded", plant=plant)
    assert today.navigation is None
    for sensors in (None, SensorModel.none(), SensorModel(rate_hz=4.0)):
        _same(fly_guided(iss12, nominal12_s, "bounded", plant=plant, sensors=sensors), today)
    zero = Sensing(SensorModel.none(), iss12.orbit_rate, iss12.name, "inertia05", 0, [3])
    _same(fly_guided(iss12, nominal12_s, "bounded", plant=plant, sensors=zero), today)


def test_sensors_are_checked(iss12: scenario.Scenario, nominal12_s: Solution) -> None:
    with pytest.raises(CorrectionError, match="sensors: must be a zpm.sensors.SensorModel"):
        fly_guided(iss12, nominal12_s, "open", sensors={"attitude_deg": 0.1})  # type: ignore[arg-type]
    two = Sensing(FINE, iss12.orbit_rate, iss12.name, "attitude", 0, [0, 1])
    with pytest.raises(CorrectionError, match="of one sample; got 2 samples"):
        fly_guided(iss12, nominal12_s, "open", sensors=two)


@pytest.fixture(scope="module")
def noisy(iss12: scenario.Scenario, nominal12_s: Solution) -> tuple[GuidedFlight, np.ndarray]:
    plant, truth = _plant(iss12, 3)
    return fly_guided(iss12, nominal12_s, "bounded", plant=plant, sensors=FINE), truth


def test_a_noisy_flight_navigates_and_estimates_within_its_uncertainty(
    noisy: tuple[GuidedFlight, np.ndarray],
) -> None:
    flight, truth = noisy
    nav = flight.navigation
    assert nav is not None and nav.times.size == 6001
    # the guidance saw navigated states, not the truth
    assert not np.array_equal(nav.states, nav.truth)
    # final attitude knowledge within 2 σ_attitude of the star tracker
    err = np.linalg.norm(nav.attitude_errors[-1])
    assert err <= 2.0 * FINE.sigma_attitude
    # the plant is flown on the true state: it still ends at the target
    assert flight.flight.attitude_error_deg < 0.05 and not flight.flight.saturated
    last = flight.updates[-1].estimate
    assert last is not None and last.std is not None and last.posterior is not None
    # the posterior mean (before shrinking) holds the truth within 2σ, most elements
    within = np.abs(last.posterior[0] - truth) <= 2.0 * last.std[0]
    assert within.sum() >= 8, (last.posterior[0], truth, last.std[0])


def test_the_estimate_and_its_std_are_reported(noisy: tuple[GuidedFlight, np.ndarray]) -> None:
    flight, _ = noisy
    out = json.loads(json.dumps(flight.summary()))
    assert out["sensors"] == FINE.as_dict()
    assert out["navigation"]["measurements"] == 6001
    first = out["updates"][1]["estimate"]
    for key in ("delta_inertia_std", "bias_torque_std", "posterior_bias_torque"):
        assert key in first
    assert np.all(np.asarray(first["bias_torque_std"]) > 0.0)


def test_significant_shrinks_by_the_posterior_std() -> None:
    theta = np.array([[0.0, 1.0, 2.0, 10.0, -1.0, 0.0, 3.0, -0.1, 0.0]])
    sd = np.array([[1.0, 1.0, 1.0, 1.0, 2.0, 1.0, 1.0, 1.0, 0.0]])
    from zpm.correction.estimate import _inertia_matrix

    est = ModelError(
        _inertia_matrix(theta[:, :6]), theta[:, 6:], 3, np.ones(1), np.ones(1, bool),
        np.diag(sd[0] ** 2)[None],
    )  # fmt: skip
    used = est.significant()
    factor = np.array([0.0, 0.5, 0.8, 100 / 101, 0.2, 0.0, 0.9, 0.01 / 1.01, 0.0])
    assert np.allclose(used.parameters, theta * factor, rtol=1e-14, atol=0.0)
    assert np.array_equal(used.posterior, theta)
    assert used.covariance is est.covariance
    # a wild estimate lost in its own uncertainty hardly moves the plan
    wild = ModelError(
        np.zeros((1, 3, 3)), np.array([[40.0, 0.0, 0.0]]), 10, np.ones(1), np.ones(1, bool),
        np.diag(np.r_[np.ones(6), 200.0**2, 1.0, 1.0])[None],
    )  # fmt: skip
    assert wild.significant().bias_torque[0, 0] < 2.0
    plain = ModelError.zero()
    assert plain.significant() is plain


def test_the_filters_maps_are_scipys() -> None:
    rng = np.random.default_rng(1)
    v = np.vstack([rng.normal(0.0, 1.0, (5, 3)), rng.normal(0.0, 1e-8, (3, 3)), np.zeros((1, 3))])
    xyzw = Rotation.from_rotvec(v).as_quat()
    assert np.allclose(_exp(v), np.c_[xyzw[:, 3:], xyzw[:, :3]], rtol=0, atol=1e-15)
    assert np.allclose(_rotvec(_exp(v)), v, rtol=0, atol=1e-14)
    vx = _cross_matrix(v)
    assert np.allclose(_rodrigues(v, vx, vx @ vx), Rotation.from_rotvec(v).as_matrix(), atol=1e-15)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--guidance", "scp", "--noise", "foo=1"], "--noise: unknown key 'foo'"),
        (["--guidance", "scp", "--noise", "rate_hz=0"], "--noise: rate_hz must be between"),
        (["--guidance", "scp", "--noise", "momentum=1", "--noise", "momentum=2"], "twice"),
        (["--noise", "attitude_deg=0.01"], "--noise applies only to a guided flight"),
    ],
)
def test_cli_noise_is_checked_before_anything_flies(
    args: list[str], message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from zpm import cli

    code = cli.run(["simulate", "iss-12a1-yaw90", *args, "--out", str(tmp_path)])
    err = capsys.readouterr().err
    assert code == 2, err
    assert message in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "simulation.json").exists()
