"""Exact banded Jacobians of the steady residual and of the physical-time right-hand side,
fused with the residual in one Numba call.

Design: the derivatives are derived by hand, by the local chain rule of the stencil, not by
forward-mode dual numbers.  Every quantity of ``kernels.column_terms`` is local: a cell's
closures depend on its own (nu, T, u), a face's fluxes on its two cells, a cell's sources
(collisional fraction phi, the shear rate in L) on three cells, and the top state on the
two top cells.  So the Jacobian is assembled from a few partial derivatives per cell and
per face in one O(N) sweep, in the basis q = (ln nu, ln T, u) of each cell, and then mapped
to the unknowns of the problem (``column.STEADY``: nu from the equation of state;
``column.PHYSICAL``: q plus v).  Dual numbers were rejected because

* the kernels are scalar float code that may not change: duals would need a second, generic
  copy of the residual (a Numba struct type or tuples), much larger to compile;
* colouring is still needed with one-direction duals (9 or 12 dual evaluations, each
  costlier than a residual), and multi-direction duals carry 9-12 derivatives through every
  operation: both cost far more than the ~1-2 residual evaluations of the local chain rule;
* the residual contains iterations (the inversion of the equation of state, the Newton
  steps of nu_s(T)).
  Derivatives carried through bisection or secant-bisection steps are not derivatives of
  the root; here every implicit piece is differentiated by the implicit function theorem
  at its solution: dnu/dln p = p / P_nu and dnu/dln T = -T P_T / P_nu (on the branch of the
  state, the bed branch being linear) and dnu_s/dT = -G_s / (2 T G_nu(nu_s)).  ln T_h is
  an unknown of both layouts (``extras``) with the top condition F as its equation, so
  F_q and F_lnTh are a row of the Jacobian, not an implicit derivative.

Numba's compile time (the cold start) grows with the number of branches and array stores
far more than with arithmetic: the kernels use flat work arrays, one loop over a cell's two
faces, and 0/1 masks instead of conditional expressions where both sides are finite.

The residual, its scale and the diagnostics come from the calls ``kernels.evaluate`` and
``kernels.physical_rhs`` make (cell states, ``column_terms``, rows), repeated here rather
than calling those entry points (the rule in ``_numba``), so R and f are bit-identical to
theirs (tests/test_jacobian.py checks it); the Jacobian reads the states and diagnostics
they leave.

Non-smooth points (kinks) take the one-sided derivative of the branch whose value is taken,
which is what a finite difference sees away from the kink: L = max(1, f0 |u'| / w) (0 on
L = 1, on the other branch d|du|/d du = sign(du) with sign(0) = +1); phi = clip(., 0, 1)
(0 when clipped, also at exactly 0 or 1); the cap min(nu, nu_s(T)) (the nu branch on a
tie); |dnu| in phi (sign(0) = +1); the regime switch at nu_c (closures of the cell's
regime); the wall friction mu (1 - exp(-C|u|/w)) sign(u) (its u-derivative mu C/w
exp(-C|u|/w) is continuous; of Jenkins' min(k |u|/w, mu) sign(u), the branch taken);
the clamp of nu_s at nu_c - SINGULAR_GAP_MIN (derivative 0);
``nua != nub`` at a face (the residual skips the nu'-flux term when it is 0; its
derivative vanishes only where both cells are capped).
"""
from __future__ import annotations

import math

import numpy as np

from . import closures as cl
from . import kernels as k
from ._numba import jit, subroutine
from .kernels import (
    AEL,
    BASE,
    BDISS,
    BSLIP,
    CS,
    DZ,
    EPS,
    ETA,
    ETA_N_MAX,
    KN,
    NS,
    NT,
    NUC,
    PCELL,
    PHI,
    S_LNP,
    S_LNT,
    S_U,
    SFACE,
    T_LNNU,
    T_LNT,
    T_U,
    T_V,
    TAN,
    TOP_PH,
    TOP_TH,
    TOPC,
    WALL,
    WORK,
    E,
)

# offsets of the blocks of terms_jacobian's per-cell scratch vector (module constants:
# Numba folds them at compile time)
L_UGRAD, L_PROD, L_ENERGY, L_SHEAR = 0, 9, 18, 27   # 9 each: cells i-1, i, i+1 x q_v
L_PHI = 36                                          # 3: d phi by cell
L_WALL = 39                                         # 3: the wall friction by q_v
L_GAMMA = 42                                        # 3: the cell's dissipation by q_v
LOC_SIZE = 45

# the unknowns of a cell in the basis q = (ln nu, ln T, u) (and v) of the Jacobians
SQ = (S_LNP, S_LNT, S_U)
TQ = (T_LNNU, T_LNT, T_U, T_V)


@subroutine
def bumpy_base_jacobian(u0, eta0, dz0, nu0, T0, P0, prm, dEta, dP, fS, fQ, fW, fG):
    """Partials of ``kernels.bumpy_base`` (S_b, the half cell's work, Q_b and the shear
    rate S_b / eta_0 of the base face) in q = (ln nu, ln T, u) of cell 0, into side 1 of
    face 0 of fS, fQ, fW, fG."""
    h0 = 0.5 * dz0
    w0 = math.sqrt(T0)
    a, b = prm[BSLIP], prm[BDISS]
    bed = np.float64(nu0 >= prm[NUC])
    N_b = P0 - cl.p_elastic(nu0, prm[KN], prm[NUC], prm[AEL])
    S_b, u_s, _ = k.bumpy_base(u0, eta0, h0, N_b, w0, prm)
    r_f = h0 / eta0
    r_s = w0 / (a * N_b)
    for v in range(3):
        dh = -h0 * np.float64(v == 0)              # dz = dm / nu
        dw = 0.5 * w0 * np.float64(v == 1)
        du = np.float64(v == 2)
        dN = dP[v] - bed * np.float64(v == 0) * prm[AEL] * prm[KN] * nu0
        dr_f = (dh * eta0 - h0 * dEta[v]) / (eta0 * eta0)
        dr_s = dw / (a * N_b) - w0 * dN / (a * N_b * N_b)
        dS = du / (r_f + r_s) - u0 * (dr_f + dr_s) / ((r_f + r_s) * (r_f + r_s))
        dus = dS * r_s + S_b * dr_s
        fS[3 + v] = dS
        fW[3 + v] = dS * (u0 - u_s) + S_b * (du - dus)
        fQ[3 + v] = dS * u_s + S_b * dus - b * (dN * w0 + N_b * dw)
        fG[3 + v] = dS / eta0 - S_b * dEta[v] / (eta0 * eta0)


@subroutine
def terms_jacobian(nu, T, u, dm, prm, cell_diag, face_diag, top, dE, dX, dP, dEta, dtop):
    """Derivatives of ``kernels.column_terms`` (evaluated at nu, T, u with these
    diagnostics) in the basis q = (ln nu, ln T, u) of each cell.  All arrays are flat:

    dE[9 i + 3 k + v], dX[9 i + 3 k + v]: the energy balance E_i = -(Q_{i+1/2} - Q_{i-1/2})
    + PROD_i - GAMMA_i and the shear balance X_i = s_{i+1/2} - s_{i-1/2} - WALLF_i with
    respect to q_v of cell i - 1 + k; dP[3 i + v], dEta[3 i + v]: the cell pressure and
    viscosity with respect to q_v of cell i (v = 2, u: 0).

    The top temperature is an unknown of its own (ln T_h in the ``extras`` of both layouts,
    the top condition F its equation).  dtop: dE_{N-1}, dX_{N-1}, p_h and F with
    respect to ln T_h, then F with respect to (ln nu, ln T) of cells N-2, N-1
    (dtop[4 + 2 s + v]).

    Compile time grows with the number of branches more than with arithmetic, so choices
    between values are written as arithmetic with 0/1 masks where both sides are finite."""
    N = dm.shape[0]
    e, eps, kn, nu_c, a_el, c_s = prm[E], prm[EPS], prm[KN], prm[NUC], prm[AEL], prm[CS]
    kT = np.empty(N)
    dk = np.empty(3 * N)
    nus_c = np.empty(N)          # nu_s(T_i) of each cell and its T-derivative
    dnus_c = np.empty(N)
    for i in range(N):
        tr = cl.transport_derivatives(nu[i], T[i], e, kn, nu_c, a_el)
        kT[i] = tr[6]
        dP[3 * i], dP[3 * i + 1], dP[3 * i + 2] = nu[i] * tr[1], T[i] * tr[2], 0.0
        dEta[3 * i], dEta[3 * i + 1], dEta[3 * i + 2] = nu[i] * tr[4], T[i] * tr[5], 0.0
        dk[3 * i], dk[3 * i + 1], dk[3 * i + 2] = nu[i] * tr[7], T[i] * tr[8], 0.0
        if cl.below_singular_point(nu[i], T[i], kn, nu_c, c_s):
            nus_c[i], dnus_c[i] = nu_c, 0.0      # uncapped: only min(nu, nus) and masks read it
        else:
            nus_c[i] = cl.singular_volume_fraction(T[i], kn, nu_c, c_s)
            dnus_c[i] = cl.singular_volume_fraction_T(nus_c[i], T[i], kn, nu_c, c_s)
    dz = cell_diag[:, DZ]
    eta = cell_diag[:, ETA]
    # face f, side s (cells f-1, f; the top face: N-2, N-1), q_v at [6 f + 3 s + v]:
    # shear stress, energy flux, shear work and shear rate grad_u
    nf = 6 * (N + 1)
    fS = np.empty(4 * nf)
    fS[:] = 0.0
    fQ, fW, fG = fS[nf:2 * nf], fS[2 * nf:3 * nf], fS[3 * nf:]
    gu = np.empty(N + 1)
    if prm[BASE] == 0.0:
        # base face, no slip: s_0 = eta_0 u_0 / (dz_0 / 2), side 1 only
        gu[0] = u[0] / (0.5 * dz[0])
        fG[3], fG[5] = gu[0], 1.0 / (0.5 * dz[0])
        for v in range(3):
            fS[3 + v] = dEta[v] * gu[0] + eta[0] * fG[3 + v]
            fW[3 + v] = fS[3 + v] * u[0]
        fW[5] += face_diag[0, SFACE]
    else:
        bumpy_base_jacobian(u[0], eta[0], dz[0], nu[0], T[0], cell_diag[0, PCELL], prm,
                            dEta, dP, fS, fQ, fW, fG)
        gu[0] = face_diag[0, SFACE] / eta[0]
    for f in range(1, N):
        a, b = f - 1, f
        dzc = 0.5 * (dz[a] + dz[b])
        du = u[b] - u[a]
        gu[f] = du / dzc
        H = k.harmonic(eta[a], eta[b])
        H0, H1 = 2.0 * eta[b] ** 2 / (eta[a] + eta[b]) ** 2, 2.0 * eta[a] ** 2 / (eta[a] + eta[b]) ** 2
        Hk = k.harmonic(kT[a], kT[b])
        Hk0, Hk1 = 2.0 * kT[b] ** 2 / (kT[a] + kT[b]) ** 2, 2.0 * kT[a] ** 2 / (kT[a] + kT[b]) ** 2
        dT = T[b] - T[a]
        # nu'-part K (ln G)' with G capped at nu_s(T_face).  The residual skips it where
        # nua == nub (it is 0 there); its derivative vanishes only where both are capped
        T_face = math.sqrt(T[a]) * math.sqrt(T[b])     # as kernels.column_terms
        if (cl.below_singular_point(nu[a], T_face, kn, nu_c, c_s)
                and cl.below_singular_point(nu[b], T_face, kn, nu_c, c_s)):
            nus, dnus = nu_c, 0.0                # neither side capped
        else:
            nus = cl.singular_volume_fraction(T_face, kn, nu_c, c_s)
            dnus = cl.singular_volume_fraction_T(nus, T_face, kn, nu_c, c_s) * 0.5 * T_face
        nua, nub = min(nu[a], nus), min(nu[b], nus)
        live = np.float64((nu[a] <= nus) | (nu[b] <= nus))
        K, K_nu, K_T = cl.nu_flux_coefficient_derivatives(0.5 * (nua + nub), T_face, e, kn, nu_c)
        dlnG = live * (math.log(cl.G_of(nub, nu_c)) - math.log(cl.G_of(nua, nu_c)))
        q12 = -(Hk * dT + K * dlnG) / dzc            # the flux q1 + q2 of the face
        for s in range(2):
            c = a + s
            sf = np.float64(s)
            sign = 2.0 * sf - 1.0
            j = 6 * f + 3 * s
            fG[j] = gu[f] * 0.5 * dz[c] / dzc
            fG[j + 2] = sign / dzc
            for v in range(3):
                d = H * fG[j + v] + (H0 + sf * (H1 - H0)) * dEta[3 * c + v] * gu[f]
                fS[j + v] = d
                fW[j + v] = d * du
                fQ[j + v] -= (Hk0 + sf * (Hk1 - Hk0)) * dk[3 * c + v] * dT / dzc
            fW[j + 2] += face_diag[f, SFACE] * sign
            nuc = nua + sf * (nub - nua)
            # q2 in the capped nu of this side at fixed T_face, then through T_face
            q_nu = -live * (0.5 * K_nu * dlnG + sign * K * cl.G_nu(nuc, nu_c) / cl.G_of(nuc, nu_c)) / dzc
            capped = np.float64(nu[c] > nus)
            fQ[j] += q12 * 0.5 * dz[c] / dzc + (1.0 - capped) * q_nu * nu[c]
            fQ[j + 1] += -live * K_T * dlnG / dzc * 0.5 * T_face - Hk * sign * T[c] / dzc
            fQ[6 * f + 1] += capped * q_nu * dnus
            fQ[6 * f + 4] += capped * q_nu * dnus
    # top: F = ln T_h - ln T1 - (ln T1 - ln T2) r, r = dz1 / (dz1 + dz2)
    # (kernels.top_extrapolation), dz = dm / nu
    T_h = top[TOP_TH]
    p_h = top[TOP_PH]
    tan = prm[TAN]
    nu_h = cl.top_volume_fraction(T_h)
    trh = cl.transport_derivatives(nu_h, T_h, e, kn, nu_c, a_el)
    w_h = math.sqrt(T_h)
    dph_dT = (-trh[1] * nu_h / T_h + trh[2]) * np.float64(prm[TOPC] == 0.0)   # fixed load: 0
    dQh_dT = -tan * tan * (dph_dT * w_h + 0.5 * p_h / w_h)
    a_dz, b_dz = dz[N - 1], dz[N - 2]
    r = a_dz / (a_dz + b_dz)
    rr = (math.log(T[N - 1]) - math.log(T[N - 2])) * a_dz * b_dz / (a_dz + b_dz) ** 2
    dtop[4] = -rr                     # cell N-2: ln nu, ln T
    dtop[5] = r
    dtop[6] = rr                      # cell N-1
    dtop[7] = -(1.0 + r)
    s_h = face_diag[N, SFACE]
    gu[N] = s_h / eta[N - 1]
    for s in range(2):                # cells N-2 (s = 0) and N-1
        c = N - 2 + s
        sf = np.float64(s)
        for v in range(2):
            # the top face: s_h and Q_h depend on T_h alone, the shear rate s_h / eta_{N-1}
            fG[6 * N + 3 * s + v] = -sf * s_h * dEta[3 * c + v] / eta[N - 1] ** 2

    # cell sources: the per-cell scratch vector loc, in blocks at these offsets (compile-time
    # constants): d ugrad, d produced, the face parts of E and X (9 each: 3 cells x q_v),
    # d phi (3 cells), the wall friction's partials (3), the cell's own dissipation's (3)
    loc = np.empty(LOC_SIZE)
    phi = g_du = 0.0
    for i in range(N):
        loc[:] = 0.0
        for t in range(2):            # faces i (t = 0) and i + 1
            f = i + t
            c0 = f - 1 - f // N       # the top face lies on cells N-2, N-1
            ww = (1.0 - t) * (0.5 + 0.5 * np.float64(i == 0)) + t * 0.5 * np.float64(f < N)
            for s in range(2):
                for v in range(3):
                    j = 6 * f + 3 * s + v
                    o = 3 * (c0 + s - i + 1) + v
                    loc[L_UGRAD + o] += 0.5 * fG[j]
                    loc[L_PROD + o] += ww * fW[j]
                    loc[L_ENERGY + o] += (1.0 - 2.0 * t) * fQ[j]
                    loc[L_SHEAR + o] -= (1.0 - 2.0 * t) * fS[j]
        phi = cell_diag[i, PHI]
        if 0.0 < phi < 1.0:
            # dnu = (nu_hi - nu_lo) dz_i / Z, Z = sum_c w_c dz_c (kernels.column_terms)
            lo, hi = max(i - 1, 0), min(i + 1, N - 1)
            Z = 0.0
            for c in range(lo, hi + 1):
                Z += (0.5 + 0.5 * np.float64((c == i) & (lo < i) & (i < hi))) * dz[c]
            dnu = (nu[hi] - nu[lo]) / Z * dz[i]
            sg = 2.0 * np.float64(dnu >= 0.0) - 1.0
            for c in range(lo, hi + 1):
                own = np.float64(c == i)
                dd = (dnu * (0.5 + 0.5 * np.float64((c == i) & (lo < i) & (i < hi))) * dz[c] / Z
                      + (np.float64(c == hi) - np.float64(c == lo)) * nu[c] * dz[i] / Z - own * dnu)
                loc[L_PHI + c - i + 1] = (-(nu_c - nu[i]) / (dnu * dnu) * sg * dd
                                       - own * nu[i] / (sg * dnu))
        ugrad = 0.5 * (gu[i] + gu[i + 1])
        gc = g_du = 0.0
        if phi > 0.0:
            nuk = min(nu[i], nus_c[i])
            gc, g_nu, g_T, g_du = cl.gamma_coll_derivatives(nuk, T[i], ugrad, e, eps, kn, nu_c)
            um = np.float64(nu[i] <= nus_c[i])
            loc[L_GAMMA] = phi * g_nu * nu[i] * um
            loc[L_GAMMA + 1] = phi * (g_T + (1.0 - um) * g_nu * dnus_c[i]) * T[i]
        gb = cl.gamma_bed(nu[i], T[i], eps, kn, nu_c)
        loc[L_GAMMA] += (1.0 - phi) * gb
        loc[L_GAMMA + 1] += (1.0 - phi) * gb
        gamma = phi * gc + (1.0 - phi) * gb
        produced = (0.5 + 0.5 * np.float64(i == 0)) * face_diag[i, WORK] + 0.5 * face_diag[i + 1, WORK]
        # sidewall friction 2 mu_w(u, w) P dz / W: its partials in q of the cell
        w = math.sqrt(T[i])
        mw, dmw = k.wall_mu(u[i], w, prm)
        ex = dmw * cell_diag[i, PCELL]
        fac = 2.0 * dz[i] / prm[WALL]
        loc[L_WALL] = fac * mw * (dP[3 * i] - cell_diag[i, PCELL])
        loc[L_WALL + 1] = fac * (-0.5 * ex * u[i] + mw * dP[3 * i + 1])
        loc[L_WALL + 2] = fac * ex
        for o in range(9):
            kk = o // 3
            v = o - 3 * kk
            own = np.float64(kk == 1)
            lnnu = np.float64(v == 0)
            dE[9 * i + o] = (loc[L_ENERGY + o] + phi * loc[L_PROD + o]
                             - dz[i] * (phi * g_du * loc[L_UGRAD + o]
                                        + lnnu * loc[L_PHI + kk] * (gc - gb)
                                        + own * loc[L_GAMMA + v])
                             + lnnu * (loc[L_PHI + kk] * produced + own * gamma * dz[i]))
            dX[9 * i + o] = loc[L_SHEAR + o] - own * loc[L_WALL + v]
    # ln T_h: Q_h, s_h (and grad_u at the top through it) in the top cell's rows, p_h
    dtop[2] = T_h * dph_dT
    dtop[3] = 1.0
    dtop[1] = tan * dtop[2]
    dtop[0] = -T_h * dQh_dT - dz[N - 1] * phi * g_du * 0.5 * dtop[1] / eta[N - 1]


@jit
def steady_residual_jacobian(x, dm, mc, M, prm, R, scale, cell_diag, face_diag, top, ab):
    """``kernels.evaluate`` (R, scale, diagnostics: bit-identical) and dR/dx in LAPACK band
    storage with ``column.STEADY.bands`` (l, u), ab[u + i - j, j] = J[i, j].  Returns
    False (R = NaN, ab = 0) for a state outside the domain."""
    ab[:, :] = 0.0
    N = dm.shape[0]
    # R as kernels.evaluate computes it (its calls, see there)
    if not k.steady_state_in_domain(x):
        R[:] = np.nan
        scale[:] = 1.0
        return False
    nu, T, u, P = np.empty(N), np.empty(N), np.empty(N), np.empty(N)
    k.steady_cell_states(x, prm, nu, T, u, P)
    k.column_terms(nu, T, u, dm, prm, cell_diag, face_diag, top, math.exp(x[NS * N]))
    k.steady_rows(P, dm, mc, M, prm, cell_diag, face_diag, top, R, scale)
    ku = 2 * NS - 1
    # ln nu of cell c from the equation of state: d ln nu = a_c d ln p + b_c d ln T
    a = np.empty(N)
    b = np.empty(N)
    dE = np.empty(9 * N)
    dX = np.empty(9 * N)
    dP = np.empty(3 * N)
    dEta = np.empty(3 * N)
    dtop = np.empty(8)
    terms_jacobian(nu, T, u, dm, prm, cell_diag, face_diag, top,
                   dE, dX, dP, dEta, dtop)
    for c in range(N):
        a[c] = P[c] / dP[3 * c]
        b[c] = -dP[3 * c + 1] / dP[3 * c]
    jh = NS * N                         # ln T_h and the top condition
    for i in range(N):
        r_z = NS * i + S_LNP
        ab[ku, r_z] = P[i] * (2.0 * np.float64(i == N - 1) - 1.0)
        if i < N - 1:
            ab[ku - NS, r_z + NS] = P[i + 1]
        for kk in range(3):
            c = i - 1 + kk
            if (c < 0) | (c >= N):
                continue
            j = 9 * i + 3 * kk
            for v in range(3):
                jc = NS * c + SQ[v]
                # d/dq of cell c -> d/d(ln p, ln T, u) of cell c
                m0 = a[c] * np.float64(v == 0) + b[c] * np.float64(v == 1)
                ab[ku + NS * i + S_LNT - jc, jc] += (dE[j] * m0 + dE[j + 1] * np.float64(v == 1)
                                                     + dE[j + 2] * np.float64(v == 2))
                ab[ku + NS * i + S_U - jc, jc] += (dX[j] * m0 + dX[j + 1] * np.float64(v == 1)
                                                   + dX[j + 2] * np.float64(v == 2))
    # the top condition in cells N-2, N-1
    for s in range(2):
        c = N - 2 + s
        for v in range(2):
            jc = NS * c + SQ[v]
            m0 = a[c] * np.float64(v == 0) + b[c] * np.float64(v == 1)
            ab[ku + jh - jc, jc] += dtop[4 + 2 * s] * m0 + dtop[5 + 2 * s] * np.float64(v == 1)
    # ln T_h in the energy, x- and z-momentum rows of the top cell and the condition
    for q in range(4):
        row = NS * (N - 1) + SQ[(1, 2, 0, 0)[q]] + NS * (q == 3)
        ab[ku + row - jh, jh] = (dtop[0], dtop[1], -dtop[2], dtop[3])[q]
    return True


@jit
def physical_rhs_jacobian(y, dm, mc, M, prm, f, ab):
    """``kernels.physical_rhs`` (f, bit-identical) and df/dy in LAPACK band storage
    ``column.PHYSICAL.bands`` (l, u) = (8, 7).  Returns False (f = NaN, ab = 0) for a
    state outside the domain."""
    N = dm.shape[0]
    ab[:, :] = 0.0
    # --- f as kernels.physical_rhs computes it (its calls, see there), keeping the states
    # and diagnostics used below
    if not k.physical_state_in_domain(y):
        f[:] = np.nan
        return False
    nu, T, u, dv, sig, rate_p = (np.empty(N), np.empty(N), np.empty(N), np.empty(N),
                                 np.empty(N), np.empty(N))
    cell_diag = np.empty((N, k.NDIAG_CELL))
    face_diag = np.empty((N + 1, k.NDIAG_FACE))
    top = np.empty(k.NTOP)
    k.physical_cell_states(y, nu, T, u, dv)
    k.column_terms(nu, T, u, dm, prm, cell_diag, face_diag, top, math.exp(y[NT * N]))
    k.physical_rows(dm, prm, nu, T, dv, sig, rate_p, cell_diag, face_diag, top, f)
    # --- df/dy
    dE = np.empty(9 * N)
    dX = np.empty(9 * N)
    dP = np.empty(3 * N)
    dEta = np.empty(3 * N)
    dtop = np.empty(8)
    terms_jacobian(nu, T, u, dm, prm, cell_diag, face_diag, top, dE, dX, dP, dEta, dtop)
    ku = 2 * NT - 1
    csig = np.empty(N)             # sigma_i = csig_i (v_i - v_{i-1})
    dsig = np.empty(2 * N)         # sigma_i in (ln nu_i, ln T_i)
    for i in range(N):
        ratio = 1.0 / (1.0 + cell_diag[i, ETA] / prm[ETA_N_MAX])
        csig[i] = (4.0 / 3.0) * cell_diag[i, ETA] * ratio * nu[i] / dm[i]
        for v in range(2):
            dsig[2 * i + v] = ((4.0 / 3.0) * ratio * ratio * dEta[3 * i + v] * nu[i] * dv[i] / dm[i]
                               + (sig[i] if v == 0 else 0.0))
    for i in range(N):
        r_n, r_e, r_u, r_v = NT * i + T_LNNU, NT * i + T_LNT, NT * i + T_U, NT * i + T_V
        de = 1.0 / (1.5 * dm[i] * T[i])
        dmf = 0.5 * (dm[i] + dm[i + 1]) if i < N - 1 else 0.5 * dm[i]
        # pressure minus the elastic part minus sigma, and its derivative in ln nu
        work = rate_p[i]
        el = prm[AEL] * prm[KN] * nu[i] if nu[i] >= prm[NUC] else 0.0
        for kk in range(3):
            c = i - 1 + kk
            if c < 0 or c >= N:
                continue
            for v in range(4):
                jc = NT * c + TQ[v]
                if v < 3:          # energy (ln nu, ln T, u of cell c) and x-momentum
                    d = dE[9 * i + 3 * kk + v]
                    if kk == 1 and v < 2:
                        d -= dv[i] * (dP[3 * i + v] - dsig[2 * i + v] - (el if v == 0 else 0.0))
                        if v == 1:         # the 1 / T_i of f_lnT = energy / (1.5 dm T)
                            d -= f[r_e] / de
                    ab[ku + r_e - jc, jc] += d * de
                    ab[ku + r_u - jc, jc] += dX[9 * i + 3 * kk + v] / dm[i]
                # z-momentum of face i+1/2: -(above - normal) / dmf - cos
                d = 0.0
                if kk == 1:
                    d = ((dP[3 * i + v] - dsig[2 * i + v]) if v < 2 else 0.0)
                    if v == 3:
                        d = -csig[i] - (csig[i + 1] if i < N - 1 else 0.0)
                elif kk == 0 and v == 3:
                    d = csig[i]
                elif kk == 2:
                    d = -(dP[3 * c + v] - dsig[2 * c + v]) if v < 2 else (csig[c] if v == 3 else 0.0)
                ab[ku + r_v - jc, jc] += d / dmf
            # mass and the compression work: v_{c} for c = i - 1, i
            if kk < 2:
                jv = NT * c + T_V
                sgn = 1.0 if kk == 0 else -1.0
                ab[ku + r_n - jv, jv] += sgn * nu[i] / dm[i]
                ab[ku + r_e - jv, jv] += sgn * (work - dv[i] * csig[i]) * de
        ab[ku, r_n] += f[r_n]
    # ln T_h (after the cells): Q_h and s_h in the top cell's energy and x-momentum rows,
    # the top load p_h in its z-momentum row; the top condition in (ln nu, ln T) of
    # the two top cells and in ln T_h
    jh = NT * N
    top_cell = NT * (N - 1)
    ab[ku + top_cell + T_LNT - jh, jh] = dtop[0] / (1.5 * dm[N - 1] * T[N - 1])
    ab[ku + top_cell + T_U - jh, jh] = dtop[1] / dm[N - 1]
    ab[ku + top_cell + T_V - jh, jh] = -dtop[2] / (0.5 * dm[N - 1])
    ab[ku, jh] = dtop[3]
    for s in range(2):
        for v in range(2):
            jc = NT * (N - 2 + s) + TQ[v]
            ab[ku + jh - jc, jc] = dtop[4 + 2 * s + v]
    return True

