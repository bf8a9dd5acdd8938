"""A refused linear plan is flown when keeping the commands is predicted to saturate.

The plan check (``corrector.plan_accepted``) refuses NOC and MPC plans above their
limit; ``simulate.keep_peak`` predicts, in the guidance's own model, what keeping the
commands in force flies to the end of the maneuver, and ``simulate.plan_rescued`` flies
the refused plan when that prediction saturates.  The single flight and the batched
campaign decide alike.
"""

from __future__ import annotations

import numpy as np
import pytest

from zpm import control, scenario
from zpm.campaign.runner import build_context
from zpm.correction.acceptance import keep_peak, plan_rescued
from zpm.correction.guidance import fly_guided
from zpm.nominal import Solution
from zpm.plant.batch import DEFAULT_BATCH_STEP_S, KeptCommands, simulate_batch
from zpm.plant.loop import Target
from zpm.plant.perturbation import perturbed_state

# 13A.1 window campaign, seed 0, sample 115 (docs/corrections.md): the PD loop's
# transient on this 4.8° error saturates the CMGs 43 s into the open-loop flight
ATTITUDE_DEG = (-2.961273832713613, -3.0262753948677337, 2.219139245130921)
RATE_MDEG_S = (-2.787031496320453, 7.277349934390868, 1.6364093554375423)


def _target(s: scenario.Scenario) -> Target:
    return Target(
        omega=np.asarray(s.final.omega),
        momentum=np.asarray(s.final.momentum),
        quaternion=np.asarray(s.final.quaternion),
    )


def _kept(
    s: scenario.Scenario,
    cmds: control.Commands,
    q: np.ndarray,
    w: np.ndarray,
    states: np.ndarray,
    t_c: float,
    t_stop: float,
) -> KeptCommands:
    """Keeping ``q``, ``w`` in force from ``states`` at ``t_c`` to ``t_stop`` in ``s``."""
    return KeptCommands(
        np.arange(len(states)), cmds, q, w, states, t_c, t_stop, np.asarray(s.inertia),
        s.orbit_rate, s.h_sat, s.kp, s.kd, _target(s), DEFAULT_BATCH_STEP_S, None,
    )  # fmt: skip


def test_plan_rescued_only_when_keeping_saturates() -> None:
    rescued = plan_rescued(
        [8_000.0, 8_000.0, 14_500.0, 14_400.0], [14_400.0, 14_000.0, 14_400.0, 14_400.0], 14_400.0
    )
    assert rescued.tolist() == [True, False, False, False]


def test_keep_peak_flies_each_samples_own_commands(
    iss12: scenario.Scenario, nominal12_s: Solution
) -> None:
    s = iss12
    cmds = control.nominal_commands(nominal12_s, s.inertia, s.kd, s.command_interval)
    x0 = np.stack(
        [
            perturbed_state(s.initial.vector(), np.radians([0.0, 2.0, -3.0])),
            perturbed_state(s.initial.vector(), rate=np.radians([4e-3, 0.0, 2e-3])),
        ]
    )
    t_c, t_stop = 1000.0, 2000.0
    shared = simulate_batch(
        cmds, x0, 0.0, t_c, s.inertia, np.zeros(3), s.orbit_rate, s.h_sat, s.inertia,
        s.kp, s.kd, _target(s),
    )  # fmt: skip
    states = shared.final_states
    # sample 1 gets the commands of 50 s later: its own flight, not sample 0's
    q = np.stack([cmds.quaternions, np.roll(cmds.quaternions, -5, axis=0)])
    w = np.stack([cmds.rates, np.roll(cmds.rates, -5, axis=0)])
    both = keep_peak(_kept(s, cmds, q, w, states, t_c, t_stop))
    for i in range(2):
        alone = simulate_batch(
            control.Commands(cmds.times, q[i], w[i]), states[i : i + 1], t_c, t_stop,
            s.inertia, np.zeros(3), s.orbit_rate, s.h_sat, s.inertia, s.kp, s.kd, _target(s),
        )  # fmt: skip
        assert both[i] == pytest.approx(alone.peak_momentum[0], rel=1e-12)
    assert both[0] != pytest.approx(both[1], rel=1e-6)
    with pytest.raises(ValueError, match="per-sample commands"):
        keep_peak(_kept(s, cmds, q[:1], w, states, t_c, t_stop))


def test_refused_plan_flown_when_keeping_saturates(
    iss13: scenario.Scenario, nominal13_s: Solution
) -> None:
    s = iss13
    x0 = perturbed_state(
        s.initial.vector(), np.radians(ATTITUDE_DEG), np.radians(np.asarray(RATE_MDEG_S) * 1e-3)
    )
    open_loop = fly_guided(s, nominal13_s, "open", x0=x0).flight
    assert open_loop.saturated and open_loop.saturation_time_s is not None
    assert open_loop.saturation_time_s < 100.0
    guided = fly_guided(s, nominal13_s, "noc", 1000.0, x0=x0)
    first = guided.updates[0]
    # above NOC's plan limit, h_max + 0.1 (h_sat - h_max), yet flown
    assert first.planned_peak is not None
    assert first.planned_peak > s.h_max + 0.1 * (s.h_sat - s.h_max)
    assert first.ok and "predicted to saturate" in first.message
    assert first.flown_peak is not None and first.flown_peak < s.h_max
    assert not guided.flight.saturated
    # the batched campaign flight makes the same decision
    ctx = build_context(s, nominal13_s, "attitude", 0, guidance="noc")
    batch = simulate_batch(
        ctx.commands, x0[None], ctx.t0, ctx.tf, s.inertia, np.zeros(3), ctx.orbit_rate,
        ctx.h_sat, ctx.inertia, ctx.kp, ctx.kd, ctx.target, max_step=ctx.step_s,
        updates=ctx.updates, torque_max=ctx.torque_max,
    )  # fmt: skip
    assert not batch.saturated[0]
    assert batch.peak_momentum[0] == pytest.approx(guided.flight.peak_momentum, rel=2e-2)
