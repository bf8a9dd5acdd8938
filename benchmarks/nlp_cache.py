"""First solve in a fresh process, with a cold and a warm NLP cache, side by side.

Every measurement runs in a new Python process (what a command, a test worker or
a campaign worker pays), for both built-in scenarios and both formulations at
the scenario's default mesh:

* ``cold`` — an empty cache directory: the NLP's functions are built (and stored);
* ``warm`` — the directory a previous process filled: they are loaded;
* ``off``  — ``ZPM_CACHE_DIR=off``: built in memory, nothing stored.

Each process reports the time of its first :func:`zpm.nominal.solve` (the NLP
build or load, IPOPT's set-up and the solve, after ``import zpm`` and loading
the scenario) and of a repeat in the same process, in wall and in CPU time (the
process's own, which a shared machine's load disturbs less).  The three conditions are
interleaved run by run, so a change of machine load hits them alike; medians and
the min–max spread over ``--repeat`` runs are printed.  ``first-rep`` is each
process's first solve less its repeat: what the process pays for setting up the
NLP (build or load, IPOPT's first instance), the quantity the cache changes, and
one a machine's load shifts less than the solve itself.  The wall time of the
command ``zpm solve`` (imports, solve, ``nominal.json`` and three figures) is
measured the same way, cold and warm.

Usage: ``python benchmarks/nlp_cache.py [--repeat N] [--quick] [--out FILE]``
(``--quick``: 12A.1 only, no ``zpm solve``).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

#: issue 18: the first solve in a fresh process with a warm cache (s)
TARGETS = {"iss-12a1-yaw90": 0.15, "iss-13a1-recovery": 0.7}
SCENARIOS = ("iss-12a1-yaw90", "iss-13a1-recovery")
FORMULATIONS = ("slack", "inequality")
CONDITIONS = ("cold", "warm", "off")

_CHILD = """
import json, sys, time
from zpm import scenario
from zpm.nominal import problem
sc = scenario.load(sys.argv[1])
t0, c0 = time.perf_counter(), time.process_time()
problem.solve(sc, sys.argv[2])
first, first_cpu = time.perf_counter() - t0, time.process_time() - c0
t0, c0 = time.perf_counter(), time.process_time()
sol = problem.solve(sc, sys.argv[2])
repeat, repeat_cpu = time.perf_counter() - t0, time.process_time() - c0
tr = problem._transcription_for(sc, sys.argv[2], problem.scenario_mesh(sc))
print(json.dumps({"first_s": first, "repeat_s": repeat, "build_s": tr.build_time_s,
                  "build_cpu_s": tr.build_cpu_s,
                  "overhead_s": first - repeat, "overhead_cpu_s": first_cpu - repeat_cpu,
                  "first_cpu_s": first_cpu, "repeat_cpu_s": repeat_cpu,
                  "from_cache": tr.from_cache, "iterations": sol.iterations}))
"""


def _child_env(cache_root: str) -> dict[str, str]:
    env = dict(os.environ)
    env["ZPM_CACHE_DIR"] = cache_root
    return env


def _first_solve(name: str, formulation: str, cache_root: str) -> dict[str, Any]:
    out = subprocess.run(
        [sys.executable, "-c", _CHILD, name, formulation],
        env=_child_env(cache_root),
        capture_output=True,
        text=True,
        check=True,
    )
    return dict(json.loads(out.stdout.strip().splitlines()[-1]))


def _zpm_solve_wall(name: str, cache_root: str, out_dir: Path) -> float:
    cmd = [sys.executable, "-m", "zpm.cli", "solve", name, "--out", str(out_dir), "--force"]
    t0 = time.perf_counter()
    subprocess.run(cmd, env=_child_env(cache_root), capture_output=True, check=True)
    return time.perf_counter() - t0


def _summary(values: list[float]) -> dict[str, float]:
    return {"median": statistics.median(values), "min": min(values), "max": max(values)}


def bench_first_solves(name: str, formulation: str, repeat: int) -> dict[str, Any]:
    runs: dict[str, list[dict[str, Any]]] = {c: [] for c in CONDITIONS}
    with tempfile.TemporaryDirectory(prefix="zpm-bench-warm-") as warm_root:
        _first_solve(name, formulation, warm_root)  # fills the warm cache
        for _ in range(repeat):
            with tempfile.TemporaryDirectory(prefix="zpm-bench-cold-") as cold_root:
                runs["cold"].append(_first_solve(name, formulation, cold_root))
            runs["warm"].append(_first_solve(name, formulation, warm_root))
            runs["off"].append(_first_solve(name, formulation, "off"))
    assert all(r["from_cache"] for r in runs["warm"]), "warm runs did not load the cache"
    assert not any(r["from_cache"] for r in runs["cold"] + runs["off"])
    return {
        "scenario": name,
        "formulation": formulation,
        "repeats": repeat,
        "iterations": runs["warm"][0]["iterations"],
        **{
            f"{c}_{what}": _summary([r[f"{what}_s"] for r in runs[c]])
            for c in CONDITIONS
            for what in ("first", "build", "first_cpu", "build_cpu", "overhead", "overhead_cpu")
        },
        "repeat_solve": _summary([r["repeat_s"] for c in CONDITIONS for r in runs[c]]),
        "repeat_solve_cpu": _summary([r["repeat_cpu_s"] for c in CONDITIONS for r in runs[c]]),
    }


def bench_zpm_solve(name: str, repeat: int) -> dict[str, Any]:
    cold, warm = [], []
    with (
        tempfile.TemporaryDirectory(prefix="zpm-bench-warm-") as warm_root,
        tempfile.TemporaryDirectory(prefix="zpm-bench-out-") as out,
    ):
        _zpm_solve_wall(name, warm_root, Path(out))
        for _ in range(repeat):
            with tempfile.TemporaryDirectory(prefix="zpm-bench-cold-") as cold_root:
                cold.append(_zpm_solve_wall(name, cold_root, Path(out)))
            warm.append(_zpm_solve_wall(name, warm_root, Path(out)))
    return {
        "scenario": name,
        "command": "zpm solve",
        "cold": _summary(cold),
        "warm": _summary(warm),
    }


def _fmt(s: dict[str, float]) -> str:
    return f"{s['median']:6.3f} [{s['min']:.3f}–{s['max']:.3f}]"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--quick", action="store_true", help="12A.1 only, no zpm solve")
    parser.add_argument("--out", type=Path, default=Path("zpm-out/bench-nlp-cache.json"))
    args = parser.parse_args(argv)
    scenarios = SCENARIOS[:1] if args.quick else SCENARIOS
    rows = []
    print("first solve in a fresh process, s: median [min–max]; build = NLP build or load")
    header = f"{'scenario':18s} {'form':10s} {'cold':>22s} {'warm':>22s} {'off':>22s}"
    print(header + f" {'warm build':>22s} {'repeat':>22s}  target")
    for name in scenarios:
        for formulation in FORMULATIONS:
            row = bench_first_solves(name, formulation, args.repeat)
            rows.append(row)
            target = TARGETS[name]
            met = "met" if row["warm_first"]["median"] <= target else "MISSED"
            print(
                f"{name:18s} {formulation:10s} {_fmt(row['cold_first'])} "
                f"{_fmt(row['warm_first'])} {_fmt(row['off_first'])} "
                f"{_fmt(row['warm_build'])} {_fmt(row['repeat_solve'])}  ≤ {target} {met}",
                flush=True,
            )
            print(
                f"{'':18s} {'(CPU)':10s} {_fmt(row['cold_first_cpu'])} "
                f"{_fmt(row['warm_first_cpu'])} {_fmt(row['off_first_cpu'])} "
                f"{_fmt(row['warm_build_cpu'])} {_fmt(row['repeat_solve_cpu'])}",
                flush=True,
            )
            print(
                f"{'':18s} {'first-rep':10s} {_fmt(row['cold_overhead'])} "
                f"{_fmt(row['warm_overhead'])} {_fmt(row['off_overhead'])}",
                flush=True,
            )
            print(
                f"{'':18s} {'(CPU)':10s} {_fmt(row['cold_overhead_cpu'])} "
                f"{_fmt(row['warm_overhead_cpu'])} {_fmt(row['off_overhead_cpu'])}",
                flush=True,
            )
    if not args.quick:
        for name in scenarios:
            row = bench_zpm_solve(name, args.repeat)
            rows.append(row)
            print(f"zpm solve {name}: wall cold {_fmt(row['cold'])}  warm {_fmt(row['warm'])}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(rows, indent=1))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
