"""Campaign perturbations (reproducibility, ranges) and statistics (tolerance limit, window)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from zpm.campaign.analysis import summarize, tolerance_limit, uncertainty_window
from zpm.campaign.perturbations import (
    DEFAULT_RANGES,
    FACTORS,
    CampaignError,
    sample,
    validate_ranges,
)

J = np.array(
    [[19887520.0, 2531141, 3039909], [2531141, 27967261, -729634], [3039909, -729634, 40506685]]
)


@pytest.mark.parametrize("factor", FACTORS)
def test_samples_reproducible_one_by_one(factor: str) -> None:
    ranges = validate_ranges(factor, None)
    whole = sample("iss-12a1-yaw90", factor, 7, range(30), ranges, J)
    for i in (0, 13, 29):
        one = sample("iss-12a1-yaw90", factor, 7, [i], ranges, J)
        for field in ("attitude_rad", "rate", "momentum", "inertia_error", "bias_torque"):
            np.testing.assert_array_equal(getattr(one, field)[0], getattr(whole, field)[i])


def test_streams_differ_by_seed_scenario_and_factor() -> None:
    r = validate_ranges("window", None)
    a = sample("s1", "window", 1, range(5), r, J).attitude_rad
    assert not np.array_equal(a, sample("s1", "window", 2, range(5), r, J).attitude_rad)
    assert not np.array_equal(a, sample("s2", "window", 1, range(5), r, J).attitude_rad)
    att = validate_ranges("attitude", None)
    assert not np.array_equal(a, sample("s1", "attitude", 1, range(5), att, J).attitude_rad)


def test_draws_fill_their_ranges_and_nothing_else() -> None:
    n = 2000
    p = sample("x", "attitude", 0, range(n), {"attitude_deg": 4.0}, J)
    deg = np.degrees(p.attitude_rad)
    assert np.abs(deg).max() <= 4.0 and np.abs(deg).max() > 3.9
    assert abs(deg.mean()) < 0.15 and abs(deg.std() - 4 / np.sqrt(3)) < 0.1  # uniform ±4°
    assert not p.rate.any() and not p.momentum.any() and not p.bias_torque.any()
    q = sample("x", "window", 0, range(n), {"attitude_deg": 4.0, "rate_mdeg_s": 7.0}, J)
    rate_mag = np.linalg.norm(np.degrees(q.rate) * 1e3, axis=1)
    att_mag = np.linalg.norm(np.degrees(q.attitude_rad), axis=1)
    assert rate_mag.max() <= 7.0 and att_mag.max() <= 4.0
    # magnitudes uniform on [0, range]: quartiles at 1/4, 1/2, 3/4 of it
    np.testing.assert_allclose(np.percentile(rate_mag, [25, 50, 75]), [1.75, 3.5, 5.25], atol=0.25)
    np.testing.assert_allclose(np.percentile(att_mag, [25, 50, 75]), [1.0, 2.0, 3.0], atol=0.15)
    # directions isotropic: each axis component averages to zero
    assert np.abs(q.attitude_rad.mean(axis=0)).max() < 0.1 * np.radians(4.0)
    m = sample("x", "momentum", 0, range(n), {"momentum": 3000.0}, J)
    assert np.abs(m.momentum).max() <= 3000.0


def test_inertia_errors_symmetric_relative_and_definite() -> None:
    p = sample("x", "inertia", 3, range(200), {"inertia_frac": 0.1}, J)
    np.testing.assert_array_equal(p.inertia_error, np.swapaxes(p.inertia_error, 1, 2))
    assert np.all(np.abs(p.inertia_error) <= 0.1 * np.abs(J) + 1e-9)
    assert np.linalg.eigvalsh(J + p.inertia_error).min() > 0


@pytest.mark.parametrize(
    ("factor", "ranges", "field"),
    [
        ("spin", None, "factor"),
        ("attitude", {"rate_mdeg_s": 1.0}, "range"),
        ("attitude", {"attitude_deg": -1.0}, "range"),
        ("rate", {"rate_mdeg_s": float("nan")}, "range"),
        ("momentum", {"momentum": 0.0}, "range"),
        ("inertia", {"inertia_frac": 0.6}, "range"),
    ],
)
def test_bad_ranges_rejected(factor: str, ranges: dict | None, field: str) -> None:  # type: ignore[type-arg]
    with pytest.raises(CampaignError) as err:
        validate_ranges(factor, ranges)
    msg = str(err.value)
    assert msg.startswith(field + ":") and "\n" not in msg


def test_defaults_are_the_spec_reference_ranges() -> None:
    assert DEFAULT_RANGES["attitude_deg"] == 4.0
    assert DEFAULT_RANGES["rate_mdeg_s"] == 7.0
    assert DEFAULT_RANGES["momentum"] == 3000.0


def test_tolerance_limit() -> None:
    mag = np.array([1.0, 2.0, 3.0, 4.0])
    assert tolerance_limit(mag, [0, 0, 1, 0]) == {"value": 3.0, "bounded": True}
    assert tolerance_limit(mag, [0, 0, 0, 0]) == {"value": 4.0, "bounded": False}


def _brute_window(a: np.ndarray, r: np.ndarray, bad: np.ndarray) -> float:
    """Exhaustive search over all corner candidates: largest failure-free (open) box area."""
    a_cap, r_cap = a.max(), r.max()
    best = 0.0
    for big_a in np.concatenate([a, [a_cap]]):
        for big_r in np.concatenate([r, [r_cap]]):
            if big_a > a_cap or big_r > r_cap:
                continue
            inside = bad & (a < big_a) & (r < big_r)
            if not inside.any():
                best = max(best, big_a * big_r)
    return best


@settings(max_examples=60, deadline=None)
@given(
    st.lists(
        st.tuples(st.floats(0.01, 10.0), st.floats(0.01, 10.0), st.booleans()),
        min_size=1,
        max_size=25,
    )
)
def test_window_matches_exhaustive_search(points: list[tuple[float, float, bool]]) -> None:
    a = np.array([p[0] for p in points])
    r = np.array([p[1] for p in points])
    bad = np.array([p[2] for p in points])
    w = uncertainty_window(a, r, bad)
    assert w["area"] == pytest.approx(_brute_window(a, r, bad), rel=1e-12)
    # no failure strictly inside the reported box
    assert not (bad & (a < w["attitude_deg"]) & (r < w["rate_mdeg_s"])).any()
    if not bad.any():
        assert w["touches_range"]


def test_window_bounded_by_failures_is_not_flagged() -> None:
    a = np.array([0.5, 1.0, 3.0, 2.0, 4.0])
    r = np.array([0.5, 1.0, 3.0, 2.5, 4.0])
    bad = np.array([False, False, True, False, False])
    # the failure at (3, 3) bounds either side; the caps are (4, 4)
    w = uncertainty_window(a, r, bad)
    assert w["area"] == pytest.approx(12.0)
    assert w["touches_range"]  # (3 × 4) or (4 × 3): one side is at the cap
    # failures at (1, 3), (3, 1), (0.5, 4.5) and successes reaching (5, ·), (·, 5):
    # best box 3 × 3, bounded by failures on both sides
    a2 = np.array([1.0, 3.0, 0.5, 5.0, 0.05, 2.0])
    r2 = np.array([3.0, 1.0, 4.5, 0.05, 5.0, 2.0])
    bad2 = np.array([True, True, True, False, False, False])
    w2 = uncertainty_window(a2, r2, bad2)
    assert (w2["attitude_deg"], w2["rate_mdeg_s"]) == (3.0, 3.0) and not w2["touches_range"]


def test_summarize_counts_failures() -> None:
    cols = {
        "saturated": np.array([0.0, 1.0, 0.0, 1.0]),
        "peak_momentum_pct": np.array([80.0, 100.0, 90.0, 100.0]),
        "attitude_deg": np.array([1.0, 3.0, 2.0, 4.0]),
        "rate_mdeg_s": np.array([1.0, 1.0, 1.0, 1.0]),
    }
    s = summarize("attitude", cols, ("attitude_deg",))
    assert s["failures"] == 2 and s["failure_fraction"] == 0.5
    assert s["tolerance_limit"]["attitude_deg"] == {"value": 3.0, "bounded": True}
    assert "window" not in s
    assert "window" in summarize("window", cols, ("attitude_deg", "rate_mdeg_s"))
