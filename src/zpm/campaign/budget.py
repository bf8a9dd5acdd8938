"""Refuse a campaign whose size or run time is absurd before anything runs.

A campaign of 999,999,999 samples is a valid request for the store, but it
would assemble about 850 GB of columns and CSV, and a re-optimised campaign
of a million samples would run for years.  :func:`check_budget` estimates
both from the sample count, the guidance and the workers, and refuses beyond
:data:`MAX_RESULT_BYTES` or :data:`MAX_RUN_TIME_S` unless ``force``.

The run-time model is deliberately coarse (an order of magnitude on this
kind of machine, docs/campaigns.md "Chunks"): batched flights (open loop,
NOC, MPC and their thesis variants) cost a fixed ~0.45 s per chunk plus ~1 ms
per sample; the bound-aware correction ~0.05 s per update per sample (one convex
solve); re-optimisation, and any mode not listed, ~1 s per update per sample.
"""

from __future__ import annotations

import math
import os
from typing import TYPE_CHECKING

from zpm import errors
from zpm.campaign.evaluate import COLUMNS
from zpm.campaign.perturbations import CampaignError
from zpm.modes import GUIDANCE

if TYPE_CHECKING:
    from zpm.scenario import Scenario

__all__ = [
    "MAX_RESULT_BYTES",
    "MAX_RUN_TIME_S",
    "check_budget",
    "check_campaign_budget",
    "check_study_budget",
    "estimate",
    "guidance_updates",
]

#: Largest assembled result accepted without ``force``: columns plus samples.csv (bytes).
MAX_RESULT_BYTES = 4 * 10**9
#: Longest estimated run time accepted without ``force`` (s): a week.
MAX_RUN_TIME_S = 7 * 86_400.0
#: Bytes per sample: one float64 per column, and about 20 characters per CSV field.
BYTES_PER_SAMPLE = 8 * len(COLUMNS) + 20 * len(COLUMNS)
#: Batched flights: fixed cost per chunk and cost per sample, s.
CHUNK_COST_S = 0.45
BATCHED_SAMPLE_COST_S = 1e-3
BATCHED_MODES = ("open", "noc", "mpc", "noc-thesis", "mpc-thesis")
#: Per-sample solves: cost per update per sample, s (by mode; others SOLVE_COST_S).
SOLVE_COSTS_S = {"bounded": 0.05}
SOLVE_COST_S = 1.0


def estimate(
    samples: int, guidance: str, updates: int, workers: int, chunk_size: int
) -> tuple[float, float]:
    """``(result bytes, run time s)`` of a campaign (see the module docstring)."""
    size = float(samples) * BYTES_PER_SAMPLE
    if guidance in BATCHED_MODES:
        work = math.ceil(samples / max(chunk_size, 1)) * CHUNK_COST_S
        work += samples * BATCHED_SAMPLE_COST_S
    else:
        work = float(samples) * max(updates, 1) * SOLVE_COSTS_S.get(guidance, SOLVE_COST_S)
    return size, work / max(workers, 1)


def check_budget(
    samples: int,
    guidance: str,
    updates: int,
    workers: int | None,
    chunk_size: int,
    force: bool,
    what: str | None = None,
) -> None:
    """Refuse (:class:`CampaignError`) an absurd campaign unless ``force``.

    ``workers`` ``None`` (a cluster of unknown size) skips the run-time estimate.
    ``what`` describes the samples in the message (default ``"N samples"``).
    """
    if force:
        return
    size, seconds = estimate(samples, guidance, updates, workers or 1, chunk_size)
    what = what or f"{samples:,} samples"
    if size > MAX_RESULT_BYTES:
        raise CampaignError(
            f"samples: {what} would assemble about {size / 1e9:.3g} GB of results "
            f"(more than {MAX_RESULT_BYTES / 1e9:g} GB); use fewer samples",
            reason=errors.FORCE,
        )
    if workers is not None and seconds > MAX_RUN_TIME_S:
        raise CampaignError(
            f"samples: {what} with {guidance} guidance would take about "
            f"{seconds / 86_400:.3g} days on {workers} worker(s) (estimate; more than "
            f"{MAX_RUN_TIME_S / 86_400:g}); use fewer samples or more workers",
            reason=errors.FORCE,
        )


def guidance_updates(duration: float, guidance: str, update_interval: float | None) -> int:
    """How many guidance updates a flight of ``duration`` has (0 open loop, 1 at t0 only)."""
    if guidance == "open":
        return 0
    if update_interval is None:
        return 1
    return math.ceil(duration / update_interval - 1e-9)


def check_campaign_budget(
    s: Scenario,
    samples: int,
    guidance: str,
    update_interval: float | None,
    executor: str,
    scheduler: str | None,
    workers: int | None,
    chunk_size: int | None,
    force: bool,
) -> None:
    """:func:`check_budget` of one campaign as :func:`zpm.campaign.runner.run_campaign` would
    run it (its default workers and chunk size); a scheduler's cluster has unknown size."""
    from zpm.campaign.runner import DEFAULT_DASK_WORKERS, default_chunk_size

    if scheduler is not None:
        n_workers = None
    elif executor == "dask":
        n_workers = workers or DEFAULT_DASK_WORKERS
    else:
        n_workers = workers or os.cpu_count() or 1
    size = chunk_size or default_chunk_size(samples, n_workers or 1, guidance)
    updates = guidance_updates(s.duration, guidance, update_interval)
    check_budget(samples, guidance, updates, n_workers, size, force)


def check_study_budget(
    s: Scenario,
    samples: int,
    window_samples: int | None,
    update_interval: float | None,
    executor: str,
    workers: int | None,
    force: bool,
    modes: tuple[str, ...] = GUIDANCE,
) -> None:
    """:func:`check_budget` of a whole study (:func:`zpm.study.run_study` holds all its
    campaigns' results at once), priced as guided campaigns of ``samples`` each."""
    from zpm.campaign.runner import DEFAULT_DASK_WORKERS, default_chunk_size
    from zpm.study import study_plan

    plan = study_plan(s, modes)
    total = sum((window_samples or samples) if c.factor == "window" else samples for c in plan)
    updates = guidance_updates(s.duration, "noc", update_interval)
    n_workers = workers or (DEFAULT_DASK_WORKERS if executor == "dask" else os.cpu_count() or 1)
    check_budget(
        total,
        "noc",
        updates,
        n_workers,
        default_chunk_size(samples, n_workers),
        force,
        what=f"the study's {len(plan)} campaigns ({total:,} samples in all)",
    )
