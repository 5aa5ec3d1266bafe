"""Physical time: the full unsteady balances of the Lagrangian column, marched by BDF2.

Unknowns per cell (layout ``column.PHYSICAL``): ln nu, ln T, u and the vertical velocity
v at the cell's upper face (v = 0 at the impermeable base); then ln T_h, whose equation,
the top condition (T continuous at h), is algebraic: the system is a DAE of index 1 (BDF2 treats
rows of zero ``mass``).  Mass is conserved exactly: cells keep their mass and z follows
from dz = dm / nu.
"""
from __future__ import annotations

import math

import numpy as np

from . import jacobian, kernels
from .case import Case
from .column import PHYSICAL, Column
from .problem import ColumnProblem
from .results import Profile

#: kinetic energy per unit hold-up below which a column with every cell in the bed is at
#: rest (controller.RestCriterion; the regime of each snapshot of a history)
REST_KINETIC = 1e-6


class PhysicalTimeProblem(ColumnProblem):
    """The unsteady column: dy/dt = f(y) for y in the layout ``column.PHYSICAL``.

    Parameters
    ----------
    case : Case
        The case; a slope schedule in it is followed through :meth:`set_time`.
    column : Column
        The Lagrangian mass grid.
    """

    layout = PHYSICAL
    bands = PHYSICAL.bands

    def __init__(self, case: Case, column: Column):
        super().__init__(case, column, eta_n_max=case.numerics.normal_viscosity_max)
        # 1 for the differential rows, 0 for the algebraic one (the top condition)
        self.mass = np.ones(PHYSICAL.size(self.N))
        PHYSICAL.view(self.mass, "ln_T_h")[:] = 0.0
        self._ln_T_h = PHYSICAL.n * self.N + PHYSICAL.extras.index("ln_T_h")
        self._ln_nu_c = math.log(self.prm[kernels.NUC])
        self.set_time(0.0)

    @classmethod
    def for_case(cls, case: Case, cells: int | None = None) -> PhysicalTimeProblem:
        N = cells or case.numerics.cells
        return cls(case, Column.graded(case.M, N, case.numerics.grading, math.cos(case.theta)))

    def set_time(self, t: float) -> None:
        """Slope schedules: the kernels see theta(t) of the case."""
        if self.case.control.schedule is not None:
            theta = self.case.control.inclination_at(t)
            if theta != self.theta_deg:      # twice a step; constant past the schedule
                self.set_inclination(theta)

    def rhs(self, y):
        """f(y); NaN for a state outside the closures' domain (the integrator cuts dt)."""
        f = np.empty_like(y)
        kernels.physical_rhs(y, self.dm, self.mc, self.M, self.prm, f)
        return f

    def rhs_and_jacobian(self, y):
        """(f, df/dy): f bit-identical to :meth:`rhs`, df/dy exact in band storage with
        ``bands``, from one call (``jacobian.physical_rhs_jacobian``;
        ``kernels.physical_jacobian_fd`` is the finite-difference oracle of
        tests/test_jacobian.py)."""
        l, u = self.bands
        f = np.empty_like(y)
        ab = np.empty((l + u + 1, y.size))
        jacobian.physical_rhs_jacobian(y, self.dm, self.mc, self.M, self.prm, f, ab)
        return f, ab

    def linearisation(self, y) -> np.ndarray:
        """The dense Jacobian of the dynamics at y with the algebraic row (the top flux
        condition) eliminated, J_dd - J_da J_ad / J_aa: its eigenvalues are the growth
        rates of small perturbations (NaN entries where the problem is undefined)."""
        _, ab = self.rhs_and_jacobian(y)
        l, u = self.bands
        n = y.size
        J = np.zeros((n, n))
        for j in range(n):
            lo, hi = max(0, j - u), min(n, j + l + 1)
            J[lo:hi, j] = ab[u + np.arange(lo, hi) - j, j]
        d = self.mass > 0.0
        with np.errstate(divide="ignore", invalid="ignore"):
            return J[d][:, d] - np.outer(J[d][:, ~d], J[~d][:, d]) / J[~d][:, ~d][0, 0]

    def error_weights(self, y, rtol):
        """ln nu, ln T, ln T_h: absolute (i.e. relative in nu, T); u, v: relative to the
        flow speed (``kernels.physical_error_weights``)."""
        w = np.empty_like(y)
        kernels.physical_error_weights(y, rtol, w)
        return w

    def admissible(self, y):
        """nu < 0.75, T within (1e-40, 1e6) (``kernels.physical_admissible``: any y) and a
        collisional top, nu_h < nu_c."""
        return bool(kernels.physical_admissible(y)) and self.collisional_top(y[self._ln_T_h])

    def describe(self, row):
        return PHYSICAL.describe(row, self.N)

    # ---------------------------------------------------------------- states
    def cell_states(self, y):
        """(nu, T, u, v) per cell of a state vector."""
        L = PHYSICAL
        return (np.exp(L.view(y, "ln_nu")), np.exp(L.view(y, "ln_T")), L.view(y, "u").copy(),
                L.view(y, "v").copy())

    @staticmethod
    def top_temperature_of(y) -> float:
        """T_h of a state vector."""
        return float(np.exp(PHYSICAL.view(y, "ln_T_h")[0]))

    def state_terms(self, y):
        """Diagnostics of ``kernels.column_terms`` at a state vector: (cell, face, top)."""
        cell = np.empty((self.N, kernels.NDIAG_CELL))
        face = np.empty((self.N + 1, kernels.NDIAG_FACE))
        top = np.empty(kernels.NTOP)
        if not kernels.physical_diagnostics(y, self.dm, self.prm, cell, face, top):
            for a in (cell, face, top):       # outside the closures' domain
                a[...] = math.nan
        return cell, face, top

    def with_top_root(self, **cells):
        """A state vector from cell values, T_h from them by the top condition (the
        temperature of the top cell where that is not finite)."""
        y = PHYSICAL.pack(self.N, ln_T_h=0.0, **cells)
        nu, T, _, _ = self.cell_states(y)
        T_h = self.top_temperature(nu, T)
        PHYSICAL.view(y, "ln_T_h")[:] = math.log(T_h) if math.isfinite(T_h) else math.log(T[-1])
        return y

    def loose_packing(self):
        """Uniform nu0 and T0, at rest: the packing released at t = 0."""
        ini = self.case.initial
        return self.with_top_root(ln_nu=math.log(ini.volume_fraction),
                                  ln_T=math.log(ini.temperature), u=0.0, v=0.0)

    def from_profile(self, result: Profile):
        """Start from a steady profile (any N): nu, T, u interpolated in the mass
        coordinate, at rest vertically, T_h the profile's."""
        return PHYSICAL.pack(
            self.N, ln_nu=np.log(np.interp(self.mc, result.m, result.nu)),
            ln_T=np.interp(self.mc, result.m, np.log(result.T)),
            u=np.interp(self.mc, result.m, result.u), v=0.0, ln_T_h=math.log(result.T[-1]))

    def steady_residual(self, y):
        """Max local relative residual of the steady equations at this state (the same
        measure as ``ekt steady`` converges on)."""
        nu, T, u, _ = self.cell_states(y)
        p = np.array([kernels.cell_pressure(a, b, self.prm) for a, b in zip(nu, T)])
        return self.steady_residual_norm(p, T, u, self.top_temperature_of(y))

    def in_bed(self, y) -> bool:
        """Every cell at or above nu_c (read off ln nu, no exponentials: the rest criterion
        asks it after every step)."""
        return bool(np.min(PHYSICAL.view(y, "ln_nu")) >= self._ln_nu_c)

    def kinetic_energy(self, y) -> float:
        """int nu (u^2 + v^2) / 2 dz = sum dm (u^2 + v^2) / 2, v at the cell centres: the
        history's ``kinetic`` and what the rest criterion reads (per unit hold-up)."""
        _, _, u, v = self.cell_states(y)
        v_centre = 0.5 * (v + np.concatenate([[0.0], v[:-1]]))
        return float(np.sum(self.dm * 0.5 * (u ** 2 + v_centre ** 2)))

    def energy_budget(self, y) -> dict[str, float]:
        """The energy budget of the state y (:meth:`~ekt_transient.problem.ColumnProblem.budget`)."""
        return self.budget(self.cell_states(y)[2], *self.state_terms(y))

    def to_result(self, y, t, stats, label="") -> Profile:
        nu, T, u, _ = self.cell_states(y)
        cell, face, top = self.state_terms(y)
        # base: pressure from the z-momentum of the lowest half cell
        p_base = cell[0, kernels.PCELL] + self.prm[kernels.COS] * 0.5 * self.dm[0]
        prof, h, delta = self.profiles(nu, T, u, cell, face, top, (nu[0], T[0], p_base))
        st = dict(cells=self.N, t=float(t), steps=stats.steps, rejected_steps=stats.rejected,
                  newton_iterations=stats.newton_iterations, jacobians=stats.jacobians,
                  factorizations=stats.factorizations, wall_time=stats.wall_time,
                  mass=float(np.sum(nu * cell[:, kernels.DZ])),
                  steady_residual=self.steady_residual(y))
        st["residual"] = st["steady_residual"]
        return self.make_profile(prof, h, delta, top[kernels.TOP_PH],
                                 st["steady_residual"] < self.case.numerics.tolerance, st,
                                 solver="physical", route="bdf2", label=label)
