"""Real-time correction benchmarks (``make bench``): corrections against re-optimisation.

Measured side by side in one process, on the 12A.1 formulation-S nominal at
the default orders, over perturbed measured states at the default update
times (every 1000 s):

* full correction (interpolate, linearise, assemble, solve, recover
  commands) for NOC and MPC — target ≤ 5 ms median;
* precomputed-gain update (one matrix–vector product to 100–600 commands)
  — target ≤ 50 µs; and the same update after 10 ms of idling, with a bare
  product of the same size for scale (no target: it measures the machine);
* the bound-aware convex correction (solve and commands; its per-update grid
  set-up is timed apart) — target ≤ 10 ms median and ≤ 30 ms p99;
* real-time re-optimisation (capped, falling back on the bound-aware
  correction; the whole update timed) — target ≤ 0.2 s median and ≤ 0.3 s
  p99, no update without a plan, on both scenarios;
* their ratios, with σ/mean and p99 of each;
* a 250-sample NOC-corrected campaign with updates every 1000 s — target
  ≤ 5 s wall, and its open-loop twin for the ratio.

Usage: ``python benchmarks/corrections.py [--quick] [--out FILE]``.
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
from zpm.correction.corrector import Corrector
from zpm.correction.timing import timing_study
from zpm.nominal import solve

TARGETS_S = {
    "noc": 5e-3, "mpc": 5e-3, "noc_gain": 50e-6, "mpc_gain": 50e-6, "bounded": 10e-3,
    "reopt": 0.2,
}  # fmt: skip
P99_TARGETS_S = {"bounded": 30e-3, "reopt": 0.3}


def campaign_times(sc: Any, nominal: Any, repeat: int) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for guidance in ("open", "noc"):
        ctx = build_context(sc, nominal, "attitude", 0, guidance=guidance)
        walls = []
        for _ in range(repeat):
            with tempfile.TemporaryDirectory() as d:
                t0 = time.perf_counter()
                res = run_campaign(ctx, 250, Path(d) / "c", chunk_size=250, progress=False)
                walls.append(time.perf_counter() - t0)
        out[guidance] = {
            "median_s": statistics.median(walls),
            "repeats": repeat,
            "failures": res.summary["failures"],
        }
    out["noc_over_open"] = out["noc"]["median_s"] / out["open"]["median_s"]
    return out


def idle_gain_updates(sc: Any, nominal: Any, samples: int) -> dict[str, float]:
    """Gain updates each after 10 ms of idling (how a flight loop would call them).

    Back-to-back repeats (the table) keep caches and the core warm; on a shared
    VM the first computation after an idle period is several times slower,
    whatever it is — a bare (10 × 4200) product is measured alongside for scale.
    """
    gain = Corrector(nominal, sc, "noc").gain(0.0)
    x = nominal.state_at(0.0)[0][:10] + np.r_[1e-5, 0, 0, 100.0, 0, 0, 0, 0, 0, 0]
    g = np.ones((10, 4200))
    v = np.ones(10)
    upd, bare = [], []
    for _ in range(samples):
        time.sleep(0.01)
        t0 = time.perf_counter()
        gain.commands(x)
        upd.append(time.perf_counter() - t0)
        time.sleep(0.01)
        t0 = time.perf_counter()
        v @ g
        bare.append(time.perf_counter() - t0)
    return {
        "gain_update_median_s": statistics.median(upd),
        "bare_product_median_s": statistics.median(bare),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer cases and repeats")
    parser.add_argument("--out", type=Path, default=Path("zpm-out/bench-corrections.json"))
    args = parser.parse_args(argv)
    sc = scenario.load("iss-12a1-yaw90")
    nominal = solve(sc, "slack")
    study = timing_study(sc, nominal, cases=3 if args.quick else 8, repeats=3 if args.quick else 5)
    print(
        f"{'method':<10} {'median':>10} {'mean':>10} {'sigma/mean':>11} {'p99':>10} {'count':>6}"
        f"  {'ratio to reopt':>15}  target"
    )
    for m, st in study["methods"].items():
        if st["count"] == 0:
            continue
        ratio = study["ratio_to_reopt_median"].get(m)
        target = TARGETS_S[m]
        verdict = "ok" if st["median_s"] <= target else "MISSED"
        if m in P99_TARGETS_S:
            p99_ok = st["p99_s"] <= P99_TARGETS_S[m]
            verdict += f"; p99 <= {P99_TARGETS_S[m] * 1e3:g} ms {'ok' if p99_ok else 'MISSED'}"
        print(
            f"{m:<10} {st['median_s'] * 1e3:>8.3f}ms {st['mean_s'] * 1e3:>8.3f}ms "
            f"{st['std_s'] / st['mean_s']:>11.2f} {st['p99_s'] * 1e3:>8.3f}ms {st['count']:>6}"
            f"  {'' if ratio is None else f'{ratio:.2e}':>15}  <= {target * 1e3:g} ms {verdict}"
        )
    idle = idle_gain_updates(sc, nominal, 20 if args.quick else 100)
    print(
        f"after 10 ms idle: NOC gain update (600 commands) {idle['gain_update_median_s'] * 1e6:.0f}"
        f" us median; a bare (10 x 4200) product {idle['bare_product_median_s'] * 1e6:.0f} us"
    )
    info = study["reopt"]
    print(
        f"reopt: {info['fallbacks']} of {study['methods']['reopt']['count']} updates fell back "
        f"({info['fallback_reasons']}); updates without a plan: {study['failures']['reopt']} "
        f"({'ok' if study['failures']['reopt'] == 0 else 'MISSED'})"
    )
    sc13 = scenario.load("iss-13a1-recovery")
    study13 = timing_study(
        sc13, solve(sc13, "slack"), cases=3 if args.quick else 5, repeats=1,
        methods=("bounded", "reopt"),
    )  # fmt: skip
    st13, info13 = study13["methods"]["reopt"], study13["reopt"]
    print(
        f"13A.1 reopt: median {st13['median_s'] * 1e3:.0f} ms, p99 {st13['p99_s'] * 1e3:.0f} ms "
        f"(<= 300 ms {'ok' if st13['p99_s'] <= 0.3 else 'MISSED'}), "
        f"{info13['fallbacks']} of {st13['count']} fell back ({info13['fallback_reasons']}); "
        f"without a plan: {study13['failures']['reopt']}; bound-aware median "
        f"{study13['methods']['bounded']['median_s'] * 1e3:.1f} ms"
    )
    camp = campaign_times(sc, nominal, 2 if args.quick else 5)
    print(
        f"250-sample attitude campaign: open {camp['open']['median_s']:.2f} s, "
        f"NOC every 1000 s {camp['noc']['median_s']:.2f} s (<= 5 s "
        f"{'ok' if camp['noc']['median_s'] <= 5 else 'MISSED'}), "
        f"ratio {camp['noc_over_open']:.2f}; "
        f"failures open {camp['open']['failures']}, NOC {camp['noc']['failures']}"
    )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    meta = {"zpm": __version__, "python": sys.version.split()[0]}
    args.out.write_text(
        json.dumps(
            {
                "meta": meta,
                "timing": study,
                "timing_13a1": study13,
                "idle": idle,
                "campaign": camp,
                "targets_s": TARGETS_S,
                "p99_targets_s": P99_TARGETS_S,
            },
            indent=1,
        )
    )
    setup = study["gain_precompute"].get("bounded")
    if setup:
        print(f"bounded grid set-up per update time: {setup['median_s'] * 1e3:.1f} ms median")
    print(f"results: {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
