"""A nominal flown open loop in the plant: the reference flight of a design (docs/method.md §3).

:func:`fly` samples the nominal's feed-forward commands every command interval
(:func:`zpm.control.nominal_commands`) and flies them in the adaptive plant of
:mod:`zpm.plant.single`.  It lives with the nominal, above the plant, because it
checks that the nominal is one of the scenario's (:mod:`zpm.nominal.check`): the
plant itself knows no nominal.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

from zpm.dynamics import PlantModel
from zpm.nominal.check import check_nominal_for
from zpm.plant.loop import Target
from zpm.plant.single import SimulationResult, _checked_flight, simulate

if TYPE_CHECKING:
    from zpm.nominal.solution import Solution
    from zpm.scenario import Scenario

__all__ = ["fly"]


def fly(
    scenario: Scenario,
    solution: Solution,
    x0: ArrayLike | None = None,
    command_interval: float | None = None,
    plant: PlantModel | None = None,
    kp: float | None = None,
    kd: float | None = None,
) -> SimulationResult:
    """Fly a nominal ``solution`` of ``scenario`` in the plant (open loop, docs/method.md §3).

    Defaults: the scenario's initial state, command interval and gains, and a
    plant that is exactly the optimiser's model (no inertia error, no
    disturbance) — pass ``plant`` to fly a different vehicle.

    Every argument is checked first (:mod:`zpm.validation`, the command line's
    checks): a bad one raises :class:`~zpm.validation.ValidationError` naming it.
    """
    from zpm.control import nominal_commands

    interval, start, kp_, kd_ = _checked_flight(
        scenario, solution, x0, command_interval, plant, kp, kd
    )
    check_nominal_for(scenario, solution)  # NominalError: another scenario's, or not a solution
    plant_ = plant or PlantModel(
        inertia=np.asarray(scenario.inertia),
        orbit_rate=scenario.orbit_rate,
        h_sat=scenario.h_sat,
        torque_max=getattr(scenario, "torque_max", None),
    )
    commands = nominal_commands(solution, scenario.inertia, kd_, interval)
    target = Target(
        omega=np.asarray(scenario.final.omega),
        momentum=np.asarray(scenario.final.momentum),
        quaternion=np.asarray(scenario.final.quaternion),
    )
    return simulate(
        commands,
        start,
        solution.t0,
        solution.tf,
        plant_,
        scenario.inertia,
        kp_,
        kd_,
        target,
        command_interval=interval,
    )
