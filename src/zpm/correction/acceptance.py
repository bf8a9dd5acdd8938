"""Plan acceptance: whether a guidance update's plan is flown (docs/method.md §7.4).

A linear law (NOC, MPC) knows nothing of the momentum bound, so its plans are
checked against it (:func:`plan_accepted`, :data:`PLAN_MARGIN`); a refused
plan is flown all the same when keeping the commands in force is predicted to
saturate the CMGs (:func:`keep_peak`, :func:`plan_rescued`); in a batch
:func:`rescue_refused` makes that decision for the plant.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from zpm.plant.batch import BatchCommands, KeptCommands, simulate_batch
from zpm.types import FloatArray

#: Per-law margin over h_max, as a fraction of h_sat − h_max, that a linear plan may ask for.
#: Measured: docs/experiments/2026-12-22-tuned-constants.md#plan_margin.
PLAN_MARGIN = {"noc": 0.1, "mpc": 0.5}


def below_capacity(planned_peak: ArrayLike, h_sat: float) -> NDArray[np.bool_]:
    """Whether plans may fly at all: their own planned peak ``|h|`` stays below ``h_sat``.

    The rule of every mode (docs/method.md §7.4): a plan that itself asks for the CMGs'
    whole capacity is refused, whatever the law, the rescue or the bound it was planned
    with, and the commands in force stay.  ``NaN`` (nothing planned) passes.
    """
    peak = np.asarray(planned_peak, dtype=float)
    return np.asarray(~(peak >= float(h_sat)), dtype=bool)


def capacity_refusal(planned_peak: float, h_sat: float) -> str:
    """The message of a plan :func:`below_capacity` refuses."""
    return (
        f"plan refused: planned peak |h| {planned_peak:.6g} reaches h_sat = {h_sat:g} "
        "(no plan above capacity is flown); previous commands kept"
    )


def plan_accepted(
    planned_peak: ArrayLike,
    measured_momentum: ArrayLike,
    h_max: float,
    h_sat: float,
    margin: float,
) -> Any:
    """Whether a linear plan respects the bound (see :data:`PLAN_MARGIN`)."""
    limit = float(h_max) + float(margin) * (float(h_sat) - float(h_max))
    allowed = np.maximum(limit, np.asarray(measured_momentum, dtype=float))
    return np.asarray(planned_peak, dtype=float) <= allowed


def keep_peak(kept: KeptCommands) -> FloatArray:
    """Peak ``|h|`` predicted for keeping the commands in force, per kept sample (R,).

    The guidance's own model (``kept.inertia`` known exactly, no disturbance) flies
    each sample's commands (``kept.quaternions`` (R, M, 4), ``kept.rates`` (R, M, 3) at
    ``kept.commands.times``) from ``kept.states`` (R, 10) over ``[t_c, t_stop]``;
    ``h_sat`` where that flight saturates (:func:`plan_rescued` decides what it means
    for a refused plan).  The guidance predicts to the end of the maneuver: keeping
    the commands with no correction after this one, whatever the update
    schedule, so that more updates cannot make the decision worse.  One sample
    costs about 15 ms per 1,000 s of flight (one core).
    """
    k = kept
    pred = simulate_batch(
        k.commands, k.states, k.t_c, k.t_stop, k.inertia, np.zeros(3), k.orbit_rate, k.h_sat,
        k.inertia, k.kp, k.kd, k.target, k.max_step, torque_max=k.torque_max,
        per_sample=(k.quaternions, k.rates),
    )  # fmt: skip
    return pred.peak_momentum


def plan_rescued(planned_peak: ArrayLike, kept_peak: ArrayLike, h_sat: float) -> NDArray[np.bool_]:
    """Whether a plan the plan check refused is flown all the same (docs/corrections.md).

    Only when keeping the commands in force to the end of the maneuver is
    predicted to saturate the CMGs (``kept_peak`` from :func:`keep_peak` reaches
    ``h_sat``) while the plan itself stays below ``h_sat``: keeping them is then
    a failure in the guidance's own model, and the plan is the only chance.  A
    kept flight that merely peaks higher than the plan does not count, because
    a refused plan's peak is the linear model's and far from the nominal it is
    not to be trusted (measured: flying the plan whenever the kept peak was the
    higher failed 18 of 250 13A.1 rate samples with NOC, against 3 with no
    exception at all and 0 with this one).
    """
    kept = np.asarray(kept_peak, dtype=float)
    planned = np.asarray(planned_peak, dtype=float)
    return np.asarray((kept >= float(h_sat)) & (planned < float(h_sat)), dtype=bool)


def rescue_refused(out: BatchCommands, kept: KeptCommands) -> BatchCommands:
    """``out`` with the refused samples whose plans :func:`plan_rescued` flies accepted.

    A :class:`~zpm.plant.batch.Rescue`: the batched plant calls it with the
    refused samples' commands in force (``kept``); :func:`keep_peak` predicts
    keeping them, in the guidance's own model, to the end of the maneuver.
    """
    if out.accepted is None or out.planned_peak is None:
        return out
    peak = keep_peak(kept)
    worse = plan_rescued(out.planned_peak[kept.samples], peak, kept.h_sat)
    accepted = out.accepted.copy()
    accepted[kept.samples[worse]] = True
    return dataclasses.replace(out, accepted=accepted)
