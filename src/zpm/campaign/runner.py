"""Run a Monte Carlo campaign in chunks, locally or on a Dask cluster (docs/method.md §8).

The sample indices ``0 .. samples-1`` are cut into chunks; each chunk is one
:func:`zpm.campaign.evaluate.evaluate` call.  A sample's perturbation comes
from its own seeded generator and its flight uses only elementwise
arithmetic, so its row is bit-identical whatever chunk, process, worker or
executor computes it — the chunking is a matter of speed, never of results.

Executors:

* ``"local"`` — a :class:`concurrent.futures.ProcessPoolExecutor` with
  ``workers`` processes (default ``os.cpu_count()``; fork start method on
  Linux).  With one worker or one chunk the chunks run in this process.
* ``"dask"`` — a ``distributed.Client`` on ``scheduler`` (e.g.
  ``tcp://host:8786``, started with ``dask scheduler`` / ``dask worker``), or
  without one a ``LocalCluster`` of ``workers`` (default 2) single-threaded
  worker processes started and shut down here.  The context is scattered to
  every worker once; one task per chunk.

The executors themselves are in :mod:`zpm.campaign.executors`.

Finished chunks stream to an append-only store (:mod:`zpm.campaign.store`)
as they complete, so a killed campaign resumes with ``resume=True``,
computing only the missing samples.  At the end the columns are assembled
from the chunk files in index order and ``campaign.json`` (summary) and
``samples.csv`` (one row per sample) are written next to ``store/``.

Memory: a campaign holds its final columns, ``samples × len(COLUMNS)``
float64 (36 columns: 100,000 samples ≈ 29 MB), plus one in-flight chunk per
worker (≤ 1000 samples each); no histories are kept anywhere.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import os
import sys
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

import numpy as np

from zpm import control, errors, modes, validation
from zpm.campaign import analysis
from zpm.campaign.evaluate import COLUMNS, MAGNITUDE, CampaignContext, evaluate
from zpm.campaign.executors import (
    DEFAULT_DASK_WORKERS,
    Chunk,
    ExecutorError,
    dask_client,
    quiet_dask_logs,
    run_dask,
    run_in_process,
    run_pool,
)
from zpm.campaign.perturbations import FACTORS, RANGE_UNITS, CampaignError, validate_ranges
from zpm.campaign.setup import guidance_setup
from zpm.campaign.store import ChunkStore, missing_ranges
from zpm.files import atomic_write
from zpm.locking import OutputLockedError
from zpm.modes import OPEN
from zpm.options import (
    ExecutorOptions,
    GuidanceOptions,
    check_connect_timeout,
    check_executor,
    check_sample_count,
)
from zpm.outputs import OutputError, output_dir
from zpm.plant.batch import DEFAULT_BATCH_STEP_S
from zpm.plant.loop import Target
from zpm.types import FloatArray

if TYPE_CHECKING:
    from zpm.nominal import Solution
    from zpm.scenario import Scenario


#: Chunks per worker by default: a chunk's fixed cost dominates, so few large chunks win.
#: Measured: docs/experiments/2026-12-22-tuned-constants.md#chunks_per_worker.
CHUNKS_PER_WORKER = 2
REOPT_CHUNKS_PER_WORKER = 10
MIN_CHUNK = 250
MAX_CHUNK = 5000
#: Rows formatted at a time when samples.csv is written (bounds the text buffers).
CSV_BLOCK = 1000

STORE_DIR = "store"
SUMMARY_NAME = "campaign.json"
CSV_NAME = "samples.csv"


@dataclass(frozen=True)
class CampaignResult:
    """A finished campaign.

    summary : :func:`zpm.campaign.analysis.summarize` plus the campaign's
        settings (as written to ``campaign.json``)
    columns : column name → ``(samples,)`` float64 array in index order
        (:data:`~zpm.campaign.evaluate.COLUMNS`)
    out_dir : where ``campaign.json``, ``samples.csv`` and ``store/`` are
    wall_time_s : wall time of this call (a resumed run counts only itself)
    chunks_computed : chunks evaluated by this call
    chunks_reused : finished chunks found in the store (resume)
    chunks_discarded : unreadable chunk files found in the store, recomputed
    """

    summary: dict[str, Any]
    columns: dict[str, FloatArray]
    out_dir: Path
    wall_time_s: float
    chunks_computed: int = 0
    chunks_reused: int = 0
    chunks_discarded: int = 0


# ---------------------------------------------------------------------------
# context


@contextlib.contextmanager
def campaign_errors() -> Iterator[None]:
    """A :class:`~zpm.validation.ValidationError` raised inside as a :class:`CampaignError`
    (same message): the campaign calls raise campaign errors, whichever check refused.
    """
    try:
        yield
    except validation.ValidationError as err:
        raise CampaignError(str(err), reason=err.reason) from None


# 10 parameters: the documented call (README, docs/campaigns.md); the guidance travels as
# one GuidanceOptions (a mode name stands for its defaults), prepared is the study's memo.
def build_context(
    scenario: Scenario,
    nominal: Solution,
    factor: str,
    seed: int,
    ranges: dict[str, float] | None = None,
    command_interval: float | None = None,
    step_s: float = DEFAULT_BATCH_STEP_S,
    guidance: GuidanceOptions | str = OPEN,
    *,
    prepared: dict[tuple[Any, ...], Any] | None = None,
    sensors: Any = None,
) -> CampaignContext:
    """The :class:`CampaignContext` of a campaign on ``scenario`` flown with ``nominal``.

    ``scenario`` is a :class:`zpm.scenario.Scenario`, ``nominal`` its
    :class:`zpm.nominal.Solution`.  The commands are the nominal's
    feed-forward commands (docs/method.md §3) every ``command_interval`` s (default the
    scenario's), the controller gain ``K_d`` the scenario's; the target is
    the scenario's final state.  ``ranges`` overrides the factor's default
    half-widths, the scenario's ``[campaign]`` ranges (:class:`zpm.scenario.CampaignRanges`).
    ``step_s`` is the longest RK4 step of the batched plant simulation (s).
    ``guidance`` is a :class:`~zpm.options.GuidanceOptions` (checked when built: its mode
    and update interval), or a mode name for that mode with the default options: ``open``,
    ``noc``, ``mpc`` (corrections every ``update_interval`` s from t0, or at t0 only with
    ``None``, applied to every sample at once through gains precomputed here), ``reopt``
    (warm-started re-optimisation, sample by sample), ... (:mod:`zpm.modes`); the
    corrected modes need a formulation-S ``nominal``.

    ``prepared`` optionally memoises the guidance's set-up (gains, the bound-aware
    grids, the expected flight), which does not depend on the factor: a dict kept
    by the caller for one scenario and nominal, as :func:`zpm.study.run_study`
    does for its campaigns.
    """
    with campaign_errors():
        validation.check_scenario(scenario)
        validation.check_nominal(nominal)
        validation.check_seed(seed)
        options = guidance if isinstance(guidance, GuidanceOptions) else GuidanceOptions(guidance)
        if ranges is not None and not isinstance(ranges, dict):
            raise CampaignError(f"ranges: expected a dict of half-widths, got {ranges!r}")
    defaults = scenario.campaign.for_factor(factor) if factor in FACTORS else {}
    checked = validate_ranges(factor, {**defaults, **(ranges or {})})
    with campaign_errors():
        validation.check_ranges_for(checked, scenario)
    from zpm.nominal.check import NominalError, check_nominal_for

    try:  # the one scenario/nominal check (zpm.nominal.check), as a campaign argument error
        check_nominal_for(scenario, nominal)
    except NominalError as err:
        raise CampaignError(str(err), reason=err.reason) from err
    interval = scenario.command_interval if command_interval is None else command_interval
    with campaign_errors():
        interval = validation.check_command_interval(interval, scenario.duration)
        step_s = validation.check_step(step_s, scenario.duration)
    commands = control.nominal_commands(nominal, scenario.inertia, scenario.kd, float(interval))
    mode, update_interval = options.mode, options.update_interval
    key = (mode, update_interval, float(interval), float(step_s))
    if prepared is not None and key in prepared:
        updates, reopt = prepared[key]
    else:
        updates, reopt = guidance_setup(
            scenario, nominal, mode, update_interval, float(interval), float(step_s)
        )
        if prepared is not None:
            prepared[key] = (updates, reopt)
    final = scenario.final
    return CampaignContext(
        scenario_name=scenario.name,
        factor=factor,
        seed=int(seed),
        ranges=checked,
        x0=scenario.initial.vector(),
        t0=float(scenario.t0),
        tf=float(scenario.tf),
        inertia=np.array(scenario.inertia, dtype=float),
        orbit_rate=float(scenario.orbit_rate),
        h_sat=float(scenario.h_sat),
        kp=float(scenario.kp),
        kd=float(scenario.kd),
        commands=commands,
        target=Target(
            omega=np.array(final.omega, dtype=float),
            momentum=np.array(final.momentum, dtype=float),
            quaternion=np.array(final.quaternion, dtype=float),
        ),
        step_s=float(step_s),
        guidance=mode,
        update_interval_s=update_interval if modes.get(mode).corrects else None,
        updates=updates,
        torque_max=scenario.torque_max,
        reopt_problem=reopt,
        command_interval=float(interval),
        sensors=_sensors_of(options.sensors if sensors is None else sensors, mode),
    )


def _sensors_of(sensors: Any, guidance: str) -> Any:
    """``build_context``'s ``sensors``: a noisy :class:`~zpm.sensors.SensorModel` or ``None``."""
    from zpm.sensors import SensorModel

    if sensors is None:
        return None
    if not isinstance(sensors, SensorModel):
        raise CampaignError(
            f"sensors: must be a zpm.sensors.SensorModel or None, got {type(sensors).__name__}"
        )
    if sensors.is_zero:
        return None
    if not modes.get(guidance).corrects:
        raise CampaignError(
            f"sensors: guidance {guidance!r} measures nothing (open loop flies the nominal "
            "commands); give sensors to a guided campaign"
        )
    return sensors


# ---------------------------------------------------------------------------
# argument checks and chunking


def _executor_options(
    ctx: object, samples: object, options: object, fields: dict[str, Any]
) -> ExecutorOptions:
    """:func:`run_campaign`'s context and sample count checked, and how it runs as one
    :class:`~zpm.options.ExecutorOptions` (given, or built from its ``fields``).
    """
    if not isinstance(ctx, CampaignContext):
        raise CampaignError(
            f"context: expected a CampaignContext (from build_context), got {type(ctx).__name__}"
        )
    check_sample_count(samples)
    if options is None:
        known = {f.name for f in dataclasses.fields(ExecutorOptions)}
        unknown = [k for k in fields if k not in known]
        if unknown:
            raise CampaignError(
                f"{unknown[0]}: not an argument of run_campaign; its options are "
                + ", ".join(sorted(known))
            )
        with campaign_errors():
            return ExecutorOptions(**fields)
    if not isinstance(options, ExecutorOptions):
        raise CampaignError(f"options: expected a zpm.options.ExecutorOptions, got {options!r}")
    if fields:
        raise CampaignError(
            f"{', '.join(fields)}: give them in the ExecutorOptions, or the fields without one"
        )
    return options


def check_executor_options(
    samples: object,
    executor: object = "local",
    workers: object = None,
    scheduler: object = None,
    chunk_size: object = None,
) -> None:
    """The arguments of :func:`run_campaign` that need no context: the sample count and
    how the campaign is run (executor, workers, scheduler, chunk size); CampaignError.
    """
    check_sample_count(samples)
    check_executor(executor, workers, scheduler, chunk_size)


def default_chunk_size(samples: int, workers: int, guidance: str = OPEN) -> int:
    """About :data:`CHUNKS_PER_WORKER` chunks per worker, clipped to [MIN_CHUNK, MAX_CHUNK].

    Re-optimisation flies sample by sample (seconds each, no batching to
    gain): about :data:`REOPT_CHUNKS_PER_WORKER` chunks per worker, so every
    worker has work and a resume loses little.
    """
    if modes.get(guidance).per_sample:
        size = math.ceil(samples / (REOPT_CHUNKS_PER_WORKER * max(workers, 1)))
        return int(min(max(size, 1), MIN_CHUNK))
    size = math.ceil(samples / (CHUNKS_PER_WORKER * max(workers, 1)))
    return int(min(max(size, MIN_CHUNK), MAX_CHUNK, max(samples, 1)))


def split(ranges: Sequence[Chunk], chunk_size: int) -> list[Chunk]:
    """Cut each ``[start, stop)`` into consecutive chunks of at most ``chunk_size``."""
    out: list[Chunk] = []
    for start, stop in ranges:
        out.extend((a, min(a + chunk_size, stop)) for a in range(start, stop, chunk_size))
    return out


def _evaluate_chunk(ctx: CampaignContext, start: int, stop: int) -> dict[str, FloatArray]:
    """One chunk, for the executors of :mod:`zpm.campaign.executors`."""
    return evaluate(ctx, range(start, stop))


# ---------------------------------------------------------------------------
# outputs


def _jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, Path):
        return str(value)
    return value


def write_csv(path: Path, columns: dict[str, FloatArray], chunks: Sequence[Chunk]) -> None:
    """``samples.csv``: header :data:`COLUMNS`, one row per sample in index order.

    ``index`` is an integer, ``saturated`` 0/1, every other value the
    shortest decimal that round-trips to the stored float64 (``repr``); NaN
    (``saturation_time_s`` of a sample that never saturated) is written
    ``nan``.  Rows are formatted chunk by chunk, so no full-table string is
    ever built.
    """
    ints = {"index", "saturated"}

    def write(f: IO[str]) -> None:
        f.write(",".join(COLUMNS) + "\n")
        for start, stop in chunks:
            fields = [
                (
                    [str(int(v)) for v in columns[name][start:stop].tolist()]
                    if name in ints
                    else [repr(v) for v in columns[name][start:stop].tolist()]
                )
                for name in COLUMNS
            ]
            f.writelines(",".join(row) + "\n" for row in zip(*fields, strict=True))

    atomic_write(path, write, text=True)


# ---------------------------------------------------------------------------
# the campaign


def run_campaign(
    ctx: CampaignContext,
    samples: int,
    out_dir: str | os.PathLike[str],
    options: ExecutorOptions | None = None,
    *,
    resume: bool = False,
    **executor: Any,
) -> CampaignResult:
    """Fly ``samples`` perturbed maneuvers of ``ctx`` and write the results under ``out_dir``.

    Parameters
    ----------
    ctx : from :func:`build_context`
    samples : number of samples, indices ``0 .. samples-1``
    out_dir : output directory (``campaign.json``, ``samples.csv``, ``store/``)
    options : how the campaign runs, a :class:`~zpm.options.ExecutorOptions`; or, instead,
        its fields as keywords (``executor``, ``workers``, ``scheduler``, ``chunk_size``,
        ``connect_timeout_s``, ``progress``), declared and checked there:
    executor : ``"local"`` (process pool) or ``"dask"``
    workers : local processes (default ``os.cpu_count()``) or LocalCluster
        workers (default 2); not allowed with ``scheduler``
    scheduler : Dask scheduler address (``tcp://HOST:8786``); only with ``"dask"``
    chunk_size : samples per chunk (default :func:`default_chunk_size`)
    connect_timeout_s : how long to wait for the scheduler and its first worker
    progress : progress bar on stderr; ``None`` = only when stderr is a terminal
    resume : continue the campaign already stored in ``out_dir/store``

    Raises :class:`CampaignError` (one line, naming the field) on bad
    arguments, an existing store without ``resume``, a store of another
    campaign, or an unreachable scheduler.  Results do not depend on
    ``executor``, ``workers`` or ``chunk_size``.
    """
    t_start = time.perf_counter()
    run = _executor_options(ctx, samples, options, executor)
    n = int(samples)
    try:
        # Created and locked: one writer per directory, from the store check to the last
        # write (zpm.locking); removed again if this run created it and leaves it empty.
        with output_dir(out_dir, (), replace=True) as out:
            return _run_locked(ctx, n, out, run, bool(resume), t_start)
    except OutputLockedError as err:
        raise CampaignError(str(err)) from None
    except OutputError as err:
        raise CampaignError(f"out: {err}", reason=err.reason or errors.ANOTHER_OUT) from None


def _run_locked(
    ctx: CampaignContext,
    n: int,
    out: Path,
    options: ExecutorOptions,
    resume: bool,
    t_start: float,
) -> CampaignResult:
    executor, workers, scheduler = options.executor, options.workers, options.scheduler
    chunk_size, progress = options.chunk_size, options.progress
    store = ChunkStore.open(out / STORE_DIR, ctx, n, bool(resume))
    ctx = store.context(ctx)  # resuming: fly exactly the numbers the first run flew
    finished, discarded = store.finished()
    gaps = missing_ranges(finished, n)
    remaining = sum(stop - start for start, stop in gaps)

    with contextlib.ExitStack() as stack:
        client = None
        if executor == "local":
            n_workers = int(workers) if workers is not None else (os.cpu_count() or 1)
        elif remaining == 0:
            n_workers = int(workers) if workers is not None else DEFAULT_DASK_WORKERS
        else:
            stack.enter_context(quiet_dask_logs())
            client, n_workers = stack.enter_context(
                dask_client(scheduler, workers, options.connect_timeout_s)
            )
        size = (
            int(chunk_size)
            if chunk_size is not None
            else default_chunk_size(max(remaining, 1), n_workers, ctx.guidance)
        )
        chunks = split(gaps, size)
        in_process = executor == "local" and (n_workers == 1 or len(chunks) <= 1)
        store.create()
        if not chunks:
            stream: Iterator[tuple[int, int, Any]] = iter(())
        elif in_process:
            stream = run_in_process(_evaluate_chunk, ctx, chunks)
        elif executor == "local":
            stream = run_pool(_evaluate_chunk, ctx, chunks, min(n_workers, len(chunks)))
        else:
            stream = run_dask(_evaluate_chunk, client, ctx, chunks)
        stack.callback(getattr(stream, "close", lambda: None))
        bar = stack.enter_context(_progress(n, n - remaining, progress))
        computed = 0
        for start, stop, cols in stream:
            store.write_chunk(start, stop, cols)
            computed += 1
            bar.update(stop - start)
            del cols

    columns = store.assemble()
    write_csv(out / CSV_NAME, columns, split([(0, n)], CSV_BLOCK))
    wall = time.perf_counter() - t_start
    summary = analysis.summarize(ctx.factor, columns, MAGNITUDE[ctx.factor])
    summary.update(
        {
            "scenario": ctx.scenario_name,
            "factor": ctx.factor,
            "samples": n,
            "seed": int(ctx.seed),
            "ranges": dict(ctx.ranges),
            "range_units": {k: RANGE_UNITS[k] for k in ctx.ranges},
            "step_s": float(ctx.step_s),
            "command_interval_s": store.manifest["command_interval_s"],
            "sensors": store.manifest["sensors"],
            "executor": executor,
            "scheduler": scheduler,
            "workers": 1 if in_process else min(n_workers, max(len(chunks), 1)),
            "in_process": in_process,
            "chunk_size": size,
            "chunks_computed": computed,
            "chunks_reused": len(finished),
            "chunks_discarded": discarded,
            "resumed": bool(resume) and bool(finished),
            "wall_time_s": wall,
            "columns": list(COLUMNS),
            "files": {"summary": SUMMARY_NAME, "samples": CSV_NAME, "store": STORE_DIR},
        }
    )
    summary = _jsonable(summary)
    text = json.dumps(summary, indent=2, allow_nan=False) + "\n"
    atomic_write(out / SUMMARY_NAME, lambda f: f.write(text), text=True)
    return CampaignResult(
        summary=summary,
        columns=columns,
        out_dir=out,
        wall_time_s=wall,
        chunks_computed=computed,
        chunks_reused=len(finished),
        chunks_discarded=discarded,
    )


@contextlib.contextmanager
def _progress(total: int, initial: int, progress: bool | None) -> Iterator[Any]:
    from tqdm import tqdm

    class Bar(tqdm):
        # No monitor thread: the local executor forks its workers after the
        # bar exists, and a fork should not copy a running thread.
        monitor_interval = 0

    disable = None if progress is None else not progress
    with Bar(
        total=total,
        initial=initial,
        unit="sample",
        desc="campaign",
        file=sys.stderr,
        disable=disable,
        dynamic_ncols=True,
    ) as bar:
        yield bar


__all__ = [
    "DEFAULT_DASK_WORKERS",
    "CampaignResult",
    "ExecutorError",
    "build_context",
    "campaign_errors",
    "check_connect_timeout",
    "check_executor_options",
    "default_chunk_size",
    "run_campaign",
    "split",
    "write_csv",
]
