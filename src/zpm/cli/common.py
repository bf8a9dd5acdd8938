"""What the ``zpm`` commands share: their errors, progress lines and input checks.

The library raises its own errors with plain messages and, where the command line has
its own fix, a machine-readable ``reason`` (:mod:`zpm.errors`); :func:`advised` adds
the flag advice for that reason, so that every error is one line naming the field and
the fix.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import click

from zpm import errors, modes, scenario
from zpm.scenario import Scenario, ScenarioError

if TYPE_CHECKING:
    from zpm.nominal import Solution
    from zpm.options import ExecutorOptions, GuidanceOptions
    from zpm.plant.perturbation import Perturbation
    from zpm.plant.single import SimulationResult

EXIT_OK = 0
EXIT_SOLVER = 1
EXIT_INPUT = 2

# The flag advice the command line adds to a library error, by its reason.
ADVICE = {
    errors.ANOTHER_OUT: "; choose another --out",
    errors.EXISTS: "; pass --force to overwrite, or choose another --out",
    errors.STORE_EXISTS: "; pass --resume to continue it or choose another --out",
    errors.SETTINGS_DIFFER: " or choose another --out",
    errors.RESUME: "; rerun with --resume",
    errors.CLUSTER_BACK: ": rerun with --resume once the cluster is back",
    errors.FORCE: ", or pass --force to run it anyway",
    errors.SCHEDULER_NEEDS_DASK: "; pass --executor dask or omit --scheduler",
    errors.WORKERS_WITH_SCHEDULER: "; omit --workers with --scheduler",
    errors.LOCAL_CLUSTER: " or omit --scheduler for a local cluster",
    errors.EXECUTOR_LOCAL: "; use --executor local",
    errors.RESOLVE: "; re-run 'zpm solve'",
    errors.STALE: ": re-run 'zpm solve'",
    errors.OTHER_SCENARIO: " or re-run 'zpm solve'",
    errors.SOLVE_FIRST: "; run 'zpm solve' first",
    errors.COMMAND_DESIGN: "; fly its table with 'zpm simulate SCENARIO --commands "
    "DIR/commands.csv'",
    errors.FOREIGN_STORE: (
        "; --force will not delete it: remove it yourself or choose another --out"
    ),
}


class InputError(click.ClickException):
    """Bad input (exit 2): scenario, nominal file, output directory."""

    exit_code = EXIT_INPUT


class SolverFailure(click.ClickException):
    """The NLP solver did not converge (exit 1)."""

    exit_code = EXIT_SOLVER


def one_line(text: object) -> str:
    """``text`` on one line, its whitespace runs collapsed to single spaces."""
    return " ".join(str(text).split())


def advised(err: BaseException) -> str:
    """``err``'s message with the command line's advice for its ``reason``, if any."""
    reason = err.reason if isinstance(err, errors.ReasonedError) else None
    return str(err) + ADVICE.get(reason, "") if reason is not None else str(err)


def error(message: str) -> None:
    """Print ``message`` on stderr as one ``zpm: error:`` line."""
    click.echo(f"zpm: error: {one_line(message)}", err=True)


def progress(message: str) -> None:
    """One progress line on stderr (the ``progress`` of :mod:`zpm.workflow` and the demo)."""
    click.echo(f"zpm: {message}", err=True)


@contextlib.contextmanager
def input_errors(*types: type[Exception]) -> Iterator[None]:
    """Library errors of ``types`` as :class:`InputError` (exit 2) with the flag advice."""
    try:
        yield
    except types as err:
        raise InputError(advised(err)) from err


def load_scenario(ref: str) -> Scenario:
    """The scenario ``ref`` (a file or a bundled name); a bad one is an :class:`InputError`."""
    try:
        return scenario.load(ref)
    except ScenarioError as err:
        raise InputError(str(err)) from err


def refuse_existing(paths: Sequence[Path], force: bool) -> None:
    """Refuse to overwrite ``paths`` unless ``force`` (an :class:`InputError`)."""
    from zpm.outputs import OutputError
    from zpm.outputs import refuse_existing as refuse

    with input_errors(OutputError):
        refuse(paths, force)


@contextlib.contextmanager
def output_dir(out_dir: Path, planned: Sequence[Path], force: bool) -> Iterator[Path]:
    """:func:`zpm.outputs.output_dir` with its errors as :class:`InputError` (exit 2)."""
    from zpm.locking import OutputLockedError
    from zpm.outputs import OutputError
    from zpm.outputs import output_dir as library_output_dir

    with (
        input_errors(OutputError, OutputLockedError),
        library_output_dir(out_dir, planned, force) as d,
    ):
        yield d


def executor_options(**given: Any) -> ExecutorOptions:
    """The :class:`~zpm.options.ExecutorOptions` of a command's options (exit 2 naming
    the field, with the flag advice).
    """
    from zpm.options import ExecutorOptions
    from zpm.validation import ValidationError

    with input_errors(ValidationError):
        return ExecutorOptions(**given)


def guidance_options(
    guidance: str | None = None,
    update_interval: float | None = modes.DEFAULT_UPDATE_INTERVAL_S,
    noise_items: tuple[tuple[str, float], ...] = (),
) -> GuidanceOptions:
    """The :class:`~zpm.options.GuidanceOptions` of ``--guidance``, ``--update-interval``
    and ``--noise`` (exit 2 naming the field).  Without ``--guidance`` (a study: every
    mode) the noise is for the guided modes.
    """
    from zpm.options import GuidanceOptions
    from zpm.validation import ValidationError

    mode = modes.OPEN if guidance is None else guidance
    sensors = noise_model(noise_items, guidance is None or modes.get(mode).corrects)
    noise = None if sensors is None else sensors.as_dict()
    with input_errors(ValidationError):
        return GuidanceOptions(mode, update_interval, noise=noise)


def check_intervals(
    s: Scenario, command_interval: float | None, update_interval: float | None, guided: bool
) -> None:
    """The command interval, and with ``guided`` the update interval on its grid (the
    guidance's :meth:`~zpm.options.GuidanceOptions.check_for`), before any work; exit 2.
    """
    from zpm.options import GuidanceOptions
    from zpm.validation import ValidationError, check_command_interval

    with input_errors(ValidationError):
        interval = check_command_interval(
            s.command_interval if command_interval is None else command_interval, s.duration
        )
        if guided:
            GuidanceOptions(update_interval=update_interval).check_for(interval, s.duration)


def check_step(s: Scenario, step_s: float | None) -> None:
    """Check ``--step`` (s) against ``s``'s duration (an :class:`InputError`); ``None``: no step."""
    from zpm.validation import ValidationError, check_step

    if step_s is not None:
        with input_errors(ValidationError):
            check_step(step_s, s.duration)


def check_perturbation(s: Scenario, perturbation: Perturbation) -> None:
    """Check ``perturbation`` is within a flyable scale for ``s`` (an :class:`InputError`)."""
    from zpm.validation import ValidationError, check_perturbation

    with input_errors(ValidationError):
        check_perturbation(
            perturbation.attitude_deg,
            perturbation.rate_mdeg_s,
            perturbation.momentum,
            s.h_sat,
            s.inertia,
        )


def solve(s: Scenario, formulation: str, order: int | None, step: str = "") -> Solution:
    """:func:`zpm.workflow.solve_nominal` with progress on stderr; exit 1 if it fails."""
    from zpm.workflow import SolveFailure, solve_nominal

    try:
        return solve_nominal(s, formulation, order, log=progress, step=step)
    except SolveFailure as err:
        raise SolverFailure(str(err)) from err


def fly(
    s: Scenario,
    sol: Solution,
    perturbation: Perturbation,
    command_interval: float | None,
    step: str = "",
) -> tuple[SimulationResult, Any]:
    """Fly ``sol`` open loop from the perturbed state, progress on stderr; ``(result, x0)``."""
    from zpm.workflow import fly_nominal

    return fly_nominal(s, sol, perturbation, command_interval, log=progress, step=step)


def fly_guided(
    s: Scenario, sol: Solution, x0: Any, guidance: GuidanceOptions, command_interval: float | None
) -> Any:
    """:func:`zpm.workflow.fly_with_guidance` with progress on stderr; exit 2 on a bad law."""
    from zpm.correction.laws import CorrectionError
    from zpm.validation import ValidationError
    from zpm.workflow import fly_with_guidance

    with input_errors(CorrectionError, ValidationError):
        return fly_with_guidance(s, sol, x0, guidance, command_interval, log=progress)


def load_nominal(path: Path, s: Scenario, formulation: str | None) -> tuple[Solution, Path]:
    """:func:`zpm.nominal.check.load_nominal`, and ``--formulation`` must match it."""
    from zpm.nominal.check import load_nominal as load
    from zpm.nominal.solution import NominalError

    with input_errors(NominalError):
        sol, file = load(path, s)
    if formulation is not None and formulation != sol.formulation:
        raise InputError(
            f"{file}: nominal has formulation {sol.formulation!r}, but --formulation "
            f"{formulation} was given; drop --formulation or use a matching nominal"
        )
    return sol, file


def default_dir(s: Scenario, formulation: str, suffix: str = "") -> Path:
    """The default output directory of ``s`` solved with ``formulation``, with ``suffix``."""
    from zpm.cli.options import DEFAULT_OUT_ROOT

    return DEFAULT_OUT_ROOT / f"{s.name}-{formulation}{suffix}"


def guided_formulation(guidance: str, formulation: str | None) -> str | None:
    """The formulation to solve: slack by default with guidance; refuse Z with guidance."""
    if not modes.get(guidance).needs_slack:
        return formulation
    if formulation is not None and formulation != "slack":
        raise InputError(
            f"--guidance {guidance} needs a formulation-slack nominal (the corrections use "
            "its slack state and costates); pass --formulation slack or omit --formulation"
        )
    return "slack"


def check_guided_nominal(guidance: str, sol: Solution, file: Path) -> None:
    """Refuse (an :class:`InputError`) a nominal whose formulation ``guidance`` cannot fly."""
    if modes.get(guidance).needs_slack and sol.formulation != "slack":
        raise InputError(
            f"{file}: nominal has formulation {sol.formulation!r}, but --guidance {guidance} "
            "needs a formulation-slack nominal; solve one with 'zpm solve SCENARIO "
            "--formulation slack' or omit --nominal"
        )


def mpc_weights(
    guidance: str, q: tuple[float, ...] | None, r: tuple[float, ...] | None
) -> tuple[Any, Any]:
    """--mpc-q / --mpc-r as matrices (zpm.correction.laws.weight_matrices); exit 2."""
    from zpm.correction.laws import CorrectionError, WeightCountError, weight_matrices
    from zpm.validation import ValidationError, check_weights_apply

    if q is None and r is None:
        return None, None
    try:
        qm, rm = weight_matrices(q, r)
    except WeightCountError as err:
        raise InputError(
            f"--mpc-{err.name}: expected one number or {err.size} comma-separated diagonal "
            f"weights, got {err.count}"
        ) from err
    except CorrectionError as err:
        raise InputError(str(err)) from err
    try:
        check_weights_apply(guidance, qm, rm)
    except ValidationError as err:
        raise click.UsageError(
            "--mpc-q and --mpc-r apply only with --guidance mpc or mpc-thesis"
        ) from err
    return qm, rm


def noise_model(items: tuple[tuple[str, float], ...], guided: bool) -> Any:
    """``--noise`` pairs as a :class:`zpm.sensors.SensorModel` (``None``: none given);
    exit 2 with one line naming a bad key, or ``--noise`` without guidance.
    """
    from zpm.sensors import SensorError, SensorModel

    if not items:
        return None
    if not guided:
        raise click.UsageError(
            "--noise applies only to a guided flight (--guidance other than open): open "
            "loop flies the nominal commands and measures nothing"
        )
    try:
        return SensorModel.from_items(items)
    except SensorError as err:
        raise click.UsageError(f"--{err}") from None
