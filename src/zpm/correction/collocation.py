"""Radau IIA collocation of a correction's variations: the sparsity of its equality rows.

The bound-aware correction (:mod:`zpm.correction.bounded`) and the SCP subproblem
(:mod:`zpm.correction.scp_problem`) collocate the same reduced variation on the same
Radau nodes (docs/method.md §10.3): :func:`collocation_pattern` says where each entry of
those rows sits, once per grid.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from zpm.types import FloatArray

N_X = 9  # [δω, δh, δθ]
N_U = 3  # δu

IntArray = NDArray[np.int64]


@dataclass(frozen=True)
class CollocationPattern:
    """Where the equality rows of (B1) sit: ``δx_0 = δx_c`` and the Radau IIA rows.

    Variables are ordered ``[δx_0 … δx_{K−1} (9 each), δu_1 … δu_{K−1} (3 each), …]``
    (no control at node 0).  Rows ``0..8`` fix ``δx_0``; row block ``g = 1..K−1``
    (9 rows each, segment ``s = (g − 1) // p``, stage ``j = (g − 1) % p + 1``) is

        Σ_l D_jl δx_{sp+l} − h_s (A_g δx_g + B_g δu_g) = h_s d_g.

    The entries come in four groups in this order, so a caller can give the ``A`` and
    ``B`` blocks new values on the same pattern (:mod:`zpm.correction.scp_problem`): the
    identity of the initial rows, the ``D`` entries, the ``A`` blocks (all 81 entries of
    every node, row-major) and the ``B`` blocks (27, row-major).
    """

    k: int
    order: int
    segments: int
    rows: IntArray
    cols: IntArray
    n_fixed: int  # entries of the initial rows and of D
    n_rows: int  # 9 K

    @property
    def a_slice(self) -> slice:
        """Where the ``−h_s A_g`` entries sit in :meth:`values`."""
        return slice(self.n_fixed, self.n_fixed + (self.k - 1) * N_X * N_X)

    @property
    def b_slice(self) -> slice:
        """Where the ``−h_s B_g`` entries sit in :meth:`values`."""
        start = self.n_fixed + (self.k - 1) * N_X * N_X
        return slice(start, start + (self.k - 1) * N_X * N_U)

    def fixed_values(self, diff: FloatArray) -> FloatArray:
        """Values of the initial rows and of the ``D`` entries."""
        p, k = self.order, self.k
        stage = (np.arange(1, k) - 1) % p + 1
        d_vals = np.repeat(np.asarray(diff)[stage, :], N_X, axis=1).reshape(-1)
        # (the D entries run node g, column l, component i)
        return np.concatenate([np.ones(N_X), d_vals])

    def block_values(self, hs: FloatArray, a: FloatArray, b: FloatArray) -> FloatArray:
        """Values of the ``−h_s A_g`` and ``−h_s B_g`` entries, ``a`` (K, 9, 9), ``b`` (K, 9, 3)."""
        h_node = np.repeat(np.asarray(hs, dtype=float), self.order)[:, None, None]
        return np.concatenate(
            [(-h_node * a[1:, :N_X, :N_X]).reshape(-1), (-h_node * b[1:, :N_X, :N_U]).reshape(-1)]
        )

    def values(self, hs: FloatArray, diff: FloatArray, a: FloatArray, b: FloatArray) -> FloatArray:
        """All nonzero values of the collocation rows, in the pattern's order."""
        return np.concatenate([self.fixed_values(diff), self.block_values(hs, a, b)])


def collocation_pattern(k: int, order: int, segments: int) -> CollocationPattern:
    """The :class:`CollocationPattern` of ``K = segments · order + 1`` Radau nodes."""
    p = int(order)
    g = np.arange(1, k)  # collocation nodes
    seg = (g - 1) // p
    comp = np.arange(N_X)
    row0 = N_X + N_X * (g - 1)  # first row of node g's block
    # D: node g, column l = 0..p, component i → row row0 + i, column 9 (s p + l) + i
    d_rows = np.broadcast_to(row0[:, None, None] + comp[None, None, :], (k - 1, p + 1, N_X))
    d_cols = N_X * (seg[:, None, None] * p + np.arange(p + 1)[None, :, None]) + comp[None, None, :]
    # A_g: row row0 + i, column 9 g + j
    a_rows = np.broadcast_to(row0[:, None, None] + comp[None, :, None], (k - 1, N_X, N_X))
    a_cols = np.broadcast_to(N_X * g[:, None, None] + comp[None, None, :], (k - 1, N_X, N_X))
    # B_g: row row0 + i, column 9 K + 3 (g − 1) + m
    b_rows = np.broadcast_to(row0[:, None, None] + comp[None, :, None], (k - 1, N_X, N_U))
    b_cols = np.broadcast_to(
        k * N_X + N_U * (g[:, None, None] - 1) + np.arange(N_U)[None, None, :], (k - 1, N_X, N_U)
    )
    rows = np.concatenate([comp, d_rows.ravel(), a_rows.ravel(), b_rows.ravel()])
    cols = np.concatenate([comp, d_cols.ravel(), a_cols.ravel(), b_cols.ravel()])
    return CollocationPattern(
        k=k,
        order=p,
        segments=int(segments),
        rows=rows.astype(np.int64),
        cols=cols.astype(np.int64),
        n_fixed=N_X + d_rows.size,
        n_rows=N_X * k,
    )
