"""Model-error estimation from the flight so far (docs/method.md §10.2).

The rigid-body equation with gravity gradient (D1)–(D3) is linear in the
inertia ``J`` and in a constant body-frame disturbance ``τ_d``.  Integrated
over a window ``[t_a, t_b]`` (no numerical differentiation of ``ω``):

    J (ω_b − ω_a) + ∫ [ω × (J ω) − 3 ω_orb² c₃ × (J c₃)] dt − τ_d (t_b − t_a)
        = −(h_b − h_a) − ∫ ω × h dt

With ``J = J_model + ΔJ`` the known model part moves to the right-hand side
and each window gives three equations linear in the nine unknowns
``θ = [ΔJ_xx, ΔJ_yy, ΔJ_zz, ΔJ_xy, ΔJ_xz, ΔJ_yz, τ_x, τ_y, τ_z]``.  The
windows flown so far are combined by least squares through their normal
equations, accumulated window by window (so a campaign keeps 90 numbers per
sample, not its history).

The integrals come from the caller: the batched plant integrates them with
the same RK4 stages as the state (:func:`zpm.plant.batch.simulate_batch`), a
single flight by the trapezoid rule on its dense output
(:func:`window_integrals`).  Everything is vectorised over samples
(leading axis ``S``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from zpm.state import MOMENTUM, OMEGA, QUATERNION
from zpm.types import FloatArray

#: Symmetric basis of the inertia error: xx, yy, zz, xy, xz, yz.
BASIS = np.zeros((6, 3, 3))
for _i, (_r, _c) in enumerate(((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))):
    BASIS[_i, _r, _c] = BASIS[_i, _c, _r] = 1.0
BASIS.setflags(write=False)

#: Integrand rows: six inertia-basis rows, then ``ω × h``.
N_INTEGRANDS = 7
N_PARAMETERS = 9

#: Window length (s) of the estimator's equations.  Short windows keep the
#: equations many and the integrals accurate; the least squares combines them.
DEFAULT_WINDOW_S = 100.0

#: Estimates are not trusted (zero is used) while the regression matrix is this badly
#: conditioned in the scaled unknowns.
CONDITION_LIMIT = 1e8


def nadir(q: FloatArray) -> FloatArray:
    """``c₃``: the LVLH z axis (nadir) in body axes, third column of (A2); (..., 4) → (..., 3)."""
    q0, q1, q2, q3 = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack(
        [2.0 * (q1 * q3 - q0 * q2), 2.0 * (q2 * q3 + q0 * q1), 1.0 - 2.0 * (q1 * q1 + q2 * q2)],
        axis=-1,
    )


def integrand(x: ArrayLike, orbit_rate: float) -> FloatArray:
    """Rows ``ω × (E_i ω) − 3 ω_orb² c₃ × (E_i c₃)`` (i = 1..6) and ``ω × h``: (..., 7, 3)."""
    xs = np.asarray(x, dtype=float)
    w, h = xs[..., OMEGA], xs[..., MOMENTUM]
    q = xs[..., QUATERNION] / np.linalg.norm(xs[..., QUATERNION], axis=-1, keepdims=True)
    c3 = nadir(q)
    ew = _basis_times(w)  # (..., 6, 3): E_i ω
    ec = _basis_times(c3)
    gyro = np.cross(w[..., None, :], ew)
    grav = np.cross(c3[..., None, :], ec)
    rows = gyro - 3.0 * orbit_rate**2 * grav
    return np.concatenate([rows, np.cross(w, h)[..., None, :]], axis=-2)


def _basis_times(v: FloatArray) -> FloatArray:
    """``E_i v`` for the six basis matrices, (..., 3) → (..., 6, 3).

    Written as explicit sums in a fixed order (no einsum, no BLAS), like every
    reduction over samples here: a campaign sample must get the same bits whatever
    the size of the batch it is flown in.
    """
    out = np.zeros(v.shape[:-1] + (6, 3))
    for k in range(3):
        out += BASIS[:, :, k] * v[..., None, None, k]
    return out


def window_integrals(times: ArrayLike, states: ArrayLike, orbit_rate: float) -> FloatArray:
    """Trapezoid integral of :func:`integrand` over a sampled flight ``(T,)``, ``(T, 10)``."""
    t = np.asarray(times, dtype=float)
    g = integrand(states, orbit_rate)
    return np.asarray(np.trapezoid(g, t, axis=0), dtype=float)


@dataclass(frozen=True)
class ModelError:
    """Estimated plant-minus-model error: inertia ``delta_inertia`` (S, 3, 3) and bias (S, 3).

    ``windows`` counts the equations' windows, ``condition`` the regression
    matrix's condition number (scaled unknowns); ``trusted`` says the estimate is
    used (enough windows, condition below :data:`CONDITION_LIMIT`).
    """

    delta_inertia: FloatArray
    bias_torque: FloatArray
    windows: int
    condition: FloatArray
    trusted: NDArray[np.bool_]

    @classmethod
    def zero(cls, samples: int = 1) -> ModelError:
        return cls(
            np.zeros((samples, 3, 3)),
            np.zeros((samples, 3)),
            0,
            np.full(samples, np.inf),
            np.zeros(samples, dtype=bool),
        )

    def sample(self, i: int) -> ModelError:
        """The estimate of sample ``i`` as a one-sample estimate."""
        return ModelError(
            self.delta_inertia[i : i + 1],
            self.bias_torque[i : i + 1],
            self.windows,
            self.condition[i : i + 1],
            self.trusted[i : i + 1],
        )


class Accumulator:
    """Normal equations of the window equations for ``S`` samples.

    Call :meth:`start` at the beginning of a window, :meth:`add` with integral
    increments as the flight goes on, :meth:`close` at the window's end;
    :meth:`estimate` solves the least squares of all closed windows.
    Unknowns are scaled by ``J_ref`` and ``J_ref ω_orb²`` so that their
    magnitudes are comparable.
    """

    #: window length (s): the batched plant closes a window at the first command
    #: update this long after the last
    window_s: float = DEFAULT_WINDOW_S

    def __init__(self, model_inertia: ArrayLike, orbit_rate: float, samples: int) -> None:
        self.j_model = np.asarray(model_inertia, dtype=float)
        self.orbit_rate = float(orbit_rate)
        self.j_ref = float(np.trace(self.j_model) / 3.0)
        self.samples = int(samples)
        self.theta_model = np.array(
            [self.j_model[r, c] for r, c in ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))]
        )
        self.normal = np.zeros((samples, N_PARAMETERS, N_PARAMETERS))
        self.rhs = np.zeros((samples, N_PARAMETERS))
        self.windows = 0
        self._t_a = 0.0
        self._x_a = np.zeros((samples, 10))
        self._integral = np.zeros((samples, N_INTEGRANDS, 3))
        self._open = False

    @property
    def window_start(self) -> float:
        return self._t_a

    def start(self, t: float, x: ArrayLike) -> None:
        self._t_a = float(t)
        self._x_a = np.array(x, dtype=float).reshape(self.samples, 10)
        self._integral[:] = 0.0
        self._open = True

    def add_rk4(self, h: float, stages: Sequence[FloatArray]) -> None:
        """Add one RK4 step of length ``h`` from its four stage states (each (S, 10)).

        The integrals take the same stages as the state (the batched plant's), with
        RK4's weights ``(1, 2, 2, 1) h / 6``.
        """
        self.add(
            (h / 6.0)
            * sum(
                c * integrand(st, self.orbit_rate)
                for c, st in zip((1.0, 2.0, 2.0, 1.0), stages, strict=True)
            )
        )

    def add(self, increment: ArrayLike) -> None:
        """Add ``∫ integrand dt`` over a piece of the open window, (S, 7, 3)."""
        self._integral += np.asarray(increment, dtype=float).reshape(self._integral.shape)

    def close(self, t: float, x: ArrayLike) -> None:
        """End the open window at ``t`` with states ``x`` (S, 10) and add its equations."""
        if not self._open:
            raise ValueError("estimator window closed before it was started")
        xb = np.asarray(x, dtype=float).reshape(self.samples, 10)
        dt = float(t) - self._t_a
        if dt > 0.0:
            dw = xb[:, OMEGA] - self._x_a[:, OMEGA]
            dh = xb[:, MOMENTUM] - self._x_a[:, MOMENTUM]
            ints = self._integral
            # Φ (S, 3, 9): columns E_i Δω + I_i, then −Δt I (the bias)
            # fixed-order sums over the small axes (see _basis_times): batch-independent bits
            phi = np.empty((self.samples, 3, N_PARAMETERS))
            phi[:, :, 0:6] = np.swapaxes(_basis_times(dw) + ints[:, 0:6], 1, 2)
            phi[:, :, 6:9] = -dt * np.eye(3)
            model = np.zeros((self.samples, 3))
            for k in range(3):
                model += dw[:, k, None] * self.j_model[None, :, k]
            for i in range(6):
                model += self.theta_model[i] * ints[:, i]
            y = -dh - ints[:, 6] - model
            scale = np.concatenate(
                [np.full(6, self.j_ref), np.full(3, self.j_ref * self.orbit_rate**2)]
            )
            phi_s = phi * scale
            for r in range(3):
                self.normal += phi_s[:, r, :, None] * phi_s[:, r, None, :]
                self.rhs += phi_s[:, r, :] * y[:, r, None]
            self.windows += 1
        self.start(t, xb)

    def estimate(self) -> ModelError:
        """Least-squares estimate of all closed windows (zero where not trusted)."""
        if self.windows == 0:
            return ModelError.zero(self.samples)
        diag = np.maximum(np.einsum("sii->si", self.normal), 1e-300)
        d = 1.0 / np.sqrt(diag)  # Jacobi scaling before judging the condition
        nrm = self.normal * d[:, :, None] * d[:, None, :]
        eig = np.linalg.eigvalsh(nrm)
        cond = np.sqrt(np.maximum(eig[:, -1], 0.0) / np.maximum(eig[:, 0], 1e-300))
        trusted = (cond < CONDITION_LIMIT) & (3 * self.windows >= N_PARAMETERS)
        safe = np.where(trusted[:, None, None], nrm, np.eye(N_PARAMETERS))
        theta = np.linalg.solve(safe, (self.rhs * d)[..., None])[..., 0] * d
        theta = np.where(trusted[:, None], theta, 0.0)
        dj = np.zeros((self.samples, 3, 3))
        for i in range(6):
            dj += (theta[:, i] * self.j_ref)[:, None, None] * BASIS[i]
        tau = theta[:, 6:9] * self.j_ref * self.orbit_rate**2
        return ModelError(dj, tau, self.windows, cond, trusted)


def estimate_flight(
    times: ArrayLike,
    states: ArrayLike,
    model_inertia: ArrayLike,
    orbit_rate: float,
    window_s: float = DEFAULT_WINDOW_S,
) -> ModelError:
    """Estimate the model error of one flown history ``times`` (T,), ``states`` (T, 10)."""
    t = np.asarray(times, dtype=float)
    x = np.asarray(states, dtype=float)
    acc = Accumulator(model_inertia, orbit_rate, 1)
    edges = np.arange(t[0], t[-1] + 1e-9, window_s)
    if edges[-1] < t[-1] - 1e-9:
        edges = np.append(edges, t[-1])
    acc.start(t[0], x[0])
    for a, b in zip(edges[:-1], edges[1:], strict=True):
        m = (t >= a - 1e-9) & (t <= b + 1e-9)
        if m.sum() < 2:
            continue
        acc.add(window_integrals(t[m], x[m], orbit_rate)[None])
        acc.close(float(t[m][-1]), x[m][-1])
    return acc.estimate()
