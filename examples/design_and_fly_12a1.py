"""Design the ISS 12A.1 zero-propellant maneuver and fly it open loop.

Solves formulation Z (|h| <= h_max at the LGL nodes) of the built-in
``iss-12a1-yaw90`` scenario, then flies its feed-forward commands in the
nonlinear plant under the PD attitude controller (docs/method.md §2-§5).

    python examples/design_and_fly_12a1.py
"""

from __future__ import annotations

from typing import Any

import zpm


def main() -> dict[str, Any]:
    """Solve and fly 12A.1; return the key numbers of the nominal and of the flight."""
    s = zpm.load_scenario("iss-12a1-yaw90")
    sol = zpm.solve(s, formulation="inequality")  # order: the scenario's LGL order (24)
    flight = zpm.fly(s, sol)  # the scenario's start, gains and 10-s command interval
    return {
        "scenario": s.name,
        "order": sol.order,
        "cost": sol.cost,  # ∫ uᵀu dt, (ft·lbf)²·s
        "iterations": sol.iterations,
        "h_max": s.h_max,
        "h_sat": s.h_sat,
        "nominal_peak_momentum": sol.peak_momentum,  # max |h| at the nodes
        "flown_peak_momentum": flight.peak_momentum,
        "flown_peak_momentum_pct": flight.peak_momentum_pct,  # of h_sat
        "saturated": flight.saturated,
        "final_attitude_error_deg": flight.attitude_error_deg,
        "final_rate_error_mdeg_s": flight.rate_error_mdeg_s,
        "final_momentum_error": flight.momentum_error,
    }


if __name__ == "__main__":
    for key, value in main().items():
        print(f"{key:28s} {value}")
