"""Multi-segment LGL meshes against the single segment, and mesh convergence (``make bench``).

For each built-in scenario and formulation:

* ``side by side`` — the cold solve (NLP already built, default initial
  guess) on one segment of order ``solver.nodes`` (the pre-mesh default)
  and on each candidate
  mesh, median of ``--repeat`` runs in this one process, with the ratio to
  the single segment, the relative cost difference to it, the effort and
  the Hamiltonian variation ``std(H)/|mean(H)|`` of each;
* ``mesh convergence`` — :func:`zpm.nominal.convergence.mesh_convergence`
  at the scenario's default mesh and at a refined one (orders × 1.5): cost,
  peak |h|, Hamiltonian variation and costate variation.

Usage: ``python benchmarks/mesh.py [--quick] [--repeat R] [--out FILE]``.
"""

from __future__ import annotations

import argparse
import functools
import json
import statistics
import sys
import time
from pathlib import Path
from typing import Any

from zpm import scenario
from zpm.lgl import Mesh, mesh
from zpm.nominal import ConvergenceError, solve
from zpm.nominal.convergence import hamiltonian_variation, mesh_convergence
from zpm.nominal.problem import transcription

CANDIDATES: dict[str, list[Mesh]] = {
    "iss-12a1-yaw90": [mesh([12, 12]), mesh([10] * 4), mesh([8] * 3)],
    "iss-13a1-recovery": [
        mesh([40, 40]),
        mesh([16] * 6),
        mesh([12] * 8),
        mesh([10] * 10),
        mesh([8] * 12),
    ],
}
#: issue 11 targets for the default mesh
TARGETS = {"iss-13a1-recovery": 1.0, "iss-12a1-yaw90": 0.15}


def _median(fn: Any, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def side_by_side(name: str, repeat: int) -> list[dict[str, Any]]:
    sc = scenario.load(name)
    rows: list[dict[str, Any]] = []
    for formulation in ("inequality", "slack"):
        grids = [mesh(sc.nodes), *CANDIDATES[name]]
        base_time = base_cost = float("nan")
        for grid in grids:
            transcription(formulation, grid.orders[0] if grid.segments == 1 else grid)
            try:
                sol = solve(sc, formulation, mesh=grid)
            except ConvergenceError as err:  # e.g. too coarse: the slack invariant drifts
                rows.append(
                    {
                        "scenario": name,
                        "formulation": formulation,
                        "segments": list(grid.orders),
                        "failed": str(err),
                    }
                )
                continue
            median = _median(functools.partial(solve, sc, formulation, mesh=grid), repeat)
            if grid.segments == 1:
                base_time, base_cost = median, sol.cost
            rows.append(
                {
                    "scenario": name,
                    "formulation": formulation,
                    "segments": list(grid.orders),
                    "median_s": median,
                    "ratio_to_single": median / base_time,
                    "cost": sol.cost,
                    "cost_rel_diff_to_single": sol.cost / base_cost - 1.0,
                    "effort": sol.effort,
                    "peak_momentum": sol.peak_momentum,
                    "hamiltonian_variation": hamiltonian_variation(sol),
                    "iterations": sol.iterations,
                    "repeats": repeat,
                }
            )
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="12A.1 only")
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--out", type=Path, default=Path("zpm-out/mesh-benchmarks.json"))
    args = parser.parse_args(argv)
    names = ["iss-12a1-yaw90"] if args.quick else list(CANDIDATES)
    rows = [row for name in names for row in side_by_side(name, args.repeat)]
    print(
        f"{'scenario':20s} {'form':6s} {'segments':24s} {'median s':>9s} {'ratio':>6s} "
        f"{'d cost':>9s} {'H var':>8s} {'iter':>4s}"
    )
    for r in rows:
        if "failed" in r:
            print(
                f"{r['scenario']:20s} {r['formulation']:6s} {str(r['segments']):24s} {r['failed']}"
            )
            continue
        print(
            f"{r['scenario']:20s} {r['formulation']:6s} {str(r['segments']):24s} "
            f"{r['median_s']:9.3f} {r['ratio_to_single']:6.2f} "
            f"{r['cost_rel_diff_to_single']:9.1e} {r['hamiltonian_variation']:8.1e} "
            f"{r['iterations']:4d}"
        )
    checks = []
    for name in names:
        sc = scenario.load(name)
        for formulation in ("inequality", "slack"):
            c = mesh_convergence(sc, formulation)
            checks.append(c)
            ch, rf = c["chosen"], c["refined"]
            print(
                f"mesh convergence {name} {formulation}: {ch['segments']} -> {rf['segments']}: "
                f"cost {ch['cost']:.8g} / {rf['cost']:.8g} (change {c['cost_change']:.1e}), "
                f"peak |h| {ch['peak_momentum']:.6g} / {rf['peak_momentum']:.6g}, "
                f"H variation {ch['hamiltonian_variation']:.1e} / "
                f"{rf['hamiltonian_variation']:.1e}, "
                f"costate variation {c['costate_variation']:.1e}"
            )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(
        json.dumps(
            {"side_by_side": rows, "mesh_convergence": checks, "targets_s": TARGETS}, indent=1
        )
    )
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
