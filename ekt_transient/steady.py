"""Steady states by pseudo-time relaxation of the column from a loose packing.

case -> column (graded mass cells) -> SteadyProblem (kernels) -> pseudo_transient (stepper)
-> SteadyResult (io contract).
"""
from __future__ import annotations

import math
import time
from dataclasses import replace

import numpy as np

from . import kernels as K
from .case import Case
from .column import EQUATION_NAMES, NVAR, Column, pack, unpack
from .io import SteadyResult
from .stepper import ContinuationOptions, ConvergenceError, pseudo_transient


class ColumnProblem:
    """What every problem on the column holds: the case, the mass grid and the kernels'
    parameter vector."""

    def __init__(self, case: Case, column: Column):
        self.case = case
        self.column = column
        self.prm = K.make_params(case.material, case.theta, case.W)
        self.dm = column.dm
        self.mc = column.centres
        self.M = column.M
        self.N = column.cells

    def profiles(self, nu, T, u, cell, face, top, base):
        """The result contract's profiles (base, cell centres, top) from the cell states and
        the diagnostics of ``kernels.column_terms``; ``base`` = (nu, T, p) at z = 0.
        Returns (profiles, h, delta)."""
        dz = cell[:, K.DZ]
        z_faces = np.concatenate([[0.0], np.cumsum(dz)])
        h = float(z_faces[-1])
        T_h, nu_h, p_h, u_h = top
        nu_base, T_base, p_base = base
        s_face, Q_face = face[:, K.SFACE], face[:, K.QFACE]
        centre = lambda f: np.concatenate([[f[0]], 0.5 * (f[1:] + f[:-1]), [f[-1]]])
        prof = dict(
            z=np.concatenate([[0.0], z_faces[:-1] + 0.5 * dz, [h]]),
            nu=np.concatenate([[nu_base], nu, [nu_h]]),
            u=np.concatenate([[0.0], u, [u_h]]),
            T=np.concatenate([[T_base], T, [T_h]]),
            p=np.concatenate([[p_base], cell[:, K.PCELL], [p_h]]),
            s=centre(s_face),
            Q=centre(Q_face),
            m=np.concatenate([[0.0], self.mc, [self.M]]),
        )
        return prof, h, interface_height(prof["z"], prof["nu"], self.prm[K.NUC])


class SteadyProblem(ColumnProblem):
    """The steady column residual with the quasi-static z-momentum."""

    bands = (5, 5)

    def __init__(self, case: Case, column: Column, temperature_lag: float = 1.0):
        super().__init__(case, column)
        # per-equation pseudo-time scaling (any positive value leaves the steady state alone)
        self.temperature_lag = temperature_lag

    def residual(self, x):
        R, scale, *_ = self.diagnostics(x)
        return R, scale

    def diagnostics(self, x):
        R = np.empty(NVAR * self.N)
        scale = np.empty(NVAR * self.N)
        cell_diag = np.empty((self.N, K.NDIAG_CELL))
        face_diag = np.empty((self.N + 1, K.NDIAG_FACE))
        top = np.empty(4)
        try:
            K.evaluate(x, self.dm, self.mc, self.M, self.prm, R, scale, cell_diag, face_diag, top)
        except ZeroDivisionError:
            # a trial state outside the closures' domain (e.g. T underflowing to 0): the
            # stepper sees a non-finite residual and cuts the step
            R[:] = np.nan
            scale[:] = 1.0
        return R, scale, cell_diag, face_diag, top

    def jacobian(self, x, R):
        ab = np.empty((11, NVAR * self.N))
        K.banded_jacobian(0, x, self.dm, self.mc, self.M, self.prm, R, ab, NVAR)
        return ab

    def mass(self, x):
        d = np.zeros(NVAR * self.N)
        T = np.exp(x[1::3])
        d[1::3] = 1.5 * self.dm * T * self.temperature_lag
        d[2::3] = self.dm
        return d

    def limit(self, x, dx, cap):
        """Keep ln p and ln T steps bounded (positivity is by construction)."""
        logs = np.abs(np.concatenate([dx[0::3], dx[1::3]]))
        biggest = logs.max() if logs.size else 0.0
        if biggest > cap:
            dx = dx * (cap / biggest)
        return dx

    def admissible(self, x):
        T = np.exp(x[1::3])
        return bool(np.all(T < 1e6) and np.all(T > 1e-30))

    def describe(self, row):
        return EQUATION_NAMES[row % NVAR], row // NVAR

    def per_equation(self, scaled):
        return {name: float(np.max(scaled[k::NVAR])) for k, name in enumerate(EQUATION_NAMES)}

    # ------------------------------------------------------------------ states
    def loose_packing(self):
        """Released at rest: u = 0, T = T0 and, since the z-momentum is quasi-static here,
        nu already in hydrostatic balance with T0 (nu0 sets the start of `ekt run`)."""
        T0 = self.case.initial.temperature
        prm = self.prm
        nu_h, p_h = K.top_state(T0, prm)
        p = p_h + math.cos(self.case.theta) * (self.M - self.mc)
        return pack(p, np.full(self.N, T0), np.zeros(self.N))

    def to_result(self, x, converged, stats, label=""):
        R, scale, cell, face, top = self.diagnostics(x)
        _, T, u = unpack(x)
        p_h = top[K.TOP_PH]
        p_base = p_h + math.cos(self.case.theta) * self.M
        # base values: zero flux => T' = 0 to second order; nu from the equation of state
        base = (K.nu_of_pressure(p_base, T[0], self.prm), T[0], p_base)
        prof, h, delta = self.profiles(cell[:, K.NUCELL], T, u, cell, face, top, base)
        st = dict(cells=self.N, steps=stats.steps, newton_iterations=stats.newton_iterations,
                  rejected_steps=stats.rejected, wall_time=stats.wall_time,
                  residual=stats.residual)
        return SteadyResult(**prof, delta=delta, h=h, p_h=float(p_h), M=self.M,
                            theta_deg=self.case.theta_deg, W=self.case.W,
                            converged=bool(converged), stats=st, label=label)


def interface_height(z, nu, nu_c):
    """Height of the bed surface, where nu falls through nu_c (topmost crossing); NaN when
    there is no bed.

    Just above the bed the collisional cells sit within ~1e-6 of nu_c (the near-singular
    layer of MODEL.md), so interpolating nu across the crossing would put the interface on
    a cell centre.  Instead the smooth bed profile is extrapolated linearly from its two
    top cells up to nu_c, clipped to the crossing interval."""
    above = nu >= nu_c
    if not above.any():
        return math.nan
    k = int(np.nonzero(above)[0][-1])
    if k == len(z) - 1:
        return float(z[-1])
    crossing = z[k] + (nu[k] - nu_c) / (nu[k] - nu[k + 1]) * (z[k + 1] - z[k])
    if k >= 1 and above[k - 1] and nu[k - 1] > nu[k]:
        extrapolated = z[k] + (nu[k] - nu_c) * (z[k] - z[k - 1]) / (nu[k - 1] - nu[k])
        return float(min(max(extrapolated, z[k]), z[k + 1]))
    return float(crossing)


def coarse_levels(N: int, coarsest: int = 100) -> list[int]:
    """Grid sequence ending at N: halve while the next level still has >= coarsest/2
    cells, e.g. 1600 -> [100, 200, 400, 800, 1600]; N <= coarsest -> [N]."""
    levels = [N]
    while levels[-1] > coarsest and levels[-1] // 2 >= 10:
        levels.append(levels[-1] // 2)
    return levels[::-1]


def prolong(problem_coarse: "SteadyProblem", x_coarse, problem_fine: "SteadyProblem"):
    """Interpolate a coarse steady state onto a finer column of the same case, in the
    mass coordinate (ln T and u linearly; p hydrostatic from the coarse top load)."""
    _, T_c, u_c = unpack(x_coarse)
    *_, top = problem_coarse.diagnostics(x_coarse)
    m_c = np.concatenate([[0.0], problem_coarse.mc, [problem_coarse.M]])
    lnT = np.interp(problem_fine.mc, m_c, np.log(np.concatenate([[T_c[0]], T_c, [top[K.TOP_TH]]])))
    u = np.interp(problem_fine.mc, m_c, np.concatenate([[0.0], u_c, [top[K.TOP_UH]]]))
    p = top[K.TOP_PH] + math.cos(problem_fine.case.theta) * (problem_fine.M - problem_fine.mc)
    return pack(p, np.exp(lnT), u)


def accumulate(total, stats):
    """Add a later relaxation's statistics to the run's."""
    total.steps += stats.steps
    total.rejected += stats.rejected
    total.newton_iterations += stats.newton_iterations
    total.residual = stats.residual
    total.history.extend(stats.history)


def top_bed_cell(problem: "SteadyProblem", x) -> int | None:
    """Index of the highest cell on the bed side (nu >= nu_c), None without a bed."""
    nu = problem.diagnostics(x)[2][:, K.NUCELL]
    bed = np.nonzero(nu >= problem.prm[K.NUC])[0]
    return int(bed[-1]) if bed.size else None


def deposition_branch(problem: "SteadyProblem", x, options, stats, max_moves: int = 3):
    """Of the discrete steady states that differ by the regime of the top bed cell, the
    lower one.

    Where the bed surface falls in the upper part of a cell, the discrete equations have
    two steady states one cell apart (MODEL.md, near-singular layer): that cell in the bed,
    or on the collisional side just above it.  A bed built by deposition (the DEM
    preparation, `ekt run --protocol dem`) settles into the lower one, erosion into the
    upper.  So the top bed cell is tried on the collisional side (its T raised until
    p = 0.99 p_sat): if the relaxation stays there, the lower state is kept; otherwise it
    returns to the same state and nothing changes."""
    prm = problem.prm
    # saturated pressure p_sat(T) = P(nu_c, T), proportional to T^1/2
    p_sat_1 = K.cell_pressure(prm[K.NUC], 1.0, prm)
    for _ in range(max_moves):
        k = top_bed_cell(problem, x)
        if k is None or k == problem.N - 1:
            return x
        p, T, u = unpack(x)
        T_trial = T.copy()
        T_trial[k] = (p[k] / (0.99 * p_sat_1)) ** 2
        try:
            x_new, st = pseudo_transient(problem, pack(p, T_trial, u),
                                         replace(options, dtau0=options.dtau_refined))
        except ConvergenceError:
            return x
        residual = stats.residual
        accumulate(stats, st)    # the trial's work counts either way
        if top_bed_cell(problem, x_new) != k - 1:
            stats.residual = residual
            return x     # back to the same state (or somewhere else): no fold here
        x = x_new
    return x


def solve_steady(case: Case, cells: int | None = None, progress=None, options=None,
                 temperature_lag: float = 100.0, sequencing: bool = True,
                 deposition: bool = True) -> SteadyResult:
    """Relax the loose packing of ``case`` to its flowing steady state.

    With ``sequencing`` the loose packing is relaxed on a coarse column (<= 100 cells) and
    the steady state is carried up through columns of doubling N, each relaxed again:
    the same steady equations, a start close to their solution.  With ``deposition``,
    where the discrete equations have two steady states one cell apart, the lower one
    (:func:`deposition_branch`) -- the one the DEM protocol of `ekt run` ends at."""
    N = cells or case.numerics.cells
    opts = options or ContinuationOptions(tolerance=case.numerics.tolerance,
                                          max_steps=case.numerics.max_steps)
    levels = coarse_levels(N) if sequencing else [N]
    total = None
    problem = x = None
    start = time.perf_counter()
    for level, n in enumerate(levels):
        column = Column.graded(case.M, n, case.numerics.grading, math.cos(case.theta))
        fine = SteadyProblem(case, column, temperature_lag=temperature_lag)
        if problem is None:
            x0, level_opts = fine.loose_packing(), opts
        else:
            # already close: start with a long pseudo-step
            x0 = prolong(problem, x, fine)
            level_opts = replace(opts, dtau0=opts.dtau_refined)
        x, stats = pseudo_transient(fine, x0, level_opts, progress=progress)
        problem = fine
        if total is None:
            total = stats
        else:
            accumulate(total, stats)
    if deposition:
        x = deposition_branch(problem, x, opts, total)
    total.wall_time = time.perf_counter() - start
    result = problem.to_result(x, True, total, label=case.name)
    result.stats["levels"] = len(levels)
    return result
