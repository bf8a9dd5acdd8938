"""Re-planning through the flight controller, on the command grid (docs/method.md §13.5).

The other guidance modes plan a torque history and issue it as commands by §3's
feed-forward rule.  At long holds (90 s on the ISS) the PD loop does not fly that
history: a held attitude makes its P-term ramp while the vehicle turns, and the flight
rides above the plan (docs/experiments/2026-12-22-guided-commands.md).  A
:class:`CommandReplanner` instead designs the remaining commands themselves, with the PD
law inside the dynamics, from the measured state at an update time ``t_c`` on the
command grid: the command-level design of :mod:`zpm.nominal.commands` (formulation
``"commands"``) re-solved on ``[t_c, t_f]``.  What it plans is what the commands fly in
its model, so the flight departs from the plan only by what the model does not know.

**One NLP for every update.**  The transcription is that of the full maneuver (one LGL
segment of order ``order`` per hold, boundaries at the command times, the lowest-peak
layout).  An update at ``t_c = t_k`` *freezes* the holds before it:

* their segments get zero duration (the ``h_s/2`` parameters), so their defects hold the
  state constant at the initial state, which is the measured one;
* their rate commands are fixed (``lbx = ubx``), and their momentum and torque rows are
  lifted (``±∞``); so is the row of the node at ``t_c``, where the plan cannot act.

So the NLP is built once per flight (or process) and every update is warm-started from
the plan in flight, with its multipliers.

**The model** is the scenario's with the estimate's ``J + ΔĴ`` and ``τ̂`` in the dynamics
(:func:`zpm.nominal.commands.model_parameters`); the PD law keeps the flight software's
``J``.  The attitude commands are the nominal's ``q*(t_i)``, as in the design; the rate
commands are the variables (why: docs/method.md §13).

**The bound is soft, the cap hard.**  A perturbed flight may have no plan within
``h_max``.  With the lowest-peak variable ``γ ≥ |h|²`` at every free node and point
between nodes, the re-plan bounds ``h_max² ≤ γ ≤ h_cap²`` and adds
``w (γ − h_max²)`` to the effort, ``w`` set by :data:`EXCESS_WEIGHT`: inside ``h_max``
it is the effort-optimal design, beyond it the lowest peak the cap allows.

**What flies.**  A converged re-plan whose commands, flown in its own model from the
measured state (DOP853, the plant's tolerances), stay within :data:`AGREEMENT_RTOL` ·
h_max of the planned momentum at the nodes, never reach ``h_cap`` and keep ``q_e0 > 0``.
Anything else raises :class:`CommandReplanError` with the reason, and the mode
(:func:`zpm.correction.updates.command_updater`) flies its fallback instead.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from zpm import attitude
from zpm.control import Commands, command_times
from zpm.correction.laws import CorrectionError
from zpm.lgl import lgl
from zpm.nominal import model
from zpm.nominal.command_nlp import Layout, between_matrix, command_nlp
from zpm.nominal.commands import command_mesh, default_order, midpoint_rates, model_parameters
from zpm.nominal.scaling import scales_for
from zpm.state import MOMENTUM, QUATERNION
from zpm.types import FloatArray

if TYPE_CHECKING:
    from zpm.correction.estimate import ModelError
    from zpm.nominal import Solution
    from zpm.scenario import Scenario

#: Weight of the planned peak² above h_max² against the effort: exceeding h_max² by a
#: fraction ``f`` costs ``EXCESS_WEIGHT · f`` times the nominal's effort.  Large, so that a
#: plan leaves h_max only where it must (a choice, not tuned; docs/method.md §13.5).
EXCESS_WEIGHT = 10.0
#: Hard cap on the planned |h|, as a fraction of h_sat (that of the sequential convex
#: planner, :data:`zpm.correction.scp.DEFAULT_CAP_FRACTION`).
CAP_FRACTION = 0.95
#: Largest difference between the plan's momentum and its own flight in its model at the
#: nodes, relative to h_max, for the plan to fly (the designs agree to 3e-5: §13).
AGREEMENT_RTOL = 1e-3
#: IPOPT iterations a re-plan may take (a warm re-plan takes far fewer: §13.5).
DEFAULT_MAX_ITER = 200


class CommandReplanError(CorrectionError):
    """A re-plan that did not converge or failed its checks; ``reason`` says which."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


@dataclass(frozen=True)
class CommandPlan:
    """A re-planned command table from ``t_c`` on, verified against its own flight.

    ``commands`` are the holds from ``t_c`` (the design's grid), ``times`` and ``states``
    the plan's nodes from ``t_c`` (physical), ``planned_peak`` the largest |h| at its
    nodes (the measured start included) and the points between them, ``flown_peak``
    that of the commands flown in the plan's model from the measured state,
    ``agreement`` their largest momentum difference at the nodes.  ``primal`` and
    ``duals`` warm-start the next re-plan.
    """

    t_c: float
    commands: Commands
    times: FloatArray
    states: FloatArray
    planned_peak: float
    flown_peak: float
    agreement: float
    effort: float
    iterations: int
    status: str
    compute_time_s: float
    primal: FloatArray = field(repr=False)
    duals: tuple[FloatArray, FloatArray] = field(repr=False)

    def commands_at(self, times: ArrayLike) -> Commands:
        """The commands in force at each of ``times`` (a command time takes its own)."""
        t = np.asarray(times, dtype=float)
        k = np.clip(np.searchsorted(self.commands.times, t, side="right") - 1, 0, None)
        k = np.minimum(k, len(self.commands) - 1)
        return Commands(
            times=t.copy(), quaternions=self.commands.quaternions[k], rates=self.commands.rates[k]
        )

    def commands_for(self, times: ArrayLike, inertia: ArrayLike, kd: float) -> Commands:
        """:meth:`commands_at`, with the signature of a correction's commands (unused gains)."""
        del inertia, kd  # the plan's commands are the controller's inputs already
        return self.commands_at(times)


class CommandReplanner:
    """Re-plans the remaining commands through the PD loop (module docstring).

    ``scenario`` the maneuver, ``nominal`` its torque-level design (formulation S or Z:
    the attitude commands ``q*(t_i)`` and the first guess), ``command_interval`` the
    flight's hold (s; updates must fall on its grid), ``order`` the LGL order per hold
    (default :func:`zpm.nominal.commands.default_order`), ``max_iter`` IPOPT's cap.
    """

    def __init__(
        self,
        scenario: Scenario,
        nominal: Solution,
        command_interval: float,
        order: int | None = None,
        max_iter: int = DEFAULT_MAX_ITER,
    ) -> None:
        from zpm import validation

        s = validation.check_scenario(scenario)
        interval = validation.check_command_interval(command_interval, s.duration)
        self.scenario = s
        self.nominal = nominal
        self.interval = float(interval)
        self.order = default_order(self.interval) if order is None else int(order)
        self.max_iter = int(max_iter)
        self.tc = command_times(s.t0, s.tf, self.interval)
        self.grid = command_mesh(s.t0, s.tf, self.interval, self.order)
        self.node_times = self.grid.times(s.t0, s.tf)
        self.layout = Layout(self.tc.size, 1, self.order, s.torque_max is not None, True)
        self.scales = scales_for(s)
        self.q_ref = nominal.state_at(self.tc)[:, QUATERNION]
        #: the guess's rate commands where no plan has flown (the same at every update)
        self._midpoint = midpoint_rates(s, nominal, self.tc)
        sc = self.scales
        self._half = 0.5 * np.diff(self.grid.bounds(s.t0, s.tf)) * sc.orbit_rate
        self._hmax2 = (float(s.h_max) / sc.momentum) ** 2
        self.h_cap = CAP_FRACTION * float(s.h_sat)
        self._cap2 = (self.h_cap / sc.momentum) ** 2
        self._weight = 0.0  # set by prepare() from the design's effort
        self._nlp: Any = None
        self.design: CommandPlan | None = None

    def prepare(self) -> None:
        """Set-up, not an update (seconds, once): build the NLP and solve the design.

        The design is the re-plan from the scenario's start with the bound hard
        (``γ = h_max²``): the command-level nominal on the nominal's attitude commands.
        Its effort sets the weight of the soft bound, and it warm-starts the first
        update.  Raises :class:`CommandReplanError` when it does not converge.
        """
        if self._nlp is None:
            self._nlp = command_nlp(self.layout)  # in-process cache: a worker builds it once
        if self.design is not None:
            return
        s = self.scenario
        j = np.asarray(s.inertia, dtype=float)
        try:
            design = self._solve(float(s.t0), s.initial.vector(), j, np.zeros(3), None, hard=True)
        except CommandReplanError as failed:
            raise CommandReplanError(f"the command design: {failed.reason}") from None
        scale = self.scales.cost("inequality")
        self._weight = EXCESS_WEIGHT * max(design.effort / scale, 1e-12) / self._hmax2
        self.design = design

    def __getstate__(self) -> dict[str, Any]:
        """Pickled without the NLP (CasADi's): a worker rebuilds it, the design travels."""
        state = dict(self.__dict__)
        state["_nlp"] = None
        return state

    # -- one update -----------------------------------------------------------------------
    def plan(
        self,
        t_c: float,
        x_meas: ArrayLike,
        error: ModelError | None = None,
        warm: CommandPlan | None = None,
    ) -> CommandPlan:
        """Re-plan the commands from the measured ``[ω, h, q]`` at ``t_c`` (on the grid).

        ``error`` the model-error estimate (used when trusted), ``warm`` the plan in
        flight (its commands are the guess and its multipliers IPOPT's start; the
        nominal's commands by the midpoint rule without one).  Raises
        :class:`CommandReplanError` when the re-plan may not fly.
        """
        self.prepare()
        j_plant, bias = self._model(error)
        return self._solve(float(t_c), x_meas, j_plant, bias, warm or self.design, hard=False)

    def _solve(
        self,
        t_c: float,
        x_meas: ArrayLike,
        j_plant: FloatArray,
        bias: FloatArray,
        warm: CommandPlan | None,
        hard: bool,
    ) -> CommandPlan:
        started = time.perf_counter()
        nlp, lay, s, sc = self._nlp, self.layout, self.scenario, self.scales
        k_c = self._hold_index(float(t_c))
        x = np.array(x_meas, dtype=float).reshape(10)
        q_nom = self.nominal.state_at(np.array([t_c]))[0, QUATERNION]
        if float(np.dot(x[QUATERNION], q_nom)) < 0.0:  # the NLP's continuous sign
            x[QUATERNION] = -x[QUATERNION]
        n, big_k = lay.order, lay.nodes
        k_node = k_c * n  # the node at t_c
        guess_rates = self._guess_rates(warm)
        states = self._flight_states(k_c, x, guess_rates, j_plant, bias)
        su = sc.state("inequality")
        kd_hat = s.kd / sc.orbit_rate
        x_hat = np.empty((big_k, 10))
        x_hat[:k_node] = x / su
        x_hat[k_node:] = states / su
        c_hat = kd_hat * guess_rates / sc.rate
        xi = np.zeros((lay.segments, 10))
        peak2 = float(np.max(np.sum(x_hat[k_node:, MOMENTUM] ** 2, axis=1)))
        gamma = self._hmax2 if hard else min(max(self._hmax2, peak2), self._cap2)
        z0 = np.concatenate([x_hat.ravel(), c_hat.ravel(), xi.ravel(), [gamma]])
        p = self._parameters(k_c, x, j_plant, bias)
        lbx, ubx = np.full(lay.n_z, -np.inf), np.full(lay.n_z, np.inf)
        fixed = slice(10 * big_k, 10 * big_k + 3 * k_c)
        lbx[fixed] = ubx[fixed] = z0[fixed]
        lbg, ubg = self._bounds(k_c, hard)
        args: dict[str, Any] = {"x0": z0, "p": p, "lbg": lbg, "ubg": ubg, "lbx": lbx, "ubx": ubx}
        use_warm = warm is not None
        if warm is not None:
            args.update(lam_g0=warm.duals[0], lam_x0=warm.duals[1])
        solver = nlp.solver(use_warm, self.max_iter, None)
        result = solver(**args)
        stats = solver.stats()
        if not stats.get("success", False):
            status, iterations = stats.get("return_status"), stats.get("iter_count", -1)
            raise CommandReplanError(f"IPOPT: {status} after {iterations} iterations")
        return self._checked(result, stats, p, k_c, x, (j_plant, bias), started)

    # -- pieces ---------------------------------------------------------------------------
    def _hold_index(self, t_c: float) -> int:
        k = int(np.argmin(np.abs(self.tc - t_c)))
        if not abs(self.tc[k] - t_c) <= 1e-6 * max(self.interval, 1.0):
            raise CommandReplanError(
                f"update time {t_c:g} s is not a command time of the {self.interval:g}-s grid"
            )
        return k

    def _model(self, error: ModelError | None) -> tuple[FloatArray, FloatArray]:
        j = np.asarray(self.scenario.inertia, dtype=float)
        if error is None or not bool(error.trusted[0]):
            return j, np.zeros(3)
        return j + np.asarray(error.delta_inertia[0]), np.asarray(error.bias_torque[0])

    def _guess_rates(self, warm: CommandPlan | None) -> FloatArray:
        rates = self._midpoint.copy()
        if warm is None:
            return rates
        k0 = int(np.searchsorted(self.tc, warm.commands.times[0] - 1e-6))
        rates[k0 : k0 + len(warm.commands)] = warm.commands.rates
        return rates

    def _flight_states(
        self, k_c: int, x: FloatArray, rates: FloatArray, j_plant: FloatArray, bias: FloatArray
    ) -> FloatArray:
        """The model's flight of the guessed commands from ``x`` at the free nodes."""
        sim = self._fly(k_c, x, rates, j_plant, bias, self.node_times[k_c * self.order :])
        out = np.asarray(sim.samples, dtype=float)
        ref = self.nominal.state_at(self.node_times[k_c * self.order :])[:, QUATERNION]
        out[:, QUATERNION] *= np.where(np.sum(out[:, QUATERNION] * ref, axis=1) < 0, -1, 1)[:, None]
        return out

    def _fly(
        self,
        k_c: int,
        x: FloatArray,
        rates: FloatArray,
        j_plant: FloatArray,
        bias: FloatArray,
        sample_times: FloatArray,
    ) -> Any:
        from zpm.dynamics import PlantModel
        from zpm.plant.loop import Target
        from zpm.plant.single import simulate

        s = self.scenario
        j = np.asarray(s.inertia, dtype=float)
        cmd = Commands(times=self.tc[k_c:].copy(), quaternions=self.q_ref[k_c:], rates=rates[k_c:])
        plant = PlantModel(
            j, s.orbit_rate, s.h_sat, inertia_error=j_plant - j, bias_torque=bias,
            torque_max=s.torque_max,
        )  # fmt: skip
        end = s.final
        target = Target(*(np.asarray(v) for v in (end.omega, end.momentum, end.quaternion)))
        return simulate(
            cmd, x, float(self.tc[k_c]), s.tf, plant, j, s.kp, s.kd, target,
            sample_times=sample_times,
        )  # fmt: skip

    def _parameters(
        self, k_c: int, x: FloatArray, j_plant: FloatArray, bias: FloatArray
    ) -> FloatArray:
        s, sc = self.scenario, self.scales
        half = self._half.copy()
        half[:k_c] = 0.0  # the frozen holds: zero duration
        parts = [
            model_parameters(s, plant_inertia=j_plant, bias_torque=bias, initial=x),
            half,
            self.q_ref.ravel(),
        ]
        if self.layout.torque_limit and s.torque_max is not None:
            parts.append(np.asarray(model.torque_row(sc, s.torque_max)))
        parts.append(np.array([self._weight]))
        return np.concatenate(parts)

    def _bounds(self, k_c: int, hard: bool) -> tuple[FloatArray, FloatArray]:
        rows, lay = self._nlp.rows, self.layout
        lbg, ubg = rows.lbg.copy(), rows.ubg.copy()
        n, big_k = lay.order, lay.nodes
        mom = np.arange(rows.momentum.start, rows.momentum.stop)
        per = between_matrix(n).shape[0]
        lift = np.concatenate(
            [mom[: k_c * n + 1], mom[big_k : big_k + k_c * per]]
        )  # nodes up to t_c, points between frozen nodes
        ubg[lift] = np.inf
        if rows.n_torque:
            tor = np.arange(rows.torque.start, rows.torque.stop)
            lbg[tor[: k_c * (n + 1)]] = -np.inf
            ubg[tor[: k_c * (n + 1)]] = np.inf
        g_gamma = rows.terminal.stop  # rows [γ, γ − h_max²]
        lbg[g_gamma] = self._hmax2
        ubg[g_gamma + 1] = 0.0 if hard else self._cap2 - self._hmax2
        return lbg, ubg

    def _checked(
        self,
        result: dict[str, Any],
        stats: dict[str, Any],
        p: FloatArray,
        k_c: int,
        x: FloatArray,
        plant: tuple[FloatArray, FloatArray],
        started: float,
    ) -> CommandPlan:
        """The converged re-plan, checked against its own flight in ``plant`` (J + ΔĴ, τ̂)."""
        nlp, lay, s, sc = self._nlp, self.layout, self.scenario, self.scales
        j_plant, bias = plant
        z = np.asarray(result["x"]).ravel()
        g = np.asarray(result["g"]).ravel()
        x_hat, c_hat, _, free = lay.unpack(z)
        n, big_k = lay.order, lay.nodes
        k_node = k_c * n
        states = x_hat[k_node:] * sc.state("inequality")
        rates = c_hat / (s.kd / sc.orbit_rate) * sc.rate
        rows = nlp.rows
        per = between_matrix(n).shape[0]
        mom = g[rows.momentum] + float(free[0])  # |ĥ|² at the nodes, then between
        planned2 = np.concatenate([mom[k_node:big_k], mom[big_k + k_c * per :]])
        planned = float(np.sqrt(max(float(planned2.max()), 0.0))) * sc.momentum
        u_nodes, qe0 = (np.asarray(v) for v in nlp.node_outputs(z, p))
        if not float(qe0.ravel()[k_c * (n + 1) :].min()) > 0.0:
            raise CommandReplanError("the PD law's error sign q_e0 > 0 fails (beyond 180 deg)")
        times = self.node_times[k_node:]
        flown = self._fly(k_c, x, rates, j_plant, bias, times)
        got = np.asarray(flown.samples, dtype=float)
        agreement = float(np.abs(got[:, MOMENTUM] - states[:, MOMENTUM]).max())
        if flown.saturated or not flown.peak_momentum < self.h_cap:
            raise CommandReplanError(
                f"its own flight peaks at {flown.peak_momentum:.6g} >= the cap {self.h_cap:.6g}"
            )
        if not agreement <= AGREEMENT_RTOL * float(s.h_max):
            raise CommandReplanError(
                f"its own flight departs from the plan by {agreement:.3g} in |h| at the nodes"
            )
        u = u_nodes.T.reshape(lay.segments, n + 1, 3)[k_c:]
        w = np.asarray(lgl(n).weights, dtype=float)
        seg = 0.5 * np.diff(self.grid.bounds(s.t0, s.tf))[k_c:]
        effort = float(np.sum(seg * (np.sum((u * sc.torque) ** 2, axis=2) @ w)))
        cmd = Commands(
            times=self.tc[k_c:].copy(),
            quaternions=attitude.normalize(self.q_ref[k_c:]),
            rates=rates[k_c:].copy(),
        )
        return CommandPlan(
            t_c=float(self.tc[k_c]),
            commands=cmd,
            times=times,
            states=states,
            planned_peak=planned,
            flown_peak=float(flown.peak_momentum),
            agreement=agreement,
            effort=effort,
            iterations=int(stats.get("iter_count", -1)),
            status=str(stats.get("return_status")),
            compute_time_s=time.perf_counter() - started,
            primal=z,
            duals=(np.asarray(result["lam_g"]).ravel(), np.asarray(result["lam_x"]).ravel()),
        )


__all__ = ["CommandPlan", "CommandReplanError", "CommandReplanner", "EXCESS_WEIGHT"]
