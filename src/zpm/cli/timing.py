"""``zpm timing``: compute time of the corrections against re-optimisation."""

from __future__ import annotations

from pathlib import Path

import click

from zpm.cli.common import check_intervals, load_scenario, output_dir, progress, solve
from zpm.cli.options import (
    DEFAULT_OUT_ROOT,
    SCENARIO_ARGUMENT,
    count_option,
    force_option,
    out_option,
    seed_option,
    update_interval_option,
)


@click.command("timing")
@SCENARIO_ARGUMENT
@out_option("Output directory. Default: zpm-out/<scenario>-timing.")
@count_option("--cases", "Perturbed measured states per update time.", default=5)
@seed_option()
@update_interval_option(
    "Seconds between the timed update times from t0 (> 0), or 'initial' (t0 only)."
)
@count_option(
    "--repeats",
    "Timings of each fast method per case (re-optimisation: once).",
    default=3,
    metavar="K",
)
@force_option("Overwrite an existing DIR/timing.json.")
def timing_cmd(
    scenario_ref: str,
    out: Path | None,
    cases: int,
    seed: int,
    update_interval: float | None,
    repeats: int,
    force: bool,
) -> None:
    """Compute time of the corrections against re-optimisation (docs/method.md §7.4).

    Solves the formulation-slack nominal of SCENARIO, then times on the same
    perturbed measured states, at every update time: NOC and MPC full
    corrections, their precomputed-gain (flight-software) updates, and a
    warm-started re-optimisation. Prints a table (median, mean, std/mean,
    p99, count, ratio of the medians to re-optimisation's) and writes
    DIR/timing.json: for each method mean_s, std_s, p99_s, median_s, count;
    ratio_to_reopt_median, gain_precompute, failures and the settings.
    Times are wall-clock on this machine.
    """
    from zpm.demo import TIMING_JSON
    from zpm.report import atomic_write_json
    from zpm.workflow import run_timing, timing_text

    s = load_scenario(scenario_ref)
    check_intervals(s, None, update_interval, guided=True)
    out_dir = out if out is not None else DEFAULT_OUT_ROOT / f"{s.name}-timing"
    path = out_dir / TIMING_JSON
    with output_dir(out_dir, [path], force):
        sol = solve(s, "slack", None)
        timing = run_timing(
            s,
            sol,
            cases=cases,
            seed=seed,
            update_interval=update_interval,
            repeats=repeats,
            log=progress,
        )
        atomic_write_json(path, timing)
    click.echo(timing_text(timing))
    click.echo(f"Timing: {path}")
