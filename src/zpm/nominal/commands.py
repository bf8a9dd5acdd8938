"""Commands as flown: the command-level design, formulation ``"commands"`` (docs/method.md §13).

The ISS flies a table of attitude-and-rate commands held for ``Δ`` seconds through its PD
law (docs/method.md §3).  The torque-level formulations design a torque history and derive
commands from it afterwards; this one designs the commands themselves, with the PD law
(C1)–(C2) inside the dynamics (:mod:`zpm.nominal.command_nlp` builds the NLP):

* one command per interval ``[t_i, t_{i+1})``, ``t_i = t_0 + iΔ``, held (zero-order hold);
  the attitude command is the torque-level nominal's ``q*(t_i)`` (§3's rule) and the rate
  command ``ω_c,i`` is the design variable (why only the rate: docs/method.md §13);
* a multi-segment LGL mesh with a segment boundary at every command time (``sub``
  segments of order ``order`` per interval), so each segment sees one constant command;
* formulation Z's objective ``∫ uᵀu dt`` and bound ``|h| ≤ h_max`` (at the nodes and at
  points between them), the lowest-peak option and the torque limit (as a constraint on
  the controller's output, never active saturation), the boundary states of §5.3;
* initial guess: the torque-level nominal (solved here unless given) and the commands of
  §3's rule, its states replaced by the model's flight of those commands.

The result is a :class:`CommandSolution`, a :class:`~zpm.nominal.Solution` carrying its
``commands``: flown in the plant at the same interval it is its own prediction.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike, NDArray

from zpm import attitude
from zpm.control import Commands, command_times
from zpm.lgl import Mesh, lgl
from zpm.nominal.command_nlp import CommandNLP, Layout, command_nlp, loop_function
from zpm.nominal.scaling import scaled_parameters, scales_for
from zpm.nominal.solution import Solution
from zpm.nominal.transcription import ConvergenceError
from zpm.state import MOMENTUM, OMEGA, QUATERNION
from zpm.types import FloatArray

if TYPE_CHECKING:
    from zpm.plant.single import SimulationResult
    from zpm.scenario import Scenario

#: The formulation's name (``zpm solve --formulation commands``, ``zpm.solve(formulation=...)``).
FORMULATION = "commands"
#: Default LGL order of each segment: 4 for holds longer than 30 s, else 2.
LONG_HOLD_S = 30.0


def default_order(interval: float) -> int:
    """LGL order per segment for a hold of ``interval`` s (measured: docs/method.md §13)."""
    return 4 if interval > LONG_HOLD_S else 2


@dataclass(frozen=True)
class CommandSolution(Solution):
    """A command-level design: a :class:`~zpm.nominal.Solution` that carries its commands.

    ``controls`` are the controller's torques at the nodes (at a command time the new
    command's); :meth:`control_at` evaluates the PD law on the interpolated state with the
    command in force, and :attr:`effort` integrates each segment's own torques.
    ``segment_torques`` ``(S, N+1, 3)`` and ``segment_costates`` ``(S, N+1, 10)`` are each
    segment's values (both sides of a command time), the costates by (H2) with the
    segment's own weights (docs/method.md §13, (K2)).  ``primal`` and ``duals`` are the
    NLP's solution and multipliers (``lam_g``, ``lam_x``), for a warm start.
    """

    commands: Commands | None = field(default=None, compare=False)
    command_interval: float = 0.0
    kp: float = 0.0
    kd: float = 0.0
    inertia: FloatArray | None = field(default=None, repr=False, compare=False)
    segment_torques: FloatArray | None = field(default=None, repr=False, compare=False)
    segment_costates: FloatArray | None = field(default=None, repr=False, compare=False)
    guess_solve_time_s: float = field(default=0.0, compare=False)
    build_time_s: float = field(default=0.0, compare=False)
    nlp_cached: bool = field(default=False, compare=False)
    primal: FloatArray | None = field(default=None, repr=False, compare=False)
    duals: tuple[FloatArray, FloatArray] | None = field(default=None, repr=False, compare=False)

    def control_at(self, t: ArrayLike) -> FloatArray:
        """The controller's torque (C2) at times ``t``: the interpolated state, the command
        in force (a command time takes the new command).
        """
        from zpm.control import pd_torque

        tt = np.atleast_1d(np.asarray(t, dtype=float))
        x = self.state_at(tt)
        cmd = self._commands()
        k = in_force(cmd, tt)
        return pd_torque(
            x[:, QUATERNION], x[:, OMEGA], cmd.quaternions[k], cmd.rates[k],
            self._inertia(), self.kp, self.kd,
        )  # fmt: skip

    @property
    def effort(self) -> float:
        """``∫ uᵀu dt`` by each segment's LGL quadrature of its own torques (torque² · time)."""
        if self.segment_torques is None:
            return super().effort
        b = self.grid.bounds(self.t0, self.tf)
        w = np.asarray(lgl(self.grid.orders[0]).weights)
        per = np.sum(self.segment_torques**2, axis=2) @ w  # (S,)
        return float(np.sum(0.5 * np.diff(b) * per))

    def _commands(self) -> Commands:
        if self.commands is None:
            raise ValueError("a command design without its commands")
        return self.commands

    def _inertia(self) -> FloatArray:
        if self.inertia is None:
            raise ValueError("a command design without its controller inertia")
        return self.inertia

    def commands_every(self, interval: float) -> Commands:
        """The designed commands as a table every ``interval`` s: at each time tag the
        command in force (the same flight whenever ``interval`` divides the design's).
        """
        cmd = self._commands()
        t = command_times(self.t0, self.tf, interval)
        k = in_force(cmd, t)
        q = cmd.quaternions[k]
        return Commands(times=t, quaternions=np.where(q[:, :1] < 0.0, -q, q), rates=cmd.rates[k])


def command_mesh(t0: float, tf: float, interval: float, order: int, sub: int = 1) -> Mesh:
    """The mesh with a segment boundary at every command time, ``sub`` equal segments of
    LGL order ``order`` per command interval (the last interval may be shorter).
    """
    tc = command_times(t0, tf, interval)
    bounds = np.append(tc, tf)
    parts = [np.linspace(bounds[i], bounds[i + 1], sub + 1)[:-1] for i in range(tc.size)]
    breaks = (np.concatenate([*parts, [tf]]) - t0) / (tf - t0)
    breaks[0], breaks[-1] = 0.0, 1.0
    # Mesh, not zpm.lgl.mesh: a command table has more segments than a torque-level mesh
    return Mesh(orders=(int(order),) * (tc.size * sub), breaks=tuple(float(b) for b in breaks))


def midpoint_rates(scenario: Scenario, nominal: Solution, tc: FloatArray) -> FloatArray:
    """(M, 3) rate commands of §3's rule at each interval's midpoint ``t_m``, the attitude
    held from ``t_i``: the rate that makes (C2) return ``u*(t_m)`` on the nominal state
    at ``t_m`` (rad/s).  The command design's guess (docs/method.md §13).
    """
    from zpm.control import attitude_error

    j = np.asarray(scenario.inertia, dtype=float)
    q_ref = nominal.state_at(tc)[:, QUATERNION]
    t_mid = 0.5 * (tc + np.append(tc[1:], scenario.tf))
    x_mid = nominal.state_at(t_mid)
    u_mid = nominal.control_at(t_mid)[:, 0:3]
    eps = 2.0 * attitude_error(x_mid[:, QUATERNION], q_ref)[:, 1:]
    return np.asarray(
        x_mid[:, OMEGA]
        - np.linalg.solve(scenario.kd * j, u_mid.T).T
        + (scenario.kp / scenario.kd) * eps,
        dtype=float,
    )


def _guess(
    scenario: Scenario, nominal: Solution, tc: FloatArray, times: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Reference attitudes (M, 4), rate commands (M, 3) and node states (K, 10), physical.

    §3's rule at each interval's midpoint with the attitude held from ``t_i``: the rate
    command that makes (C2) return ``u*(t_m)`` on the nominal state at ``t_m``.  The node
    states are the model's flight of these commands (the plant without errors).
    """
    from zpm.dynamics import PlantModel
    from zpm.plant.loop import Target
    from zpm.plant.single import simulate

    j = np.asarray(scenario.inertia, dtype=float)
    q_ref = nominal.state_at(tc)[:, QUATERNION]
    rates = midpoint_rates(scenario, nominal, tc)
    cmd = Commands(times=tc.copy(), quaternions=q_ref, rates=rates)
    plant = PlantModel(j, scenario.orbit_rate, scenario.h_sat)
    end = scenario.final
    target = Target(*(np.asarray(v) for v in (end.omega, end.momentum, end.quaternion)))
    flown = simulate(
        cmd, scenario.initial.vector(), scenario.t0, scenario.tf, plant, j,
        scenario.kp, scenario.kd, target, sample_times=times,
    )  # fmt: skip
    states = np.asarray(flown.samples, dtype=float)
    # the quaternion's sign of the nominal (the NLP's q_e0 > 0 needs one continuous sign)
    ref = nominal.state_at(times)[:, QUATERNION]
    states[:, QUATERNION] *= np.where(np.sum(states[:, QUATERNION] * ref, axis=1) < 0, -1, 1)[
        :, None
    ]
    return q_ref, rates, states


def _parameters(scenario: Scenario, grid: Mesh, q_ref: FloatArray, layout: Layout) -> FloatArray:
    from zpm.nominal import model

    sc = scales_for(scenario)
    model_part = model_parameters(scenario)
    half = 0.5 * np.diff(grid.bounds(scenario.t0, scenario.tf)) * sc.orbit_rate
    parts: list[FloatArray] = [model_part, half, np.asarray(q_ref, dtype=float).ravel()]
    if layout.torque_limit and scenario.torque_max is not None:
        parts.append(np.asarray(model.torque_row(sc, scenario.torque_max)))
    if layout.peak and scenario.peak_weight is not None:
        parts.append(np.array([scenario.peak_weight * sc.momentum**2 / sc.cost("inequality")]))
    return np.concatenate(parts)


def check_arguments(
    scenario: object, command_interval: object, order: object, sub: object
) -> tuple[Scenario, float, int, int]:
    """The command design's arguments checked (:mod:`zpm.validation`, errors name the field)."""
    from zpm import validation

    s = validation.check_scenario(scenario)
    interval = validation.check_command_interval(
        s.command_interval if command_interval is None else command_interval, s.duration
    )
    n = default_order(interval) if order is None else validation.check_command_order(order)
    segments = 1 if sub is None else validation.check_count(sub, "segments_per_command")
    return s, interval, int(n), int(segments)


# 8 parameters: zpm.solve's keywords that apply to this formulation, each a distinct knob.
def solve_commands(
    scenario: Scenario,
    command_interval: float | None = None,
    order: int | None = None,
    sub: int | None = None,
    nominal: Solution | Callable[[], Solution] | None = None,
    warm_start: CommandSolution | None = None,
    max_iter: int | None = None,
    time_budget_s: float | None = None,
) -> CommandSolution:
    """The command-level design of ``scenario`` at ``command_interval`` s (default its own).

    ``order`` is the LGL order of each segment (default :func:`default_order`), ``sub``
    the segments per command interval (default 1); ``nominal`` the torque-level
    formulation-Z design used as the guess and for the attitude commands, or a function
    that solves it, called only when there is no ``warm_start`` (its time counts as the
    guess's; :func:`zpm.nominal.solve` passes one); ``warm_start`` a previous design of
    the same structure (its states, commands and multipliers seed IPOPT).  Raises
    :class:`ConvergenceError` when IPOPT fails or the result breaks a condition of the
    problem (:func:`violations`).
    """
    s, interval, n, segments = check_arguments(scenario, command_interval, order, sub)
    t_start = time.perf_counter()
    guess_time = 0.0
    tc = command_times(s.t0, s.tf, interval)
    grid = command_mesh(s.t0, s.tf, interval, n, segments)
    layout = Layout(tc.size, segments, n, s.torque_max is not None, s.peak_weight is not None)
    if warm_start is not None:
        _check_warm(warm_start, s, layout)
    cached = command_nlp.cache_info().currsize
    nlp = command_nlp(layout)
    was_cached = command_nlp.cache_info().currsize == cached
    sc = scales_for(s)
    times = grid.times(s.t0, s.tf)
    kd_hat = s.kd / sc.orbit_rate
    args: dict[str, Any] = {"lbg": nlp.rows.lbg, "ubg": nlp.rows.ubg}
    if warm_start is not None and warm_start.duals is not None:  # checked by _check_warm
        q_ref = warm_start._commands().quaternions
        lam_g, lam_x = warm_start.duals
        args.update(x0=warm_start.primal, lam_g0=lam_g, lam_x0=lam_x)
    else:
        t_guess = time.perf_counter()
        if nominal is None:
            from zpm import validation

            raise validation.ValidationError(
                "nominal: a command design without a warm_start needs the torque-level "
                "design (or a function solving it) as its guess; pass nominal"
            )
        torque = nominal if isinstance(nominal, Solution) else nominal()
        q_ref, rates, states = _guess(s, torque, tc, times)
        guess_time += time.perf_counter() - t_guess
        parts: list[FloatArray] = [
            (states / sc.state("inequality")).ravel(),
            (kd_hat * rates / sc.rate).ravel(),
            np.zeros(10 * layout.segments),
        ]
        if layout.peak:
            parts.append(np.array([(s.h_max / sc.momentum) ** 2]))
        args["x0"] = np.concatenate(parts)
    p = _parameters(s, grid, q_ref, layout)
    solver = nlp.solver(warm_start is not None, max_iter, time_budget_s)
    result = solver(p=p, **args)
    stats = solver.stats()
    if not stats.get("success", False):
        raise ConvergenceError(str(stats.get("return_status")), int(stats.get("iter_count", -1)))
    elapsed = time.perf_counter() - t_start
    sol = _to_solution(s, nlp, grid, tc, q_ref, p, result, stats, elapsed, interval)
    sol = dataclasses.replace(
        sol,
        guess_solve_time_s=guess_time,
        build_time_s=0.0 if was_cached else nlp.build_time_s,
        nlp_cached=was_cached,
    )
    found = violations(s, sol)
    if found:
        raise ConvergenceError(sol.status, sol.iterations, condition="; ".join(found))
    return sol


def _check_warm(warm: CommandSolution, s: Scenario, layout: Layout) -> None:
    """Refuse a warm start that is not a command design of this scenario and structure."""
    from zpm import validation

    if (
        warm.scenario_name != s.name
        or warm.primal is None
        or warm.duals is None
        or warm.commands is None
        or warm.primal.size != layout.n_z
    ):
        raise validation.ValidationError(
            "warm_start: a command design of another scenario, command interval or order; "
            "warm-start from a design of this structure, or omit it"
        )


# 10 parameters: the solve's pieces, built by solve_commands just above; one call.
def _to_solution(
    s: Scenario,
    nlp: CommandNLP,
    grid: Mesh,
    tc: FloatArray,
    q_ref: FloatArray,
    p: FloatArray,
    result: dict[str, ca.DM],
    stats: dict[str, object],
    elapsed: float,
    interval: float,
) -> CommandSolution:
    layout, rows = nlp.layout, nlp.rows
    sc = scales_for(s)
    z = np.asarray(result["x"]).ravel()
    lam = np.asarray(result["lam_g"]).ravel()
    x_hat, c_hat, _, free = layout.unpack(z)
    n, segs = layout.order, layout.segments
    u_seg, _ = (np.asarray(v) for v in nlp.node_outputs(z, p))
    u_seg = u_seg.T.reshape(segs, n + 1, 3) * sc.torque
    w = np.asarray(lgl(n).weights)
    big_lam = lam[: rows.n_defects].reshape(segs, n + 1, 10)
    seg_lam = -big_lam / w[None, :, None]  # (H2) per segment, scaled
    half = 0.5 * np.diff(grid.bounds(s.t0, s.tf)) * sc.orbit_rate
    idx = layout.segment_nodes()
    weighted = np.zeros((layout.nodes, 10))
    np.add.at(weighted, idx.ravel(), (half[:, None, None] * big_lam).reshape(-1, 10))
    unit_w = grid.weights(s.t0, s.tf) * sc.orbit_rate  # W_k in scaled time
    costates = -weighted / unit_w[:, None]  # (H2m)
    mu_h = lam[rows.momentum][: layout.nodes] / unit_w
    controls = np.concatenate([u_seg[:, :-1, :].reshape(-1, 3), u_seg[-1:, -1, :]])
    rates = c_hat / (s.kd / sc.orbit_rate) * sc.rate
    # the NLP's signs (continuous along the design, q_e0 > 0 at its nodes); a table takes
    # the q0 >= 0 representatives (commands_every), the plant's PD law picks its sign itself
    cmd = Commands(times=tc.copy(), quaternions=attitude.normalize(q_ref), rates=rates)
    nu = lam[rows.initial], lam[rows.terminal]
    cost_unit = sc.cost("inequality")
    su = sc.state("inequality")
    states = x_hat * su
    lam_phys = costates * sc.costate("inequality")
    f = _node_rhs(s, states, grid.times(s.t0, s.tf), cmd)
    mu_phys = mu_h * sc.path_multiplier("inequality")
    ham = (
        np.sum(controls**2, axis=1)
        + np.sum(lam_phys * f, axis=1)
        + mu_phys * (np.sum(states[:, MOMENTUM] ** 2, axis=1) - s.h_max**2)
    )
    return CommandSolution(
        scenario_name=s.name,
        formulation=FORMULATION,
        order=grid.order,
        t0=float(s.t0),
        tf=float(s.tf),
        times=grid.times(s.t0, s.tf),
        states=states,
        controls=controls,
        costates=lam_phys,
        path_multipliers=mu_phys,
        nu_initial=nu[0] * cost_unit / su,
        nu_terminal=nu[1] * cost_unit / np.concatenate([su[:6], np.ones(3)]),
        hamiltonian=ham,
        cost=float(result["f"]) * cost_unit,
        h_max=float(s.h_max),
        status=str(stats.get("return_status")),
        iterations=int(stats.get("iter_count", -1)),  # type: ignore[call-overload]
        solve_time_s=elapsed,
        mesh=grid,
        torque_max=s.torque_max,
        peak_weight=s.peak_weight,
        gamma=float(free[0]) * sc.momentum**2 if free.size else None,
        commands=cmd,
        command_interval=float(interval),
        kp=float(s.kp),
        kd=float(s.kd),
        inertia=np.asarray(s.inertia, dtype=float),
        segment_torques=u_seg,
        segment_costates=seg_lam * sc.costate("inequality")[None, None, :],
        primal=z,
        duals=(lam, np.asarray(result["lam_x"]).ravel()),
    )


def model_parameters(
    s: Scenario,
    plant_inertia: FloatArray | None = None,
    bias_torque: FloatArray | None = None,
    initial: FloatArray | None = None,
) -> FloatArray:
    """The model part of the NLP's parameter vector: formulation Z's, ``K̂_p, K̂_d`` and
    the controller's inertia (the scenario's).

    A design's model is the scenario's.  A re-plan (:mod:`zpm.correction.command_replan`)
    gives the plant's estimated ``plant_inertia`` J + ΔĴ and ``bias_torque`` τ̂ (the
    dynamics carry them, the PD law keeps the scenario's J) and its ``initial`` state
    ``[ω, h, q]``, all physical.
    """
    from zpm.nominal import model

    sc = scales_for(s)
    gains = [s.kp / sc.orbit_rate**2, s.kd / sc.orbit_rate]
    j_c = np.asarray(s.inertia, dtype=float) / sc.inertia
    base = scaled_parameters(s, "inequality", bias_torque)
    if plant_inertia is not None or initial is not None:
        n = model.n_states("inequality")
        x0, xf, tau = base[19 : 19 + n], base[19 + n : 29 + n], base[29 + n : 32 + n]
        if initial is not None:
            x0 = np.asarray(initial, dtype=float) / sc.state("inequality")
        j = j_c if plant_inertia is None else np.asarray(plant_inertia, dtype=float) / sc.inertia
        base = model.pack_params(j, s.h_max / sc.momentum, x0, xf, tau)
    return np.concatenate([base, gains, j_c.ravel(order="F")])


def loop_outputs(
    s: Scenario, states: FloatArray, q_c: FloatArray, omega_c: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The NLP's own closed loop at physical ``states`` (K, 10) under commands ``(q_c,
    ω_c)`` (K, 4), (K, 3): ``(ẋ (K, 10) per s, u (K, 3), q_e0 (K,))``, physical units.
    """
    sc = scales_for(s)
    su = sc.state("inequality")
    k = states.shape[0]
    c_hat = (s.kd / sc.orbit_rate) * np.asarray(omega_c) / sc.rate
    pm = model_parameters(s)
    f, u, qe0 = loop_function().map(k)(
        (states / su).T, c_hat.T, np.asarray(q_c).T, np.tile(pm, (k, 1)).T
    )
    return (
        np.asarray(f).T * su * sc.orbit_rate,
        np.asarray(u).T * sc.torque,
        np.asarray(qe0).ravel(),
    )


def in_force(cmd: Commands, times: FloatArray) -> NDArray[np.intp]:
    """Index of the command in force at each of ``times`` (a command time: the new one)."""
    k = np.searchsorted(cmd.times, np.asarray(times, dtype=float), side="right") - 1
    return np.clip(k, 0, len(cmd) - 1)


def _node_rhs(s: Scenario, states: FloatArray, times: FloatArray, cmd: Commands) -> FloatArray:
    """(D1), (A4) with the PD torque of the command in force at each node (physical)."""
    k = in_force(cmd, times)
    return loop_outputs(s, states, cmd.quaternions[k], cmd.rates[k])[0]


#: Tolerances of :func:`violations` (those of :mod:`zpm.nominal.verify` where they match).
BOUNDARY_RTOL = 1e-6
ATTITUDE_TOL_RAD = 1e-6
BOUND_RTOL = 1e-5
TORQUE_RTOL = 1e-6


def violations(s: Scenario, sol: CommandSolution) -> list[str]:
    """Every condition of the problem ``sol`` breaks (readable phrases; empty if none):
    boundary states, the bound at the nodes, the torque limit, ``q_e0 > 0`` at the
    nodes (the sign the NLP's PD law assumes).
    """
    out: list[str] = []
    x = sol.states
    for label, k, spec in (("initial", 0, s.initial), ("final", -1, s.final)):
        d_w = float(np.abs(x[k, OMEGA] - np.asarray(spec.omega)).max())
        if not d_w <= BOUNDARY_RTOL * s.orbit_rate:
            out.append(f"the {label} rate condition (|dw| = {d_w:.3g} rad/s)")
        d_h = float(np.abs(x[k, MOMENTUM] - np.asarray(spec.momentum)).max())
        if not d_h <= BOUNDARY_RTOL * s.h_max:
            out.append(f"the {label} momentum condition (|dh| = {d_h:.3g})")
        angle = float(attitude.error_angle(attitude.normalize(x[k, QUATERNION]), spec.quaternion))
        if not angle <= ATTITUDE_TOL_RAD:
            out.append(f"the {label} attitude condition (error {angle:.3g} rad)")
    bound = s.h_max if sol.gamma is None else math.sqrt(max(sol.gamma, 0.0))
    peak = float(np.linalg.norm(x[:, MOMENTUM], axis=1).max())
    if not peak <= (1.0 + BOUND_RTOL) * bound:
        out.append(f"the momentum bound |h| <= {bound:g} at the nodes (|h| = {peak:.6g})")
    if s.torque_max is not None and sol.segment_torques is not None:
        u_max = float(np.linalg.norm(sol.segment_torques, axis=2).max())
        if not u_max <= (1.0 + TORQUE_RTOL) * s.torque_max:
            out.append(f"the torque limit |u| <= {s.torque_max:g} (|u| = {u_max:.6g})")
    cmd = sol._commands()
    held = in_force(cmd, sol.times)
    qe0 = loop_outputs(s, sol.states, cmd.quaternions[held], cmd.rates[held])[2]
    if not float(qe0.min()) > 0.0:
        out.append("the PD law's error sign q_e0 > 0 (an error beyond 180 deg)")
    return out


def fly_design(
    scenario: Scenario, sol: CommandSolution, command_interval: float | None = None
) -> SimulationResult:
    """Fly the designed commands open loop in the plant (the optimiser's model), every
    ``command_interval`` s (default the design's): the command in force at each tag.
    """
    from zpm.command_table import CommandTable, fly_table

    cmd = sol._commands() if command_interval is None else sol.commands_every(command_interval)
    return fly_table(scenario, CommandTable(cmd.times, cmd.quaternions, cmd.rates, None))


def flight_agreement(scenario: Scenario, sol: CommandSolution) -> FloatArray:
    """``max_k |x_flown(t_k) − x_k|`` per state (10,), physical: the design against its own
    flight in the plant at the nodes (DOP853 at the plant's tolerances).
    """
    from zpm.dynamics import PlantModel
    from zpm.plant.loop import Target
    from zpm.plant.single import simulate

    j = np.asarray(scenario.inertia, dtype=float)
    end = scenario.final
    flown = simulate(
        sol._commands(), scenario.initial.vector(), scenario.t0, scenario.tf,
        PlantModel(j, scenario.orbit_rate, scenario.h_sat, torque_max=scenario.torque_max),
        j, scenario.kp, scenario.kd,
        Target(*(np.asarray(v) for v in (end.omega, end.momentum, end.quaternion))),
        sample_times=sol.times,
    )  # fmt: skip
    got = np.asarray(flown.samples, dtype=float)
    sign = np.where(np.sum(got[:, QUATERNION] * sol.states[:, QUATERNION], axis=1) < 0, -1, 1)
    got[:, QUATERNION] *= sign[:, None]
    return np.abs(got - sol.states).max(axis=0)
