"""The oracle over a campaign's samples (zpm.campaign.oracle, docs/method.md §11).

Each sample is rebuilt as the campaign flew it; the verdicts agree with
:func:`zpm.recoverable` called by hand, both ways (a plan that flies, a proof that
none exists), and the counts of :func:`oracle_summary` are checked against counts
made independently from the same arrays.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import zpm
from zpm.campaign import oracle as campaign_oracle
from zpm.campaign.evaluate import evaluate, initial_states
from zpm.campaign.perturbations import sample
from zpm.campaign.runner import build_context
from zpm.nominal import Solution
from zpm.scenario import Scenario


def test_starts_are_the_flown_ones(iss12: Scenario, nominal12_z: Solution) -> None:
    """initial_states is what evaluate flies: its columns record the same perturbation."""
    ctx = build_context(iss12, nominal12_z, "window", 0)
    p = sample(ctx.scenario_name, ctx.factor, ctx.seed, range(4), ctx.ranges, ctx.inertia)
    x0 = initial_states(ctx, p)
    rows = evaluate(ctx, range(4))
    angle = np.degrees(zpm.attitude.error_angle(ctx.x0[None, 6:10], x0[:, 6:10]))
    np.testing.assert_allclose(angle, rows["attitude_deg"], rtol=1e-12)
    rate = np.degrees(np.linalg.norm(x0[:, 0:3] - ctx.x0[0:3], axis=1)) * 1e3
    np.testing.assert_allclose(rate, rows["rate_mdeg_s"], rtol=1e-9)


def test_verdicts_both_ways(iss12: Scenario, nominal12_z: Solution) -> None:
    """A small attitude error is recoverable (a plan flew); a start with the CMGs past
    saturation is proved unrecoverable; each equals zpm.recoverable by hand."""
    small = build_context(iss12, nominal12_z, "attitude", 0, ranges={"attitude_deg": 1.0})
    v = campaign_oracle.ask(iss12, nominal12_z, small, [0])
    assert v.recoverable.tolist() == [1.0]
    p = sample(small.scenario_name, small.factor, 0, range(1), small.ranges, small.inertia)
    by_hand = zpm.recoverable(iss12, initial_states(small, p)[0], nominal=nominal12_z)
    assert by_hand.recoverable is True
    assert v.solves[0] == by_hand.solves

    big = build_context(iss12, nominal12_z, "momentum", 0, ranges={"momentum": 3 * iss12.h_sat})
    p = sample(big.scenario_name, big.factor, 0, range(20), big.ranges, big.inertia)
    h0 = np.linalg.norm(initial_states(big, p)[:, 3:6], axis=1)
    saturated = np.flatnonzero(h0 >= iss12.h_sat)[:2]
    assert saturated.size == 2
    v = campaign_oracle.ask(iss12, nominal12_z, big, saturated)
    assert v.recoverable.tolist() == [0.0, 0.0]
    assert all("saturated at the start" in r for r in v.reasons)
    assert v.solves.tolist() == [0, 0]
    pooled = campaign_oracle.ask(iss12, nominal12_z, big, saturated, workers=2)
    assert pooled.to_json()[0]["reason"] == v.to_json()[0]["reason"]
    np.testing.assert_array_equal(pooled.recoverable, v.recoverable)


def _verdicts(index: list[int], values: list[float]) -> campaign_oracle.OracleVerdicts:
    n = len(index)
    return campaign_oracle.OracleVerdicts(
        index=np.array(index, dtype=np.int64),
        recoverable=np.array(values, dtype=float),
        reasons=("r",) * n,
        solves=np.ones(n, dtype=np.int64),
        wall_time_s=np.full(n, 0.5),
    )


def test_summary_counts() -> None:
    """Six samples, two modes: counts made by hand from the same table."""
    failed = {
        "open": np.array([1, 1, 1, 1, 0, 1], dtype=bool),
        "scp": np.array([1, 1, 0, 1, 0, 1], dtype=bool),
    }
    # asked: 0 (flies), 1 (proved), 2 (undecided but mode scp flies it: a miss), 3 (undecided)
    v = _verdicts([0, 1, 2, 3], [1.0, 0.0, np.nan, np.nan])
    col = campaign_oracle.recoverable_column(~np.logical_and(*failed.values()), v)
    np.testing.assert_array_equal(col, [1.0, 0.0, 1.0, np.nan, 1.0, np.nan])
    out = campaign_oracle.oracle_summary(failed, v)
    assert out["samples"] == 6 and out["asked"] == 4
    assert out["unrecoverable"] == 3  # samples 1 (proved), 3 (undecided), 5 (not asked)
    assert (out["proved"], out["undecided"], out["not_asked"]) == (1, 1, 1)
    assert out["misses"] == 1 and out["miss_indices"] == [2]
    assert campaign_oracle.failed_samples(failed).tolist() == [0, 1, 3, 5]
    att = np.array([1.0, 9.0, 3.0, 8.0, 2.0, 7.0])
    rate = np.array([1.0, 1.0, 2.0, 2.0, 1.0, 3.0])
    win = campaign_oracle.oracle_summary(failed, v, (att, rate))["window"]
    from zpm.campaign.analysis import uncertainty_window

    assert win == uncertainty_window(att, rate, col != 1.0)


def test_bad_arguments(iss12: Scenario, nominal12_z: Solution) -> None:
    ctx = build_context(iss12, nominal12_z, "attitude", 0)
    with pytest.raises(zpm.CampaignError, match="^indices:"):
        campaign_oracle.ask(iss12, nominal12_z, ctx, [-1])
    with pytest.raises(zpm.CampaignError, match="^workers:"):
        campaign_oracle.ask(iss12, nominal12_z, ctx, [0], workers=0)
    with pytest.raises(zpm.CampaignError, match="^failed_by_mode:"):
        campaign_oracle.oracle_summary({}, _verdicts([], []))


def test_study_oracle_entries(iss12: Scenario, nominal12_s: Solution, tmp_path: Path) -> None:
    """``run_study(..., StudySettings(oracle=True))``: one entry per campaign group, keyed as
    the campaigns, each consistent with the study's own failure counts; the report shows
    them and the reproduce command keeps --oracle."""
    from zpm.options import ExecutorOptions, StudySettings
    from zpm.report.study_html import render_study_report
    from zpm.study import run_study

    settings = StudySettings(4, modes=("open", "bounded"), oracle=True)
    res = run_study(
        iss12, tmp_path / "s", settings, executor=ExecutorOptions(workers=1, progress=False),
        nominal=nominal12_s,
    )  # fmt: skip
    data = json.loads((tmp_path / "s" / "study.json").read_text())
    groups = {k.rsplit("-", 1)[0] for k in data["campaigns"]}
    assert set(data["oracle"]) == groups
    for group, entry in data["oracle"].items():
        fails = {m: data["campaigns"][f"{group}-{m}"]["failures"] for m in ("open", "bounded")}
        flags = [np.asarray(res.columns[f"{group}-{m}"]["saturated"]) > 0 for m in fails]
        every = int(np.sum(np.logical_and(*flags)))
        assert entry["samples"] == 4 and entry["asked_for"] == "every mode"  # scp not flown
        assert entry["asked"] == every  # the samples both modes fail
        assert entry["unrecoverable"] <= min(fails.values())
        assert entry["unrecoverable"] == entry["proved"] + entry["undecided"]
        assert entry["misses"] == 0  # only samples every mode fails were asked
        assert len(entry["verdicts"]) == every
        assert ("window" in entry) == (group == "window")
    assert data["settings"]["oracle"] is True
    page = render_study_report(data, res.columns)
    assert 'id="oracle"' in page and "unrecoverable" in page
    assert "--oracle" in page  # the reproduce command


def test_campaign_command_oracle(tmp_path: Path) -> None:
    """``zpm campaign ... --oracle``: oracle.csv has a 'recoverable' value for every sample
    (1 where the flight did not fail), campaign.json the unrecoverable count, and a
    start past saturation is proved unrecoverable."""
    import csv

    from helpers import ISS12, zpm_here

    s12 = zpm.load_scenario(ISS12)
    out = tmp_path / "c"
    proc = zpm_here(
        "campaign", ISS12, "--factor", "momentum", "--range", "momentum=12000", "--samples",
        "6", "--workers", "1", "--oracle", "--out", out, cwd=tmp_path, timeout=600,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    data = json.loads((out / "campaign.json").read_text())
    rows = list(csv.DictReader((out / "oracle.csv").open()))
    samples = list(csv.DictReader((out / "samples.csv").open()))
    assert [int(r["index"]) for r in rows] == list(range(6))
    for row, flown in zip(rows, samples, strict=True):
        if flown["saturated"] == "0":
            assert row["recoverable"] == "1" and row["reason"] == ""
        else:
            assert row["recoverable"] in ("1", "0", "nan") and row["reason"]
        d_h = [float(flown[f"d_momentum_{a}"]) for a in "xyz"]
        h0 = float(np.linalg.norm(np.asarray(s12.initial.momentum) + d_h))
        if h0 >= s12.h_sat:  # saturated at t0: a proof, with no solve
            assert row["recoverable"] == "0" and row["solves"] == "0", row
    not_found = sum(r["recoverable"] != "1" for r in rows)
    assert data["unrecoverable"] == not_found == data["oracle"]["unrecoverable"]
    assert data["unrecoverable"] <= data["failures"]
    assert "Oracle (docs/method.md §11)" in proc.stdout
