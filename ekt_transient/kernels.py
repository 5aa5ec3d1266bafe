"""Residual kernels of the semi-discrete steady column, and their banded Jacobian.

The residual of cell i (mass dm_i, unknowns ln p_i, ln T_i, u_i; nu_i from the equation
of state) has three rows:

* z-momentum, quasi-static: P_{i+1} - P_i + cos(theta) (m_{i+1} - m_i) = 0, and at the top
  P_N - p_h(T_h) - cos(theta) (M - m_N) = 0  (hydrostatics, discretely exact);
* fluctuation energy: -(Q_{i+1/2} - Q_{i-1/2}) + phi_i W_i - Gamma_i dz_i;
* x-momentum:        (s_{i+1/2} - s_{i-1/2}) + dm_i sin(theta) - 2 mu_w p_i dz_i / W.

Closures follow the local state: a cell with nu < nu_c is collisional, otherwise bed; no
interface is imposed.  To keep the residual continuous when a cell changes regime the
sources use the collisional fraction phi_i of the cell (from a linear reconstruction of
nu), and the nu'-part of the collisional energy flux is written as K (ln G)' with
K = f5 w^3 G / (D G_nu), finite at nu_c, and G capped at the singular point G_s(T) of the
near-singular layer (a D-factor constant c_s = (12/5) G_s w / kn^1/2); bed cells sit at the
cap, so the term vanishes between bed cells and is continuous at the switch.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from . import closures as cl

# indices into the parameter vector
E, EPS, KN, NUC, AEL, MU, CW, WALL, SIN, COS, CS, TAN, ETA_N_MAX = range(13)
NPARAM = 13
# diagnostics per cell (DIAG_CELL) and per face (DIAG_FACE)
DZ, PCELL, GAMMA, PROD, PHI, WALLF, NUCELL, ETA = range(8)
NDIAG_CELL = 8
SFACE, QFACE, WORK = range(3)
NDIAG_FACE = 3
TOP_TH, TOP_NUH, TOP_PH, TOP_UH = range(4)


def make_params(material, theta: float, W: float) -> np.ndarray:
    """Parameter vector for the kernels from a :class:`case.Material` and theta, W."""
    prm = np.empty(NPARAM)
    prm[E] = material.restitution_normal
    prm[EPS] = material.effective_restitution
    prm[KN] = material.stiffness
    prm[NUC] = material.critical_volume_fraction
    prm[AEL] = material.elastic_coefficient
    prm[MU] = material.friction
    prm[CW] = material.wall_friction_constant
    prm[WALL] = W
    prm[SIN], prm[COS], prm[TAN] = math.sin(theta), math.cos(theta), math.tan(theta)
    prm[CS] = singular_constant(prm[E], prm[KN], prm[NUC])
    prm[ETA_N_MAX] = 1e300
    return prm


def singular_constant(e, kn, nu_c, T_ref=1e-3):
    """(12/5) G w / kn^1/2 where the (3.4) denominator changes sign (about 61 for the
    paper's material; nearly independent of T, as in MODEL.md)."""
    lo, hi = 1e-14, 1e-2
    if not (cl.nu_slope_denominator(nu_c - lo, T_ref, e, kn, nu_c) < 0.0
            < cl.nu_slope_denominator(nu_c - hi, T_ref, e, kn, nu_c)):
        return 1e300  # no singular layer for this material: no cap
    for _ in range(200):
        mid = math.sqrt(lo * hi)
        if cl.nu_slope_denominator(nu_c - mid, T_ref, e, kn, nu_c) > 0.0:
            hi = mid
        else:
            lo = mid
    G = cl.G_of(nu_c - math.sqrt(lo * hi), nu_c)
    return 2.4 * G * math.sqrt(T_ref) / math.sqrt(kn)


@njit(cache=True)
def cell_pressure(nu, T, prm):
    return cl.pressure(nu, T, prm[E], prm[KN], prm[NUC], prm[AEL])


@njit(cache=True)
def nu_of_pressure(p, T, prm):
    """Invert the equation of state p = P(nu, T) for nu.

    P increases with nu in both regimes and is continuous at nu_c.  In the bed P is linear
    in nu (exact inversion); below, a safeguarded Newton iteration on y = ln(nu/(nu_c-nu)),
    which maps (0, nu_c) onto the real line and tames the steep rise of P near nu_c."""
    e, kn, nu_c, a_el = prm[E], prm[KN], prm[NUC], prm[AEL]
    w = math.sqrt(T)
    A = (5.0 / 6.0) * (1.0 + e) * math.sqrt(kn) * w
    if p >= A * nu_c:                       # at or above the saturated pressure: bed
        return (p + a_el * nu_c * kn) / (A + a_el * kn)
    # collisional: bracket in y and start from the dilute (p = nu T) or dense estimate
    # y <= 30 keeps nu_c - nu >= 5e-14, distinct from nu_c in double precision; closer
    # than that P is within 1e-12 of the saturated pressure anyway
    lo, hi = -40.0, 30.0
    nu = min(p / T, 0.5 * nu_c)
    y = math.log(nu / (nu_c - nu))
    for _ in range(200):
        nu = nu_c / (1.0 + math.exp(-y))
        f = cl.p_coll(nu, T, e, kn, nu_c) - p
        if f > 0.0:
            hi = y
        else:
            lo = y
        dnu_dy = nu * (nu_c - nu) / nu_c
        df = cl.dp_dnu_coll(nu, T, e, kn, nu_c) * dnu_dy
        step = f / df if df > 0.0 else 0.0
        y_new = y - step
        if not (lo < y_new < hi) or df <= 0.0:
            y_new = 0.5 * (lo + hi)
        y_new = min(hi, max(lo, y_new))
        if abs(y_new - y) < 1e-13 * (1.0 + abs(y)):
            y = y_new
            break
        y = y_new
    return nu_c / (1.0 + math.exp(-y))


@njit(cache=True)
def capped_nu(nu, T, prm):
    """min(nu, nu_s(T)): nu_s is where G reaches the singular-point value G_s(T)."""
    nu_c = prm[NUC]
    G_s = prm[CS] * math.sqrt(prm[KN]) / (2.4 * math.sqrt(T))
    # near nu_c, G ~ 2 nu_c / (nu_c - nu): invert once, then one Newton correction
    nu_s = nu_c - 2.0 * nu_c / G_s
    for _ in range(3):
        g = cl.G_of(nu_s, nu_c)
        nu_s = nu_s - (g - G_s) / cl.G_nu(nu_s, nu_c)
        if nu_s >= nu_c:
            nu_s = 0.5 * (nu_s - (g - G_s) / cl.G_nu(nu_s, nu_c) + nu_c)
    return min(nu, nu_s)


@njit(cache=True)
def viscosity(nu, T, prm):
    if nu < prm[NUC]:
        return cl.shear_viscosity_coll(nu, T, prm[E], prm[KN], prm[NUC])
    return cl.shear_viscosity_bed(nu, T, prm[E], prm[KN], prm[NUC], prm[AEL])


@njit(cache=True)
def conductivity(nu, T, prm):
    if nu < prm[NUC]:
        return cl.conductivity_coll(nu, T, prm[E], prm[KN], prm[NUC])
    return cl.conductivity_bed(nu, prm[E], prm[KN])


@njit(cache=True)
def nu_flux_K(nu, T, prm):
    """K = f5 w^3 G / (D G_nu): coefficient of -(ln G)' in the collisional flux."""
    nu_c = prm[NUC]
    G = cl.G_of(nu, nu_c)
    Gn = cl.G_nu(nu, nu_c)
    w = math.sqrt(T)
    return cl.f5_of(nu, G, Gn, prm[E]) * w * T * G / (cl.D_of(G, w, prm[KN]) * Gn)


@njit(cache=True)
def top_state(T_h, prm):
    """Top of the collisional layer: 3 T_h = 2^1/2 / (12 nu_h) and p_h from (2.1)."""
    nu_h = math.sqrt(2.0) / (36.0 * T_h)
    return nu_h, cell_pressure(nu_h, T_h, prm)


@njit(cache=True)
def one_sided_slope(v0, v1, v2, d1, d2):
    """Derivative at the boundary of the quadratic through (0, v0), (-d1, v1), (-d2, v2)."""
    return v0 * (1.0 / d1 + 1.0 / d2) - v1 * d2 / (d1 * (d2 - d1)) + v2 * d1 / (d2 * (d2 - d1))


@njit(cache=True)
def top_flux_mismatch(lnTh, T1, T2, lnG1, lnG2, d1, d2, prm):
    """Q at the top face from the constitutive law (2.7), second-order one-sided in the
    two top cells, minus the flux Q_h(T_h) of (3.14)."""
    T_h = math.exp(lnTh)
    nu_h, p_h = top_state(T_h, prm)
    nu_h = min(nu_h, capped_nu(nu_h, T_h, prm))
    lnGh = math.log(cl.G_of(nu_h, prm[NUC]))
    dT = one_sided_slope(T_h, T1, T2, d1, d2)
    dlnG = one_sided_slope(lnGh, lnG1, lnG2, d1, d2)
    Q = -conductivity(nu_h, T_h, prm) * dT - nu_flux_K(nu_h, T_h, prm) * dlnG
    return Q + p_h * math.sqrt(T_h) * prm[TAN] * prm[TAN]


@njit(cache=True)
def top_temperature(T1, T2, lnG1, lnG2, d1, d2, prm):
    """Solve the top flux condition for T_h: bracket in ln T_h around the top cell, then
    secant-bisection (Illinois).  The conducted flux grows like T_h^3/2 and the fed flux
    (3.14) like T_h^1/2, so a root exists above the cell temperature."""
    a = math.log(T1) - 1.0
    fa = top_flux_mismatch(a, T1, T2, lnG1, lnG2, d1, d2, prm)
    step = 1.0
    while fa < 0.0 and step < 64.0:
        a -= step
        step *= 2.0
        fa = top_flux_mismatch(a, T1, T2, lnG1, lnG2, d1, d2, prm)
    b = math.log(T1) + 0.5
    fb = top_flux_mismatch(b, T1, T2, lnG1, lnG2, d1, d2, prm)
    step = 1.0
    while fb > 0.0 and step < 64.0:
        b += step
        step *= 2.0
        fb = top_flux_mismatch(b, T1, T2, lnG1, lnG2, d1, d2, prm)
    if fa * fb > 0.0:
        return math.exp(b)  # no bracket: the residual will say so
    side = 0
    for _ in range(300):
        c = (a * fb - b * fa) / (fb - fa) if fb != fa else 0.5 * (a + b)
        fc = top_flux_mismatch(c, T1, T2, lnG1, lnG2, d1, d2, prm)
        if fc == 0.0:
            return math.exp(c)
        if (fc > 0.0) == (fa > 0.0):
            a, fa = c, fc
            if side == -1:
                fb *= 0.5
            side = -1
        else:
            b, fb = c, fc
            if side == 1:
                fa *= 0.5
            side = 1
        if abs(b - a) < 1e-14 * (1.0 + abs(c)):
            break
    return math.exp(0.5 * (a + b))


@njit(cache=True)
def harmonic(a, b):
    return 2.0 * a * b / (a + b)


@njit(cache=True)
def column_terms(nu, T, u, dm, prm, cell_diag, face_diag, top):
    """Fluxes and sources of the column for cell states (nu, T, u): the part of the
    residual shared by the steady and the physical-time problems.

    cell_diag[i]: DZ, PCELL (P(nu, T)), GAMMA (dissipation in the cell), PROD (shear
    production, collisional fraction only), PHI, WALLF (sidewall friction force), NUCELL,
    ETA (shear viscosity); face_diag[f]: SFACE, QFACE, WORK (f = 0 base .. N top);
    top: T_h, nu_h, p_h, u_h."""
    N = dm.shape[0]
    nu_c = prm[NUC]
    e = prm[E]
    eps = prm[EPS]
    kn = prm[KN]
    dz = np.empty(N)
    eta = np.empty(N)
    kT = np.empty(N)
    for i in range(N):
        dz[i] = dm[i] / nu[i]
        eta[i] = viscosity(nu[i], T[i], prm)
        kT[i] = conductivity(nu[i], T[i], prm)
        cell_diag[i, PCELL] = cell_pressure(nu[i], T[i], prm)

    # top state: T_h from the flux condition (3.14), with Q at the top face from the
    # constitutive law, one-sided second order through the two top cells
    T1, T2 = T[N - 1], T[N - 2]
    lnG1 = math.log(cl.G_of(capped_nu(nu[N - 1], T1, prm), nu_c))
    lnG2 = math.log(cl.G_of(capped_nu(nu[N - 2], T2, prm), nu_c))
    d1 = 0.5 * dz[N - 1]
    d2 = dz[N - 1] + 0.5 * dz[N - 2]
    T_h = top_temperature(T1, T2, lnG1, lnG2, d1, d2, prm)
    nu_h, p_h = top_state(T_h, prm)
    s_h = p_h * prm[TAN]
    Q_h = -p_h * math.sqrt(T_h) * prm[TAN] * prm[TAN]
    top[TOP_TH] = T_h
    top[TOP_NUH] = nu_h
    top[TOP_PH] = p_h
    top[TOP_UH] = u[N - 1] + s_h * 0.5 * dz[N - 1] / eta[N - 1]

    # faces: f = 0 base, f = N top; face f lies between cells f-1 and f
    grad_u = np.empty(N + 1)
    face_diag[0, SFACE] = eta[0] * u[0] / (0.5 * dz[0])       # no slip at the base
    grad_u[0] = u[0] / (0.5 * dz[0])
    face_diag[0, WORK] = face_diag[0, SFACE] * u[0]
    face_diag[0, QFACE] = 0.0                                   # no flux through the base
    for f in range(1, N):
        a, b = f - 1, f
        dzc = 0.5 * (dz[a] + dz[b])
        du = (u[b] - u[a]) / dzc
        sf = harmonic(eta[a], eta[b]) * du
        grad_u[f] = du
        face_diag[f, SFACE] = sf
        face_diag[f, WORK] = sf * (u[b] - u[a])
        T_face = math.sqrt(T[a] * T[b])
        q = -harmonic(kT[a], kT[b]) * (T[b] - T[a]) / dzc
        # nu'-part of the collisional flux, K (ln G)', G capped at the singular point
        nua = capped_nu(nu[a], T_face, prm)
        nub = capped_nu(nu[b], T_face, prm)
        if nua != nub:
            K = nu_flux_K(0.5 * (nua + nub), T_face, prm)
            q -= K * (math.log(cl.G_of(nub, nu_c)) - math.log(cl.G_of(nua, nu_c))) / dzc
        face_diag[f, QFACE] = q
    face_diag[N, SFACE] = s_h
    face_diag[N, QFACE] = Q_h
    face_diag[N, WORK] = 0.0
    grad_u[N] = s_h / eta[N - 1]

    for i in range(N):
        # collisional fraction of the cell from the local nu slope
        if i == 0:
            dnu = (nu[1] - nu[0]) / (0.5 * (dz[0] + dz[1])) * dz[0]
        elif i == N - 1:
            dnu = (nu[i] - nu[i - 1]) / (0.5 * (dz[i] + dz[i - 1])) * dz[i]
        else:
            dnu = (nu[i + 1] - nu[i - 1]) / (0.5 * dz[i - 1] + dz[i] + 0.5 * dz[i + 1]) * dz[i]
        span = abs(dnu)
        if span > 1e-300:
            phi = min(1.0, max(0.0, 0.5 + (nu_c - nu[i]) / span))
        else:
            phi = 1.0 if nu[i] < nu_c else 0.0
        w = math.sqrt(T[i])
        ugrad = 0.5 * (grad_u[i] + grad_u[i + 1])
        # dissipation: collisional part with L from (2.8), bed part with L_c
        gamma = 0.0
        if phi > 0.0:
            nuk = capped_nu(nu[i], T[i], prm)
            G = cl.G_of(nuk, nu_c)
            L = cl.L_of(nuk, G, ugrad, w, e, eps)
            gamma += phi * cl.gamma_coll(nuk, T[i], L, e, eps, kn, nu_c)
        if phi < 1.0:
            gamma += (1.0 - phi) * cl.gamma_bed(nu[i], T[i], eps, kn, nu_c)
        # shear work of each interior face shared by its two cells; the base face's
        # half cell belongs to cell 0 alone
        if i == 0:
            produced = face_diag[0, WORK] + 0.5 * face_diag[1, WORK]
        else:
            produced = 0.5 * (face_diag[i, WORK] + face_diag[i + 1, WORK])
        cell_diag[i, DZ] = dz[i]
        cell_diag[i, GAMMA] = gamma * dz[i]
        cell_diag[i, PROD] = phi * produced
        cell_diag[i, PHI] = phi
        cell_diag[i, WALLF] = (2.0 * cl.wall_friction(u[i], w, prm[MU], prm[CW])
                               * cell_diag[i, PCELL] * dz[i] / prm[WALL])
        cell_diag[i, NUCELL] = nu[i]
        cell_diag[i, ETA] = eta[i]


@njit(cache=True)
def evaluate(x, dm, mc, M, prm, R, scale, cell_diag, face_diag, top):
    """Steady residual R (3N) for x = (ln p, ln T, u) per cell, a magnitude ``scale`` per
    row for the convergence test, and the diagnostics of :func:`column_terms`."""
    N = dm.shape[0]
    nu = np.empty(N)
    T = np.empty(N)
    u = np.empty(N)
    P = np.empty(N)
    for i in range(N):
        P[i] = math.exp(x[3 * i])
        T[i] = math.exp(x[3 * i + 1])
        u[i] = x[3 * i + 2]
        nu[i] = nu_of_pressure(P[i], T[i], prm)
    column_terms(nu, T, u, dm, prm, cell_diag, face_diag, top)
    p_h = top[TOP_PH]
    for i in range(N):
        # z-momentum (quasi-static)
        if i < N - 1:
            R[3 * i] = P[i + 1] - P[i] + prm[COS] * (mc[i + 1] - mc[i])
        else:
            R[3 * i] = P[i] - p_h - prm[COS] * (M - mc[i])
        scale[3 * i] = P[i]
        # fluctuation energy
        q_up, q_dn = face_diag[i + 1, QFACE], face_diag[i, QFACE]
        prod, gam = cell_diag[i, PROD], cell_diag[i, GAMMA]
        R[3 * i + 1] = -(q_up - q_dn) + prod - gam
        scale[3 * i + 1] = abs(q_up) + abs(q_dn) + abs(prod) + abs(gam)
        # x-momentum
        s_up, s_dn = face_diag[i + 1, SFACE], face_diag[i, SFACE]
        wallf = cell_diag[i, WALLF]
        R[3 * i + 2] = s_up - s_dn + dm[i] * prm[SIN] - wallf
        scale[3 * i + 2] = abs(s_up) + abs(s_dn) + dm[i] * prm[SIN] + abs(wallf)


@njit(cache=True)
def dynamic_rhs(y, dm, mc, M, prm, f):
    """Right-hand side f of dy/dt = f(y) for the full unsteady balances in the mass
    coordinate, y = (ln nu_i, ln T_i, u_i, v_{i+1/2}) per cell (v at the upper face):

        d ln nu / dt = -nu dv/dm
        (3/2) dm dT/dt = -dQ + P_s - (p - sigma) dv - Gamma dz
        dm du/dt = ds + dm sin(theta) - 2 mu_w p dz / W
        dm_f dv/dt = -d(p - sigma) - dm_f cos(theta)

    with sigma = (4/3) eta_n dv/dz the viscous normal stress that damps the vertical motion
    (it vanishes at steady state); the top face carries the load p_h.  eta_n is the shear
    viscosity eta bounded by prm[ETA_N_MAX]: eta_n = eta / (1 + eta / eta_max).  In a cold
    bed eta ~ p / T^1/2 reaches 1e8 and more, and the elastic bed (modulus
    nu a_el k_n ~ 1e3) would take eta / (nu a_el k_n) ~ 1e5 time units to consolidate under
    the unbounded stress; with the bound it settles in ~eta_max / 1e3, while the
    collisional flow (eta of order 1) is untouched."""
    N = dm.shape[0]
    nu = np.empty(N)
    T = np.empty(N)
    u = np.empty(N)
    dv = np.empty(N)
    sig = np.empty(N)
    cell_diag = np.empty((N, NDIAG_CELL))
    face_diag = np.empty((N + 1, NDIAG_FACE))
    top = np.empty(4)
    for i in range(N):
        nu[i] = math.exp(y[4 * i])
        T[i] = math.exp(y[4 * i + 1])
        u[i] = y[4 * i + 2]
        v_dn = y[4 * (i - 1) + 3] if i > 0 else 0.0           # impermeable base
        dv[i] = y[4 * i + 3] - v_dn
    column_terms(nu, T, u, dm, prm, cell_diag, face_diag, top)
    for i in range(N):
        eta = cell_diag[i, ETA]
        eta_n = eta / (1.0 + eta / prm[ETA_N_MAX])     # bounded: see the docstring
        sig[i] = (4.0 / 3.0) * eta_n * nu[i] * dv[i] / dm[i]
    for i in range(N):
        normal = cell_diag[i, PCELL] - sig[i]
        # compression work on the fluctuation energy: the rate-dependent (collisional) part
        # of the pressure only; the elastic part a_el (nu - nu_c) k_n of the bed stores its
        # work reversibly in the contacts
        elastic = prm[AEL] * (nu[i] - prm[NUC]) * prm[KN] if nu[i] >= prm[NUC] else 0.0
        f[4 * i] = -nu[i] * dv[i] / dm[i]
        energy = (-(face_diag[i + 1, QFACE] - face_diag[i, QFACE]) + cell_diag[i, PROD]
                  - cell_diag[i, GAMMA] - (normal - elastic) * dv[i])
        f[4 * i + 1] = energy / (1.5 * dm[i] * T[i])
        f[4 * i + 2] = (face_diag[i + 1, SFACE] - face_diag[i, SFACE] + dm[i] * prm[SIN]
                        - cell_diag[i, WALLF]) / dm[i]
        if i < N - 1:
            dmf = 0.5 * (dm[i] + dm[i + 1])
            above = cell_diag[i + 1, PCELL] - sig[i + 1]
        else:
            dmf = 0.5 * dm[i]
            above = top[TOP_PH]
        f[4 * i + 3] = -(above - normal) / dmf - prm[COS]


@njit(cache=True)
def rows(mode, x, dm, mc, M, prm, out):
    """Mode 0: steady residual (3 unknowns per cell); mode 1: unsteady right-hand side (4)."""
    if mode == 0:
        N = dm.shape[0]
        scale = np.empty(3 * N)
        cell_diag = np.empty((N, NDIAG_CELL))
        face_diag = np.empty((N + 1, NDIAG_FACE))
        top = np.empty(4)
        evaluate(x, dm, mc, M, prm, out, scale, cell_diag, face_diag, top)
    else:
        dynamic_rhs(x, dm, mc, M, prm, out)


@njit(cache=True)
def fd_step(xj, var, nvar):
    """Finite-difference increment: absolute for ln variables, relative for velocities."""
    if var >= 2:
        return 1e-7 * (abs(xj) + 1e-6)
    if var == 0 and nvar == 4:
        # ln nu of the transient: the near-singular zone below nu_c is ~2e-7 wide in nu
        return 1e-9
    return 1e-7


@njit(cache=True)
def banded_jacobian(mode, x, dm, mc, M, prm, R0, ab, nvar):
    """Coloured forward-difference Jacobian of ``rows(mode, ...)`` in LAPACK band storage
    (l = u = 2 nvar - 1).  Cells j, j+3, j+6, ... never share a row, so 3 nvar colours
    give the whole band with 3 nvar residual evaluations: O(N) work, no Python loop."""
    n = x.shape[0]
    ncell = n // nvar
    ku = 2 * nvar - 1
    ab[:, :] = 0.0
    R1 = np.empty(n)
    xp = x.copy()
    for colour in range(3 * nvar):
        cell0, var = colour // nvar, colour % nvar
        for c in range(cell0, ncell, 3):
            j = nvar * c + var
            xp[j] = x[j] + fd_step(x[j], var, nvar)
        rows(mode, xp, dm, mc, M, prm, R1)
        for c in range(cell0, ncell, 3):
            j = nvar * c + var
            h = xp[j] - x[j]
            lo = max(0, nvar * (c - 1))
            hi = min(n, nvar * (c + 2))
            for i in range(lo, hi):
                ab[ku + i - j, j] = (R1[i] - R0[i]) / h
            xp[j] = x[j]
