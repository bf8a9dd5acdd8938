"""How a campaign is run, checked: executor, workers, scheduler, chunk size, timeout.

The checks of :class:`zpm.options.ExecutorOptions` and of
:func:`zpm.campaign.runner.run_campaign`, below both, so that the options object and
the runner import them without importing each other.  Each raises a one-line
:class:`~zpm.campaign.perturbations.CampaignError` naming the argument.
"""

from __future__ import annotations

import math

import numpy as np

from zpm import errors
from zpm.campaign.perturbations import CampaignError

#: The executors a campaign runs on.
EXECUTORS = ("local", "dask")
#: Longest accepted wait for a scheduler, s (an hour; a longer one is a typo, not a wait).
MAX_CONNECT_TIMEOUT_S = 3600.0


def _is_int(value: object) -> bool:
    return isinstance(value, int | np.integer) and not isinstance(value, bool | np.bool_)


def _is_real(value: object) -> bool:
    return (_is_int(value) or isinstance(value, float | np.floating)) and math.isfinite(
        float(value)  # type: ignore[arg-type]
    )


def check_executor(
    executor: object = "local",
    workers: object = None,
    scheduler: object = None,
    chunk_size: object = None,
) -> None:
    """How a campaign is run (executor, workers, scheduler, chunk size); CampaignError."""
    if executor not in EXECUTORS:
        raise CampaignError(
            f"executor: unknown executor {executor!r}; use one of {', '.join(EXECUTORS)}"
        )
    if workers is not None and (not _is_int(workers) or int(workers) < 1):  # type: ignore[call-overload]
        raise CampaignError(f"workers: must be an integer >= 1, got {workers!r}")
    if chunk_size is not None and (not _is_int(chunk_size) or int(chunk_size) < 1):  # type: ignore[call-overload]
        raise CampaignError(f"chunk_size: must be an integer >= 1, got {chunk_size!r}")
    if scheduler is not None:
        if executor != "dask":
            raise CampaignError(
                "scheduler: only the dask executor uses a scheduler",
                reason=errors.SCHEDULER_NEEDS_DASK,
            )
        if not isinstance(scheduler, str) or not scheduler.strip():
            raise CampaignError(
                f"scheduler: give an address such as tcp://HOST:8786, got {scheduler!r}"
            )
        if workers is not None:
            raise CampaignError(
                "workers: a scheduler's workers are started with `dask worker`",
                reason=errors.WORKERS_WITH_SCHEDULER,
            )


def check_connect_timeout(seconds: object) -> None:
    """A Dask connect timeout must be a number of seconds in (0, MAX_CONNECT_TIMEOUT_S]."""
    if not _is_real(seconds) or not 0.0 < seconds <= MAX_CONNECT_TIMEOUT_S:  # type: ignore[operator]
        shown = f"{seconds:g}" if _is_real(seconds) else repr(seconds)
        raise CampaignError(
            f"connect_timeout: must be a number of seconds in (0, {MAX_CONNECT_TIMEOUT_S:g}], "
            f"got {shown}"
        )
