"""Guided campaigns' batched plant with sensors (docs/method.md §12.4)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from zpm import scenario
from zpm.campaign.evaluate import CampaignContext, initial_states
from zpm.campaign.perturbations import CampaignError, sample
from zpm.campaign.runner import build_context, run_campaign
from zpm.correction.uncertainty import POSTERIOR_COLUMNS, posterior_columns
from zpm.navigation import Sensing
from zpm.nominal.solution import Solution
from zpm.plant.batch import BatchResult, simulate_batch
from zpm.sensors import SensorModel

FINE = SensorModel(
    attitude_deg=0.01, rate_mdeg_s=0.05, gyro_bias_mdeg_s=0.01, momentum=10.0, rate_hz=1.0
)


@pytest.fixture(scope="module")
def ctx(iss12: scenario.Scenario, nominal12_s: Solution) -> CampaignContext:
    return build_context(iss12, nominal12_s, "inertia", 0, guidance="bounded")


def _fly(ctx: CampaignContext, indices: list[int], sensors: SensorModel | None) -> BatchResult:
    p = sample(ctx.scenario_name, ctx.factor, ctx.seed, indices, ctx.ranges, ctx.inertia)
    sensing = None
    if sensors is not None:
        sensing = Sensing(sensors, ctx.orbit_rate, ctx.scenario_name, ctx.factor, ctx.seed, indices)
    return simulate_batch(
        ctx.commands, initial_states(ctx, p), ctx.t0, ctx.tf, ctx.inertia[None] + p.inertia_error,
        p.bias_torque, ctx.orbit_rate, ctx.h_sat, ctx.inertia, ctx.kp, ctx.kd, ctx.target,
        max_step=ctx.step_s, updates=ctx.updates, torque_max=ctx.torque_max, sensing=sensing,
    )  # fmt: skip


def _rows_equal(a: BatchResult, i: int, b: BatchResult, j: int) -> None:
    assert np.array_equal(a.final_states[i], b.final_states[j])
    for name in ("peak_momentum", "saturation_time_s", "planned_peak", "updates_refused"):
        va, vb = getattr(a, name), getattr(b, name)
        assert np.array_equal(va[i], vb[j], equal_nan=True), name
    assert a.estimate_bias_torque is not None and b.estimate_bias_torque is not None
    assert np.array_equal(a.estimate_bias_torque[i], b.estimate_bias_torque[j])


@pytest.fixture(scope="module")
def noise_free(ctx: CampaignContext) -> BatchResult:
    """Samples 0-4 flown without sensors (read only): the zero-noise test's reference for
    samples 0 and 1 (a sample's bits do not depend on its chunk, checked below for the
    noisy flights and in tests/test_batch.py), the noisy chunk's comparison for all five."""
    return _fly(ctx, [0, 1, 2, 3, 4], None)


def test_zero_noise_is_the_noise_free_batch_bit_for_bit(
    ctx: CampaignContext, noise_free: BatchResult
) -> None:
    today = noise_free
    zero = _fly(ctx, [0, 1], SensorModel(rate_hz=2.0))
    for i in range(2):
        _rows_equal(today, i, zero, i)


def test_a_samples_noise_and_flight_are_the_same_alone_or_in_a_chunk(
    ctx: CampaignContext, noise_free: BatchResult
) -> None:
    chunk = _fly(ctx, [0, 1, 2, 3, 4], FINE)
    alone = _fly(ctx, [2], FINE)  # one sample flies on Python floats
    pair = _fly(ctx, [4, 2], FINE)  # another chunk, another order
    _rows_equal(chunk, 2, alone, 0)
    _rows_equal(chunk, 2, pair, 1)
    _rows_equal(chunk, 4, pair, 0)
    # the sensors change what the guidance does, not whether the samples fly
    assert not np.array_equal(chunk.final_states, noise_free.final_states)
    assert not chunk.saturated.any()


def test_a_noisy_campaign_is_the_same_in_any_chunking_and_never_resumes_a_noise_free_store(
    iss12: scenario.Scenario, nominal12_s: Solution, tmp_path: Path
) -> None:
    noisy = build_context(iss12, nominal12_s, "inertia", 0, guidance="bounded", sensors=FINE)
    assert noisy.sensors == FINE
    one = run_campaign(noisy, 3, tmp_path / "one", workers=1, chunk_size=3, progress=False)
    split = run_campaign(noisy, 3, tmp_path / "split", workers=1, chunk_size=1, progress=False)
    for name, col in one.columns.items():
        assert np.array_equal(col, split.columns[name], equal_nan=True), name
    # the last estimate's posterior errors and σ are campaign columns (NaN without sensors)
    for name in POSTERIOR_COLUMNS:
        assert np.all(np.isfinite(one.columns[name])), name
    assert np.all(one.columns["estimate_bias_std"] > 0.0)
    assert np.all(one.columns["estimate_inertia_std"] > 0.0)
    within = one.columns["estimate_within_2sigma"]
    assert np.all((within >= 0.0) & (within <= 1.0))
    header = (tmp_path / "one" / "samples.csv").read_text().splitlines()[0].split(",")
    assert set(POSTERIOR_COLUMNS) <= set(header)
    assert one.summary["estimate_bias_std_median"] > 0.0
    dj = np.zeros((2, 3, 3))
    none = posterior_columns(None, None, dj, np.zeros((2, 3)), iss12.inertia)
    assert all(np.all(np.isnan(v)) for v in none.values())
    stored = json.loads((tmp_path / "one" / "store" / "manifest.json").read_text())
    assert stored["sensors"] == FINE.as_dict()
    assert one.summary["sensors"] == FINE.as_dict()  # campaign.json's settings
    clean = build_context(iss12, nominal12_s, "inertia", 0, guidance="bounded")
    assert clean.sensors is None
    with pytest.raises(CampaignError, match="resume: sensors differs"):
        run_campaign(clean, 3, tmp_path / "one", workers=1, resume=True, progress=False)
    # zero noise is no sensor model; open loop measures nothing
    zero = build_context(iss12, nominal12_s, "inertia", 0, sensors=SensorModel(rate_hz=5.0))
    assert zero.sensors is None
    with pytest.raises(CampaignError, match="sensors: guidance 'open' measures nothing"):
        build_context(iss12, nominal12_s, "inertia", 0, sensors=FINE)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--guidance", "bounded", "--noise", "gyro=1"], "--noise: unknown key 'gyro'"),
        (["--guidance", "bounded", "--noise", "momentum=-3"], "--noise: momentum must be zero"),
        (["--noise", "rate_hz=2"], "--noise applies only to a guided flight"),
    ],
)
def test_campaign_cli_noise_is_checked_before_anything_flies(
    args: list[str], message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from zpm import cli

    argv = ["campaign", "iss-12a1-yaw90", "--factor", "inertia", "--samples", "2"]
    code = cli.run([*argv, *args, "--out", str(tmp_path / "c")])
    err = capsys.readouterr().err
    assert code == 2, err
    assert message in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "c").exists()


def test_guidance_options_carry_the_noise_to_json_and_the_command_line() -> None:
    from zpm.options import GuidanceOptions
    from zpm.validation import ValidationError

    g = GuidanceOptions(mode="scp", noise={"attitude_deg": 0.01, "rate_hz": 2})
    assert g.noise == SensorModel(attitude_deg=0.01, rate_hz=2.0).as_dict()
    assert g.sensors == SensorModel(attitude_deg=0.01, rate_hz=2.0)
    assert GuidanceOptions.from_json(g.to_json()) == g
    words = g.cli_args()
    assert words[words.index("--noise") + 1] == "attitude_deg=0.01"
    assert words.count("--noise") == len(SensorModel().as_dict())
    assert GuidanceOptions(noise={"momentum": 0.0}).noise is None  # zero noise: no sensors
    assert "--noise" not in GuidanceOptions().cli_args()
    with pytest.raises(ValidationError, match="noise: unknown key 'gyro'"):
        GuidanceOptions(noise={"gyro": 1.0})
    with pytest.raises(ValidationError, match="noise: must be a mapping"):
        GuidanceOptions(noise=0.1)


def test_study_cli_noise_is_checked(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from zpm import cli

    code = cli.run(["study", "iss-12a1-yaw90", "--noise", "rate_mdeg=1", "--out", str(tmp_path)])
    err = capsys.readouterr().err
    assert code == 2 and "--noise: unknown key 'rate_mdeg'" in err, err
