"""The ``zpm`` command: list scenarios, solve nominals, fly them, run the demo study.

Commands (``zpm COMMAND --help`` for every option)::

    zpm scenarios                      list the built-in scenarios
    zpm solve SCENARIO                 nominal optimal maneuver -> DIR/nominal.json + figures
    zpm simulate SCENARIO              fly a nominal in the plant -> DIR/simulation.json + figures
    zpm campaign SCENARIO --factor F   Monte Carlo robustness campaign -> DIR/campaign.json + figure
    zpm timing SCENARIO                correction vs re-optimisation compute time -> DIR/timing.json
    zpm study SCENARIO                 corrected robustness study -> DIR/study.json, report.html
    zpm demo                           both ISS scenarios, both formulations, flown, and the
                                       12A.1 reference campaigns -> report.md

SCENARIO is a built-in name (``zpm scenarios``) or a path to a scenario TOML
file.  Default output directories are under ``./zpm-out``:
``<scenario>-<formulation>`` for ``solve``, ``<scenario>-<formulation>-flight``
for ``simulate`` and ``<scenario>-campaign-<factor>`` for ``campaign``;
``demo`` writes the same layout under its ``--out``.

Existing results are never overwritten silently: a command refuses (exit 2)
when any file it would write exists, unless ``--force`` (``campaign`` also
takes ``--resume``, to continue the campaign stored there).  Files are
written atomically.

Exit status: 0 success (also for a flight that saturates — that is a result,
reported in ``simulation.json``); 1 the NLP solver did not converge (or the
plant integration failed); 2 bad input (scenario, option values, nominal
file, existing results).  Errors are one line on stderr, ``zpm: error: ...``;
progress messages go to stderr too, result paths to stdout.  Set
``ZPM_DEBUG=1`` to get the traceback of an unexpected internal error.

This package is the only part of zpm that knows about the command line: one module
per command, :mod:`zpm.cli.options` for the options they share and
:mod:`zpm.cli.common` for their errors and input checks.  The work itself is the
library's (:mod:`zpm.workflow`, :mod:`zpm.demo`, ...); its errors say what is wrong,
and the commands add the flag that fixes it.
"""

from __future__ import annotations

import contextlib
import logging
import os
import re
import sys
import warnings
from collections.abc import Iterator, Sequence
from typing import Any, NoReturn

import click

from zpm._version import __version__
from zpm.cli.campaign import campaign_cmd
from zpm.cli.common import EXIT_INPUT, EXIT_OK, EXIT_SOLVER, advised, error, one_line, progress
from zpm.cli.demo import demo_cmd
from zpm.cli.scenarios import scenarios_cmd
from zpm.cli.simulate import simulate_cmd
from zpm.cli.solve import solve_cmd
from zpm.cli.study import study_cmd
from zpm.cli.timing import timing_cmd
from zpm.scenario import ScenarioError

# The numerical stack (CasADi, SciPy integrators, Matplotlib) is imported inside the
# commands that need it, so that 'zpm scenarios', '--help' and input errors answer fast.

__all__ = ["EXIT_INPUT", "EXIT_OK", "EXIT_SOLVER", "cli", "main", "run"]


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="zpm")
def cli() -> None:
    """Zero-propellant maneuvers (ZPM) for CMG-controlled spacecraft.

    Design an optimal momentum-bounded reorientation (LGL pseudospectral
    NLP, IPOPT), fly it in a nonlinear plant with a PD attitude controller,
    and report. SCENARIO arguments are a built-in name (see 'zpm scenarios')
    or a path to a scenario TOML file.

    Exit status: 0 success, 1 solver failure, 2 bad input.
    """


for _command in (
    scenarios_cmd,
    solve_cmd,
    simulate_cmd,
    campaign_cmd,
    timing_cmd,
    study_cmd,
    demo_cmd,
):
    cli.add_command(_command)


def _os_message(err: OSError) -> str:
    what = err.strerror or str(err)
    return f"{err.filename}: {what}" if err.filename else what


# click >= 8.2 raises this for a bare group call; older versions print help and exit
_NO_ARGS_IS_HELP: type[click.ClickException] = getattr(
    click.exceptions, "NoArgsIsHelpError", type("_Never", (click.ClickException,), {})
)


# Warnings about the libraries' own future (deprecations) mean nothing to a user.
_SILENT_WARNINGS: tuple[type[Warning], ...] = (
    DeprecationWarning,
    PendingDeprecationWarning,
    FutureWarning,
)


def _show_warning(
    message: Warning | str,
    category: type[Warning],
    filename: str,
    lineno: int,
    file: Any = None,
    line: str | None = None,
) -> None:
    """``warnings.showwarning`` for the command: one ``zpm: warning: ...`` line, no source."""
    if issubclass(category, _SILENT_WARNINGS):
        return
    progress(f"warning: {one_line(message)} ({category.__name__})")


def run(argv: Sequence[str] | None = None) -> int:
    """Run the ``zpm`` command with ``argv`` (default ``sys.argv[1:]``); return the exit status.

    Every failure becomes one ``zpm: error: ...`` line on stderr and an exit
    status (1 solver failure, 2 bad input); never a traceback, unless
    ``ZPM_DEBUG`` is set for an unexpected internal error.  Library warnings
    (NumPy, SciPy, Matplotlib, ...) become one ``zpm: warning: ...`` line each;
    deprecation notices are dropped.
    """
    with warnings.catch_warnings(), _library_stderr(), _library_logging():
        warnings.showwarning = _show_warning
        return _run(argv)


class _OneLineLog(logging.Handler):
    """Library log records (e.g. Matplotlib's font warnings) as ``zpm: warning:`` lines."""

    def emit(self, record: logging.LogRecord) -> None:
        try:
            text = one_line(record.getMessage())
        except Exception:  # noqa: BLE001 - a malformed record must not break the command
            text = one_line(record.msg)
        # a library's own error record is a warning here: zpm's errors are its exceptions
        progress(f"warning: {text} ({record.name})")


@contextlib.contextmanager
def _library_logging() -> Iterator[None]:
    """Records that reach the root logger (no handler of their own) are zpm lines, not
    Python's bare last-resort output.
    """
    handler = _OneLineLog(logging.WARNING)
    root = logging.getLogger()
    root.addHandler(handler)
    try:
        yield
    finally:
        root.removeHandler(handler)


# CasADi writes its warnings to Python's sys.stderr as
# 'CasADi - <date> <time> WARNING("<message>") [<source>:<line>]'.
_CASADI_WARNING = re.compile(r'^CasADi - \S+ \S+ WARNING\("(?P<message>.*)"\) \[[^\]]*\]\s*$')


class _LibraryStderr:
    """sys.stderr for the command: CasADi's warning lines become one ``zpm: warning:`` line
    per distinct message; everything else passes through unchanged.
    """

    def __init__(self, stream: Any) -> None:
        self._stream = stream
        self._pending = ""
        self._seen: set[str] = set()

    def write(self, text: str) -> int:
        self._pending += text
        *lines, self._pending = self._pending.split("\n")
        for line in lines:
            self._emit(line + "\n")
        if self._pending and not self._pending.startswith("CasADi"):
            self._stream.write(self._pending)  # partial lines (progress bars) go at once
            self._pending = ""
        return len(text)

    def _emit(self, line: str) -> None:
        found = _CASADI_WARNING.match(line)
        if found is None:
            self._stream.write(line)
            return
        message = one_line(found.group("message"))
        if message not in self._seen:
            self._seen.add(message)
            self._stream.write(f"zpm: warning: {message} (CasADi)\n")

    def flush(self) -> None:
        if self._pending:
            self._emit(self._pending)
            self._pending = ""
        self._stream.flush()

    def __getattr__(self, name: str) -> Any:  # encoding, isatty, fileno, buffer, ...
        return getattr(self._stream, name)


@contextlib.contextmanager
def _library_stderr() -> Iterator[None]:
    original = sys.stderr
    wrapper = _LibraryStderr(original)
    sys.stderr = wrapper
    try:
        yield
    finally:
        with contextlib.suppress(Exception):
            wrapper.flush()
        sys.stderr = original


def _run(argv: Sequence[str] | None) -> int:
    try:
        rv = cli.main(
            args=list(argv) if argv is not None else None, prog_name="zpm", standalone_mode=False
        )
    except (click.exceptions.Abort, KeyboardInterrupt):
        error("interrupted")
        return 130
    except _NO_ARGS_IS_HELP as err:  # bare 'zpm': click shows the help text
        click.echo(err.format_message(), err=True)
        return EXIT_INPUT
    except click.ClickException as err:
        message = err.format_message()
        if isinstance(err, click.UsageError) and err.ctx is not None:
            message += f" (see '{err.ctx.command_path} --help')"
        error(message)
        return err.exit_code
    except ScenarioError as err:
        error(str(err))
        return EXIT_INPUT
    except OSError as err:
        error(_os_message(err))
        return EXIT_INPUT
    except ValueError as err:  # the library's bad-input errors, with the flag advice
        error(advised(err) or type(err).__name__)
        return EXIT_INPUT
    except RuntimeError as err:  # e.g. the plant integration failed; a ConvergenceError
        error(advised(err) or type(err).__name__)
        return EXIT_SOLVER
    except Exception as err:
        if os.environ.get("ZPM_DEBUG"):
            raise
        error(
            f"internal error: {type(err).__name__}: {err} "
            "(please report it; set ZPM_DEBUG=1 for the traceback)"
        )
        return EXIT_SOLVER
    return rv if isinstance(rv, int) else EXIT_OK


def main(argv: Sequence[str] | None = None) -> NoReturn:
    """Console entry point ``zpm``."""
    sys.exit(run(argv))
