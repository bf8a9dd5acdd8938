"""One writer per output directory: an exclusive OS file lock held for a whole run.

Every command that writes results (``solve``, ``simulate``, ``campaign`` with
any executor, ``study``, ``timing``, ``demo``) and the library runners
(:func:`zpm.campaign.runner.run_campaign`, :func:`zpm.study.run_study`) hold
:func:`output_lock` on their output directory from before their first check
of what is there until their last write.  A second writer is refused at once
(:class:`OutputLockedError`), so two runs can never interleave their files —
e.g. a Dask campaign whose cluster start-up falls between another campaign's
store check and its manifest.

The lock is ``fcntl.flock`` on ``DIR/.zpm.lock``: the kernel releases it when
its holder exits, however it exits (``kill -9`` included), so a stale lock
file never blocks a later run.  The holder removes the file when it is done;
a process that opened the file just before that removal notices (the path
no longer names the inode it locked) and tries again.  Within one process the
lock is re-entrant per thread: the ``campaign`` command and the runner it calls
share it, while another thread is refused like another process.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import threading
from collections.abc import Iterator
from pathlib import Path

from zpm.errors import ZpmError

__all__ = ["LOCK_NAME", "OutputLockedError", "output_lock"]

LOCK_NAME = ".zpm.lock"
#: Attempts when the lock file is replaced under us (its holder just removed it).
_ATTEMPTS = 5

_guard = threading.Lock()
_held: dict[tuple[int, str], list[int]] = {}  # (thread, realpath of the dir) -> [fd, depth]


class OutputLockedError(ZpmError, ValueError):
    """Another process is writing this output directory (a one-line message)."""


def _holder(fd: int) -> str:
    try:
        text = os.pread(fd, 32, 0).decode("ascii", "replace").strip()
    except OSError:
        return ""
    return f" (process {text})" if text.isdigit() else ""


def _acquire(directory: Path) -> int:
    path = directory / LOCK_NAME
    for _ in range(_ATTEMPTS):
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            who = _holder(fd)
            os.close(fd)
            raise OutputLockedError(
                f"out: {directory} is being written by another zpm run{who}; wait for it "
                "to finish or choose another output directory"
            ) from None
        except BaseException:
            os.close(fd)
            raise
        try:
            same = os.stat(path).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            same = False
        if same:
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"{os.getpid()}\n".encode("ascii"), 0)
            return fd
        os.close(fd)  # the previous holder removed the file after we opened it: retry
    raise OutputLockedError(
        f"out: cannot lock {directory} (its lock file keeps being replaced); choose another "
        "output directory"
    )


def _release(directory: Path, fd: int) -> None:
    # Remove the file while still holding the lock (see the module docstring).
    with contextlib.suppress(OSError):
        os.unlink(directory / LOCK_NAME)
    os.close(fd)


@contextlib.contextmanager
def output_lock(directory: str | os.PathLike[str]) -> Iterator[Path]:
    """Hold the exclusive lock of the existing ``directory`` (re-entrant within a process).

    Raises :class:`OutputLockedError` at once if another process holds it.
    """
    path = Path(directory)
    # Re-entrant per thread: another thread of this process opens its own descriptor,
    # whose flock conflicts with ours, so it is refused like another process.
    key = (threading.get_ident(), os.path.realpath(path))
    with _guard:
        entry = _held.get(key)
        if entry is not None:
            entry[1] += 1
        else:
            _held[key] = [_acquire(path), 1]
    try:
        yield path
    finally:
        with _guard:
            entry = _held[key]
            entry[1] -= 1
            if entry[1] == 0:
                del _held[key]
                _release(path, entry[0])
