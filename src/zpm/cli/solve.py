"""``zpm solve``: the nominal optimal maneuver of a scenario."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import click

from zpm.cli.common import (
    SolverFailure,
    default_dir,
    input_errors,
    load_scenario,
    output_dir,
    progress,
    solve,
)
from zpm.cli.options import (
    ORDER_HELP,
    SCENARIO_ARGUMENT,
    Formulation,
    force_option,
    order_option,
    out_option,
)

if TYPE_CHECKING:
    from zpm.nominal import Solution
    from zpm.scenario import Scenario

#: The command-level design (docs/method.md §13), a formulation of ``zpm solve`` only.
COMMANDS = "commands"


class SolveFormulation(Formulation):
    """The torque-level formulations and ``commands``."""

    def __init__(self) -> None:
        super().__init__()
        self.choices = (*self.choices, COMMANDS)


@click.command("solve")
@SCENARIO_ARGUMENT
@click.option(
    "--formulation",
    type=SolveFormulation(),
    default="inequality",
    show_default=True,
    help="inequality: formulation Z, |h| <= h_max at the nodes; slack: formulation S (slack "
    "state); commands: the command-level design, the PD loop inside the dynamics, one "
    "held rate command per command interval (docs/method.md §13).",
)
@order_option(
    ORDER_HELP + " With --formulation commands: the LGL order of each command's segment "
    "(default 4 for holds longer than 30 s, else 2)."
)
@click.option(
    "--command-interval",
    type=click.FloatRange(min=0.0, min_open=True),
    metavar="S",
    help="With --formulation commands: the hold of the designed commands, s (> 0). "
    "Default: the scenario's controller.command_interval. The command table is written "
    "at this interval.",
)
@out_option("Output directory. Default: zpm-out/<scenario>-<formulation>.")
@force_option()
def solve_cmd(
    scenario_ref: str,
    formulation: str,
    order: int | None,
    command_interval: float | None,
    out: Path | None,
    force: bool,
) -> None:
    """Solve the nominal optimal maneuver of SCENARIO.

    Writes DIR/nominal.json (summary: status, formulation, nodes (N+1),
    order (N), cost, peak_momentum, solve_time_s, iterations, units; and the
    node data: times, states, controls, costates, multipliers), the
    figures DIR/euler.png, DIR/rates.png, DIR/momentum.png, and the command
    table the nominal is flown with, DIR/commands.csv and DIR/commands.json
    (time, quaternion, Euler angles, commanded rate, expected momentum at
    each command time, at the scenario's command interval; docs/commands.md).
    With --formulation commands the table holds the designed commands; fly it
    with 'zpm simulate SCENARIO --commands DIR/commands.csv'.
    """
    from zpm.report import nominal_paths, write_nominal

    s = load_scenario(scenario_ref)
    if command_interval is not None and formulation != COMMANDS:
        raise click.UsageError("--command-interval applies only with --formulation commands")
    out_dir = out if out is not None else default_dir(s, formulation)
    with output_dir(out_dir, nominal_paths(out_dir), force):
        if formulation == COMMANDS:
            s, sol = _design(s, order, command_interval)
        else:
            sol = solve(s, formulation, order)
        files = write_nominal(out_dir, s, sol)
    click.echo(f"Nominal: {files.json}")


def _design(s: Scenario, order: int | None, interval: float | None) -> tuple[Scenario, Solution]:
    """The command design of ``s`` (progress on stderr) and ``s`` at its command interval."""
    import dataclasses

    from zpm import nominal
    from zpm.nominal import ConvergenceError
    from zpm.nominal.commands import check_arguments
    from zpm.validation import ValidationError

    with input_errors(ValidationError):
        _, dt, n, _ = check_arguments(s, interval, order, None)
    s = dataclasses.replace(s, command_interval=dt)
    progress(f"solving {s.name}: formulation commands, {dt:g}-{s.units.time} commands, "
             f"one LGL segment of order {n} per command")  # fmt: skip
    try:
        sol: Any = nominal.solve(s, "commands", order=n, command_interval=dt)
    except ConvergenceError as err:
        raise SolverFailure(f"{s.name}: command design did not converge: {err}") from err
    progress(
        f"  {sol.status} in {sol.iterations} iterations, {sol.solve_time_s:.2f} s; "
        f"effort {sol.effort:.6g}; peak |h| {sol.momentum_norm.max():,.0f} at nodes "
        f"(h_max {s.h_max:,.0f} {s.units.momentum})"
    )
    return s, sol
