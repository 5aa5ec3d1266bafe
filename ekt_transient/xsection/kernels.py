"""Compiled lateral terms of the cross-section: the fluxes through the faces between
neighbouring mass columns (shear stress s_xy, fluctuation-energy flux Q_y), the shear
work they do, and the flat frictional sidewalls (docs/cross_section.md, sections 3-4).

The vertical terms of every column are the column's own (``ekt_transient.kernels``,
called per column by :class:`~ekt_transient.xsection.problem.CrossSection`); this module
adds what couples the columns.  Arrays are (Ny, N): column j (across the span), cell i
(up its mass coordinate).
"""
from __future__ import annotations

import math

import numpy as np

from .. import kernels as K
from .._numba import jit, subroutine

# wall parameters vector
WALL_NAMES = ("kind_left", "kind_right", "k", "mu", "diss")
WKL, WKR, WK, WMU, WDISS = range(len(WALL_NAMES))
# kinds of a lateral boundary
FREE, SYMMETRY, JENKINS = 0.0, 1.0, 2.0
# per-cell diagnostics of the lateral terms
LAT_NAMES = ("S_wall", "u_slip", "Q_wall", "wall_pressure")
LSW, LUS, LQW, LPW = range(len(LAT_NAMES))


def wall_parameters(kind_left: str, kind_right: str, k: float, mu: float, e_w: float):
    """The wall parameter vector: kinds ("free": frictionless and adiabatic,
    "symmetry": the mirror plane y = 0 of a half span, "jenkins": a flat frictional
    wall), the rolling slope k of mu_w = min(k u_s / T^1/2, mu), the wall-grain friction
    mu and the dissipation coefficient (2/pi)^1/2 (1 - e_w)."""
    kinds = {"free": FREE, "symmetry": SYMMETRY, "jenkins": JENKINS}
    w = np.empty(len(WALL_NAMES))
    w[WKL], w[WKR] = kinds[kind_left], kinds[kind_right]
    w[WK], w[WMU] = k, mu
    w[WDISS] = math.sqrt(2.0 / math.pi) * (1.0 - e_w)
    return w


@subroutine
def flat_wall(u_c, eta_c, h0, p_w, w_c, k, mu, diss):
    """The flat frictional wall next to a cell (velocity u_c, viscosity eta_c, centre h0
    from the wall, pressure p_w, w_c = T^1/2): (S, u_s, Q) with S the shear traction
    (opposing u), u_s the slip velocity and Q the fluctuation-energy flux into the flow.

    The wall law S = mu_w(u_s / w) p_w, mu_w = min(k u_s / w, mu) (rolling contacts, then
    all sliding: the column's ``jenkins1992``), in series with the half cell's shear
    stress S = eta_c (u_c - u_s) / h0; Q = S u_s min(1, mu w / (k |u_s|)) - diss p_w w:
    the slip work of rolling contacts goes into fluctuations, that of sliding contacts
    beyond the rolling limit is dissipated by friction, and inelastic normal impacts
    dissipate diss p_w w (docs/cross_section.md, section 3.3)."""
    r_flow = h0 / eta_c
    r_slip = w_c / (k * p_w)
    S = u_c / (r_flow + r_slip)
    u_s = S * r_slip
    if k * abs(u_s) > mu * w_c:                 # all sliding: S = mu p_w sign(u)
        S = mu * p_w * (1.0 if u_c >= 0.0 else -1.0)
        u_s = u_c - S * r_flow
        Q = S * u_s * (mu * w_c / (k * abs(u_s))) - diss * p_w * w_c
    else:
        Q = S * u_s - diss * p_w * w_c
    return S, u_s, Q




@jit
def cell_properties(lnp, lnT, dm, prm, nu, T, dz, eta, kap, P):
    """The cells' own properties (each from its own state alone): nu from the equation of
    state, T, the height dz, the viscosity, the conductivity and the pressure."""
    Ny, N = lnp.shape
    for j in range(Ny):
        for i in range(N):
            P[j, i] = math.exp(lnp[j, i])
            T[j, i] = math.exp(lnT[j, i])
            nu[j, i] = K.nu_of_pressure(P[j, i], T[j, i], prm)
            dz[j, i] = dm[i] / nu[j, i]
            eta[j, i] = K.viscosity(nu[j, i], T[j, i], prm)
            kap[j, i] = K.conductivity(nu[j, i], T[j, i], prm)


@jit
def cell_properties_nu(lnnu, lnT, dm, prm, nu, T, dz, eta, kap, P):
    """:func:`cell_properties` of cells given by (ln nu, ln T) (physical time)."""
    Ny, N = lnnu.shape
    for j in range(Ny):
        for i in range(N):
            nu[j, i] = math.exp(lnnu[j, i])
            T[j, i] = math.exp(lnT[j, i])
            P[j, i] = K.cell_pressure(nu[j, i], T[j, i], prm)
            dz[j, i] = dm[i] / nu[j, i]
            eta[j, i] = K.viscosity(nu[j, i], T[j, i], prm)
            kap[j, i] = K.conductivity(nu[j, i], T[j, i], prm)


@jit
def lateral_terms(lnp, lnT, u, dm, dy, prm, wall, Re, Rx, Se, Sx, diag):
    """The lateral parts of the energy (Re) and x-momentum (Rx) rows of every cell, per
    unit basal area of its column like the column's rows, and their magnitudes (Se, Sx)
    for the convergence test; diag[j, i] the wall quantities (LAT_NAMES) of the wall
    cells.  (lnp, lnT, u) (Ny, N) are the steady unknowns of the cells."""
    Ny, N = lnp.shape
    nu = np.empty((Ny, N))
    T = np.empty((Ny, N))
    dz = np.empty((Ny, N))
    eta = np.empty((Ny, N))
    kap = np.empty((Ny, N))
    P = np.empty((Ny, N))
    cell_properties(lnp, lnT, dm, prm, nu, T, dz, eta, kap, P)
    assemble(nu, T, dz, eta, kap, P, u, dy, prm, wall, Re, Rx, Se, Sx, diag)


@subroutine
def vertical_slope(f, z, j, i):
    """df/dz of column j at cell i: central between the neighbouring cells, one-sided at
    the ends of the column."""
    N = f.shape[1]
    lo = i - 1 if i > 0 else i
    hi = i + 1 if i < N - 1 else i
    return (f[j, hi] - f[j, lo]) / (z[j, hi] - z[j, lo])


@jit
def assemble(nu, T, dz, eta, kap, P, u, dy, prm, wall, Re, Rx, Se, Sx, diag, zc=None,
             tilt=0.0):
    """The lateral terms (:func:`lateral_terms`) from the cells' properties.  With
    ``tilt`` >= 1 the lateral gradients at the faces are taken at fixed height, not at
    fixed mass level: (f_b - f_a)/dy - (dz/dy)|_m df/dz, with the cell-centre heights
    ``zc``; with ``tilt`` = 2 the tilted faces of constant mass carry their lateral parts
    too (docs/cross_section.md section 4 (a), the option ``tilt``)."""
    Ny, N = nu.shape
    nu_c = prm[K.NUC]
    phi = np.empty((Ny, N))
    for j in range(Ny):
        for i in range(N):
            phi[j, i] = K.collisional_fraction(nu[j], dz[j], i, nu_c)
    Re[:, :] = 0.0
    Rx[:, :] = 0.0
    Se[:, :] = 0.0
    Sx[:, :] = 0.0
    diag[:, :, :] = 0.0
    # the lateral stresses and fluxes at the faces y_{j-1/2}, j = 0 .. Ny (for the tilted
    # faces of constant mass, below)
    Sf = np.zeros((Ny + 1, N))
    qf = np.zeros((Ny + 1, N))
    # interior faces j + 1/2
    for j in range(Ny - 1):
        for i in range(N):
            a, b = j, j + 1
            area = 0.5 * (dz[a, i] + dz[b, i]) / dy        # face height per unit width
            du = u[b, i] - u[a, i]
            dT = T[b, i] - T[a, i]
            if tilt != 0.0 and zc is not None:
                slope = (zc[b, i] - zc[a, i]) / dy
                du -= slope * dy * 0.5 * (vertical_slope(u, zc, a, i) + vertical_slope(u, zc, b, i))
                dT -= slope * dy * 0.5 * (vertical_slope(T, zc, a, i) + vertical_slope(T, zc, b, i))
            S = K.harmonic(eta[a, i], eta[b, i]) * du / dy
            q = -K.harmonic(kap[a, i], kap[b, i]) * dT / dy
            Sf[b, i] = S
            qf[b, i] = q
            work = S * du * area                           # shear work of the face
            Rx[a, i] += S * area
            Rx[b, i] -= S * area
            Sx[a, i] += abs(S * area)
            Sx[b, i] += abs(S * area)
            Re[a, i] += -q * area + 0.5 * phi[a, i] * work
            Re[b, i] += q * area + 0.5 * phi[b, i] * work
            Se[a, i] += abs(q * area) + abs(0.5 * phi[a, i] * work)
            Se[b, i] += abs(q * area) + abs(0.5 * phi[b, i] * work)
    # the two lateral boundaries: j = 0 (left) and j = Ny - 1 (right)
    for side in range(2):
        kind = wall[WKL] if side == 0 else wall[WKR]
        if kind != JENKINS:
            continue                               # free or symmetry: no flux
        j = 0 if side == 0 else Ny - 1
        for i in range(N):
            area = dz[j, i] / dy
            S, u_s, Q = flat_wall(u[j, i], eta[j, i], 0.5 * dy, P[j, i], math.sqrt(T[j, i]),
                                  wall[WK], wall[WMU], wall[WDISS])
            work = S * (u[j, i] - u_s) * area           # the half cell's shear work
            Rx[j, i] -= S * area
            Sx[j, i] += abs(S * area)
            Re[j, i] += Q * area + phi[j, i] * work
            Se[j, i] += abs(Q * area) + abs(phi[j, i] * work)
            diag[j, i, LSW] = S
            diag[j, i, LUS] = u_s
            diag[j, i, LQW] = Q
            diag[j, i, LPW] = P[j, i]
            # as face values: the flux into the cell is +S_f, -q_f through its left face
            Sf[0 if side == 0 else Ny, i] = S if side == 0 else -S
            qf[0 if side == 0 else Ny, i] = Q if side == 0 else -Q
    if tilt > 1.5 and zc is not None and Ny > 1:
        # the faces of constant mass are tilted, slope (dz/dy)|_m: their normal fluxes
        # are s_xz - z_y s_xy and Q_z - z_y Q_y; the column carries the first parts, here
        # the second, with s_xy, Q_y at the face the mean of the four lateral faces around
        # it (the top face, the free surface, keeps the column's condition)
        for j in range(Ny):
            for f in range(N - 1):
                zf = 0.5 * (zc[j, f] + zc[j, f + 1])
                zr = zf
                zl = zf
                if j + 1 < Ny:
                    zr = 0.5 * (zc[j + 1, f] + zc[j + 1, f + 1])
                if j > 0:
                    zl = 0.5 * (zc[j - 1, f] + zc[j - 1, f + 1])
                if 0 < j < Ny - 1:
                    slope = (zr - zl) / (2.0 * dy)
                elif j == 0:
                    slope = (zr - zf) / (2.0 * dy) if wall[WKL] == SYMMETRY else (zr - zf) / dy
                else:
                    slope = (zf - zl) / dy
                sxy = 0.25 * (Sf[j, f] + Sf[j + 1, f] + Sf[j, f + 1] + Sf[j + 1, f + 1])
                qy = 0.25 * (qf[j, f] + qf[j + 1, f] + qf[j, f + 1] + qf[j + 1, f + 1])
                G = -slope * sxy
                H = slope * qy
                Rx[j, f] += G
                Rx[j, f + 1] -= G
                Re[j, f] += H
                Re[j, f + 1] -= H
                Sx[j, f] += abs(G)
                Sx[j, f + 1] += abs(G)
                Se[j, f] += abs(H)
                Se[j, f + 1] += abs(H)
