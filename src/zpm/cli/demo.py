"""``zpm demo``: the demo study (zpm.demo.run_demo), with progress on stderr."""

from __future__ import annotations

from pathlib import Path

import click

from zpm.cli.common import progress
from zpm.cli.options import DEFAULT_OUT_ROOT, force_option, out_option


@click.command("demo")
@out_option(
    "Output directory: one sub-directory per nominal and per flight, and DIR/report.md.",
    default=DEFAULT_OUT_ROOT,
)
@force_option()
def demo_cmd(out: Path, force: bool) -> None:
    """Solve and fly both ISS scenarios and write a Markdown report.

    For each of iss-12a1-yaw90 and iss-13a1-recovery, formulations inequality and
    slack: DIR/<scenario>-<formulation>/ (as 'zpm solve') and
    DIR/<scenario>-<formulation>-flight/ (as 'zpm simulate'). For 12A.1
    also DIR/iss-12a1-yaw90-inequality-flight-90s/ (90-s commands) and
    DIR/iss-12a1-yaw90-inequality-flight-realtime/ (real-time test-case
    perturbation, open loop), and the docs/method.md §8 reference campaigns of the
    12A.1 inequality nominal, open loop, seed 0 (as 'zpm campaign'):
    DIR/iss-12a1-yaw90-campaign-attitude/ (±4 deg per axis),
    -campaign-rate/ (±7 mdeg/s), -campaign-momentum/ (±3000 ft*lbf*s), 250
    samples each, and -campaign-window/ (500 samples over the scenario's
    window ranges). The docs/method.md §9.1 real-time case flown open loop and with
    NOC, MPC and re-optimisation updates (every 1000 s and at t0 only):
    DIR/iss-12a1-yaw90-realtime/ (realtime.json, guidance figures); the
    correction timing DIR/iss-12a1-yaw90-timing/timing.json; a reduced
    corrected study of both scenarios (60 samples, 120 per window):
    DIR/<scenario>-study/ (study.json, report.html) and DIR/studies.html.
    Then DIR/report.md with the summary tables and figures. Takes about
    100 s.
    """
    from zpm.demo import run_demo

    result = run_demo(out, force=force, progress=progress)
    for name, report in result.studies:
        click.echo(f"Study report ({name}): {report}")
    click.echo(f"Studies index: {result.studies_index}")
    click.echo(f"Report: {result.report}")
