"""Solve the nominal ZPM problem of a scenario, formulation Z or S (docs/method.md §5).

:func:`solve` scales the scenario (docs/method.md §5.4), builds (once per formulation
and order, then cached) the parametric LGL NLP of
:mod:`zpm.nominal.transcription`, solves it with IPOPT from the default
initial guess or warm-started from a previous :class:`Solution`, maps the
multipliers to costates (H2) and returns everything in physical units.
"""

from __future__ import annotations

import dataclasses
import time
from functools import lru_cache
from typing import TYPE_CHECKING, Protocol

import casadi as ca
import numpy as np

from zpm import attitude
from zpm.lgl import Mesh, lgl
from zpm.lgl import mesh as make_mesh
from zpm.nominal import model, verify
from zpm.nominal.model import Scales
from zpm.nominal.scaling import initial_slack, scaled_parameters, scales_for
from zpm.nominal.solution import Solution
from zpm.nominal.transcription import OCP, NLPResult, Transcription, require_success
from zpm.state import MOMENTUM, QUATERNION

if TYPE_CHECKING:
    from zpm.scenario import Scenario

from zpm.types import FloatArray


@lru_cache(maxsize=16)
def transcription(
    formulation: str, order: int | Mesh, torque_limit: bool = False, peak: bool = False
) -> Transcription:
    """The cached parametric NLP of ``formulation`` at LGL order ``order`` or on a mesh.

    :func:`solve` passes a one-segment mesh as its order (one cache entry).
    With ``torque_limit`` the NLP also bounds ``|u| ≤ τ_max`` at every node, as the
    row ``σ ûᵀû − σ τ̂_max² ≤ 0`` (scaled to order one) and its two parameters
    appended (:func:`model.model_functions`, :func:`model.torque_row`).
    With ``peak`` (lowest-peak design, docs/method.md §10.4) the weight ``ŵ`` is the last
    parameter and ``γ̂`` a free decision variable, ``0 ≤ γ̂ ≤ ĥ_max²``, whose
    objective term is ``ŵ γ̂``.
    """
    fns = model.model_functions_cached(formulation, torque_limit, peak)  # shared with _to_solution
    is_slack = formulation == "slack"
    lower: tuple[float, ...] = (0.0,) if is_slack else (-np.inf,)
    upper: tuple[float, ...] = (0.0,)
    if torque_limit:
        lower, upper = (*lower, -np.inf), (*upper, 0.0)
    n_p = model.n_params(formulation) + (2 if torque_limit else 0) + (2 if peak else 0)
    free: dict[str, object] = {}
    if peak:
        gamma = ca.SX.sym("gamma")
        p_in = ca.SX.sym("p", n_p - 1)
        hmax2 = p_in[18]  # ĥ_max², see model.unpack_params
        free = {
            "n_free": 1,
            "free_cost": ca.Function("Jg", [gamma, p_in], [p_in[n_p - 2] * gamma]),
            "free_constraint": ca.Function("cg", [gamma, p_in], [ca.vertcat(gamma, gamma - hmax2)]),
            "free_lower": (0.0, -np.inf),
            "free_upper": (np.inf, 0.0),
        }
    ocp = OCP(
        n_states=model.n_states(formulation),
        n_controls=model.n_controls(formulation),
        n_params=n_p,
        dynamics=fns.dynamics,
        running_cost=fns.running_cost,
        initial=fns.initial,
        terminal=fns.terminal,
        path=fns.path,
        path_lower=lower,
        path_upper=upper,
        **free,  # type: ignore[arg-type]
    )
    return Transcription(ocp, order)


def shortest_arc_slerp(q0: FloatArray, qf: FloatArray, s: FloatArray) -> FloatArray:
    """Slerp from ``q0`` (its sign kept) towards ``±qf`` on the shortest arc, ``s ∈ [0, 1]``.

    ``q`` and ``−q`` are one attitude.  The guess must start on ``q0`` exactly as
    given (the initial condition fixes all four components) and take the short
    way round; it ends on whichever of ``±qf`` is nearer, which the terminal
    condition (vector part of ``q_f* ⊗ q(t_f)``) accepts equally.
    """
    q0 = np.asarray(q0, dtype=float)
    qf = np.asarray(qf, dtype=float)
    if np.dot(q0, qf) < 0.0:
        qf = -qf
    q = attitude.slerp([0.0, 1.0], np.stack([q0, qf]), s)  # SciPy's slerp: shortest rotation
    # SciPy returns each sample with q0 ≥ 0; restore one continuous sign starting at q0
    sign = np.where(np.einsum("ij,ij->i", q, np.vstack([q0, q[:-1]])) < 0.0, -1.0, 1.0)
    return q * np.cumprod(sign)[:, None]


def scenario_mesh(scenario: Scenario) -> Mesh:
    """The scenario's LGL mesh: ``[solver] segments`` / ``breakpoints``, else one ``nodes`` grid."""
    if scenario.segments is None:
        return make_mesh(int(scenario.nodes))
    return make_mesh(list(scenario.segments), scenario.breakpoints)


def _derivative(grid: Mesh, values: FloatArray, t_a: float, t_b: float) -> FloatArray:
    """Nodal derivative of the piecewise interpolant (a junction takes the later segment)."""
    if grid.segments == 1:
        return (2.0 / (t_b - t_a)) * (np.asarray(lgl(grid.orders[0]).diff) @ values)
    b = grid.bounds(t_a, t_b)
    out = np.empty_like(values)
    for s, order_s in enumerate(grid.orders):
        idx = grid.indices(s)
        out[idx] = (2.0 / (b[s + 1] - b[s])) * (np.asarray(lgl(order_s).diff) @ values[idx])
    return out


def default_guess(
    scenario: Scenario, formulation: str, order: int | Mesh
) -> tuple[FloatArray, FloatArray]:
    """docs/method.md §5.4 default: slerp in attitude, linear in ω and h (physical units)."""
    grid = order if isinstance(order, Mesh) else make_mesh(order)
    t = grid.times(scenario.t0, scenario.tf)
    s = (t - scenario.t0) / (scenario.tf - scenario.t0)
    x0, xf = scenario.initial.vector(), scenario.final.vector()
    lin = (1.0 - s)[:, None] * x0[None, :6] + s[:, None] * xf[None, :6]
    q = shortest_arc_slerp(x0[6:], xf[6:], s)
    states = np.hstack([lin, q])
    u = np.tile((xf[MOMENTUM] - x0[MOMENTUM]) / (scenario.tf - scenario.t0), (t.size, 1))
    if formulation == "slack":
        a = initial_slack(states[:, MOMENTUM], scenario.h_max)
        ua = _derivative(grid, a, scenario.t0, scenario.tf)
        states = np.hstack([states, a[:, None]])
        u = np.hstack([u, ua[:, None]])
    return states, u


class Trajectory(Protocol):
    """A state and control history: what :func:`solve` accepts as a primal ``guess``."""

    def state_at(self, t: FloatArray) -> FloatArray:
        """States ``[ω, h, q, ...]`` (K, >= 10) at times ``t`` (K,), s; past 10 columns ignored."""

    def control_at(self, t: FloatArray) -> FloatArray:
        """Controls (K, >= 3) at times ``t`` (K,), s; past 3 columns ignored."""


def _primal_guess(
    guess: Trajectory, scenario: Scenario, formulation: str, grid: Mesh, sc: Scales
) -> tuple[FloatArray, FloatArray]:
    """``guess`` at the mesh nodes, scaled; S's slack and its rate rebuilt from ``h``."""
    t = grid.times(scenario.t0, scenario.tf)
    x = np.array(guess.state_at(t), dtype=float)[:, :10]
    u = np.array(guess.control_at(t), dtype=float)[:, :3]
    x[:, QUATERNION] = attitude.normalize(x[:, QUATERNION])
    if formulation == "slack":
        a = initial_slack(x[:, MOMENTUM], scenario.h_max)
        ua = _derivative(grid, a, scenario.t0, scenario.tf)
        x = np.hstack([x, a[:, None]])
        u = np.hstack([u, ua[:, None]])
    return x / sc.state(formulation), u / sc.control(formulation)


def _warm_guess(
    warm: Solution,
    scenario: Scenario,
    formulation: str,
    tr: Transcription,
    sc: Scales,
    duration: float,
) -> tuple[FloatArray, FloatArray, NLPResult]:
    """Interpolate ``warm`` onto the new mesh; return scaled primal guess and a dual guess."""
    if warm.formulation != formulation:
        raise ValueError(
            f"warm start is formulation {warm.formulation!r} but {formulation!r} was asked"
        )
    grid = tr.mesh
    t = np.clip(grid.times(scenario.t0, scenario.tf), warm.t0, warm.tf)
    p_mat = warm.interpolation_matrix(t)
    su, cu = sc.state(formulation), sc.control(formulation)
    cost_unit = sc.cost(formulation)
    states = (p_mat @ warm.states) / su
    states[:, QUATERNION] = attitude.normalize(states[:, QUATERNION])
    controls = (p_mat @ warm.controls) / cu
    lam = (p_mat @ warm.costates) / sc.costate(formulation)
    mu = (p_mat @ warm.path_multipliers) / sc.path_multiplier(formulation)
    if formulation == "inequality":
        mu = np.maximum(mu, 0.0)
    if scenario.torque_max is not None:  # the limit's multipliers, zero if warm had none
        nu_tau = np.zeros(t.size)
        if warm.torque_multipliers is not None:
            nu_tau = np.maximum(p_mat @ warm.torque_multipliers, 0.0)
        factor = model.torque_multiplier_factor(sc, formulation, scenario.torque_max)
        mu = np.column_stack([mu, nu_tau / factor])
    nu0 = warm.nu_initial * su / cost_unit
    nun = warm.nu_terminal * np.concatenate([sc.state("inequality")[:6], np.ones(3)]) / cost_unit
    multipliers = tr.dual_vector(lam, mu, nu0, nun, duration)
    dual = NLPResult(
        mesh=grid,
        duration=duration,
        states=states,
        controls=controls,
        costates=lam,
        path_multipliers=mu.reshape(t.size, -1),
        nu_initial=nu0,
        nu_terminal=nun,
        cost=np.nan,
        status="warm-start guess",
        success=False,
        iterations=0,
        solve_time_s=0.0,
        primal=np.concatenate([states.ravel(), controls.ravel()]),
        multipliers=multipliers,
        bound_multipliers=np.zeros(tr.n_decision),
    )
    return states, controls, dual


def prepare_solver(
    scenario: Scenario,
    formulation: str,
    max_iter: int | None = None,
    time_budget_s: float | None = None,
) -> None:
    """Build now the IPOPT instance a warm :func:`solve` of ``scenario`` with these caps uses.

    The first call in a process builds (or loads from the cache of
    :mod:`zpm.nominal.cache`) the NLP's functions, tens of milliseconds, and each
    new set of caps makes an IPOPT instance from them, a few milliseconds; a
    real-time loop calls this at set-up so that its first update pays neither.
    """
    formulation = model.canonical_formulation(formulation)
    tr = _transcription_for(scenario, formulation, scenario_mesh(scenario))
    tr.solver_for(True, max_iter, time_budget_s)


def _transcription_for(scenario: Scenario, formulation: str, grid: Mesh) -> Transcription:
    """The cached NLP :func:`solve` uses for ``scenario`` on ``grid`` (one segment: its order)."""
    key = grid.orders[0] if grid.segments == 1 else grid
    return transcription(
        formulation, key, scenario.torque_max is not None, scenario.peak_weight is not None
    )


def check_formulation(value: object) -> str:
    """A formulation name (an alias such as ``"zpm"`` accepted) as its canonical name;
    :class:`~zpm.validation.ValidationError` naming the field otherwise.
    """
    from zpm import validation

    names = ", ".join(repr(f) for f in (*model.FORMULATIONS, *model.FORMULATION_ALIASES))
    if isinstance(value, str):
        try:
            return model.canonical_formulation(value)
        except ValueError:
            pass
    raise validation.ValidationError(
        f"formulation: must be one of {names}, got {validation._shown(value)}"
    )


def _checked_arguments(
    scenario: object,
    formulation: object,
    order: object,
    mesh: object,
    max_iter: object,
    time_budget_s: object,
) -> tuple[str, Mesh]:
    """:func:`solve`'s arguments checked (:mod:`zpm.validation`): ``(formulation, mesh)``."""
    from zpm import validation

    s = validation.check_scenario(scenario)
    form = check_formulation(formulation)
    if order is not None and mesh is not None:
        raise validation.ValidationError("order, mesh: give either order or mesh, not both")
    if mesh is not None:
        grid = validation.check_mesh(mesh)
    elif order is not None:
        grid = make_mesh(validation.check_order(order))
    else:
        grid = scenario_mesh(s)
    if max_iter is not None:
        validation.check_count(max_iter, "max_iter")
    if time_budget_s is not None:
        validation.check_seconds(time_budget_s, "time_budget_s")
    if s.peak_weight is not None and form != "inequality":
        raise validation.ValidationError(
            "formulation: maneuver.peak_weight (lowest-peak design) needs formulation "
            "inequality: |h|^2 <= gamma is formulation Z's bound"
        )
    return form, grid


# 10 parameters: zpm.solve's public keywords, each optional and a distinct knob (docs/nominal.md).
def solve(
    scenario: Scenario,
    formulation: str = "inequality",
    order: int | None = None,
    warm_start: Solution | None = None,
    mesh: Mesh | None = None,
    guess: Trajectory | None = None,
    max_iter: int | None = None,
    time_budget_s: float | None = None,
    bias_torque: FloatArray | None = None,
    command_interval: float | None = None,
) -> Solution:
    """Optimal nominal maneuver of ``scenario`` (docs/method.md §5).

    Parameters
    ----------
    scenario : boundary states, inertia, orbit rate, bound ``h_max``, horizon
        ``[t0, tf]`` (any consistent units)
    formulation : ``"inequality"`` — formulation Z, ``|h| ≤ h_max`` at every node (the
        old name ``"zpm"`` is accepted); ``"slack"`` — formulation S with slack state
        ``a`` and path equality (S1)
    order : LGL order ``N`` of one segment (``N + 1`` nodes); default the
        scenario's mesh (:func:`scenario_mesh`: ``[solver] segments`` when
        set, else one segment of ``solver.nodes``)
    warm_start : a previous solution of the same formulation (any mesh or
        horizon); its states, controls, costates and multipliers seed IPOPT
    mesh : a multi-segment mesh (:func:`zpm.lgl.mesh`) instead of ``order``
    guess : a trajectory on ``[t0, tf]`` (anything with ``state_at`` and
        ``control_at``, e.g. a :class:`~zpm.correction.corrector.Correction`)
        that replaces ``warm_start``'s states and controls as the primal
        guess; ``warm_start`` still supplies the multipliers.  Formulation
        S's slack is recomputed from the guess's ``h``.
    max_iter, time_budget_s : cap IPOPT's iterations and wall time (s); a
        solve stopped by either raises :class:`ConvergenceError` with IPOPT's
        status (``Maximum_Iterations_Exceeded``, ``Maximum_WallTime_Exceeded``).
        The budget is IPOPT's: interpolating the guess and checking the
        result come on top (a few ms).
    bias_torque : a constant body-frame disturbance torque ``τ_d`` (3,) in (D1), in
        the scenario's torque unit; default none (a nominal design, docs/method.md §9).
        The recoverability oracle (docs/method.md §11) designs with the true plant's bias.
    command_interval : with ``formulation="commands"`` (the command-level design,
        docs/method.md §13, :func:`zpm.nominal.commands.solve_commands`) the hold of the
        designed commands, s; default the scenario's.  ``order`` is then each segment's
        LGL order and ``warm_start`` a previous command design; the result is a
        :class:`~zpm.nominal.commands.CommandSolution` carrying its ``commands``.

    Raises
    ------
    zpm.validation.ValidationError
        for a bad argument (checked before anything is built, :mod:`zpm.validation`):
        not a scenario, an unknown formulation, an order outside the scenario
        format's bounds, both ``order`` and ``mesh``, a non-positive ``max_iter`` or
        ``time_budget_s``, a lowest-peak scenario with formulation S;
    zpm.nominal.transcription.ConvergenceError
        if IPOPT does not report success, or if it does but the result breaks
        a condition of the problem (:mod:`zpm.nominal.verify`: boundary states,
        the momentum bound at the nodes, the slack invariant of S, the collocation
        defects); no solution is returned then.
    zpm.nominal.solution.NominalError
        if ``warm_start`` is of another formulation or scenario (within a millisecond).
    """
    if formulation == "commands":
        return _solve_commands(
            scenario, order, warm_start, mesh, guess, max_iter, time_budget_s, bias_torque,
            command_interval,
        )  # fmt: skip
    if command_interval is not None:
        from zpm.validation import ValidationError

        raise ValidationError(
            f"command_interval: applies to formulation 'commands' only, not {formulation!r}; "
            "drop it or pass formulation='commands'"
        )
    formulation, grid = _checked_arguments(
        scenario, formulation, order, mesh, max_iter, time_budget_s
    )
    from zpm.nominal.check import check_warm_start

    check_warm_start(scenario, formulation, warm_start)  # before any NLP is built
    t_start = time.perf_counter()
    peak = scenario.peak_weight is not None
    tr = _transcription_for(scenario, formulation, grid)
    sc = scales_for(scenario)
    duration = (scenario.tf - scenario.t0) / sc.time
    if bias_torque is not None:
        bias_torque = np.asarray(bias_torque, dtype=float)
        if bias_torque.shape != (3,) or not np.all(np.isfinite(bias_torque)):
            raise ValueError(
                f"bias_torque must be 3 finite numbers (torque unit), got {bias_torque!r}"
            )
    params = scaled_parameters(scenario, formulation, bias_torque)
    if scenario.torque_max is not None:
        params = np.append(params, model.torque_row(sc, scenario.torque_max))
    free_guess = None
    if scenario.peak_weight is not None:
        # w γ is a cost: ŵ = w · momentum² / cost unit; start γ at h_max²
        params = np.append(params, scenario.peak_weight * sc.momentum**2 / sc.cost(formulation))
        free_guess = np.array([(scenario.h_max / sc.momentum) ** 2])
    dual: NLPResult | None = None
    if warm_start is None:
        xs, us = default_guess(scenario, formulation, grid)
        xs = xs / sc.state(formulation)
        us = us / sc.control(formulation)
    else:
        xs, us, dual = _warm_guess(warm_start, scenario, formulation, tr, sc, duration)
    if guess is not None:
        xs, us = _primal_guess(guess, scenario, formulation, grid, sc)
    if warm_start is not None and warm_start.gamma is not None and peak:
        free_guess = np.array([warm_start.gamma / sc.momentum**2])
    result = require_success(
        tr.solve(
            params,
            duration,
            xs,
            us,
            warm=dual,
            free_guess=free_guess,
            max_iter=max_iter,
            max_wall_time_s=time_budget_s,
        )  # fmt: skip
    )
    elapsed = time.perf_counter() - t_start
    sol = _to_solution(scenario, formulation, grid, sc, params, result, elapsed)
    if bias_torque is not None and np.any(bias_torque != 0.0):
        sol = dataclasses.replace(sol, bias_torque=bias_torque.copy())
    return verify.check(scenario, sol)


# 9 parameters: zpm.solve's keywords, passed on by its one call.
def _solve_commands(
    scenario: Scenario,
    order: int | None,
    warm_start: Solution | None,
    mesh: Mesh | None,
    guess: Trajectory | None,
    max_iter: int | None,
    time_budget_s: float | None,
    bias_torque: FloatArray | None,
    command_interval: float | None,
) -> Solution:
    """:func:`solve` with ``formulation="commands"`` (:mod:`zpm.nominal.commands`)."""
    from zpm import validation
    from zpm.nominal.commands import CommandSolution, solve_commands

    for name, value in (("mesh", mesh), ("guess", guess), ("bias_torque", bias_torque)):
        if value is not None:
            raise validation.ValidationError(
                f"{name}: not used by formulation 'commands' (its mesh has a segment boundary "
                "at every command time); drop it"
            )
    if warm_start is not None and not isinstance(warm_start, CommandSolution):
        raise validation.ValidationError(
            "warm_start: formulation 'commands' warm-starts from a previous command design, "
            f"got {getattr(warm_start, 'formulation', type(warm_start).__name__)!r}"
        )
    if max_iter is not None:
        validation.check_count(max_iter, "max_iter")
    if time_budget_s is not None:
        validation.check_seconds(time_budget_s, "time_budget_s")

    def torque_level() -> Solution:  # the guess: only without a warm start
        return solve(scenario, "inequality")

    return solve_commands(
        scenario, command_interval, order, None, torque_level, warm_start, max_iter, time_budget_s
    )


def _to_solution(
    scenario: Scenario,
    formulation: str,
    grid: Mesh,
    sc: Scales,
    params: FloatArray,
    r: NLPResult,
    elapsed: float,
) -> Solution:
    su, cu = sc.state(formulation), sc.control(formulation)
    cost_unit = sc.cost(formulation)
    limited = r.path_multipliers.shape[1] == 2
    peak = r.free.size > 0
    fns = model.model_functions_cached(formulation, limited, peak)
    k = r.states.shape[0]
    node_params = np.concatenate([params, r.free])  # the node functions see [p; γ]
    ham = np.asarray(
        fns.hamiltonian.map(k)(
            r.states.T,
            r.controls.T,
            r.costates.T,
            r.path_multipliers.T,
            np.tile(node_params, (k, 1)).T,
        )
    ).ravel()
    return Solution(
        scenario_name=scenario.name,
        formulation=formulation,
        order=grid.order,
        t0=float(scenario.t0),
        tf=float(scenario.tf),
        times=grid.times(scenario.t0, scenario.tf),
        states=r.states * su,
        controls=r.controls * cu,
        costates=r.costates * sc.costate(formulation),
        path_multipliers=r.path_multipliers[:, 0] * sc.path_multiplier(formulation),
        nu_initial=r.nu_initial * cost_unit / su,
        nu_terminal=r.nu_terminal
        * cost_unit
        / np.concatenate([sc.state("inequality")[:6], np.ones(3)]),
        hamiltonian=ham * cost_unit / sc.time,
        cost=r.cost * cost_unit,
        h_max=float(scenario.h_max),
        status=r.status,
        iterations=r.iterations,
        solve_time_s=elapsed,
        nlp=r,
        mesh=None if grid.segments == 1 else grid,
        torque_max=scenario.torque_max,
        torque_multipliers=(
            r.path_multipliers[:, 1]
            * model.torque_multiplier_factor(sc, formulation, scenario.torque_max)
            if limited and scenario.torque_max is not None
            else None
        ),
        peak_weight=scenario.peak_weight,
        gamma=float(r.free[0]) * sc.momentum**2 if peak else None,
    )
