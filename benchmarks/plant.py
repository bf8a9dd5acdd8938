"""The batched plant's derivative on small batches: sample by sample or on arrays (``make bench``).

:func:`zpm.plant.loop.batch_derivative` takes a batch of at most
:data:`~zpm.plant.loop.SMALL_BATCH` samples one sample at a time on Python floats,
a larger one on ``(S,)`` NumPy arrays; both give the same bits (tests/test_loop_paths.py).
This measures, in this one process and side by side (the two paths interleaved
run by run, so a change of machine load hits them alike):

* ``derivative`` — one call of each path for batches of ``S`` samples, µs: where
  the per-sample path stops paying (``SMALL_BATCH``);
* ``flight`` — :func:`zpm.plant.batch.simulate_batch` of the 12A.1 nominal, open
  loop, ``S`` attitude-perturbed starts, with each path, s: what a campaign chunk of
  that size pays, and the two flights' final states compared bit for bit.

Medians over ``--repeat`` runs; the load average is printed with them.

Usage: ``python benchmarks/plant.py [--repeat N] [--quick]``.
"""

from __future__ import annotations

import argparse
import functools
import os
import statistics
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from zpm import scenario
from zpm.control import nominal_commands
from zpm.nominal import solve
from zpm.plant import loop
from zpm.plant.batch import simulate_batch
from zpm.plant.perturbation import perturbed_state

SIZES = (2, 4, 8, 16, 24, 32, 48, 64, 250)
FLIGHT_SIZES = (4, 16, 24, 30)


def _timed(fn: Callable[[], Any], calls: int) -> float:
    t0 = time.perf_counter()
    for _ in range(calls):
        fn()
    return (time.perf_counter() - t0) / calls


def _paths(small: bool) -> None:
    # the per-sample path for every batch (small), or for none
    loop.SMALL_BATCH = 10**9 if small else 0


def bench_derivative(sc: scenario.Scenario, sizes: tuple[int, ...], repeat: int) -> None:
    rng = np.random.default_rng(0)
    print(f"{'S':>5} {'per-sample µs':>14} {'arrays µs':>10} {'ratio':>6}")
    for n in sizes:
        j = np.asarray(sc.inertia)[None] * (1.0 + 0.01 * rng.standard_normal((n, 3, 3)))
        prm = loop.loop_parameters(
            j, sc.inertia, sc.kp, sc.kd, sc.orbit_rate, sc.h_sat, np.zeros((n, 3))
        )
        x0 = np.array([sc.initial.vector()] * n).T.copy()
        x0[3:6] += 1e3 * rng.standard_normal((3, n))
        x = tuple(x0)
        qc, wc = tuple(sc.final.quaternion), tuple(sc.final.omega)
        runs: dict[bool, list[float]] = {True: [], False: []}
        for _ in range(repeat):
            for small in (True, False):
                _paths(small)
                f = loop.batch_derivative(prm, n)
                runs[small].append(_timed(functools.partial(f, x, qc, wc), max(20, 4000 // n)))
        per, arr = (1e6 * statistics.median(runs[s]) for s in (True, False))
        print(f"{n:>5} {per:>14.1f} {arr:>10.1f} {arr / per:>6.2f}")


def bench_flight(sc: scenario.Scenario, sizes: tuple[int, ...], repeat: int) -> None:
    nominal = solve(sc)
    cmd = nominal_commands(nominal, sc.inertia, sc.kd, sc.command_interval)
    target = loop.Target(
        np.asarray(sc.final.omega), np.asarray(sc.final.momentum), np.asarray(sc.final.quaternion)
    )
    rng = np.random.default_rng(1)
    print(f"{'S':>5} {'per-sample s':>13} {'arrays s':>9} {'ratio':>6} same bits")
    for n in sizes:
        x0 = np.array(
            [
                perturbed_state(sc.initial.vector(), np.radians(rng.uniform(-4, 4, 3)))
                for _ in range(n)
            ]
        )
        args = (x0, sc.t0, sc.tf, sc.inertia, np.zeros(3), sc.orbit_rate, sc.h_sat, sc.inertia)
        runs: dict[bool, list[float]] = {True: [], False: []}
        finals: dict[bool, Any] = {}
        for _ in range(repeat):
            for small in (True, False):
                _paths(small)
                t0 = time.perf_counter()
                res = simulate_batch(cmd, *args, sc.kp, sc.kd, target)
                runs[small].append(time.perf_counter() - t0)
                finals[small] = res.final_states
        per, arr = (statistics.median(runs[s]) for s in (True, False))
        same = np.array_equal(finals[True], finals[False])
        print(f"{n:>5} {per:>13.3f} {arr:>9.3f} {arr / per:>6.2f} {same}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--quick", action="store_true", help="fewer sizes, 3 repeats")
    a = ap.parse_args()
    repeat = 3 if a.quick else a.repeat
    sc = scenario.load("iss-12a1-yaw90")
    default = loop.SMALL_BATCH
    print(f"load average {os.getloadavg()[0]:.2f}; SMALL_BATCH = {default}")
    bench_derivative(sc, (4, 24, 64) if a.quick else SIZES, repeat)
    bench_flight(sc, (4,) if a.quick else FLIGHT_SIZES, repeat)
    loop.SMALL_BATCH = default
    print(f"load average {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
