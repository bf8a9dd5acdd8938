"""``zpm campaign``: a Monte Carlo robustness campaign of a scenario's nominal."""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import click

from zpm import modes
from zpm.campaign.perturbations import FACTORS, CampaignError
from zpm.cli.common import (
    InputError,
    check_guided_nominal,
    check_intervals,
    check_step,
    executor_options,
    guidance_options,
    guided_formulation,
    input_errors,
    load_nominal,
    load_scenario,
    output_dir,
    progress,
    refuse_existing,
    solve,
)
from zpm.cli.options import (
    COMMAND_INTERVAL_OPTION,
    DEFAULT_OUT_ROOT,
    GUIDANCE_HELP,
    POSITIVE_SECONDS,
    RANGE_ITEM,
    SCENARIO_ARGUMENT,
    collected,
    count_option,
    executor_option,
    force_option,
    formulation_option,
    guidance_option,
    noise_option,
    nominal_option,
    order_option,
    out_option,
    resume_option,
    samples_option,
    seed_option,
    update_interval_option,
    workers_option,
)

if TYPE_CHECKING:
    from zpm.nominal import Solution
    from zpm.options import ExecutorOptions, GuidanceOptions
    from zpm.workflow import CampaignRequest


def campaign_ranges(factor: str, items: Sequence[tuple[str, float]]) -> dict[str, float]:
    """``--range`` items as a dict (each key once), checked against ``factor`` by the
    library (zpm.campaign.perturbations.validate_ranges); exit 2 on a bad one.
    """
    from zpm.campaign.perturbations import validate_ranges

    ranges: dict[str, float] = {}
    for key, value in items:
        if key in ranges:
            raise InputError(f"range: {key} given twice; pass each --range key once")
        ranges[key] = value
    with input_errors(CampaignError):
        validate_ranges(factor, ranges)
    return ranges


def _refuse_existing_campaign(out_dir: Path, resume: bool, force: bool) -> None:
    """Without --resume or --force, a directory holding campaign outputs is refused."""
    from zpm.campaign.replacement import check_store_is_ours
    from zpm.report import campaign_paths

    store = out_dir / "store"
    if force and os.path.lexists(store):
        check_store_is_ours(store)  # before any work: --force would refuse it later
    if resume or force:
        return
    if os.path.lexists(store):
        raise InputError(
            f"{store} already holds a campaign store; pass --resume to continue it, --force "
            "to replace it, or choose another --out"
        )
    refuse_existing(campaign_paths(out_dir), force=False)


def campaign_request(**given: Any) -> CampaignRequest:
    """The :class:`~zpm.workflow.CampaignRequest` of the command's options (``--factor``,
    ``--samples``, ``--seed``, ``--range``, ``--command-interval``, ``--step``,
    ``--resume``, ``--force``, ``--oracle``); exit 2 on a bad one.
    """
    from zpm.options import check_sample_count
    from zpm.workflow import CampaignRequest

    if given["resume"] and given["force"]:
        raise click.UsageError(
            "--resume continues the stored campaign, --force replaces it; pass only one"
        )
    with input_errors(CampaignError):
        check_sample_count(given["samples"])
    factor = given["factor"]
    return CampaignRequest(
        factor=factor,
        samples=given["samples"],
        seed=given["seed"],
        ranges=campaign_ranges(factor, given["range_items"]),
        command_interval=given["command_interval"],
        step_s=given["step_s"],
        resume=given["resume"],
        replace=given["force"],
        oracle=given["oracle"],
    )


@click.command("campaign")
@SCENARIO_ARGUMENT
@click.option(
    "--factor",
    type=click.Choice(FACTORS),
    required=True,
    help="What to perturb: attitude (initial Euler angles), rate (initial body rate), "
    "momentum (initial CMG momentum), window (attitude and rate together: uncertainty "
    "window), inertia (plant inertia error), bias (constant disturbance torque).",
)
@samples_option("Number of samples (indices 0 .. N-1).", value_type=int)
@seed_option(
    "Seed; sample i is drawn from (scenario, factor, seed, i) alone, so every run is reproducible."
)
@click.option(
    "--range",
    "range_items",
    type=RANGE_ITEM,
    multiple=True,
    metavar="KEY=VALUE",
    help="Range of the draws (repeatable): a half-width per axis, or for the window factor "
    "the largest error magnitude. Keys: attitude_deg (deg; factors attitude, window), "
    "rate_mdeg_s (mdeg/s; rate, window), momentum (scenario momentum unit, ISS ft*lbf*s; "
    "momentum), inertia_frac (fraction of each inertia element; inertia), bias_torque "
    "(scenario torque unit, ISS ft*lbf; bias). Default: the scenario's [campaign] ranges "
    "(docs/method.md §8 references: attitude_deg=4, rate_mdeg_s=7, momentum=3000).",
)
@nominal_option(
    "Fly the nominal in DIR/nominal.json (or this .json file) written by 'zpm solve' for "
    "the same scenario, verified on load. Default: solve the nominal first (not saved)."
)
@formulation_option(
    "Formulation of the nominal flown (solved by this run, not saved; with --nominal it "
    "must match). Default: slack, the nominal every guided mode flies, so open loop and "
    "the guided modes are compared on the same nominal."
)
@guidance_option(
    GUIDANCE_HELP + " NOC and MPC fly every sample batched through precomputed gains; "
    "reopt re-optimises sample by sample (slow)."
)
@update_interval_option()
@order_option()
@COMMAND_INTERVAL_OPTION
@click.option(
    "--step",
    "step_s",
    type=POSITIVE_SECONDS,
    help="Longest RK4 step of the batched plant simulation, s (> 0). Default: 10.",
)
@executor_option(
    "local: a process pool on this machine (in this process for one chunk); dask: a "
    "Dask cluster (--scheduler), or a local Dask cluster without one."
)
@click.option(
    "--scheduler",
    metavar="ADDR",
    help="Address of a running Dask scheduler, e.g. tcp://HOST:8786 (with --executor dask).",
)
@workers_option(
    "Worker processes: local default the CPU count, local Dask cluster default 2; not "
    "with --scheduler."
)
@count_option(
    "--chunk-size",
    "Samples per chunk (the unit of work, storage and resume). Default: about two "
    "chunks per worker, 250 to 5000 samples each.",
)
@click.option(
    "--connect-timeout",
    "connect_timeout_s",
    type=POSITIVE_SECONDS,
    default=10.0,
    show_default=True,
    help="How long to wait for the Dask scheduler and its first worker, s.",
)
@out_option("Output directory. Default: zpm-out/<scenario>-campaign-<factor>.")
@resume_option(
    "Continue the campaign stored in DIR/store (same settings), computing only the "
    "missing samples; on a finished campaign nothing is recomputed."
)
@force_option(
    "Replace a previous campaign in DIR (its store/, campaign.json, samples.csv, "
    "figures; nothing else); also run a campaign whose estimated size or run time is "
    "beyond the limits (docs/campaigns.md)."
)
@click.option(
    "--progress/--no-progress",
    "progress",
    default=None,
    help="Progress bar on stderr. Default: only when stderr is a terminal.",
)
@noise_option(
    "Sensor noise of a guided campaign (repeatable; docs/method.md §12), each sample's "
    "seeded by (scenario, factor, seed, index): the guidance sees navigated measurements, "
    "the plant keeps the true state. Keys as zpm simulate --noise: attitude_deg, "
    "rate_mdeg_s, gyro_bias_mdeg_s, momentum, rate_hz. Stored in the campaign's identity: "
    "a noisy campaign never resumes a noise-free store. Default: perfect sensors."
)
@click.option(
    "--oracle",
    is_flag=True,
    help="Then ask the recoverability oracle (docs/method.md §11) about every failed "
    "sample: DIR/oracle.csv (column 'recoverable' per sample) and 'unrecoverable' in "
    "campaign.json.",
)
@collected(
    "request",
    campaign_request,
    "factor",
    "samples",
    "seed",
    "range_items",
    "command_interval",
    "step_s",
    "resume",
    "force",
    "oracle",
)
@collected("guidance", guidance_options, "guidance", "update_interval", "noise_items")
@collected(
    "executor",
    executor_options,
    "executor",
    "workers",
    "scheduler",
    "chunk_size",
    "connect_timeout_s",
    "progress",
)
def campaign_cmd(
    scenario_ref: str,
    request: CampaignRequest,
    guidance: GuidanceOptions,
    executor: ExecutorOptions,
    nominal_path: Path | None,
    formulation: str | None,
    order: int | None,
    out: Path | None,
) -> None:
    """Monte Carlo robustness campaign of SCENARIO's nominal (method.md §8), open loop or guided.

    Solves the nominal, then flies N samples, each with a seeded uniform
    perturbation of one factor, on the nominal commands in the nonlinear
    plant (PD controller, CMG saturation: a sample fails when |h| reaches
    h_sat). Prints a one-paragraph summary and the path of campaign.json.

    \b
    Outputs in DIR:
      campaign.json      samples, failures, failure_fraction, tolerance_limit
                         (smallest failing perturbation magnitude, with its unit:
                         attitude principal angle in deg, rate norm in mdeg/s,
                         momentum norm, ...), window (window factor), wall_time_s,
                         settings and units
      samples.csv        one row per sample (perturbation, peak |h|, errors at t_f)
      store/             the finished chunks (what --resume continues)
      peak-momentum.png  peak |h| (% of h_sat) against the perturbation magnitude
      window.png         window factor: success/failure map and window box

    Cluster: start `dask scheduler` and `dask worker tcp://HOST:8786
    --nworkers K --nthreads 1` (same zpm installed), then pass --executor dask
    --scheduler tcp://HOST:8786. See docs/campaigns.md.
    """  # noqa: D301 -- click's \b (a backspace) keeps a paragraph unwrapped
    from zpm.campaign.budget import check_campaign_budget
    from zpm.campaign.replacement import recover_replaced
    from zpm.report import describe_campaign
    from zpm.workflow import run_one_campaign

    s = load_scenario(scenario_ref)
    mode = guidance.mode
    form = guided_formulation(mode, formulation) or "slack"
    sol: Solution | None = None
    if nominal_path is not None:
        if order is not None:
            raise click.UsageError("--order applies only when solving; drop it with --nominal")
        sol, file = load_nominal(nominal_path, s, formulation)
        check_guided_nominal(mode, sol, file)
        progress(f"nominal: {file} ({sol.formulation}, N = {sol.order})")
    guided = modes.get(mode).corrects
    check_intervals(s, request.command_interval, guidance.update_interval, guided=guided)
    check_step(s, request.step_s)
    with input_errors(CampaignError):
        check_campaign_budget(s, request.samples, guidance, executor, force=request.replace)
    name = f"{s.name}-campaign-{request.factor}"
    out_dir = out if out is not None else DEFAULT_OUT_ROOT / name
    with output_dir(out_dir, (), force=True), input_errors(CampaignError):
        recover_replaced(out_dir)
        _refuse_existing_campaign(out_dir, request.resume, request.replace)
        if sol is None:
            sol = solve(s, form, order)
        _, files = run_one_campaign(s, sol, request, out_dir, guidance, executor, log=progress)
    click.echo(describe_campaign(files.summary))
    click.echo(f"Campaign: {files.json}")
