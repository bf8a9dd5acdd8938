"""Correction against re-optimisation compute time (method.md §7.4, issue "Real-time corrections").

Over a set of perturbed cases and update times, time each method on the
same measured states:

* ``noc`` / ``mpc`` — a full correction (interpolate, linearise, assemble,
  solve the TPBVP, recover the commands);
* ``noc_gain`` / ``mpc_gain`` — the flight-software update with gains
  precomputed for that update time (the precomputation is timed apart);
* ``bounded`` — the bound-aware convex correction (grid set-up of an update time
  is timed apart, as it is shared by every state measured then), commands included;
* ``reopt`` — the real-time re-optimisation update of
  :mod:`zpm.correction.reopt`: the bound-aware correction, then formulation S
  from the measured state warm-started from it and the nominal's
  multipliers, capped at ``max_iter`` iterations and ``time_budget_s`` of
  wall time; when it does not converge the correction is the update (a
  *fallback*, counted in ``fallbacks``).  Its time is the whole update's.
  ``failures`` counts updates that produced nothing to fly.
* ``scp`` — the recommended mode's update (:data:`zpm.modes.RECOMMENDED`,
  :mod:`zpm.correction.scp`): sequential convex re-planning from the measured
  state, from the nominal (every case is timed from the same plan on hand), with
  its single-flight latency budget, and the verified plan's commands; its grid
  set-up of an update time is timed apart, as ``bounded``'s.  An update that ends
  without a verified plan is a failure.

Times are wall-clock on this machine, single-threaded Python; compare
them as ratios measured in the same run.
"""

from __future__ import annotations

import time
from collections import Counter
from typing import TYPE_CHECKING, Any

import numpy as np

from zpm import attitude
from zpm.correction.bounded import BoundedCorrector
from zpm.correction.corrector import Corrector
from zpm.correction.guidance import DEFAULT_UPDATE_INTERVAL_S, timing_stats, update_schedule
from zpm.correction.laws import CorrectionError
from zpm.correction.reopt import DEFAULT_MAX_ITER, DEFAULT_TIME_BUDGET_S, Reoptimiser
from zpm.correction.scp import ScpPlanner
from zpm.nominal import Solution
from zpm.state import MOMENTUM, OMEGA, QUATERNION

if TYPE_CHECKING:
    from zpm.scenario import Scenario

METHODS = ("noc", "mpc", "noc_gain", "mpc_gain", "bounded", "reopt", "scp")


def measured_states(
    scenario: Scenario,
    nominal: Solution,
    times: np.ndarray,
    cases: int,
    seed: int,
    attitude_deg: float = 3.0,
    rate_mdeg_s: float = 2.0,
    momentum: float = 100.0,
) -> np.ndarray:
    """(cases, len(times), 10) perturbed states about the nominal (uniform per axis)."""
    rng = np.random.default_rng(seed)
    x_nom = nominal.state_at(times)[:, :10]
    out = np.empty((cases, times.size, 10))
    for c in range(cases):
        for k, x in enumerate(x_nom):
            euler = attitude.to_euler(x[QUATERNION]) + np.radians(
                rng.uniform(-1, 1, 3) * attitude_deg
            )
            out[c, k, QUATERNION] = attitude.from_euler(*euler)
            out[c, k, OMEGA] = x[OMEGA] + np.radians(rng.uniform(-1, 1, 3) * rate_mdeg_s * 1e-3)
            out[c, k, MOMENTUM] = x[MOMENTUM] + rng.uniform(-1, 1, 3) * momentum
    return out


# 9 parameters: zpm timing's options, each a keyword with its default (docs/cli.md).
def timing_study(
    scenario: Scenario,
    nominal: Solution,
    cases: int = 5,
    seed: int = 0,
    update_interval: float = DEFAULT_UPDATE_INTERVAL_S,
    repeats: int = 3,
    methods: tuple[str, ...] = METHODS,
    max_iter: int | None = DEFAULT_MAX_ITER,
    time_budget_s: float | None = DEFAULT_TIME_BUDGET_S,
) -> dict[str, Any]:
    """Compute-time statistics per method (mean, std, p99, median, count).

    Each (case, update time) is timed ``repeats`` times for the fast methods
    and once for ``reopt`` (``max_iter``, ``time_budget_s``: its caps).  Also
    returns the gain precomputation times and the ratios of the medians to
    ``reopt``'s.
    """
    times = update_schedule(nominal.t0, nominal.tf, update_interval)
    states = measured_states(scenario, nominal, times, cases, seed)
    samples: dict[str, list[float]] = {m: [] for m in methods}
    precompute: dict[str, list[float]] = {"noc_gain": [], "mpc_gain": [], "bounded": [], "scp": []}
    failures: dict[str, int] = {m: 0 for m in methods}
    correctors = {law: Corrector(nominal, scenario, law) for law in ("noc", "mpc")}
    for corr in correctors.values():
        corr.correct(float(times[0]), states[0, 0])  # warm caches before timing
    bounded = BoundedCorrector(nominal, scenario)
    reopt = Reoptimiser(scenario, nominal, bounded, max_iter=max_iter, time_budget_s=time_budget_s)
    scp = ScpPlanner(nominal, scenario)  # the single flight's planner: its latency budget
    fallbacks: list[str] = []
    if "reopt" in methods:  # build the capped IPOPT instance before timing
        reopt.prepare()
    command_times = np.arange(float(times[0]), nominal.tf, float(scenario.command_interval))
    for k, t_c in enumerate(times):
        if "bounded" in methods:
            t0 = time.perf_counter()
            bounded._grid(float(t_c))
            precompute["bounded"].append(time.perf_counter() - t0)
        if "scp" in methods:
            t0 = time.perf_counter()
            scp.prepare([float(t_c)])
            precompute["scp"].append(time.perf_counter() - t0)
        gains = {}
        for law in ("noc", "mpc"):
            if f"{law}_gain" in methods:
                t0 = time.perf_counter()
                gains[law] = correctors[law].gain(float(t_c))
                precompute[f"{law}_gain"].append(time.perf_counter() - t0)
        for c in range(cases):
            x = states[c, k]
            for law in ("noc", "mpc"):
                if law in methods:
                    for _ in range(repeats):
                        t0 = time.perf_counter()
                        correctors[law].correct(float(t_c), x).commands(
                            gains[law].command_map.times if law in gains else [float(t_c)],
                            scenario.inertia,
                            scenario.kd,
                        )
                        samples[law].append(time.perf_counter() - t0)
                if law in gains:
                    for _ in range(repeats):
                        t0 = time.perf_counter()
                        gains[law].commands(x)
                        samples[f"{law}_gain"].append(time.perf_counter() - t0)
            if "bounded" in methods:
                cmd_times = command_times[command_times >= t_c - 1e-9]
                for _ in range(repeats):
                    t0 = time.perf_counter()
                    try:
                        plan = bounded.correct(float(t_c), x)
                    except CorrectionError:
                        failures["bounded"] += 1
                        continue
                    plan.correction.commands(cmd_times, scenario.inertia, scenario.kd)
                    samples["bounded"].append(time.perf_counter() - t0)
            if "reopt" in methods:
                reopt.latest = nominal  # every case is timed from the same plan on hand
                out = reopt.update(float(t_c), x)
                if out.plan is None:
                    failures["reopt"] += 1
                    continue
                if out.fallback:
                    fallbacks.append(out.cause)
                samples["reopt"].append(out.compute_time_s)
            if "scp" in methods:
                cmd_times = command_times[command_times >= t_c - 1e-9]
                for _ in range(repeats):
                    t0 = time.perf_counter()
                    got = scp.plan(float(t_c), x)
                    if got.correction is None:
                        failures["scp"] += 1
                        continue
                    got.correction.commands(cmd_times, scenario.inertia, scenario.kd)
                    samples["scp"].append(time.perf_counter() - t0)
    stats = {m: timing_stats(samples[m]) for m in methods}
    ratios = {}
    reopt_median = stats.get("reopt", {}).get("median_s")
    for m in methods:
        med = stats[m]["median_s"]
        if m != "reopt" and med is not None and reopt_median:
            ratios[m] = float(med) / float(reopt_median)
    return {
        "scenario": getattr(scenario, "name", "?"),
        "cases": cases,
        "seed": seed,
        "update_interval_s": update_interval,
        "update_times_s": [float(t) for t in times],
        "repeats": repeats,
        "methods": stats,
        "gain_precompute": {m: timing_stats(v) for m, v in precompute.items() if v},
        "ratio_to_reopt_median": ratios,
        "failures": failures,
        "reopt": {
            "max_iter": max_iter,
            "time_budget_s": time_budget_s,
            "fallbacks": len(fallbacks),
            "fallback_reasons": dict(Counter(fallbacks)),  # by ReoptOutcome.cause
        },
    }
