"""Helpers shared by the test files: running ``zpm`` and checking what it wrote.

``zpm(...)`` runs the command as a user does (a fresh ``python -m zpm.cli``
process): what exit codes, a clean stderr and no traceback are checked with.
``zpm_here(...)`` runs the same command in this process (:func:`zpm.cli.run`),
with the same result type and the same stderr check; it pays neither the
interpreter start nor the NLP build again, so the command rules that live in the
library are tested with it.
"""

from __future__ import annotations

import contextlib
import io
import os
import re
import signal
import socket
import subprocess
import sys
import threading
from collections.abc import Iterator
from pathlib import Path

ISS12 = "iss-12a1-yaw90"
ISS13 = "iss-13a1-recovery"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"

#: The session's small 12A.1 study (tests/conftest.py ``study12``): samples per campaign
#: (window campaigns too) and modes.
STUDY12_SAMPLES = 30
STUDY12_MODES = ("open", "noc", "mpc")

# What must never reach a user's stderr: a traceback, or a warning of Python, NumPy,
# SciPy, Matplotlib, CasADi or IPOPT ("...Warning: ...", "WARNING(...)", the IPOPT banner).
_FOREIGN_STDERR = re.compile(
    r"Traceback|^\s+File \"|\w+Warning: |warnings\.warn|WARNING|Ipopt is released", re.M
)


def assert_clean_stderr(stderr: str) -> None:
    """No traceback and no foreign warning on stderr (only zpm's own lines)."""
    found = _FOREIGN_STDERR.search(stderr)
    assert found is None, f"foreign output on stderr ({found.group(0)!r}):\n{stderr}"


def command_env() -> dict[str, str]:
    """The environment of a ``zpm`` subprocess: no display, no debug tracebacks."""
    return {**os.environ, "MPLBACKEND": "Agg", "ZPM_DEBUG": ""}


def zpm(
    *args: str | os.PathLike[str], cwd: Path, timeout: float = 600
) -> subprocess.CompletedProcess[str]:
    """Run ``python -m zpm.cli ARGS`` in ``cwd``, as a user would run ``zpm ARGS``.

    Every run's stderr is checked: no traceback, no foreign warning.
    """
    proc = subprocess.run(
        [sys.executable, "-m", "zpm.cli", *map(str, args)],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=timeout,
        env=command_env(),
    )
    assert_clean_stderr(proc.stderr)
    return proc


@contextlib.contextmanager
def _inside(cwd: Path) -> Iterator[None]:
    """``cwd`` as the working directory and no ``ZPM_DEBUG``, for the duration."""
    before, debug = Path.cwd(), os.environ.pop("ZPM_DEBUG", None)
    os.chdir(cwd)
    try:
        yield
    finally:
        os.chdir(before)
        if debug is not None:
            os.environ["ZPM_DEBUG"] = debug


class CommandTimeout(Exception):
    """``zpm_here`` ran past its ``timeout``."""


@contextlib.contextmanager
def _deadline(seconds: float | None) -> Iterator[None]:
    """Raise :class:`CommandTimeout` in this (main) thread after ``seconds``: a run that
    should be refused at once fails the test instead of hanging it."""
    if seconds is None or threading.current_thread() is not threading.main_thread():
        yield
        return

    def expire(signum: int, frame: object) -> None:
        raise CommandTimeout(f"still running after {seconds} s")

    previous = signal.signal(signal.SIGALRM, expire)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


def zpm_here(
    *args: str | os.PathLike[str], cwd: Path, timeout: float | None = None
) -> subprocess.CompletedProcess[str]:
    """Run ``zpm ARGS`` in this process (:func:`zpm.cli.run`) in ``cwd``.

    The same result as :func:`zpm`: exit status, stdout and stderr as text, the
    stderr checked the same way.  Output the libraries write to the C-level file
    descriptors (IPOPT's) is not in it: the subprocess tests see that.  A run past
    ``timeout`` seconds becomes an internal error (exit 1) naming the timeout.
    """
    from zpm import cli

    argv = [str(a) for a in args]
    out, err = io.StringIO(), io.StringIO()
    with _inside(cwd), contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        with _deadline(timeout):
            code = cli.run(argv)
    proc = subprocess.CompletedProcess(["zpm", *argv], code, out.getvalue(), err.getvalue())
    assert_clean_stderr(proc.stderr)
    return proc


def assert_one_line_error(proc: subprocess.CompletedProcess[str], code: int) -> str:
    """Exit ``code``; exactly one ``zpm: error:`` line, the last on stderr; no traceback."""
    assert proc.returncode == code, (proc.returncode, proc.stderr)
    assert "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    errors = [line for line in lines if line.startswith("zpm: error: ")]
    assert len(errors) == 1, proc.stderr
    assert lines[-1] == errors[0]
    assert all(line.startswith("zpm: ") for line in lines), proc.stderr
    return errors[0]


def assert_only_error(proc: subprocess.CompletedProcess[str], code: int) -> str:
    """Exit ``code``; stderr is one ``zpm: error:`` line and nothing else."""
    assert proc.returncode == code, (proc.returncode, proc.stderr)
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("zpm: error: ")
    assert "Traceback" not in proc.stderr
    return lines[0]


def assert_png(path: Path, min_bytes: int = 10_000) -> None:
    """A PNG file of at least ``min_bytes`` (a real figure, not an empty canvas)."""
    assert path.is_file(), path
    data = path.read_bytes()
    assert data[:8] == PNG_MAGIC, path
    assert len(data) > min_bytes, path


def no_temp_files(root: Path) -> bool:
    """No ``*.tmp`` file left anywhere under ``root`` (atomic writes cleaned up)."""
    return not [p for p in root.rglob("*") if p.name.endswith(".tmp")]


# ---------------------------------------------------------------------------
# processes of a real Dask cluster on the loopback interface

#: The ``dask`` command installed next to this Python.
DASK = Path(sys.executable).parent / "dask"


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def start_dask(args: list[str], log: Path) -> subprocess.Popen[bytes]:
    """``dask ARGS`` in a session of its own (its nanny's and worker's children are
    stopped with it by :func:`stop_group`), output to ``log``."""
    with open(log, "wb") as f:
        return subprocess.Popen(
            [str(DASK), *args],
            stdout=f,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            start_new_session=True,
        )


def stop_group(proc: subprocess.Popen[bytes]) -> None:
    """Stop the process group ``proc`` leads (a test started it with its own session):
    SIGTERM, then SIGKILL, each with a bounded wait."""
    if proc.poll() is not None:
        return
    for sig, wait_s in ((signal.SIGTERM, 20.0), (signal.SIGKILL, 10.0)):
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            return
        try:
            proc.wait(timeout=wait_s)
            return
        except subprocess.TimeoutExpired:
            continue
