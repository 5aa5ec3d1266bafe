"""The steppers are generic over a problem, its linear algebra included: a second problem
with nothing of the column (a 2-D reaction-diffusion equation on a square, its Jacobian a
scipy.sparse matrix, factored by SuperLU through ``linalg.SparseLinearAlgebra``) is
relaxed to its steady state by ``pseudotime.pseudo_time`` and marched in physical time by
``bdf2.BDF2``, against exact solutions."""
import math

import numpy as np
import scipy.sparse as sp

from ekt_transient.bdf2 import BDF2, TimeOptions
from ekt_transient.linalg import SparseLinearAlgebra, SparseLU, chord_update, step_error_norm
from ekt_transient.pseudotime import PseudoTimeOptions, pseudo_time


def laplacian(n):
    """The 5-point Laplacian on the n x n interior nodes of the unit square (spacing
    1 / (n + 1)), zero Dirichlet values on the boundary."""
    h = 1.0 / (n + 1)
    d1 = sp.diags([np.ones(n - 1), -2.0 * np.ones(n), np.ones(n - 1)], [-1, 0, 1]) / h ** 2
    eye = sp.identity(n)
    return sp.csr_matrix(sp.kron(eye, d1) + sp.kron(d1, eye))


class ReactionDiffusion(SparseLinearAlgebra):
    """du/dt = lap u - c u^3 + f on the unit square, u = 0 on its boundary, with f chosen
    so that u* = sin(pi x) sin(pi y) is the steady solution of the continuous problem."""

    def __init__(self, n, c=1.0, forced=True):
        self.n, self.c = n, c
        self.L = laplacian(n)
        h = 1.0 / (n + 1)
        s = np.arange(1, n + 1) * h
        X, Y = np.meshgrid(s, s, indexing="ij")
        self.exact = (np.sin(math.pi * X) * np.sin(math.pi * Y)).ravel()
        e = self.exact
        self.f = (2.0 * math.pi ** 2 * e + c * e ** 3) if forced else np.zeros_like(e)
        self.row_groups = np.zeros(n * n, dtype=np.int64)
        self.absL = abs(self.L)

    # ---- what both steppers use
    def rhs(self, u):
        return self.L @ u - self.c * u ** 3 + self.f

    def rhs_and_jacobian(self, u):
        J = self.L - sp.diags(3.0 * self.c * u ** 2)
        return self.rhs(u), sp.csr_matrix(J)

    def admissible(self, u):
        return bool(np.all(np.isfinite(u)))

    def describe(self, row):
        return "u", row

    # ---- PseudoTimeProblem
    def residual_and_jacobian(self, u):
        R, J = self.rhs_and_jacobian(u)
        scale = self.absL @ np.abs(u) + self.c * np.abs(u) ** 3 + np.abs(self.f) + 1e-12
        return R, scale, J

    def jacobian(self, u, R):
        return self.rhs_and_jacobian(u)[1]

    def limit(self, u, du, cap):
        return du

    def per_equation(self, scaled):
        return {"u": float(np.max(scaled))}

    # ---- TimeProblem
    def set_time(self, t):
        pass

    def error_weights(self, u, rtol):
        return 1.0 / (1e-8 + rtol * np.abs(u))


class Steady(ReactionDiffusion):
    def mass(self, u):   # PseudoTimeProblem.mass: a method of the state
        return np.ones_like(u)


class Transient(ReactionDiffusion):
    def __init__(self, n, c=1.0, forced=True):
        super().__init__(n, c, forced)
        self.mass = np.ones(n * n)     # TimeProblem.mass: every row differential


def test_sparse_factors_solve_and_fast_paths_agree():
    """SparseLU factors diag(w) (diag(d) + c J); the corrector's two uses of the factors
    (linalg.chord_update, step_error_norm) are the arithmetic the definitions say."""
    rng = np.random.default_rng(3)
    prob = ReactionDiffusion(6)
    u = rng.normal(size=36)
    _, J = prob.rhs_and_jacobian(u)
    c, d, w = -0.3, rng.uniform(0.5, 2.0, 36), rng.uniform(0.5, 2.0, 36)
    A = np.diag(w) @ (np.diag(d) + c * J.toarray())
    lu = prob.factor(J, c, d, w)
    assert lu.ok
    b = rng.normal(size=36)
    np.testing.assert_allclose(A @ lu.solve(b), b, rtol=0, atol=1e-12)
    mass, z, hist, f, ww = (rng.normal(size=36) for _ in range(5))
    plain = SparseLU(J, c, mass)
    G = -c * f - mass * (z - hist)
    z_new, size = chord_update(plain, mass, z, hist, -c, f, ww)
    dz = np.linalg.solve(np.diag(mass) + c * J.toarray(), G)
    np.testing.assert_allclose(z_new, z + dz, rtol=1e-10, atol=1e-12)
    assert math.isclose(size, float(np.sqrt(np.mean((dz * ww) ** 2))), rel_tol=1e-10)
    mass[::3] = 0.0
    plain = SparseLU(J, c, mass + 1.0)
    filtered = np.linalg.solve(np.diag(mass + 1.0) + c * J.toarray(), mass * (z - hist))
    on = mass != 0
    assert math.isclose(step_error_norm(plain, mass, z, hist, ww, True),
                        float(np.sqrt(np.mean((filtered[on] * ww[on]) ** 2))), rel_tol=1e-10)
    # a singular matrix is reported, not raised
    assert not SparseLU(sp.csr_matrix((4, 4)), 1.0, np.zeros(4)).ok


def test_pseudo_time_relaxes_a_sparse_problem_at_second_order():
    """The same pseudo_time, the problem's sparse Jacobian and SuperLU: the steady state
    of -lap u + u^3 = f converges to u* at second order in the grid spacing."""
    errors = []
    for n in (15, 31):
        prob = Steady(n)
        u, stats = pseudo_time(prob, np.zeros(n * n), PseudoTimeOptions(tolerance=1e-12))
        assert stats.residual <= 1e-12
        errors.append(float(np.max(np.abs(u - prob.exact))))
    order = math.log(errors[0] / errors[1]) / math.log(32 / 16)
    assert 1.9 < order < 2.1, (errors, order)


def test_bdf2_marches_a_sparse_problem_at_the_exact_decay_rate():
    """The same BDF2 with SuperLU factors: du/dt = lap u - u (c = 0 in the cubic, a linear
    reaction added as a forcing-free decay) from the discrete eigenvector sin(pi x)
    sin(pi y) decays as exp(-(lambda_h + 1) t) with the discrete eigenvalue lambda_h, to
    the time-step error, which falls at second order with rtol."""

    class Decay(Transient):
        def rhs(self, u):
            return self.L @ u - u

        def rhs_and_jacobian(self, u):
            return self.rhs(u), sp.csr_matrix(self.L - sp.identity(self.n ** 2))

    n = 15
    prob = Decay(n, c=0.0, forced=False)
    h = 1.0 / (n + 1)
    lam = 2.0 * 4.0 / h ** 2 * math.sin(math.pi * h / 2) ** 2
    t_end = 0.05
    exact = prob.exact * math.exp(-(lam + 1.0) * t_end)
    errs = []
    for rtol in (1e-4, 1e-6):
        end = BDF2.start(prob, prob.exact.copy(), 0.0, TimeOptions(rtol=rtol, atol=1e-10,
                                                                       dt0=1e-5)).advance_to(t_end)
        assert end.t == t_end
        errs.append(float(np.max(np.abs(end.y - exact)) / np.max(np.abs(exact))))
    # BDF2's global error ~ rtol^(2/3) with step control on the local error
    assert errs[0] < 1e-2 and errs[1] < errs[0] / 10.0, errs


def test_bdf2_and_pseudo_time_agree_on_the_steady_state():
    """March the nonlinear problem in physical time to t = 2 (the slowest mode decays as
    exp(-2 pi^2 t)): BDF2 ends at the steady state pseudo_time finds."""
    n = 11
    prob = Steady(n)
    u_steady, _ = pseudo_time(prob, np.zeros(n * n), PseudoTimeOptions(tolerance=1e-12))
    end = BDF2.start(Transient(n), np.zeros(n * n), 0.0,
                     TimeOptions(rtol=1e-6, atol=1e-10)).advance_to(2.0)
    np.testing.assert_allclose(end.y, u_steady, rtol=0, atol=1e-6)
    assert end.stats.factorizations > 0


class SquareState:
    """A steady state of the second problem as a result the file layer writes: u on the
    n x n nodes (dimensions x, y), nothing of the column in it, and the
    problem's numbers as attributes (the result protocol: ``to_dataset``)."""

    def __init__(self, u, n, c, residual):
        self.u, self.n, self.c, self.residual = u, n, c, residual

    def to_dataset(self):
        from ekt_transient.fileio import Dataset

        ds = Dataset("reaction-diffusion steady state", attrs={"c": self.c,
                                                                "residual": self.residual})
        s = np.arange(1, self.n + 1) / (self.n + 1)
        ds.add("x", ("x",), s, "1")
        ds.add("y", ("y",), s, "1")
        ds.add("u", ("x", "y"), self.u.reshape(self.n, self.n), "1")
        return ds


def test_the_file_layer_writes_and_reads_the_second_problem(tmp_path):
    """The same file layer (``fileio``) writes the second problem's steady state (2-D, no
    column in it) to .npz and .nc and reads it back exactly; a CSV table has one
    dimension and says so."""
    import pytest

    from ekt_transient import fileio
    from ekt_transient.files import ResultFileError

    n = 7
    prob = Steady(n)
    u, stats = pseudo_time(prob, np.zeros(n * n), PseudoTimeOptions(tolerance=1e-12))
    state = SquareState(u, n, prob.c, stats.residual)
    for suffix in (".npz", ".nc"):
        path = fileio.write(state, tmp_path / f"square{suffix}")
        ds = fileio.read(path)
        assert ds.kind == "reaction-diffusion steady state"
        assert ds.dims == {"x": n, "y": n}
        assert ds.variables["u"][0] == ("x", "y")
        np.testing.assert_array_equal(ds["u"].ravel(), u)
        assert ds.attrs["c"] == prob.c and ds.attrs["residual"] == stats.residual
    with pytest.raises(ResultFileError, match="one dimension"):
        fileio.write(state, tmp_path / "square.csv")
    # a 1-D slice of it is a table
    line = fileio.Dataset("reaction-diffusion line", attrs={"c": prob.c})
    line.add("x", ("x",), state.to_dataset()["x"], "1")
    line.add("u", ("x",), u.reshape(n, n)[:, n // 2], "1")
    back = fileio.read(fileio.write(line, tmp_path / "line.csv"))
    np.testing.assert_array_equal(back["u"], line["u"])
    assert back.units() == {"x": "1", "u": "1"} and back.attrs == {"c": prob.c}
