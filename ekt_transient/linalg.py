"""The linear algebra the steppers ask of a problem: factors of its Newton matrix.

Both steppers solve with a matrix of the form  diag(w) (diag(d) + c J)  built from the
problem's Jacobian J: the pseudo-time step's row-equilibrated  mass / dtau - J
(``pseudotime.pseudo_time``: c = -1, d = mass / dtau, w = 1 / scale) and the BDF corrector's
mass - gamma J  (``bdf2.BDF2``: c = -gamma, d = mass, w = 1).  Which matrix format
J has and how it is factored is the problem's choice: its ``factor(J, c, d, w, reuse)``
hook (``pseudotime.PseudoTimeProblem``, ``bdf2.TimeProblem``) returns an object
with the :class:`Factors` protocol.  The column returns ``banded.BandedLU``
(``banded.BandedLinearAlgebra``: LAPACK band storage, a compiled LU and compiled fast
paths of the corrector); a problem with a general sparse Jacobian returns
:class:`SparseLU` (``scipy.sparse.linalg.splu``, SuperLU).

:func:`chord_update` and :func:`step_error_norm` are the corrector's two uses of the
factors written once over :meth:`Factors.solve`, for factors with no fast path of their
own (``SparseLU`` takes them); ``BandedLU`` has compiled ones with the same arithmetic.
"""
from __future__ import annotations

from typing import Protocol

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import splu


class Factors(Protocol):
    """Factors of a Newton matrix A = diag(w) (diag(d) + c J)."""

    ok: bool          # False: a zero or non-finite pivot, the factors are unusable

    def solve(self, b: np.ndarray) -> np.ndarray:
        """x with A x = b (a new array)."""

    def chord_update(self, mass: np.ndarray, z: np.ndarray, history: np.ndarray,
                     gamma: float, f: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, float]:
        """One Newton update of  mass (z - history) - gamma f(z) = 0: (z + A^-1 G, RMS of
        A^-1 G times w) for G = gamma f - mass (z - history); (z, inf) when G or the
        update is not finite (:func:`chord_update`)."""

    def error_norm(self, mass: np.ndarray, z: np.ndarray, predictor: np.ndarray,
                   w: np.ndarray, filtered: bool) -> float:
        """RMS over the rows with mass != 0 of (z - predictor) w, the difference first
        filtered, A^-1 mass (z - predictor), when ``filtered`` (:func:`step_error_norm`)."""


def chord_update(factors: Factors, mass, z, history, gamma, f, w) -> tuple[np.ndarray, float]:
    """:meth:`Factors.chord_update` over ``factors.solve``."""
    G = gamma * f - mass * (z - history)
    if not np.all(np.isfinite(G)):
        return z, np.inf
    dz = factors.solve(G)
    size = float(np.sqrt(np.mean((dz * w) ** 2)))
    if not np.isfinite(size):
        return z, np.inf
    return z + dz, size


def step_error_norm(factors: Factors, mass, z, predictor, w, filtered) -> float:
    """:meth:`Factors.error_norm` over ``factors.solve``."""
    d = z - predictor
    if filtered:
        d = factors.solve(mass * d)
    differential = mass != 0.0
    count = max(int(np.count_nonzero(differential)), 1)
    return float(np.sqrt(np.sum((d[differential] * w[differential]) ** 2) / count))


class SparseLU:
    """SuperLU factors (``scipy.sparse.linalg.splu``) of diag(w) (diag(d) + c J) for a
    scipy.sparse J; ``ok`` is False when the matrix has a non-finite entry or is singular.
    ``permc_spec`` is SuperLU's column ordering (COLAMD by default)."""

    def __init__(self, J, c: float, d: np.ndarray, w: np.ndarray | None = None,
                 permc_spec: str = "COLAMD"):
        A = sp.csr_matrix(J, dtype=np.float64) * float(c)
        A = A + sp.diags(np.asarray(d, dtype=np.float64))
        if w is not None:
            A = sp.diags(np.asarray(w, dtype=np.float64)) @ A
        A = sp.csc_matrix(A)
        self.ok = bool(np.all(np.isfinite(A.data)))
        self.lu = None
        if self.ok:
            try:
                self.lu = splu(A, permc_spec=permc_spec)
            except RuntimeError:          # "Factor is exactly singular"
                self.ok = False

    def solve(self, b: np.ndarray) -> np.ndarray:
        assert self.lu is not None, "no factors (ok is False)"
        return self.lu.solve(np.asarray(b, dtype=np.float64))

    def chord_update(self, mass, z, history, gamma, f, w):
        return chord_update(self, mass, z, history, gamma, f, w)

    def error_norm(self, mass, z, predictor, w, filtered) -> float:
        return step_error_norm(self, mass, z, predictor, w, filtered)


class SparseLinearAlgebra:
    """The ``factor`` hook of a problem with scipy.sparse Jacobians: :class:`SparseLU`
    (``reuse`` is ignored: SuperLU allocates its own factors)."""

    permc_spec = "COLAMD"

    def factor(self, J, c: float, d: np.ndarray, w: np.ndarray | None = None,
               reuse=None) -> SparseLU:
        return SparseLU(J, c, d, w, self.permc_spec)
