"""``zpm simulate``: fly a nominal in the nonlinear plant, open loop or guided."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import click

from zpm import modes
from zpm.cli.common import (
    check_guided_nominal,
    check_intervals,
    check_perturbation,
    default_dir,
    fly,
    fly_guided,
    guided_formulation,
    input_errors,
    load_nominal,
    load_scenario,
    mpc_weights,
    noise_model,
    output_dir,
    progress,
    solve,
)
from zpm.cli.options import (
    COMMAND_INTERVAL_OPTION,
    ORDER_HELP,
    SCENARIO_ARGUMENT,
    VECTOR3,
    collected,
    force_option,
    formulation_option,
    guidance_option,
    mpc_weight_option,
    noise_option,
    order_option,
    out_option,
    update_interval_option,
)

if TYPE_CHECKING:
    from zpm.command_table import CommandTable
    from zpm.control import Commands
    from zpm.nominal import Solution
    from zpm.options import GuidanceOptions
    from zpm.plant.perturbation import Perturbation
    from zpm.scenario import Scenario


def simulate_guidance(
    guidance: str,
    update_interval: float | None,
    mpc_q: tuple[float, ...] | None,
    mpc_r: tuple[float, ...] | None,
    solver: str,
    noise_items: tuple[tuple[str, float], ...],
) -> GuidanceOptions:
    """The guidance flags as one :class:`~zpm.options.GuidanceOptions`; exit 2 naming a
    bad flag (weights or ``--solver`` without their laws, ``--noise`` open loop).
    """
    from zpm.options import GuidanceOptions
    from zpm.validation import ValidationError, check_solver

    q, r = mpc_weights(guidance, mpc_q, mpc_r)
    try:
        check_solver(solver, guidance)
    except ValidationError as err:
        raise click.UsageError("--solver applies only with the linear laws (noc, mpc)") from err
    sensors = noise_model(noise_items, modes.get(guidance).corrects)
    noise = None if sensors is None else sensors.as_dict()
    with input_errors(ValidationError):
        return GuidanceOptions(guidance, update_interval, q, r, solver, noise)


def perturbation_of(
    perturb_attitude: tuple[float, float, float] | None,
    perturb_rate: tuple[float, float, float] | None,
    perturb_momentum: tuple[float, float, float] | None,
) -> Perturbation:
    """The ``--perturb-*`` flags as one :class:`~zpm.plant.perturbation.Perturbation`."""
    from zpm.plant.perturbation import Perturbation

    return Perturbation(
        attitude_deg=perturb_attitude or (0.0, 0.0, 0.0),
        rate_mdeg_s=perturb_rate or (0.0, 0.0, 0.0),
        momentum=perturb_momentum or (0.0, 0.0, 0.0),
    )


@click.command("simulate")
@SCENARIO_ARGUMENT
@click.option(
    "--nominal",
    "nominal_path",
    type=click.Path(path_type=Path),
    metavar="DIR",
    help="Fly the nominal in DIR/nominal.json (or this .json file) written by 'zpm solve' "
    "for the same scenario. Default: solve the nominal first (not saved).",
)
@click.option(
    "--commands",
    "commands_path",
    type=click.Path(path_type=Path, dir_okay=False),
    metavar="FILE",
    help="Fly this command table open loop instead of the nominal's own commands: a "
    "commands.csv or commands.json (by extension) as 'zpm solve' writes, or one written "
    "by hand or by another tool (format: docs/commands.md). The nominal (--nominal, or "
    "solved) stays the reference of the figures and of simulation.json. A bad table "
    "exits 2 naming the row. Not with --guidance or --command-interval.",
)
@formulation_option(
    "Formulation of the nominal to solve (default inequality; slack with --guidance other than "
    "open); with --nominal it must match."
)
@order_option(ORDER_HELP + " Only when solving (not with --nominal).")
@click.option(
    "--perturb-attitude",
    type=VECTOR3,
    metavar="R,P,Y",
    help="Initial attitude perturbation (roll, pitch, yaw) in deg, added to the initial "
    "Euler angles (YPR).",
)
@click.option(
    "--perturb-rate",
    type=VECTOR3,
    metavar="X,Y,Z",
    help="Initial body-rate perturbation per body axis, in mdeg/s.",
)
@click.option(
    "--perturb-momentum",
    type=VECTOR3,
    metavar="X,Y,Z",
    help="Initial CMG momentum perturbation per body axis, in the scenario's momentum "
    "unit (ISS: ft*lbf*s).",
)
@COMMAND_INTERVAL_OPTION
@guidance_option()
@update_interval_option()
@mpc_weight_option(
    "--mpc-q",
    "MPC state weight Q on the scaled reduced variables: one number (times I) or 10 "
    "diagonal weights [dω, dh, dθ, da], >= 0. Default 0. Only with --guidance mpc.",
)
@mpc_weight_option(
    "--mpc-r",
    "MPC control weight R on the scaled reduced controls: one number (times I) or 4 "
    "diagonal weights, > 0. Default I. Only with --guidance mpc.",
)
@click.option(
    "--solver",
    type=click.Choice(("fast", "reference")),
    default="fast",
    show_default=True,
    help="TPBVP solver of the NOC/MPC corrections: fast (segmented LGL, real time) or "
    "reference (one LGL segment, least squares).",
)
@noise_option(
    "Sensor noise of a guided flight (repeatable; docs/method.md §12): the guidance "
    "sees navigated measurements, the plant keeps the true state. Keys: attitude_deg (star "
    "tracker, deg per axis), rate_mdeg_s (gyro white noise, mdeg/s), gyro_bias_mdeg_s "
    "(constant gyro bias drawn once, mdeg/s), momentum (CMG telemetry, momentum unit), "
    "rate_hz (measurements per second, default 1). Default: perfect sensors."
)
@out_option(
    "Output directory (may be the nominal's). Default: "
    "zpm-out/<scenario>-<formulation>-flight (with guidance: ...-flight-<guidance>)."
)
@force_option()
@collected("perturbation", perturbation_of, "perturb_attitude", "perturb_rate", "perturb_momentum")
@collected(
    "guidance",
    simulate_guidance,
    "guidance",
    "update_interval",
    "mpc_q",
    "mpc_r",
    "solver",
    "noise_items",
)
# 10 parameters: click passes one per option; the perturbation and the guidance arrive
# already collected into one object each (the flags above).
def simulate_cmd(
    scenario_ref: str,
    nominal_path: Path | None,
    commands_path: Path | None,
    formulation: str | None,
    order: int | None,
    perturbation: Perturbation,
    command_interval: float | None,
    guidance: GuidanceOptions,
    out: Path | None,
    force: bool,
) -> None:
    """Fly the nominal maneuver of SCENARIO open loop in the nonlinear plant.

    PD controller on zero-order-held nominal commands, CMG saturation at
    h_sat. Writes DIR/simulation.json (peak_momentum, peak_momentum_pct,
    saturated, saturation_time_s, attitude_error_deg, rate_error_mdeg_s,
    momentum_error, units, the perturbation, command interval, scenario,
    and the flown history) and the figures DIR/flight-euler.png,
    DIR/flight-rates.png, DIR/flight-momentum.png (flown vs optimised)
    and DIR/flight-commands.png (the commands as steps over the flown
    attitude and rate; open loop only). A saturated flight is a result,
    not an error: exit status 0.

    \b
    With --commands FILE the flight flies that table (docs/commands.md):
    columns time [s]; q0..q3 (body relative to LVLH, scalar first, norm
    within 1e-6 of 1) and/or roll, pitch, yaw [deg] (YPR; both must agree
    to 1e-6 deg); wx, wy, wz, the commanded rate [mdeg/s, deg/s or rad/s];
    hx, hy, hz, the expected momentum (optional). Each command holds until
    the next. The first time must be the scenario's t0, times strictly
    increasing and before tf, every value finite, at most 1,000,000 rows.
    simulation.json then also holds commands (source, rows, interval_s).

    \b
    With --guidance noc|mpc|reopt the flight is closed loop (docs/method.md §7.4): at
    every update the remaining commands are replaced by those of a correction
    computed from the measured state. simulation.json then also holds
    guidance, update_interval_s, update_times_s, updates_failed and
    correction_compute_time (mean_s, std_s, p99_s, median_s, count), and
    the figures DIR/guidance-variations.png (δθ, δω, δh about the nominal)
    and DIR/guidance-momentum.png (|h| guided vs the open-loop flight from
    the same start, with h_max and h_sat) are written too. With --noise the
    guidance flies on sensors (docs/method.md §12.4); simulation.json then also
    holds sensors, navigation and each update's estimate with its std.
    """  # noqa: D301 -- click's \b (a backspace) keeps a paragraph unwrapped
    from zpm.report import FlightProvenance, flight_paths, write_flight
    from zpm.report.command_figures import COMMAND_FIGURE, command_figure

    s = load_scenario(scenario_ref)
    mode = guidance.mode
    solve_form = guided_formulation(mode, formulation)  # exit 2: zpm with guidance
    table = _read_table(commands_path, s, mode, command_interval)
    sol: Solution | None = None
    source = ""
    if nominal_path is not None:
        if order is not None:
            raise click.UsageError("--order applies only when solving; drop it with --nominal")
        sol, file = load_nominal(nominal_path, s, formulation)
        check_guided_nominal(mode, sol, file)
        source = str(file)
    form = sol.formulation if sol is not None else (solve_form or "inequality")
    guided = modes.get(mode).corrects
    check_intervals(s, command_interval, guidance.update_interval, guided=guided)
    check_perturbation(s, perturbation)
    suffix = f"-flight-{mode}" if guided else "-flight"
    out_dir = out if out is not None else default_dir(s, form, suffix)
    planned = flight_paths(out_dir, guided=guided) + ([] if guided else [out_dir / COMMAND_FIGURE])
    with output_dir(out_dir, planned, force):
        if sol is None:
            sol = solve(s, form, order)
            source = f"solved by this run (formulation {form}, N = {sol.order}; not saved)"
        else:
            progress(f"nominal: {source} ({sol.formulation}, N = {sol.order})")
        if table is None:
            open_loop, x0 = fly(
                s, sol, perturbation, command_interval, step="open loop: " if guided else ""
            )
        else:
            open_loop, x0 = _fly_table(s, table, perturbation)
        flight = None
        result = open_loop
        if guided:
            flight = fly_guided(s, sol, x0, guidance, command_interval)
            result = flight.flight
        figure = None
        if not guided:
            flown = table.commands() if table is not None else _nominal_commands(s, sol, result)
            figure = command_figure(
                flown,
                result,
                out_dir,
                title=f"{s.name}: commands as flown, open loop",
                time_unit=s.units.time,
            )
        try:
            files = write_flight(
                out_dir,
                s,
                sol,
                flight if flight is not None else result,
                FlightProvenance(perturbation, source, x0, commands=_table_info(table, s)),
                open_loop=open_loop if guided else None,
            )
        except BaseException:
            if figure is not None:
                figure.unlink(missing_ok=True)  # the result set is whole or absent
            raise
    click.echo(f"Simulation: {files.json}")


def _read_table(
    path: Path | None, s: Scenario, guidance: str, command_interval: float | None
) -> CommandTable | None:
    """The checked table of --commands (exit 2 naming the row), or None without it."""
    from zpm.command_reading import read_table
    from zpm.command_table import CommandTableError

    if path is None:
        return None
    if guidance != "open":
        raise click.UsageError("--commands flies a table open loop; drop --guidance or --commands")
    if command_interval is not None:
        raise click.UsageError(
            "--commands: the table's times set the command spacing; drop --command-interval"
        )
    with input_errors(CommandTableError):
        return read_table(path, s)


def _fly_table(s: Scenario, table: CommandTable, perturbation: Perturbation) -> tuple[Any, Any]:
    """Fly the --commands table from the perturbed initial state, with progress lines."""
    from zpm.command_table import fly_table
    from zpm.workflow import flown_text

    progress(
        f"flying {s.name}: {len(table)} commands from {table.source}, perturbation: "
        f"{perturbation.describe(s.units.momentum)}"
    )
    x0 = perturbation.initial_state(s.initial.vector())
    result = fly_table(s, table, x0=None if perturbation.is_zero else x0)
    progress(f"  {flown_text(s, result)}")
    return result, x0


def _nominal_commands(s: Scenario, sol: Solution, result: Any) -> Commands:
    """The commands an open-loop flight of the nominal flew (its command interval)."""
    from zpm.command_table import nominal_table

    return nominal_table(sol, s, float(result.command_interval)).commands()


def _table_info(table: CommandTable | None, s: Scenario) -> dict[str, Any] | None:
    if table is None:
        return None
    return {"source": table.source, "rows": len(table), "interval_s": table.uniform_interval()}
