"""The corrected robustness study of one scenario (method.md §8–9).

For one scenario, every campaign a guidance review asks for, flown with
open loop, NOC and MPC (updates every 1000 s by default):

* single factors — attitude, rate, CMG momentum (the scenario's ``[campaign]``
  ranges, docs/method.md §8 reference ±4°, ±7 mdeg/s, ±3000);
* the coupled attitude-and-rate window campaign;
* model errors the optimiser did not see — inertia error of ±5 % and ±10 %
  on every element (principal moments and products), a constant bias torque.

All modes fly the same formulation-S nominal (the corrections need its
costates), with the same seeds, so each sample is the same perturbation in
every mode.  Each campaign lands in its own directory (``campaign.json``,
``samples.csv``, the resumable store); :func:`run_study` returns and writes
``study.json`` with every number, the settings and seeds that reproduce it,
and the software versions.
"""

from __future__ import annotations

import json
import os
import platform
import shutil
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

from zpm import errors
from zpm import modes as registry
from zpm._version import __version__
from zpm.campaign.perturbations import CampaignError
from zpm.campaign.plan import (
    GUIDANCE_MODES,
    CampaignSpec,
    campaign_samples,
    planned_campaigns,
    study_plan,
)
from zpm.campaign.runner import CampaignResult, build_context, run_campaign
from zpm.files import atomic_write
from zpm.locking import output_lock
from zpm.modes import OPEN
from zpm.nominal import Solution, solve
from zpm.nominal.check import check_nominal_for
from zpm.options import (
    DEFAULT_REOPT_SAMPLES,
    REFERENCE_SAMPLES,
    ExecutorOptions,
    GuidanceOptions,
    StudySettings,
)

if TYPE_CHECKING:
    from zpm.scenario import Scenario


#: The study's summary and its self-contained HTML report, in the study directory.
STUDY_JSON = "study.json"
STUDY_REPORT = "report.html"


@dataclass
class StudyResult:
    """Everything :func:`run_study` measured (also written as ``study.json``)."""

    scenario: str
    out_dir: Path
    nominal: dict[str, Any]
    campaigns: dict[str, dict[str, Any]] = field(default_factory=dict)
    settings: dict[str, Any] = field(default_factory=dict)
    software: dict[str, str] = field(default_factory=dict)
    wall_time_s: float = 0.0
    columns: dict[str, dict[str, Any]] = field(default_factory=dict, repr=False)
    #: per campaign group, the oracle's counts (``--oracle``; zpm.campaign.oracle)
    oracle: dict[str, Any] | None = None

    def to_json(self) -> dict[str, Any]:
        """The study as written to ``study.json``."""
        extra = {} if self.oracle is None else {"oracle": self.oracle}
        return {
            "scenario": self.scenario,
            "nominal": self.nominal,
            "campaigns": self.campaigns,
            "summary": summary_table(self.campaigns),
            "recommended_mode": _with_declared(recommended_mode(self.campaigns)),
            "settings": self.settings,
            "software": self.software,
            "wall_time_s": self.wall_time_s,
            **extra,
        }


def summary_table(campaigns: dict[str, dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per campaign: failures, tolerance limit or window, by factor and mode."""
    rows = []
    for key, s in campaigns.items():
        row = {
            "campaign": key,
            "factor": s["factor"],
            "guidance": s.get("guidance", OPEN),
            "samples": s["samples"],
            "failures": s["failures"],
            "failure_fraction": s["failure_fraction"],
        }
        if s["factor"] == "window":
            w = s["window"]
            row.update(
                window_attitude_deg=w["attitude_deg"],
                window_rate_mdeg_s=w["rate_mdeg_s"],
                window_touches_range=w["touches_range"],
            )
        else:
            ((col, lim),) = s["tolerance_limit"].items()
            row.update(
                tolerance_column=col, tolerance_limit=lim["value"], tolerance_bounded=lim["bounded"]
            )
        free = s.get("noise_free")
        if free is not None:
            row.update(
                failures_noise_free=free["failures"],
                failure_fraction_noise_free=free["failure_fraction"],
            )
        rows.append(row)
    return rows


def recommended_mode(campaigns: dict[str, dict[str, Any]]) -> dict[str, Any] | None:
    """The guided mode to fly, chosen from the study's own numbers.

    Candidates are the guided modes flown at the full sample count in every
    campaign of the study (a mode run on fewer samples, such as
    re-optimisation, is not comparable).  A mode that fails no more samples
    than open loop in every campaign beats one that does not; then fewer
    failures summed over the campaigns other than the window (whose draws reach
    far past every tolerance on purpose: its measure is the window's area, not
    its failure count); then the larger window area.
    """
    by_mode: dict[str, dict[str, dict[str, Any]]] = {}
    for s in campaigns.values():
        group = str(s.get("label") or s["factor"])
        by_mode.setdefault(str(s.get("guidance", OPEN)), {})[group] = s
    open_loop = by_mode.get(OPEN)
    if not open_loop:
        return None
    best: tuple[Any, ...] | None = None
    choice: dict[str, Any] | None = None
    for mode, runs in by_mode.items():
        if mode == OPEN or set(runs) != set(open_loop):
            continue
        if any(runs[k]["samples"] != open_loop[k]["samples"] for k in runs):
            continue
        worse = [k for k in runs if runs[k]["failures"] > open_loop[k]["failures"]]
        total = sum(int(r["failures"]) for r in runs.values())
        single = sum(int(r["failures"]) for r in runs.values() if r["factor"] != "window")
        window = next((r["window"] for r in runs.values() if r["factor"] == "window"), None)
        area = float(window["attitude_deg"]) * float(window["rate_mdeg_s"]) if window else 0.0
        key = (bool(worse), single, -area)
        if best is None or key < best:
            best = key
            choice = {
                "mode": mode,
                "failures": total,
                "failures_outside_window": single,
                "window_area_deg_mdeg_s": area,
                "open_loop_failures": sum(int(r["failures"]) for r in open_loop.values()),
                "never_worse_than_open_loop": not worse,
                "worse_than_open_loop_in": sorted(worse),
            }
    return choice


def _with_declared(choice: dict[str, Any] | None) -> dict[str, Any] | None:
    """The study's own choice, with the declared :data:`zpm.modes.RECOMMENDED` and
    whether the two agree (``None`` when the study flew too few modes to choose).
    """
    if choice is None:
        return None
    return {
        **choice,
        "declared": registry.RECOMMENDED,
        "agrees": choice["mode"] == registry.RECOMMENDED,
    }


def software_versions() -> dict[str, str]:
    """Versions of zpm, Python, the platform and the numeric packages (or ``not installed``)."""
    out = {"zpm": __version__, "python": sys.version.split()[0], "platform": platform.platform()}
    for pkg in ("numpy", "scipy", "casadi", "matplotlib", "dask", "distributed"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = "not installed"
    return out


def check_study_arguments(
    scenario: object,
    settings: object = None,
    guidance: object = None,
    executor: object = None,
    nominal: object = None,
) -> tuple[StudySettings, GuidanceOptions, ExecutorOptions]:
    """:func:`run_study`'s arguments checked, as the command line checks them.

    ``settings`` a :class:`~zpm.options.StudySettings` (sample counts, seed, modes:
    checked when built), ``guidance`` a :class:`~zpm.options.GuidanceOptions` (its
    update interval, checked here on the scenario's command interval), ``executor``
    an :class:`~zpm.options.ExecutorOptions`; ``None``: the defaults.  A given
    ``nominal`` must be a formulation-S solution when any mode is guided.  Raises
    :class:`CampaignError`.
    """
    from zpm import validation
    from zpm.campaign.runner import campaign_errors

    with campaign_errors():
        s = validation.check_scenario(scenario)
        study = _options(settings, StudySettings, "settings")
        flown = _options(guidance, GuidanceOptions, "guidance")
        run = _options(executor, ExecutorOptions, "executor")
        flown.check_for(s.command_interval, s.duration)
        if nominal is not None:
            sol = validation.check_nominal(nominal)
            guided = [m for m in study.modes if registry.get(m).needs_slack]
            if guided and sol.formulation != "slack":
                raise CampaignError(
                    f"nominal: modes {', '.join(guided)} correct a formulation-S nominal, "
                    f"got formulation {sol.formulation!r}; solve it with formulation 'slack'"
                )
    return study, flown, run


_T = TypeVar("_T")


def _options(value: object, kind: type[_T], name: str) -> _T:
    if value is None:
        return kind()
    if not isinstance(value, kind):
        raise CampaignError(f"{name}: expected a zpm.options.{kind.__name__}, got {value!r}")
    return value


def _checked_out_dir(out_dir: object) -> Path:
    """``out_dir`` as a path that is a directory or does not exist yet."""
    if not isinstance(out_dir, str | os.PathLike) or not os.fspath(out_dir):
        raise CampaignError(f"out_dir: expected a directory path, got {out_dir!r}")
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise CampaignError(
            f"out_dir: {out} exists and is not a directory", reason=errors.ANOTHER_OUT
        )
    return out


def run_study(
    scenario: Scenario,
    out_dir: str | Path,
    settings: StudySettings | None = None,
    guidance: GuidanceOptions | None = None,
    executor: ExecutorOptions | None = None,
    *,
    resume: bool = False,
    on_campaign: Callable[[int, int, CampaignSpec], None] | None = None,
    nominal: Solution | None = None,
) -> StudyResult:
    """Run the study of ``scenario`` into ``out_dir`` (see module docstring).

    ``settings`` (:class:`~zpm.options.StudySettings`): ``samples`` per campaign
    (window campaigns: ``window_samples``, default the same); ``seed`` shared by all
    campaigns (each factor draws its own stream, docs/method.md §8); the ``modes``;
    re-optimisation campaigns fly their first ``reopt_samples`` samples (default
    :data:`DEFAULT_REOPT_SAMPLES`; ``None``: as many as the others, the full study),
    and the report says so.  ``guidance`` (:class:`~zpm.options.GuidanceOptions`):
    the update interval every guided mode uses.  ``executor``
    (:class:`~zpm.options.ExecutorOptions`): how each campaign runs.  ``resume``
    continues every campaign's store.  ``on_campaign(i, n, spec)`` is called before
    each campaign (progress).  ``nominal``: the formulation-S nominal every mode,
    open loop included, flies (default: solved here).  :func:`planned_campaigns`
    lists the campaigns with their counts and
    :func:`zpm.campaign.budget.estimate_study` their run time.  ``out_dir`` is
    locked for the whole study (:mod:`zpm.locking`).

    Every argument is checked before the nominal is solved and before ``out_dir``
    is created (:func:`check_study_arguments`): a refused study raises
    :class:`~zpm.campaign.perturbations.CampaignError` naming the argument and
    leaves nothing behind.
    """
    study, flown, run = check_study_arguments(scenario, settings, guidance, executor, nominal)
    out = _checked_out_dir(out_dir)
    if nominal is not None:  # before any directory or campaign (zpm.nominal.check)
        guided = any(registry.get(m).needs_slack for m in study.modes)
        check_nominal_for(scenario, nominal, formulation="slack" if guided else None)
    out.mkdir(parents=True, exist_ok=True)
    with output_lock(out):
        return _run_study(scenario, out, _Run(study, flown, run, resume, on_campaign), nominal)


@dataclass(frozen=True)
class _Run:
    """What one study run is told: its settings, guidance, executor, resume and progress."""

    settings: StudySettings
    guidance: GuidanceOptions
    executor: ExecutorOptions
    resume: bool
    on_campaign: Callable[[int, int, CampaignSpec], None] | None


def study_settings_json(
    scenario: Scenario, settings: StudySettings, guidance: GuidanceOptions, run: ExecutorOptions
) -> dict[str, Any]:
    """``study.json``'s ``settings``: the declared options (:mod:`zpm.options`) and the
    scenario's command interval, source, campaign ranges and units.
    """
    return {
        **settings.to_json(),
        "update_interval_s": guidance.update_interval,
        "noise": guidance.noise,
        "command_interval_s": scenario.command_interval,
        "executor": run.executor,
        "workers": run.workers,
        "scenario_source": scenario.source,
        "campaign_ranges": {
            k: getattr(scenario.campaign, k) for k in scenario.campaign.__dataclass_fields__
        },
        "units": {
            "momentum": scenario.units.momentum,
            "torque": scenario.units.torque,
            "attitude": "deg",
            "rate": "mdeg/s",
        },
    }


def _run_study(scenario: Scenario, out: Path, run: _Run, nominal: Solution | None) -> StudyResult:
    started = time.perf_counter()
    t0 = time.perf_counter()
    nom = nominal if nominal is not None else solve(scenario, "slack")
    nominal_time = nom.solve_time_s if nominal is not None else time.perf_counter() - t0
    st = run.settings
    plan = study_plan(scenario, st.modes)
    result = StudyResult(
        scenario=scenario.name,
        out_dir=out,
        nominal={
            "formulation": nom.formulation,
            "order": nom.order,
            "cost": nom.cost,
            "peak_momentum": nom.peak_momentum,
            "h_max": nom.h_max,
            "h_sat": float(scenario.h_sat),
            "iterations": nom.iterations,
            "solve_time_s": nominal_time,
        },
        settings=study_settings_json(scenario, st, run.guidance, run.executor),
        software=software_versions(),
    )
    prepared: dict[tuple[Any, ...], Any] = {}  # each mode's set-up, shared by its factors
    ex = run.executor
    for i, spec in enumerate(plan):
        if run.on_campaign is not None:
            run.on_campaign(i, len(plan), spec)
        flown = GuidanceOptions(spec.guidance, run.guidance.update_interval)
        ctx = build_context(
            scenario,
            nom,
            spec.factor,
            st.seed,
            spec.ranges,
            guidance=flown,
            prepared=prepared,
            # open loop measures nothing: its campaigns are the same with or without sensors
            sensors=run.guidance.sensors if registry.get(spec.guidance).corrects else None,
        )
        n = campaign_samples(spec, st.samples, st.window_samples, st.reopt_samples)
        res: CampaignResult = run_campaign(ctx, n, out / spec.key, ex, resume=run.resume)
        summary = dict(res.summary)
        summary["guidance"] = spec.guidance
        summary["nominal"] = {"formulation": nom.formulation, "order": nom.order}
        summary["label"] = spec.label
        if ctx.sensors is not None:  # the same campaign on perfect sensors, beside it
            summary["noise_free"] = _noise_free(scenario, nom, spec, st.seed, flown, n, out, run)
        result.campaigns[spec.key] = summary
        result.columns[spec.key] = res.columns
    if st.oracle:  # docs/method.md §11: which failed samples could still be saved
        from zpm.campaign.oracle import study_oracle

        oracle_started = time.perf_counter()
        result.oracle = study_oracle(
            scenario, nom, plan, result.columns, st.seed, registry.RECOMMENDED,
            workers=ex.workers or os.cpu_count() or 1,
        )  # fmt: skip
        result.settings["oracle_wall_time_s"] = time.perf_counter() - oracle_started
    result.wall_time_s = time.perf_counter() - started
    text = json.dumps(result.to_json(), indent=1, default=_jsonable)
    atomic_write(out / STUDY_JSON, lambda f: f.write(text), text=True)
    return result


#: Where a study with sensor noise keeps its guided campaigns flown on perfect sensors.
NOISE_FREE_DIR = "noise-free"


def _noise_free(
    scenario: Scenario,
    nom: Solution,
    spec: CampaignSpec,
    seed: int,
    flown: GuidanceOptions,
    samples: int,
    out: Path,
    run: _Run,
) -> dict[str, Any]:
    """The noise-free twin of a noisy campaign, from ``out/noise-free/<key>``: its stored
    chunks reused when they are this campaign's, run otherwise (a store of another
    campaign, an older zpm's say, is replaced).  Returns what the report sets beside the
    noisy campaign: failures, samples, failure fraction, wall time, directory.
    """
    from zpm.campaign.replacement import check_store_is_ours

    ctx = build_context(
        scenario, nom, spec.factor, seed, spec.ranges, guidance=flown, sensors=None
    )  # fmt: skip
    where = out / NOISE_FREE_DIR / spec.key
    try:
        res = run_campaign(ctx, samples, where, run.executor, resume=True)
    except CampaignError as err:
        if not str(err).startswith("resume:"):
            raise
        check_store_is_ours(where / "store")
        shutil.rmtree(where)
        res = run_campaign(ctx, samples, where, run.executor)
    s = res.summary
    return {
        "failures": int(s["failures"]),
        "samples": int(s["samples"]),
        "failure_fraction": float(s["failure_fraction"]),
        "wall_time_s": float(s["wall_time_s"]),
        "chunks_reused": int(s.get("chunks_reused", 0)),
        "planned_peak_momentum_max": s.get("planned_peak_momentum_max"),
        "directory": str(Path(NOISE_FREE_DIR) / spec.key),
    }


def _jsonable(value: Any) -> Any:
    if hasattr(value, "tolist"):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


def study_outputs(scenario: Scenario, out_dir: Path) -> list[Path]:
    """What replacing a study in ``out_dir`` may remove: the campaign directories of every
    mode's plan, ``study.json`` and ``report.html``.  A noisy study's noise-free twins
    (``out_dir/noise-free``) stay: they are reused when they are still the same
    campaigns, and replaced when not.
    """
    return [out_dir / spec.key for spec in study_plan(scenario, registry.GUIDANCE)] + [
        out_dir / STUDY_JSON,
        out_dir / STUDY_REPORT,
    ]


def clear_study(scenario: Scenario, out_dir: Path) -> None:
    """Remove the study outputs of ``out_dir`` (:func:`study_outputs`), nothing else; a
    campaign directory whose store is not a campaign store's is refused first
    (:func:`zpm.campaign.store.check_store_is_ours`).
    """
    from zpm.campaign.replacement import check_store_is_ours

    for p in study_outputs(scenario, out_dir):
        if p.is_symlink() or p.is_file():
            p.unlink()
        elif p.is_dir():
            store = p / "store"
            if os.path.lexists(store):
                check_store_is_ours(store)
            shutil.rmtree(p)


__all__ = [
    "DEFAULT_REOPT_SAMPLES",
    "GUIDANCE_MODES",
    "NOISE_FREE_DIR",
    "REFERENCE_SAMPLES",
    "STUDY_JSON",
    "STUDY_REPORT",
    "CampaignSpec",
    "StudyResult",
    "campaign_samples",
    "check_study_arguments",
    "clear_study",
    "planned_campaigns",
    "recommended_mode",
    "run_study",
    "software_versions",
    "study_outputs",
    "study_plan",
    "study_settings_json",
    "summary_table",
]
