"""The batched plant: many flights of one maneuver at once, fixed-step RK4 (docs/method.md §8).

The same closed loop as the single flight (:mod:`zpm.plant.loop`), vectorised
over samples, with guidance updates at command times (docs/method.md §7.4):
what campaigns and the oracle fly.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from zpm import attitude
from zpm.control import Commands
from zpm.plant.loop import (
    Derivative,
    Target,
    batch_derivative,
    checked_torque_max,
    loop_parameters,
)
from zpm.state import MOMENTUM, OMEGA, QUATERNION
from zpm.types import FloatArray


class BatchUpdate(Protocol):
    """A guidance update of a batch: at ``time_s``, states (S, 10) → per-sample commands.

    ``commands`` returns quaternions (S, M, 4) and rates (S, M, 3) for the
    command times from ``time_s`` to the end of the maneuver, optionally a
    third array (S,) saying which samples take them (the others keep their
    commands), or a :class:`BatchCommands`.  An update with an ``estimator``
    attribute (an :class:`EstimatorFactory`, e.g.
    :class:`zpm.correction.estimate.Accumulator`) is called as
    ``commands(states, estimate)`` with the estimate of the flight so far
    (:meth:`Estimator.estimate`).
    """

    time_s: float

    def commands(self, states: FloatArray, *estimate: Any) -> Any:
        """Commands of the samples at ``states`` (S, 10), given the guidance's ``estimate``."""


class Estimator(Protocol):
    """The model-error estimator a batch feeds as it flies (docs/method.md §7.5).

    The plant hands it each RK4 step's four stages and closes a window every
    ``window_s`` seconds at a command update; what it estimates is the guidance's.
    """

    window_s: float

    @property
    def window_start(self) -> float:
        """Start time of the open window, s."""

    def start(self, t: float, x: FloatArray) -> None:
        """Open a window at ``t`` (s) at states ``x`` (S, 10)."""

    def add_rk4(self, h: float, stages: Sequence[FloatArray]) -> None:
        """Add one RK4 step of length ``h`` (s) from its four stage states (each (S, 10))."""

    def add_samples(self, times: ArrayLike, states: ArrayLike) -> None:
        """Add measured ``states`` (S, K, 10) at ``times`` (K,) s to the open window."""

    def close(self, t: float, x: FloatArray) -> None:
        """End the open window at ``t`` (s) with states ``x`` (S, 10)."""

    def estimate(self) -> Any:
        """The estimate of all closed windows."""


class EstimatorFactory(Protocol):
    """``(controller inertia, orbit rate, samples) →`` a fresh :class:`Estimator`;
    ``noise``: the sensors its states come from (the Bayesian estimate).
    """

    def __call__(
        self, model_inertia: ArrayLike, orbit_rate: float, samples: int, *, noise: Any = None
    ) -> Estimator:
        """A fresh estimator of ``samples`` samples (controller inertia, orbit rate in rad/s)."""


@dataclass(frozen=True)
class BatchCommands:
    """What a batch update returns: commands, which samples take them, the planned peaks."""

    quaternions: FloatArray  # (S, M, 4)
    rates: FloatArray  # (S, M, 3)
    accepted: NDArray[np.bool_] | None = None  # (S,)
    planned_peak: FloatArray | None = None  # (S,) NaN where nothing was planned
    #: the guidance's second look at the samples it refused: called with these commands
    #: and the commands the refused samples keep (:class:`KeptCommands`), it returns
    #: these commands with the samples whose plans fly after all accepted
    #: (:func:`zpm.correction.acceptance.rescue_refused`); None: refused stays refused
    rescue: Rescue | None = None


def _below_capacity(out: BatchCommands, h_sat: float) -> BatchCommands:
    """``out`` with every plan whose own peak reaches ``h_sat`` refused (docs/method.md §7.4).

    The rule of every mode, after the guidance's own checks and rescue: no plan above
    the CMGs' capacity flies (:func:`zpm.correction.acceptance.below_capacity` is the
    single flight's).  A refused sample keeps its commands and is counted.
    """
    if out.planned_peak is None:
        return out
    over = np.asarray(out.planned_peak, dtype=float) >= float(h_sat)
    if not over.any():
        return out
    base = np.ones(over.shape, dtype=bool) if out.accepted is None else out.accepted
    return dataclasses.replace(out, accepted=base & ~over, rescue=None)


class Rescue(Protocol):
    """A guidance's decision on the samples it refused, given what keeping their commands flies."""

    def __call__(self, out: BatchCommands, kept: KeptCommands) -> BatchCommands:
        """``out`` with the decision on the samples refused, given the ``kept`` commands."""


@dataclass(frozen=True)
class KeptCommands:
    """The samples an update refused, the commands they keep, and the flight's constants.

    What a :class:`Rescue` needs to predict keeping the commands in force to the
    end of the maneuver in the guidance's own model (the controller's inertia,
    no disturbance): the plant hands it over and leaves the decision to the guidance.
    """

    samples: NDArray[np.intp]  # (R,) indices of the refused samples in the batch
    commands: Commands  # the command times (the batch's)
    quaternions: FloatArray  # (R, M, 4) the commands in force of the refused samples
    rates: FloatArray  # (R, M, 3)
    states: FloatArray  # (R, 10) their states at t_c
    t_c: float
    t_stop: float
    inertia: FloatArray  # the controller's (the guidance's model)
    orbit_rate: float
    h_sat: float
    kp: float
    kd: float
    target: Target
    max_step: float
    torque_max: float | None


def _estimator_of(update: BatchUpdate) -> EstimatorFactory | None:
    return getattr(update, "estimator", None)


def _batch_commands(result: Any) -> BatchCommands:
    if isinstance(result, BatchCommands):
        return result
    if len(result) == 3:
        return BatchCommands(result[0], result[1], np.asarray(result[2], dtype=bool))
    return BatchCommands(result[0], result[1])


@dataclass(frozen=True)
class BatchResult:
    """Many flown maneuvers at once: per-sample summaries, no histories.

    ``saturation_time_s`` is NaN where a sample never saturated;
    ``peak_momentum`` is ``h_sat`` where it did (docs/method.md §2).
    """

    h_sat: float
    peak_momentum: FloatArray
    saturated: NDArray[np.bool_]
    saturation_time_s: FloatArray
    final_states: FloatArray
    attitude_error_deg: FloatArray
    rate_error: FloatArray
    momentum_error: FloatArray
    step_s: float
    #: per sample, over the guidance updates: the largest planned peak |h| (NaN: no
    #: plan), the number of plans refused or failed, the last model-error estimate
    planned_peak: FloatArray | None = None
    updates_refused: FloatArray | None = None
    updates_fallback: FloatArray | None = None  # reopt: correction flown for a failed solve
    estimate_delta_inertia: FloatArray | None = None
    estimate_bias_torque: FloatArray | None = None
    #: with sensors, the last estimate's posterior mean θ̂ (before shrinking) and σ (S, 9)
    estimate_posterior: FloatArray | None = None
    estimate_std: FloatArray | None = None

    @property
    def peak_momentum_pct(self) -> FloatArray:
        """Peak momentum of each sample, % of ``h_sat``."""
        return 100.0 * self.peak_momentum / self.h_sat

    @property
    def rate_error_mdeg_s(self) -> FloatArray:
        """Final rate error of each sample, mdeg/s."""
        return np.degrees(self.rate_error) * 1e3

    def __len__(self) -> int:
        return int(self.peak_momentum.size)


def _hermite(p0: Any, p1: Any, m0: Any, m1: Any, s: Any) -> Any:
    """The cubic Hermite interpolant of ``|h|²`` over a step at ``s`` in [0, 1]."""
    s2 = s * s
    s3 = s2 * s
    return (
        (2 * s3 - 3 * s2 + 1) * p0
        + (s3 - 2 * s2 + s) * m0
        + (3 * s2 - 2 * s3) * p1
        + (s3 - s2) * m1
    )


def _hermite_peak(p0: Any, p1: Any, m0: Any, m1: Any) -> tuple[Any, Any]:
    """Maximum over a step of the cubic Hermite interpolant of ``|h|²``, and where (s in [0, 1]).

    ``p0, p1`` are the end values and ``m0, m1`` the end slopes times the step;
    where the slope turns from + to − the peak lies inside the step, at a
    root of the interpolant's quadratic derivative ``a s² + b s + c``.
    """
    a = 6.0 * (p0 - p1) + 3.0 * (m0 + m1)
    b = 6.0 * (p1 - p0) - 4.0 * m0 - 2.0 * m1
    c = m0
    inside = (m0 > 0.0) & (m1 < 0.0)
    best = np.maximum(p0, p1)
    where = np.where(p1 >= p0, 1.0, 0.0)
    if not np.any(inside):
        return best, where
    disc = np.sqrt(np.maximum(b * b - 4.0 * a * c, 0.0))
    safe_a = np.where(np.abs(a) > 1e-300, a, 1.0)
    linear = np.abs(a) <= 1e-12 * (np.abs(b) + np.abs(c))
    for root in ((-b + disc) / (2.0 * safe_a), (-b - disc) / (2.0 * safe_a)):
        sroot = np.clip(np.where(linear, -c / np.where(b != 0.0, b, 1.0), root), 0.0, 1.0)
        val = _hermite(p0, p1, m0, m1, sroot)
        higher = inside & (val > best)
        where = np.where(higher, sroot, where)
        best = np.where(inside, np.maximum(best, val), best)
    return best, where


def _hermite_crossing(p0: Any, p1: Any, m0: Any, m1: Any, level: float, s_peak: Any) -> Any:
    """First ``s`` in ``[0, s_peak]`` where the Hermite interpolant reaches ``level``.

    The interpolant rises from ``p0 < level`` to its peak ``≥ level`` at ``s_peak``
    (its derivative has no root in between), so bisection brackets the crossing;
    40 halvings leave it within 1e-12 of the step.
    """
    lo = np.zeros_like(np.asarray(s_peak, dtype=float))
    hi = np.asarray(s_peak, dtype=float).copy()
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        above = _hermite(p0, p1, m0, m1, mid) >= level
        hi = np.where(above, mid, hi)
        lo = np.where(above, lo, mid)
    return hi


def _rows(x: tuple[Any, ...]) -> FloatArray:
    """``np.column_stack(x)`` of a state's 10 components, (S,) arrays or floats: (S, 10)."""
    return np.array(x, dtype=float).reshape(10, -1).T.copy()


class _Navigated:
    """The batch's sensors and navigation (:func:`simulate_batch`'s ``sensing``)."""

    def __init__(self, sensing: Any, t0: float, tf: float, x0: FloatArray) -> None:
        self.sensing = sensing
        self.model = sensing.model
        dt = float(sensing.interval)
        count = int(np.floor((tf - t0) / dt * (1.0 + 1e-12))) + 1
        self.times = t0 + dt * np.arange(count)
        self.next = 1
        self._t: list[float] = []
        self._x: list[FloatArray] = []
        first, _ = sensing.observe_history(x0[:, None, :])
        self.time = float(t0)
        self.state: FloatArray = first[:, 0]

    @classmethod
    def of(
        cls, sensing: Any, samples: int, t0: float, tf: float, x0: FloatArray
    ) -> _Navigated | None:
        if sensing is None or sensing.model.is_zero:
            return None
        if sensing.samples != samples or sensing.count != 0:
            raise ValueError(
                f"sensing must be fresh and of the batch's {samples} samples, got "
                f"{sensing.samples} samples, {sensing.count} observed"
            )
        return cls(sensing, t0, tf, x0)

    def sample(self, t_a: float, h: float, x: Any, x_new: Any, d: Any, d_new: Any) -> None:
        """The true states at the measurement times in ``(t_a, t_a + h]``: cubic Hermite."""
        # the first measurement time after t_a + h (1 + 1e-9): the times are increasing
        end = max(self.next, int(np.searchsorted(self.times, t_a + h + 1e-9 * h, "right")))
        if end == self.next:
            return
        ts = self.times[self.next : end]
        at = np.clip((ts - t_a) / h, 0.0, 1.0)[None, :, None]
        p0, p1 = _rows(x)[:, None, :], _rows(x_new)[:, None, :]
        m0, m1 = h * _rows(d)[:, None, :], h * _rows(d_new)[:, None, :]
        xs = np.asarray(_hermite(p0, p1, m0, m1, at), dtype=float)  # (S, K, 10)
        q = xs[..., QUATERNION]
        xs[..., QUATERNION] = q / np.sqrt(np.sum(q * q, axis=-1))[..., None]
        self._t.extend(float(t) for t in ts)
        self._x.append(xs)
        self.next = end

    def observe(self, acc: Estimator | None) -> None:
        """Measure and filter the states sampled so far; feed the estimator the pairs."""
        if not self._t:
            return
        navigated, _ = self.sensing.observe_history(np.concatenate(self._x, axis=1))
        if acc is not None:
            acc.add_samples(
                np.concatenate([[self.time], self._t]),
                np.concatenate([self.state[:, None, :], navigated], axis=1),
            )
        self.time = self._t[-1]
        self.state = navigated[:, -1]
        self._t, self._x = [], []

    @property
    def planning(self) -> FloatArray:
        """What an update plans from (S, 10): the latest measurement's navigated state with
        the line-fitted rate (:meth:`zpm.navigation.Navigator.planning_rate`, method.md §12.4).
        """
        return np.asarray(self.sensing.planning_state(), dtype=float)


#: Longest step of the batched RK4 (s): ω_n h ≈ 0.11 keeps RK4's error near 1e-5 relative.
#: Measured: docs/experiments/2026-12-22-tuned-constants.md#default_batch_step_s.
DEFAULT_BATCH_STEP_S = 10.0


# 17 parameters: the batched plant's inputs (arrays per sample and the loop's constants),
# one numeric kernel called by the campaign runner, every argument a distinct quantity.
def simulate_batch(
    commands: Commands,
    x0: ArrayLike,
    t0: float,
    tf: float,
    plant_inertia: ArrayLike,
    bias_torque: ArrayLike,
    orbit_rate: float,
    h_sat: float,
    controller_inertia: ArrayLike,
    kp: float,
    kd: float,
    target: Target,
    max_step: float = DEFAULT_BATCH_STEP_S,
    updates: Sequence[BatchUpdate] = (),
    torque_max: float | None = None,
    per_sample: tuple[FloatArray, FloatArray] | None = None,
    sensing: Any = None,
) -> BatchResult:
    """Fly ``S`` initial states ``x0`` (S, 10) at once with fixed-step RK4.

    The same physics, controller, saturation and outputs as :func:`simulate`
    (one shared implementation, :func:`loop_derivative`), vectorised over
    samples.  ``plant_inertia`` is (3, 3) or per sample (S, 3, 3);
    ``bias_torque`` (3,) or (S, 3).  Each command interval is split into
    equal RK4 steps no longer than ``max_step``; the quaternion is
    re-normalised at every command update, as in the single run.  The peak
    ``|h|`` is the largest of the cubic Hermite interpolants of ``|h|²`` over
    the steps, and a sample saturates where that peak reaches ``h_sat``, as in the
    single run: at a step end (the saturation time interpolated linearly in
    ``|h|²`` within the step) or between the step ends (the time where the
    interpolant reaches ``h_sat²``).

    ``updates`` are guidance updates (docs/method.md §7.4) at command times: each
    maps the batch's states at its time to per-sample commands for that and
    every later command time, which replace the ones in force.  ``torque_max``
    is the CMG torque limit at which the commanded torque saturates
    (docs/method.md §10.4), as :class:`~zpm.dynamics.PlantModel`'s.
    ``per_sample`` optionally gives each sample its own commands from the
    start, quaternions (S, M, 4) and rates (S, M, 3) at ``commands.times``.

    ``sensing`` (a :class:`zpm.navigation.Sensing` of the ``S`` samples, seeded per
    sample) flies the guidance on sensors (docs/method.md §12.4): at every
    measurement time ``t_0 + k / rate_hz`` the true state (the cubic Hermite
    interpolant of the RK4 step, from its end states and derivatives) is measured
    and filtered; updates, their rescue's keep predictions and the estimator see
    the navigated states, and the estimate is the Bayesian one, shrunk to what is
    significant.  ``None`` or noise-free sensors fly exactly the noise-free batch.
    """
    xs = np.asarray(x0, dtype=float)
    if xs.ndim != 2 or xs.shape[1] != 10:
        raise ValueError(f"batch initial states must be (S, 10), got shape {xs.shape}")
    if not np.all(np.isfinite(xs)):
        raise ValueError("batch initial states must be finite")
    if not tf > t0:
        raise ValueError(f"simulation needs tf > t0, got [{t0}, {tf}]")
    if not max_step > 0.0:
        raise ValueError(f"max_step must be positive, got {max_step}")
    # one sample flies on Python floats, as the single run does: NumPy's per-call
    # overhead on (1,) arrays would dominate (measured 5 µs against 240 µs per
    # derivative), and with only + − × ÷ and √ the numbers are the same bits
    scalar = xs.shape[0] == 1
    j_plant_ = np.asarray(plant_inertia, dtype=float)
    bias_ = np.asarray(bias_torque, dtype=float)
    if scalar:
        j_plant_ = j_plant_.reshape(-1, 3, 3)[0]
        bias_ = bias_.reshape(-1, 3)[0]
    prm = loop_parameters(
        j_plant_,
        np.asarray(controller_inertia, dtype=float),
        kp,
        kd,
        orbit_rate,
        h_sat,
        bias_,
        checked_torque_max(torque_max),
    )
    q_ = xs[:, QUATERNION]
    qn = np.sqrt(
        q_[:, 0] * q_[:, 0] + q_[:, 1] * q_[:, 1] + q_[:, 2] * q_[:, 2] + q_[:, 3] * q_[:, 3]
    )
    x: tuple[Any, ...] = tuple(np.ascontiguousarray(xs[:, i]) for i in range(6)) + tuple(
        np.ascontiguousarray(xs[:, i] / qn) for i in range(6, 10)
    )
    if scalar:
        x = tuple(float(c[0]) for c in x)
    hs2 = float(h_sat) ** 2
    hh = x[3] * x[3] + x[4] * x[4] + x[5] * x[5]
    peak2 = hh
    sat_time = np.where(hh >= hs2, t0, np.nan)
    root = math.sqrt if scalar else np.sqrt
    f: Derivative = batch_derivative(prm, xs.shape[0])  # Python floats when scalar

    def hh_rate(state: tuple[Any, ...], d: tuple[Any, ...]) -> Any:
        return 2.0 * (state[3] * d[3] + state[4] * d[4] + state[5] * d[5])  # d|h|²/dt

    bounds = np.concatenate([commands.times[(commands.times > t0) & (commands.times < tf)], [tf]])
    pending = sorted(updates, key=lambda u: u.time_s)
    for u in pending:
        k_u = commands.index_at(u.time_s)
        if not (np.isclose(commands.times[k_u], u.time_s) and t0 <= u.time_s < tf):
            raise ValueError(f"guidance update at {u.time_s} s is not a command time in [t0, tf)")
    n_samples = xs.shape[0]
    per_q: FloatArray | None = None  # per-sample commands once an update has happened
    per_w: FloatArray | None = None
    if per_sample is not None:
        per_q, per_w = (np.array(a, dtype=float) for a in per_sample)  # own copies
        m = commands.times.size
        if per_q.shape != (n_samples, m, 4) or per_w.shape != (n_samples, m, 3):
            raise ValueError(
                f"per-sample commands must be ({n_samples}, {m}, 4) and ({n_samples}, {m}, 3), "
                f"got {per_q.shape} and {per_w.shape}"
            )
    planned = np.full(n_samples, np.nan)
    refused = np.zeros(n_samples)
    acc: Estimator | None = None
    estimate = None
    factory = next((e for u in pending if (e := _estimator_of(u)) is not None), None)
    nav = _Navigated.of(sensing, n_samples, t0, tf, np.column_stack(x))
    if factory is not None:
        if nav is None:
            acc = factory(controller_inertia, orbit_rate, n_samples)
            acc.start(t0, np.column_stack(x))
        else:
            acc = factory(controller_inertia, orbit_rate, n_samples, noise=nav.model)
            acc.start(t0, nav.state)
    t_start = float(t0)
    for t_end in bounds:
        k_cmd = commands.index_at(t_start)
        while pending and pending[0].time_s <= t_start + 1e-9:
            upd = pending.pop(0)
            if per_q is None or per_w is None:
                per_q = np.repeat(commands.quaternions[None], n_samples, axis=0)
                per_w = np.repeat(commands.rates[None], n_samples, axis=0)
            seen = np.column_stack(x) if nav is None else nav.planning
            if _estimator_of(upd) is not None and acc is not None:
                estimate = acc.estimate()
                if nav is not None:
                    estimate = estimate.significant()
                out = _batch_commands(upd.commands(seen, estimate))
            else:
                out = _batch_commands(upd.commands(seen))
            if out.rescue is not None and out.accepted is not None:
                refused_now = np.flatnonzero(~out.accepted)
                if refused_now.size:
                    kept = KeptCommands(
                        refused_now, commands, per_q[refused_now], per_w[refused_now],
                        seen[refused_now], t_start, float(tf),
                        np.asarray(controller_inertia, dtype=float), orbit_rate, h_sat, kp, kd,
                        target, max_step, torque_max,
                    )  # fmt: skip
                    out = out.rescue(out, kept)
            out = _below_capacity(out, h_sat)
            if out.accepted is None:
                per_q[:, k_cmd:] = out.quaternions
                per_w[:, k_cmd:] = out.rates
            else:
                per_q[out.accepted, k_cmd:] = out.quaternions[out.accepted]
                per_w[out.accepted, k_cmd:] = out.rates[out.accepted]
                refused += ~out.accepted
            if out.planned_peak is not None:
                planned = np.fmax(planned, out.planned_peak)
        qc: tuple[Any, ...]
        wc: tuple[Any, ...]
        if per_q is None or per_w is None:
            qc = tuple(float(v) for v in commands.quaternions[k_cmd])
            wc = tuple(float(v) for v in commands.rates[k_cmd])
        elif scalar:
            qc = tuple(float(v) for v in per_q[0, k_cmd])
            wc = tuple(float(v) for v in per_w[0, k_cmd])
        else:
            qc = tuple(np.ascontiguousarray(per_q[:, k_cmd, i]) for i in range(4))
            wc = tuple(np.ascontiguousarray(per_w[:, k_cmd, i]) for i in range(3))
        n_sub = max(1, int(np.ceil((float(t_end) - t_start) / max_step - 1e-9)))
        h = (float(t_end) - t_start) / n_sub
        k1 = f(x, qc, wc)
        for i in range(n_sub):
            s2 = tuple(a + (0.5 * h) * b for a, b in zip(x, k1, strict=True))
            k2 = f(s2, qc, wc)
            s3 = tuple(a + (0.5 * h) * b for a, b in zip(x, k2, strict=True))
            k3 = f(s3, qc, wc)
            s4 = tuple(a + h * b for a, b in zip(x, k3, strict=True))
            k4 = f(s4, qc, wc)
            if acc is not None and nav is None:  # the integrals with the same RK4 stages
                acc.add_rk4(h, [np.column_stack(st) for st in (x, s2, s3, s4)])
            x_new = tuple(
                a + (h / 6.0) * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
                for a, b1, b2, b3, b4 in zip(x, k1, k2, k3, k4, strict=True)
            )
            k1_new = f(x_new, qc, wc)  # reused as the next step's first stage
            if nav is not None:
                nav.sample(t_start + h * i, h, x, x_new, k1, k1_new)
            hh_new = x_new[3] * x_new[3] + x_new[4] * x_new[4] + x_new[5] * x_new[5]
            m0, m1 = h * hh_rate(x, k1), h * hh_rate(x_new, k1_new)
            step_peak2, s_peak = _hermite_peak(hh, hh_new, m0, m1)
            peak2 = np.maximum(peak2, step_peak2)
            crossed = np.isnan(sat_time) & (hh_new >= hs2)
            if crossed.any():
                frac = (hs2 - hh) / np.where(hh_new > hh, hh_new - hh, 1.0)
                t_cross = t_start + h * (i + np.clip(frac, 0.0, 1.0))
                sat_time = np.where(crossed, t_cross, sat_time)
            # |h| can reach h_sat between the step ends and come back down: the
            # interpolant's peak counts, as the single flight's peak event does
            crossed = np.isnan(sat_time) & (step_peak2 >= hs2)
            if crossed.any():
                s_cross = _hermite_crossing(hh, hh_new, m0, m1, hs2, s_peak)
                sat_time = np.where(crossed, t_start + h * (i + s_cross), sat_time)
            x, k1, hh = x_new, k1_new, hh_new
        qn = root(x[6] * x[6] + x[7] * x[7] + x[8] * x[8] + x[9] * x[9])
        x = x[:6] + tuple(c / qn for c in x[QUATERNION])
        t_start = float(t_end)
        if nav is not None:
            nav.observe(acc)
            if acc is not None and nav.time - acc.window_start >= acc.window_s - 1e-9:
                acc.close(nav.time, nav.state)
        elif acc is not None and t_start - acc.window_start >= acc.window_s - 1e-9:
            acc.close(t_start, np.column_stack(x))
    final = np.column_stack(x)
    sat_time = np.atleast_1d(np.asarray(sat_time, dtype=float))
    peak2 = np.atleast_1d(np.asarray(peak2, dtype=float))
    saturated = ~np.isnan(sat_time)
    att = np.degrees(
        attitude.error_angle(np.asarray(target.quaternion)[None, :], final[:, QUATERNION])
    )
    return BatchResult(
        h_sat=float(h_sat),
        peak_momentum=np.where(saturated, float(h_sat), np.sqrt(peak2)),
        saturated=saturated,
        saturation_time_s=sat_time,
        final_states=final,
        attitude_error_deg=att,
        rate_error=np.linalg.norm(final[:, OMEGA] - np.asarray(target.omega), axis=1),
        momentum_error=np.linalg.norm(final[:, MOMENTUM] - np.asarray(target.momentum), axis=1),
        step_s=float(max_step),
        planned_peak=planned if updates else None,
        updates_refused=refused if updates else None,
        estimate_delta_inertia=None if estimate is None else estimate.delta_inertia,
        estimate_bias_torque=None if estimate is None else estimate.bias_torque,
        estimate_posterior=None if estimate is None else estimate.posterior,
        estimate_std=None if estimate is None else estimate.std,
    )
