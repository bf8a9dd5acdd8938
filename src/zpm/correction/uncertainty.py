"""The model-error estimate's uncertainty where it is used (docs/method.md §12.3, §12.5).

Two consumers of the posterior of :mod:`zpm.correction.estimate`:

* the campaign columns that set the last estimate and its σ against each sample's
  truth (:func:`posterior_columns`);
* the margin a sequential convex plan keeps below the momentum cap, from the
  momentum error the posterior covariance implies along the plan
  (:func:`momentum_sensitivity`, :func:`momentum_margin`).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from zpm.correction.estimate import (
    N_INTEGRANDS,
    N_PARAMETERS,
    ModelError,
    _basis_times,
    integrand,
)
from zpm.state import OMEGA
from zpm.types import FloatArray

__all__ = [
    "MARGIN_SIGMAS",
    "POSTERIOR_COLUMNS",
    "momentum_margin",
    "momentum_sensitivity",
    "posterior_columns",
]


#: The campaign columns of a Bayesian estimate (:func:`posterior_columns`).
POSTERIOR_COLUMNS = (
    "posterior_inertia_error",
    "posterior_bias_error",
    "estimate_inertia_std",
    "estimate_bias_std",
    "estimate_within_2sigma",
)


def _elements(dj: FloatArray) -> FloatArray:
    """(S, 3, 3) → (S, 6): xx, yy, zz, xy, xz, yz."""
    return np.stack([dj[:, r, c] for r, c in ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))], -1)


def posterior_columns(
    posterior: FloatArray | None,
    std: FloatArray | None,
    delta_inertia: ArrayLike,
    bias_torque: ArrayLike,
    model_inertia: ArrayLike,
) -> dict[str, FloatArray]:
    """Campaign columns of the last Bayesian estimate against the truth (NaN without one).

    ``posterior`` and ``std`` (S, 9) are the posterior mean and σ of ``θ``; the truth is the
    sample's ``delta_inertia`` (S, 3, 3) and ``bias_torque`` (S, 3).  Inertia columns are
    fractions of ``J_ref`` (the mean principal moment), bias columns torque units:

    * ``posterior_inertia_error``: largest |θ̂ − θ| over the six inertia elements / J_ref;
    * ``posterior_bias_error``: |τ̂ − τ| (norm over the axes);
    * ``estimate_inertia_std``: largest posterior σ of an inertia element / J_ref;
    * ``estimate_bias_std``: the norm of the bias axes' σ (the rms error norm);
    * ``estimate_within_2sigma``: the share of the 9 parameters within 2σ of the truth.
    """
    dj = np.asarray(delta_inertia, dtype=float)
    n = dj.shape[0]
    if posterior is None or std is None:
        return {name: np.full(n, np.nan) for name in POSTERIOR_COLUMNS}
    truth = np.concatenate([_elements(dj), np.asarray(bias_torque, dtype=float)], axis=-1)
    j_ref = float(np.trace(np.asarray(model_inertia, dtype=float))) / 3.0
    err = np.abs(posterior - truth)
    return {
        "posterior_inertia_error": err[:, :6].max(axis=1) / j_ref,
        "posterior_bias_error": np.linalg.norm(posterior[:, 6:] - truth[:, 6:], axis=1),
        "estimate_inertia_std": std[:, :6].max(axis=1) / j_ref,
        "estimate_bias_std": np.linalg.norm(std[:, 6:], axis=1),
        "estimate_within_2sigma": np.mean(err <= 2.0 * std, axis=1),
    }


#: Posterior σ's of the momentum error a plan keeps clear of the cap (docs/method.md §12.5).
MARGIN_SIGMAS = 2.0


def momentum_sensitivity(times: ArrayLike, states: ArrayLike, orbit_rate: float) -> FloatArray:
    """``Φ(t)`` (T, 3, 9): the momentum error per unit error of ``θ``, from ``times[0]`` on.

    A flight that tracks the planned rate ``ω(t)`` with a model whose inertia and bias are
    off by ``δθ = θ − θ̂`` carries the momentum error ``e = h − h_plan`` with
    ``ė + ω × e = −δJ ω̇ − ω × (δJ ω) + 3 ω_orb² c₃ × (δJ c₃) + δτ`` (the difference of
    (D1) for the plant and for the plan's model).  Integrated from the update, dropping
    the rotation ``ω × e`` (it turns the error, first order in ``|ω| t``), this is
    ``e(t) = −Φ(t) δθ`` with ``Φ`` the window regressor of :meth:`Accumulator.close` over
    ``[times[0], t]``: columns ``E_i (ω(t) − ω(t₀)) + ∫ row_i``, then ``−(t − t₀) I``.
    ``states`` (T, ≥10) are the planned (nominal) states at ``times`` (trapezoid rule).
    """
    t = np.asarray(times, dtype=float)
    x = np.asarray(states, dtype=float)[:, :10]
    g = integrand(x, orbit_rate)  # (T, 7, 3)
    inc = 0.5 * np.diff(t)[:, None, None] * (g[1:] + g[:-1])
    cum = np.concatenate([np.zeros((1, N_INTEGRANDS, 3)), np.cumsum(inc, axis=0)])
    phi = np.empty((t.size, 3, N_PARAMETERS))
    phi[:, :, 0:6] = np.swapaxes(_basis_times(x[:, OMEGA] - x[0, OMEGA]) + cum[:, 0:6], 1, 2)
    phi[:, :, 6:9] = -(t - t[0])[:, None, None] * np.eye(3)
    return phi


def momentum_margin(
    error: ModelError | None, sensitivity: ArrayLike, sigmas: float = MARGIN_SIGMAS
) -> FloatArray:
    """The cap's margin (momentum units) at each row of ``sensitivity`` (…, 3, 9), sample 0.

    ``sigmas · rms|e|`` with ``E|e|² = 3 σ_h² + tr(Φ Σ Φᵀ)``: the measured momentum's
    telemetry noise (``momentum_std``) plus the momentum error the posterior covariance
    ``Σ`` implies along the plan (:func:`momentum_sensitivity`).  The covariance counts
    only for an estimate of data the plan uses (trusted, at least one window): before the
    first window ``Σ`` is the prior, and a plan that uses no estimate is the noise-free
    flight's, which has no margin either.  Zero without sensors: the cap is then exactly
    the configured one.
    """
    phi = np.asarray(sensitivity, dtype=float)
    shape = phi.shape[:-2]
    if error is None or (error.covariance is None and error.momentum_std == 0.0):
        return np.zeros(shape)
    total = np.full(shape, 3.0 * float(error.momentum_std) ** 2)
    if error.covariance is not None and error.windows > 0 and bool(error.trusted[0]):
        total = total + np.einsum("...aj,jl,...al->...", phi, error.covariance[0], phi)
    return np.asarray(sigmas * np.sqrt(np.maximum(total, 0.0)), dtype=float)
