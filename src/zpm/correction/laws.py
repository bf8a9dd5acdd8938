"""Correction laws: linear MPC (docs/method.md §7.1) and neighboring optimal control (§7.2).

Both eliminate ``[δu; μ]`` with the algebraic law

    [δu; μ] = −W⁻¹ [[H_ux, Bᵀ]; [g_x, 0]] [δx; λ],   W = [[H_uu, g_uᵀ]; [g_u, 0]]

— (N3) with the Hamiltonian Hessians of the nominal for NOC, (M3) with
``H_xx → Q``, ``H_xu → 0``, ``H_uu → R`` for MPC — and substitute it in the
necessary conditions (M2)/(N2), giving ``ż = M(t) z`` for ``z = [δx; λ]``:

    M = [[A, 0]; [−H_xx, −Aᵀ]] + [[B]; [−H_xu]] G_u + [[0]; [−g_xᵀ]] G_μ.

The MPC weights act on the *scaled*, reduced variables (docs/method.md §5.4, §6):
``δx = [δω̂, δĥ, δθ, δâ]``, ``δu = [δû, δû_a]``; ``R = I`` is the reference.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from zpm.correction.linearize import N_CONTROLS, N_REDUCED, Linearization
from zpm.errors import ZpmError
from zpm.types import FloatArray

LAWS = ("mpc", "noc")


class CorrectionError(ZpmError, ValueError):
    """A correction that cannot be computed or must not be flown; one-line message."""


class WeightCountError(CorrectionError):
    """MPC weights given as numbers, but neither one number nor one per diagonal element.

    ``name`` is ``"q"`` or ``"r"``, ``size`` the matrix dimension, ``count`` the numbers given.
    """

    def __init__(self, name: str, size: int, count: int) -> None:
        super().__init__(
            f"mpc {name.upper()}: expected one number or {size} diagonal weights, got {count}"
        )
        self.name, self.size, self.count = name, size, count


def weight_matrices(
    q: Sequence[float] | None, r: Sequence[float] | None
) -> tuple[FloatArray | None, FloatArray | None]:
    """MPC weights given as numbers (one number: that times I; else the diagonal) as
    matrices, checked by :func:`check_weights`; ``None`` stays ``None`` (the law's default:
    ``Q = 0``, ``R = I``).  Raises :class:`WeightCountError` or :class:`CorrectionError`.
    """

    def matrix(values: Sequence[float] | None, n: int, name: str) -> FloatArray | None:
        if values is None:
            return None
        if len(values) == 1:
            return float(values[0]) * np.eye(n)
        if len(values) == n:
            return np.diag(np.asarray(values, dtype=float))
        raise WeightCountError(name, n, len(values))

    qm = matrix(q, N_REDUCED, "q")
    rm = matrix(r, N_CONTROLS, "r")
    check_weights(qm, rm)
    return qm, rm


def check_weights(q: ArrayLike | None, r: ArrayLike | None) -> tuple[FloatArray, FloatArray]:
    """MPC weights: ``Q`` (10×10) symmetric positive semidefinite, ``R`` (4×4) positive definite."""
    qm = np.zeros((N_REDUCED, N_REDUCED)) if q is None else np.asarray(q, dtype=float)
    rm = np.eye(N_CONTROLS) if r is None else np.asarray(r, dtype=float)
    if qm.ndim == 1 and qm.size == N_REDUCED:
        qm = np.diag(qm)
    if rm.ndim == 1 and rm.size == N_CONTROLS:
        rm = np.diag(rm)
    if qm.shape != (N_REDUCED, N_REDUCED) or not np.all(np.isfinite(qm)):
        raise CorrectionError(
            f"mpc Q must be a finite {N_REDUCED}x{N_REDUCED} matrix (or diagonal)"
        )
    if rm.shape != (N_CONTROLS, N_CONTROLS) or not np.all(np.isfinite(rm)):
        raise CorrectionError(
            f"mpc R must be a finite {N_CONTROLS}x{N_CONTROLS} matrix (or diagonal)"
        )
    if not np.allclose(qm, qm.T, rtol=1e-12, atol=0.0) or not np.allclose(
        rm, rm.T, rtol=1e-12, atol=0.0
    ):
        raise CorrectionError("mpc Q and R must be symmetric")
    if np.linalg.eigvalsh(qm).min() < -1e-12 * max(1.0, np.abs(qm).max()):
        raise CorrectionError("mpc Q must be positive semidefinite; fix its negative eigenvalues")
    if np.linalg.eigvalsh(rm).min() <= 0.0:
        raise CorrectionError("mpc R must be positive definite (R = I is the reference choice)")
    return qm, rm


@dataclass(frozen=True)
class LawMatrices:
    """``M`` (K, 2n, 2n) of ``ż = M z`` and ``G`` (K, m+1, 2n) of ``[δu; μ] = G z``."""

    M: FloatArray
    G: FloatArray


def law_matrices(
    lin: Linearization,
    law: str,
    q: FloatArray | None = None,
    r: FloatArray | None = None,
    validated: bool = False,
) -> LawMatrices:
    """``M`` and ``G`` of the module docstring at every node of ``lin``.

    ``validated`` says ``q`` and ``r`` are already the output of
    :func:`check_weights` (the corrector checks them once, not per update).
    """
    if law not in LAWS:
        raise CorrectionError(f"law must be one of {LAWS}, got {law!r}")
    k = lin.t.size
    n, m = N_REDUCED, N_CONTROLS
    if law == "noc":
        hxx, hxu, huu = lin.Hxx, lin.Hxu, lin.Huu
    else:
        if validated and q is not None and r is not None:
            qm, rm = q, r
        else:
            qm, rm = check_weights(q, r)
        hxx = np.broadcast_to(qm, (k, n, n))
        hxu = np.zeros((k, n, m))
        huu = np.broadcast_to(rm, (k, m, m))
    w = np.zeros((k, m + 1, m + 1))
    w[:, :m, :m] = huu
    w[:, :m, m:] = np.swapaxes(lin.gu, 1, 2)
    w[:, m:, :m] = lin.gu
    rhs = np.zeros((k, m + 1, 2 * n))
    rhs[:, :m, :n] = np.swapaxes(hxu, 1, 2)
    rhs[:, :m, n:] = np.swapaxes(lin.B, 1, 2)
    rhs[:, m:, :n] = lin.gx
    g = np.asarray(-np.linalg.solve(w, rhs), dtype=np.float64)  # (M3) / (N3)
    gu, gmu = g[:, :m, :], g[:, m:, :]
    big_m = np.zeros((k, 2 * n, 2 * n))
    big_m[:, :n, :n] = lin.A
    big_m[:, n:, :n] = -hxx
    big_m[:, n:, n:] = -np.swapaxes(lin.A, 1, 2)
    big_m[:, :n, :] += lin.B @ gu
    big_m[:, n:, :] -= hxu @ gu + np.swapaxes(lin.gx, 1, 2) @ gmu
    return LawMatrices(M=big_m, G=g)
