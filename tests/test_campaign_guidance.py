"""Campaigns flown with guidance: batched gains agree with single guided runs, stay
deterministic across chunkings and resume, and widen the attitude tolerance."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from zpm import scenario
from zpm.campaign.evaluate import evaluate
from zpm.campaign.perturbations import CampaignError
from zpm.campaign.runner import build_context, run_campaign
from zpm.correction.corrector import Corrector
from zpm.correction.guidance import fly_guided, update_schedule
from zpm.nominal import Solution
from zpm.options import GuidanceOptions
from zpm.plant.perturbation import perturbed_state


@pytest.mark.parametrize("guidance", ["noc", "mpc"])
def test_batched_gains_match_single_guided_runs(
    iss12: scenario.Scenario, nominal12_s: Solution, guidance: str
) -> None:
    ctx = build_context(iss12, nominal12_s, "window", 3, guidance=guidance)
    idx = [0, 5, 11, 17]
    cols = evaluate(ctx, idx)
    corrector = Corrector(nominal12_s, iss12, guidance)
    gains = {t: corrector.gain(t) for t in update_schedule(iss12.t0, iss12.tf, 1000.0)}
    for row, i in enumerate(idx):
        att = np.radians(
            [cols["d_roll_deg"][row], cols["d_pitch_deg"][row], cols["d_yaw_deg"][row]]
        )
        rate = np.radians([cols[f"d_rate_{a}_mdeg_s"][row] for a in "xyz"]) * 1e-3
        x0 = perturbed_state(iss12.initial.vector(), att, rate)
        single = fly_guided(iss12, nominal12_s, guidance, 1000.0, x0=x0, gains=gains).flight
        assert bool(cols["saturated"][row]) == single.saturated, i
        assert cols["peak_momentum"][row] == pytest.approx(single.peak_momentum, rel=1e-3)
        if not single.saturated:
            assert cols["attitude_error_deg"][row] == pytest.approx(
                single.attitude_error_deg, rel=1e-2, abs=1e-4
            )


def test_guided_campaign_is_deterministic_and_resumable(
    iss12: scenario.Scenario, nominal12_s: Solution, tmp_path: Path
) -> None:
    ctx = build_context(iss12, nominal12_s, "attitude", 1, guidance="noc")
    whole = run_campaign(ctx, 30, tmp_path / "a", chunk_size=30, progress=False)
    split = run_campaign(ctx, 30, tmp_path / "b", chunk_size=7, progress=False)
    for name, col in whole.columns.items():
        np.testing.assert_array_equal(col, split.columns[name], err_msg=name)
    again = run_campaign(ctx, 30, tmp_path / "b", resume=True, progress=False)
    assert again.chunks_computed == 0
    other = build_context(iss12, nominal12_s, "attitude", 1, guidance="mpc")
    with pytest.raises(CampaignError, match="guidance"):
        run_campaign(other, 30, tmp_path / "b", resume=True, progress=False)


def test_corrections_widen_the_attitude_tolerance(
    iss12: scenario.Scenario, nominal12_s: Solution
) -> None:
    idx = np.arange(80)
    open_cols = evaluate(build_context(iss12, nominal12_s, "attitude", 0), idx)
    noc_cols = evaluate(build_context(iss12, nominal12_s, "attitude", 0, guidance="noc"), idx)
    ctx = build_context(iss12, nominal12_s, "attitude", 0, guidance="bounded")
    bounded_cols = evaluate(ctx, idx)
    assert open_cols["saturated"].sum() > 5  # ±4°: open loop saturates often
    # the bound-aware mode removes most failures; NOC, whose plans beyond 10 % of the margin
    # to h_sat are refused (docs/corrections.md), at least halves them
    assert bounded_cols["saturated"].sum() < open_cols["saturated"].sum() / 5
    assert noc_cols["saturated"].sum() < open_cols["saturated"].sum() / 2
    np.testing.assert_array_equal(open_cols["attitude_deg"], noc_cols["attitude_deg"])  # same draws


def test_guidance_needs_formulation_s(iss12: scenario.Scenario, nominal12_z: Solution) -> None:
    with pytest.raises(CampaignError, match="formulation"):
        build_context(iss12, nominal12_z, "attitude", 0, guidance="noc")
    with pytest.raises(CampaignError, match="guidance"):
        build_context(iss12, nominal12_z, "attitude", 0, guidance="lqr")


def test_reoptimisation_campaign_runs_per_sample(
    iss12: scenario.Scenario, nominal12_s: Solution
) -> None:
    ctx = build_context(
        iss12, nominal12_s, "attitude", 0, guidance=GuidanceOptions("reopt", update_interval=None)
    )
    cols = evaluate(ctx, [0, 1])
    assert cols["peak_momentum"].shape == (2,) and np.all(np.isfinite(cols["peak_momentum"]))


def test_prepared_guidance_is_shared_by_factors_and_changes_nothing(
    iss12: scenario.Scenario, nominal12_s: Solution
) -> None:
    prepared: dict = {}  # type: ignore[type-arg]
    a = build_context(iss12, nominal12_s, "attitude", 0, guidance="noc", prepared=prepared)
    b = build_context(iss12, nominal12_s, "rate", 0, guidance="noc", prepared=prepared)
    assert b.updates is a.updates and len(prepared) == 1
    build_context(iss12, nominal12_s, "rate", 0, guidance=GuidanceOptions("noc", None),
                  prepared=prepared)  # fmt: skip
    assert len(prepared) == 2  # another schedule is another set-up
    fresh = build_context(iss12, nominal12_s, "rate", 0, guidance="noc")
    shared, own = evaluate(b, range(6)), evaluate(fresh, range(6))
    for name, col in own.items():
        np.testing.assert_array_equal(shared[name], col, err_msg=name)
