"""``zpm solve``: the nominal optimal maneuver of a scenario."""

from __future__ import annotations

from pathlib import Path

import click

from zpm.cli.common import default_dir, load_scenario, output_dir, solve
from zpm.cli.options import (
    SCENARIO_ARGUMENT,
    force_option,
    formulation_option,
    order_option,
    out_option,
)


@click.command("solve")
@SCENARIO_ARGUMENT
@formulation_option(
    "inequality: formulation Z, |h| <= h_max at the nodes; slack: formulation S (slack state).",
    default="inequality",
)
@order_option()
@out_option("Output directory. Default: zpm-out/<scenario>-<formulation>.")
@force_option()
def solve_cmd(
    scenario_ref: str, formulation: str, order: int | None, out: Path | None, force: bool
) -> None:
    """Solve the nominal optimal maneuver of SCENARIO.

    Writes DIR/nominal.json (summary: status, formulation, nodes (N+1),
    order (N), cost, peak_momentum, solve_time_s, iterations, units; and the
    node data: times, states, controls, costates, multipliers), the
    figures DIR/euler.png, DIR/rates.png, DIR/momentum.png, and the command
    table the nominal is flown with, DIR/commands.csv and DIR/commands.json
    (time, quaternion, Euler angles, commanded rate, expected momentum at
    each command time, at the scenario's command interval; docs/commands.md).
    """
    from zpm.report import nominal_paths, write_nominal

    s = load_scenario(scenario_ref)
    out_dir = out if out is not None else default_dir(s, formulation)
    with output_dir(out_dir, nominal_paths(out_dir), force):
        sol = solve(s, formulation, order)
        files = write_nominal(out_dir, s, sol)
    click.echo(f"Nominal: {files.json}")
