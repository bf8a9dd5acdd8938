"""A campaign on a real Dask cluster started with Dask's own commands (loopback only).

One ``dask scheduler`` process and one ``dask worker --nworkers 2`` process
(two single-threaded worker processes under nannies), exactly as on a real
cluster, only all on 127.0.0.1.  Every wait is bounded; everything started
here is stopped in ``finally``.
"""

from __future__ import annotations

import os
import signal
import socket
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from helpers import DASK, free_port, start_dask, stop_group

from zpm.campaign.evaluate import COLUMNS, CampaignContext, evaluate
from zpm.campaign.perturbations import CampaignError
from zpm.campaign.runner import build_context, run_campaign

distributed = pytest.importorskip("distributed")

SAMPLES = 60
STARTUP_TIMEOUT_S = 60.0


def _logs(paths: list[Path]) -> str:
    return "\n".join(f"--- {p.name}\n{p.read_text(errors='replace')[-3000:]}" for p in paths)


@pytest.fixture(scope="module")
def ctx(iss12: Any, nominal12_z: Any) -> CampaignContext:
    return build_context(iss12, nominal12_z, "attitude", 31)


@pytest.fixture(scope="module")
def scheduler(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, Any]]:
    """A ``dask scheduler`` on a free loopback port (no workers yet)."""
    if not DASK.exists():
        pytest.skip(f"no dask command next to {sys.executable}")
    tmp = tmp_path_factory.mktemp("dask")
    port = free_port()
    address = f"tcp://127.0.0.1:{port}"
    log = tmp / "scheduler.log"
    proc = start_dask(
        [
            "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard",
            "--dashboard-address", "127.0.0.1:0", "--idle-timeout", "600",
        ],
        log,
    )  # fmt: skip
    info: dict[str, Any] = {"address": address, "tmp": tmp, "procs": [proc], "logs": [log]}
    try:
        deadline = time.monotonic() + STARTUP_TIMEOUT_S
        while True:  # until it accepts connections
            assert proc.poll() is None, _logs([log])
            try:
                socket.create_connection(("127.0.0.1", port), timeout=1.0).close()
                break
            except OSError:
                assert time.monotonic() < deadline, "scheduler did not start\n" + _logs([log])
                time.sleep(0.2)
        yield info
    finally:
        for p in reversed(info["procs"]):
            stop_group(p)


def test_scheduler_without_workers_is_reported(
    scheduler: dict[str, Any], ctx: CampaignContext, tmp_path: Path
) -> None:
    with pytest.raises(CampaignError) as err:
        run_campaign(
            ctx, 5, tmp_path / "c", executor="dask", scheduler=scheduler["address"],
            connect_timeout_s=1.0, progress=False,
        )  # fmt: skip
    msg = str(err.value)
    assert msg.startswith("scheduler: no workers joined") and "dask worker" in msg
    assert "\n" not in msg
    assert not (tmp_path / "c" / "store").exists()


def test_campaign_on_dask_scheduler_and_workers(
    scheduler: dict[str, Any], ctx: CampaignContext, tmp_path: Path
) -> None:
    address, tmp = scheduler["address"], scheduler["tmp"]
    log = tmp / "workers.log"
    scheduler["logs"].append(log)
    scheduler["procs"].append(
        start_dask(
            [
                "worker",
                address,
                "--nworkers",
                "2",
                "--nthreads",
                "1",
                "--no-dashboard",
                "--host",
                "127.0.0.1",
                "--local-directory",
                str(tmp / "workers"),
                "--death-timeout",
                "60",
            ],
            log,
        )  # fmt: skip
    )
    with distributed.Client(address, timeout=STARTUP_TIMEOUT_S) as client:
        try:
            client.wait_for_workers(2, timeout=STARTUP_TIMEOUT_S)
        except TimeoutError:
            pytest.fail("2 workers did not join\n" + _logs(scheduler["logs"]))

    res = run_campaign(
        ctx, SAMPLES, tmp_path / "c", executor="dask", scheduler=address, chunk_size=15,
        progress=False,
    )  # fmt: skip
    reference = evaluate(ctx, range(SAMPLES))
    for name in COLUMNS:
        assert np.array_equal(res.columns[name], reference[name], equal_nan=True), name
    assert res.chunks_computed == 4
    assert res.summary["executor"] == "dask"
    assert res.summary["scheduler"] == address
    assert res.summary["workers"] == 2
    assert 0 < res.summary["failures"] < SAMPLES

    # The cluster outlives the campaign: the same workers serve a second one
    # (fresh task keys, no stale results), with the default chunking.
    again = run_campaign(
        ctx, SAMPLES, tmp_path / "again", executor="dask", scheduler=address, progress=False
    )
    for name in COLUMNS:
        assert np.array_equal(again.columns[name], reference[name], equal_nan=True), name


# ---------------------------------------------------------------------------
# a lost worker is not a lost scheduler


class _Client:
    """What :func:`lost_executor` reads of a ``distributed.Client``."""

    def __init__(self, status: str) -> None:
        self.status = status
        self.scheduler = type("Rpc", (), {"address": "tcp://10.0.0.1:8786"})()


def test_lost_workers_and_lost_schedulers_are_told_apart() -> None:
    from distributed.client import FutureCancelledError
    from distributed.scheduler import KilledWorker

    from zpm import errors
    from zpm.campaign.executors import SCHEDULER_LOST_REASON, lost_executor

    worker = type("WorkerState", (), {"address": "tcp://10.0.0.2:40000"})()
    killed = lost_executor(_Client("running"), KilledWorker("task-1", worker, 3), (50, 100))
    assert str(killed).startswith("executor: samples 50..99: the Dask workers running them died")
    assert "KilledWorker: 4 in a row" in str(killed) and killed.reason == errors.RESUME

    data = lost_executor(_Client("running"), FutureCancelledError("k", "already forgotten"))
    assert str(data).startswith("executor: a Dask worker of tcp://10.0.0.1:8786 died")
    assert "already forgotten" in str(data) and data.reason == errors.RESUME

    for exc, status in (
        (FutureCancelledError("k", SCHEDULER_LOST_REASON), "running"),
        (FutureCancelledError("k", "already forgotten"), "connecting"),
        (OSError("Timed out"), "running"),
    ):
        lost = lost_executor(_Client(status), exc)
        assert str(lost).startswith("executor: lost the connection to tcp://10.0.0.1:8786")
        assert lost.reason == errors.CLUSTER_BACK


def test_a_killed_worker_is_reported_as_a_lost_worker(ctx: CampaignContext) -> None:
    """The only worker of a local cluster is killed mid-campaign: the context scattered to
    it is lost with it (distributed cancels the tasks), which is not a lost scheduler."""
    from zpm.campaign.executors import ExecutorError, dask_client, quiet_dask_logs, run_dask
    from zpm.campaign.runner import _evaluate_chunk

    chunks = [(i, i + 1) for i in range(200)]
    with quiet_dask_logs(), dask_client(None, 1, STARTUP_TIMEOUT_S) as (client, _):
        stream = run_dask(_evaluate_chunk, client, ctx, chunks)
        start, stop, _ = next(stream)
        assert (start, stop) in chunks
        (pid,) = client.run(os.getpid).values()
        os.kill(pid, signal.SIGKILL)
        with pytest.raises(ExecutorError, match=r"^executor: a Dask worker of .* died") as err:
            for _ in stream:
                pass
        stream.close()
    assert "lost the connection" not in str(err.value)
