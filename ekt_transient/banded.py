"""Banded LU with partial pivoting, compiled: the linear algebra of the column's implicit
steps (``BandedLinearAlgebra`` is the column problems' ``factor`` hook; the steppers
take whatever factors a problem's hook returns, ``linalg.Factors``).

The matrices are small (a few hundred to a few thousand unknowns, 7 + 8 bands), and at
these sizes LAPACK through scipy spends much of its time outside the arithmetic: at
n = 800, ``solve_banded`` (factor and solve) takes ~0.22 ms against ~0.15 ms here
(``benchmarks/bench_steady.py``), and a factorisation by ``dgbtrf`` ~0.16-0.27 ms against
~0.19 ms; and :func:`band_solve` can be called from compiled code (the BDF corrector's
update, :func:`chord_update`).  The algorithm is LAPACK's ``dgbtf2`` / ``dgbtrs``:
row i, column j of A at ``l + u + i - j`` of column j, with l extra diagonals above for
the fill-in of the row interchanges, but each column contiguous in memory.
"""
from __future__ import annotations

import numpy as np

from ._numba import jit


@jit
def band_factor_into(ab, scale, diag, weight, l, u, lu, piv):
    """LU factors, with partial pivoting, of diag(weight) (diag(diag) + scale A) for the
    band matrix A in ``ab`` (diagonal ordered, shape (l + u + 1, n),
    A[i, j] = ab[u + i - j, j]), into given arrays ``lu`` (n, 2 l + u + 1) and ``piv``
    (n): the Newton matrix of every implicit step (mass - gamma J, and the row-equilibrated
    mass / dtau - J of the pseudo-time steps) is built and factored in one pass, with no
    temporary matrix and no new factor arrays (the allocations and copies were a third of
    a factorisation).  ``lu`` is stored by columns, A[i, j] at lu[j, l + u + i - j], so
    that the elimination runs along contiguous memory.  Returns info: 0, or 1 + a column
    with a zero pivot or a non-finite entry (the factors are then unusable).  An empty
    ``weight`` means w = 1 (the physical-time steps: no multiply in the copy)."""
    n = ab.shape[1]
    kv = l + u
    weighted = weight.shape[0] > 0
    for j in range(n):
        for k in range(l):
            lu[j, k] = 0.0                      # the fill-in of the row interchanges
    # along the rows of ab (contiguous): a third faster than down its columns
    for k in range(l + u + 1):
        for j in range(n):
            a = scale * ab[k, j]
            if k == u:
                a += diag[j]
            if weighted and 0 <= j + k - u < n:     # entries outside the matrix: left alone
                a *= weight[j + k - u]
            if not np.isfinite(a):
                return j + 1
            lu[j, l + k] = a
    ju = 0                      # last column touched by the row interchanges so far
    for j in range(n):
        km = min(l, n - 1 - j)
        # pivot: the largest |A[i, j]|, i = j .. j + km
        jp = 0
        big = abs(lu[j, kv])
        for i in range(1, km + 1):
            a = abs(lu[j, kv + i])
            if a > big:
                big, jp = a, i
        piv[j] = j + jp
        if lu[j, kv + jp] == 0.0:
            return j + 1
        ju = max(ju, min(j + u + jp, n - 1))
        if jp != 0:
            # swap rows j and j + jp over columns j .. ju
            for c in range(j, ju + 1):
                a = lu[c, kv + jp + j - c]
                lu[c, kv + jp + j - c] = lu[c, kv + j - c]
                lu[c, kv + j - c] = a
        inv = 1.0 / lu[j, kv]
        for i in range(1, km + 1):
            lu[j, kv + i] *= inv
        # rank-1 update of rows j+1 .. j+km, columns j+1 .. ju (indexing, not row views:
        # a view costs a reference count in the innermost loop)
        for c in range(j + 1, ju + 1):
            a = lu[c, kv + j - c]
            if a != 0.0:
                for i in range(1, km + 1):
                    lu[c, kv + j + i - c] -= lu[j, kv + i] * a
    return 0


@jit
def band_solve(lu, piv, l, u, b):
    """Solve A x = b with the factors of :func:`band_factor_into` (a new array)."""
    n = lu.shape[0]
    kv = l + u
    x = b.copy()
    for j in range(n - 1):
        p = piv[j]
        if p != j:
            a = x[p]
            x[p] = x[j]
            x[j] = a
        xj = x[j]
        if xj != 0.0:
            for i in range(1, min(l, n - 1 - j) + 1):
                x[j + i] -= lu[j, kv + i] * xj
    for j in range(n - 1, -1, -1):
        x[j] /= lu[j, kv]
        xj = x[j]
        if xj != 0.0:
            for i in range(max(0, j - kv), j):
                x[i] -= lu[j, kv + i - j] * xj
    return x


@jit
def chord_update(lu, piv, l, u, mass, z, history, gamma, f, w):
    """One Newton update of the implicit step  mass (z - history) - gamma f(z) = 0  with
    the banded factors of its matrix (:func:`band_factor_into`): z - A^-1 G and the RMS
    of the update times w (inf when G or the update is not finite), in one compiled pass
    instead of seven array operations and a solve."""
    n = z.shape[0]
    G = np.empty(n)
    for k in range(n):
        G[k] = gamma * f[k] - mass[k] * (z[k] - history[k])
        if not np.isfinite(G[k]):
            return z, np.inf
    dz = band_solve(lu, piv, l, u, G)
    total = 0.0
    for k in range(n):
        a = dz[k] * w[k]
        total += a * a
    size = np.sqrt(total / n)
    if not np.isfinite(size):
        return z, np.inf
    for k in range(n):
        dz[k] += z[k]
    return dz, size


@jit
def step_error_norm(lu, piv, l, u, mass, z, predictor, w, filtered):
    """RMS over the differential rows (mass != 0) of (z - predictor) w, the difference
    first filtered by the Newton matrix, A^-1 mass (z - predictor), when ``filtered``."""
    n = z.shape[0]
    d = np.empty(n)
    for k in range(n):
        d[k] = z[k] - predictor[k]
    if filtered:
        for k in range(n):
            d[k] *= mass[k]
        d = band_solve(lu, piv, l, u, d)
    total = 0.0
    count = 0
    for k in range(n):
        if mass[k] != 0.0:
            a = d[k] * w[k]
            total += a * a
            count += 1
    return np.sqrt(total / max(count, 1))


class BandedLU:
    """LU factors of a band matrix, for repeated solves with one matrix.  ``ok`` is False
    when a pivot vanished or was not finite.  The matrix is diag(w) (diag(d) + c A) for A
    in ``ab`` (A itself by default: w = 1, d = 0, c = 1); :meth:`refactor` factors another
    into the same arrays."""

    def __init__(self, ab: np.ndarray, bands: tuple[int, int], c: float = 1.0,
                 d: np.ndarray | None = None, w: np.ndarray | None = None):
        l, u = bands
        n = ab.shape[1]
        self.bands = bands
        self.lu = np.empty((n, 2 * l + u + 1))
        self.piv = np.empty(n, dtype=np.int64)
        self._unweighted = np.empty(0)
        self.refactor(ab, c, np.zeros(n) if d is None else d, w)

    def refactor(self, ab: np.ndarray, c: float, d: np.ndarray,
                 w: np.ndarray | None = None) -> bool:
        """Factor diag(w) (diag(d) + c A) (A in ``ab``, of this size and bands; w = 1 by
        default) in place."""
        w = self._unweighted if w is None else np.ascontiguousarray(w, dtype=np.float64)
        info = band_factor_into(np.ascontiguousarray(ab, dtype=np.float64), float(c),
                                np.ascontiguousarray(d, dtype=np.float64), w, self.bands[0],
                                self.bands[1], self.lu, self.piv)
        self.ok = info == 0
        return self.ok

    def solve(self, b: np.ndarray) -> np.ndarray:
        return band_solve(self.lu, self.piv, self.bands[0], self.bands[1],
                          np.ascontiguousarray(b, dtype=np.float64))

    # the compiled fast paths of the BDF corrector (``linalg.Factors``)
    def chord_update(self, mass, z, history, gamma, f, w):
        """(z - A^-1 G, RMS of the update times w) for G = gamma f - mass (z - history)
        (:func:`chord_update`)."""
        return chord_update(self.lu, self.piv, self.bands[0], self.bands[1], mass, z,
                            history, gamma, f, w)

    def error_norm(self, mass, z, predictor, w, filtered) -> float:
        """The BDF step's error norm (:func:`step_error_norm`)."""
        return step_error_norm(self.lu, self.piv, self.bands[0], self.bands[1], mass, z,
                               predictor, w, filtered)


class BandedLinearAlgebra:
    """The linear algebra of a problem whose Jacobians are band matrices in LAPACK
    storage with ``bands`` (l, u): the ``factor`` hook of the steppers' problem protocols
    (``pseudotime.PseudoTimeProblem``, ``bdf2.TimeProblem``), by :class:`BandedLU`
    and its compiled fast paths."""

    bands: tuple[int, int]

    def factor(self, J: np.ndarray, c: float, d: np.ndarray, w: np.ndarray | None = None,
               reuse: BandedLU | None = None) -> BandedLU:
        """Factors of diag(w) (diag(d) + c J) (w = 1 by default); ``reuse``, factors an
        earlier call returned, lends its arrays (the BDF Newton matrix)."""
        if reuse is None:
            return BandedLU(J, self.bands, c, d, w)
        reuse.refactor(J, c, d, w)
        return reuse


def solve_band(ab: np.ndarray, bands: tuple[int, int], b: np.ndarray) -> np.ndarray | None:
    """x with A x = b for the band matrix ``ab`` (diagonal ordered, as
    ``scipy.linalg.solve_banded``), or None when A is singular to working precision."""
    lu = BandedLU(ab, bands)
    return lu.solve(b) if lu.ok else None
