"""An output directory for one run: created, locked, and never overwritten silently.

:func:`output_dir` creates the directory (an unwritable one fails before any work),
holds its lock for the run (one writer per directory, :mod:`zpm.locking`), refuses to
overwrite any of the ``planned`` files unless ``replace``, and removes the directory
again if this run created it and it is still empty when the run fails.  The commands
of :mod:`zpm.cli` and :func:`zpm.demo.run_demo` write through it.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator, Sequence
from pathlib import Path

from zpm import errors
from zpm.locking import output_lock

__all__ = ["OutputError", "WriteError", "output_dir", "refuse_existing"]


class OutputError(errors.ReasonedError, ValueError):
    """An output directory that cannot be used, or results that exist (``reason``:
    ``errors.EXISTS``, ``errors.ANOTHER_OUT``).
    """


class WriteError(errors.ZpmError, OSError):
    """A file that could not be written (a full disk, no permission, ...), in one line:
    ``cannot write PATH: CAUSE``.  ``errno`` is the cause's, ``path`` the file's.
    """

    def __init__(self, path: str | os.PathLike[str], cause: OSError) -> None:
        what = cause.strerror or str(cause) or type(cause).__name__
        super().__init__(cause.errno, f"cannot write {os.fspath(path)}: {what}")
        self.path = Path(path)

    def __str__(self) -> str:
        return str(self.strerror)


def refuse_existing(paths: Sequence[Path], replace: bool) -> None:
    """Unless ``replace``, :class:`OutputError` (reason ``errors.EXISTS``) if any of
    ``paths`` exists (a dangling link counts).
    """
    if replace:
        return
    found = [p for p in paths if os.path.lexists(p)]
    if found:
        more = f" (and {len(found) - 1} more result files)" if len(found) > 1 else ""
        raise OutputError(f"{found[0]} already exists{more}", reason=errors.EXISTS)


@contextlib.contextmanager
def output_dir(
    out_dir: str | os.PathLike[str], planned: Sequence[Path], replace: bool
) -> Iterator[Path]:
    """``out_dir`` created and locked for the run, with none of ``planned`` there unless
    ``replace`` (see the module docstring); :class:`OutputError` or
    :class:`zpm.locking.OutputLockedError` before any work.
    """
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise OutputError(f"{out} exists and is not a directory", reason=errors.ANOTHER_OUT)
    created = not out.exists()
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise OutputError(
            f"{out}: cannot create the output directory: {err.strerror or err}"
        ) from err
    if not os.access(out, os.W_OK | os.X_OK):
        raise OutputError(f"{out}: output directory is not writable")
    try:
        with output_lock(out):
            refuse_existing(planned, replace)
            yield out
    except BaseException:
        if created:
            with contextlib.suppress(OSError):
                out.rmdir()  # only succeeds if empty
        raise
