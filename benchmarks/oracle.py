"""The recoverability oracle on the samples of one campaign (docs/method.md §11).

For the first N samples of a campaign (default: the 13A.1 window campaign, seed 0,
60 samples) build each perturbed initial state and true plant exactly as the
campaign's flight does (:func:`zpm.campaign.evaluate.evaluate`), ask
:func:`zpm.recoverable` whether it can be saved, and report how many are
recoverable, how many needed continuation, the time per sample and, for every
sample not found recoverable, why.  Times are wall times of this machine: on a
loaded machine say so.
Usage: ``python benchmarks/oracle.py [SCENARIO] [--factor F] [--samples N]
[--seed S] [--out F]``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

import zpm
from zpm import attitude
from zpm.campaign.perturbations import sample
from zpm.campaign.runner import build_context
from zpm.state import MOMENTUM, OMEGA, QUATERNION


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scenario", nargs="?", default="iss-13a1-recovery")
    parser.add_argument("--factor", default="window")
    parser.add_argument("--samples", type=int, default=60)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    s = zpm.load_scenario(args.scenario)
    t_nom = time.perf_counter()
    nominal = zpm.solve(s, "inequality")
    print(f"nominal (formulation Z): {time.perf_counter() - t_nom:.1f} s", flush=True)
    ctx = build_context(s, nominal, args.factor, args.seed)
    p = sample(
        ctx.scenario_name, ctx.factor, ctx.seed, range(args.samples), ctx.ranges, ctx.inertia
    )
    # the initial states and plants of zpm.campaign.evaluate.evaluate, line for line
    x0 = np.tile(ctx.x0, (len(p), 1))
    if p.attitude_rad.any():
        euler = attitude.to_euler(ctx.x0[QUATERNION])[None, :] + p.attitude_rad
        x0[:, QUATERNION] = attitude.from_euler(euler[:, 0], euler[:, 1], euler[:, 2])
    x0[:, OMEGA] += p.rate
    x0[:, MOMENTUM] += p.momentum
    att = np.degrees(attitude.error_angle(ctx.x0[None, QUATERNION], x0[:, QUATERNION]))
    rate = np.degrees(np.linalg.norm(p.rate, axis=1)) * 1e3
    rows = []
    for i in range(len(p)):
        plant = zpm.PlantModel(
            inertia=ctx.inertia,
            orbit_rate=ctx.orbit_rate,
            h_sat=ctx.h_sat,
            inertia_error=p.inertia_error[i],
            bias_torque=p.bias_torque[i],
            torque_max=ctx.torque_max,
        )
        r = zpm.recoverable(s, x0[i], plant, nominal=nominal)
        f = r.flight
        rows.append(
            {
                "index": i,
                "attitude_deg": float(att[i]),
                "rate_mdeg_s": float(rate[i]),
                "recoverable": r.recoverable,
                "continuation": r.continuation,
                "solves": r.solves,
                "wall_time_s": r.wall_time_s,
                "margin": r.margin,
                "plan_iterations": None if r.plan is None else r.plan.iterations,
                "flown_peak": None if f is None else f.peak_momentum,
                "final_attitude_error_deg": None if f is None else f.attitude_error_deg,
                "final_rate_error_mdeg_s": None if f is None else f.rate_error_mdeg_s,
                "final_momentum_error": None if f is None else f.momentum_error,
                "reason": r.reason,
            }
        )
        peak = "       -" if f is None else f"{f.peak_momentum:8.0f}"
        its = "   -" if r.plan is None else f"{r.plan.iterations:4d}"
        print(
            f"{i:4d} {att[i]:6.2f} deg {rate[i]:6.2f} mdeg/s  {str(r.recoverable):5s} "
            f"solves {r.solves:2d} cont {str(r.continuation):5s} iter {its} peak {peak} "
            f"{r.wall_time_s:6.2f} s",
            flush=True,
        )
        if r.recoverable is not True:
            print(f"      {r.reason}", flush=True)
    times = np.array([row["wall_time_s"] for row in rows])
    verdicts = [row["recoverable"] for row in rows]
    summary = {
        "scenario": args.scenario,
        "factor": args.factor,
        "seed": args.seed,
        "samples": len(rows),
        "recoverable": verdicts.count(True),
        "unrecoverable": verdicts.count(False),
        "undecided": verdicts.count(None),
        "recovered_by_continuation": sum(
            row["recoverable"] is True and bool(row["continuation"]) for row in rows
        ),
        "worst_flown": {
            key: max((row[key] for row in rows if row[key] is not None), default=None)
            for key in (
                "flown_peak",
                "final_attitude_error_deg",
                "final_rate_error_mdeg_s",
                "final_momentum_error",
            )
        },
        "median_time_s": float(np.median(times)),
        "max_time_s": float(times.max()),
        "total_time_s": float(times.sum()),
    }
    print(json.dumps(summary, indent=1))
    out = args.out or Path(f"zpm-out/bench-oracle-{args.scenario}-{args.factor}.json")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"summary": summary, "samples": rows}, indent=1))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
