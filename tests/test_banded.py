"""The compiled banded LU (``ekt_transient.banded``) against LAPACK through scipy, on
random band matrices that need row interchanges, and on the Newton matrices of the column
problems; singular and non-finite matrices are reported, not solved."""
import numpy as np
import pytest
from scipy.linalg import solve_banded

from ekt_transient import paper_case
from ekt_transient.banded import BandedLU, solve_band
from ekt_transient.dynamics import PhysicalTimeProblem
from ekt_transient.steady import SteadyProblem


def outside(n, l, u):
    """Mask of the diagonal-ordered storage entries that lie outside the n x n matrix."""
    k, j = np.mgrid[0:l + u + 1, 0:n]
    i = j + k - u
    return (i < 0) | (i >= n)


def row_index(n, l, u):
    """The matrix row of every diagonal-ordered storage entry, clipped into 0..n-1."""
    k, j = np.mgrid[0:l + u + 1, 0:n]
    return np.clip(j + k - u, 0, n - 1)


def random_band(rng, n, l, u):
    """A band matrix in diagonal-ordered storage with zeros outside the matrix, and no
    diagonal dominance (partial pivoting has to swap rows)."""
    ab = rng.standard_normal((l + u + 1, n))
    ab[outside(n, l, u)] = 0.0
    return ab


def dense(ab, l, u):
    n = ab.shape[1]
    A = np.zeros((n, n))
    for k in range(l + u + 1):
        for j in range(n):
            i = j + k - u
            if 0 <= i < n:
                A[i, j] = ab[k, j]
    return A


@pytest.mark.parametrize("n, l, u", [(1, 2, 2), (2, 1, 1), (5, 2, 1), (7, 1, 3), (40, 3, 3),
                                     (801, 8, 7)])
def test_band_lu_solves_as_lapack(n, l, u):
    rng = np.random.default_rng(n + 10 * l + 100 * u)
    ab = random_band(rng, n, l, u)
    b = rng.standard_normal(n)
    x = solve_band(ab, (l, u), b)
    x_lapack = solve_banded((l, u), ab, b)
    residual = dense(ab, l, u) @ x - b
    assert np.max(np.abs(residual)) < 1e-10 * (1.0 + np.max(np.abs(x)))
    assert np.allclose(x, x_lapack, rtol=1e-8, atol=1e-10 * np.max(np.abs(x_lapack)))
    lu = BandedLU(ab, (l, u))
    assert lu.ok
    # one factorization, many right-hand sides
    B = rng.standard_normal((3, n))
    for rhs in B:
        assert np.allclose(lu.solve(rhs), solve_banded((l, u), ab, rhs), rtol=1e-8,
                           atol=1e-10 * np.max(np.abs(x_lapack)))


def test_row_interchanges_happen_and_entries_outside_the_matrix_are_ignored():
    rng = np.random.default_rng(3)
    n, l, u = 60, 3, 2
    ab = random_band(rng, n, l, u)
    lu = BandedLU(ab, (l, u))
    assert np.sum(lu.piv != np.arange(n)) > n // 4
    garbage = ab.copy()
    garbage[outside(n, l, u)] = 1e300
    b = rng.standard_normal(n)
    assert np.array_equal(solve_band(garbage, (l, u), b), solve_band(ab, (l, u), b))


def test_singular_and_non_finite_matrices_are_refused():
    n, l, u = 10, 1, 1
    ab = np.zeros((3, n))
    ab[1] = 1.0
    ab[1, 4] = 0.0                      # a zero column: singular
    assert solve_band(ab, (l, u), np.ones(n)) is None
    ab[1, 4] = np.nan
    assert not BandedLU(ab, (l, u)).ok


@pytest.mark.parametrize("kind", ["steady", "physical"])
def test_newton_matrices_of_the_column_problems(kind):
    """The matrices the steppers factor: mass / dtau - J, row-scaled, of the loose
    packing (steady) and mass - gamma J (physical time)."""
    case = paper_case(25.0, 30.0, 30.0)
    if kind == "steady":
        p = SteadyProblem.for_case(case, 60)
        x = p.loose_packing()
        R, scale, J = p.residual_and_jacobian(x)
        l, u = p.bands
        # as pseudo_time factors it: the rows weighted in the factorisation
        x_band = BandedLU(J, p.bands, -1.0, p.mass(x) / 0.1, 1.0 / scale).solve(R / scale)
        ab = -J
        ab[u] += p.mass(x) / 0.1
        ab *= np.where(outside(J.shape[1], l, u), 1.0, 1.0 / scale[row_index(J.shape[1], l, u)])
        b = R / scale
    else:
        p = PhysicalTimeProblem.for_case(case, 60)
        x = p.loose_packing()
        b, J = p.rhs_and_jacobian(x)
        l, u = p.bands
        x_band = BandedLU(J, p.bands, -0.05, p.mass).solve(b)
        ab = -0.05 * J
        ab[u] += p.mass
        assert np.array_equal(x_band, solve_band(ab, (l, u), b))
    x_lapack = solve_banded((l, u), ab, b)
    assert np.allclose(x_band, x_lapack, rtol=1e-9, atol=1e-12 * np.max(np.abs(x_lapack)))


def test_row_weights_shift_and_step_norms_of_the_pseudo_time_stepper():
    """BandedLU(ab, bands, c, d, w) factors diag(w) (diag(d) + c A); scaled_norms gives the
    max local residual and the floored RMS of its docstring (NaN propagates)."""
    from ekt_transient.pseudotime import scaled_norms
    rng = np.random.default_rng(5)
    n, l, u = 30, 3, 2
    ab = random_band(rng, n, l, u)
    w = rng.uniform(0.1, 10.0, n)
    d = rng.uniform(-2.0, 2.0, n)
    b = rng.standard_normal(n)
    x = BandedLU(ab, (l, u), -0.7, d, w).solve(b)
    matrix = np.diag(w) @ (np.diag(d) - 0.7 * dense(ab, l, u))
    assert np.allclose(matrix @ x, b, rtol=0, atol=1e-11 * np.max(np.abs(b)))
    assert not np.allclose(dense(ab, l, u) @ x, b, atol=1e-3)     # the weights did act
    R = rng.standard_normal(n)
    scale = rng.uniform(1e-6, 1.0, n)
    groups = np.arange(n) % 3
    means = np.array([scale[groups == g].mean() for g in range(3)])
    expected_rms = np.sqrt(np.mean((R / np.maximum(scale, 1e-3 * means[groups])) ** 2))
    rmax, rnorm = scaled_norms(R, scale, groups)
    assert rmax == pytest.approx(np.max(np.abs(R) / scale), rel=1e-14)
    assert rnorm == pytest.approx(expected_rms, rel=1e-12)
    R[7] = np.nan
    assert all(np.isnan(v) for v in scaled_norms(R, scale, groups))
