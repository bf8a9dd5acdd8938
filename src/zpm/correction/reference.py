"""The expected flight: what the corrections measure the vehicle against (docs/corrections.md).

The PD loop flies zero-order-held commands, so even the model plant with no
error at all does not ride exactly on the nominal ``x*(t)``: it lags each held
command a little (measured on 12A.1 at the 10-s command interval: 3e-3 in
scaled rate and momentum after 100 s, ten times less at 1 s).  A correction
that takes ``x − x*`` as the error re-plans that lag as if it were a
navigation error; the next flight segment lags the new plan by the same
amount again, and every update adds it once more — with updates every 100 s
the unperturbed 12A.1 error grows linearly to 0.15 rad and the CMGs saturate.

The cure is the usual two-degree-of-freedom split: the feedback acts on the
deviation from the *expected* closed-loop flight of the feed-forward — the
model plant flying the nominal commands from the nominal initial state, with
the same command interval.  With no perturbation the measured and expected
states agree, every correction is zero and the flight is the open-loop
flight, however often it updates.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

from zpm.control import Commands
from zpm.dynamics import PlantModel
from zpm.plant.batch import simulate_batch
from zpm.plant.loop import Target
from zpm.plant.single import simulate
from zpm.types import FloatArray

if TYPE_CHECKING:
    from zpm.scenario import Scenario


def expected_flight(
    scenario: Scenario,
    commands: Commands,
    times: ArrayLike,
    batch_step_s: float | None = None,
) -> FloatArray:
    """Model-plant states ``[ω, h, q]`` (len(times), 10) flying ``commands`` from the start.

    ``times`` increasing, from ``scenario.t0``.  With ``batch_step_s`` the
    batched fixed-step RK4 of the campaigns flies it (the same integrator as
    the samples it is compared with), otherwise the adaptive single run.
    """
    t = np.asarray(times, dtype=float)
    out = np.empty((t.size, 10))
    x = scenario.initial.vector()
    target = Target(
        omega=np.asarray(scenario.final.omega),
        momentum=np.asarray(scenario.final.momentum),
        quaternion=np.asarray(scenario.final.quaternion),
    )
    j = np.asarray(scenario.inertia, dtype=float)
    plant = PlantModel(
        inertia=j, orbit_rate=scenario.orbit_rate, h_sat=scenario.h_sat,
        torque_max=scenario.torque_max,
    )  # fmt: skip
    t_now = float(scenario.t0)
    for i, t_k in enumerate(t):
        if t_k > t_now + 1e-9:
            if batch_step_s is None:
                x = simulate(
                    commands, x, t_now, float(t_k), plant, j, scenario.kp, scenario.kd, target
                ).final_state
            else:
                x = simulate_batch(
                    commands, x[None], t_now, float(t_k), j, np.zeros(3), scenario.orbit_rate,
                    scenario.h_sat, j, scenario.kp, scenario.kd, target, max_step=batch_step_s,
                    torque_max=scenario.torque_max,
                ).final_states[0]  # fmt: skip
            t_now = float(t_k)
        out[i] = x
    return out
