"""Recoverability, the oracle: can this flight still be saved? (docs/method.md §11).

:func:`recoverable` decides offline, with no time limit, whether any plan
takes a perturbed initial state ``x0 = [ω, h, q]`` to the scenario's final
state with the CMG momentum below saturation, for the sample's true plant
(inertia error, constant bias torque, torque limit), which the oracle may
know.  It answers with one of three values:

* ``True``: a plan of the re-planning problem (O1) flew in the nonlinear
  plant through the PD loop below ``h_sat`` and ended within the final
  tolerances (:data:`FINAL_ATTITUDE_TOL_DEG`, :data:`FINAL_RATE_TOL_MDEG_S`,
  :data:`FINAL_MOMENTUM_TOL_FRAC`).  The flight is the evidence;
* ``False``: a necessary condition of recoverability fails (the CMGs are
  saturated at ``t0``, the external torques cannot supply the change of total
  angular momentum, or the torque limit cannot move ``h`` to ``h_f`` in time).
  Only a proof gives ``False``;
* ``None``: undecided.  No plan was found (IPOPT failed even after
  continuation) or the plans found did not fly, and no proof says none exists.

The search (docs/method.md §11), after the start's quaternion is given the sign
of the nominal's: a direct solve of (O1) warm from the nominal; if it fails,
continuation from the nominal's start to ``x0`` (and from the nominal plant to
the true one) with an adaptive step; if that stalls, the rest of the walk with
the bound relaxed, then the bound tightened back.  A plan whose flight fails
is re-planned once with twice the margin.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike
from scipy.spatial.transform import Rotation

from zpm import attitude, control
from zpm.dynamics import PlantModel, angular_momentum_lvlh
from zpm.nominal.problem import shortest_arc_slerp, solve
from zpm.nominal.solution import Solution
from zpm.nominal.transcription import ConvergenceError
from zpm.plant.batch import DEFAULT_BATCH_STEP_S, simulate_batch
from zpm.plant.loop import Target
from zpm.scenario import BoundaryState, ScenarioError
from zpm.state import MOMENTUM, OMEGA, QUATERNION
from zpm.types import FloatArray

if TYPE_CHECKING:
    from zpm.scenario import Scenario

#: Margin ``m`` of the node bound ``(1 − m) h_sat``: flights peak up to ~2 % above the nodes.
#: Measured: docs/experiments/2026-12-22-tuned-constants.md#default_margin.
DEFAULT_MARGIN = 0.03
#: Most NLP solves of one call (direct, continuation steps, re-plans), so a call ends.
DEFAULT_MAX_SOLVES = 40
#: IPOPT iterations of the direct solve: converging solves need well under this.
#: Measured: docs/experiments/2026-12-22-tuned-constants.md#direct_max_iter.
DIRECT_MAX_ITER = 150
#: IPOPT iterations of one continuation step; a step that needs more is halved instead.
#: Measured: docs/experiments/2026-12-22-tuned-constants.md#step_max_iter.
STEP_MAX_ITER = 60
#: Smallest continuation step (of λ, or of the bound's walk) before a walk is stalled.
MIN_STEP = 1.0 / 32.0
#: First step of a walk (the relaxed walk tries λ = 1 at once: its bound hardly acts).
FIRST_STEP = 0.25
#: The relaxed bound of the last stage, a multiple of h_sat (the walk then tightens it).
RELAXED_BOUND = 2.0
#: Final attitude tolerance (deg) of a flight that ends on target: its hold costs ≤ 7.5 % h_sat.
#: Measured: docs/experiments/2026-12-22-tuned-constants.md#final_attitude_tol_deg.
FINAL_ATTITUDE_TOL_DEG = 0.1
FINAL_RATE_TOL_MDEG_S = 1.0
#: ``|h(t_f) − h_f| ≤`` this fraction of h_sat: the hold starts with most of its capacity.
FINAL_MOMENTUM_TOL_FRAC = 0.05


@dataclass(frozen=True)
class FlightCheck:
    """The verification flight of a plan: the campaigns' batched plant, one sample.

    ``peak_momentum`` is ``h_sat`` when it saturated; errors are at ``t_f``
    against the scenario's final state.  ``failures`` lists the conditions of
    docs/method.md §11 it breaks (empty: the plan flies).
    """

    h_sat: float
    peak_momentum: float
    saturated: bool
    saturation_time_s: float | None
    attitude_error_deg: float
    rate_error_mdeg_s: float
    momentum_error: float

    @property
    def failures(self) -> tuple[str, ...]:
        """The conditions of docs/method.md §11 the flight breaks (empty: it flies)."""
        out = []
        if self.saturated:
            out.append(f"saturated at t = {self.saturation_time_s:.6g} s")
        elif not self.peak_momentum < self.h_sat:
            # the batch flags saturation at its step ends; its peak (the Hermite maximum
            # between them) can reach h_sat while no step end does
            out.append(f"peak |h| = {self.peak_momentum:.6g} between steps reaches h_sat")
        if not self.attitude_error_deg <= FINAL_ATTITUDE_TOL_DEG:
            out.append(
                f"final attitude error {self.attitude_error_deg:.3g} deg "
                f"> {FINAL_ATTITUDE_TOL_DEG:g}"
            )
        if not self.rate_error_mdeg_s <= FINAL_RATE_TOL_MDEG_S:
            out.append(
                f"final rate error {self.rate_error_mdeg_s:.3g} mdeg/s > {FINAL_RATE_TOL_MDEG_S:g}"
            )
        tol_h = FINAL_MOMENTUM_TOL_FRAC * self.h_sat
        if not self.momentum_error <= tol_h:
            out.append(f"final momentum error {self.momentum_error:.4g} > {tol_h:.4g}")
        return tuple(out)

    @property
    def ok(self) -> bool:
        """Whether the plan flies: no condition of docs/method.md §11 broken."""
        return not self.failures


@dataclass(frozen=True)
class Recoverability:
    """The oracle's answer for one sample (docs/method.md §11).

    recoverable : ``True`` (a plan flew: ``plan`` and ``flight``), ``False`` (a
        proof that none exists, named in ``reason``) or ``None`` (undecided: no
        plan found or none flew, and no proof)
    plan : the verified plan (formulation Z, designed with the true plant), or
        ``None``; fly it again with :func:`zpm.fly` and the same plant
    flight : the verification flight of ``plan``, or of the last plan refused
    reason : one line: how the plan was found, the proof, or why none was found
    solves : NLP solves spent
    continuation : whether the search went beyond the direct solve (for ``True``:
        whether the plan needed it)
    margin : the margin ``m`` of the last bound tried, ``h_o = (1 − m) h_sat``
    wall_time_s : wall time of the call (s)
    """

    recoverable: bool | None
    plan: Solution | None
    flight: FlightCheck | None
    reason: str
    solves: int
    continuation: bool
    margin: float
    wall_time_s: float


def inertial_momentum(
    x: ArrayLike, t: ArrayLike, inertia: ArrayLike, orbit_rate: float
) -> FloatArray:
    """Total angular momentum ``J ω + h`` of state(s) ``x`` in inertial axes at time(s) ``t``.

    The inertial frame is LVLH at ``t = 0``; LVLH turns about its y axis at
    ``−ω_orb`` (A3), so ``H_I = R_y(−ω_orb t) C(q)ᵀ (J ω + h)``.  Without external
    torque it is constant (tests/test_oracle.py).  Works on stacks ``(K, 10)``, ``(K,)``.
    """
    lvlh = angular_momentum_lvlh(x, inertia)
    angle = -float(orbit_rate) * np.asarray(t, dtype=float)
    turn = Rotation.from_rotvec(np.multiply.outer(angle, np.array([0.0, 1.0, 0.0])))
    return np.asarray(turn.apply(lvlh), dtype=float)


def momentum_budget(scenario: Scenario, x0: FloatArray, plant: PlantModel) -> tuple[float, float]:
    """``(|ΔH|, ∫|τ_ext| bound)``: a necessary condition of reaching the final state.

    The total angular momentum ``J ω + h`` in inertial axes changes only by the
    external torques, gravity gradient and bias.  ``|τ_gg| = 3 ω_orb² |c × J c| ≤
    1.5 ω_orb² (λ_max − λ_min)`` for a unit ``c``: in J's eigenbasis ``|c × J c|²``
    is the variance of ``λ`` under the weights ``c_i²``, at most
    ``(λ_max − λ_min)² / 4``.  So over ``[t0, tf]`` the change
    is at most ``(1.5 ω_orb² (λ_max − λ_min) + |τ_d|) (tf − t0)``
    (:func:`inertial_momentum` gives the inertial axes).  Whatever the CMGs do,
    ``|ΔH|`` above that bound means no plan reaches the final state.
    """
    j = plant.plant_inertia
    w, t0 = float(scenario.orbit_rate), float(scenario.t0)
    end = inertial_momentum(scenario.final.vector(), scenario.tf - t0, j, w)
    change = float(np.linalg.norm(end - inertial_momentum(x0, 0.0, j, w)))
    lam = np.linalg.eigvalsh(j)
    torque = 1.5 * w**2 * float(lam[-1] - lam[0]) + float(np.linalg.norm(plant.bias_torque))
    return change, torque * float(scenario.duration)


def _proof(scenario: Scenario, x0: FloatArray, plant: PlantModel) -> str | None:
    """The first necessary condition of recoverability that fails, as a reason; else None."""
    h0 = float(np.linalg.norm(x0[MOMENTUM]))
    if h0 >= plant.h_sat:
        return (
            f"|h(t0)| = {h0:.6g} >= h_sat = {plant.h_sat:g}: the CMGs are saturated at the "
            "start, a failed flight by definition (docs/method.md §2)"
        )
    change, supply = momentum_budget(scenario, x0, plant)
    if change > supply:
        return (
            f"the total angular momentum must change by {change:.6g} between t0 and tf, "
            f"more than the gravity-gradient and bias torques can supply ({supply:.6g})"
        )
    if plant.torque_max is not None:
        dh = float(np.linalg.norm(np.asarray(scenario.final.momentum) - x0[MOMENTUM]))
        reach = plant.torque_max * float(scenario.duration)
        if dh > reach:
            return (
                f"|h_f - h(t0)| = {dh:.6g} exceeds torque_max * (tf - t0) = {reach:.6g}: "
                "the CMG torque limit cannot move h to h_f in time"
            )
    return None


@dataclass
class _Search:
    """One oracle call: the design problems along the continuation and their solves."""

    scenario: Scenario
    plant: PlantModel
    x0: FloatArray
    nominal: Solution
    max_solves: int
    solves: int = 0
    last_failure: str = ""

    def start(self, lam: float) -> FloatArray:
        """``x0(λ) = (1 − λ) x_nominal ⊕ λ x0``: slerp on q, linear on ω and h."""
        a, b = self.scenario.initial.vector(), self.x0
        if lam == 1.0:  # x0 itself: the slerp's end point differs from it in the last bits
            return b.copy()
        x = (1.0 - lam) * a + lam * b
        x[QUATERNION] = shortest_arc_slerp(a[QUATERNION], b[QUATERNION], np.array([lam]))[0]
        return x

    def solve(self, lam: float, bound: float, warm: Solution, max_iter: int) -> Solution | None:
        """(O1) at ``λ`` with ``|h| ≤ bound`` at the nodes, warm from ``warm``; None if it fails."""
        if self.solves >= self.max_solves:
            self.last_failure = f"the budget of {self.max_solves} solves is spent"
            return None
        x = self.start(lam)
        j = self.plant.inertia + lam * np.asarray(self.plant.inertia_error, dtype=float)
        try:
            design = dataclasses.replace(
                self.scenario,
                inertia=0.5 * (j + j.T),
                h_sat=max(float(self.scenario.h_sat), bound),
                h_max=bound,
                initial=BoundaryState(
                    omega=x[OMEGA], momentum=x[MOMENTUM], quaternion=x[QUATERNION]
                ),
                torque_max=self.plant.torque_max,
                peak_weight=None,
            )
        except ScenarioError as err:
            self.last_failure = str(err).splitlines()[0]
            return None
        self.solves += 1
        z = warm.formulation == "inequality"
        try:
            return solve(
                design,
                "inequality",
                warm_start=warm if z else None,
                guess=None if z else warm,
                max_iter=max_iter,
                bias_torque=lam * np.asarray(self.plant.bias_torque, dtype=float),
            )
        except ConvergenceError as err:
            self.last_failure = (
                f"IPOPT {err.status} after {err.iterations} iterations"
                if err.condition is None
                else f"the solve breaks {err.condition}"
            )
            return None

    def follow(
        self, step: Callable[[float, Solution], Solution | None], warm: Solution, first: float
    ) -> tuple[Solution | None, float, Solution]:
        """Adaptive path ``s: 0 → 1`` from ``warm`` (the solution at ``s = 0``).

        Each step is warm from the last success, doubled after a success, halved
        after a failure; a step below :data:`MIN_STEP` stalls the walk.  Returns
        (the solution at ``s = 1`` or None, the last ``s`` with a solution, that solution).
        """
        s, ds = 0.0, first
        while s < 1.0:
            s_next = min(1.0, s + ds)
            sol = step(s_next, warm)
            if sol is None:
                ds = 0.5 * (s_next - s)
                if ds < MIN_STEP or self.solves >= self.max_solves:
                    return None, s, warm
                continue
            s, warm, ds = s_next, sol, min(2.0 * ds, 1.0)
        return warm, 1.0, warm

    def plan(self, bound: float, warm: Solution) -> tuple[Solution | None, bool, str, float]:
        """A solution of (O1) at ``bound``: (plan or None, continuation used, how/why,
        the node bound the plan keeps).

        The direct solve from ``warm``; then the walk in λ from the nominal's start
        at ``bound``; if it stalls, the rest of the walk with the bound relaxed
        (where it hardly acts) from the last plan, then the bound tightened at ``x0``.
        If the tightening stalls below h_sat, its last plan is returned with the
        bound it keeps: the flight decides whether that is enough.
        """
        direct = self.solve(1.0, bound, warm, DIRECT_MAX_ITER)
        if direct is not None:
            return direct, False, "direct solve", bound
        failures = [f"direct solve: {self.last_failure}"]
        sol, reached, last = self.follow(
            lambda lam, w: self.solve(lam, bound, w, STEP_MAX_ITER), self.nominal, FIRST_STEP
        )
        if sol is not None:
            return sol, True, "continuation from the nominal start", bound
        failures.append(f"continuation stalled at λ = {reached:.4g} ({self.last_failure})")
        relaxed = RELAXED_BOUND * float(self.plant.h_sat)

        def rest(s: float) -> float:
            return reached + s * (1.0 - reached)

        loose, reached_r, _ = self.follow(
            lambda s, w: self.solve(rest(s), relaxed, w, STEP_MAX_ITER), last, 1.0
        )
        if loose is None:
            failures.append(
                f"with the bound relaxed to {relaxed:.6g}, stalled at λ = {rest(reached_r):.4g} "
                f"({self.last_failure})"
            )
            return None, True, "; ".join(failures), bound
        sol, tightened, lowest_plan = self.follow(
            lambda s, w: self.solve(1.0, relaxed + s * (bound - relaxed), w, STEP_MAX_ITER),
            loose,
            FIRST_STEP,
        )
        if sol is not None:
            return sol, True, "continuation with the bound relaxed, then tightened", bound
        lowest = relaxed + tightened * (bound - relaxed)
        failures.append(
            f"tightening the relaxed bound stalled at {lowest:.6g}, the lowest bound with a "
            f"plan ({self.last_failure})"
        )
        if lowest < float(self.plant.h_sat):
            how = "continuation with the bound relaxed, then tightened as far as it went"
            return lowest_plan, True, f"{how} ({'; '.join(failures)})", lowest
        return None, True, "; ".join(failures), bound


def fly_plan(scenario: Scenario, plan: Solution, x0: FloatArray, plant: PlantModel) -> FlightCheck:
    """Fly ``plan`` from ``x0`` in ``plant`` through the PD loop (docs/method.md §11).

    The scenario's gains and command interval, feed-forward commands computed with
    the controller's (the scenario's) inertia (docs/method.md §3), the campaigns'
    batched RK4 plant (:func:`zpm.plant.batch.simulate_batch`, steps of
    :data:`~zpm.plant.batch.DEFAULT_BATCH_STEP_S`): the oracle's verdict is on the
    simulator that decides a campaign's failures.
    """
    commands = control.nominal_commands(
        plan, scenario.inertia, scenario.kd, float(scenario.command_interval)
    )
    final = scenario.final
    res = simulate_batch(
        commands,
        x0[None, :],
        float(scenario.t0),
        float(scenario.tf),
        plant.plant_inertia,
        np.asarray(plant.bias_torque, dtype=float),
        float(plant.orbit_rate),
        float(plant.h_sat),
        np.asarray(scenario.inertia, dtype=float),
        float(scenario.kp),
        float(scenario.kd),
        Target(np.asarray(final.omega), np.asarray(final.momentum), np.asarray(final.quaternion)),
        max_step=DEFAULT_BATCH_STEP_S,
        torque_max=plant.torque_max,
    )
    sat = bool(res.saturated[0])
    return FlightCheck(
        h_sat=float(plant.h_sat),
        peak_momentum=float(res.peak_momentum[0]),
        saturated=sat,
        saturation_time_s=float(res.saturation_time_s[0]) if sat else None,
        attitude_error_deg=float(res.attitude_error_deg[0]),
        rate_error_mdeg_s=float(res.rate_error_mdeg_s[0]),
        momentum_error=float(res.momentum_error[0]),
    )


def _checked(
    scenario: Scenario,
    x0: ArrayLike,
    plant: PlantModel | None,
    nominal: Solution | None,
    margin: float,
    max_solves: int,
) -> tuple[FloatArray, PlantModel]:
    x = np.array(x0, dtype=float)
    if x.shape != (10,) or not np.all(np.isfinite(x)):
        raise ValueError(f"x0: must be 10 finite numbers [omega, h, q], got shape {x.shape}")
    if not np.linalg.norm(x[QUATERNION]) > 0.0:
        raise ValueError("x0: the quaternion x0[6:10] is zero; give a unit quaternion")
    x[QUATERNION] = attitude.normalize(x[QUATERNION])
    if float(x[QUATERNION] @ np.asarray(scenario.initial.quaternion)) < 0.0:
        # q and −q are one attitude, but (O1) fixes all four components at t0: a start of
        # the other sign than the nominal's leaves every warm start a half-turn of the
        # quaternion away (13A.1 window sample 5: Infeasible_Problem_Detected after 179
        # iterations, against 12 iterations with the sign aligned)
        x[QUATERNION] = -x[QUATERNION]
    if plant is None:
        plant = PlantModel(
            inertia=np.asarray(scenario.inertia, dtype=float),
            orbit_rate=float(scenario.orbit_rate),
            h_sat=float(scenario.h_sat),
            torque_max=scenario.torque_max,
        )
    if plant.disturbance is not None:
        raise ValueError(
            "plant: the oracle models a constant bias torque only; give the disturbance's "
            "constant part as bias_torque and drop disturbance"
        )
    if not np.isclose(plant.orbit_rate, scenario.orbit_rate, rtol=1e-12, atol=0.0):
        raise ValueError(
            f"plant: orbit_rate {plant.orbit_rate:g} differs from the scenario's "
            f"{scenario.orbit_rate:g}; give the scenario's orbit rate"
        )
    if not np.allclose(plant.inertia, scenario.inertia, rtol=1e-12, atol=0.0):
        raise ValueError(
            "plant: inertia must be the scenario's (the controller's) inertia; give the "
            "true plant's difference as inertia_error"
        )
    if nominal is not None and (
        nominal.scenario_name != scenario.name
        or not np.isclose(nominal.t0, scenario.t0, rtol=0.0, atol=1e-9)
        or not np.isclose(nominal.tf, scenario.tf, rtol=1e-12, atol=1e-9)
    ):
        raise ValueError(
            f"nominal: solves {nominal.scenario_name!r} on [{nominal.t0:g}, {nominal.tf:g}] s, "
            f"not {scenario.name!r} on [{scenario.t0:g}, {scenario.tf:g}] s; solve it for this "
            "scenario"
        )
    if not (np.isfinite(margin) and 0.0 < margin < 0.25):
        raise ValueError(f"margin: must be a fraction of h_sat in (0, 0.25), got {margin}")
    if not (isinstance(max_solves, int) and max_solves > 0):
        raise ValueError(f"max_solves: must be a positive integer, got {max_solves!r}")
    return x, plant


def recoverable(
    scenario: Scenario,
    x0: ArrayLike,
    plant: PlantModel | None = None,
    *,
    nominal: Solution | None = None,
    margin: float = DEFAULT_MARGIN,
    max_solves: int = DEFAULT_MAX_SOLVES,
) -> Recoverability:
    """Can the maneuver of ``scenario`` still be flown from ``x0``? (docs/method.md §11).

    Parameters
    ----------
    scenario : the maneuver: horizon, final state, gains, command interval; its
        inertia is the controller's
    x0 : the perturbed initial state ``[ω (rad/s), h, q]`` at ``scenario.t0`` (10,)
    plant : the true vehicle (inertia error, constant bias torque, torque limit,
        ``h_sat``); default the scenario's model.  A time-varying ``disturbance``
        is refused: (O1) models a constant bias only
    nominal : a solved nominal of ``scenario`` to warm-start from (formulation Z
        seeds states and multipliers, formulation S the states only); default:
        solve formulation Z now (seconds; pass it when calling per sample)
    margin : ``m`` of the node bound ``h_o = (1 − m) h_sat``
    max_solves : most NLP solves of this call

    Returns a :class:`Recoverability`: ``True`` with a plan that flew, ``False``
    with a proof, ``None`` (undecided) with the reason no plan was found.
    """
    started = time.perf_counter()
    x, plant = _checked(scenario, x0, plant, nominal, margin, max_solves)

    def answer(
        verdict: bool | None,
        reason: str,
        plan: Solution | None = None,
        flight: FlightCheck | None = None,
        solves: int = 0,
        continued: bool = False,
        m: float = margin,
    ) -> Recoverability:
        return Recoverability(
            verdict, plan, flight, reason, solves, continued, m, time.perf_counter() - started
        )

    proof = _proof(scenario, x, plant)
    if proof is not None:
        return answer(False, f"unrecoverable (proof): {proof}")
    if nominal is None:
        nominal = solve(scenario, "inequality")
    search = _Search(scenario, plant, x, nominal, max_solves)
    h_sat = float(plant.h_sat)
    h0 = float(np.linalg.norm(x[MOMENTUM]))
    warm: Solution = nominal
    refused: FlightCheck | None = None
    notes: list[str] = []
    continued = False
    m = margin
    for attempt, m in enumerate((margin, 2.0 * margin)):
        bound = (1.0 - m) * h_sat
        if not h0 < bound:  # (O1) has no start inside h_o: bound halfway from |h(t0)| to h_sat
            bound = 0.5 * (h0 + h_sat)
        plan, used, how, kept = search.plan(bound, warm)
        continued = continued or used or attempt > 0
        if plan is None:
            notes.append(f"bound {bound:.6g}: {how}")
            break
        flight = fly_plan(scenario, plan, x, plant)
        if flight.ok:
            return answer(
                True,
                f"recoverable: {how} with |h| <= {kept:.6g} at the nodes; the plan flew with "
                f"peak {flight.peak_momentum:.6g} ({100.0 * flight.peak_momentum / h_sat:.4g} % "
                f"of h_sat), final errors {flight.attitude_error_deg:.3g} deg, "
                f"{flight.rate_error_mdeg_s:.3g} mdeg/s, momentum {flight.momentum_error:.4g}",
                plan,
                flight,
                search.solves,
                continued,
                m,
            )
        refused = flight
        notes.append(f"bound {kept:.6g}: the plan's flight failed ({'; '.join(flight.failures)})")
        if kept > bound:  # the search did not reach the bound: a tighter one will not help
            notes[-1] += f", from {how}"
            break
        warm = plan
    return answer(
        None,
        "not found (no proof of infeasibility): " + "; then ".join(notes),
        None,
        refused,
        search.solves,
        continued,
        m,
    )
