"""The oracle over a campaign: which failed flights could have been saved (docs/method.md §11).

A campaign says which perturbed flights failed; :func:`zpm.recoverable` says whether a
plan exists from a sample's start, for its true plant.  :func:`ask` puts that question
for chosen samples of a campaign, each rebuilt exactly as the campaign flew it (same
draw, same start :func:`~zpm.campaign.evaluate.initial_states`, same plant), in worker
processes when asked.  :func:`recoverable_column` turns the verdicts into the per-sample
column ``recoverable``:

* ``1``: recoverable, either because the campaign's own flight did not fail (the flight
  is the witness) or because the oracle found a plan that flew;
* ``0``: unrecoverable by proof (a necessary condition fails, docs/method.md §11);
* ``NaN``: undecided (no plan found and no proof), or not asked.

Only the samples a flight failed need the question: a flown sample is recoverable.
"""

from __future__ import annotations

import functools
import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from zpm.campaign.analysis import uncertainty_window
from zpm.campaign.evaluate import CampaignContext, initial_states
from zpm.campaign.executors import run_in_process, run_pool
from zpm.campaign.perturbations import CampaignError, sample
from zpm.dynamics import PlantModel
from zpm.nominal.solution import Solution
from zpm.oracle import DEFAULT_MARGIN, recoverable
from zpm.scenario import Scenario
from zpm.types import FloatArray


@dataclass(frozen=True)
class OracleVerdicts:
    """The oracle's answers for the samples ``index`` of one campaign.

    recoverable : 1 (a plan flew), 0 (proved unrecoverable), NaN (undecided), per sample
    reasons : the oracle's one-line reason per sample
    solves : NLP solves spent per sample
    wall_time_s : wall time per sample (s), in the process that asked
    """

    index: NDArray[np.int64]
    recoverable: FloatArray
    reasons: tuple[str, ...]
    solves: NDArray[np.int64]
    wall_time_s: FloatArray

    def __len__(self) -> int:
        return int(self.index.size)

    def to_json(self) -> list[dict[str, Any]]:
        """One record per sample asked, for ``oracle.json``."""
        out = []
        for k in range(len(self)):
            v = self.recoverable[k]
            out.append(
                {
                    "index": int(self.index[k]),
                    "recoverable": None if np.isnan(v) else bool(v),
                    "reason": self.reasons[k],
                    "solves": int(self.solves[k]),
                    "wall_time_s": float(self.wall_time_s[k]),
                }
            )
        return out


def _ask_one(
    scenario: Scenario,
    nominal: Solution,
    margin: float,
    ctx: CampaignContext,
    start: int,
    stop: int,
) -> dict[str, Any]:
    """The oracle on samples ``start .. stop-1`` (an executor task: picklable by reference)."""
    p = sample(ctx.scenario_name, ctx.factor, ctx.seed, range(start, stop), ctx.ranges, ctx.inertia)
    x0 = initial_states(ctx, p)
    verdicts, reasons, solves, times = [], [], [], []
    for k in range(len(p)):
        plant = PlantModel(
            inertia=ctx.inertia,
            orbit_rate=ctx.orbit_rate,
            h_sat=ctx.h_sat,
            inertia_error=p.inertia_error[k],
            bias_torque=p.bias_torque[k],
            torque_max=ctx.torque_max,
        )
        r = recoverable(scenario, x0[k], plant, nominal=nominal, margin=margin)
        verdicts.append(np.nan if r.recoverable is None else float(r.recoverable))
        reasons.append(r.reason)
        solves.append(r.solves)
        times.append(r.wall_time_s)
    return {"recoverable": verdicts, "reasons": reasons, "solves": solves, "times": times}


def ask(
    scenario: Scenario,
    nominal: Solution,
    ctx: CampaignContext,
    indices: ArrayLike,
    *,
    workers: int = 1,
    margin: float = DEFAULT_MARGIN,
    progress: Callable[[int, int], None] | None = None,
) -> OracleVerdicts:
    """Ask :func:`zpm.recoverable` about the samples ``indices`` of the campaign ``ctx``.

    ``scenario`` and ``nominal`` are the campaign's (the nominal warm-starts every
    search).  ``workers > 1`` asks in that many forked processes, one sample per task.
    ``progress(done, total)`` is called after each sample.
    """
    idx = np.unique(np.asarray(indices, dtype=np.int64).reshape(-1))
    if idx.size and (idx[0] < 0):
        raise CampaignError(f"indices: sample indices must be >= 0, got {int(idx[0])}")
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise CampaignError(f"workers: must be a positive integer, got {workers!r}")
    task = functools.partial(_ask_one, scenario, nominal, float(margin))
    chunks = [(int(i), int(i) + 1) for i in idx]
    runs = (
        run_pool(task, ctx, chunks, workers)
        if workers > 1 and len(chunks) > 1
        else run_in_process(task, ctx, chunks)
    )
    got: dict[int, dict[str, Any]] = {}
    for start, _stop, result in runs:
        got[start] = result
        if progress is not None:
            progress(len(got), len(chunks))
    rows = [got[int(i)] for i in idx]
    return OracleVerdicts(
        index=idx,
        recoverable=np.array([r["recoverable"][0] for r in rows], dtype=float),
        reasons=tuple(r["reasons"][0] for r in rows),
        solves=np.array([r["solves"][0] for r in rows], dtype=np.int64),
        wall_time_s=np.array([r["times"][0] for r in rows], dtype=float),
    )


def recoverable_column(flown: ArrayLike, verdicts: OracleVerdicts) -> FloatArray:
    """Per sample: 1 where ``flown`` (some flight did not fail) or the oracle found a plan,
    0 where it proved none exists, NaN where it is undecided or was not asked.

    ``flown`` is indexed by sample index (``flown[i]`` for sample ``i``).
    """
    ok = np.asarray(flown, dtype=bool).reshape(-1)
    col = np.where(ok, 1.0, np.nan)
    inside = verdicts.index < ok.size
    col[verdicts.index[inside]] = np.where(
        ok[verdicts.index[inside]], 1.0, verdicts.recoverable[inside]
    )
    return col


def oracle_summary(
    failed_by_mode: Mapping[str, ArrayLike],
    verdicts: OracleVerdicts,
    window_axes: tuple[ArrayLike, ArrayLike] | None = None,
) -> dict[str, Any]:
    """The oracle's counts for one campaign flown by the modes of ``failed_by_mode``.

    ``failed_by_mode[mode][i]`` says whether mode's flight of sample ``i`` failed.

    * ``unrecoverable``: samples every mode fails and the oracle did not find recoverable
      (proved, undecided, or not asked);
    * ``proved``: of those, the ones with a proof; ``undecided``: the rest that were asked;
    * ``misses``: samples the oracle did not find recoverable although some mode flies
      them (an oracle weakness; the target is 0);
    * ``window`` (when ``window_axes = (attitude_deg, rate_mdeg_s)`` are given): the
      uncertainty window of :func:`~zpm.campaign.analysis.uncertainty_window` with
      "unrecoverable" as the failure.
    """
    if not failed_by_mode:
        raise CampaignError("failed_by_mode: give at least one mode's failures")
    failed = np.array([np.asarray(f, dtype=bool).reshape(-1) for f in failed_by_mode.values()])
    n = failed.shape[1]
    flown_by_some = ~failed.all(axis=0)
    col = recoverable_column(flown_by_some, verdicts)
    asked = np.zeros(n, dtype=bool)
    asked[verdicts.index[verdicts.index < n]] = True
    verdict = np.full(n, np.nan)
    verdict[verdicts.index[verdicts.index < n]] = verdicts.recoverable[verdicts.index < n]
    not_found = asked & (verdict != 1.0)
    out: dict[str, Any] = {
        "samples": int(n),
        "asked": int(asked.sum()),
        "unrecoverable": int(np.sum(col != 1.0)),
        "proved": int(np.sum(~flown_by_some & (verdict == 0.0))),
        "undecided": int(np.sum(~flown_by_some & asked & np.isnan(verdict))),
        "not_asked": int(np.sum(~flown_by_some & ~asked)),
        "misses": int(np.sum(not_found & flown_by_some)),
        "miss_indices": [int(i) for i in np.flatnonzero(not_found & flown_by_some)],
        "median_wall_time_s": float(np.median(verdicts.wall_time_s)) if len(verdicts) else None,
        "total_wall_time_s": float(np.sum(verdicts.wall_time_s)),
    }
    if window_axes is not None:
        att, rate = window_axes
        out["window"] = uncertainty_window(att, rate, col != 1.0)
    return out


def failed_samples(
    failed_by_mode: Mapping[str, ArrayLike], modes: Sequence[str] | None = None
) -> NDArray[np.int64]:
    """Indices of the samples every mode of ``modes`` (default: all) fails."""
    names = list(failed_by_mode) if modes is None else list(modes)
    rows = [np.asarray(failed_by_mode[m], dtype=bool).reshape(-1) for m in names]
    return np.flatnonzero(np.logical_and.reduce(rows)).astype(np.int64)


def study_oracle(
    scenario: Scenario,
    nominal: Solution,
    plan: Sequence[Any],
    columns: dict[str, dict[str, Any]],
    seed: int,
    recommended: str | None,
    *,
    workers: int = 1,
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """The oracle's entry of every campaign group of a study (``study.json`` ``oracle``).

    ``plan`` are the study's :class:`~zpm.study.CampaignSpec` (key ``<group>-<mode>``),
    ``columns`` each campaign's per-sample table.  Per group (``attitude``, …,
    ``inertia05``, ``inertia10``, ``bias``), the modes flown at the group's full sample
    count decide which samples fail; the oracle is asked about the samples the
    ``recommended`` mode fails (every mode's failures when it was not flown), which
    holds every sample all modes fail, so :func:`oracle_summary` can count both the
    unrecoverable samples and the oracle's misses.  The window group also gets the
    oracle's window.
    """
    from zpm.campaign.runner import build_context
    from zpm.modes import OPEN

    groups: dict[str, list[Any]] = {}
    for spec in plan:
        groups.setdefault(spec.key[: -len(spec.guidance) - 1], []).append(spec)
    out: dict[str, Any] = {}
    for group, specs in groups.items():
        tables = {s.guidance: columns[s.key] for s in specs if s.key in columns}
        n = max(len(t["index"]) for t in tables.values())
        failed: dict[str, NDArray[np.bool_]] = {}
        for mode, table in tables.items():
            if len(table["index"]) != n:
                continue  # flown on fewer samples (re-optimisation): not every sample's verdict
            flags = np.zeros(n, dtype=bool)
            flags[np.asarray(table["index"], dtype=np.int64)] = np.asarray(table["saturated"]) > 0
            failed[mode] = flags
        asking = recommended if recommended in failed else None
        indices = (
            failed[asking] if asking is not None else np.logical_and.reduce(list(failed.values()))
        )
        spec = specs[0]
        ctx = build_context(scenario, nominal, spec.factor, seed, ranges=spec.ranges, guidance=OPEN)
        todo = np.flatnonzero(indices)
        if progress is not None:
            progress(f"oracle {group}: {todo.size} of {n} samples to decide")
        verdicts = ask(scenario, nominal, ctx, todo, workers=workers)
        axes = None
        if spec.factor == "window":
            table = tables[next(iter(failed))]
            order = np.argsort(np.asarray(table["index"], dtype=np.int64))
            axes = (
                np.asarray(table["attitude_deg"])[order],
                np.asarray(table["rate_mdeg_s"])[order],
            )
        entry = oracle_summary(failed, verdicts, axes)
        entry["asked_for"] = asking or "every mode"
        entry["modes"] = sorted(failed)
        entry["verdicts"] = verdicts.to_json()
        out[group] = entry
    return out


#: The oracle's per-sample file of a campaign run with ``--oracle``, beside samples.csv.
ORACLE_CSV = "oracle.csv"


def campaign_oracle(
    out_dir: str | os.PathLike[str],
    scenario: Scenario,
    nominal: Solution,
    ctx: CampaignContext,
    columns: Mapping[str, Any],
    *,
    workers: int = 1,
) -> dict[str, Any]:
    """Ask the oracle about every failed sample of a finished campaign, and write it down.

    ``out_dir/oracle.csv`` gets one row per sample: ``index``, ``recoverable`` (1, 0 or
    nan, see the module docstring), and for the samples asked the oracle's ``solves``,
    ``wall_time_s`` and ``reason``.  ``campaign.json`` gains ``unrecoverable`` (failed
    samples the oracle found no plan for) and ``oracle`` (:func:`oracle_summary`'s
    counts).  Returns that summary.
    """
    import json
    from pathlib import Path

    from zpm.files import atomic_write_text

    out = Path(out_dir)
    index = np.asarray(columns["index"], dtype=np.int64)
    n = int(index.size)
    failed = np.zeros(n, dtype=bool)
    failed[index] = np.asarray(columns["saturated"]) > 0
    verdicts = ask(scenario, nominal, ctx, np.flatnonzero(failed), workers=workers)
    col = recoverable_column(~failed, verdicts)
    asked = {int(i): k for k, i in enumerate(verdicts.index)}
    lines = ["index,recoverable,solves,wall_time_s,reason"]
    for i in range(n):
        value = "nan" if np.isnan(col[i]) else str(int(col[i]))
        if i in asked:
            k = asked[i]
            reason = verdicts.reasons[k].replace('"', "'")
            lines.append(
                f'{i},{value},{int(verdicts.solves[k])},{float(verdicts.wall_time_s[k])!r},"{reason}"'
            )
        else:
            lines.append(f"{i},{value},,,")
    atomic_write_text(out / ORACLE_CSV, "\n".join(lines) + "\n")
    summary = oracle_summary({ctx.guidance: failed}, verdicts)
    summary.pop("miss_indices")
    summary.pop("misses")  # one mode: every sample asked is one it fails
    path = out / "campaign.json"
    data = json.loads(path.read_text())
    data["unrecoverable"] = summary["unrecoverable"]
    data["oracle"] = {**summary, "file": ORACLE_CSV}
    atomic_write_text(path, json.dumps(data, indent=2, allow_nan=False) + "\n")
    return summary
