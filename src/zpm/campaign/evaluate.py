"""Fly one chunk of a campaign: perturb, simulate in batch, tabulate (docs/method.md §8).

A :class:`CampaignContext` carries everything a worker needs (it pickles,
so it travels to processes and Dask workers); :func:`evaluate` turns sample
indices into one table row per sample.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from zpm import attitude
from zpm.campaign.perturbations import FACTOR_RANGES, Perturbations, sample
from zpm.control import Commands
from zpm.correction.uncertainty import POSTERIOR_COLUMNS, posterior_columns
from zpm.plant.batch import DEFAULT_BATCH_STEP_S, BatchResult, simulate_batch
from zpm.plant.loop import Target
from zpm.state import MOMENTUM, OMEGA, QUATERNION
from zpm.types import FloatArray

#: Columns of the per-sample table, in order (units: docs/campaigns.md).
COLUMNS = (
    "index",
    "d_roll_deg", "d_pitch_deg", "d_yaw_deg",
    "d_rate_x_mdeg_s", "d_rate_y_mdeg_s", "d_rate_z_mdeg_s",
    "d_momentum_x", "d_momentum_y", "d_momentum_z",
    "d_inertia_xx", "d_inertia_yy", "d_inertia_zz",
    "d_inertia_xy", "d_inertia_xz", "d_inertia_yz",
    "bias_x", "bias_y", "bias_z",
    "attitude_deg", "rate_mdeg_s", "momentum_norm", "inertia_frac", "bias_norm",
    "peak_momentum", "peak_momentum_pct", "saturated", "saturation_time_s",
    "attitude_error_deg", "rate_error_mdeg_s", "momentum_error",
    "planned_peak_momentum", "updates_refused", "updates_fallback",
    "estimate_inertia_error", "estimate_bias_error", *POSTERIOR_COLUMNS,
)  # fmt: skip

#: The column of :data:`COLUMNS` recording each range key's drawn magnitude, where the
#: two names differ (a vector range is recorded as its norm).
_MAGNITUDE_OF_RANGE = {"momentum": "momentum_norm", "bias_torque": "bias_norm"}

#: The perturbation-magnitude column(s) each factor is judged by (docs/method.md §8):
#: those of the ranges it draws (:data:`~zpm.campaign.perturbations.FACTOR_RANGES`).
MAGNITUDE: dict[str, tuple[str, ...]] = {
    factor: tuple(_MAGNITUDE_OF_RANGE.get(key, key) for key in keys)
    for factor, keys in FACTOR_RANGES.items()
}


@dataclass(frozen=True)
class CampaignContext:
    """One maneuver to stress: nominal initial state, commands, plant constants."""

    scenario_name: str
    factor: str
    seed: int
    ranges: dict[str, float]
    x0: FloatArray  # nominal initial state [ω, h, q]
    t0: float
    tf: float
    inertia: FloatArray  # the optimiser's and controller's J
    orbit_rate: float
    h_sat: float
    kp: float
    kd: float
    commands: Commands
    target: Target
    step_s: float = DEFAULT_BATCH_STEP_S
    #: guidance (docs/method.md §7.4): "open", or "noc"/"mpc" flown through precomputed
    #: gains, one per update time (batched); "reopt" flies sample by sample
    guidance: str = "open"
    update_interval_s: float | None = None
    updates: tuple[Any, ...] = ()
    #: for a mode flown sample by sample (``reopt``, ``commands``): the scenario and
    #: formulation-S nominal, the shared :class:`~zpm.campaign.setup.SampleLaw` and the
    #: expected flight at the update times
    reopt_problem: tuple[Any, ...] | None = None
    #: the hold between commands (s), which a sample-by-sample flight flies at
    command_interval: float | None = None
    #: CMG torque limit of the plant (``[maneuver] torque_max``), ``None`` for none
    torque_max: float | None = None
    #: the guidance's sensors (a :class:`zpm.sensors.SensorModel`; docs/method.md §12.4),
    #: each sample's noise seeded by (scenario, factor, seed, index); ``None``: the truth
    sensors: Any = None


def _sensing(ctx: CampaignContext, indices: Any) -> Any:
    """The sensors and navigation of samples ``indices`` (``None`` without sensors)."""
    if ctx.sensors is None or ctx.sensors.is_zero:
        return None
    from zpm.navigation import Sensing

    return Sensing(ctx.sensors, ctx.orbit_rate, ctx.scenario_name, ctx.factor, ctx.seed, indices)


def _fly_per_sample(
    ctx: CampaignContext,
    x0: FloatArray,
    j_plant: FloatArray,
    bias: FloatArray,
    indices: NDArray[np.int64],
) -> BatchResult:
    """A mode flown sample by sample (``reopt``, ``commands``), one adaptive single run
    per sample (docs/method.md §7.4).

    Each update is capped at its IPOPT iteration cap
    (:data:`~zpm.correction.reopt.DEFAULT_MAX_ITER`,
    :data:`~zpm.correction.command_replan.DEFAULT_MAX_ITER`) and has no wall-time budget
    (nor has the fallback's convex solve, built so by
    :mod:`zpm.campaign.setup`), so a sample flies the same whatever the machine's load;
    an update that does not converge flies its fallback and is counted in
    ``updates_fallback``.  Nothing a sample leaves behind reaches the next one: each gets
    its own :class:`~zpm.correction.reopt.Reoptimiser` (warm-started from the nominal),
    or its own warm starts of the shared command re-planner; the shared laws only cache
    their grids and designs (built before the chunk), and the IPOPT instances keep no
    state between solves; with the interpolation's weights seeded
    (:func:`zpm.lgl.barycentric`) a sample's row is the same bits in any chunk, order
    and process.
    """
    from zpm.correction.guidance import fly_guided
    from zpm.dynamics import PlantModel

    assert ctx.reopt_problem is not None
    scenario, nominal, shared, reference = ctx.reopt_problem
    rows, planned, refused, fallbacks = [], [], [], []
    for index, x, j, b in zip(indices, x0, j_plant, bias, strict=True):
        plant = PlantModel(
            inertia=ctx.inertia,
            orbit_rate=ctx.orbit_rate,
            h_sat=ctx.h_sat,
            inertia_error=j - ctx.inertia,
            bias_torque=b,
            torque_max=ctx.torque_max,
        )
        flight = fly_guided(
            scenario, nominal, ctx.guidance, ctx.update_interval_s, x0=x, plant=plant,
            command_interval=ctx.command_interval, reference=reference,
            sensors=_sensing(ctx, [index]), **shared.flight_arguments(scenario, nominal),
        )  # fmt: skip
        rows.append(flight.flight)
        peaks = [u.planned_peak for u in flight.updates if u.planned_peak is not None]
        planned.append(max(peaks) if peaks else np.nan)
        refused.append(sum(not u.ok for u in flight.updates))
        fallbacks.append(sum(u.fallback for u in flight.updates))
    return BatchResult(
        h_sat=ctx.h_sat,
        peak_momentum=np.array([r.peak_momentum for r in rows]),
        saturated=np.array([r.saturated for r in rows]),
        saturation_time_s=np.array(
            [r.saturation_time_s if r.saturation_time_s is not None else np.nan for r in rows]
        ),
        final_states=np.array([r.final_state for r in rows]),
        attitude_error_deg=np.array([r.attitude_error_deg for r in rows]),
        rate_error=np.array([r.rate_error for r in rows]),
        momentum_error=np.array([r.momentum_error for r in rows]),
        step_s=0.0,
        planned_peak=np.array(planned, dtype=float),
        updates_refused=np.array(refused, dtype=float),
        updates_fallback=np.array(fallbacks, dtype=float),
    )


def initial_states(ctx: CampaignContext, p: Perturbations) -> FloatArray:
    """The perturbed initial states ``[ω, h, q]`` (n, 10) of samples ``p``.

    The attitude perturbation adds to the nominal start's (roll, pitch, yaw); rate and
    momentum add to its body rate and CMG momentum (docs/method.md §8).  Every flight
    of a campaign, and the oracle's question about it, starts here.
    """
    x0 = np.tile(ctx.x0, (len(p), 1))
    if p.attitude_rad.any():
        euler = attitude.to_euler(ctx.x0[QUATERNION])[None, :] + p.attitude_rad
        x0[:, QUATERNION] = attitude.from_euler(euler[:, 0], euler[:, 1], euler[:, 2])
    x0[:, OMEGA] += p.rate
    x0[:, MOMENTUM] += p.momentum
    return x0


def evaluate(ctx: CampaignContext, indices: NDArray[np.int64] | range) -> dict[str, FloatArray]:
    """Per-sample rows (columns :data:`COLUMNS`) for samples ``indices``."""
    p = sample(ctx.scenario_name, ctx.factor, ctx.seed, indices, ctx.ranges, ctx.inertia)
    n = len(p)
    x0 = initial_states(ctx, p)
    j_plant = ctx.inertia[None, :, :] + p.inertia_error  # realisable: sample() checks each
    if ctx.reopt_problem is not None:  # a mode flown sample by sample (zpm.modes)
        res = _fly_per_sample(ctx, x0, j_plant, p.bias_torque, p.index)
    else:
        res = simulate_batch(
            ctx.commands, x0, ctx.t0, ctx.tf, j_plant, p.bias_torque, ctx.orbit_rate,
            ctx.h_sat, ctx.inertia, ctx.kp, ctx.kd, ctx.target, max_step=ctx.step_s,
            updates=ctx.updates, torque_max=ctx.torque_max, sensing=_sensing(ctx, p.index),
        )  # fmt: skip
    att_mag = np.degrees(attitude.error_angle(ctx.x0[None, QUATERNION], x0[:, QUATERNION]))
    rel = np.abs(p.inertia_error) / np.where(ctx.inertia != 0.0, np.abs(ctx.inertia), 1.0)
    dj = p.inertia_error
    cols: dict[str, FloatArray] = {
        "index": p.index.astype(float),
        "d_roll_deg": np.degrees(p.attitude_rad[:, 0]),
        "d_pitch_deg": np.degrees(p.attitude_rad[:, 1]),
        "d_yaw_deg": np.degrees(p.attitude_rad[:, 2]),
        "d_rate_x_mdeg_s": np.degrees(p.rate[:, 0]) * 1e3,
        "d_rate_y_mdeg_s": np.degrees(p.rate[:, 1]) * 1e3,
        "d_rate_z_mdeg_s": np.degrees(p.rate[:, 2]) * 1e3,
        "d_momentum_x": p.momentum[:, 0],
        "d_momentum_y": p.momentum[:, 1],
        "d_momentum_z": p.momentum[:, 2],
        "d_inertia_xx": dj[:, 0, 0],
        "d_inertia_yy": dj[:, 1, 1],
        "d_inertia_zz": dj[:, 2, 2],
        "d_inertia_xy": dj[:, 0, 1],
        "d_inertia_xz": dj[:, 0, 2],
        "d_inertia_yz": dj[:, 1, 2],
        "bias_x": p.bias_torque[:, 0],
        "bias_y": p.bias_torque[:, 1],
        "bias_z": p.bias_torque[:, 2],
        "attitude_deg": att_mag,
        "rate_mdeg_s": np.degrees(np.linalg.norm(p.rate, axis=1)) * 1e3,
        "momentum_norm": np.linalg.norm(p.momentum, axis=1),
        "inertia_frac": rel.reshape(n, 9).max(axis=1),
        "bias_norm": np.linalg.norm(p.bias_torque, axis=1),
        "peak_momentum": res.peak_momentum,
        "peak_momentum_pct": res.peak_momentum_pct,
        "saturated": res.saturated.astype(float),
        "saturation_time_s": res.saturation_time_s,
        "attitude_error_deg": res.attitude_error_deg,
        "rate_error_mdeg_s": res.rate_error_mdeg_s,
        "momentum_error": res.momentum_error,
        **_guidance_columns(res, dj, p.bias_torque, ctx.inertia),
    }
    assert tuple(cols) == COLUMNS
    return cols


def _guidance_columns(
    res: BatchResult, dj: FloatArray, bias: FloatArray, inertia: FloatArray
) -> dict[str, FloatArray]:
    """Per-sample guidance diagnostics (NaN where the mode does not produce them).

    ``planned_peak_momentum``: the largest peak |h| any update planned;
    ``updates_refused``: plans refused or failed (previous commands kept);
    ``updates_fallback``: re-optimisations not converged within their cap, the
    bound-aware correction flown instead (``reopt`` only);
    ``estimate_inertia_error``: largest element of the last estimated minus the true
    inertia error, relative to the mean principal moment; ``estimate_bias_error``:
    norm of the last estimated minus the true bias torque (torque unit).
    """
    n = res.peak_momentum.size
    nan = np.full(n, np.nan)
    out = {
        "planned_peak_momentum": nan if res.planned_peak is None else res.planned_peak,
        "updates_refused": nan if res.updates_refused is None else res.updates_refused,
        "updates_fallback": nan if res.updates_fallback is None else res.updates_fallback,
        "estimate_inertia_error": nan,
        "estimate_bias_error": nan,
    }
    if res.estimate_delta_inertia is not None and res.estimate_bias_torque is not None:
        j_ref = float(np.trace(inertia)) / 3.0
        diff = np.abs(res.estimate_delta_inertia - dj).reshape(n, 9).max(axis=1)
        out["estimate_inertia_error"] = diff / j_ref
        out["estimate_bias_error"] = np.linalg.norm(res.estimate_bias_torque - bias, axis=1)
    out.update(posterior_columns(res.estimate_posterior, res.estimate_std, dj, bias, inertia))
    return out
