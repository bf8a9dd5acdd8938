"""zpm benchmarks: nominal solve times, warm re-solves, plant simulation (``make bench``).

Every figure is a median over repeated runs measured in this one process,
and the comparisons are quoted as ratios measured side by side: the machines
are shared and noisy, lone absolute times are not worth much.

* ``cold build+solve`` — a fresh NLP build (what a new process pays) plus an
  IPOPT solve from the default initial guess (SPEC §5.4);
* ``cold solve`` — the same solve with the parametric NLP already built;
* ``warm re-solve`` — initial attitude perturbed by (0.5°, −0.4°, 0.6°),
  warm-started from the nominal (states, controls, multipliers);
* ``simulate`` — the nominal flown in the nonlinear plant at the default
  command interval (DOP853, rtol 1e-10).

Usage: ``python benchmarks/run.py [--quick] [--out FILE]``.
"""

from __future__ import annotations

import argparse
import dataclasses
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

from zpm import __version__, attitude, scenario
from zpm.nominal import problem, solve
from zpm.simulate import fly

TARGETS = {  # issue "Nominal ZPM design and flight", 12A.1 at the default order
    ("iss-12a1-yaw90", "cold build+solve"): 0.5,
    ("iss-12a1-yaw90", "warm re-solve"): 0.2,
    ("iss-12a1-yaw90", "simulate"): 0.5,
}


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
    for formulation in ("zpm", "slack"):
        for order, reps in ((sc.nodes, repeat), (2 * sc.nodes, fine_repeat)):
            nominal = solve(sc, formulation, order=order)

            cold_build, _ = _median_time(
                lambda o=order, f=formulation: solve(sc, f, order=o),
                reps,
                setup=problem.transcription.cache_clear,
            )
            cold, _ = _median_time(lambda o=order, f=formulation: solve(sc, f, order=o), reps)
            warm, _ = _median_time(
                lambda o=order, f=formulation, n=nominal: solve(
                    perturbed, f, order=o, warm_start=n
                ),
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
        if formulation == "zpm":
            base = solve(sc, "zpm")
            sim, _ = _median_time(lambda b=base: fly(sc, b), repeat)
            rows.append(
                {
                    "scenario": name,
                    "formulation": "zpm",
                    "order": sc.nodes,
                    "benchmark": "simulate",
                    "median_s": sim,
                    "repeats": repeat,
                    "command_interval_s": sc.command_interval,
                    "duration_s": sc.duration,
                }
            )
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="12A.1 only, fewer repeats")
    parser.add_argument("--out", type=Path, default=Path("zpm-out/benchmarks.json"))
    args = parser.parse_args(argv)
    if args.out.exists():
        stamp = time.strftime("%Y%m%d-%H%M%S")
        args.out = args.out.with_name(f"{args.out.stem}-{stamp}{args.out.suffix}")
    rows = bench_scenario("iss-12a1-yaw90", repeat=3 if args.quick else 7, fine_repeat=3)
    if not args.quick:
        rows += bench_scenario("iss-13a1-recovery", repeat=3, fine_repeat=1)
    by_key = {(r["scenario"], r["formulation"], r["order"], r["benchmark"]): r for r in rows}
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
            solve_t = by_key[(r["scenario"], "zpm", r["order"], "cold build+solve")]["median_s"]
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
    args.out.parent.mkdir(parents=True, exist_ok=True)
    meta = {
        "zpm": __version__,
        "python": sys.version.split()[0],
        "machine": platform.machine(),
        "processor_count": os.cpu_count(),
    }
    args.out.write_text(json.dumps({"meta": meta, "results": rows}, indent=1))
    print(f"results: {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
