"""Linear two-point boundary-value problems on LGL grids (docs/method.md §7.3).

Both correction laws reduce, after eliminating the control and the path
multiplier with their algebraic law ((M3) or (N3)), to

    d/dt [δx; λ] = M(t) [δx; λ],   δx(t_c) = δx_c,   δx(t_f) = 0.

On LGL nodes with ``z_k = [δx_k; λ_k]`` each (segment of) the horizon
gives the collocation equations

    Σ_l D_kl z_l − (T/2) M_k z_k = 0                                   (T1)

Three solvers, tested against each other:

* :func:`solve_reference` — the reference of docs/method.md §7.3: one LGL segment on
  ``[t_c, t_f]``, all ``2n(N+1)`` equations of (T1) in the ``2nN`` unknowns
  (``δx_0`` and ``δx_N`` moved to the right-hand side), overdetermined,
  solved in the least-squares sense by an SVD (LAPACK ``gelsd``); its
  relative residual is returned — a consistent linear problem leaves only
  discretisation error there, an inconsistent one (a target the linearised
  dynamics cannot reach) leaves a large one.
* :func:`solve_fast` — exploits the structure: the horizon is split into
  ``S`` LGL segments of low order ``p`` sharing their junction nodes, and
  each segment keeps its equations at nodes ``1..p`` (the Lobatto IIIA
  collocation rows; the first node of a segment is the last of the one
  before).  That is a square, block-banded system; each segment is
  eliminated locally and the junctions solved as a small multiple-shooting
  system.  Its cost grows linearly with the horizon instead of cubically
  with the order.
* :class:`Gain` — the precomputed flight-software mode: for a fixed
  nominal and update time the map ``δx_c ↦ z`` is linear, ``z = K δx_c``,
  so an update is one matrix–vector product.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import lru_cache

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp
from numpy.typing import ArrayLike, NDArray

from zpm.lgl import lgl, to_tau
from zpm.types import FloatArray

IntArray = NDArray[np.int64]


@dataclass(frozen=True)
class Mesh:
    """``S`` LGL segments of order ``p`` on ``[t_a, t_b]`` with shared junction nodes.

    The segments are equal, or with ``grading`` g ≠ 1 graded toward ``t_a``: segment
    ``s`` ends at ``t_a + (t_b − t_a) ((s + 1) / S)^g`` (g = 2: lengths 1 : 3 : 5 : …).
    """

    t_a: float
    t_b: float
    segments: int
    order: int
    grading: float = 1.0

    def __post_init__(self) -> None:
        if not self.t_b > self.t_a:
            raise ValueError(f"mesh needs t_b > t_a, got [{self.t_a}, {self.t_b}]")
        if self.segments < 1:
            raise ValueError(f"mesh needs at least one segment, got {self.segments}")
        lgl(self.order)  # validates the order
        if not (np.isfinite(self.grading) and self.grading >= 1.0):
            raise ValueError(f"mesh grading must be a number >= 1, got {self.grading}")

    def spanning(self, t_a: float, t_b: float) -> Mesh:
        """The same segments, order and grading on ``[t_a, t_b]`` (a plan's scaled-time mesh
        in seconds, say).
        """
        return replace(self, t_a=t_a, t_b=t_b)

    @property
    def bounds(self) -> FloatArray:
        """The ``S + 1`` segment boundaries, from ``t_a`` to ``t_b`` (graded by ``grading``)."""
        if self.grading == 1.0:
            return np.linspace(self.t_a, self.t_b, self.segments + 1)
        frac = np.linspace(0.0, 1.0, self.segments + 1) ** self.grading
        out = self.t_a + (self.t_b - self.t_a) * frac
        out[-1] = self.t_b
        return np.asarray(out, dtype=float)

    @property
    def size(self) -> int:
        """Number of distinct nodes, ``S p + 1``."""
        return self.segments * self.order + 1

    @property
    def times(self) -> FloatArray:
        """The ``S p + 1`` distinct node times, increasing (a junction once)."""
        b = self.bounds
        tau = np.asarray(lgl(self.order).tau)
        local = [
            ((b[s + 1] - b[s]) * tau[:-1] + (b[s + 1] + b[s])) / 2 for s in range(self.segments)
        ]
        return np.concatenate(local + [[self.t_b]])

    @property
    def half_lengths(self) -> FloatArray:
        """Half the length of each segment (S,): ``dt/dτ`` of its map from ``τ ∈ [−1, 1]``."""
        return np.diff(self.bounds) / 2.0

    def interpolation_matrix(self, t: ArrayLike) -> FloatArray:
        """Piecewise barycentric interpolation from the mesh nodes to times ``t``.

        All segments share one LGL grid, so the Lagrange basis is evaluated
        in one call for every point (at its segment's local τ) and scattered
        into the segment's columns.
        """
        ta = np.clip(np.atleast_1d(np.asarray(t, dtype=float)), self.t_a, self.t_b)
        b = self.bounds
        seg = np.clip(np.searchsorted(b, ta, side="right") - 1, 0, self.segments - 1)
        basis = lgl(self.order).interpolation_matrix(to_tau(ta, b[seg], b[seg + 1]))
        out = np.zeros((ta.size, self.size))
        first = np.arange(ta.size) * self.size + seg * self.order  # flat index of column 0
        out.reshape(-1)[first[:, None] + np.arange(self.order + 1)[None, :]] = basis
        return out


@dataclass(frozen=True)
class TPBVPSolution:
    """Nodal solution on the mesh: ``dx`` (K, n), ``lam`` (K, n); relative (T1) ``residual``."""

    dx: FloatArray
    lam: FloatArray
    residual: float


def _unknowns(size: int, n: int, free: int | None = None) -> NDArray[np.bool_]:
    """Mask of unknown entries of ``z`` (node-major): all but δx at the first and last node.

    ``free`` names a terminal state component whose condition is redundant
    (see :func:`solve_fast`): ``δx_N[free]`` becomes unknown and
    ``λ_N[free] = 0`` is prescribed instead.
    """
    known = np.zeros((size, 2 * n), dtype=bool)
    known[0, :n] = True
    known[-1, :n] = True
    if free is not None:
        known[-1, free] = False
        known[-1, n + free] = True
    return ~known.ravel()


def _unpack(
    z_unknown: FloatArray, dx0: FloatArray, size: int, n: int, free: int | None = None
) -> tuple[FloatArray, FloatArray]:
    tail = z_unknown.shape[1:]
    z = np.zeros((size * 2 * n,) + tail)
    z[_unknowns(size, n, free)] = z_unknown
    z = z.reshape((size, 2 * n) + tail)
    z[0, :n] = dx0
    return z[:, :n], z[:, n:]


def system_matrix(mesh: Mesh, m: FloatArray, all_rows: bool = False) -> sp.csr_matrix:
    """The (T1) matrix of the whole mesh in ``z`` (node-major, scaled time).

    With ``all_rows`` every node's equations of every segment are included
    (the reference's overdetermined system for one segment); otherwise each
    segment contributes its nodes ``1..p`` (the square fast system).
    """
    two_n = m.shape[1]
    rows, cols = _pattern(mesh.segments, mesh.order, two_n, all_rows)
    d = np.asarray(lgl(mesh.order).diff)
    p = mesh.order
    first = 0 if all_rows else 1
    # D part: rows (s, j, i) × cols (s·p + l, i), value D[j, l]
    d_vals = np.broadcast_to(
        d[first:, :, None], (mesh.segments, p + 1 - first, p + 1, two_n)
    ).ravel()
    # M part: rows (s, j, i) × cols (s·p + j, k), value −h_s M_{s·p+j}[i, k]
    node = (np.arange(mesh.segments)[:, None] * p + np.arange(first, p + 1)[None, :]).ravel()
    h = np.repeat(mesh.half_lengths, p + 1 - first)
    m_vals = (-h[:, None, None] * m[node]).ravel()
    vals = np.concatenate([d_vals, m_vals])
    n_rows = mesh.segments * (p + 1 - first) * two_n
    return sp.coo_matrix((vals, (rows, cols)), shape=(n_rows, mesh.size * two_n)).tocsr()


@lru_cache(maxsize=32)
def _pattern(segments: int, p: int, two_n: int, all_rows: bool) -> tuple[IntArray, IntArray]:
    first = 0 if all_rows else 1
    nj = p + 1 - first
    s_idx, j_idx, l_idx, i_idx = np.meshgrid(
        np.arange(segments), np.arange(nj), np.arange(p + 1), np.arange(two_n), indexing="ij"
    )
    row_d = ((s_idx * nj + j_idx) * two_n + i_idx).ravel()
    col_d = ((s_idx * p + l_idx) * two_n + i_idx).ravel()
    s2, j2, i2, k2 = np.meshgrid(
        np.arange(segments), np.arange(nj), np.arange(two_n), np.arange(two_n), indexing="ij"
    )
    row_m = ((s2 * nj + j2) * two_n + i2).ravel()
    col_m = ((s2 * p + j2 + first) * two_n + k2).ravel()
    rows = np.concatenate([row_d, row_m])
    cols = np.concatenate([col_d, col_m])
    for arr in (rows, cols):
        arr.setflags(write=False)
    return rows, cols


def solve_reference(mesh: Mesh, m: FloatArray, dx0: FloatArray) -> TPBVPSolution:
    """Least-squares solution of (T1) on one segment (docs/method.md §7.3 reference).

    Row ``k`` is weighted by ``√w_k`` (LGL quadrature weight), so the
    least-squares norm is the discrete L2 norm of the ODE residual over the
    horizon.  The returned residual is that norm relative to the one of the
    straight line from ``δx_c`` to 0 (``½√2 |δx_c|`` in τ units): it is
    discretisation error for a consistent problem, O(1) for a target the
    linear dynamics cannot reach — whatever the order (without the
    weights, the least-squares solve hides an inconsistency in the endpoint
    rows, ever better as N grows).
    """
    if mesh.segments != 1:
        raise ValueError("the reference solver works on a single LGL segment")
    n = m.shape[1] // 2
    mat = system_matrix(mesh, m, all_rows=True).toarray()
    sqrt_w = np.repeat(np.sqrt(np.asarray(lgl(mesh.order).weights)), 2 * n)
    mat *= sqrt_w[:, None]
    unknown = _unknowns(mesh.size, n)
    rhs = -mat[:, 0:n] @ dx0  # δx_0 known; δx_N = 0 contributes nothing
    z, _, _, _ = np.linalg.lstsq(mat[:, unknown], rhs, rcond=None)
    dx, lam = _unpack(z, dx0, mesh.size, n)
    scale = 0.5 * np.sqrt(2.0) * max(float(np.linalg.norm(dx0)), 1e-300)
    res = float(np.linalg.norm(mat[:, unknown] @ z - rhs) / scale)
    return TPBVPSolution(dx=dx, lam=lam, residual=res)


def _segment_maps(mesh: Mesh, m: FloatArray) -> FloatArray:
    """Per segment, the map from its first node's ``z`` to ``z`` at its nodes ``1..p``.

    Segment ``s`` keeps (T1) at its nodes ``1..p``:
    ``[kron(D[1:, 1:], I) − h_s diag(M_j)] z_{1..p} = −kron(D[1:, 0], I) z_0``,
    a dense ``2np × 2np`` system per segment, solved for all segments at once.
    Returns ``Ψ`` (S, p, 2n, 2n): ``z_{s, j} = Ψ[s, j−1] z_{s, 0}``.
    """
    two_n = m.shape[1]
    p, segs = mesh.order, mesh.segments
    d_part, rhs_part = _segment_constants(p, two_n)
    node = np.arange(segs)[:, None] * p + np.arange(1, p + 1)[None, :]
    blocks = mesh.half_lengths[:, None, None, None] * m[node]  # (S, p, 2n, 2n)
    local = np.broadcast_to(d_part, (segs, p * two_n, p * two_n)).copy()
    diag = local.reshape(segs, p, two_n, p, two_n)  # view: [s, j, i, l, k]
    j = np.arange(p)
    diag[:, j, :, j, :] -= np.moveaxis(blocks, 1, 0)  # the h_s M_j blocks on the diagonal
    rhs = np.broadcast_to(rhs_part, (segs, p * two_n, two_n))
    psi = np.asarray(np.linalg.solve(local, rhs), dtype=np.float64)
    return psi.reshape(segs, p, two_n, two_n)


@lru_cache(maxsize=32)
def _segment_constants(p: int, two_n: int) -> tuple[FloatArray, FloatArray]:
    """``kron(D[1:, 1:], I)`` and ``−kron(D[1:, 0], I)`` of one segment (read-only)."""
    d = np.asarray(lgl(p).diff)
    eye = np.eye(two_n)
    out = (
        np.asarray(np.kron(d[1:, 1:], eye), dtype=np.float64),
        np.asarray(-np.kron(d[1:, 0:1], eye), dtype=np.float64),
    )
    for arr in out:
        arr.setflags(write=False)
    return out


@dataclass(frozen=True)
class _Factor:
    """Multiple-shooting form of the segmented system, factorised once."""

    psi: FloatArray  # (S, p, 2n, 2n)
    lu: tuple[FloatArray, NDArray[np.int32]]
    junction: FloatArray  # dense junction matrix (for the residual)
    rhs_map: FloatArray  # junction right-hand side = rhs_map @ δx_0
    unknown: NDArray[np.bool_]  # unknown entries of the stacked junction states
    n: int

    def solve(self, dx0: FloatArray) -> tuple[FloatArray, float]:
        """Node values ``z`` (K, 2n[, r]) and the relative residual of the junction solve."""
        rhs = self.rhs_map @ dx0
        w_unknown = sla.lu_solve(self.lu, rhs, check_finite=False)
        res = np.linalg.norm(self.junction @ w_unknown - rhs) / max(
            float(np.linalg.norm(rhs)), 1e-300
        )
        segs, p, two_n, _ = self.psi.shape
        tail = np.shape(dx0)[1:]
        w = np.zeros(((segs + 1) * two_n,) + tail)
        w[self.unknown] = w_unknown
        w = w.reshape((segs + 1, two_n) + tail)
        w[0, : self.n] = dx0
        z = np.empty((segs * p + 1, two_n) + tail)
        z[0] = w[0]
        # interior and end nodes of each segment from its first node
        z[1:] = np.einsum("sjab,sb...->sja...", self.psi, w[:-1]).reshape((segs * p, two_n) + tail)
        z[-1] = w[-1]
        return z, float(res)


def factor_fast(mesh: Mesh, m: FloatArray, free: int | None = None) -> _Factor:
    """Factorise the segmented square system (see :func:`solve_fast`)."""
    two_n = m.shape[1]
    n = two_n // 2
    segs = mesh.segments
    psi = _segment_maps(mesh, m)
    phi = psi[:, -1]  # transition over each segment
    # junction states w_0..w_S; equations w_{s+1} − Φ_s w_s = 0
    full = np.zeros((segs * two_n, (segs + 1) * two_n))
    for s_ in range(segs):
        full[s_ * two_n : (s_ + 1) * two_n, s_ * two_n : (s_ + 1) * two_n] = -phi[s_]
        full[s_ * two_n : (s_ + 1) * two_n, (s_ + 1) * two_n : (s_ + 2) * two_n] = np.eye(two_n)
    known = np.zeros((segs + 1, two_n), dtype=bool)
    known[0, :n] = True
    known[-1, :n] = True
    if free is not None:
        known[-1, free] = False
        known[-1, n + free] = True
    unknown = ~known.ravel()
    junction = full[:, unknown]
    rhs_map = -full[:, 0:n]  # δx_0 known; the prescribed end values are zero
    lu = sla.lu_factor(junction, check_finite=False)
    return _Factor(psi=psi, lu=lu, junction=junction, rhs_map=rhs_map, unknown=unknown, n=n)


def solve_fast(
    mesh: Mesh, m: FloatArray, dx0: FloatArray, free: int | None = None
) -> TPBVPSolution:
    """Segmented square-system solution (see module docstring).

    Each segment's equations are eliminated locally (a batch of small dense
    solves), leaving the junction equations ``w_{s+1} = Φ_s w_s`` of a
    multiple-shooting system of size ``2nS``, solved by LU.  The segments are
    short enough that each ``Φ_s`` is well conditioned.

    A square system must not carry a redundant boundary condition: for
    formulation S, ``δg = 2h*ᵀδh + a*δa`` is constant along every solution
    of (L2), so ``δa(t_f) = 0`` follows from ``δh(t_f) = 0`` once ``δg(t_c)
    = 0`` — the same redundancy docs/method.md §5.2 warns of for ``a(t_f)`` in the
    NLP.  Imposed anyway it makes the system singular along a multiplier
    direction (the least-squares reference copes; an LU does not).  Pass
    its index as ``free``: ``δx_N[free]`` is then solved for and the
    multiplier direction pinned by ``λ_N[free] = 0``; the primal solution
    is unchanged.
    """
    n = m.shape[1] // 2
    z, residual = factor_fast(mesh, m, free).solve(dx0)
    return TPBVPSolution(dx=z[:, :n], lam=z[:, n:], residual=residual)


@dataclass(frozen=True)
class Gain:
    """Precomputed linear map ``δx_c ↦ (δx_k, λ_k)`` for one update time: ``z = K δx_c``."""

    dx_gain: FloatArray  # (K, n, n)
    lam_gain: FloatArray  # (K, n, n)
    residual: float  # relative residual of the factorised system on the unit errors

    @classmethod
    def from_fast(cls, mesh: Mesh, m: FloatArray, free: int | None = None) -> Gain:
        """The gain of the linear TPBVP ``m`` on ``mesh``, by :func:`factor_fast` solved for
        every unit initial error (``free`` as in :func:`solve_fast`).
        """
        n = m.shape[1] // 2
        z, residual = factor_fast(mesh, m, free).solve(np.eye(n))  # (K, 2n, n)
        return cls(np.ascontiguousarray(z[:, :n]), np.ascontiguousarray(z[:, n:]), residual)

    def apply(self, dx0: FloatArray) -> tuple[FloatArray, FloatArray]:
        """``(δx_k, λ_k)`` at the nodes for measured error ``dx0``; (n,) or (n, S)."""
        return self.dx_gain @ dx0, self.lam_gain @ dx0
