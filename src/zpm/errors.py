"""The library's errors: one common base, and what they carry besides their message.

Every error class zpm raises derives from :class:`ZpmError` and, besides it, keeps
the builtin it always had (``ValueError`` for bad input, ``RuntimeError`` for a
solver or executor that failed), so ``except zpm.ZpmError`` catches everything zpm
refuses and ``except ValueError`` callers keep working.

A library error says what is wrong (one line naming the field) and, where there is one,
the fix in the library's own terms; it never names a command-line flag.  Where the
command line has its own fix (``--force``, ``--resume``, another ``--out``, ...), the
error's :attr:`ReasonedError.reason` says which, and :mod:`zpm.cli` appends the flag
advice for it.  Python callers can branch on ``reason`` instead of parsing messages.
"""

from __future__ import annotations

__all__ = [
    "ANOTHER_OUT",
    "CLUSTER_BACK",
    "COMMAND_DESIGN",
    "EXECUTOR_LOCAL",
    "EXISTS",
    "FORCE",
    "FOREIGN_STORE",
    "LOCAL_CLUSTER",
    "OTHER_SCENARIO",
    "RESOLVE",
    "RESUME",
    "SCHEDULER_NEEDS_DASK",
    "SETTINGS_DIFFER",
    "SOLVE_FIRST",
    "STALE",
    "STORE_EXISTS",
    "WORKERS_WITH_SCHEDULER",
    "ReasonedError",
    "ZpmError",
]

#: The output directory cannot be used as it is: write elsewhere.
ANOTHER_OUT = "another-out"
#: Results already exist there: overwrite on request, or write elsewhere.
EXISTS = "exists"
#: A campaign store is already there: continue it, or write elsewhere.
STORE_EXISTS = "store-exists"
#: A resumed campaign differs from the stored one: its settings, or write elsewhere.
SETTINGS_DIFFER = "settings-differ"
#: The store is incomplete or damaged: run the campaign again resuming it.
RESUME = "resume"
#: The executor was lost: resume once the cluster is back.
CLUSTER_BACK = "cluster-back"
#: Beyond the size or run-time limits: run it anyway on request.
FORCE = "force"
#: A scheduler address without the dask executor.
SCHEDULER_NEEDS_DASK = "scheduler-needs-dask"
#: A worker count with a scheduler (whose workers are started separately).
WORKERS_WITH_SCHEDULER = "workers-with-scheduler"
#: No Dask scheduler at that address: start one, or use a local cluster.
LOCAL_CLUSTER = "local-cluster"
#: The local Dask cluster did not start: use the local process pool.
EXECUTOR_LOCAL = "executor-local"
#: A nominal that does not fit its scenario or is not a nominal: solve it again.
RESOLVE = "resolve"
#: A nominal of an older format, or of a since-changed scenario: solve it again.
STALE = "stale"
#: A nominal of another scenario: pass that scenario, or solve this one.
OTHER_SCENARIO = "other-scenario"
#: A directory without a nominal: solve one first.
SOLVE_FIRST = "solve-first"
#: A command-level design where a torque-level nominal is needed: fly its table.
COMMAND_DESIGN = "command-design"
#: A campaign store holding foreign files: it is not deleted.
FOREIGN_STORE = "foreign-store"


class ZpmError(Exception):
    """The base of every error zpm raises: a one-line message naming what is wrong.

    Each subclass also derives from ``ValueError`` (bad input: scenario, argument,
    file, output directory) or ``RuntimeError`` (a solver that did not converge, an
    executor lost under a campaign).
    """


class ReasonedError(ZpmError):
    """An error with a one-line message and an optional machine-readable ``reason``."""

    def __init__(self, message: str, *, reason: str | None = None) -> None:
        super().__init__(message)
        self.reason = reason


class CampaignError(ReasonedError, ValueError):
    """Bad campaign arguments; the message is one line naming the field and the fix.

    Defined here, below the options objects and the campaign package that both raise
    it; :mod:`zpm.campaign.perturbations` hands it on under the same name.

    ``reason`` (:mod:`zpm.errors`) names the command line's own fix, where it has one.
    """
