"""zpm benchmarks: nominal solve times, warm re-solves, plant simulation (``make bench``).

Every figure is a median over repeated runs measured in this one process,
and the comparisons are quoted as ratios measured side by side: the machines
are shared and noisy, lone absolute times are not worth much.

* ``cold build+solve`` — a fresh NLP build (what a new process pays) plus an
  IPOPT solve from the default initial guess (docs/method.md §5.4);
* ``cold solve`` — the same solve with the parametric NLP already built;
* ``warm re-solve`` — initial attitude perturbed by (0.5°, −0.4°, 0.6°),
  warm-started from the nominal (states, controls, multipliers);
* ``simulate`` — the nominal flown in the nonlinear plant at the default
  command interval (DOP853, rtol 1e-10).

Robustness campaigns (docs/method.md §8; 12A.1, ZPM nominal, open loop, factor
``attitude`` ±4°, seed 0; every run writes its full outputs — store, CSV,
JSON — into a fresh temporary directory):

* ``campaign 250`` — 250 samples in this process (one chunk) and on a local
  process pool of 2 workers (two chunks of 125);
* ``one by one`` — the same samples flown singly with the adaptive
  :func:`zpm.fly` (a subset, scaled per sample), and the throughput
  ratio of the campaign to it; also how closely the two agree;
* ``campaign 2000`` — 2,000 samples: in this process, local pool of 2
  workers, and Dask on a running ``LocalCluster`` of 2 single-threaded
  workers; the cluster's start-up (and shut-down) is timed on its own, and
  the Dask/local ratio is reported; also Dask with a cluster of its own per
  run (``--executor dask`` without ``--scheduler``: start-up included).

Usage: ``python benchmarks/run.py [--quick] [--only nominal|campaign] [--out FILE]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from zpm import attitude, scenario
from zpm._version import __version__
from zpm.nominal import problem, solve
from zpm.nominal.flight import fly
from zpm.plant.perturbation import perturbed_state

TARGETS = {  # issue "Nominal ZPM design and flight", 12A.1 at the default order
    ("iss-12a1-yaw90", "cold build+solve"): 0.5,
    ("iss-12a1-yaw90", "warm re-solve"): 0.2,
    ("iss-12a1-yaw90", "simulate"): 0.5,
}
#: issue "Robustness campaigns": a 250-sample 12A.1 campaign <= 2 s (aim 0.5 s), and
#: at least 100 x the throughput of flying the samples one by one.
CAMPAIGN_TARGET_S = 2.0
CAMPAIGN_AIM_S = 0.5
THROUGHPUT_AIM = 100.0
CAMPAIGN_SCENARIO = "iss-12a1-yaw90"
CAMPAIGN_FACTOR = "attitude"


def _median_time(
    fn: Callable[[], Any], repeat: int, setup: Callable[[], Any] | None = None
) -> tuple[float, list[float]]:
    times = []
    for _ in range(repeat):
        if setup is not None:
            setup()
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), times


def bench_scenario(name: str, repeat: int, fine_repeat: int) -> list[dict[str, Any]]:
    sc = scenario.load(name)
    dq = attitude.from_euler(*(sc.initial.euler + np.radians([0.5, -0.4, 0.6])))
    perturbed = dataclasses.replace(sc, initial=dataclasses.replace(sc.initial, quaternion=dq))
    rows: list[dict[str, Any]] = []
    for formulation in ("inequality", "slack"):
        for order, reps in ((sc.nodes, repeat), (2 * sc.nodes, fine_repeat)):
            nominal = solve(sc, formulation, order=order)

            cold_build, _ = _median_time(
                functools.partial(solve, sc, formulation, order=order),
                reps,
                setup=problem.transcription.cache_clear,
            )
            cold, _ = _median_time(functools.partial(solve, sc, formulation, order=order), reps)
            warm, _ = _median_time(
                functools.partial(solve, perturbed, formulation, order=order, warm_start=nominal),
                reps,
            )
            warm_sol = solve(perturbed, formulation, order=order, warm_start=nominal)
            cold_sol = solve(perturbed, formulation, order=order)
            for kind, value, extra in (
                ("cold build+solve", cold_build, {"iterations": nominal.iterations}),
                ("cold solve", cold, {"iterations": nominal.iterations}),
                (
                    "warm re-solve",
                    warm,
                    {
                        "iterations": warm_sol.iterations,
                        "cold_iterations_same_problem": cold_sol.iterations,
                    },
                ),
            ):
                rows.append(
                    {
                        "scenario": name,
                        "formulation": formulation,
                        "order": order,
                        "benchmark": kind,
                        "median_s": value,
                        "repeats": reps,
                        **extra,
                    }
                )
        if formulation == "inequality":
            base = solve(sc, "inequality")
            sim, _ = _median_time(functools.partial(fly, sc, base), repeat)
            rows.append(
                {
                    "scenario": name,
                    "formulation": "inequality",
                    "order": sc.nodes,
                    "benchmark": "simulate",
                    "median_s": sim,
                    "repeats": repeat,
                    "command_interval_s": sc.command_interval,
                    "duration_s": sc.duration,
                }
            )
    return rows


# ---------------------------------------------------------------------------
# robustness campaigns


def _campaign_once(ctx: Any, samples: int, **options: Any) -> tuple[float, dict[str, Any]]:
    """Wall time of one campaign into a fresh temporary directory, and its summary."""
    import shutil
    import tempfile

    from zpm.campaign.runner import run_campaign

    out = Path(tempfile.mkdtemp(prefix="zpm-bench-"))
    try:
        t0 = time.perf_counter()
        result = run_campaign(ctx, samples, out, progress=False, **options)
        return time.perf_counter() - t0, result.summary
    finally:
        shutil.rmtree(out, ignore_errors=True)


def _campaign_row(
    label: str, ctx: Any, samples: int, repeat: int, **options: Any
) -> tuple[dict[str, Any], dict[str, Any]]:
    times = []
    summary: dict[str, Any] = {}
    for _ in range(repeat):
        elapsed, summary = _campaign_once(ctx, samples, **options)
        times.append(elapsed)
    row = {
        "scenario": CAMPAIGN_SCENARIO,
        "benchmark": f"campaign {samples}",
        "how": label,
        "samples": samples,
        "median_s": statistics.median(times),
        "times_s": times,
        "repeats": repeat,
        "chunks": summary.get("chunks_computed"),
        "chunk_size": summary.get("chunk_size"),
        "in_process": summary.get("in_process"),
        "failures": summary.get("failures"),
        "per_sample_ms": 1e3 * statistics.median(times) / samples,
    }
    return row, summary


def _fly_one_by_one(sc: Any, nominal: Any, ctx: Any, count: int) -> dict[str, Any]:
    """Fly the first ``count`` campaign samples singly with the adaptive ``fly``."""
    from zpm.campaign.evaluate import evaluate
    from zpm.campaign.perturbations import sample

    p = sample(ctx.scenario_name, ctx.factor, ctx.seed, range(count), ctx.ranges, ctx.inertia)
    batched = evaluate(ctx, range(count))
    x0 = sc.initial.vector()
    peaks, saturated = [], []
    t0 = time.perf_counter()
    for k in range(count):
        # the campaign's commands: the scenario's command interval, as fly's default
        start = perturbed_state(x0, attitude_rad=p.attitude_rad[k], rate=p.rate[k])
        result = fly(sc, nominal, x0=start)
        peaks.append(result.peak_momentum_pct)
        saturated.append(result.saturated)
    elapsed = time.perf_counter() - t0
    return {
        "scenario": CAMPAIGN_SCENARIO,
        "benchmark": "one by one",
        "how": "zpm.fly, one at a time",
        "samples": count,
        "median_s": elapsed / count,
        "total_s": elapsed,
        "per_sample_ms": 1e3 * elapsed / count,
        "saturation_agreement": int(np.sum(np.asarray(saturated) == (batched["saturated"] > 0.5))),
        "max_abs_peak_pct_difference": float(
            np.max(np.abs(np.asarray(peaks) - batched["peak_momentum_pct"]))
        ),
    }


def _cluster_start_stop(workers: int) -> tuple[Any, Any, float]:
    import logging

    import distributed

    t0 = time.perf_counter()
    cluster = distributed.LocalCluster(
        n_workers=workers,
        threads_per_worker=1,
        processes=True,
        dashboard_address=None,
        scheduler_kwargs={"dashboard": False, "dashboard_address": "127.0.0.1:0"},
        silence_logs=logging.ERROR,
    )
    client = distributed.Client(cluster)
    client.wait_for_workers(workers)
    return cluster, client, time.perf_counter() - t0


def bench_campaigns(quick: bool) -> list[dict[str, Any]]:
    from zpm.campaign.runner import build_context

    sc = scenario.load(CAMPAIGN_SCENARIO)
    nominal = solve(sc, "inequality")
    ctx = build_context(sc, nominal, CAMPAIGN_FACTOR, seed=0)
    repeat = 3 if quick else 7
    rows: list[dict[str, Any]] = []
    _campaign_once(ctx, 250, workers=1)  # warm-up: imports, caches

    small, _ = _campaign_row("in-process", ctx, 250, repeat, workers=1, chunk_size=250)
    rows.append(small)
    pool, _ = _campaign_row("local, 2 workers", ctx, 250, repeat, workers=2, chunk_size=125)
    rows.append(pool)
    for r in (small, pool):
        r["target_s"] = CAMPAIGN_TARGET_S
        r["aim_s"] = CAMPAIGN_AIM_S
        r["meets_target"] = bool(r["median_s"] <= CAMPAIGN_TARGET_S)

    single = _fly_one_by_one(sc, nominal, ctx, 10 if quick else 20)
    single["throughput_ratio"] = single["per_sample_ms"] / small["per_sample_ms"]
    single["aim_ratio"] = THROUGHPUT_AIM
    rows.append(single)

    big_n = 2000
    big_repeat = 2 if quick else 3
    big, _ = _campaign_row("in-process", ctx, big_n, big_repeat, workers=1, chunk_size=big_n)
    rows.append(big)
    local, _ = _campaign_row("local, 2 workers", ctx, big_n, big_repeat, workers=2)
    rows.append(local)
    cluster, client, startup = _cluster_start_stop(2)
    try:
        address = cluster.scheduler_address
        _campaign_once(ctx, 250, executor="dask", scheduler=address)  # warm the workers
        dask_row, _ = _campaign_row(
            "Dask, running LocalCluster, 2 workers",
            ctx,
            big_n,
            big_repeat,
            executor="dask",
            scheduler=address,
        )
    finally:
        t0 = time.perf_counter()
        client.close()
        cluster.close()
        shutdown = time.perf_counter() - t0
    dask_row["ratio_to_local"] = dask_row["median_s"] / local["median_s"]
    dask_row["cluster_startup_s"] = startup
    dask_row["cluster_shutdown_s"] = shutdown
    rows.append(dask_row)
    # what `zpm campaign --executor dask` without --scheduler does: its own cluster per run
    own, _ = _campaign_row(
        "Dask, own LocalCluster (start-up incl.)",
        ctx,
        big_n,
        big_repeat,
        executor="dask",
        workers=2,
    )
    own["ratio_to_local"] = own["median_s"] / local["median_s"]
    rows.append(own)
    rows.append(
        {
            "scenario": CAMPAIGN_SCENARIO,
            "benchmark": "dask cluster",
            "how": "LocalCluster start-up + shut-down",
            "samples": 0,
            "median_s": startup + shutdown,
            "startup_s": startup,
            "shutdown_s": shutdown,
            "repeats": 1,
        }
    )
    return rows


def print_campaign_rows(rows: list[dict[str, Any]]) -> None:
    print()
    print(
        f"{'campaign (12A.1 attitude)':<26} {'how':<40} {'chunks':>6} {'median':>9}  "
        f"{'per sample':>10}  {'ratio':<26} target"
    )
    by = {(r["benchmark"], r["how"]): r for r in rows}
    for r in rows:
        ratio, verdict = "", ""
        if "target_s" in r:
            ok = "ok" if r["meets_target"] else "MISSED"
            aim = "aim met" if r["median_s"] <= r["aim_s"] else f"aim {r['aim_s']} s"
            verdict = f"<= {r['target_s']} s {ok} ({aim})"
        if r["benchmark"] == "one by one":
            ratio = f"campaign {r['throughput_ratio']:.0f} x faster"
            verdict = f"aim >= {r['aim_ratio']:.0f} x " + (
                "ok" if r["throughput_ratio"] >= r["aim_ratio"] else "MISSED"
            )
        if "ratio_to_local" in r:
            ratio = f"{r['ratio_to_local']:.2f} x local 2 workers"
        if r["benchmark"] == "campaign 2000" and r["how"] == "local, 2 workers":
            inproc = by.get(("campaign 2000", "in-process"))
            if inproc is not None:
                r["ratio_to_in_process"] = r["median_s"] / inproc["median_s"]
                ratio = f"{r['ratio_to_in_process']:.2f} x in-process"
        chunks = "" if r.get("chunks") is None else str(r["chunks"])
        per = f"{r['per_sample_ms']:.2f} ms" if "per_sample_ms" in r else ""
        print(
            f"{r['benchmark']:<26} {r['how'][:40]:<40} {chunks:>6} {r['median_s']:>8.3f}s  "
            f"{per:>10}  {ratio:<26} {verdict}"
        )
    cluster = by.get(("dask cluster", "LocalCluster start-up + shut-down"))
    if cluster is not None:
        print(
            f"Dask LocalCluster of 2 workers: start-up {cluster['startup_s']:.2f} s, "
            f"shut-down {cluster['shutdown_s']:.2f} s (paid by every run without --scheduler)"
        )
    single = by.get(("one by one", "zpm.fly, one at a time"))
    if single is not None:
        print(
            f"one by one vs campaign: saturated flags agree on {single['saturation_agreement']}"
            f"/{single['samples']} samples; max |peak % difference| "
            f"{single['max_abs_peak_pct_difference']:.2g} % of h_sat (batched RK4, 10-s steps, "
            "vs adaptive DOP853)"
        )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="12A.1 only, fewer repeats")
    parser.add_argument(
        "--only", choices=("nominal", "campaign"), help="run one section (default: both)"
    )
    parser.add_argument("--out", type=Path, default=Path("zpm-out/benchmarks.json"))
    args = parser.parse_args(argv)
    if args.out.exists():
        stamp = time.strftime("%Y%m%d-%H%M%S")
        args.out = args.out.with_name(f"{args.out.stem}-{stamp}{args.out.suffix}")
    rows: list[dict[str, Any]] = []
    if args.only != "campaign":
        rows = bench_scenario("iss-12a1-yaw90", repeat=3 if args.quick else 7, fine_repeat=3)
        if not args.quick:
            rows += bench_scenario("iss-13a1-recovery", repeat=3, fine_repeat=1)
    campaign_rows = bench_campaigns(args.quick) if args.only != "nominal" else []
    by_key = {(r["scenario"], r["formulation"], r["order"], r["benchmark"]): r for r in rows}
    if rows:
        print(
            f"{'scenario':<19} {'form':<6} {'N':>4} {'benchmark':<17} {'median':>9}  "
            f"{'ratio':<28} target"
        )
    for r in rows:
        key = (r["scenario"], r["formulation"], r["order"])
        ratio = ""
        if r["benchmark"] == "warm re-solve":
            cold = by_key[(*key, "cold solve")]["median_s"]
            r["ratio_to_cold_solve"] = r["median_s"] / cold
            ratio = f"{r['ratio_to_cold_solve']:.2f} x cold solve"
        elif r["benchmark"] == "cold build+solve":
            base = by_key.get(
                (r["scenario"], r["formulation"], r["order"] // 2, "cold build+solve")
            )
            if base is not None:
                r["ratio_to_default_order"] = r["median_s"] / base["median_s"]
                ratio = f"{r['ratio_to_default_order']:.1f} x order N"
        elif r["benchmark"] == "simulate":
            solve_t = by_key[(r["scenario"], "inequality", r["order"], "cold build+solve")][
                "median_s"
            ]
            r["ratio_to_cold_build_solve"] = r["median_s"] / solve_t
            ratio = f"{r['ratio_to_cold_build_solve']:.2f} x cold build+solve"
        target = (
            TARGETS.get((r["scenario"], r["benchmark"]))
            if r["order"] == scenario.load(r["scenario"]).nodes
            else None
        )
        verdict = ""
        if target is not None:
            r["target_s"] = target
            r["meets_target"] = bool(r["median_s"] <= target)
            verdict = f"<= {target} s {'ok' if r['meets_target'] else 'MISSED'}"
        print(
            f"{r['scenario']:<19} {r['formulation']:<6} {r['order']:>4} {r['benchmark']:<17} "
            f"{r['median_s']:>8.3f}s  {ratio:<28} {verdict}"
        )
    if campaign_rows:
        print_campaign_rows(campaign_rows)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    meta = {
        "zpm": __version__,
        "python": sys.version.split()[0],
        "machine": platform.machine(),
        "processor_count": os.cpu_count(),
    }
    args.out.write_text(
        json.dumps({"meta": meta, "results": rows, "campaign": campaign_rows}, indent=1)
    )
    print(f"results: {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
