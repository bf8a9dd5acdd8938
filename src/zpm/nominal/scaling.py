"""The scaling of a scenario's nominal problem (docs/method.md §5.4): reference units,
the initial slack and the parameter vector of the scaled model functions.

Below both :mod:`zpm.nominal.problem` (the solve) and :mod:`zpm.nominal.verify` (the
check of a solution), which both scale a scenario the same way.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from zpm.nominal import model
from zpm.nominal.model import Scales
from zpm.state import MOMENTUM
from zpm.types import FloatArray

if TYPE_CHECKING:
    from zpm.scenario import Scenario


def scales_for(scenario: Scenario) -> Scales:
    """Reference units of docs/method.md §5.4: ``J_ref`` the mean principal moment of inertia."""
    j_ref = float(np.trace(np.asarray(scenario.inertia)) / 3.0)
    return Scales(inertia=j_ref, orbit_rate=float(scenario.orbit_rate))


def initial_slack(h: FloatArray, h_max: float) -> FloatArray:
    """Slack ``a = √(2(h_max² − |h|²))`` that makes ``g = 0`` (docs/method.md §5.2)."""
    margin = h_max**2 - np.sum(np.asarray(h) ** 2, axis=-1)
    return np.sqrt(2.0 * np.maximum(margin, 0.0))


def _boundary_vectors(
    scenario: Scenario, formulation: str, sc: Scales
) -> tuple[FloatArray, FloatArray]:
    x0 = scenario.initial.vector()
    xf = scenario.final.vector()
    if formulation == "slack":
        x0 = np.append(x0, initial_slack(x0[MOMENTUM], scenario.h_max))
    unit0 = sc.state(formulation)
    return x0 / unit0, xf / sc.state("inequality")


def scaled_parameters(
    scenario: Scenario, formulation: str, bias_torque: FloatArray | None = None
) -> FloatArray:
    """Parameter vector of the scaled model functions (:mod:`zpm.nominal.model`).

    ``bias_torque`` is a constant body-frame disturbance ``τ_d`` of (D1) in the
    scenario's torque unit (zero when omitted, as in every nominal design).
    """
    sc = scales_for(scenario)
    x0, xf = _boundary_vectors(scenario, formulation, sc)
    bias = None if bias_torque is None else np.asarray(bias_torque, dtype=float) / sc.torque
    return model.pack_params(
        np.asarray(scenario.inertia) / sc.inertia, scenario.h_max / sc.momentum, x0, xf, bias
    )


__all__ = ["initial_slack", "scaled_parameters", "scales_for"]
