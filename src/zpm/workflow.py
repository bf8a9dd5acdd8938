"""The steps the ``zpm`` commands and the demo share, each reporting one-line progress.

Solve a nominal, fly it open loop or with guidance updates, run a campaign into a
directory, time the corrections, run a study with its report.  Every step takes a
``log`` callable that receives one line of text per event (default: none); the
command line prints them on stderr as ``zpm: ...`` lines, a notebook can log them.
The steps take the run settings as the options objects of :mod:`zpm.options`
(checked when built) and pass them on; ``progress`` is one thing throughout, the
progress bar's ``bool | None`` of :class:`~zpm.options.ExecutorOptions`, turned into a
bar once, where the campaign's chunks are run (:func:`zpm.campaign.runner.run_campaign`).
Errors are the library's own: :class:`SolveFailure` (a ``RuntimeError``) for a nominal
that did not converge, :class:`~zpm.correction.laws.CorrectionError` and
:class:`~zpm.campaign.perturbations.CampaignError` (``ValueError``) for bad input.

The numerical stack is imported inside the steps, so that importing this module is cheap.
"""

from __future__ import annotations

import dataclasses
import json
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from zpm import modes
from zpm.errors import ZpmError

if TYPE_CHECKING:
    from zpm.campaign.runner import CampaignResult
    from zpm.nominal import Solution
    from zpm.options import ExecutorOptions, GuidanceOptions, StudySettings
    from zpm.plant.perturbation import Perturbation
    from zpm.plant.single import SimulationResult
    from zpm.report import CampaignFiles
    from zpm.scenario import Scenario

__all__ = [
    "CampaignRequest",
    "Log",
    "SolveFailure",
    "describe_updates",
    "fly_nominal",
    "fly_with_guidance",
    "run_one_campaign",
    "run_study_report",
    "run_timing",
    "solve_nominal",
    "timing_text",
]

#: Receives one line of text per step (a campaign's progress bar is
#: :attr:`zpm.options.ExecutorOptions.progress`).
Log = Callable[[str], None]


def _quiet(message: str) -> None:
    """The default log: nothing."""


class SolveFailure(ZpmError, RuntimeError):
    """A nominal solve that did not converge: which scenario, formulation, order, and why."""


def describe_updates(update_interval: float | None) -> str:
    """``"every 1000 s"``, or ``"at t0 only"`` for ``None``."""
    if update_interval is None:
        return "at t0 only"
    return f"every {update_interval:g} s"


def _ms(value: float | None) -> str:
    return "-" if value is None else f"{1e3 * float(value):.3g} ms"


def solve_nominal(
    s: Scenario,
    formulation: str,
    order: int | None = None,
    *,
    log: Log = _quiet,
    step: str = "",
) -> Solution:
    """:func:`zpm.nominal.solve` with a line before (the grid) and after (status, peak |h|)."""
    from zpm.nominal import ConvergenceError, solve
    from zpm.report import peak_momentum_interpolated, peak_momentum_node

    n = s.nodes if order is None else order
    grid = f"LGL order N = {n} ({n + 1} nodes)"
    if order is None and s.segments is not None:  # the scenario's multi-segment mesh
        n = sum(s.segments)
        grid = f"{len(s.segments)} LGL segments of orders {list(s.segments)} ({n + 1} nodes)"
    log(f"{step}solving {s.name}: formulation {formulation}, {grid}")
    try:
        sol = solve(s, formulation, order=order)
    except ConvergenceError as err:
        raise SolveFailure(
            f"{s.name}: nominal solve (formulation {formulation}, N = {n}) did not converge: "
            f"IPOPT status {err.status} after {err.iterations} iterations"
            + (f", but the result violates {err.condition}" if err.condition else "")
        ) from err
    unit = s.units.momentum
    log(
        f"  {sol.status} in {sol.iterations} iterations, {sol.solve_time_s:.2f} s; "
        f"cost {sol.cost:.6g}; peak |h| {peak_momentum_node(sol):,.0f} at nodes, "
        f"{peak_momentum_interpolated(sol):,.0f} interpolated (h_max {s.h_max:,.0f} {unit})"
    )
    return sol


def flown_text(s: Scenario, res: SimulationResult) -> str:
    """A flight's outcome in one phrase: peak ``|h|``, saturation and final errors."""
    saturation = "not saturated"
    if res.saturated:
        saturation = f"SATURATED at t = {res.saturation_time_s:.0f} {s.units.time}"
    return (
        f"peak |h| {res.peak_momentum:,.0f} {s.units.momentum} "
        f"({res.peak_momentum_pct:.1f} % of h_sat), {saturation}; final errors: "
        f"attitude {res.attitude_error_deg:.3g} deg, rate {res.rate_error_mdeg_s:.3g} mdeg/s, "
        f"momentum {res.momentum_error:,.0f} {s.units.momentum}"
    )


def fly_nominal(
    s: Scenario,
    sol: Solution,
    perturbation: Perturbation,
    command_interval: float | None = None,
    *,
    log: Log = _quiet,
    step: str = "",
) -> tuple[SimulationResult, Any]:
    """Fly ``sol`` open loop from the perturbed initial state; ``(result, x0)``."""
    from zpm.nominal.flight import fly

    interval = s.command_interval if command_interval is None else command_interval
    log(
        f"{step}flying {s.name} ({sol.formulation} nominal): {interval:g}-{s.units.time} commands, "
        f"perturbation: {perturbation.describe(s.units.momentum)}"
    )
    x0 = perturbation.initial_state(s.initial.vector())
    result = fly(s, sol, x0=None if perturbation.is_zero else x0, command_interval=interval)
    log(f"  {flown_text(s, result)}")
    return result, x0


def fly_with_guidance(
    s: Scenario,
    sol: Solution,
    x0: Any,
    guidance: GuidanceOptions,
    command_interval: float | None = None,
    *,
    log: Log = _quiet,
    step: str = "",
) -> Any:
    """Fly ``sol`` with ``guidance``'s updates (:func:`zpm.correction.guidance.fly_guided`)."""
    from zpm.correction.guidance import fly_guided

    interval = guidance.update_interval
    log(
        f"{step}flying {s.name} ({sol.formulation} nominal) with {guidance.mode} guidance, "
        f"updates {describe_updates(interval)}"
    )
    g = fly_guided(
        s,
        sol,
        guidance=guidance.mode,
        update_interval=interval,
        x0=x0,
        command_interval=command_interval,
        q=guidance.q,
        r=guidance.r,
        solver=guidance.solver,
        sensors=guidance.sensors,
    )
    t = g.timing_summary()
    failed = sum(1 for u in g.updates if not u.ok)
    log(
        f"  {len(g.updates)} updates ({failed} failed), correction time median "
        f"{_ms(t['median_s'])}, p99 {_ms(t['p99_s'])}; {flown_text(s, g.flight)}"
    )
    return g


@dataclass(frozen=True)
class CampaignRequest:
    """What one campaign of :func:`run_one_campaign` flies, and what it does with its
    directory.

    ``factor``, ``samples``, ``seed`` and ``ranges`` as :func:`zpm.campaign.runner.build_context`
    and :func:`~zpm.campaign.runner.run_campaign` take them; ``command_interval`` (default
    the scenario's) and ``step_s`` (default :data:`zpm.plant.batch.DEFAULT_BATCH_STEP_S`)
    in seconds.  ``resume`` continues the store of the directory; ``replace`` moves its
    previous campaign outputs aside and deletes them only once the new store is written
    (:func:`zpm.campaign.replacement.replacing`).  With ``oracle`` every failed sample is
    then put to the recoverability oracle (:func:`zpm.campaign.oracle.campaign_oracle`:
    ``oracle.csv``, and ``unrecoverable`` in ``campaign.json``).
    """

    factor: str
    samples: int
    seed: int = 0
    ranges: dict[str, float] | None = None
    command_interval: float | None = None
    step_s: float | None = None
    resume: bool = False
    replace: bool = False
    oracle: bool = False


def run_one_campaign(
    s: Scenario,
    sol: Solution,
    request: CampaignRequest,
    out_dir: Path,
    guidance: GuidanceOptions | None = None,
    executor: ExecutorOptions | None = None,
    *,
    log: Log = _quiet,
    step: str = "",
) -> tuple[CampaignResult, CampaignFiles]:
    """Build the context of ``request``, run the campaign into ``out_dir`` with ``guidance``
    (default open loop) on ``executor`` (default :class:`~zpm.options.ExecutorOptions`),
    write its figure and JSON.
    """
    from zpm.campaign.replacement import replacing
    from zpm.campaign.runner import build_context, run_campaign
    from zpm.options import ExecutorOptions, GuidanceOptions
    from zpm.plant.batch import DEFAULT_BATCH_STEP_S
    from zpm.report import campaign_paths, write_campaign

    flown = GuidanceOptions() if guidance is None else guidance
    run = ExecutorOptions() if executor is None else executor
    req = request
    ctx = build_context(
        s,
        sol,
        req.factor,
        req.seed,
        ranges=req.ranges,
        command_interval=req.command_interval,
        step_s=DEFAULT_BATCH_STEP_S if req.step_s is None else req.step_s,
        guidance=flown,
    )
    if run.scheduler:
        where = f"the Dask scheduler {run.scheduler}"
    elif run.executor == "dask":
        where = "a local Dask cluster"
    else:
        where = "this machine (local executor)"
    interval = s.command_interval if req.command_interval is None else req.command_interval
    mode = (
        "open loop"
        if not modes.get(flown.mode).corrects
        else f"{flown.mode} guidance, updates {describe_updates(flown.update_interval)}"
    )
    samples = req.samples
    log(
        f"{step}campaign {s.name}: factor {req.factor}, {samples:,} samples, seed {req.seed}, "
        f"{interval:g}-{s.units.time} commands, {sol.formulation} nominal, {mode}; on {where}"
        + (" (resuming)" if req.resume else "")
    )
    with replacing(out_dir, campaign_paths(out_dir), req.replace):
        result = run_campaign(ctx, samples, out_dir, run, resume=req.resume)
        files = write_campaign(out_dir, s, sol, result, guidance=ctx.guidance)
    summary = files.summary
    pct = 100.0 * float(summary["failure_fraction"])
    log(
        f"  {summary['failures']:,} of {samples:,} failed ({pct:.1f} %); "
        f"chunks: {result.chunks_computed} computed, {result.chunks_reused} reused; "
        f"{result.wall_time_s:.2f} s"
    )
    if req.oracle:
        from zpm.campaign.oracle import campaign_oracle

        failed = int((result.columns["saturated"] > 0).sum())
        log(f"  oracle: {failed:,} failed samples to decide (docs/method.md §11)")
        found = campaign_oracle(
            out_dir, s, sol, ctx, result.columns, workers=run.workers or os.cpu_count() or 1
        )
        files = dataclasses.replace(files, summary=json.loads(files.json.read_text()))
        log(
            f"  oracle: {found['unrecoverable']:,} unrecoverable ({found['proved']} proved, "
            f"{found['undecided']} undecided); {found['total_wall_time_s']:.1f} s"
        )
    return result, files


def timing_text(timing: dict[str, Any]) -> str:
    """The correction-timing table (:func:`zpm.report.timing_table`) as aligned plain text."""
    from zpm.report import timing_table

    header, rows = timing_table(timing)
    widths = [max(len(h), *(len(r[k]) for r in rows)) for k, h in enumerate(header)]
    lines = ["  ".join(h.ljust(w) for h, w in zip(header, widths, strict=True)).rstrip()]
    for r in rows:
        lines.append(
            "  ".join(
                (c.ljust(w) if k == 0 else c.rjust(w))
                for k, (c, w) in enumerate(zip(r, widths, strict=True))
            ).rstrip()
        )
    return "\n".join(lines)


def run_timing(
    s: Scenario,
    sol: Solution,
    *,
    cases: int,
    seed: int,
    update_interval: float | None,
    repeats: int,
    log: Log = _quiet,
    step: str = "",
) -> dict[str, Any]:
    """:func:`zpm.correction.timing.timing_study` with a line before and one on failures."""
    from zpm.correction.timing import timing_study

    log(
        f"{step}timing corrections on {s.name}: {cases} cases, seed {seed}, updates "
        f"{describe_updates(update_interval)}, {repeats} repeats (reopt once)"
    )
    timing = timing_study(
        s,
        sol,
        cases=cases,
        seed=seed,
        update_interval=update_interval,  # type: ignore[arg-type]
        repeats=repeats,
    )
    failed = sum(int(v) for v in timing.get("failures", {}).values())
    if failed:
        log(f"  {failed} timed re-optimisations failed (not counted)")
    return timing


def run_study_report(
    s: Scenario,
    sol: Solution,
    out_dir: Path,
    settings: StudySettings,
    guidance: GuidanceOptions,
    executor: ExecutorOptions | None = None,
    *,
    resume: bool = False,
    log: Log = _quiet,
) -> tuple[Path, str]:
    """:func:`zpm.study.run_study` and its HTML report; ``(report path, headline)``.

    One progress line per campaign.
    """
    from zpm.report.study_html import write_study_report
    from zpm.report.study_text import headline
    from zpm.study import STUDY_REPORT, run_study

    def on_campaign(i: int, n: int, spec: Any) -> None:
        log(f"[{i + 1}/{n}] {spec.key}")

    window = settings.window_samples
    log(
        f"study {s.name}: {settings.samples} samples per campaign"
        + (f", {window} per window campaign" if window else "")
        + f", seed {settings.seed}, {'/'.join(settings.modes)}, updates "
        + describe_updates(guidance.update_interval)
    )
    result = run_study(
        s, out_dir, settings, guidance, executor, resume=resume, on_campaign=on_campaign,
        nominal=sol,
    )  # fmt: skip
    study = result.to_json()
    report = write_study_report(study, result.columns, out_dir / STUDY_REPORT)
    log(f"  {headline(study)} ({result.wall_time_s:.1f} s)")
    return Path(report), headline(study)
