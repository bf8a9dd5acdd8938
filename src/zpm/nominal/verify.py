"""Check a solved nominal against the problem it claims to solve (docs/method.md §5.1–5.3).

IPOPT's ``Solve_Succeeded`` is not proof of a valid plan: on an infeasible
horizon (12A.1 in 1500 s) formulation S converges to a point whose nodes
leave the bound by a factor 6.5, because the slack invariant

    g = hᵀh − h_max² + ½ a² = 0

is imposed only through its derivative (S1) at the nodes, and a polynomial
that swings wildly between them satisfies (S1) there while ``g`` drifts.
:func:`check` re-evaluates every condition of the problem in physical units
at the nodes and raises :class:`ConvergenceError` naming the first one that
fails, whatever the solver said.

Tolerances (each relative to the scale of the quantity):

* boundary states: ``|Δω| ≤ 1e-6 ω_orb``, ``|Δh| ≤ 1e-6 h_max``, attitude
  error angle ``≤ 1e-6 rad``; formulation S also ``a(t0)`` to ``1e-6 h_max``;
* momentum bound at the nodes: ``|h_k| ≤ (1 + 1e-5) h_max`` (formulation Z
  rides on the bound; IPOPT's constraint tolerance leaves it ~1e-7 over);
* slack invariant (S): ``|g_k| ≤ 5e-2 h_max²``.  (S1) is collocated, so ``g``
  drifts by the discretisation error of a valid solve (12A.1: 2.4e-2 h_max²
  at N = 10, 1.8e-3 at N = 16, 6e-5 at N = 24); the infeasible solves above
  drift by 8–45 h_max²; the bound itself is checked on its own, at 1e-5;
* lowest-peak design: ``γ* ≤ (1 + 1e-5) h_max²`` and ``|h_k| ≤ (1 + 1e-5) √γ*``;
* torque limit, when the scenario sets one: ``|u_k| ≤ (1 + 1e-6) τ_max``;
* collocation defects (N1), recomputed from the node values with the scenario's
  model (:func:`collocation_defects`, scaled as the NLP scales them):
  ``max |c| ≤ 1e-5``.  IPOPT meets them to its tolerance; fresh solves measured
  (this machine, loaded): 12A.1 N = 24 4.2e-13 (Z) and 3.9e-12 (S), 13A.1 on
  10 × 10 segments 4.6e-14 (Z) and 2.5e-13 (S); 12A.1 at N = 100 3.9e-12 (S).
  A file edited by hand breaks them by orders of magnitude: controls × 100
  gives 218 (12A.1 Z), 262 (12A.1 S), 19 and 22 (13A.1); the interior momentum
  × 3 gives 35 (12A.1) and 0.78 (13A.1).  The worst a converged solve can leave:
  IPOPT's acceptable-level stop bounds its scaled error by 1e-8, and its gradient
  scaling divides a row by at most ``|∇c| / 100`` with ``|∇c| ≈ N²/4`` (the largest
  entry of ``D``), so about 1.5e-8 at N = 24 and 1e-6 at the largest order, N = 200:
  1e-5 leaves a factor 10 there and more than 1e6 over the fresh solves.
"""

from __future__ import annotations

from functools import lru_cache
from typing import TYPE_CHECKING

import casadi as ca
import numpy as np

from zpm import attitude
from zpm.lgl import lgl
from zpm.nominal import model
from zpm.nominal.nlp_functions import node_polynomial_slopes
from zpm.nominal.scaling import scaled_parameters, scales_for
from zpm.nominal.solution import STATE_NAMES
from zpm.nominal.transcription import ConvergenceError
from zpm.state import MOMENTUM, OMEGA, QUATERNION, SLACK
from zpm.types import FloatArray

if TYPE_CHECKING:
    from zpm.nominal.solution import Solution
    from zpm.scenario import Scenario

BOUNDARY_RTOL = 1e-6
ATTITUDE_TOL_RAD = 1e-6
BOUND_RTOL = 1e-5
TORQUE_RTOL = 1e-6
SLACK_INVARIANT_TOL = 5e-2
DEFECT_TOL = 1e-5


@lru_cache(maxsize=16)
def _dynamics_at_nodes(formulation: str, nodes: int) -> ca.Function:
    """The scaled right-hand side of :mod:`zpm.nominal.model` mapped over ``nodes`` nodes."""
    return model.model_functions_cached(formulation).dynamics.map(nodes)


def collocation_defects(scenario: Scenario, sol: Solution) -> FloatArray:
    """``|c|`` of (N1) at each node and state (K, n), recomputed as the NLP states them.

    The node values are scaled as the NLP scales them (docs/method.md §5.4) and the
    right-hand side is the transcription's own, :func:`zpm.nominal.model.model_functions`
    with the scenario's inertia: ``c = D x̂ − (T̂_s/2) f(x̂, û)`` on each segment.  On a
    multi-segment mesh the NLP adds ``ℓ_s'(τ_j) ξ_s`` with a free ``ξ_s`` per segment and
    state (docs/nominal.md) that a file does not store; the least-squares ``ξ_s`` is
    taken, so a zero defect here means exactly that some ``ξ_s`` satisfies (N1).  A
    junction node takes the larger of its two segments' defects.
    """
    formulation = sol.formulation
    sc = scales_for(scenario)
    x = np.asarray(sol.states, dtype=float) / sc.state(formulation)
    u = np.asarray(sol.controls, dtype=float) / sc.control(formulation)
    k = x.shape[0]
    # f reads only the inertia and the design model's bias (D1) from it
    p = scaled_parameters(scenario, formulation, sol.bias_torque)
    f = np.asarray(_dynamics_at_nodes(formulation, k)(x.T, u.T, np.tile(p, (k, 1)).T)).T
    half_t = 0.5 * (sol.tf - sol.t0) * sc.orbit_rate  # T̂/2 in scaled time
    grid = sol.grid
    out = np.zeros_like(x)
    for s, order_s in enumerate(grid.orders):
        idx = grid.indices(s)
        # h_s/2 = (T̂/2)(b_{s+1} − b_s), breaks as fractions of the horizon (transcription)
        half_s = half_t * (grid.breaks[s + 1] - grid.breaks[s])
        c = np.asarray(lgl(order_s).diff) @ x[idx] - half_s * f[idx]
        if grid.segments > 1:
            slopes = node_polynomial_slopes(order_s)
            c = c - np.outer(slopes, slopes @ c) / (slopes @ slopes)
        out[idx] = np.maximum(out[idx], np.abs(c))
    return out


def violations(scenario: Scenario, sol: Solution, defects: bool = True) -> list[str]:
    """Every condition of the problem that ``sol`` breaks, as readable phrases (empty if none).

    ``defects=False`` leaves out the collocation defects (for a caller that checked them).
    """
    out: list[str] = []
    h_max = float(scenario.h_max)
    rate_tol = BOUNDARY_RTOL * float(scenario.orbit_rate)
    h_tol = BOUNDARY_RTOL * h_max
    x = sol.states
    for label, k, spec in (("initial", 0, scenario.initial), ("final", -1, scenario.final)):
        d_omega = float(np.abs(x[k, OMEGA] - np.asarray(spec.omega)).max())
        if not d_omega <= rate_tol:
            out.append(f"the {label} rate condition (|Δω| = {d_omega:.3g} rad/s > {rate_tol:.3g})")
        d_h = float(np.abs(x[k, MOMENTUM] - np.asarray(spec.momentum)).max())
        if not d_h <= h_tol:
            out.append(f"the {label} momentum condition (|Δh| = {d_h:.6g} > {h_tol:.3g})")
        q = x[k, QUATERNION] / np.linalg.norm(x[k, QUATERNION])
        angle = float(attitude.error_angle(q, spec.quaternion))
        if not angle <= ATTITUDE_TOL_RAD:
            out.append(
                f"the {label} attitude condition (error {angle:.3g} rad > {ATTITUDE_TOL_RAD:g})"
            )
    h_norm = np.linalg.norm(x[:, MOMENTUM], axis=1)
    k_peak = int(np.argmax(h_norm))
    if not h_norm[k_peak] <= (1.0 + BOUND_RTOL) * h_max:
        out.append(
            f"the momentum bound |h| <= h_max = {h_max:g} (|h| = {h_norm[k_peak]:.6g} "
            f"at t = {sol.times[k_peak]:.6g}, tolerance {BOUND_RTOL:g} relative)"
        )
    if sol.formulation == "slack":
        h0_sq = float(np.sum(np.square(scenario.initial.momentum)))
        a0 = float(np.sqrt(2.0 * max(h_max**2 - h0_sq, 0.0)))
        if not abs(x[0, SLACK] - a0) <= h_tol:
            out.append(f"the initial slack a(t0) = {a0:.6g} (got {x[0, SLACK]:.6g})")
        g = (h_norm**2 - h_max**2 + 0.5 * x[:, SLACK] ** 2) / h_max**2
        k_g = int(np.argmax(np.abs(g)))
        if not abs(g[k_g]) <= SLACK_INVARIANT_TOL:
            out.append(
                f"the slack invariant g = |h|^2 - h_max^2 + a^2/2 = 0 (|g| = {abs(g[k_g]):.3g} "
                f"h_max^2 at t = {sol.times[k_g]:.6g}, tolerance {SLACK_INVARIANT_TOL:g} h_max^2)"
            )
    if sol.gamma is not None:
        bound = float(np.sqrt(max(sol.gamma, 0.0)))
        if not sol.gamma <= (1.0 + BOUND_RTOL) * h_max**2:
            out.append(f"the peak bound gamma <= h_max^2 (gamma = {sol.gamma:.6g})")
        if not h_norm[k_peak] <= (1.0 + BOUND_RTOL) * bound:
            out.append(
                f"the lowest-peak bound |h| <= sqrt(gamma) = {bound:.6g} "
                f"(|h| = {h_norm[k_peak]:.6g} at t = {sol.times[k_peak]:.6g})"
            )
    tau_max = scenario.torque_max
    if tau_max is not None:
        u_norm = np.linalg.norm(sol.controls[:, 0:3], axis=1)
        k_u = int(np.argmax(u_norm))
        if not u_norm[k_u] <= (1.0 + TORQUE_RTOL) * tau_max:
            out.append(
                f"the torque limit |u| <= torque_max = {tau_max:g} (|u| = {u_norm[k_u]:.6g} "
                f"at t = {sol.times[k_u]:.6g}, tolerance {TORQUE_RTOL:g} relative)"
            )
    defect = defect_violation(scenario, sol) if defects else None
    if defect is not None:
        out.append(defect)
    return out


def largest_defect(scenario: Scenario, sol: Solution) -> tuple[float, int, str]:
    """The largest collocation defect (:func:`collocation_defects`): value, node, state name."""
    c = collocation_defects(scenario, sol)
    k, i = np.unravel_index(int(np.argmax(c)), c.shape)
    return float(c[k, i]), int(k), STATE_NAMES[int(i)]


def defect_violation(scenario: Scenario, sol: Solution) -> str | None:
    """The collocation defects as a phrase if one exceeds :data:`DEFECT_TOL`; else ``None``."""
    value, node, state = largest_defect(scenario, sol)
    if value <= DEFECT_TOL:
        return None
    return (
        f"the collocation defects (N1) (defect {value:.2g} at node {node} (state {state}), "
        f"tolerance {DEFECT_TOL:g} in the NLP's scaled units)"
    )


def check(scenario: Scenario, sol: Solution) -> Solution:
    """Return ``sol`` if it satisfies its problem; else raise :class:`ConvergenceError`."""
    found = violations(scenario, sol)
    if found:
        raise ConvergenceError(sol.status, sol.iterations, condition="; ".join(found))
    return sol
