"""Real-time re-optimisation: caps, warm starts, and the correction it falls back on."""

from __future__ import annotations

import numpy as np
import pytest

from zpm import scenario
from zpm.campaign import evaluate as campaign_evaluate
from zpm.campaign.analysis import summarize
from zpm.campaign.runner import build_context
from zpm.correction import reopt as reopt_module
from zpm.correction.bounded import BoundedCorrector, BoundedPlan
from zpm.correction.guidance import fly_guided
from zpm.correction.laws import CorrectionError
from zpm.correction.reopt import Reoptimiser
from zpm.correction.timing import timing_study
from zpm.nominal import ConvergenceError, Solution, solve
from zpm.plant.perturbation import perturbed_state


def _measured(nominal: Solution, t_c: float) -> np.ndarray:
    x = nominal.state_at(t_c)[0][:10].copy()
    x[0:3] += np.radians([0.5e-3, -0.4e-3, 0.3e-3])  # rad/s
    x[3:6] += [40.0, -30.0, 20.0]
    return x


def test_warm_start_from_the_correction_reaches_the_same_optimum(
    iss12: scenario.Scenario, nominal12_s: Solution
) -> None:
    """Two independent starts (the nominal's tail; the correction's trajectory) of one
    problem end at the same optimum, and the capped solve needs few iterations."""
    t_c = 2000.0
    x = _measured(nominal12_s, t_c)
    law = Reoptimiser.for_scenario(iss12, nominal12_s, max_iter=None, time_budget_s=None)
    plain = law.solve(t_c, x)
    corr = law.correction.correct(t_c, x)
    guided = law.solve(t_c, x, corr)
    assert guided.cost == pytest.approx(plain.cost, rel=1e-7)
    t = np.linspace(t_c, iss12.tf, 41)
    np.testing.assert_allclose(
        guided.state_at(t)[:, 3:6], plain.state_at(t)[:, 3:6], atol=1e-4 * iss12.h_max
    )
    assert guided.iterations <= reopt_module.DEFAULT_MAX_ITER
    np.testing.assert_allclose(guided.states[0, :10], x, atol=1e-6 * iss12.h_max)


def test_measured_quaternion_of_the_other_sign_is_the_same_start(
    iss12: scenario.Scenario, nominal12_s: Solution
) -> None:
    """q and -q are one attitude: the capped re-optimisation from -q converges to the
    plan from +q (once, it failed and fell back at every update)."""
    t_c = 2000.0
    x = _measured(nominal12_s, t_c)
    flipped = x.copy()
    flipped[6:10] = -flipped[6:10]
    law = Reoptimiser.for_scenario(iss12, nominal12_s, max_iter=None, time_budget_s=None)
    plain, other = law.solve(t_c, x), law.solve(t_c, flipped)
    assert other.cost == pytest.approx(plain.cost, rel=1e-9)
    assert other.iterations == plain.iterations
    np.testing.assert_allclose(other.states, plain.states, atol=1e-9 * iss12.h_max)


def test_iteration_cap_falls_back_to_the_correction(
    iss12: scenario.Scenario, nominal12_s: Solution
) -> None:
    t_c = 2000.0
    x = _measured(nominal12_s, t_c)
    law = Reoptimiser.for_scenario(iss12, nominal12_s, max_iter=1, time_budget_s=None)
    out = law.update(t_c, x)
    assert out.fallback and isinstance(out.plan, BoundedPlan)
    assert "Maximum_Iterations_Exceeded" in out.reason
    assert out.cause == "Maximum_Iterations_Exceeded"
    assert law.latest is nominal12_s  # a failed solve does not become the plan on hand
    assert out.planned_peak == pytest.approx(out.plan.planned_peak)
    assert out.compute_time_s == pytest.approx(out.reopt_time_s + out.correction_time_s)
    with pytest.raises(ConvergenceError, match="Maximum_Iterations_Exceeded"):
        law.solve(t_c, x)


def test_no_start_above_h_max_falls_back(iss13: scenario.Scenario, nominal13_s: Solution) -> None:
    """Formulation S has no slack where |h| ≥ h_max: the correction flies, with the reason."""
    t_c = 6000.0
    x = nominal13_s.state_at(t_c)[0][:10].copy()
    x[3:6] *= 1.01 * iss13.h_max / np.linalg.norm(x[3:6])
    law = Reoptimiser.for_scenario(iss13, nominal13_s)
    out = law.update(t_c, x)
    assert out.fallback and isinstance(out.plan, BoundedPlan)
    assert "is not below h_max" in out.reason
    assert out.cause == reopt_module.NO_START


def test_guided_flight_reports_fallbacks_and_flies_the_correction(
    iss12: scenario.Scenario, nominal12_s: Solution
) -> None:
    x0 = perturbed_state(iss12.initial.vector(), iss12.realtime_perturbation)
    law = Reoptimiser.for_scenario(iss12, nominal12_s, max_iter=1, time_budget_s=None)
    capped = fly_guided(iss12, nominal12_s, "reopt", 2000.0, x0=x0, reoptimiser=law)
    assert capped.updates and all(u.fallback and u.ok for u in capped.updates)
    assert all("bound-aware correction flown" in u.message for u in capped.updates)
    summary = capped.summary()
    assert len(summary["updates_fallback"]) == len(capped.updates)
    # the fallback is the bound-aware correction: the same flight as mode "bounded"
    # without its estimate (one update at t0, before any flight history)
    single = fly_guided(
        iss12, nominal12_s, "reopt", None, x0=x0, reoptimiser=Reoptimiser.for_scenario(
            iss12, nominal12_s, max_iter=1, time_budget_s=None
        ),
    )  # fmt: skip
    bounded = fly_guided(iss12, nominal12_s, "bounded", None, x0=x0)
    assert single.flight.peak_momentum == pytest.approx(bounded.flight.peak_momentum, rel=1e-9)
    law = Reoptimiser.for_scenario(iss12, nominal12_s, time_budget_s=None)  # no clock in tests
    free = fly_guided(iss12, nominal12_s, "reopt", 2000.0, x0=x0, reoptimiser=law)
    assert not any(u.fallback for u in free.updates), [u.message for u in free.updates]
    assert all(isinstance(u.correction, Solution) for u in free.updates)
    assert not free.flight.saturated


def test_bad_caps_are_refused(iss12: scenario.Scenario, nominal12_s: Solution) -> None:
    for kwargs, field in (
        ({"max_iter": 0}, "max_iter"),
        ({"max_iter": 2.5}, "max_iter"),
        ({"time_budget_s": 0.0}, "time_budget_s"),
        ({"time_budget_s": float("nan")}, "time_budget_s"),
    ):
        with pytest.raises(CorrectionError, match=field):
            Reoptimiser(iss12, nominal12_s, BoundedCorrector(nominal12_s, iss12), **kwargs)
        with pytest.raises(ValueError, match=field):
            solve(iss12, "slack", **kwargs)
    # the update's budget must leave IPOPT some time after the reserve
    with pytest.raises(CorrectionError, match="reserve"):
        Reoptimiser.for_scenario(iss12, nominal12_s, time_budget_s=reopt_module.IPOPT_RESERVE_S)


def test_timing_counts_fallbacks_not_failures(
    iss12: scenario.Scenario, nominal12_s: Solution
) -> None:
    out = timing_study(iss12, nominal12_s, cases=2, repeats=1, methods=("reopt",), max_iter=1)
    assert out["failures"]["reopt"] == 0
    n = out["methods"]["reopt"]["count"]
    assert n == 2 * len(out["update_times_s"])
    assert out["reopt"]["fallbacks"] == n  # one iteration never converges
    assert out["reopt"]["max_iter"] == 1
    assert sum(out["reopt"]["fallback_reasons"].values()) == n


def test_campaign_counts_fallbacks(
    iss12: scenario.Scenario, nominal12_s: Solution, monkeypatch: pytest.MonkeyPatch
) -> None:
    ctx = build_context(iss12, nominal12_s, "attitude", 0, guidance="reopt")
    free = campaign_evaluate.evaluate(ctx, [0])
    monkeypatch.setattr(reopt_module, "DEFAULT_MAX_ITER", 1)
    capped = campaign_evaluate.evaluate(ctx, [0])
    updates = int(np.ceil((iss12.tf - iss12.t0) / 1000.0))
    assert capped["updates_fallback"][0] == updates
    assert free["updates_fallback"][0] < updates
    assert capped["updates_refused"][0] == 0
    s = summarize("attitude", capped, ("attitude_deg",))
    assert s["updates_fallback"] == updates and s["samples_with_fallback"] == 1
