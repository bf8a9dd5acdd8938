"""``zpm study``: the corrected robustness study of a scenario, every guidance mode."""

from __future__ import annotations

import os
from pathlib import Path

import click

from zpm.campaign.perturbations import CampaignError
from zpm.cli.common import (
    InputError,
    check_intervals,
    input_errors,
    load_scenario,
    output_dir,
    progress,
    solve,
)
from zpm.cli.options import (
    DEFAULT_OUT_ROOT,
    GUIDANCE_MODES,
    SCENARIO_ARGUMENT,
    count_option,
    executor_option,
    force_option,
    out_option,
    resume_option,
    samples_option,
    seed_option,
    update_interval_option,
    workers_option,
)
from zpm.modes import GUIDANCE


@click.command("study")
@SCENARIO_ARGUMENT
@out_option("Output directory. Default: zpm-out/<scenario>-study.")
@samples_option("Samples per campaign.", value_type=click.IntRange(min=1))
@count_option("--window-samples", "Samples per window campaign. Default: --samples.")
@seed_option("Seed shared by every campaign (each factor draws its own stream).")
@update_interval_option("Seconds between NOC/MPC updates from t0 (> 0), or 'initial' (t0 only).")
@executor_option("local: a process pool; dask: a local Dask cluster.")
@workers_option("Worker processes.")
@click.option(
    "--modes",
    default=",".join(GUIDANCE),
    show_default=True,
    metavar="M,M,...",
    help="Guidance modes to fly, comma-separated, open first: any of "
    + ", ".join(GUIDANCE_MODES)
    + ". study.json names the recommended one.",
)
@count_option(
    "--reopt-samples",
    "Samples per re-optimisation campaign (one capped NLP solve per sample and update, "
    "sample by sample). Default: the campaign's own count.",
)
@resume_option("Continue the study stored in DIR (same settings).")
@force_option(
    "Replace a previous study in DIR (its campaign directories, study.json, "
    "report.html; nothing else); also run a study whose estimated size or run time is "
    "beyond the limits (docs/campaigns.md)."
)
def study_cmd(
    scenario_ref: str,
    out: Path | None,
    samples: int,
    window_samples: int | None,
    seed: int,
    update_interval: float | None,
    executor: str,
    workers: int | None,
    modes: str,
    reopt_samples: int | None,
    resume: bool,
    force: bool,
) -> None:
    """The corrected robustness study of SCENARIO (docs/campaigns.md): every guidance mode.

    Solves the formulation-slack nominal, then runs 7 campaigns per mode
    (attitude, rate, momentum, window, inertia ±5 % and ±10 %, bias torque;
    same samples in every mode; re-optimisation with --reopt-samples), one
    directory each in DIR, and writes DIR/study.json (every number, the
    recommended mode, settings, seeds, software versions) and DIR/report.html
    (self-contained: tables, figures, what the numbers show). Progress: one
    line per campaign on stderr.
    """
    from zpm.campaign.budget import check_study_budget
    from zpm.campaign.store import check_sample_count
    from zpm.study import STUDY_JSON, check_study_arguments, clear_study
    from zpm.validation import ValidationError, check_modes
    from zpm.workflow import run_study_report

    if resume and force:
        raise click.UsageError(
            "--resume continues the stored study, --force replaces it; pass only one"
        )
    try:
        mode_list = check_modes(tuple(m.strip() for m in modes.split(",") if m.strip()))
    except ValidationError as err:
        raise InputError(
            f"--modes: expected distinct modes from {', '.join(GUIDANCE_MODES)}, open first; "
            f"got {modes!r}"
        ) from err
    s = load_scenario(scenario_ref)
    with input_errors(CampaignError):
        for name, n in (("samples", samples), ("window-samples", window_samples)):
            if n is not None:
                check_sample_count(n, name)
    check_intervals(s, None, update_interval, guided=True)
    with input_errors(CampaignError):
        # every argument of the library's study, as zpm.study.run_study checks them
        check_study_arguments(
            s, samples, window_samples, seed, mode_list, update_interval, reopt_samples,
            executor, workers,
        )  # fmt: skip
        check_study_budget(
            s, samples, window_samples, update_interval, executor, workers, force, mode_list
        )
    out_dir = out if out is not None else DEFAULT_OUT_ROOT / f"{s.name}-study"
    with output_dir(out_dir, (), force=True), input_errors(CampaignError):
        if not (resume or force) and os.path.lexists(out_dir / STUDY_JSON):
            raise InputError(
                f"{out_dir / STUDY_JSON} already exists; pass --resume to continue the study, "
                "--force to replace it, or choose another --out"
            )
        if force:
            clear_study(s, out_dir)
        sol = solve(s, "slack", None)
        report, _ = run_study_report(
            s,
            sol,
            out_dir,
            samples=samples,
            window_samples=window_samples,
            seed=seed,
            update_interval=update_interval,
            executor=executor,
            workers=workers,
            resume=resume,
            modes=mode_list,
            reopt_samples=reopt_samples,
            progress=progress,
        )
    click.echo(f"Study: {out_dir / STUDY_JSON}")
    click.echo(f"Report: {report}")
