"""Robustness campaigns: perturbed Monte Carlo flights of one maneuver (SPEC §8)."""
