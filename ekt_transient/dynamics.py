"""Physical time: the full unsteady balances of the Lagrangian column, marched by BDF2.

Unknowns per cell: ln nu, ln T, u and the vertical velocity v at the cell's upper face
(v = 0 at the impermeable base).  Mass is conserved exactly: cells keep their mass and
z follows from dz = dm / nu.
"""
from __future__ import annotations

import math

import numpy as np

from . import kernels as K
from .case import Case
from .column import Column
from .io import SteadyResult
from .steady import ColumnProblem, SteadyProblem
from .stepper import TimeOptions, bdf2

NDYN = 4
DYN_EQUATIONS = ("mass", "fluctuation energy", "x-momentum", "z-momentum")


class TransientProblem(ColumnProblem):
    bands = (2 * NDYN - 1, 2 * NDYN - 1)

    def __init__(self, case: Case, column: Column):
        super().__init__(case, column)
        self.prm[K.ETA_N_MAX] = case.numerics.normal_viscosity_max
        self.set_time(0.0)

    @classmethod
    def for_case(cls, case: Case, cells: int | None = None) -> "TransientProblem":
        N = cells or case.numerics.cells
        return cls(case, Column.graded(case.M, N, case.numerics.grading, math.cos(case.theta)))

    def set_time(self, t: float):
        """Slope schedules: the kernels see theta(t) of the case."""
        if self.case.control.schedule is not None:
            self.set_inclination(self.case.control.inclination_at(t))

    def set_inclination(self, theta_deg: float):
        """Change the slope (slope protocols): only sin, cos, tan enter the kernels."""
        theta = math.radians(theta_deg)
        self.prm[K.SIN], self.prm[K.COS], self.prm[K.TAN] = (math.sin(theta), math.cos(theta),
                                                              math.tan(theta))

    def rhs(self, y):
        f = np.empty_like(y)
        try:
            K.dynamic_rhs(y, self.dm, self.mc, self.M, self.prm, f)
        except ZeroDivisionError:
            f[:] = np.nan
        return f

    def jacobian(self, y, f):
        ab = np.empty((2 * self.bands[0] + 1, y.size))
        K.banded_jacobian(1, y, self.dm, self.mc, self.M, self.prm, f, ab, NDYN)
        return ab

    def error_weights(self, y, rtol):
        """ln nu, ln T: absolute (i.e. relative in nu, T); u, v: relative to the flow speed."""
        w = np.empty_like(y)
        w[0::4] = 1.0 / rtol
        w[1::4] = 1.0 / (10.0 * rtol)
        speed = max(1.0, float(np.max(np.abs(y[2::4]))))
        w[2::4] = 1.0 / (rtol * (np.abs(y[2::4]) + 1e-3 * speed))
        w[3::4] = 1.0 / (rtol * (np.abs(y[3::4]) + 1e-3 * speed))
        return w

    def admissible(self, y):
        nu = np.exp(y[0::4])
        T = np.exp(y[1::4])
        return bool(np.all(nu < 0.75) and np.all(T < 1e6) and np.all(T > 1e-40))

    def describe(self, row):
        return DYN_EQUATIONS[row % NDYN], row // NDYN

    # ---------------------------------------------------------------- states
    def loose_packing(self):
        """Uniform nu0 and T0, at rest: the packing released at t = 0."""
        ini = self.case.initial
        y = np.zeros(NDYN * self.N)
        y[0::4] = math.log(ini.volume_fraction)
        y[1::4] = math.log(ini.temperature)
        return y

    def from_profile(self, result: SteadyResult):
        """Start from a steady profile (any N): nu, T, u interpolated in the mass
        coordinate, at rest vertically."""
        y = np.zeros(NDYN * self.N)
        y[0::4] = np.log(np.interp(self.mc, result.m, result.nu))
        y[1::4] = np.interp(self.mc, result.m, np.log(result.T))
        y[2::4] = np.interp(self.mc, result.m, result.u)
        return y

    def steady_residual(self, y):
        """Max local relative residual of the steady equations at this state (the same
        measure as ``ekt steady`` converges on)."""
        x = self.steady_state_vector(y)
        R, scale = self._steady.residual(x)
        return float(np.max(np.abs(R) / np.maximum(scale, 1e-300)))

    def steady_state_vector(self, y):
        if not hasattr(self, "_steady"):
            self._steady = SteadyProblem(self.case, self.column)
            self._steady.prm = self.prm  # share the (possibly scheduled) slope
        nu, T = np.exp(y[0::4]), np.exp(y[1::4])
        p = np.array([K.cell_pressure(a, b, self.prm) for a, b in zip(nu, T)])
        x = np.empty(3 * self.N)
        x[0::3], x[1::3], x[2::3] = np.log(p), y[1::4], y[2::4]
        return x

    def to_result(self, y, t, stats, label=""):
        nu, T, u = np.exp(y[0::4]), np.exp(y[1::4]), y[2::4]
        cell = np.empty((self.N, K.NDIAG_CELL))
        face = np.empty((self.N + 1, K.NDIAG_FACE))
        top = np.empty(4)
        K.column_terms(nu, T, u, self.dm, self.prm, cell, face, top)
        # base: pressure from the z-momentum of the lowest half cell
        p_base = cell[0, K.PCELL] + self.prm[K.COS] * 0.5 * self.dm[0]
        prof, h, delta = self.profiles(nu, T, u, cell, face, top, (nu[0], T[0], p_base))
        p_h = top[K.TOP_PH]
        st = dict(cells=self.N, t=float(t), steps=stats.steps, rejected_steps=stats.rejected,
                  newton_iterations=stats.newton_iterations, wall_time=stats.wall_time,
                  mass=float(np.sum(nu * cell[:, K.DZ])), steady_residual=self.steady_residual(y))
        theta_deg = math.degrees(math.atan2(self.prm[K.SIN], self.prm[K.COS]))
        return SteadyResult(**prof, delta=delta, h=h, p_h=float(p_h), M=self.M,
                            theta_deg=theta_deg, W=self.case.W,
                            converged=bool(st["steady_residual"] < self.case.numerics.tolerance),
                            stats=st, label=label)


def run_physical(case: Case, t_end: float, cells: int | None = None, start=None,
                 options: TimeOptions | None = None, progress=None, observer=None):
    """March the unsteady balances from ``start`` (a SteadyResult, or None for the loose
    packing) to t_end.  Returns (final result, problem, final state)."""
    problem = TransientProblem.for_case(case, cells)
    y0 = problem.loose_packing() if start is None else problem.from_profile(start)
    opts = options or TimeOptions()
    y, t, _, stats = bdf2(problem, y0, 0.0, t_end, opts, observer=observer, progress=progress)
    return problem.to_result(y, t, stats, label=case.name), problem, y
