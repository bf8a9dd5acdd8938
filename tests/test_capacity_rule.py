"""No plan above capacity is ever flown, by any mode (issue 19 item 3; docs/method.md §7.4).

A plan whose own planned peak |h| reaches h_sat is refused and reported, and the
commands in force stay: in the single flight (``zpm.correction.guidance._update``,
every mode's updates pass there) and in the batched plant of the campaigns.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from zpm import scenario
from zpm.control import Commands, nominal_commands
from zpm.correction import guidance
from zpm.correction.acceptance import below_capacity
from zpm.correction.updates import KeepPrediction, Update, UpdateRequest
from zpm.nominal import Solution
from zpm.plant.batch import BatchCommands, simulate_batch
from zpm.plant.loop import Target


def _target(sc: scenario.Scenario) -> Target:
    return Target(
        np.asarray(sc.final.omega), np.asarray(sc.final.momentum), np.asarray(sc.final.quaternion)
    )


def test_below_capacity_is_strict_and_passes_nothing_planned() -> None:
    h_sat = 14400.0
    got = below_capacity([14399.99, 14400.0, 2e4, np.nan], h_sat)
    assert got.tolist() == [True, False, False, True]


@dataclass
class _Law:
    """A mode whose every plan asks for ``peak``; its commands are the nominal's."""

    peak: float
    commands: Commands

    def update(self, ask: UpdateRequest) -> tuple[Update, Commands]:
        return Update(ask.t_c, 0.001, True, "ok", None, self.peak), self.commands


@pytest.mark.parametrize("fraction", [1.0, 1.5, 4.6])
def test_single_flight_refuses_a_plan_at_or_above_h_sat(
    iss12: scenario.Scenario, nominal12_z: Solution, fraction: float
) -> None:
    cmd = nominal_commands(nominal12_z, iss12.inertia, iss12.kd, iss12.command_interval)
    x = iss12.initial.vector()
    keep = KeepPrediction(cmd, x, iss12.t0, iss12.tf, iss12, _target(iss12))
    ask = UpdateRequest(iss12.t0, x, cmd.times, None, None, keep)
    law = _Law(fraction * iss12.h_sat, cmd)
    update, commands = guidance._update(law, ask)
    assert commands is None and update.ok is False
    assert update.message.startswith("plan refused: planned peak |h|")
    assert "reaches h_sat" in update.message
    below = _Law(0.99 * iss12.h_sat, cmd)
    update, commands = guidance._update(below, ask)
    assert update.ok is True and commands is cmd


@dataclass(frozen=True)
class _BatchUpdate:
    """A batch update at ``time_s`` planning ``peaks`` per sample with other commands."""

    time_s: float
    peaks: np.ndarray
    quaternions: np.ndarray
    rates: np.ndarray

    def commands(self, states: np.ndarray) -> BatchCommands:
        n = states.shape[0]
        q = np.repeat(self.quaternions[None], n, axis=0)
        w = np.repeat(self.rates[None], n, axis=0)
        return BatchCommands(q, w, np.ones(n, dtype=bool), self.peaks.copy())


def test_batch_refuses_plans_at_or_above_h_sat(
    iss12: scenario.Scenario, nominal12_z: Solution
) -> None:
    """Three samples, one start: the update's commands (a hold of the initial attitude,
    which flies differently from the nominal) are taken only where the planned peak is
    below h_sat; a refused sample flies the nominal, bit for bit, and is counted."""
    sc = iss12
    cmd = nominal_commands(nominal12_z, sc.inertia, sc.kd, sc.command_interval)
    x0 = np.repeat(sc.initial.vector()[None], 3, axis=0)
    j = np.asarray(sc.inertia)
    t_c = sc.t0 + 10 * sc.command_interval
    k = cmd.index_at(t_c)
    hold_q = np.repeat(cmd.quaternions[k][None], cmd.times.size - k, axis=0)
    hold_w = np.zeros((cmd.times.size - k, 3))
    peaks = np.array([0.5, 1.0, 2.0]) * sc.h_sat
    upd = _BatchUpdate(t_c, peaks, hold_q, hold_w)
    args = (sc.t0, sc.tf, j, np.zeros(3), sc.orbit_rate, sc.h_sat, j, sc.kp, sc.kd, _target(sc))
    guided = simulate_batch(cmd, x0, *args, updates=(upd,))
    plain = simulate_batch(cmd, x0, *args)
    assert guided.updates_refused is not None
    assert guided.updates_refused.tolist() == [0.0, 1.0, 1.0]
    np.testing.assert_array_equal(guided.peak_momentum[1:], plain.peak_momentum[1:])
    assert guided.attitude_error_deg[0] != plain.attitude_error_deg[0]  # the hold flew
