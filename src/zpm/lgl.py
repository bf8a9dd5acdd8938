"""Legendre–Gauss–Lobatto nodes, weights, differentiation and interpolation (docs/method.md §4).

The ``N + 1`` LGL nodes on ``[-1, 1]`` are the endpoints and the ``N − 1``
zeros of ``L_N'``; since ``L_N' ∝ P^{(1,1)}_{N-1}`` (a Jacobi polynomial), the
interior nodes come from SciPy's Gauss–Jacobi rule.  Weights follow (P2), the
differentiation matrix (P3).  Interpolation between nodes is barycentric
Lagrange (SciPy's :class:`~scipy.interpolate.BarycentricInterpolator`),
which is numerically stable, never linear.

SciPy forms each barycentric weight as a product over the other nodes, taken
in a random order for stability; left alone it draws that order from NumPy's
global random state, which is seeded afresh in every process, so the weights
(and every interpolated command, reference state and linearisation) differed
in their last bits from one process to the next and a campaign sample's row
depended on the process that flew it.  :func:`barycentric` fixes the order's
seed: the same nodes give the same bits in any process.
"""

from __future__ import annotations

import inspect
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.interpolate import BarycentricInterpolator
from scipy.special import eval_legendre, roots_jacobi

from zpm.types import FloatArray

MIN_ORDER = 2
MAX_ORDER = 400
#: Seed of the product order of SciPy's barycentric weights (see the module docstring)
WEIGHT_ORDER_SEED = 0
#: SciPy's name for that generator: ``rng`` from SciPy 1.15, ``random_state`` before
_RNG_KEYWORD = next(
    (
        k
        for k in ("rng", "random_state")
        if k in inspect.signature(BarycentricInterpolator.__init__).parameters
    ),
    None,
)


def barycentric(nodes: ArrayLike, values: ArrayLike, axis: int = 0) -> BarycentricInterpolator:
    """SciPy's barycentric interpolant of ``values`` at ``nodes``, the same bits in any process.

    Its weights' product order comes from a generator seeded with
    :data:`WEIGHT_ORDER_SEED`, not from NumPy's global random state (which
    differs per process and which any other draw would advance).
    """
    kwargs = (
        {} if _RNG_KEYWORD is None else {_RNG_KEYWORD: np.random.default_rng(WEIGHT_ORDER_SEED)}
    )
    return BarycentricInterpolator(np.asarray(nodes, dtype=float), values, axis=axis, **kwargs)


@dataclass(frozen=True)
class LGL:
    """LGL grid of order ``N`` (``N + 1`` nodes) on the reference interval ``[-1, 1]``.

    Attributes
    ----------
    tau : nodes ``τ_0 = −1 < … < τ_N = 1``
    weights : quadrature weights ``w_k`` (P2)
    diff : differentiation matrix ``D`` (P3), ``(N+1, N+1)``
    """

    order: int
    tau: FloatArray
    weights: FloatArray
    diff: FloatArray

    @property
    def size(self) -> int:
        """Number of nodes, ``N + 1``."""
        return self.order + 1

    def times(self, t_a: float, t_b: float) -> FloatArray:
        """Node times on ``[t_a, t_b]`` by the affine map (P1)."""
        return to_time(self.tau, t_a, t_b)

    def interpolation_matrix(self, tau_at: ArrayLike) -> FloatArray:
        """Matrix ``P`` with ``P @ values`` = barycentric interpolant at ``tau_at``.

        The barycentric weights of the grid are computed once (cached
        interpolator of the identity), so this costs ``O(len(tau_at) · N)``.
        """
        at = np.atleast_1d(np.asarray(tau_at, dtype=float))
        return np.atleast_2d(np.asarray(_identity_interpolator(self.order)(at)))


def to_time(tau: ArrayLike, t_a: float, t_b: float) -> FloatArray:
    """Time map (P1): ``t = ((t_b − t_a) τ + (t_b + t_a)) / 2``."""
    return ((t_b - t_a) * np.asarray(tau, dtype=float) + (t_b + t_a)) / 2.0


def to_tau(t: ArrayLike, t_a: float, t_b: float) -> FloatArray:
    """Inverse of (P1)."""
    return (2.0 * np.asarray(t, dtype=float) - (t_b + t_a)) / (t_b - t_a)


@lru_cache(maxsize=64)
def _grid(order: int) -> LGL:
    interior = roots_jacobi(order - 1, 1.0, 1.0)[0] if order > 1 else np.empty(0)
    tau = np.concatenate([[-1.0], np.sort(interior), [1.0]])
    ln = eval_legendre(order, tau)
    weights = 2.0 / (order * (order + 1) * ln**2)  # (P2)
    diff_tau = tau[:, None] - tau[None, :]
    np.fill_diagonal(diff_tau, 1.0)
    diff = (ln[:, None] / ln[None, :]) / diff_tau  # (P3), k ≠ l
    np.fill_diagonal(diff, 0.0)
    diff[0, 0] = -order * (order + 1) / 4.0
    diff[order, order] = order * (order + 1) / 4.0
    for arr in (tau, weights, diff):
        arr.setflags(write=False)
    return LGL(order=order, tau=tau, weights=weights, diff=diff)


@lru_cache(maxsize=64)
def _identity_interpolator(order: int) -> BarycentricInterpolator:
    grid = _grid(order)
    return barycentric(grid.tau, np.eye(grid.size))


def lgl(order: int) -> LGL:
    """The LGL grid with ``order + 1`` nodes (cached, read-only arrays)."""
    if not isinstance(order, int | np.integer) or isinstance(order, bool):
        raise TypeError(f"LGL order must be an integer, got {order!r}")
    if not MIN_ORDER <= order <= MAX_ORDER:
        raise ValueError(f"LGL order must be in [{MIN_ORDER}, {MAX_ORDER}], got {order}")
    return _grid(int(order))


def interpolation_matrix(nodes: ArrayLike, at: ArrayLike) -> FloatArray:
    """Barycentric Lagrange interpolation matrix from ``nodes`` to points ``at``.

    Row ``i`` holds the Lagrange basis polynomials of ``nodes`` evaluated at
    ``at[i]``; a point that coincides with a node gives the unit row exactly.
    """
    x = np.asarray(nodes, dtype=float)
    interp = barycentric(x, np.eye(x.size))
    return np.atleast_2d(np.asarray(interp(np.atleast_1d(np.asarray(at, dtype=float)))))


def interpolate(nodes: ArrayLike, values: ArrayLike, at: ArrayLike) -> FloatArray:
    """Barycentric interpolant of ``values`` (rows at ``nodes``) evaluated at ``at``."""
    vals = np.asarray(values, dtype=float)
    interp = barycentric(nodes, vals)
    return np.asarray(interp(np.asarray(at, dtype=float)))


@dataclass(frozen=True)
class Radau:
    """Flipped Legendre–Gauss–Radau grid of order ``p`` on ``[-1, 1]``, with its start point.

    ``tau`` holds ``p + 1`` points: ``τ_0 = −1`` (the start, not a collocation point)
    and the ``p`` flipped LGR points ``τ_1 < … < τ_p = 1`` (roots of
    ``P_{p−1} − P_p``).  ``diff`` is the differentiation matrix of the degree-``p``
    interpolant through all ``p + 1`` points; ``weights`` (``p``) the Radau
    quadrature on ``τ_1..τ_p``, exact for degree ``2p − 2``.  Collocating the
    dynamics at ``τ_1..τ_p`` is the Radau IIA method: every stage has a positive
    quadrature weight and the segment's end is a stage, which a direct
    transcription of an optimal control problem needs.
    """

    order: int
    tau: FloatArray
    weights: FloatArray
    diff: FloatArray


@lru_cache(maxsize=32)
def radau(order: int) -> Radau:
    """The flipped LGR grid of ``order`` collocation points (cached, read-only arrays)."""
    if not isinstance(order, int | np.integer) or isinstance(order, bool) or order < 1:
        raise ValueError(f"Radau order must be a positive integer, got {order!r}")
    p = int(order)
    coef = np.zeros(p + 1)
    coef[p - 1], coef[p] = 1.0, 1.0  # P_{p−1} + P_p vanishes at the standard LGR points
    points = np.sort(-np.polynomial.legendre.legroots(coef))  # flipped: +1 included
    points[-1] = 1.0
    lm1 = eval_legendre(p - 1, points)
    weights = (1.0 + points) / (p * p * lm1 * lm1)
    weights[-1] = 2.0 / (p * p)
    tau = np.concatenate([[-1.0], points])
    diff = np.asarray(barycentric(tau, np.eye(p + 1)).derivative(tau), dtype=float)
    for arr in (tau, weights, diff):
        arr.setflags(write=False)
    return Radau(order=p, tau=tau, weights=weights, diff=diff)


MAX_SEGMENTS = 64


@dataclass(frozen=True)
class Mesh:
    """Multi-segment (hp) LGL mesh on a horizon, given in fractions of it (docs/method.md §10.3).

    Segment ``s`` spans ``[b_s, b_{s+1}]`` of the normalised horizon ``[0, 1]``
    (``breaks = (0, b_1, …, 1)``) and carries the LGL grid of order
    ``orders[s]``.  Neighbouring segments share their junction node, so the
    mesh has ``Σ N_s + 1`` distinct nodes; node ``offsets[s] + j`` is node
    ``j`` of segment ``s``.  With one segment it is exactly the single LGL
    grid of :func:`lgl` (same node times, weights and interpolation, bit for
    bit).  Build with :func:`mesh`, which validates.
    """

    orders: tuple[int, ...]
    breaks: tuple[float, ...]

    @property
    def segments(self) -> int:
        """Number of segments ``S`` (1: the single LGL grid of :func:`lgl`)."""
        return len(self.orders)

    @property
    def order(self) -> int:
        """Total order ``Σ N_s``: the mesh has ``order + 1`` distinct nodes."""
        return int(sum(self.orders))

    @property
    def size(self) -> int:
        """Number of distinct nodes, ``order + 1`` (a junction counted once)."""
        return self.order + 1

    @property
    def offsets(self) -> tuple[int, ...]:
        """Index of each segment's first node among the distinct nodes."""
        return tuple(int(o) for o in np.concatenate([[0], np.cumsum(self.orders[:-1])]))

    def indices(self, s: int) -> NDArray[np.intp]:
        """Indices of segment ``s``'s ``N_s + 1`` nodes among the distinct nodes."""
        return np.arange(self.offsets[s], self.offsets[s] + self.orders[s] + 1)

    def bounds(self, t_a: float, t_b: float) -> FloatArray:
        """Segment boundaries in time, ``t_a = s_0 < … < s_K = t_b``."""
        b = t_a + (t_b - t_a) * np.asarray(self.breaks, dtype=float)
        b[0], b[-1] = t_a, t_b
        return b

    def times(self, t_a: float, t_b: float) -> FloatArray:
        """The distinct node times on ``[t_a, t_b]`` (junctions once)."""
        if self.segments == 1:
            return lgl(self.orders[0]).times(t_a, t_b)
        b = self.bounds(t_a, t_b)
        parts = [lgl(n).times(b[s], b[s + 1])[:-1] for s, n in enumerate(self.orders)]
        return np.concatenate(parts + [[t_b]])

    def weights(self, t_a: float, t_b: float) -> FloatArray:
        """Composite quadrature weights in time: ``Σ_k W_k f(t_k) ≈ ∫ f dt``.

        ``W_k = Σ_s (h_s/2) w_j^(s)`` over the segments ``s`` that hold node ``k``
        as their node ``j`` (two at a junction), ``h_s`` the segment's length.
        """
        if self.segments == 1:
            return (t_b - t_a) / 2.0 * np.asarray(lgl(self.orders[0]).weights)
        b = self.bounds(t_a, t_b)
        out = np.zeros(self.size)
        for s, n in enumerate(self.orders):
            out[self.indices(s)] += (b[s + 1] - b[s]) / 2.0 * np.asarray(lgl(n).weights)
        return out

    def interpolation_matrix(self, t: ArrayLike, t_a: float, t_b: float) -> FloatArray:
        """Piecewise barycentric interpolation from the distinct nodes to times ``t``.

        A time in segment ``s`` is interpolated by that segment's Lagrange basis
        alone (a junction time belongs to the later segment, where both agree);
        ``t`` is clipped to ``[t_a, t_b]``.
        """
        ta = np.clip(np.atleast_1d(np.asarray(t, dtype=float)), t_a, t_b)
        if self.segments == 1:
            return lgl(self.orders[0]).interpolation_matrix(to_tau(ta, t_a, t_b))
        b = self.bounds(t_a, t_b)
        seg = np.clip(np.searchsorted(b, ta, side="right") - 1, 0, self.segments - 1)
        out = np.zeros((ta.size, self.size))
        orders = np.asarray(self.orders)
        offsets = np.asarray(self.offsets)
        # one basis evaluation per distinct order (each point at its segment's local τ),
        # not per segment: scipy's per-call overhead dominated (10 × 10 mesh, 31 points:
        # 1.2 ms)
        for n in np.unique(orders[seg]):
            rows = np.flatnonzero(orders[seg] == n)
            s = seg[rows]
            basis = lgl(int(n)).interpolation_matrix(to_tau(ta[rows], b[s], b[s + 1]))
            out[rows[:, None], offsets[s][:, None] + np.arange(int(n) + 1)[None, :]] = basis
        return out


def mesh(orders: int | ArrayLike, breakpoints: ArrayLike | None = None) -> Mesh:
    """A validated :class:`Mesh`: segment ``orders`` and interior ``breakpoints``.

    ``breakpoints`` are the ``K − 1`` interior segment boundaries as fractions
    of the horizon, strictly increasing in ``(0, 1)``; default equal segments.
    A single integer is the one-segment grid of that order.
    """
    raw = np.atleast_1d(np.asarray(orders))
    if raw.ndim != 1 or raw.size == 0 or not np.issubdtype(raw.dtype, np.integer):
        raise TypeError(f"mesh orders must be a non-empty list of integers, got {orders!r}")
    ords = tuple(int(n) for n in raw)
    if len(ords) > MAX_SEGMENTS:
        raise ValueError(f"a mesh has at most {MAX_SEGMENTS} segments, got {len(ords)}")
    for n in ords:
        lgl(n)
    k = len(ords)
    if breakpoints is None:
        inner = np.arange(1, k) / k
    else:
        inner = np.atleast_1d(np.asarray(breakpoints, dtype=float))
    if inner.shape != (k - 1,):
        raise ValueError(f"{k} segments need {k - 1} breakpoints, got {inner.size}")
    full = np.concatenate([[0.0], inner, [1.0]])
    if not (np.all(np.isfinite(full)) and np.all(np.diff(full) > 0.0)):
        raise ValueError(f"breakpoints must increase strictly inside (0, 1), got {inner.tolist()}")
    return Mesh(orders=ords, breaks=tuple(float(v) for v in full))
