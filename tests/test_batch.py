"""Batched fixed-step simulation against the adaptive single run (same physics, same outputs)."""

from __future__ import annotations

import numpy as np
import pytest

from zpm import scenario
from zpm.control import nominal_commands
from zpm.dynamics import PlantModel
from zpm.nominal import Solution
from zpm.nominal.flight import fly
from zpm.plant.batch import simulate_batch
from zpm.plant.loop import Target
from zpm.plant.perturbation import perturbed_state


def _target(sc: scenario.Scenario) -> Target:
    return Target(
        np.asarray(sc.final.omega), np.asarray(sc.final.momentum), np.asarray(sc.final.quaternion)
    )


@pytest.fixture(scope="module")
def spread(iss12: scenario.Scenario) -> dict[str, np.ndarray]:
    """A spread of starts: attitude, rate and momentum errors, some of which saturate."""
    rng = np.random.default_rng(12)
    x0, dj, bias = [], [], []
    for k in range(12):
        att = np.radians(rng.uniform(-4, 4, 3)) if k % 3 == 0 else np.zeros(3)
        rate = np.radians(rng.uniform(-7, 7, 3) * 1e-3) if k % 3 == 1 else np.zeros(3)
        mom = rng.uniform(-3000, 3000, 3) if k % 3 == 2 else np.zeros(3)
        x0.append(perturbed_state(iss12.initial.vector(), att, rate, mom))
        rel = np.diag(rng.uniform(-0.05, 0.05, 3)) if k % 4 == 0 else np.zeros((3, 3))
        dj.append(rel * np.asarray(iss12.inertia))
        bias.append(rng.uniform(-0.3, 0.3, 3) if k % 5 == 0 else np.zeros(3))
    x0.append(perturbed_state(iss12.initial.vector(), momentum=(3000.0, 3000.0, 3000.0)))
    dj.append(np.zeros((3, 3)))
    bias.append(np.zeros(3))
    return {"x0": np.array(x0), "dj": np.array(dj), "bias": np.array(bias)}


@pytest.fixture(scope="module")
def batch_and_singles(
    iss12: scenario.Scenario, nominal12_z: Solution, spread: dict[str, np.ndarray]
) -> tuple[object, list[object]]:
    sc = iss12
    cmd = nominal_commands(nominal12_z, sc.inertia, sc.kd, sc.command_interval)
    j = np.asarray(sc.inertia)
    batch = simulate_batch(
        cmd,
        spread["x0"],
        sc.t0,
        sc.tf,
        j[None] + spread["dj"],
        spread["bias"],
        sc.orbit_rate,
        sc.h_sat,
        j,
        sc.kp,
        sc.kd,
        _target(sc),
    )
    singles = []
    for x0, dj, b in zip(spread["x0"], spread["dj"], spread["bias"], strict=True):
        plant = PlantModel(
            inertia=j, orbit_rate=sc.orbit_rate, h_sat=sc.h_sat, inertia_error=dj, bias_torque=b
        )
        singles.append(fly(sc, nominal12_z, x0=x0, plant=plant))
    return batch, singles


def test_batch_agrees_with_adaptive_single_runs(batch_and_singles: tuple) -> None:  # type: ignore[type-arg]
    batch, singles = batch_and_singles
    sat = np.array([s.saturated for s in singles])
    assert sat.any() and (~sat).any()  # the spread covers both outcomes
    np.testing.assert_array_equal(batch.saturated, sat)
    peak = np.array([s.peak_momentum for s in singles])
    np.testing.assert_allclose(batch.peak_momentum, peak, rtol=1e-3)  # issue: 0.1 %
    att = np.array([s.attitude_error_deg for s in singles])
    rate = np.array([s.rate_error for s in singles])
    mom = np.array([s.momentum_error for s in singles])
    ok = ~sat
    np.testing.assert_allclose(batch.attitude_error_deg[ok], att[ok], rtol=1e-2, atol=1e-4)
    np.testing.assert_allclose(batch.rate_error[ok], rate[ok], rtol=1e-2, atol=1e-9)
    np.testing.assert_allclose(batch.momentum_error[ok], mom[ok], rtol=1e-2, atol=0.5)
    t_single = np.array([s.saturation_time_s if s.saturated else np.nan for s in singles])
    # saturation time located within one fixed step
    np.testing.assert_allclose(batch.saturation_time_s[sat], t_single[sat], atol=batch.step_s)
    assert np.all(batch.peak_momentum_pct[sat] == 100.0)


def test_batch_converges_with_step(
    iss12: scenario.Scenario, nominal12_z: Solution, spread: dict
) -> None:  # type: ignore[type-arg]
    sc = iss12
    cmd = nominal_commands(nominal12_z, sc.inertia, sc.kd, sc.command_interval)
    # smooth runs only (saturation switches the torque projection: first order there)
    x0 = np.array(
        [
            perturbed_state(sc.initial.vector(), np.radians([0.5, -0.5, 0.5])),
            perturbed_state(sc.initial.vector(), rate=np.radians([2e-3, -2e-3, 1e-3])),
        ]
    )
    runs = [
        simulate_batch(
            cmd,
            x0,
            sc.t0,
            sc.tf,
            sc.inertia,
            np.zeros(3),
            sc.orbit_rate,
            sc.h_sat,
            sc.inertia,
            sc.kp,
            sc.kd,
            _target(sc),
            max_step=h,
        )
        for h in (10.0, 5.0, 2.5)
    ]
    assert not any(r.saturated.any() for r in runs)
    scale = np.array([sc.orbit_rate] * 3 + [sc.h_max] * 3 + [1.0] * 4)
    e1 = np.abs((runs[0].final_states - runs[2].final_states) / scale).max()
    e2 = np.abs((runs[1].final_states - runs[2].final_states) / scale).max()
    assert e2 < e1 / 8  # RK4: fourth order (ideal ratio 16, (e1 - e2) / e2 ≈ 15)


def test_batch_sample_independent_of_batch(
    iss12: scenario.Scenario, nominal12_z: Solution, spread: dict
) -> None:  # type: ignore[type-arg]
    sc = iss12
    cmd = nominal_commands(nominal12_z, sc.inertia, sc.kd, sc.command_interval)
    args = (
        sc.t0,
        sc.tf,
        sc.inertia,
        np.zeros(3),
        sc.orbit_rate,
        sc.h_sat,
        sc.inertia,
        sc.kp,
        sc.kd,
        _target(sc),
    )
    whole = simulate_batch(cmd, spread["x0"], *args)
    part = simulate_batch(cmd, spread["x0"][3:5], *args)
    np.testing.assert_array_equal(part.final_states, whole.final_states[3:5])
    np.testing.assert_array_equal(part.peak_momentum, whole.peak_momentum[3:5])
    # a batch of one flies on Python floats: the same bits, per-sample plant and
    # bias, torque limit and saturation included
    j = np.asarray(sc.inertia)[None] + spread["dj"]
    for torque_max in (None, 1.5):
        full = simulate_batch(cmd, spread["x0"], sc.t0, sc.tf, j, spread["bias"], *args[4:],
                              torque_max=torque_max)  # fmt: skip
        assert torque_max is not None or full.saturated.any()
        for k in range(len(spread["x0"])):
            one = simulate_batch(cmd, spread["x0"][k : k + 1], sc.t0, sc.tf, j[k : k + 1],
                                 spread["bias"][k : k + 1], *args[4:],
                                 torque_max=torque_max)  # fmt: skip
            np.testing.assert_array_equal(one.final_states, full.final_states[k : k + 1])
            np.testing.assert_array_equal(one.peak_momentum, full.peak_momentum[k : k + 1])
            np.testing.assert_array_equal(one.saturation_time_s, full.saturation_time_s[k : k + 1])


def test_batch_rejects_bad_input(iss12: scenario.Scenario, nominal12_z: Solution) -> None:
    sc = iss12
    cmd = nominal_commands(nominal12_z, sc.inertia, sc.kd, sc.command_interval)
    args = (
        sc.t0,
        sc.tf,
        sc.inertia,
        np.zeros(3),
        sc.orbit_rate,
        sc.h_sat,
        sc.inertia,
        sc.kp,
        sc.kd,
        _target(sc),
    )
    with pytest.raises(ValueError, match=r"\(S, 10\)"):
        simulate_batch(cmd, np.zeros(10), *args)
    bad = np.tile(sc.initial.vector(), (2, 1))
    bad[1, 0] = np.nan
    with pytest.raises(ValueError, match="finite"):
        simulate_batch(cmd, bad, *args)


def test_plant_inverse_is_exact_per_sample(iss12: scenario.Scenario, spread: dict) -> None:  # type: ignore[type-arg]
    # the batch's J⁻¹ is element-wise: each matrix of a stack gets the bits it gets alone
    # (LAPACK's need not, on every CPU), and it is J's inverse to rounding
    from zpm.plant.loop import inverse3 as _inverse3

    j = np.asarray(iss12.inertia)[None] + spread["dj"]
    stack = _inverse3(j)
    for k in range(len(j)):
        np.testing.assert_array_equal(_inverse3(j[k]), stack[k])
        np.testing.assert_allclose(stack[k] @ j[k], np.eye(3), rtol=0, atol=1e-14)
    with pytest.raises(ValueError, match="singular"):
        _inverse3(np.zeros((3, 3)))


def test_a_peak_between_step_ends_saturates_as_in_the_single_run(
    iss12: scenario.Scenario, nominal12_z: Solution
) -> None:
    """|h| that reaches h_sat inside a 10-s step and comes back down is a saturation.

    This start peaks at 11,206.5 ft·lbf·s (adaptive single run, no limit); with the
    capacity set to 11,182 the single run saturates, and so must the batch, although
    no step end reaches h_sat (before: saturated False with peak 11,206.5 > h_sat).
    """
    sc = iss12
    h_sat = 11_182.0
    x0 = perturbed_state(
        sc.initial.vector(),
        np.radians([-1.2, 0.547, 0.184]),
        np.radians([2.832, -1.568, -2.245]) * 1e-3,
    )
    j = np.asarray(sc.inertia)
    single = fly(
        sc, nominal12_z, x0=x0, plant=PlantModel(inertia=j, orbit_rate=sc.orbit_rate, h_sat=h_sat)
    )
    cmd = nominal_commands(nominal12_z, sc.inertia, sc.kd, sc.command_interval)

    def batch(starts: np.ndarray) -> object:
        return simulate_batch(
            cmd, starts, sc.t0, sc.tf, j, np.zeros(3), sc.orbit_rate, h_sat, j, sc.kp, sc.kd,
            _target(sc),
        )  # fmt: skip

    one = batch(x0[None])
    assert single.saturated
    assert one.saturated.tolist() == [True]  # type: ignore[attr-defined]
    assert one.peak_momentum.tolist() == [h_sat]  # type: ignore[attr-defined]
    t_sat = float(one.saturation_time_s[0])  # type: ignore[attr-defined]
    assert single.saturation_time_s == pytest.approx(t_sat, abs=sc.command_interval)
    # the rule everywhere: a sample not saturated never peaks at or above h_sat
    rng = np.random.default_rng(3)
    starts = np.array(
        [
            perturbed_state(
                sc.initial.vector(),
                np.radians(rng.uniform(-2, 2, 3)),
                np.radians(rng.uniform(-3, 3, 3)) * 1e-3,
            )
            for _ in range(40)
        ]
    )
    many = batch(np.vstack([starts, x0[None]]))
    free = ~many.saturated  # type: ignore[attr-defined]
    assert np.all(many.peak_momentum[free] < h_sat)  # type: ignore[attr-defined]
    assert many.saturated[-1]  # type: ignore[attr-defined]
