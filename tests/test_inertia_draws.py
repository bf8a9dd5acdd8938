"""The inertia factor draws only vehicles that can exist (issue 17 item 7, docs/campaigns.md).

Element-wise draws of ±10 % broke the triangle inequality of the principal moments
(seed 0: 12A.1 samples 100 and 129, 13A.1 samples 56, 112 and 173 of 250); the draws
are now redrawn from the same per-sample generator until the scenario loader's own
realisability test passes.
"""

from __future__ import annotations

import dataclasses
import zlib

import numpy as np
import pytest

from zpm import scenario
from zpm.campaign import perturbations
from zpm.campaign.perturbations import CampaignError, sample

NAMES = ("iss-12a1-yaw90", "iss-13a1-recovery")
#: seed 0, ±10 %, 250 samples: the samples whose element-wise draw is not realisable
UNREALISABLE_AT_10PCT = {"iss-12a1-yaw90": [100, 129], "iss-13a1-recovery": [56, 112, 173]}


@pytest.fixture(scope="module")
def vehicles() -> dict[str, scenario.Scenario]:
    return {name: scenario.load(name) for name in NAMES}


def _first_draw(name: str, inertia: np.ndarray, index: int, frac: float) -> np.ndarray:
    """The element-wise draw of docs/campaigns.md "Seeds": the generator's first six numbers."""
    key = zlib.crc32(f"{name}/inertia".encode())
    rng = np.random.default_rng(np.random.SeedSequence(0, spawn_key=(key, index)))
    xx, xy, xz, yy, yz, zz = rng.uniform(-1.0, 1.0, 6) * frac
    return np.array([[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]]) * inertia


@pytest.mark.parametrize("frac", [0.1, 0.2])
@pytest.mark.parametrize("name", NAMES)
def test_no_draw_in_10000_breaks_realisability(
    name: str, frac: float, vehicles: dict[str, scenario.Scenario]
) -> None:
    s = vehicles[name]
    j = np.asarray(s.inertia)
    n = 10_000
    dj = sample(name, "inertia", 0, range(n), {"inertia_frac": frac}, j).inertia_error
    plants = j[None] + dj
    # independently of zpm.scenario.checks: exactly symmetric, definite, I1 + I2 >= I3
    np.testing.assert_array_equal(plants, np.swapaxes(plants, 1, 2))
    moments = np.linalg.eigvalsh(plants)
    assert moments.min() > 0.0
    assert np.all(moments[:, 0] + moments[:, 1] >= moments[:, 2])
    # the spread the docs give: every element within ±frac of its own value, range filled
    rel = np.abs(dj) / np.abs(j)
    assert rel.max() <= frac
    assert np.all(rel.reshape(n, 9).max(axis=0) > 0.99 * frac)


@pytest.mark.parametrize("name", NAMES)
def test_rejection_keeps_every_realisable_draw_and_replaces_the_others(
    name: str, vehicles: dict[str, scenario.Scenario]
) -> None:
    s = vehicles[name]
    j = np.asarray(s.inertia)
    dj = sample(name, "inertia", 0, range(250), {"inertia_frac": 0.1}, j).inertia_error
    refused = []
    for i in range(250):
        first = _first_draw(name, j, i, 0.1)
        try:
            dataclasses.replace(s, inertia=j + first)  # the scenario loader's check
        except scenario.ScenarioError as err:
            assert "triangle inequality" in str(err)
            refused.append(i)
            assert not np.array_equal(dj[i], first)
            dataclasses.replace(s, inertia=j + dj[i])  # the redraw loads
        else:
            np.testing.assert_array_equal(dj[i], first)  # bit for bit as before
    assert refused == UNREALISABLE_AT_10PCT[name]


@pytest.mark.parametrize("frac", [0.1, 0.45])
def test_a_draw_is_a_function_of_its_index_alone(
    frac: float, vehicles: dict[str, scenario.Scenario]
) -> None:
    name = NAMES[0]
    j = np.asarray(vehicles[name].inertia)
    ranges = {"inertia_frac": frac}
    whole = sample(name, "inertia", 0, range(300), ranges, j).inertia_error
    chunks = [range(0, 7), range(7, 129), range(129, 300)]
    parts = np.concatenate([sample(name, "inertia", 0, c, ranges, j).inertia_error for c in chunks])
    np.testing.assert_array_equal(parts, whole)
    for i in (*UNREALISABLE_AT_10PCT[name], 0, 299):  # redrawn samples included
        alone = sample(name, "inertia", 0, [i], ranges, j).inertia_error[0]
        np.testing.assert_array_equal(alone, whole[i])
    reversed_ = sample(name, "inertia", 0, list(range(299, -1, -1)), ranges, j).inertia_error
    np.testing.assert_array_equal(reversed_[::-1], whole)
    again = sample(name, "inertia", 0, range(300), ranges, j).inertia_error
    np.testing.assert_array_equal(again, whole)  # same seed, same draws
    other = sample(name, "inertia", 1, range(300), ranges, j).inertia_error
    assert not np.any(np.all(other == whole, axis=(1, 2)))


def test_rejected_draws_follow_the_box_restricted_to_realisable_vehicles(
    vehicles: dict[str, scenario.Scenario],
) -> None:
    """At ±20 % about 15 % of the box is unrealisable (I_zz too large against I_xx + I_yy):
    the accepted draws lack exactly that corner, so the mean relative change of the
    largest moment moves down and those of the two others up, inside the box."""
    name = NAMES[0]
    j = np.asarray(vehicles[name].inertia)
    n = 2000
    dj = sample(name, "inertia", 0, range(n), {"inertia_frac": 0.2}, j).inertia_error
    r = np.diagonal(dj, axis1=1, axis2=2) / np.diag(j)  # (n, 3): xx, yy, zz
    first = np.array([np.diag(_first_draw(name, j, i, 0.2)) for i in range(n)]) / np.diag(j)
    # the unrestricted box: uniform in ±0.2 (standard error of a mean 0.0026)
    assert np.abs(first.mean(axis=0)).max() < 0.01
    assert r[:, 2].mean() < -0.01  # measured -0.020
    assert r[:, 0].mean() > 0.005 and r[:, 1].mean() > 0.005  # measured 0.009, 0.017
    assert np.abs(r).max() <= 0.2


def test_too_few_realisable_draws_fail_instead_of_looping(
    vehicles: dict[str, scenario.Scenario], monkeypatch: pytest.MonkeyPatch
) -> None:
    name = NAMES[0]
    j = np.asarray(vehicles[name].inertia)
    monkeypatch.setattr(perturbations, "MAX_INERTIA_DRAWS", 1)
    sample(name, "inertia", 0, [99, 101], {"inertia_frac": 0.1}, j)  # first draws realisable
    with pytest.raises(CampaignError) as err:
        sample(name, "inertia", 0, [100], {"inertia_frac": 0.1}, j)
    message = str(err.value)
    assert message.startswith("range: inertia_frac = 0.1") and "\n" not in message
    assert "sample 100" in message and "reduce inertia_frac" in message


def test_a_vehicle_on_the_triangle_bound_still_draws(
    vehicles: dict[str, scenario.Scenario],
) -> None:
    """A flat plate (I1 + I2 = I3) loads; about half its box is unrealisable, yet
    every sample finds a realisable draw well within the attempt budget."""
    plate = np.diag([1.0, 1.0, 2.0])
    dj = sample("plate", "inertia", 0, range(500), {"inertia_frac": 0.3}, plate).inertia_error
    m = np.linalg.eigvalsh(plate[None] + dj)
    assert np.all(m[:, 0] + m[:, 1] >= m[:, 2] * (1 - 1e-12))
