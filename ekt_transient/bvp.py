"""The paper's steady two-region boundary-value problem on scipy's ``solve_bvp``.

Bed 0 <= z <= delta and collisional flow delta <= z <= h are each mapped onto xi in
[0, 1] (z = delta xi and z = delta + (h - delta) xi); delta and h are unknown parameters.
Per region the unknowns are (nu, s, u, q = Q / T, ln T, m): scaling Q by T and solving for
ln T keeps the cold bed (T ~ 1e-9) resolved in relative terms.

Conditions (14 = 12 + 2 parameters): base u = Q = m = 0; top (3.12)-(3.15); the
collisional region starts at nu = nu_c - eps_i; and at the interface

* ``interface="pressure"`` (default, the consistent form of docs/model.md): p, s, u, Q, T, m
  continuous, so the bed starts a little below nu_c and hydrostatics holds exactly;
* ``interface="volume_fraction"`` (the paper's literal statement): nu, s, u, Q, T, m
  continuous, which leaves a pressure jump at delta (stat ``pressure_jump`` = bed side
  minus collisional side).

The default initial guess is the pseudo-time steady state for the same case.
"""
from __future__ import annotations

import math
import time
from typing import Any

import numpy as np
from scipy.integrate import solve_bvp

from . import closures as cl
from ._numba import jit, subroutine
from ._typing import Progress
from .case import Case, dump_toml
from .errors import BVPError, ConvergenceError  # noqa: F401  (re-exported)
from .kernels import (
    AEL,
    BASE,
    BDISS,
    BSLIP,
    COS,
    CS,
    CW,
    EPS,
    KJ,
    KN,
    MU,
    MUWC,
    NUC,
    SIN,
    WALL,
    WLAW,
    E,
    make_params,
)
from .results import Profile
from .routes import solve_steady

NV = 6
NU, S, U, QT, LNT, MASS = range(NV)


@jit
def rhs_coll(Y, prm, out):
    """d/dz of (nu, s, u, Q/T, ln T, m) in the collisional flow, (3.4)-(3.11)."""
    e, eps, kn, nu_c = prm[E], prm[EPS], prm[KN], prm[NUC]
    sin_t, cos_t = prm[SIN], prm[COS]
    for j in range(Y.shape[1]):
        nu = min(Y[NU, j], nu_c - 1e-15)
        s = Y[S, j]
        u = Y[U, j]
        T = math.exp(Y[LNT, j])
        w = math.sqrt(T)
        Q = Y[QT, j] * T
        G = cl.G_of(nu, nu_c)
        Gn = cl.G_nu(nu, nu_c)
        D = cl.D_of(G, w, kn)
        f1 = cl.f1_of(nu, G, e)
        f2 = cl.f2_of(nu, G, e)
        f3 = cl.f3_of(nu, G, eps)
        f4 = cl.f4_of(nu, G, e)
        f5 = cl.f5_of(nu, G, Gn, e)
        pT = cl.dp_dT_coll(nu, T, e, kn, nu_c)
        pnu = cl.dp_dnu_coll(nu, T, e, kn, nu_c)
        dnu = (pT * D * Q - f4 * w * nu * cos_t) / (pnu * f4 * w - pT * f5 * w * T)
        du = s * D / (f2 * w)
        L = cl.L_of(nu, G, du, w, e, eps)
        dQ = s * du - f3 * w * T / (L * D)
        dw = -Q * D / (2.0 * f4 * T) - f5 * w * dnu / (2.0 * f4)
        dlnT = 2.0 * dw / w
        out[NU, j] = dnu
        out[S, j] = -nu * sin_t + 2.0 * wall_mu(u, w, prm) * f1 * T / D / prm[WALL]
        out[U, j] = du
        out[QT, j] = dQ / T - Y[QT, j] * dlnT
        out[LNT, j] = dlnT
        out[MASS, j] = nu


@jit
def rhs_bed(Y, prm, out):
    """d/dz of (nu, s, u, Q/T, ln T, m) in the erodible bed, (3.17)-(3.22)."""
    e, eps, kn, nu_c, a_el = prm[E], prm[EPS], prm[KN], prm[NUC], prm[AEL]
    sin_t, cos_t = prm[SIN], prm[COS]
    Minf = cl.Mcond_inf(e)
    Jinf = cl.J_inf(e)
    Lc = cl.L_c(nu_c, eps)
    sq = math.sqrt(kn)
    for j in range(Y.shape[1]):
        nu = Y[NU, j]
        s = Y[S, j]
        u = Y[U, j]
        T = math.exp(Y[LNT, j])
        w = math.sqrt(T)
        q = Y[QT, j]
        Q = q * T
        pb = cl.p_bed(nu, T, e, kn, nu_c, a_el)
        dnu = ((cl.SQRT_PI * (1.0 + e) * Q / (4.0 * Minf * w) - nu * cos_t)
               / ((5.0 / 6.0) * (1.0 + e) * sq * w + a_el * kn))
        dQ = -5.0 * (1.0 - eps * eps) * nu * sq * T / (cl.SQRT_PI * Lc)
        dw = -3.0 * cl.SQRT_PI * Q / (10.0 * nu * Minf * sq * w)
        dlnT = 2.0 * dw / w
        out[NU, j] = dnu
        out[S, j] = -nu * sin_t + 2.0 * wall_mu(u, w, prm) * pb / prm[WALL]
        out[U, j] = 5.0 * cl.SQRT_PI * (1.0 + e) * s * w / (4.0 * Jinf * pb)
        out[QT, j] = dQ / T - q * dlnT
        out[LNT, j] = dlnT
        out[MASS, j] = nu


@subroutine
def wall_mu(u, w, prm):
    """mu_w of the case's law (the BVP's own copy of kernels.wall_mu: the rule in _numba)."""
    return cl.wall_friction_law(u, w, prm[WLAW], prm[MU], prm[CW], prm[KJ], prm[MUWC])[0]


def singular_gap(T, prm):
    """nu_c - nu_s(T): how far below nu_c the (3.4) denominator changes sign at T."""
    return prm[NUC] - cl.singular_volume_fraction(T, prm[KN], prm[NUC], prm[CS])


@jit
def in_domain(Y):
    """Explicit domain check of a solve_bvp trial: T a positive normal number (ln T above
    -700) and nu nonzero, so that no closure divides by zero.  (NaN entries propagate as
    NaN and fail the trial on their own.)"""
    for j in range(Y.shape[1]):
        for off in (0, NV):
            if Y[off + LNT, j] < -700.0 or Y[off + NU, j] == 0.0:
                return False
    return True


class TwoRegionBVP:
    """``eps_i`` fixes nu_c - nu at the start of the collisional region; by default it is
    ``eps_factor`` times the singular gap at the interface temperature (a nonlinear
    condition), i.e. just outside the near-singular layer wherever that lies."""

    def __init__(self, case: Case, eps_i: float | None = None, interface: str = "pressure",
                 eps_factor: float = 2.0):
        if interface not in ("pressure", "volume_fraction"):
            raise ValueError(f"interface = {interface!r}; use 'pressure' or 'volume_fraction'")
        if eps_i is None and not eps_factor > 1.0:
            raise ValueError(f"eps_factor = {eps_factor} must exceed 1 (outside the singular layer)")
        self.case = case
        self.eps_i = eps_i
        self.eps_factor = eps_factor
        self.interface = interface
        self.prm = make_params(case.material, case.theta, case.W, model=case.model)
        self.nu_c = case.material.critical_volume_fraction

    def fun(self, xi, Y, params):
        delta, h = params
        out = np.empty_like(Y)
        if not in_domain(np.ascontiguousarray(Y)):
            out[:] = np.nan     # a Newton trial outside the closures' domain: it fails
            return out
        bed, coll = Y[:NV], Y[NV:]
        rhs_bed(np.ascontiguousarray(bed), self.prm, out[:NV])
        rhs_coll(np.ascontiguousarray(coll), self.prm, out[NV:])
        out[:NV] *= delta
        out[NV:] *= (h - delta)
        return out

    def p_bed(self, y):
        T = math.exp(y[LNT])
        return cl.p_bed(y[NU], T, *self._bed_args())

    def _bed_args(self):
        m = self.case.material
        return (m.restitution_normal, m.stiffness, self.nu_c, m.elastic_coefficient)

    def p_coll(self, y):
        m = self.case.material
        return cl.p_coll(y[NU], math.exp(y[LNT]), m.restitution_normal, m.stiffness, self.nu_c)

    def bc(self, ya, yb, params):
        th = self.case.theta
        base, bed_top = ya[:NV], yb[:NV]
        coll_bottom, top = ya[NV:], yb[NV:]
        T_h = math.exp(top[LNT])
        if self.case.model.top == "mean_free_path":
            p_h = self.p_coll(top)
            top_row = 3.0 * T_h - math.sqrt(2.0) / (12.0 * top[NU])            # (3.12)
        else:                                   # the fixed load (docs/model.md 10.3)
            p_h = self.case.model.top_load
            top_row = (self.p_coll(top) - p_h) / p_h
        res = self.base_conditions(base) + [
            top_row,
            top[S] - p_h * math.tan(th),                                       # (3.13)
            top[QT] * T_h + p_h * math.sqrt(T_h) * math.tan(th) ** 2,          # (3.14)
            top[MASS] - self.case.M,                                           # (3.15)
            (coll_bottom[NU] - (self.nu_c - self.gap(coll_bottom))) / self.gap(coll_bottom),  # nu_delta
        ]
        if self.interface == "pressure":
            scale = max(abs(self.p_coll(coll_bottom)), 1e-12)
            res.append((self.p_bed(bed_top) - self.p_coll(coll_bottom)) / scale)
        else:
            res.append(bed_top[NU] - coll_bottom[NU])
        for k in (S, U, QT, LNT, MASS):
            res.append(bed_top[k] - coll_bottom[k])
        return np.array(res)

    def base_conditions(self, base):
        """u = 0, Q = 0 (the paper's (3.23)-(3.24)), or the bumpy base: S = a N u / w and
        Q = S u - b N w with N the rate-dependent part of the pressure (as the column's
        ``kernels.bumpy_base``); m = 0 (3.25)."""
        if self.prm[BASE] == 0.0:
            return [base[U], base[QT], base[MASS]]
        T = math.exp(base[LNT])
        w = math.sqrt(T)
        m = self.case.material
        N_b = self.p_bed(base) - cl.p_elastic(base[NU], m.stiffness, self.nu_c, m.elastic_coefficient)
        return [(base[S] - self.prm[BSLIP] * N_b * base[U] / w) / max(abs(base[S]), 1e-12),
                (base[QT] * T - (base[S] * base[U] - self.prm[BDISS] * N_b * w))
                / max(abs(base[S] * base[U]) + self.prm[BDISS] * N_b * w, 1e-300),
                base[MASS]]

    def gap(self, y):
        """nu_c - nu_delta imposed at the start of the collisional region."""
        if self.eps_i is not None:
            return self.eps_i
        return self.eps_factor * singular_gap(math.exp(y[LNT]), self.prm)

    # ------------------------------------------------------------ guess and result
    def guess_from(self, result: Profile, nodes: int = 400):
        """Map a steady profile (any solver, any N) onto the two regions."""
        delta, h = float(result.delta), float(result.h)
        if not math.isfinite(delta) or delta <= 0:
            raise BVPError("the guess has no bed (delta absent): the two-region BVP needs one")
        xi = np.linspace(0.0, 1.0, nodes)
        xi = 0.5 * (1 - np.cos(np.pi * xi))  # cluster nodes at the base, interface and top
        z_bed, z_coll = delta * xi, delta + (h - delta) * xi
        Y = np.empty((2 * NV, nodes))
        for region, z in ((0, z_bed), (1, z_coll)):
            off = region * NV
            Y[off + NU] = np.interp(z, result.z, result.nu)
            Y[off + S] = np.interp(z, result.z, result.s)
            Y[off + U] = np.interp(z, result.z, result.u)
            T = np.exp(np.interp(z, result.z, np.log(result.T)))
            Y[off + QT] = np.interp(z, result.z, result.Q) / T
            Y[off + LNT] = np.log(T)
            Y[off + MASS] = np.interp(z, result.z, result.m)
        gap = self.gap(Y[NV:, 0])
        Y[NV + NU] = np.minimum(Y[NV + NU], self.nu_c - gap)
        Y[NV + NU, 0] = self.nu_c - gap
        if self.prm[BASE] == 0.0:
            Y[U, 0] = 0.0
            Y[QT, 0] = 0.0
        Y[MASS, 0] = 0.0
        return xi, Y, np.array([delta, h])

    def to_result(self, sol, wall_time, label=""):
        delta, h = sol.p
        xi = sol.x
        bed, coll = sol.y[:NV], sol.y[NV:]
        # both sides of the interface are kept: two nodes at z = delta
        z = np.concatenate([delta * xi, delta + (h - delta) * xi])
        Y = np.concatenate([bed, coll], axis=1)
        T = np.exp(Y[LNT])
        m = self.case.material
        nb = len(xi)
        p = np.array([cl.p_bed(Y[NU, j], T[j], m.restitution_normal, m.stiffness, self.nu_c,
                               m.elastic_coefficient) if j < nb else
                      cl.p_coll(Y[NU, j], T[j], m.restitution_normal, m.stiffness, self.nu_c)
                      for j in range(len(z))])
        return Profile(z=z, nu=Y[NU], u=Y[U], T=T, p=p, s=Y[S], Q=Y[QT] * T, m=Y[MASS],
                       delta=float(delta), h=float(h), p_h=float(p[-1]), M=self.case.M,
                       theta_deg=self.case.theta_deg, W=self.case.W,
                       converged=bool(sol.success), case_toml=dump_toml(self.case),
                       solver="bvp", route=f"solve_bvp, interface {self.interface}",
                       stats=dict(nodes=int(len(xi)), wall_time=wall_time,
                                       eps_i=float(self.gap(coll[:, 0])),
                                       eps_factor=float(self.eps_factor if self.eps_i is None else math.nan),
                                       interface=self.interface,
                                       max_rms_residual=float(np.max(sol.rms_residuals)),
                                       pressure_jump=float(self.p_bed(bed[:, -1])
                                                           - self.p_coll(coll[:, 0]))),
                            label=label or f"{self.case.name} (BVP)")


START_TOL = 1e-6   # what a pseudo-time guess is good for in one solve


def solve_bvp_case(case: Case, guess: Profile | None = None, eps_i: float | None = None,
                   interface: str = "pressure", tol: float = 1e-6, max_nodes: int = 200000,
                   guess_cells: int = 400, eps_factor: float = 2.0) -> Profile:
    """Solve the two-region BVP (3.4)-(3.22) with scipy's ``solve_bvp``.

    Parameters
    ----------
    case : Case
        The case.
    guess : Profile, optional
        Initial guess, any profile with a bed (default: ``ekt steady`` at ``guess_cells``).
    eps_i : float, optional
        nu_c - nu where the collisional region starts (default ``eps_factor`` times the
        singular gap at the interface temperature).
    interface : {"pressure", "volume_fraction"}
        Continuity of p (consistent, default) or of nu (the paper's literal statement).
    tol, max_nodes : float, int
        ``solve_bvp``'s tolerance and node budget.
    guess_cells : int
        N of the default pseudo-time guess.
    eps_factor : float
        Multiple (> 1) of the singular gap.

    Returns
    -------
    Profile
        Both sides of the interface are kept (two nodes at z = delta); ``solver = "bvp"``.

    Raises
    ------
    BVPError
        solve_bvp did not converge, or its iterates overflowed (a guess far from a steady
        state of the case: the message says which).
    """
    start = time.perf_counter()
    problem = TwoRegionBVP(case, eps_i=eps_i, interface=interface, eps_factor=eps_factor)
    if guess is None:
        guess = solve_steady(case, cells=guess_cells)
    elif int(guess.stats.get("cells", guess_cells)) < guess_cells:
        # a coarse seed can fail where the default one converges (the fixed-load top
        # from N = 50 at (25, 30 deg, 30)): the default is tried before giving up
        try:
            # (a small node budget: the paper's cases need ~2000 nodes, a failing
            # refinement runs to the budget)
            return _solve_from(problem, case, guess, tol, min(max_nodes, COARSE_NODES), start)
        except BVPError as coarse:
            if "overflowed" in str(coarse):
                raise        # another case's state, not a coarse one: said as such
            note = (f"the given guess (N = {int(guess.stats['cells'])}) did not converge"
                    f" ({coarse}); seeded from ekt steady at N = {guess_cells}")
            result = _solve_from(problem, case, solve_steady(case, cells=guess_cells), tol,
                                 max_nodes, start)
            result.stats["reseeded"] = note
            return result
    return _solve_from(problem, case, guess, tol, max_nodes, start)


#: the node budget of a coarse seed's attempt before the default seed is tried
COARSE_NODES = 20000


def _solve_from(problem: TwoRegionBVP, case: Case, guess: Profile, tol: float,
                max_nodes: int, start: float) -> Profile:
    """solve_bvp_case's solve from one guess (BVPError when it fails)."""
    xi, Y, params = problem.guess_from(guess)
    # a tolerance tighter than the guess deserves is reached in two solves: first to
    # START_TOL from the guess, then to tol from that solution and its mesh
    for stage_tol in sorted({max(tol, START_TOL), tol}, reverse=True):
        try:
            sol = solve_bvp(problem.fun, problem.bc, xi, Y, p=params, tol=stage_tol,
                            max_nodes=max_nodes)
        except (ValueError, FloatingPointError, np.linalg.LinAlgError) as exc:
            raise BVPError(f"solve_bvp failed for {case.name}: {exc}") from None
        except (OverflowError, ZeroDivisionError) as exc:
            # Newton's iterates left the closures' range (e^(ln T) past the largest float)
            raise BVPError(f"solve_bvp failed for {case.name}: its iterates overflowed ({exc}:"
                           " T past 1e308): the guess is too far from a steady state of this"
                           " case (a swelling or unsteady column, or another case's state);"
                           " seed it with the steady state of this case (ekt steady)") from None
        if not sol.success:
            raise BVPError(f"solve_bvp did not converge for {case.name} at tol {stage_tol:g}: "
                           f"{sol.message} (max rms residual {np.max(sol.rms_residuals):.2e}, "
                           f"{len(sol.x)} nodes)")
        xi, Y, params = sol.x, sol.y, sol.p
    return problem.to_result(sol, time.perf_counter() - start)


def solve_bvp_stepped(case: Case, step_deg: float = 1.0, max_raise_deg: float = 12.0,
                      guess_cells: int = 400, progress: Progress | None = None,
                      **kw: Any) -> Profile:
    """The BVP where the pseudo-time guess alone does not converge: find the nearest steeper
    slope (up to ``max_raise_deg``) at which ``ekt steady`` converges with a bed, solve the
    BVP there, then step it down to the case's slope in steps of ``step_deg``, each
    solve seeded by the last.  Raises BVPError with the reason when that fails too.
    ``progress`` (``progress.Progress.pseudo``) follows the pseudo-time guesses."""

    theta0 = case.theta_deg
    try:
        guess = solve_steady(case, cells=guess_cells, progress=progress)
    except ConvergenceError as exc:
        reason = f"the pseudo-time relaxation did not converge: {exc}"
    else:
        if not math.isfinite(guess.delta):
            raise BVPError(f"{case.name}: the steady state has no erodible bed (h = {guess.h:.2f});"
                           " the two-region BVP does not apply")
        try:
            return solve_bvp_case(case, guess=guess, **kw)
        except BVPError as exc:
            reason = str(exc)
    start = None
    raise_deg = step_deg
    while raise_deg <= max_raise_deg + 1e-9:
        steeper = case.with_control(theta=min(theta0 + raise_deg, 89.0))
        try:
            guess = solve_steady(steeper, cells=guess_cells, progress=progress)
            if math.isfinite(guess.delta):
                start = (raise_deg, solve_bvp_case(steeper, guess=guess, **kw))
                break
        except (BVPError, ConvergenceError):
            pass
        raise_deg += step_deg
    if start is None:
        raise BVPError(f"{case.name}: no converged start within {max_raise_deg:g} deg above "
                       f"theta = {theta0:g} ({reason})")
    raise_deg, result = start
    while raise_deg > 1e-9:
        raise_deg = max(0.0, raise_deg - step_deg)
        here = case.with_control(theta=theta0 + raise_deg)
        try:
            result = solve_bvp_case(here, guess=result, **kw)
        except BVPError as exc:
            raise BVPError(f"{case.name}: stepping in theta stopped at "
                           f"{theta0 + raise_deg:g} deg: {exc}") from None
    result.stats["stepped_from_deg"] = theta0 + start[0]
    return result
