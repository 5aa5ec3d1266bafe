"""The steady problem: the column's steady residual, its Jacobian and diagnostics, the
loose packing it is released from, and the grids it is solved on.

case -> column (graded mass cells) -> SteadyProblem (kernels) -> routes.SteadySolve
(pseudo-time relaxation and the other routes to a steady state) -> Profile (io contract).
:func:`~ekt_transient.routes.solve_steady` is the public entry point.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from . import jacobian, kernels
from .case import Case
from .column import STEADY, Column, pack, unpack
from .problem import ColumnProblem
from .results import Profile

T_FLOOR = 1e-250   # deep cold beds reach T ~ 1e-30 and below (T falls e-fold per ~1.4 d)
LN_T_FLOOR = math.log(T_FLOOR)
# relative step of the central difference in a parameter: its truncation and round-off
# errors balance near eps^(1/3)
DERIVATIVE_STEP = float(np.finfo(float).eps) ** (1.0 / 3.0)


class Diagnostics(NamedTuple):
    """The residual and the diagnostics of ``kernels.column_terms`` at one state: per cell
    (columns ``kernels.CELL_DIAGNOSTICS``), per face (``kernels.FACE_DIAGNOSTICS``) and of
    the top (``kernels.TOP_DIAGNOSTICS``), with named access to what the solvers read."""

    R: np.ndarray
    scale: np.ndarray
    cell: np.ndarray
    face: np.ndarray
    top: np.ndarray

    @property
    def nu(self) -> np.ndarray:
        """Volume fraction per cell."""
        return self.cell[:, kernels.NUCELL]

    @property
    def top_T_h(self) -> float:
        return float(self.top[kernels.TOP_TH])

    @property
    def top_nu_h(self) -> float:
        """nu_h as the kernels report it (NaN for the fixed-load top:
        ``ColumnProblem.top_point`` gives it)."""
        return float(self.top[kernels.TOP_NUH])

    @property
    def top_p_h(self) -> float:
        return float(self.top[kernels.TOP_PH])

    @property
    def top_u_h(self) -> float:
        return float(self.top[kernels.TOP_UH])


class SteadyProblem(ColumnProblem):
    """The steady column residual with the quasi-static z-momentum."""

    layout = STEADY
    bands = STEADY.bands

    def __init__(self, case: Case, column: Column, temperature_lag: float = 1.0):
        super().__init__(case, column)
        self.row_groups = np.concatenate([np.tile(np.arange(STEADY.n), self.N),
                                          STEADY.n + np.arange(len(STEADY.extras))])
        # per-equation pseudo-time scaling (any positive value leaves the steady state alone)
        self.temperature_lag = temperature_lag

    @classmethod
    def for_case(cls, case: Case, cells: int, temperature_lag: float = 100.0) -> SteadyProblem:
        """The problem of ``case`` on its graded column of ``cells`` mass cells (the grid
        ``ekt steady`` uses)."""
        return cls(case, Column.graded(case.M, cells, case.numerics.grading,
                                       math.cos(case.theta)), temperature_lag=temperature_lag)

    def with_mass(self, M: float) -> SteadyProblem:
        """The problem of hold-up ``M`` on the graded column of as many cells
        (:meth:`for_case`), with this problem's kernel parameters."""
        case = self.case.with_control(M=float(M))
        fresh = SteadyProblem.for_case(case, self.N, self.temperature_lag)
        fresh.prm[:] = self.prm
        fresh._theta_deg = self._theta_deg
        return fresh

    def energy_budget(self, x) -> dict[str, float]:
        """The energy budget of the state x (:meth:`~ekt_transient.problem.ColumnProblem.budget`)."""
        d = self.diagnostics(x)
        return self.budget(unpack(x)[2], d.cell, d.face, d.top)

    @staticmethod
    def state_from_profile(profile: Profile) -> np.ndarray:
        """The state vector of a steady profile on this problem's column (its interior
        points p, T, u and the top point's T_h): exactly the state the solver ended at.
        The inverse of ``to_result`` (static: the map needs no more of the problem);
        a profile of another grid is carried over by :func:`prolong_profile`."""
        return pack(profile.p[1:-1], profile.T[1:-1], profile.u[1:-1], float(profile.T[-1]))

    def residual(self, x):
        """(R, scale).  A trial state outside the closures' domain
        (kernels.steady_state_in_domain, e.g. T underflowing to 0) gives R = NaN: the
        stepper sees a non-finite residual and cuts the step."""
        return self._evaluate(x, self.dm, self.mc, self.M, self.prm)

    def _evaluate(self, x, dm, mc, M, prm):
        n = STEADY.size(self.N)
        R = np.empty(n)
        scale = np.empty(n)
        cell_diag = np.empty((self.N, kernels.NDIAG_CELL))
        face_diag = np.empty((self.N + 1, kernels.NDIAG_FACE))
        top = np.empty(kernels.NTOP)
        kernels.evaluate(x, dm, mc, M, prm, R, scale, cell_diag, face_diag, top)
        return R, scale

    def parameter_derivative(self, x, name: str) -> np.ndarray:
        """dR/d(name) at the state x, for the control parameter ``name`` ("theta" per
        degree, "W", or "M" on the graded column of :meth:`for_case`): a central
        difference of the residual in the parameter (R is smooth in it away from the
        regime switches), evaluated on copies, so that the problem is not changed."""
        value = self.parameter(name)
        step = DERIVATIVE_STEP * max(1.0, abs(value))
        lo, hi = value - step, value + step
        return (self._residual_at(x, name, hi) - self._residual_at(x, name, lo)) / (hi - lo)

    def _residual_at(self, x, name, value):
        """R at x with the parameter ``name`` at ``value`` (nothing else changed)."""
        prm, dm, mc, M = self.prm.copy(), self.dm, self.mc, self.M
        if name == "theta":
            kernels.set_inclination(prm, value)
        elif name == "W":
            prm[kernels.WALL] = value
        else:
            column = Column.graded(value, self.N, self.case.numerics.grading,
                                   math.cos(self.case.theta))
            dm, mc, M = column.dm, column.centres, column.M
        return self._evaluate(x, dm, mc, M, prm)[0]

    def diagnostics(self, x) -> Diagnostics:
        """:class:`Diagnostics` (R, scale, cell, face, top), as :meth:`residual` computes
        them, from the fused residual and Jacobian call (its Jacobian dropped), so that a
        relaxation compiles that one call: ``kernels.evaluate`` would be a second compiled
        copy of the column's terms (~1 s of a cold start); ~0.2 ms more per call at
        N = 200."""
        return Diagnostics(*self._residual_and_jacobian(x)[:5])

    def jacobian(self, x, R):
        """dR/dx in band storage with ``bands``: exact, from :meth:`residual_and_jacobian`
        (``R`` is not needed; ``kernels.steady_jacobian_fd`` is the finite-difference
        oracle of tests/test_jacobian.py)."""
        return self.residual_and_jacobian(x)[2]

    def residual_and_jacobian(self, x):
        """(R, scale, ab): the residual and its scale, bit-identical to :meth:`residual`,
        and the exact banded Jacobian, from one fused call
        (``jacobian.steady_residual_jacobian``); R = NaN (ab = 0) outside the domain."""
        R, scale, *_, ab = self._residual_and_jacobian(x)
        return R, scale, ab

    def _residual_and_jacobian(self, x):
        """(R, scale, cell, face, top, ab) from ``jacobian.steady_residual_jacobian``."""
        n = x.size
        R, scale = np.empty(n), np.empty(n)
        cell_diag = np.empty((self.N, kernels.NDIAG_CELL))
        face_diag = np.empty((self.N + 1, kernels.NDIAG_FACE))
        top = np.empty(kernels.NTOP)
        l, u = self.bands
        ab = np.empty((l + u + 1, n))
        jacobian.steady_residual_jacobian(x, self.dm, self.mc, self.M, self.prm, R, scale,
                                          cell_diag, face_diag, top, ab)
        return R, scale, cell_diag, face_diag, top, ab

    def mass(self, x):
        """Pseudo-time mass per row: 0 for the constraints (z-momentum, top condition)."""
        d = np.zeros(x.size)
        T = np.exp(STEADY.view(x, "ln_T"))
        STEADY.view(d, "ln_T")[:] = 1.5 * self.dm * T * self.temperature_lag
        STEADY.view(d, "u")[:] = self.dm
        return d

    def limit(self, x, dx, cap):
        """Keep ln p and ln T steps bounded (positivity is by construction)."""
        biggest = max(np.max(np.abs(STEADY.view(dx, "ln_p"))),
                      np.max(np.abs(STEADY.view(dx, "ln_T"))),
                      abs(float(STEADY.view(dx, "ln_T_h")[0])))
        if biggest > cap:
            dx = dx * (cap / biggest)
        return dx

    def admissible(self, x):
        """T within (T_FLOOR, 1e6) in every cell, and a collisional top: nu_h < nu_c by the
        top condition (3.12) (a top at nu_c is where the flowing branch ends)."""
        ln_T = STEADY.view(x, "ln_T")
        if not (np.max(ln_T) < kernels.LN_T_MAX and np.min(ln_T) > LN_T_FLOOR):
            return False
        return self.collisional_top(float(STEADY.view(x, "ln_T_h")[0]))

    def describe(self, row):
        return STEADY.describe(row, self.N)

    def per_equation(self, scaled):
        cells = STEADY.n * self.N
        out = {name: float(np.max(scaled[k:cells:STEADY.n]))
               for k, name in enumerate(STEADY.equations)}
        out.update({name: float(scaled[cells + k])
                    for k, name in enumerate(STEADY.extra_equations)})
        return out

    # ------------------------------------------------------------------ states
    def loose_packing(self):
        """Released at rest: u = 0, T = T0 and, since the z-momentum is quasi-static here,
        nu already in hydrostatic balance with T0 (nu0 sets the start of `ekt run`)."""
        T0 = self.case.initial.temperature
        nu_h, p_h = kernels.top_state(T0, self.prm)
        p = p_h + self.prm[kernels.COS] * (self.M - self.mc)
        T, u = np.full(self.N, T0), np.zeros(self.N)
        return pack(p, T, u, self.top_temperature(self.volume_fractions(p, T), T))

    def volume_fractions(self, p, T):
        """nu per cell from the equation of state."""
        return np.array([kernels.nu_of_pressure(a, b, self.prm) for a, b in zip(p, T)])

    def to_result(self, x, converged, stats, label="", route="relaxation") -> Profile:
        d = self.diagnostics(x)
        cell, face, top = d.cell, d.face, d.top
        _, T, u, _ = unpack(x)
        p_h = top[kernels.TOP_PH]
        p_base = p_h + self.prm[kernels.COS] * self.M
        # base values: zero flux => T' = 0 to second order; nu from the equation of state
        base = (kernels.nu_of_pressure(p_base, T[0], self.prm), T[0], p_base)
        prof, h, delta = self.profiles(cell[:, kernels.NUCELL], T, u, cell, face, top, base)
        st = dict(cells=self.N, steps=stats.steps, newton_iterations=stats.newton_iterations,
                  rejected_steps=stats.rejected, wall_time=stats.wall_time,
                  residual=stats.residual)
        return self.make_profile(prof, h, delta, p_h, converged, st, solver="steady",
                                 route=route, label=label)


def coarse_levels(N: int, coarsest: int = 100) -> list[int]:
    """Grid sequence ending at N: halve while the next level still has >= coarsest/2
    cells, e.g. 1600 -> [100, 200, 400, 800, 1600]; N <= coarsest -> [N]."""
    levels = [N]
    while levels[-1] > coarsest and levels[-1] // 2 >= 10:
        levels.append(levels[-1] // 2)
    return levels[::-1]


def prolong(problem_coarse: SteadyProblem, x_coarse, problem_fine: SteadyProblem):
    """Interpolate a coarse steady state onto a finer column of the same case, in the
    mass coordinate (ln T and u linearly; p hydrostatic from the coarse top load)."""
    _, T_c, u_c, T_h = unpack(x_coarse)
    d = problem_coarse.diagnostics(x_coarse)
    m_c = np.concatenate([[0.0], problem_coarse.mc, [problem_coarse.M]])
    lnT = np.interp(problem_fine.mc, m_c, np.log(np.concatenate([[T_c[0]], T_c, [d.top_T_h]])))
    u = np.interp(problem_fine.mc, m_c, np.concatenate([[0.0], u_c, [d.top_u_h]]))
    p = d.top_p_h + problem_fine.prm[kernels.COS] * (problem_fine.M - problem_fine.mc)
    return pack(p, np.exp(lnT), u, T_h)


def prolong_profile(profile: Profile, problem: SteadyProblem):
    """A start for ``problem`` from a neighbouring steady profile (any N, nearby M, theta
    or W): ln T and u interpolated in the mass coordinate, p hydrostatic from the
    profile's top load at the problem's slope, T_h carried over."""
    lnT = np.interp(problem.mc, profile.m, np.log(profile.T))
    u = np.interp(problem.mc, profile.m, profile.u)
    p = profile.p_h + problem.prm[kernels.COS] * (problem.M - problem.mc)
    return pack(p, np.exp(lnT), u, float(profile.T[-1]))
