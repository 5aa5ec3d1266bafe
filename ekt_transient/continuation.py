"""Pseudo-arclength continuation of steady branches (Keller), on the banded steady
Jacobian with one bordering row and column.

A branch of the steady discrete equations R(x, lam) = 0 is followed in one parameter lam
(the inclination in degrees, or M, or W) from a converged state.  Each step predicts along
the unit tangent (dx/ds, dlam/ds) and corrects with Newton on the bordered system

    [ R_x      R_lam ] [dx  ]     [ R                                ]
    [ t_x^T    t_lam ] [dlam] = - [ t . (x - x_pred) + t_lam (lam - lam_pred) ]

solved by a sparse LU of the band plus the border (well posed at folds, where R_x alone
is singular), equilibrated first (rows, then columns, scaled by their largest entry: a
deep cold bed puts derivatives 1e-30 apart in one matrix).  A bordered matrix that is
still singular is a branch point (R_x singular in two directions, or the arclength row in
the span of the others): the corrector treats it as a failed step, and the tangent there
is the null vector of (R_x R_lam) closest to the previous one (a dense SVD), the point
recorded in ``Branch.singular``.  Folds are where dlam/ds changes sign.  The norm that defines arclength
weights each unknown by a fixed scale, so that lam and the profiles count alike.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from scipy.sparse import csc_matrix
from scipy.sparse.linalg import splu


def band_to_csc(ab: np.ndarray, bands: tuple[int, int], border_col: np.ndarray,
                border_row: np.ndarray, corner: float) -> csc_matrix:
    """The (n+1) x (n+1) bordered matrix from LAPACK band storage ``ab`` (bands (l, u)),
    the last column ``border_col`` (n), the last row ``border_row`` (n) and ``corner``."""
    l, u = bands
    n = ab.shape[1]
    rows, cols, vals = [], [], []
    for k in range(l + u + 1):
        offset = u - k                      # ab[k, j] = A[j - offset, j]
        j = np.arange(max(0, offset), min(n, n + offset))
        i = j - offset
        rows.append(i)
        cols.append(j)
        vals.append(ab[k, j])
    rows += [np.arange(n), np.full(n, n), np.array([n])]
    cols += [np.full(n, n), np.arange(n), np.array([n])]
    vals += [border_col, border_row, np.array([corner])]
    return csc_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                      shape=(n + 1, n + 1))


class SingularSystem(ArithmeticError):
    """The bordered matrix is singular even after equilibration (a branch point)."""


class EquilibratedLU:
    """The sparse LU of ``D_r A D_c`` (``D_r`` the inverse of each row's largest entry,
    then ``D_c`` of each column's), solving ``A x = b`` as ``x = D_c (D_r A D_c)^-1 D_r b``.
    Raises SingularSystem when that matrix is singular."""

    def __init__(self, A: csc_matrix):
        A = csc_matrix(A, copy=True)
        A.sum_duplicates()
        n = A.shape[0]
        cols = np.repeat(np.arange(n), np.diff(A.indptr))
        mag = np.abs(A.data)
        row = np.zeros(n)
        np.maximum.at(row, A.indices, mag)
        self.r = 1.0 / np.where(row > 0.0, row, 1.0)
        mag *= self.r[A.indices]
        col = np.zeros(n)
        np.maximum.at(col, cols, mag)
        self.c = 1.0 / np.where(col > 0.0, col, 1.0)
        A.data *= self.r[A.indices] * self.c[cols]
        try:
            # in band order with a threshold on the diagonal pivot: the factors keep the
            # band's profile (left to itself, SuperLU pivots on the border row and fills
            # the matrix, 4-5x the entries and ~40x the time at N = 200)
            self.lu = splu(A, permc_spec="NATURAL", diag_pivot_thresh=0.1)
        except RuntimeError as exc:          # "Factor is exactly singular"
            raise SingularSystem(str(exc)) from None

    def solve(self, b: np.ndarray) -> np.ndarray:
        return self.c * self.lu.solve(self.r * b)


@dataclass
class BranchPoint:
    lam: float
    x: np.ndarray
    dlam_ds: float
    newton: int = 0


@dataclass
class Branch:
    points: list = field(default_factory=list)
    folds: list = field(default_factory=list)     # lam at each fold (dlam/ds = 0)
    turns: list = field(default_factory=list)     # index of each point where lam turns
    singular: list = field(default_factory=list)  # lam where the bordered matrix was singular
    stopped: str = ""                             # why the trace ended


class ContinuationProblem(Protocol):
    """What :class:`ArclengthSystem` needs of a problem R(x, lam) = 0, as pacopy takes it:
    ``residual(x, lam) -> (R, scale)``, ``jacobian(x, lam, R) -> ab`` in LAPACK band
    storage with ``bands`` (l, u); optionally ``df_dlambda(x, lam) -> dR/dlam`` (else a
    forward difference) and ``admissible(x, lam)`` (may refuse a corrected state)."""
    bands: tuple[int, int]

    def residual(self, x: np.ndarray, lam: float) -> tuple[np.ndarray, np.ndarray]: ...

    def jacobian(self, x: np.ndarray, lam: float, R: np.ndarray) -> np.ndarray: ...


class ArclengthSystem:
    """The bordered Newton machinery for R(x, lam) = 0 (see the module docstring) of a
    :class:`ContinuationProblem`; ``x_scale`` the typical size of each unknown (the
    arclength metric).  dR/dlam is the problem's ``df_dlambda`` where it has one (as
    pacopy takes it), else a forward difference with step ``lam_step``."""

    def __init__(self, problem: ContinuationProblem, x_scale, tol=1e-8, newton_max=12,
                 lam_step=1e-4):
        self.problem = problem
        self.residual, self.jacobian, self.bands = problem.residual, problem.jacobian, problem.bands
        self.parameter_derivative = getattr(problem, "df_dlambda", None)
        self.weight = 1.0 / (np.asarray(x_scale, dtype=float) * math.sqrt(len(x_scale)))
        self.admissible = getattr(problem, "admissible", None) or (lambda x, lam: True)
        self.tol, self.newton_max, self.lam_step = tol, newton_max, lam_step
        self.singular_at: list[float] = []     # lam where a tangent met a singular matrix

    def _bordered(self, x, lam, row, corner):
        R, scale = self.residual(x, lam)
        ab = self.jacobian(x, lam, R)
        if self.parameter_derivative is not None:
            R_lam = self.parameter_derivative(x, lam)
        else:
            R_lam = (self.residual(x, lam + self.lam_step)[0] - R) / self.lam_step
        return R, scale, EquilibratedLU(band_to_csc(ab, self.bands, R_lam, row, corner))

    def null_tangent(self, x, lam, previous=None):
        """The tangent where the bordered matrix is singular: the right singular vector of
        (R_x R_lam) (dense SVD) with the smallest singular value; at a branch point, of
        the two smallest the combination closest to ``previous``.  Returns ((t_x, t_lam),
        rank deficiency seen)."""
        R, _ = self.residual(x, lam)
        ab = self.jacobian(x, lam, R)
        R_lam = (self.parameter_derivative(x, lam) if self.parameter_derivative is not None
                 else (self.residual(x, lam + self.lam_step)[0] - R) / self.lam_step)
        n = x.size
        A = band_to_csc(ab, self.bands, R_lam, np.zeros(n), 0.0).toarray()[:n, :]
        # in the arclength metric: unknowns scaled by their weights
        scale = np.concatenate([1.0 / self.weight, [1.0]])
        A = A * scale[None, :]
        A /= np.maximum(np.max(np.abs(A), axis=1, keepdims=True), 1e-300)
        _, sv, vt = np.linalg.svd(A)
        null = vt[-2:] if sv[-1] < 1e-8 * sv[0] else vt[-1:]
        if previous is not None and len(null) > 1:
            ref = np.concatenate([previous[0] * self.weight, [previous[1]]])
            v = null.T @ (null @ ref)
        else:
            v = null[-1]
        v = v / np.linalg.norm(v)
        if previous is not None and np.dot(v, np.concatenate([previous[0] * self.weight,
                                                            [previous[1]]])) < 0:
            v = -v
        return (v[:n] * scale[:n], float(v[n])), len(null)

    def tangent(self, x, lam, previous=None, towards=None):
        """Unit tangent (t_x, t_lam); oriented along ``previous``, or towards increasing
        (``towards`` > 0) or decreasing lam at the start."""
        n = x.size
        if previous is None:
            row, corner = np.zeros(n), 1.0
        else:
            row, corner = previous[0] * self.weight ** 2, previous[1]
        try:
            *_, lu = self._bordered(x, lam, row, corner)
        except SingularSystem:
            t, _ = self.null_tangent(x, lam, previous)
            if previous is None and towards is not None and towards * t[1] < 0:
                t = (-t[0], -t[1])
            self.singular_at.append(lam)
            return t
        rhs = np.zeros(n + 1)
        rhs[n] = 1.0
        sol = lu.solve(rhs)
        t_x, t_lam = sol[:n], sol[n]
        norm = math.sqrt(float(np.sum((t_x * self.weight) ** 2)) + t_lam ** 2)
        t_x, t_lam = t_x / norm, t_lam / norm
        if previous is None and towards is not None and towards * t_lam < 0:
            t_x, t_lam = -t_x, -t_lam
        return t_x, t_lam

    def correct(self, x, lam, t, ds, fix_lam=False):
        """Newton on the bordered system from the predictor x + ds t_x, lam + ds t_lam.
        With ``fix_lam`` the border holds lam at the predictor's (the last step, landing
        on the end of the range: the arclength corrector would move lam off it).
        Returns (x, lam, iterations) or None."""
        t_x, t_lam = t
        x_pred, lam_pred = x + ds * t_x, lam + ds * t_lam
        xc, lc = x_pred.copy(), lam_pred
        n = x.size
        w2 = self.weight ** 2
        border_x, border_lam = (np.zeros_like(t_x), 1.0) if fix_lam else (t_x * w2, t_lam)
        for it in range(self.newton_max):
            try:
                R, scale, lu = self._bordered(xc, lc, border_x, border_lam)
            except SingularSystem:
                return None
            if not np.all(np.isfinite(R)):
                return None
            g = float(np.sum(border_x * (xc - x_pred)) + border_lam * (lc - lam_pred))
            if (float(np.max(np.abs(R) / np.maximum(scale, 1e-300))) < self.tol
                    and abs(g) < 1e-10):
                return (xc, lc, it) if self.admissible(xc, lc) else None
            try:
                delta = lu.solve(-np.concatenate([R, [g]]))
            except RuntimeError:
                return None
            if not np.all(np.isfinite(delta)):
                return None
            # damp steps that would change ln p, ln T by more than 1
            big = float(np.max(np.abs(delta[:n] * self.weight * math.sqrt(n))))
            alpha = min(1.0, 1.0 / big) if big > 0 else 1.0
            xc, lc = xc + alpha * delta[:n], lc + alpha * delta[n]
        return None

    def refine_fold(self, point, t, ds, t_next, iterations=30, tol=1e-10):
        """lam at the fold between ``point`` (tangent t) and the point ``ds`` further on
        (tangent t_next): regula falsi (Illinois) on s for dlam/ds(s) = 0, each s a
        corrected state."""
        s0, f0, s1, f1 = 0.0, t[1], ds, t_next[1]
        lam_fold = point.lam
        side = 0
        for _ in range(iterations):
            s = s1 - f1 * (s1 - s0) / (f1 - f0) if f1 != f0 else 0.5 * (s0 + s1)
            res = self.correct(point.x, point.lam, t, s)
            if res is None:
                break
            xs, lam_fold, _ = res
            f = self.tangent(xs, lam_fold, previous=t)[1]
            if abs(f) < tol or abs(s1 - s0) < 1e-14:
                break
            if (f > 0) == (f0 > 0):
                s0, f0 = s, f
                if side == -1:          # the same end twice: halve the other (Illinois)
                    f1 *= 0.5
                side = -1
            else:
                s1, f1 = s, f
                if side == 1:
                    f0 *= 0.5
                side = 1
        return lam_fold


@dataclass(frozen=True)
class ArclengthSteps:
    """The steps of :func:`trace_branch`: the first and the smallest and largest arclength
    step, the most points, and the range of lam outside which the trace ends."""
    ds: float = 0.5
    ds_min: float = 1e-4
    ds_max: float = 2.0
    max_points: int = 400
    lam_bounds: tuple[float, float] = (-math.inf, math.inf)


class BranchHooks:
    """What :func:`trace_branch` tells and asks its caller (override any):
    ``on_point(point)`` after each point, ``stop(point)`` ends the trace when true,
    ``fallback(x, lam, direction) -> (x, lam) | None`` is tried where the corrector fails
    at the smallest step (a kink of the discrete equations, e.g. a cell changing regime):
    a step in lam by another method, after which the trace goes on from a fresh tangent."""

    def on_point(self, point: BranchPoint) -> None:
        pass

    def stop(self, point: BranchPoint) -> bool:
        return False

    def fallback(self, x: np.ndarray, lam: float,
                 direction: float) -> tuple[np.ndarray, float] | None:
        return None


def _add(branch: Branch, point: BranchPoint, hooks: BranchHooks) -> None:
    """Append ``point``; where lam turns at the point before it, that is a turn (a fold of
    the traced branch, smooth or at a kink of the discrete equations)."""
    pts = branch.points
    if len(pts) >= 2:
        a, b = pts[-1].lam - pts[-2].lam, point.lam - pts[-1].lam
        if a * b < 0.0:
            branch.turns.append(len(pts) - 1)
    pts.append(point)
    hooks.on_point(point)


def trace_branch(system: ArclengthSystem, x0: np.ndarray, lam0: float, lam_end: float,
                 steps: ArclengthSteps | None = None, hooks: BranchHooks | None = None) -> Branch:
    """Follow R(x, lam) = 0 from the solution (x0, lam0) towards ``lam_end`` by
    pseudo-arclength (it may pass folds and come back).  Stops on reaching ``lam_end``,
    leaving ``steps.lam_bounds``, after ``steps.max_points``, when the step falls below
    ``steps.ds_min`` (the message says where), or when ``hooks.stop(point)`` says so.
    Folds are located to ~1e-8 in lam (:meth:`ArclengthSystem.refine_fold`); every point
    where lam turns (the sequence of points goes down then up, or up then down: a smooth
    fold or one at a kink of the discrete equations, where the tangent jumps instead of
    passing dlam/ds = 0) is in ``Branch.turns`` (its index).  ``hooks.fallback`` steps
    across a kink (:class:`BranchHooks`)."""
    steps = steps or ArclengthSteps()
    hooks = hooks or BranchHooks()
    ds, ds_min, ds_max, max_points, lam_bounds = (steps.ds, steps.ds_min, steps.ds_max,
                                                  steps.max_points, steps.lam_bounds)
    direction = 1.0 if lam_end >= lam0 else -1.0
    branch = Branch()
    t = system.tangent(x0, lam0, towards=direction)
    point = BranchPoint(lam0, x0.copy(), t[1])
    _add(branch, point, hooks)
    while len(branch.points) < max_points:
        lam = point.lam
        if (lam_end - lam) * direction <= 1e-12:
            branch.stopped = "reached the end of the requested range"
            break
        if not lam_bounds[0] <= lam <= lam_bounds[1]:
            branch.stopped = f"left the range {lam_bounds} at lam = {lam:.6g}"
            break
        step = ds
        if t[1] * direction > 0 and abs(t[1]) > 1e-12:   # do not overshoot lam_end
            step = min(ds, abs((lam_end - lam) / t[1]) * (1 + 1e-9))
        res = system.correct(point.x, lam, t, step)
        if res is not None and (lam_end - res[1]) * direction < 0:
            # the corrector moved lam past the end: land on it at fixed lam if it can
            landed = system.correct(point.x, lam, t, abs((lam_end - lam) / t[1]), fix_lam=True)
            res = landed if landed is not None else res
        if res is None:
            ds *= 0.5
            if ds < ds_min:
                jump = hooks.fallback(point.x, lam, 1.0 if t[1] >= 0 else -1.0)
                if jump is None:
                    branch.stopped = f"arclength step below {ds_min:g} at lam = {lam:.6g}"
                    break
                xj, lj = jump
                t = system.tangent(xj, lj, previous=t)
                point = BranchPoint(lj, xj, t[1])
                _add(branch, point, hooks)
                ds = max(10 * ds_min, 0.05)
            continue
        xc, lc, its = res
        t_new = system.tangent(xc, lc, previous=t)
        if t_new[1] * t[1] < 0:
            fold = system.refine_fold(point, t, step, t_new)
            if not any(abs(fold - f) < 1e-6 * max(1.0, abs(f)) for f in branch.folds):
                branch.folds.append(fold)
        t = t_new
        point = BranchPoint(lc, xc, t_new[1], newton=its)
        _add(branch, point, hooks)
        if hooks.stop(point):
            branch.stopped = "stopped by the caller"
            break
        ds = min(ds_max, ds * (1.5 if its <= 4 else 1.0))
    else:
        branch.stopped = f"{max_points} points"
    branch.singular = list(system.singular_at)
    return branch
