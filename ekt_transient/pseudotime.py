"""Implicit pseudo-time relaxation (Psi-tc) with Newton solves, generic over a problem:
:class:`~ekt_transient.pseudotime.PseudoTimeProblem` is the contract (``typing.Protocol``)
it relies on, the linear algebra included (the problem's ``factor`` hook,
:mod:`ekt_transient.linalg`); :class:`~ekt_transient.errors.ConvergenceError` is
what both steppers raise (physical time: :mod:`ekt_transient.bdf2`).

The pseudo-time system  d * dx/dtau = R(x)  has the steady state R = 0 whatever positive
masses d are chosen, so the masses are the per-equation pseudo-time scaling.  Each step is
one linearised backward-Euler step (d/dtau - J) dx = R; the step dtau grows by switched
evolution relaxation (dtau ~ 1 / ``|R|``) and is cut when a step fails.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from ._numba import jit
from .errors import ConvergenceError, StallError  # noqa: F401  (re-exported)
from .linalg import Factors


class PseudoTimeProblem(Protocol):
    """What :func:`pseudo_time` needs of a steady problem."""

    row_groups: np.ndarray    # equation index of every row (for the step-control norm)

    def residual_and_jacobian(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, Any]:
        """(R, scale, J) in one call: the steady residual, a magnitude per row, and the
        Jacobian as :meth:`jacobian` gives it; R is NaN for a state outside the problem's
        domain."""

    def jacobian(self, x: np.ndarray, R: np.ndarray) -> Any:
        """dR/dx, in whatever format the problem's :meth:`factor` takes (the column: LAPACK
        band storage; a sparse problem: a scipy.sparse matrix)."""

    def factor(self, J: Any, c: float, d: np.ndarray, w: np.ndarray | None = None,
               reuse: Any = None) -> Factors:
        """Factors (``linalg.Factors``) of diag(w) (diag(d) + c J), w = 1 when None;
        ``reuse``, factors an earlier call returned, may lend its storage."""

    def mass(self, x: np.ndarray) -> np.ndarray:
        """Pseudo-time mass per row (0 for constraints)."""

    def limit(self, x: np.ndarray, dx: np.ndarray, cap: float) -> np.ndarray:
        """The update, scaled down where it exceeds ``cap`` in its bounded components."""

    def admissible(self, x: np.ndarray) -> bool:
        """Whether a trial state may be accepted."""

    def describe(self, row: int) -> tuple[str, int]:
        """(equation name, cell index) of a row."""

    def per_equation(self, scaled: np.ndarray) -> dict:
        """Largest scaled residual of each equation."""


@dataclass
class PseudoTimeOptions:
    tolerance: float = 1e-8          # max |R| / scale over all rows
    dtau0: float = 0.1               # first pseudo-step from a fresh start (the loose packing:
                                     # 1e-3 spends ~20 steps climbing to it)
    dtau_refined: float = 1.0        # first step after grid refinement (grid sequencing)
    dtau_max: float = 1e30
    growth: float = 4.0              # max growth of dtau per step
    min_growth: float = 1.3          # growth per accepted step while |R| is not rising
    line_search: int = 4             # step halvings tried when |R| does not fall
    dtau_trust: float = 10.0         # below this a step that raises |R| is still accepted
    max_steps: int = 5000
    max_cuts: int = 25               # consecutive failed steps before giving up
    stall_steps: int = 0             # give up (StallError) after this many steps without a
                                     # new best residual by stall_factor; 0: never
    stall_factor: float = 0.5
    max_update: float = 1.0          # cap on |d ln nu|, |d ln T| per step


@dataclass
class PseudoTimeStats:
    steps: int = 0
    rejected: int = 0
    newton_iterations: int = 0
    wall_time: float = 0.0
    residual: float = math.inf
    history: list = field(default_factory=list)
    regime_trials: int = 0           # cells moved across a regime kink (routes.relax)


@jit
def scaled_norms(R, scale, groups, floor=1e-3):
    """(max local relative residual, step-control norm).

    The local one, ``|R_i|`` / (sum of the magnitudes of the terms of row i), is the
    convergence test.  It saturates at ~1 while the state is far from steady (rows whose
    terms are all tiny, deep in the cold bed, are as loud as any), so the step control
    uses the RMS of R_i / max(scale_i, floor * mean scale of that equation); ``groups``
    gives the equation of every row.  NaN in R gives NaN norms (compiled: a step costs
    ~50 us of numpy calls otherwise)."""
    n = R.shape[0]
    ngroups = 0
    for i in range(n):
        ngroups = max(ngroups, groups[i] + 1)
    sums = np.zeros(ngroups)
    counts = np.zeros(ngroups)
    for i in range(n):
        sums[groups[i]] += scale[i]
        counts[groups[i]] += 1.0
    biggest = 0.0
    total = 0.0
    for i in range(n):
        local = abs(R[i]) / max(scale[i], 1e-300)
        if local > biggest or local != local:
            biggest = local
        weight = max(scale[i], floor * sums[groups[i]] / counts[groups[i]] + 1e-300)
        total += (R[i] / weight) ** 2
    return biggest, np.sqrt(total / n)


def worst_report(problem, R, scale, x):
    scaled = np.abs(R) / np.maximum(scale, 1e-300)
    scaled = np.where(np.isfinite(scaled), scaled, np.inf)
    row = int(np.argmax(scaled))
    equation, cell = problem.describe(row)
    per_equation = problem.per_equation(scaled)
    return dict(row=row, equation=equation, cell=cell, scaled=float(scaled[row]),
                per_equation=per_equation, state=x.copy())


def pseudo_time(problem: PseudoTimeProblem, x0, options: PseudoTimeOptions, progress=None):
    """March  d dx/dtau = R(x)  to R = 0.  Returns (x, stats); raises ConvergenceError."""
    start = time.perf_counter()
    stats = PseudoTimeStats()
    x = x0.copy()
    groups = problem.row_groups
    # the residual and the exact Jacobian come in one call (jacobian.py), here and for the
    # line-search trials: the accepted trial's Jacobian is the next iteration's, one
    # residual evaluation less per iteration (the iterates are the same)
    ab_next: np.ndarray | None
    R, scale, ab_next = problem.residual_and_jacobian(x)
    rmax, rnorm = scaled_norms(R, scale, groups)
    if not np.isfinite(rnorm):
        raise ConvergenceError("initial state has a non-finite residual", worst_report(problem, R, scale, x))
    dtau = options.dtau0
    tau = 0.0
    cuts = 0
    best, best_step = rmax, 0
    while rmax > options.tolerance:
        if options.stall_steps and stats.steps - best_step > options.stall_steps:
            rep = worst_report(problem, R, scale, x)
            raise StallError(
                f"stalled: residual {rmax:.3g} not below {best:.3g} x {options.stall_factor:g} in"
                f" {options.stall_steps} pseudo-steps (tau = {tau:.3g}), worst in"
                f" {rep['equation']} at cell {rep['cell']}", dict(rep, residual=rmax))
        if stats.steps >= options.max_steps:
            rep = worst_report(problem, R, scale, x)
            raise ConvergenceError(
                f"no steady state after {stats.steps} pseudo-steps (tau = {tau:.3g}): residual "
                f"{rmax:.3g} > {options.tolerance:g}, worst in {rep['equation']} at cell {rep['cell']}",
                rep)
        ab = problem.jacobian(x, R) if ab_next is None else ab_next
        ab_next = None
        # (mass / dtau - J) dx = R, the rows equilibrated by their scales (in the same
        # pass as the factorisation): in a deep cold bed the energy rows' terms are ~1e-30
        # while the same columns (ln T) carry ~1e17 in the x-momentum rows, and unscaled
        # pivoting would lose the energy equation in round-off
        weight = 1.0 / np.maximum(scale, 1e-300)
        lu = problem.factor(ab, -1.0, problem.mass(x) / dtau, weight)
        dx = lu.solve(R * weight) if lu.ok else None
        ok = dx is not None and bool(np.all(np.isfinite(dx)))
        if ok:
            assert dx is not None
            dx = problem.limit(x, dx, options.max_update)
            # backtracking on the global norm: at kinks of the closures (regime switch,
            # L = max(1, ...)) a full Newton step can cycle
            alpha = 1.0
            full: tuple | None = None
            for _ in range(options.line_search + 1):
                x_new = x + alpha * dx
                # the trial's Jacobian comes with its residual (one fused call) and is
                # reused by the next step when the trial is accepted
                R_new, scale_new, ab_new = problem.residual_and_jacobian(x_new)
                rmax_new, rnorm_new = scaled_norms(R_new, scale_new, groups)
                ok = bool(np.isfinite(rnorm_new)) and problem.admissible(x_new)
                if full is None:
                    full = (ok, x_new, R_new, scale_new, rmax_new, rnorm_new, ab_new)
                if ok and rnorm_new < (1.0 - 1e-4 * alpha) * rnorm:
                    break
                alpha *= 0.5
            else:
                # no decrease: the full step is still a faithful pseudo-time step while
                # dtau is small (the residual may rise on the way), otherwise cut dtau
                assert full is not None      # the loop ran at least once
                ok, x_new, R_new, scale_new, rmax_new, rnorm_new, ab_new = full
                ok = ok and dtau < options.dtau_trust
        stats.newton_iterations += 1
        if not ok:
            stats.rejected += 1
            cuts += 1
            dtau *= 0.25
            if cuts > options.max_cuts:
                rep = worst_report(problem, R, scale, x)
                raise ConvergenceError(
                    f"step failed {cuts} times at tau = {tau:.3g} (dtau = {dtau:.3g}): residual "
                    f"{rmax:.3g}, worst in {rep['equation']} at cell {rep['cell']}", rep)
            continue
        cuts = 0
        tau += dtau
        ratio = rnorm / max(rnorm_new, 1e-300)
        # SER, with a floor on the growth while the residual does not rise much: far from
        # the steady state the residual stays O(1) for a long (pseudo-)time
        factor = min(options.growth, max(options.min_growth if ratio > 0.7 else 0.5, ratio))
        dtau = min(options.dtau_max, dtau * factor)
        x, R, scale, rmax, rnorm = x_new, R_new, scale_new, rmax_new, rnorm_new
        ab_next = ab_new
        stats.steps += 1
        stats.history.append((tau, dtau, rmax))
        if rmax < options.stall_factor * best:
            best, best_step = rmax, stats.steps
        if progress is not None:
            progress(stats.steps, tau, dtau, rmax, rnorm)
    stats.residual = rmax
    stats.wall_time = time.perf_counter() - start
    return x, stats


# ----------------------------------------------------------------- physical time
