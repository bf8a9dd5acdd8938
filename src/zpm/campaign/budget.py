"""What a campaign or a study will cost before anything runs: its size and run time.

One cost model serves two purposes: :func:`check_budget` refuses a campaign
whose size or run time is absurd (a campaign of 999,999,999 samples is a valid
request for the store, but it would assemble about 1 TB of results; a
re-optimised campaign of a million samples would run for weeks) beyond
:data:`MAX_RESULT_BYTES` or :data:`MAX_RUN_TIME_S` unless ``force``; and
:func:`estimate_study` tells a study's user what it will run and about how long
it takes (``zpm study`` prints it before it starts).

The model prices one sample of each mode from the scenario's size (:class:`Workload`):

* batched flights (open loop, NOC, MPC and their thesis variants): a fixed
  cost per chunk per RK4 step (the steps are the same whatever the batch size)
  and a cost per sample per step; NOC and MPC add, per update, the prediction of
  keeping the commands for the samples whose plan is refused;
* the bound-aware correction: the batched flight plus one convex solve (and a
  model-error estimate) per sample and update;
* re-optimisation: an adaptive single-run flight per sample (a cost per held
  command) plus one capped update per sample and update (the correction, at
  most 12 IPOPT iterations, the plan's commands); the IPOPT instance is built
  once per worker process;
* per mode, once per study (:func:`zpm.study.run_study` shares it between its
  campaigns): the gains or grids of the update times; and the nominal solve.

Chunks are spread over the workers in rounds (:func:`zpm.campaign.runner.default_chunk_size`
decides the chunks); a 250-sample batched campaign is one chunk, flown by one
process.  The coefficients are seconds on a quiet 2-core machine: measured as
CPU time per piece on the loaded development machine (12A.1 and 13A.1, every
mode, 3–250 samples), then scaled by one factor (0.47) so that the model
reproduces the two studies measured on a quiet machine, ``zpm study
--samples 250 --reopt-samples 25`` in 263 s (12A.1) and 607 s (13A.1); it
gives 289 s and 605 s.  Treat an estimate as good to a factor of about 1.5: the
cost of NOC's, MPC's and re-optimisation's samples depends on the factor
(measured up to 5× between attitude and window samples for MPC on 13A.1), and
a loaded machine takes longer.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

from zpm import errors
from zpm.campaign.evaluate import COLUMNS
from zpm.campaign.perturbations import CampaignError
from zpm.modes import OPEN, REGISTRY, Mode

if TYPE_CHECKING:
    from zpm.options import ExecutorOptions, GuidanceOptions, StudySettings
    from zpm.scenario import Scenario

__all__ = [
    "MAX_RESULT_BYTES",
    "MAX_RUN_TIME_S",
    "CampaignEstimate",
    "StudyEstimate",
    "Workload",
    "check_budget",
    "check_campaign_budget",
    "check_study_budget",
    "estimate",
    "estimate_study",
    "guidance_updates",
    "workload",
]

#: Largest assembled result accepted without ``force``: columns plus samples.csv (bytes).
MAX_RESULT_BYTES = 4 * 10**9
#: Longest estimated run time accepted without ``force`` (s): a week.
MAX_RUN_TIME_S = 7 * 86_400.0
#: Bytes per sample: one float64 per column, and about 20 characters per CSV field.
BYTES_PER_SAMPLE = 8 * len(COLUMNS) + 20 * len(COLUMNS)

# -- the cost model's coefficients, quiet-machine seconds (see the module docstring) -------
#: Batched flight: fixed cost of a chunk per RK4 step, and cost per sample per step.
CHUNK_STEP_S = 1.0e-3
SAMPLE_STEP_S = 0.7e-6
#: Linear laws: the prediction of keeping the commands, per sample, update and RK4 step
#: (a study's average over its factors; the thesis laws fly every plan and predict nothing).
PREDICTION_STEP_S = {"noc": 2.1e-6, "mpc": 0.35e-6}
#: Bound-aware correction: one convex solve and model-error estimate per sample and update.
BOUNDED_UPDATE_S = 0.010
#: Sequential convex re-planning: per sample and update, its convex subproblems (each
#: about 1.4 bound-aware solves: one at most updates, up to 8 on large errors).
SCP_UPDATE_S = 0.015
#: A solved mode's (:attr:`zpm.modes.Mode.solved`) cost per sample and update; one not
#: listed is priced as the dearer.
SOLVED_UPDATE_S = {"bounded": BOUNDED_UPDATE_S, "scp": SCP_UPDATE_S}
#: CPU per held command of a re-optimisation flight, about equal on both scenarios (s).
#: Measured: docs/experiments/2026-12-22-tuned-constants.md#reopt_command_s.
REOPT_COMMAND_S = 1.25e-3
REOPT_UPDATE_S = 0.10
#: Re-optimisation: building the capped IPOPT instance, once per worker process.
REOPT_SOLVER_BUILD_S = 0.5
#: The command re-plan (mode ``commands``), per held command of the maneuver: CPU per
#: update, and once per worker process the NLP's build and the design's solve.  Measured
#: at 90-s commands: 13A.1 (134 holds) a mean 2.9 s an update, about 16 s set-up;
#: 12A.1 (67 holds) about 0.5 s and 5 s; priced as the dearer
#: (docs/experiments/2026-12-22-replan-commands.md).
REPLAN_HOLD_UPDATE_S = 0.022
REPLAN_HOLD_BUILD_S = 0.12
#: Modes flown sample by sample priced per held command and update, not as re-optimisation.
PER_HOLD_MODES = {"commands": (REPLAN_HOLD_UPDATE_S, REPLAN_HOLD_BUILD_S)}
#: A mode's set-up per update time (gains, grids), once per study.
SETUP_UPDATE_S = 0.03
#: The nominal solve: a fixed part and a part per node of the mesh.
NOMINAL_S = 0.5
NOMINAL_NODE_S = 0.01
#: Starting a process pool for a campaign of more than one chunk; a local Dask cluster.
POOL_START_S = 0.1
DASK_START_S = 2.5


@dataclass(frozen=True)
class Workload:
    """The size of one sample's flight, in the units the cost model prices.

    ``updates`` guidance updates per flight; ``steps`` RK4 steps of a batched
    flight; ``commands`` held commands (re-optimisation's adaptive single run);
    ``nodes`` nodes of the scenario's LGL mesh (the nominal's NLP).
    """

    guidance: str
    updates: int
    steps: int
    commands: int
    nodes: int

    def _mode(self) -> Mode | None:
        return REGISTRY.get(self.guidance)

    def _batched(self) -> bool:
        """Flown batched (open loop, the linear laws, the solved modes); an unknown mode
        is priced as re-optimisation, the dearest.
        """
        mode = self._mode()
        return mode is not None and mode.batched

    def sample_s(self) -> float:
        """Seconds per sample, excluding its chunk's fixed cost (a mode the model does not
        know is priced as re-optimisation, the dearest).
        """
        flight = self.steps * SAMPLE_STEP_S
        mode = self._mode()
        if mode is not None and mode.name in PER_HOLD_MODES:
            per_update = PER_HOLD_MODES[mode.name][0] * self.commands
            return self.commands * REOPT_COMMAND_S + max(self.updates, 1) * per_update
        if mode is None or not mode.batched:
            return self.commands * REOPT_COMMAND_S + max(self.updates, 1) * REOPT_UPDATE_S
        if mode.solved:
            dearest = max(SOLVED_UPDATE_S.values())
            return flight + self.updates * SOLVED_UPDATE_S.get(mode.name, dearest)
        if mode.law is None or mode.thesis:  # open loop; the thesis laws predict nothing
            return flight
        return flight + self.updates * self.steps * PREDICTION_STEP_S.get(mode.law, 0.0)

    def chunk_s(self) -> float:
        """Fixed seconds per chunk (batched flights; reopt flies sample by sample)."""
        return self.steps * CHUNK_STEP_S if self._batched() else 0.0

    def worker_s(self) -> float:
        """Seconds each worker process spends once per campaign before its first sample."""
        mode = self._mode()
        if mode is not None and mode.name in PER_HOLD_MODES:
            return PER_HOLD_MODES[mode.name][1] * self.commands
        return 0.0 if self._batched() else REOPT_SOLVER_BUILD_S

    def setup_s(self) -> float:
        """The mode's set-up (once per study): gains or grids; reopt's expected flight too."""
        mode = self._mode()
        if mode is not None and not mode.corrects:
            return 0.0
        setup = max(self.updates, 1) * SETUP_UPDATE_S
        if not self._batched():
            setup += self.commands * REOPT_COMMAND_S  # the expected flight, an adaptive run
        return setup


def workload(
    s: Scenario, guidance: str, update_interval: float | None, step_s: float | None = None
) -> Workload:
    """The :class:`Workload` of a campaign of scenario ``s`` flown with ``guidance``."""
    from zpm.plant.batch import DEFAULT_BATCH_STEP_S

    duration = float(s.duration)
    interval = float(s.command_interval)
    step = min(float(step_s if step_s is not None else DEFAULT_BATCH_STEP_S), interval)
    order = sum(s.segments) if s.segments else int(s.nodes)
    return Workload(
        guidance=guidance,
        updates=guidance_updates(duration, guidance, update_interval),
        steps=math.ceil(duration / step - 1e-9),
        commands=math.ceil(duration / interval - 1e-9),
        nodes=int(order) + 1,
    )


#: The workload :func:`estimate` assumes when given none: a 12A.1-sized flight.
_DEFAULT_SHAPE = {"steps": 600, "commands": 600, "nodes": 25}


def _rounds(samples: int, workers: int, chunk_size: int) -> tuple[int, int, int]:
    """``(chunks, processes, rounds)``: chunks flown by ``processes`` in ``rounds``."""
    chunks = max(math.ceil(samples / max(chunk_size, 1)), 1)
    processes = max(min(workers, chunks), 1)
    return chunks, processes, math.ceil(chunks / processes)


def campaign_seconds(work: Workload, samples: int, workers: int, chunk_size: int) -> float:
    """Wall seconds of a campaign's chunks (its set-up excluded, see :meth:`Workload.setup_s`).

    Chunks run in rounds of ``min(workers, chunks)``: a round costs one full chunk.
    """
    if samples <= 0:
        return 0.0
    chunks, processes, rounds = _rounds(samples, workers, chunk_size)
    per_chunk = work.chunk_s() + min(chunk_size, samples) * work.sample_s()
    seconds = rounds * per_chunk + work.worker_s()
    return seconds + (POOL_START_S if processes > 1 else 0.0)


def estimate(
    samples: int,
    guidance: str,
    updates: int,
    workers: int,
    chunk_size: int,
    work: Workload | None = None,
) -> tuple[float, float]:
    """``(result bytes, run time s)`` of a campaign, set-up included (module docstring).

    ``work`` describes the scenario's flight; without it, a 12A.1-sized one with
    ``updates`` updates.
    """
    if work is None:
        work = Workload(guidance=guidance, updates=updates, **_DEFAULT_SHAPE)
    size = float(samples) * BYTES_PER_SAMPLE
    seconds = work.setup_s() + campaign_seconds(work, samples, max(workers, 1), chunk_size)
    return size, seconds


def check_budget(
    samples: int,
    guidance: str,
    updates: int,
    workers: int | None,
    chunk_size: int,
    force: bool,
    what: str | None = None,
    work: Workload | None = None,
) -> None:
    """Refuse (:class:`CampaignError`) an absurd campaign unless ``force``.

    ``workers`` ``None`` (a cluster of unknown size) skips the run-time estimate.
    ``what`` describes the samples in the message (default ``"N samples"``);
    ``work`` the flight (:func:`estimate`).
    """
    if force:
        return
    size, seconds = estimate(samples, guidance, updates, workers or 1, chunk_size, work)
    what = what or f"{samples:,} samples"
    how = f" with {guidance} guidance"
    _refuse(size, None if workers is None else seconds, workers, what, how)


def _refuse(
    size: float, seconds: float | None, workers: int | None, what: str, how: str = ""
) -> None:
    """The refusals of :func:`check_budget`: ``what`` names the samples, ``how`` how they
    fly (run time only); ``seconds`` ``None``: no run-time estimate.
    """
    if size > MAX_RESULT_BYTES:
        raise CampaignError(
            f"samples: {what} would assemble about {size / 1e9:.3g} GB of results "
            f"(more than {MAX_RESULT_BYTES / 1e9:g} GB); use fewer samples",
            reason=errors.FORCE,
        )
    if seconds is not None and seconds > MAX_RUN_TIME_S:
        raise CampaignError(
            f"samples: {what}{how} would take about {seconds / 86_400:.3g} days on {workers} "
            f"worker(s) (estimate; more than {MAX_RUN_TIME_S / 86_400:g}); use fewer samples "
            "or more workers",
            reason=errors.FORCE,
        )


def guidance_updates(duration: float, guidance: str, update_interval: float | None) -> int:
    """How many guidance updates a flight of ``duration`` has (0 open loop, 1 at t0 only)."""
    mode = REGISTRY.get(guidance)
    if mode is not None and not mode.corrects:
        return 0
    if update_interval is None:
        return 1
    return math.ceil(duration / update_interval - 1e-9)


def _local_workers(executor: str, workers: int | None) -> int:
    from zpm.campaign.runner import DEFAULT_DASK_WORKERS

    if executor == "dask":
        return int(workers or DEFAULT_DASK_WORKERS)
    return int(workers or os.cpu_count() or 1)


def check_campaign_budget(
    s: Scenario, samples: int, guidance: GuidanceOptions, run: ExecutorOptions, force: bool
) -> None:
    """:func:`check_budget` of one campaign of ``samples`` flown with ``guidance`` as
    :func:`zpm.campaign.runner.run_campaign` would run it with ``run`` (its default workers
    and chunk size); a scheduler's cluster has unknown size.
    """
    from zpm.campaign.runner import default_chunk_size

    mode = guidance.mode
    n_workers = None if run.scheduler is not None else _local_workers(run.executor, run.workers)
    size = run.chunk_size or default_chunk_size(samples, n_workers or 1, mode)
    work = workload(s, mode, guidance.update_interval)
    check_budget(samples, mode, work.updates, n_workers, size, force, work=work)


@dataclass(frozen=True)
class CampaignEstimate:
    """One planned campaign: its key, mode, sample count and estimated wall seconds."""

    key: str
    guidance: str
    samples: int
    seconds: float


@dataclass(frozen=True)
class StudyEstimate:
    """A study's planned campaigns and estimated run time (:func:`estimate_study`).

    ``seconds`` is the whole study's: the nominal solve, each mode's set-up
    (``setup_s``, by mode) and the campaigns, one after another.
    """

    campaigns: tuple[CampaignEstimate, ...]
    nominal_s: float
    setup_s: dict[str, float]
    workers: int
    result_bytes: float

    @property
    def seconds(self) -> float:
        """Estimated run time of the whole study, s (nominal, set-ups and campaigns)."""
        return self.nominal_s + sum(self.setup_s.values()) + sum(c.seconds for c in self.campaigns)

    def by_mode(self) -> dict[str, tuple[tuple[int, ...], float]]:
        """``mode -> (sample count of each campaign, seconds incl. set-up)``, in plan order."""
        out: dict[str, tuple[tuple[int, ...], float]] = {}
        for c in self.campaigns:
            counts, sec = out.get(c.guidance, ((), self.setup_s.get(c.guidance, 0.0)))
            out[c.guidance] = ((*counts, c.samples), sec + c.seconds)
        return out


def estimate_study(
    s: Scenario,
    planned: Sequence[tuple[str, str, int]],
    update_interval: float | None,
    executor: str = "local",
    workers: int | None = None,
) -> StudyEstimate:
    """The run time of a study's ``planned`` campaigns, ``(key, guidance, samples)`` each,
    run one after another as :func:`zpm.study.run_study` runs them (default chunks).
    """
    from zpm.campaign.runner import default_chunk_size

    n_workers = _local_workers(executor, workers)
    works: dict[str, Workload] = {}
    campaigns = []
    for key, guidance, samples in planned:
        work = works.setdefault(guidance, workload(s, guidance, update_interval))
        chunk = default_chunk_size(samples, n_workers, guidance)
        seconds = campaign_seconds(work, samples, n_workers, chunk)
        if executor == "dask" and _rounds(samples, n_workers, chunk)[0] > 1:
            seconds += DASK_START_S
        campaigns.append(CampaignEstimate(key, guidance, int(samples), seconds))
    nodes = next(iter(works.values())).nodes if works else workload(s, OPEN, None).nodes
    return StudyEstimate(
        campaigns=tuple(campaigns),
        nominal_s=NOMINAL_S + NOMINAL_NODE_S * nodes,
        setup_s={g: w.setup_s() for g, w in works.items()},
        workers=n_workers,
        result_bytes=float(sum(c.samples for c in campaigns)) * BYTES_PER_SAMPLE,
    )


def check_study_budget(
    s: Scenario,
    settings: StudySettings,
    guidance: GuidanceOptions,
    run: ExecutorOptions,
    force: bool = False,
) -> StudyEstimate:
    """:func:`check_budget` of a whole study (:func:`zpm.study.run_study` holds all its
    campaigns' results at once); returns its :func:`estimate_study`.

    The campaigns are ``settings``'s (:func:`zpm.campaign.plan.planned_campaigns`: its
    re-optimisation campaigns capped at ``reopt_samples`` as the study caps them), flown
    with ``guidance``'s update interval on ``run``'s executor and workers.
    """
    from zpm.campaign.plan import planned_campaigns

    st = settings
    plan = planned_campaigns(s, st.modes, st.samples, st.window_samples, st.reopt_samples)
    planned = [(spec.key, spec.guidance, n) for spec, n in plan]
    est = estimate_study(s, planned, guidance.update_interval, run.executor, run.workers)
    if not force:
        total = sum(c.samples for c in est.campaigns)
        what = f"the study's {len(plan)} campaigns ({total:,} samples in all)"
        _refuse(est.result_bytes, est.seconds, est.workers, what)
    return est
