"""Implicit pseudo-time continuation (Psi-tc) with banded Newton solves, generic over the
residual.

A *problem* supplies::

    residual(x)        -> (R, scale)   steady residual and a magnitude per row
    jacobian(x, R)     -> ab           dR/dx in LAPACK band storage, bands (l, u)
    bands              -> (l, u)
    mass(x)            -> d            pseudo-time mass per row (0 for constraints)
    describe(row)      -> (equation name, cell index)

The pseudo-time system  d * dx/dtau = R(x)  has the steady state R = 0 whatever positive
masses d are chosen, so the masses are the per-equation pseudo-time scaling.  Each step is
one linearised backward-Euler step (d/dtau - J) dx = R; the step dtau grows by switched
evolution relaxation (dtau ~ 1 / |R|) and is cut when a step fails.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
from scipy.linalg import solve_banded


class ConvergenceError(RuntimeError):
    """The solver gave up; the message says when, where and why."""

    def __init__(self, message: str, report: dict | None = None):
        super().__init__(message)
        self.report = report or {}


@dataclass
class ContinuationOptions:
    tolerance: float = 1e-8          # max |R| / scale over all rows
    dtau0: float = 1e-3
    dtau_refined: float = 1.0        # first step after grid refinement (grid sequencing)
    dtau_max: float = 1e30
    growth: float = 4.0              # max growth of dtau per step
    min_growth: float = 1.3          # growth per accepted step while |R| is not rising
    line_search: int = 4             # step halvings tried when |R| does not fall
    dtau_trust: float = 1.0          # below this a step that raises |R| is still accepted
    max_steps: int = 5000
    max_cuts: int = 25               # consecutive failed steps before giving up
    max_update: float = 1.0          # cap on |d ln nu|, |d ln T| per step


@dataclass
class ContinuationStats:
    steps: int = 0
    rejected: int = 0
    newton_iterations: int = 0
    wall_time: float = 0.0
    residual: float = math.inf
    history: list = field(default_factory=list)


def scaled_norms(R, scale, nvar=3, floor=1e-3):
    """(max local relative residual, step-control norm).

    The local one, |R_i| / (sum of the magnitudes of the terms of row i), is the
    convergence test.  It saturates at ~1 while the state is far from steady (rows whose
    terms are all tiny, deep in the cold bed, are as loud as any), so the step control
    uses the RMS of R_i / max(scale_i, floor * mean scale of that equation)."""
    scaled = np.abs(R) / np.maximum(scale, 1e-300)
    total = np.empty_like(R)
    for k in range(nvar):
        total[k::nvar] = np.maximum(scale[k::nvar], floor * float(np.mean(scale[k::nvar])) + 1e-300)
    return float(np.max(scaled)), float(np.sqrt(np.mean((R / total) ** 2)))


def worst_report(problem, R, scale, x):
    scaled = np.abs(R) / np.maximum(scale, 1e-300)
    scaled = np.where(np.isfinite(scaled), scaled, np.inf)
    row = int(np.argmax(scaled))
    equation, cell = problem.describe(row)
    per_equation = problem.per_equation(scaled)
    return dict(row=row, equation=equation, cell=cell, scaled=float(scaled[row]),
                per_equation=per_equation, state=x.copy())


def pseudo_transient(problem, x0, options: ContinuationOptions, progress=None):
    """March  d dx/dtau = R(x)  to R = 0.  Returns (x, stats); raises ConvergenceError."""
    start = time.perf_counter()
    stats = ContinuationStats()
    x = x0.copy()
    R, scale = problem.residual(x)
    rmax, rnorm = scaled_norms(R, scale)
    if not np.isfinite(rnorm):
        raise ConvergenceError("initial state has a non-finite residual", worst_report(problem, R, scale, x))
    dtau = options.dtau0
    tau = 0.0
    cuts = 0
    l, u = problem.bands
    while rmax > options.tolerance:
        if stats.steps >= options.max_steps:
            rep = worst_report(problem, R, scale, x)
            raise ConvergenceError(
                f"no steady state after {stats.steps} pseudo-steps (tau = {tau:.3g}): residual "
                f"{rmax:.3g} > {options.tolerance:g}, worst in {rep['equation']} at cell {rep['cell']}",
                rep)
        ab = problem.jacobian(x, R)
        d = problem.mass(x)
        ab = -ab
        ab[u, :] += d / dtau
        try:
            dx = solve_banded((l, u), ab, R, check_finite=False)
        except (np.linalg.LinAlgError, ValueError):
            dx = None
        ok = dx is not None and np.all(np.isfinite(dx))
        if ok:
            dx = problem.limit(x, dx, options.max_update)
            # backtracking on the global norm: at kinks of the closures (regime switch,
            # L = max(1, ...)) a full Newton step can cycle
            alpha = 1.0
            full = None
            for _ in range(options.line_search + 1):
                x_new = x + alpha * dx
                R_new, scale_new = problem.residual(x_new)
                rmax_new, rnorm_new = scaled_norms(R_new, scale_new)
                ok = bool(np.isfinite(rnorm_new)) and problem.admissible(x_new)
                if full is None:
                    full = (ok, x_new, R_new, scale_new, rmax_new, rnorm_new)
                if ok and rnorm_new < (1.0 - 1e-4 * alpha) * rnorm:
                    break
                alpha *= 0.5
            else:
                # no decrease: the full step is still a faithful pseudo-time step while
                # dtau is small (the residual may rise on the way), otherwise cut dtau
                ok, x_new, R_new, scale_new, rmax_new, rnorm_new = full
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
        stats.steps += 1
        stats.history.append((tau, dtau, rmax))
        if progress is not None:
            progress(stats.steps, tau, dtau, rmax, rnorm)
    stats.residual = rmax
    stats.wall_time = time.perf_counter() - start
    return x, stats
