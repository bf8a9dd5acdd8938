"""The executors of a campaign: each yields ``(start, stop, columns)`` as chunks finish.

:func:`zpm.campaign.runner.run_campaign` picks one (the module docstring there
describes them): :func:`run_in_process` (one worker or one chunk),
:func:`run_pool` (a local process pool) or :func:`run_dask` on the client of
:func:`dask_client`.  A chunk is one :func:`zpm.campaign.evaluate.evaluate`
call, so a sample's row does not depend on the executor.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import sys
from collections.abc import Callable, Iterator
from concurrent.futures import (
    FIRST_COMPLETED,
    CancelledError,
    Future,
    ProcessPoolExecutor,
    wait,
)
from typing import Any

import numpy as np

from zpm import errors
from zpm.campaign.evaluate import CampaignContext
from zpm.campaign.perturbations import CampaignError
from zpm.errors import ReasonedError
from zpm.types import FloatArray

__all__ = [
    "DEFAULT_DASK_WORKERS",
    "ExecutorError",
    "Task",
    "dask_client",
    "quiet_dask_logs",
    "run_dask",
    "run_in_process",
    "run_pool",
]

Chunk = tuple[int, int]

#: Default number of LocalCluster workers for ``executor="dask"`` without a scheduler.
DEFAULT_DASK_WORKERS = 2


#: What an executor runs for one chunk: ``task(ctx, start, stop)`` -> the columns of the
#: samples ``start .. stop-1``.  It must pickle by reference (a module-level function).
Task = Callable[[CampaignContext, int, int], dict[str, FloatArray]]


def run_in_process(
    task: Task, ctx: CampaignContext, chunks: list[Chunk]
) -> Iterator[tuple[int, int, Any]]:
    """Run ``chunks`` one after another in this process, yielding each as it finishes."""
    for start, stop in chunks:
        yield start, stop, task(ctx, start, stop)


def _mp_context() -> Any:
    # fork: no re-import of the caller's __main__, workers start in milliseconds.
    if sys.platform.startswith("linux"):
        return multiprocessing.get_context("fork")
    return multiprocessing.get_context()


def _die_with_parent(parent: int) -> None:
    """Pool-worker initializer: the worker is killed when the campaign process dies.

    A ``kill -9`` of the campaign runs no clean-up, so the workers (~100 MB each)
    would otherwise compute on for nobody.  Linux: ``prctl(PR_SET_PDEATHSIG, SIGKILL)``;
    the parent check covers a parent that died before the call took effect.
    """
    if sys.platform.startswith("linux"):
        import ctypes
        import signal

        pr_set_pdeathsig = 1  # <linux/prctl.h>
        ctypes.CDLL(None, use_errno=True).prctl(pr_set_pdeathsig, int(signal.SIGKILL))
    if os.getppid() != parent:
        os._exit(1)


def run_pool(
    task: Task, ctx: CampaignContext, chunks: list[Chunk], workers: int
) -> Iterator[tuple[int, int, Any]]:
    """Run ``chunks`` on a local pool of ``workers`` processes, yielding each as it finishes."""
    pool = ProcessPoolExecutor(
        max_workers=workers,
        mp_context=_mp_context(),
        initializer=_die_with_parent,
        initargs=(os.getpid(),),
    )
    try:
        # Keep a bounded number of chunks in flight so finished results are
        # consumed (written, released) as they come.
        todo = iter(chunks)
        pending: dict[Future[dict[str, FloatArray]], Chunk] = {}

        def refill() -> None:
            while len(pending) < 2 * workers:
                chunk = next(todo, None)
                if chunk is None:
                    return
                pending[pool.submit(task, ctx, *chunk)] = chunk

        refill()
        while pending:
            done, _ = wait(pending, return_when=FIRST_COMPLETED)
            for fut in done:
                start, stop = pending.pop(fut)
                yield start, stop, fut.result()
            refill()
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


@contextlib.contextmanager
def dask_client(
    scheduler: str | None, workers: int | None, timeout_s: float
) -> Iterator[tuple[Any, int]]:
    """A connected ``distributed.Client`` and its total worker threads."""
    import asyncio
    import logging

    import distributed

    cluster = None
    try:
        if scheduler is None:
            cluster = distributed.LocalCluster(
                n_workers=workers or DEFAULT_DASK_WORKERS,
                threads_per_worker=1,
                processes=True,
                dashboard_address=None,
                # The scheduler serves /health etc. even without a dashboard: on a
                # free loopback port, not on 8787 (which may be taken).
                scheduler_kwargs={"dashboard": False, "dashboard_address": "127.0.0.1:0"},
                silence_logs=logging.ERROR,
            )
            client = distributed.Client(cluster, timeout=timeout_s)
        else:
            _probe_scheduler(scheduler, timeout_s)
            try:
                client = distributed.Client(scheduler, timeout=timeout_s)
            except (OSError, TimeoutError, ValueError) as exc:
                raise CampaignError(
                    f"scheduler: cannot reach {scheduler} ({type(exc).__name__}); start one with "
                    "`dask scheduler`",
                    reason=errors.LOCAL_CLUSTER,
                ) from None
        try:
            try:
                client.wait_for_workers(1, timeout=timeout_s)
            except (OSError, TimeoutError) as exc:
                if scheduler is None:
                    raise CampaignError(
                        f"executor: the local Dask cluster started no worker within "
                        f"{timeout_s:g} s ({type(exc).__name__})",
                        reason=errors.EXECUTOR_LOCAL,
                    ) from None
                raise CampaignError(
                    f"scheduler: no workers joined {scheduler} within {timeout_s:g} s "
                    f"({type(exc).__name__}); start some with `dask worker {scheduler}`"
                ) from None
            if scheduler is not None:
                _check_worker_versions(client, scheduler)
            info = client.scheduler_info(n_workers=-1)
            threads = sum(int(w.get("nthreads", 1)) for w in info["workers"].values())
            yield client, max(threads, 1)
        finally:
            # after a lost scheduler, closing fails too: the campaign's error comes first
            with contextlib.suppress(Exception, asyncio.CancelledError):
                client.close()
    finally:
        if cluster is not None:
            cluster.close()


@contextlib.contextmanager
def quiet_dask_logs() -> Iterator[None]:
    """No Dask, Tornado or asyncio log records (tracebacks of lost connections) on stderr.

    What goes wrong reaches the user as zpm's own one-line error instead.
    """
    import logging

    import distributed  # noqa: F401 - its import configures the levels overridden here

    names = ["distributed", "tornado", "asyncio"]
    names += [n for n in logging.root.manager.loggerDict if n.startswith("distributed.")]
    loggers = [logging.getLogger(n) for n in names]
    levels = [lg.level for lg in loggers]
    for lg in loggers:
        lg.setLevel(logging.CRITICAL + 1)
    try:
        yield
    finally:
        for lg, level in zip(loggers, levels, strict=True):
            lg.setLevel(level)


def _probe_scheduler(scheduler: str, timeout_s: float) -> None:
    """Connect to ``scheduler`` and complete Dask's handshake within ``timeout_s``, or refuse.

    ``distributed.Client`` bounds the TCP connect by its timeout but not the handshake
    that follows: a peer that accepts and never speaks blocks it for ever, and a service
    that is not Dask answers with bytes read as a frame length (a MemoryError of
    exbibytes, or a ValueError "Maximum allowed dimension exceeded").  The address is
    parsed first (a malformed one is the caller's typo); then one connection through
    ``distributed.comm.connect`` under an asyncio deadline settles both before the client
    is made: whatever else goes wrong in it is a peer that is not a Dask scheduler.
    """
    import asyncio

    from distributed.comm import CommClosedError, connect
    from distributed.comm.addressing import parse_address, parse_host_port
    from distributed.comm.registry import get_backend

    try:
        scheme, location = parse_address(scheduler)
        get_backend(scheme)  # an unknown scheme
        if scheme in ("tcp", "tls"):
            parse_host_port(location)
    except ValueError as exc:
        raise CampaignError(
            f"scheduler: {scheduler!r} is not a scheduler address ({exc}); give one such as "
            "tcp://HOST:8786"
        ) from None

    async def probe() -> None:
        comm = await asyncio.wait_for(connect(scheduler, timeout=timeout_s), timeout_s)
        await comm.close()

    try:
        asyncio.run(probe())
    except CommClosedError as exc:  # connected, then closed by the peer during the handshake
        raise CampaignError(
            f"scheduler: {scheduler} does not answer as a Dask scheduler (it closed the "
            f"connection: {type(exc).__name__}); check the address and port"
        ) from None
    except (OSError, TimeoutError) as exc:
        raise CampaignError(
            f"scheduler: cannot reach {scheduler} within {timeout_s:g} s ({type(exc).__name__}); "
            "start one with `dask scheduler`",
            reason=errors.LOCAL_CLUSTER,
        ) from None
    except Exception as exc:  # noqa: BLE001 - whatever a foreign protocol makes the reader raise
        raise CampaignError(
            f"scheduler: {scheduler} does not answer as a Dask scheduler "
            f"({type(exc).__name__}); check the address and port"
        ) from None


def _versions() -> dict[str, str]:
    from zpm._version import __version__

    return {"zpm": __version__, "numpy": np.__version__}


def _check_worker_versions(client: Any, scheduler: str) -> None:
    """Every worker must fly the same code: same zpm and NumPy versions as this process."""
    ours = _versions()
    try:
        theirs = client.run(_versions)
    except Exception as exc:  # noqa: BLE001 - e.g. ModuleNotFoundError on a worker
        raise CampaignError(
            f"scheduler: a worker of {scheduler} cannot run zpm ({type(exc).__name__}: {exc}); "
            "install the same zpm on every worker machine"
        ) from None
    for worker, versions in sorted(theirs.items()):
        if versions != ours:
            raise CampaignError(
                f"scheduler: worker {worker} has {versions}, this process {ours}; "
                "install the same zpm and numpy on every worker machine"
            )


class ExecutorError(ReasonedError, RuntimeError):
    """The executor was lost under a running campaign (one line; the CLI exits 1).

    The chunks finished before are in the store: rerun with ``resume=True``.
    """


#: What a FutureCancelledError says when the client lost its scheduler (distributed's own
#: reason string; any other reason, e.g. "already forgotten", comes from the cluster).
SCHEDULER_LOST_REASON = "scheduler-connection-lost"


def lost_executor(client: Any, exc: BaseException, chunk: Chunk | None = None) -> ExecutorError:
    """The campaign's error for ``exc``, raised while a Dask cluster ran ``chunk``: a lost
    scheduler, a worker that died under its task, or data lost with a dead worker.

    * ``KilledWorker``: the chunk's task killed every worker that ran it (out of memory?);
    * a cancelled future whose reason is not the lost scheduler connection, while the
      client still talks to its scheduler: a worker died and took the data the task
      needed (the context, scattered to the workers) with it;
    * anything else (closed comms, timeouts, the connection-lost cancellations): the
      scheduler was lost.
    """
    from distributed import KilledWorker

    where = getattr(getattr(client, "scheduler", None), "address", None) or "the Dask scheduler"
    name = type(exc).__name__
    samples = "" if chunk is None else f" samples {chunk[0]}..{chunk[1] - 1}:"
    if isinstance(exc, KilledWorker):
        return ExecutorError(
            f"executor:{samples} the Dask workers running them died ({name}: "
            f"{exc.allowed_failures + 1} in a row; out of memory? see the workers' logs); the "
            "finished chunks are stored",
            reason=errors.RESUME,
        )
    reason = getattr(exc, "reason", None)
    connected = getattr(client, "status", None) == "running"
    if isinstance(exc, CancelledError) and reason != SCHEDULER_LOST_REASON and connected:
        return ExecutorError(
            f"executor: a Dask worker of {where} died and its data was lost with it ({name}: "
            f"{reason or 'cancelled'}); the finished chunks are stored",
            reason=errors.RESUME,
        )
    return ExecutorError(
        f"executor: lost the connection to {where} ({name}); the finished chunks are stored",
        reason=errors.CLUSTER_BACK,
    )


def run_dask(
    task: Task, client: Any, ctx: CampaignContext, chunks: list[Chunk]
) -> Iterator[tuple[int, int, Any]]:
    """Run ``chunks`` on Dask's ``client``, yielding each as it finishes (:func:`lost_executor`)."""
    import asyncio

    import distributed

    # What a lost scheduler raises: closed comms (OSError), timeouts, and the
    # FutureCancelledError (a concurrent.futures.CancelledError) of every pending task;
    # what a lost worker raises: KilledWorker, or a FutureCancelledError of lost data.
    lost = (
        OSError,
        TimeoutError,
        CancelledError,
        asyncio.CancelledError,
        distributed.KilledWorker,
    )
    try:
        ctx_future = client.scatter(ctx, broadcast=True)
        # pure=False: random task keys, so two campaigns on one scheduler never share results.
        futures = {
            client.submit(task, ctx_future, start, stop, pure=False): (start, stop)
            for start, stop in chunks
        }
    except lost as exc:
        raise lost_executor(client, exc) from None
    try:
        for fut in distributed.as_completed(list(futures)):
            start, stop = futures.pop(fut)
            try:
                cols = fut.result()
            except lost as exc:
                raise lost_executor(client, exc, (start, stop)) from None
            fut.release()
            yield start, stop, cols
    finally:
        with contextlib.suppress(Exception, asyncio.CancelledError):
            if futures:
                client.cancel(list(futures))
            client.cancel([ctx_future])
