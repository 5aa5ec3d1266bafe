"""Steady states by pseudo-time relaxation of the column from a loose packing.

case -> column (graded mass cells) -> SteadyProblem (kernels) -> pseudo_transient (stepper)
-> Profile (io contract).
"""
from __future__ import annotations

import math
import time
from dataclasses import replace

import numpy as np

from . import kernels
from .case import Case
from .column import STEADY, Column, pack, unpack
from .io import Profile
from .problem import ColumnProblem
from .stepper import ContinuationOptions, ConvergenceError, pseudo_transient


class SteadyProblem(ColumnProblem):
    """The steady column residual with the quasi-static z-momentum."""

    layout = STEADY
    bands = STEADY.bands

    def __init__(self, case: Case, column: Column, temperature_lag: float = 1.0):
        super().__init__(case, column)
        # per-equation pseudo-time scaling (any positive value leaves the steady state alone)
        self.temperature_lag = temperature_lag

    def residual(self, x):
        R, scale, *_ = self.diagnostics(x)
        return R, scale

    def diagnostics(self, x):
        """(R, scale, cell, face, top).  A trial state outside the closures' domain
        (kernels.steady_state_in_domain, e.g. T underflowing to 0) gives R = NaN: the
        stepper sees a non-finite residual and cuts the step."""
        n = STEADY.n * self.N
        R = np.empty(n)
        scale = np.empty(n)
        cell_diag = np.empty((self.N, kernels.NDIAG_CELL))
        face_diag = np.empty((self.N + 1, kernels.NDIAG_FACE))
        top = np.empty(kernels.NTOP)
        kernels.evaluate(x, self.dm, self.mc, self.M, self.prm, R, scale, cell_diag, face_diag,
                         top)
        return R, scale, cell_diag, face_diag, top

    def jacobian(self, x, R):
        l, u = self.bands
        ab = np.empty((l + u + 1, x.size))
        kernels.steady_jacobian_fd(x, self.dm, self.mc, self.M, self.prm, R, ab)
        return ab

    def mass(self, x):
        d = np.zeros(x.size)
        T = np.exp(STEADY.view(x, "ln_T"))
        STEADY.view(d, "ln_T")[:] = 1.5 * self.dm * T * self.temperature_lag
        STEADY.view(d, "u")[:] = self.dm
        return d

    def limit(self, x, dx, cap):
        """Keep ln p and ln T steps bounded (positivity is by construction)."""
        logs = np.abs(np.concatenate([STEADY.view(dx, "ln_p"), STEADY.view(dx, "ln_T")]))
        biggest = logs.max() if logs.size else 0.0
        if biggest > cap:
            dx = dx * (cap / biggest)
        return dx

    def admissible(self, x):
        T = np.exp(STEADY.view(x, "ln_T"))
        return bool(np.all(T < 1e6) and np.all(T > 1e-30))

    def describe(self, row):
        return STEADY.describe(row)

    def per_equation(self, scaled):
        return {name: float(np.max(scaled[k::STEADY.n])) for k, name in enumerate(STEADY.equations)}

    # ------------------------------------------------------------------ states
    def loose_packing(self):
        """Released at rest: u = 0, T = T0 and, since the z-momentum is quasi-static here,
        nu already in hydrostatic balance with T0 (nu0 sets the start of `ekt run`)."""
        T0 = self.case.initial.temperature
        nu_h, p_h = kernels.top_state(T0, self.prm)
        p = p_h + math.cos(self.case.theta) * (self.M - self.mc)
        return pack(p, np.full(self.N, T0), np.zeros(self.N))

    def to_result(self, x, converged, stats, label="", route="relaxation") -> Profile:
        R, scale, cell, face, top = self.diagnostics(x)
        _, T, u = unpack(x)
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
    _, T_c, u_c = unpack(x_coarse)
    *_, top = problem_coarse.diagnostics(x_coarse)
    m_c = np.concatenate([[0.0], problem_coarse.mc, [problem_coarse.M]])
    lnT = np.interp(problem_fine.mc, m_c, np.log(np.concatenate([[T_c[0]], T_c, [top[kernels.TOP_TH]]])))
    u = np.interp(problem_fine.mc, m_c, np.concatenate([[0.0], u_c, [top[kernels.TOP_UH]]]))
    p = top[kernels.TOP_PH] + math.cos(problem_fine.case.theta) * (problem_fine.M - problem_fine.mc)
    return pack(p, np.exp(lnT), u)


def accumulate(total, stats):
    """Add a later relaxation's statistics to the run's."""
    total.steps += stats.steps
    total.rejected += stats.rejected
    total.newton_iterations += stats.newton_iterations
    total.residual = stats.residual
    total.history.extend(stats.history)


def top_bed_cell(problem: SteadyProblem, x) -> int | None:
    """Index of the highest cell on the bed side (nu >= nu_c), None without a bed."""
    nu = problem.diagnostics(x)[2][:, kernels.NUCELL]
    bed = np.nonzero(nu >= problem.prm[kernels.NUC])[0]
    return int(bed[-1]) if bed.size else None


def deposition_branch(problem: SteadyProblem, x, options, stats, max_moves: int = 3):
    """Of the discrete steady states that differ by the regime of the top bed cell, the
    lower one.

    Where the bed surface falls in the upper part of a cell, the discrete equations have
    two steady states one cell apart (docs/model.md, near-singular layer): that cell in the bed,
    or on the collisional side just above it.  A bed built by deposition (the DEM
    preparation, `ekt run --protocol dem`) settles into the lower one, erosion into the
    upper.  So the top bed cell is tried on the collisional side (its T raised until
    p = 0.99 p_sat): if the relaxation stays there, the lower state is kept; otherwise it
    returns to the same state and nothing changes."""
    prm = problem.prm
    # saturated pressure p_sat(T) = P(nu_c, T), proportional to T^1/2
    p_sat_1 = kernels.cell_pressure(prm[kernels.NUC], 1.0, prm)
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
                 deposition: bool = True) -> Profile:
    """Relax the loose packing of ``case`` to its flowing steady state.

    Parameters
    ----------
    case : Case
        The case (a slope schedule: its final angle).
    cells : int, optional
        Number of mass cells N (default ``case.numerics.cells``).
    progress : callable, optional
        Called after every pseudo-step, e.g. ``progress.Progress(...).pseudo``.
    options : stepper.ContinuationOptions, optional
        Step control (default: the case's tolerance and max_steps).
    temperature_lag : float
        Pseudo-time mass of the energy equation relative to the momentum equations: T is
        relaxed this much more slowly, so shear builds up before the column cools (the
        steady state does not depend on it).
    sequencing : bool
        Relax on a coarse column (<= 100 cells) first and carry the state up through
        columns of doubling N, each relaxed again: the same equations, a close start.
    deposition : bool
        Where the discrete equations have two steady states one cell apart, return the
        lower one (:func:`deposition_branch`): the one the DEM protocol of ``ekt run``
        ends at.

    Returns
    -------
    Profile
        Converged profiles, headline numbers and statistics (``solver = "steady"``).

    Raises
    ------
    stepper.ConvergenceError
        The relaxation did not converge; the message says where and why.
    """
    N = cells or case.numerics.cells
    opts = options or ContinuationOptions(tolerance=case.numerics.tolerance,
                                          max_steps=case.numerics.max_steps)
    levels = coarse_levels(N) if sequencing else [N]
    total = None
    problem = x = None
    start = time.perf_counter()
    for n in levels:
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
