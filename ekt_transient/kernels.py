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
E, EPS, KN, NUC, AEL, MU, CW, WALL, SIN, COS, CS, TAN = range(12)
NPARAM = 12
# diagnostics per cell (DIAG_CELL) and per face (DIAG_FACE)
DZ, PCELL, GAMMA, PROD, PHI, WALLF, NUCELL = range(7)
NDIAG_CELL = 7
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
def harmonic(a, b):
    return 2.0 * a * b / (a + b)


@njit(cache=True)
def evaluate(x, dm, mc, M, prm, R, scale, cell_diag, face_diag, top):
    """Fill the residual R (3N), a magnitude ``scale`` per row for convergence tests,
    and diagnostics (cell_diag also gets nu in column NUCELL).  Writes into the arrays."""
    N = dm.shape[0]
    nu_c = prm[NUC]
    e = prm[E]
    eps = prm[EPS]
    kn = prm[KN]
    nu = np.empty(N)
    T = np.empty(N)
    u = np.empty(N)
    dz = np.empty(N)
    P = np.empty(N)
    eta = np.empty(N)
    kT = np.empty(N)
    for i in range(N):
        P[i] = math.exp(x[3 * i])
        T[i] = math.exp(x[3 * i + 1])
        u[i] = x[3 * i + 2]
        nu[i] = nu_of_pressure(P[i], T[i], prm)
        dz[i] = dm[i] / nu[i]
        eta[i] = viscosity(nu[i], T[i], prm)
        kT[i] = conductivity(nu[i], T[i], prm)

    # top state: ln T extrapolated linearly in z to the top face
    if N >= 2:
        dzc = 0.5 * (dz[N - 1] + dz[N - 2])
        lnTh = x[3 * (N - 1) + 1] + (x[3 * (N - 1) + 1] - x[3 * (N - 2) + 1]) * 0.5 * dz[N - 1] / dzc
    else:
        lnTh = x[1]
    T_h = math.exp(lnTh)
    nu_h, p_h = top_state(T_h, prm)
    s_h = p_h * prm[TAN]
    Q_h = -p_h * math.sqrt(T_h) * prm[TAN] * prm[TAN]
    top[TOP_TH] = T_h
    top[TOP_NUH] = nu_h
    top[TOP_PH] = p_h
    top[TOP_UH] = u[N - 1] + s_h * 0.5 * dz[N - 1] / eta[N - 1]

    # faces: f = 0 base, f = N top; face f lies between cells f-1 and f
    s_f = np.empty(N + 1)
    Q_f = np.empty(N + 1)
    grad_u = np.empty(N + 1)
    work = np.empty(N + 1)
    s_f[0] = eta[0] * u[0] / (0.5 * dz[0])       # no slip at the base
    grad_u[0] = u[0] / (0.5 * dz[0])
    work[0] = s_f[0] * u[0]
    Q_f[0] = 0.0                                  # no energy flux through the base
    for f in range(1, N):
        a, b = f - 1, f
        dzc = 0.5 * (dz[a] + dz[b])
        du = (u[b] - u[a]) / dzc
        s_f[f] = harmonic(eta[a], eta[b]) * du
        grad_u[f] = du
        work[f] = s_f[f] * (u[b] - u[a])
        T_face = math.sqrt(T[a] * T[b])
        q = -harmonic(kT[a], kT[b]) * (T[b] - T[a]) / dzc
        # nu'-part of the collisional flux, K (ln G)', G capped at the singular point
        nua = capped_nu(nu[a], T_face, prm)
        nub = capped_nu(nu[b], T_face, prm)
        if nua != nub:
            K = nu_flux_K(0.5 * (nua + nub), T_face, prm)
            q -= K * (math.log(cl.G_of(nub, nu_c)) - math.log(cl.G_of(nua, nu_c))) / dzc
        Q_f[f] = q
    s_f[N] = s_h
    Q_f[N] = Q_h
    grad_u[N] = s_h / eta[N - 1]
    work[N] = 0.0

    for i in range(N):
        # collisional fraction of the cell from the local nu slope
        if N == 1:
            dnu = 0.0
        elif i == 0:
            dnu = (nu[1] - nu[0]) / (0.5 * (dz[0] + dz[1])) * dz[0]
        elif i == N - 1:
            dnu = (nu[i] - nu[i - 1]) / (0.5 * (dz[i] + dz[i - 1])) * dz[i]
        else:
            dnu = (nu[i + 1] - nu[i - 1]) / (0.5 * dz[i - 1] + dz[i] + 0.5 * dz[i + 1]) * dz[i]
        span = abs(dnu)
        if span > 1e-300:
            phi = 0.5 + (nu_c - nu[i]) / span
            phi = min(1.0, max(0.0, phi))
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
        if i == 0:
            produced = work[0] + 0.5 * work[1] if N > 1 else work[0]
        else:
            produced = 0.5 * (work[i] + work[i + 1])
        produced *= phi
        p_i = P[i]
        wallf = 2.0 * cl.wall_friction(u[i], w, prm[MU], prm[CW]) * p_i * dz[i] / prm[WALL]

        # z-momentum (quasi-static)
        if i < N - 1:
            R[3 * i] = P[i + 1] - P[i] + prm[COS] * (mc[i + 1] - mc[i])
            scale[3 * i] = P[i]
        else:
            R[3 * i] = P[i] - p_h - prm[COS] * (M - mc[i])
            scale[3 * i] = P[i]
        # fluctuation energy
        R[3 * i + 1] = -(Q_f[i + 1] - Q_f[i]) + produced - gamma * dz[i]
        scale[3 * i + 1] = abs(Q_f[i + 1]) + abs(Q_f[i]) + abs(produced) + abs(gamma * dz[i])
        # x-momentum
        R[3 * i + 2] = s_f[i + 1] - s_f[i] + dm[i] * prm[SIN] - wallf
        scale[3 * i + 2] = abs(s_f[i + 1]) + abs(s_f[i]) + dm[i] * prm[SIN] + abs(wallf)

        cell_diag[i, DZ] = dz[i]
        cell_diag[i, PCELL] = p_i
        cell_diag[i, GAMMA] = gamma * dz[i]
        cell_diag[i, PROD] = produced
        cell_diag[i, PHI] = phi
        cell_diag[i, WALLF] = wallf
        cell_diag[i, NUCELL] = nu[i]
    for f in range(N + 1):
        face_diag[f, SFACE] = s_f[f]
        face_diag[f, QFACE] = Q_f[f]
        face_diag[f, WORK] = work[f]


@njit(cache=True)
def residual(x, dm, mc, M, prm, R):
    N = dm.shape[0]
    scale = np.empty(3 * N)
    cell_diag = np.empty((N, NDIAG_CELL))
    face_diag = np.empty((N + 1, NDIAG_FACE))
    top = np.empty(4)
    evaluate(x, dm, mc, M, prm, R, scale, cell_diag, face_diag, top)


@njit(cache=True)
def fd_step(xj, j):
    """Finite-difference increment for unknown j (ln variables: absolute; u: relative)."""
    if j % 3 == 2:
        return 1e-7 * (abs(xj) + 1e-6)
    return 1e-7


@njit(cache=True)
def banded_jacobian(x, dm, mc, M, prm, R0, ab):
    """Coloured forward-difference Jacobian in LAPACK band storage (l = u = 5).

    Cells j, j+3, j+6, ... never share a residual, so 9 colours (3 cells x 3 unknowns)
    give the whole band with 9 residual evaluations: O(N) work, no loop in Python."""
    n = x.shape[0]
    ku = 5
    ab[:, :] = 0.0
    R1 = np.empty(n)
    xp = x.copy()
    for colour in range(9):
        cell0, var = colour // 3, colour % 3
        for c in range(cell0, n // 3, 3):
            j = 3 * c + var
            xp[j] = x[j] + fd_step(x[j], j)
        residual(xp, dm, mc, M, prm, R1)
        for c in range(cell0, n // 3, 3):
            j = 3 * c + var
            h = xp[j] - x[j]
            lo = max(0, 3 * (c - 1))
            hi = min(n, 3 * (c + 2))
            for i in range(lo, hi):
                ab[ku + i - j, j] = (R1[i] - R0[i]) / h
            xp[j] = x[j]


