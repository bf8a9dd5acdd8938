"""``zpm study``: the corrected robustness study of a scenario, every guidance mode."""

from __future__ import annotations

import os
from collections import Counter
from pathlib import Path
from typing import TYPE_CHECKING, Any

import click

from zpm import modes as modes_registry
from zpm.campaign.perturbations import CampaignError
from zpm.cli.common import (
    InputError,
    executor_options,
    guidance_options,
    input_errors,
    load_nominal,
    load_scenario,
    output_dir,
    progress,
    solve,
)
from zpm.cli.options import (
    DEFAULT_OUT_ROOT,
    GUIDANCE_MODES,
    SCENARIO_ARGUMENT,
    collected,
    declared_option,
    executor_option,
    force_option,
    noise_option,
    nominal_option,
    out_option,
    resume_option,
    update_interval_option,
    workers_option,
)
from zpm.options import ExecutorOptions, GuidanceOptions, StudySettings

if TYPE_CHECKING:
    from zpm.campaign.budget import StudyEstimate


def study_settings(**given: Any) -> StudySettings:
    """The :class:`~zpm.options.StudySettings` of the command's options; ``--full``: no cap
    on the re-optimisation campaigns (not with ``--reopt-samples``); exit 2 on a bad one.
    """
    from zpm.options import check_sample_count
    from zpm.validation import ValidationError, check_modes

    source = click.get_current_context().get_parameter_source("reopt_samples")
    if given["full"] and source is not click.core.ParameterSource.DEFAULT:
        raise click.UsageError(
            "--full flies re-optimisation at --samples, --reopt-samples at its own count; "
            "pass only one"
        )
    text = given["modes"]
    try:
        mode_list = check_modes(tuple(m.strip() for m in text.split(",") if m.strip()))
    except ValidationError as err:
        raise InputError(
            f"--modes: expected distinct modes from {', '.join(GUIDANCE_MODES)}, open first; "
            f"got {text!r}"
        ) from err
    with input_errors(CampaignError):
        for name in ("samples", "window_samples"):
            if given[name] is not None:
                check_sample_count(given[name], name.replace("_", "-"))
    with input_errors(CampaignError, ValidationError):
        return StudySettings(
            samples=given["samples"],
            window_samples=given["window_samples"],
            seed=given["seed"],
            modes=mode_list,
            reopt_samples=None if given["full"] else given["reopt_samples"],
            oracle=given["oracle"],
        )


@click.command("study")
@SCENARIO_ARGUMENT
@out_option("Output directory. Default: zpm-out/<scenario>-study.")
@declared_option(StudySettings, "samples", click.IntRange(min=1))
@declared_option(StudySettings, "window_samples", click.IntRange(min=1))
@declared_option(StudySettings, "seed", click.IntRange(min=0), metavar="S")
@update_interval_option("Seconds between NOC/MPC updates from t0 (> 0), or 'initial' (t0 only).")
@executor_option("local: a process pool; dask: a local Dask cluster.")
@workers_option("Worker processes.")
@declared_option(StudySettings, "modes", metavar="M,M,...")
@declared_option(StudySettings, "reopt_samples", click.IntRange(min=1))
@declared_option(StudySettings, "oracle", is_flag=True)
@nominal_option(
    "Fly the formulation-slack nominal in DIR/nominal.json (or this .json file) written by "
    "'zpm solve SCENARIO --formulation slack', verified on load; every mode, open loop "
    "included, flies it. Default: solve it first (not saved)."
)
@click.option(
    "--full",
    is_flag=True,
    help="The full study: re-optimisation campaigns fly as many samples as the others "
    "(--samples). Several times longer: the estimate printed at the start says how long.",
)
@noise_option(
    "Sensor noise of every guided campaign (repeatable; keys as zpm simulate --noise; "
    "docs/method.md §12); open-loop campaigns measure nothing. Default: perfect sensors."
)
@resume_option("Continue the study stored in DIR (same settings).")
@force_option(
    "Replace a previous study in DIR (its campaign directories, study.json, "
    "report.html; nothing else); also run a study whose estimated size or run time is "
    "beyond the limits (docs/campaigns.md)."
)
@collected(
    "settings",
    study_settings,
    "samples",
    "window_samples",
    "seed",
    "modes",
    "reopt_samples",
    "full",
    "oracle",
)
@collected("guidance", guidance_options, "update_interval", "noise_items")
@collected("executor", executor_options, "executor", "workers")
def study_cmd(
    scenario_ref: str,
    out: Path | None,
    settings: StudySettings,
    guidance: GuidanceOptions,
    executor: ExecutorOptions,
    nominal_path: Path | None,
    resume: bool,
    force: bool,
) -> None:
    """The corrected robustness study of SCENARIO (docs/campaigns.md): every guidance mode.

    Solves the formulation-slack nominal, then runs 7 campaigns per mode
    (attitude, rate, momentum, window, inertia ±5 % and ±10 %, bias torque;
    the same samples in every mode), one directory each in DIR, and writes
    DIR/study.json (every number, the recommended mode, settings, seeds,
    software versions) and DIR/report.html (self-contained: tables, figures,
    what the numbers show).

    By default re-optimisation flies the first 25 samples of each campaign
    and the others 250: minutes on 2 cores (about 8 min for
    iss-12a1-yaw90, 16 for iss-13a1-recovery). --full flies re-optimisation
    at the full count too (about 26 and 52 min); --samples and
    --reopt-samples choose the counts. Before it starts, the planned
    campaigns and an estimate of the run time go to stderr; then one
    progress line per campaign.
    """
    from zpm.campaign.budget import check_study_budget
    from zpm.study import STUDY_JSON, check_study_arguments, clear_study
    from zpm.workflow import run_study_report

    if resume and force:
        raise click.UsageError(
            "--resume continues the stored study, --force replaces it; pass only one"
        )
    s = load_scenario(scenario_ref)
    sol = None
    if nominal_path is not None:  # verified before any work (zpm.nominal.check)
        sol, file = load_nominal(nominal_path, s, None)
        guided = [m for m in settings.modes if modes_registry.get(m).needs_slack]
        if guided and sol.formulation != "slack":
            raise InputError(
                f"{file}: nominal has formulation {sol.formulation!r}, but modes "
                f"{', '.join(guided)} correct a formulation-slack nominal; solve one with "
                "'zpm solve SCENARIO --formulation slack' or omit --nominal"
            )
        progress(f"nominal: {file} ({sol.formulation}, N = {sol.order})")
    with input_errors(CampaignError):
        # every argument of the library's study, as zpm.study.run_study checks them (the
        # update interval on the scenario's command grid among them)
        check_study_arguments(s, settings, guidance, executor, sol)
        est = check_study_budget(s, settings, guidance, executor, force)
    out_dir = out if out is not None else DEFAULT_OUT_ROOT / f"{s.name}-study"
    with output_dir(out_dir, (), force=True), input_errors(CampaignError):
        if not (resume or force) and os.path.lexists(out_dir / STUDY_JSON):
            raise InputError(
                f"{out_dir / STUDY_JSON} already exists; pass --resume to continue the study, "
                "--force to replace it, or choose another --out"
            )
        for line in plan_lines(est, settings.samples, settings.reopt_samples, resume):
            progress(line)
        if force:
            clear_study(s, out_dir)
        if sol is None:
            sol = solve(s, "slack", None)
        report, _ = run_study_report(
            s, sol, out_dir, settings, guidance, executor, resume=resume, log=progress
        )
    click.echo(f"Study: {out_dir / STUDY_JSON}")
    click.echo(f"Report: {report}")


def plan_lines(
    est: StudyEstimate, samples: int, reopt_samples: int | None, resume: bool = False
) -> list[str]:
    """What ``zpm study`` prints before it starts: the campaigns by mode, with their
    sample counts and estimated times, and the whole study's estimate.
    """
    modes = est.by_mode()
    n_factors = max((len(counts) for counts, _ in modes.values()), default=0)
    lines = [
        f"plan: {len(est.campaigns)} campaigns ({n_factors} factors x {len(modes)} modes) "
        f"on {est.workers} worker(s):"
    ]
    width = max((len(m) for m in modes), default=0)
    for mode, (counts, seconds) in modes.items():
        what = ", ".join(f"{k} x {n} samples" for n, k in Counter(counts).items())
        note = ""
        if (
            modes_registry.get(mode).per_sample
            and reopt_samples is not None
            and reopt_samples < samples
        ):
            note = f" (the first {reopt_samples} of each campaign; --full flies all)"
        lines.append(f"  {mode:<{width}}  {what}, ~{duration(seconds)}{note}")
    lines.append(
        f"estimated run time: about {duration(est.seconds)} (nominal solve "
        f"~{duration(est.nominal_s)}; a coarse model for a quiet machine, docs/campaigns.md "
        '"Studies"' + ("; less for what the store already holds)" if resume else ")")
    )
    return lines


def duration(seconds: float) -> str:
    """``"40 s"``, ``"4.8 min"`` or ``"1.3 h"``."""
    if seconds < 90.0:
        return f"{max(seconds, 1.0):.0f} s"
    if seconds < 90 * 60.0:
        return f"{seconds / 60.0:.1f} min"
    return f"{seconds / 3600.0:.1f} h"
