"""Sensor-model cost benchmark (``make bench``): flights and campaigns with and without noise.

Issue 20's target: a flight or a campaign on the sensors (docs/method.md §12) costs at
most 2× the noise-free one, median wall time.  Measured in one process, the two
variants interleaved (noise-free, noisy, noise-free, …) so that a change of the
machine's load hits both alike:

* a single ``scp`` flight of 12A.1 (``fly_guided``), issue 20's fine sensors;
* a campaign chunk: 12A.1, inertia ±5 %, ``scp``, ``N`` samples in one chunk, in
  process (the batched filter's cost is shared by the chunk's samples).

Reports each variant's median and the per-pair ratios' median.  ``--paths`` measures
instead the filter's step (propagate and update, ``Navigator.filter_history`` in blocks
of 10 measurements as a campaign's 10-s command intervals give them) on its two paths,
Python floats and NumPy arrays, for a range of sample counts (interleaved the same way),
the measurement behind :data:`zpm.navigation.FLOAT_SAMPLES`.  Usage:
``python benchmarks/sensors.py [--quick] [--samples N] [--repeat R] [--paths] [--out FILE]``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from zpm import scenario
from zpm._version import __version__
from zpm.campaign.runner import build_context, run_campaign
from zpm.correction.guidance import fly_guided
from zpm.nominal import solve
from zpm.sensors import SensorModel

FINE = SensorModel(
    attitude_deg=0.01, rate_mdeg_s=0.05, gyro_bias_mdeg_s=0.01, momentum=10.0, rate_hz=1.0
)
TARGET_RATIO = 2.0


def _paired(run: Any, repeat: int) -> dict[str, Any]:
    """``run(sensors)`` timed ``repeat`` times per variant, interleaved."""
    walls: dict[str, list[float]] = {"noise_free": [], "noisy": []}
    for _ in range(repeat):
        for name, sensors in (("noise_free", None), ("noisy", FINE)):
            t0 = time.perf_counter()
            run(sensors)
            walls[name].append(time.perf_counter() - t0)
    ratios = [b / a for a, b in zip(walls["noise_free"], walls["noisy"], strict=True)]
    return {
        "walls_s": walls,
        "median_s": {k: statistics.median(v) for k, v in walls.items()},
        "ratio_median": statistics.median(ratios),
        "within_target": statistics.median(ratios) <= TARGET_RATIO,
    }


def _filter_paths(repeat: int, steps: int) -> dict[str, Any]:
    """µs per filter step and sample count on each path, medians of ``repeat`` interleaved runs."""
    from zpm.navigation import Navigator  # here: the rest of the benchmark runs on older zpm

    rng = np.random.default_rng(0)
    out: dict[str, Any] = {}
    for samples in (1, 2, 5, 8, 12, 16, 24, 50):
        z = np.zeros((samples, steps, 10))
        z[..., 0:3] = 2e-3 * rng.standard_normal((samples, 1, 3))
        z[..., 6:10] = rng.standard_normal((samples, steps, 4))
        z[..., 6:10] /= np.linalg.norm(z[..., 6:10], axis=-1, keepdims=True)
        walls: dict[str, list[float]] = {"floats": [], "numpy": []}
        for _ in range(repeat):
            for name in walls:
                nav = Navigator(FINE, 1.13e-3, samples, floats=name == "floats")
                nav.start(z[:, 0])
                t0 = time.perf_counter()
                if hasattr(nav, "filter_history"):  # blocks of 10 s, as a campaign's updates
                    for k in range(1, steps, 10):
                        nav.filter_history(1.0, z[:, k : k + 10])
                else:
                    for k in range(1, steps):
                        nav.propagate(1.0, z[:, k])
                        nav.update(z[:, k])
                walls[name].append((time.perf_counter() - t0) / (steps - 1) * 1e6)
        out[str(samples)] = {k: statistics.median(v) for k, v in walls.items()}
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer samples and repeats")
    parser.add_argument("--samples", type=int, default=None, help="campaign chunk size")
    parser.add_argument("--repeat", type=int, default=None, help="pairs per measurement")
    parser.add_argument(
        "--paths", action="store_true", help="the filter step on its two paths instead"
    )
    parser.add_argument("--out", type=Path, default=Path("zpm-out/bench-sensors.json"))
    args = parser.parse_args(argv)
    samples = args.samples or (5 if args.quick else 25)
    repeat = args.repeat or (1 if args.quick else 3)
    if args.paths:
        from zpm.navigation import FLOAT_SAMPLES

        paths = _filter_paths(max(repeat, 3), 200 if args.quick else 1000)
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(
            json.dumps({"zpm": __version__, "float_samples": FLOAT_SAMPLES, "us_per_step": paths})
            + "\n"
        )
        print(f"filter step, µs (FLOAT_SAMPLES = {FLOAT_SAMPLES}):")
        for n, m in paths.items():
            print(f"  {n:>3} samples: floats {m['floats']:8.1f}, numpy {m['numpy']:8.1f}")
        return 0
    sc = scenario.load("iss-12a1-yaw90")
    nominal = solve(sc, "slack")

    def flight(sensors: SensorModel | None) -> None:
        fly_guided(sc, nominal, "scp", sensors=sensors)

    prepared: dict[tuple[Any, ...], Any] = {}

    def campaign(sensors: SensorModel | None) -> None:
        ctx = build_context(
            sc, nominal, "inertia", 0, guidance="scp", prepared=prepared, sensors=sensors
        )
        with tempfile.TemporaryDirectory() as d:
            run_campaign(ctx, samples, Path(d) / "c", workers=1, chunk_size=samples, progress=False)

    out = {
        "zpm": __version__,
        "sensors": FINE.as_dict(),
        "target_ratio": TARGET_RATIO,
        "flight": _paired(flight, repeat),
        "campaign": {"samples": samples, **_paired(campaign, repeat)},
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=1) + "\n")
    for key in ("flight", "campaign"):
        m = out[key]
        print(
            f"{key}: noise-free {m['median_s']['noise_free']:.2f} s, noisy "
            f"{m['median_s']['noisy']:.2f} s, ratio {m['ratio_median']:.2f} "
            f"(target ≤ {TARGET_RATIO:g}: {'met' if m['within_target'] else 'NOT met'})"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
