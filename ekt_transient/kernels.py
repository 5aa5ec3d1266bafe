"""Residual kernels of the semi-discrete column (steady rows and the physical-time
right-hand side), and their coloured finite-difference Jacobians (the test oracle of the
exact ones in jacobian.py).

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

from . import closures as cl
from ._numba import jit, subroutine
from .case import BASE_CONDITIONS, WALL_FRICTION_LAWS, Model
from .column import PHYSICAL, STEADY

# the kernel parameter vector: one record of names; the index constants below follow it
PARAM_NAMES = ("e", "eps", "kn", "nu_c", "a_el", "mu", "C", "W", "sin", "cos", "c_s", "tan",
               "eta_n_max", "wall_law", "k_j", "mu_wc", "base", "base_slip", "base_diss",
               "top", "top_load")
(E, EPS, KN, NUC, AEL, MU, CW, WALL, SIN, COS, CS, TAN, ETA_N_MAX, WLAW, KJ, MUWC, BASE, BSLIP,
 BDISS, TOPC, PTOP) = range(len(PARAM_NAMES))
NPARAM = len(PARAM_NAMES)
# diagnostics per cell, per face and of the top, filled by column_terms
CELL_DIAGNOSTICS = ("dz", "p", "gamma", "production", "phi", "wall_force", "nu", "eta")
DZ, PCELL, GAMMA, PROD, PHI, WALLF, NUCELL, ETA = range(len(CELL_DIAGNOSTICS))
NDIAG_CELL = len(CELL_DIAGNOSTICS)
FACE_DIAGNOSTICS = ("s", "Q", "work")
SFACE, QFACE, WORK = range(len(FACE_DIAGNOSTICS))
NDIAG_FACE = len(FACE_DIAGNOSTICS)
TOP_DIAGNOSTICS = ("T_h", "nu_h", "p_h", "u_h", "top_mismatch", "top_scale")
TOP_TH, TOP_NUH, TOP_PH, TOP_UH, TOP_F, TOP_FSCALE = range(len(TOP_DIAGNOSTICS))
NTOP = len(TOP_DIAGNOSTICS)
# state layouts (column.STEADY, column.PHYSICAL) as compile-time constants
NS = STEADY.n
S_LNP, S_LNT, S_U = (STEADY.index(f) for f in ("ln_p", "ln_T", "u"))
NS_EXTRA = len(STEADY.extras)         # ln T_h after the cells
NT = PHYSICAL.n
NT_EXTRA = len(PHYSICAL.extras)       # ln T_h after the cells
T_LNNU, T_LNT, T_U, T_V = (PHYSICAL.index(f) for f in ("ln_nu", "ln_T", "u", "v"))
# a state outside this range of ln T (or ln p, ln nu) is outside the closures' domain
LN_LIMIT = 690.0


#: the kernels' code of each top condition (0: the mean-free-path reading of (3.12))
TOP_CODES = {"mean_free_path": 0.0, "fixed_load": 1.0}


def make_params(material, theta: float, W: float, eta_n_max: float = 1e300,
                model=None) -> np.ndarray:
    """Parameter vector for the kernels from a :class:`case.Material`, theta (radians), W,
    the bound on the normal viscosity (physical time; 1e300 = unbounded) and the
    :class:`case.Model` options (None: the paper's)."""
    model = Model() if model is None else model
    prm = np.empty(NPARAM)
    prm[WLAW] = WALL_FRICTION_LAWS.index(model.wall_friction)
    prm[KJ] = cl.jenkins_wall_slope(material.restitution_normal, material.restitution_tangential)
    prm[MUWC] = model.wall_friction_coefficient
    prm[BASE] = BASE_CONDITIONS.index(model.base)
    prm[TOPC] = TOP_CODES[model.top]
    prm[PTOP] = model.top_load
    prm[BSLIP], prm[BDISS] = cl.bumpy_base_coefficients(model.base_bumpiness,
                                                        model.base_restitution)
    prm[E] = material.restitution_normal
    prm[EPS] = material.effective_restitution
    prm[KN] = material.stiffness
    prm[NUC] = material.critical_volume_fraction
    prm[AEL] = material.elastic_coefficient
    prm[MU] = material.friction
    prm[CW] = material.wall_friction_constant
    prm[WALL] = W
    prm[SIN], prm[COS], prm[TAN] = math.sin(theta), math.cos(theta), math.tan(theta)
    prm[CS] = cl.singular_constant(prm[E], prm[KN], prm[NUC])
    prm[ETA_N_MAX] = eta_n_max
    return prm


def set_inclination(prm: np.ndarray, theta_deg: float) -> None:
    """Change the slope in place (slope protocols, theta steps, continuation): only sin, cos and
    tan of theta enter the kernels."""
    theta = math.radians(theta_deg)
    prm[SIN], prm[COS], prm[TAN] = math.sin(theta), math.cos(theta), math.tan(theta)


# ---------------------------------------------- closures with the parameter vector
@jit
def cell_pressure(nu, T, prm):
    return cl.pressure(nu, T, prm[E], prm[KN], prm[NUC], prm[AEL])


@jit
def nu_of_pressure(p, T, prm):
    return cl.volume_fraction_of_pressure(p, T, prm[E], prm[KN], prm[NUC], prm[AEL])


@subroutine
def capped_nu(nu, T, prm):
    return cl.capped_volume_fraction(nu, T, prm[KN], prm[NUC], prm[CS])


@subroutine
def viscosity(nu, T, prm):
    return cl.shear_viscosity(nu, T, prm[E], prm[KN], prm[NUC], prm[AEL])


@subroutine
def conductivity(nu, T, prm):
    return cl.conductivity(nu, T, prm[E], prm[KN], prm[NUC])


@subroutine
def nu_flux_coefficient(nu, T, prm):
    return cl.nu_flux_coefficient(nu, T, prm[E], prm[KN], prm[NUC])


@subroutine
def wall_mu(u, w, prm):
    """(mu_w, d mu_w / du) of the case's wall-friction law (closures.wall_friction_law)."""
    return cl.wall_friction_law(u, w, prm[WLAW], prm[MU], prm[CW], prm[KJ], prm[MUWC])


@subroutine
def bumpy_base(u0, eta0, h0, N_b, w0, prm):
    """The bumpy base (docs/model.md, "The base"): shear stress S_b, slip velocity u_s
    and the energy flux Q_b into the column, from the cell next to the base (u0, eta0,
    w0 = T0^1/2, its centre at h0 above the base) and the collisional (rate-dependent)
    normal stress N_b on the base.  The wall condition S_b = a N_b u_s / w0 and the
    shear stress of the half cell S_b = eta0 (u0 - u_s) / h0 act in series;
    Q_b = S_b u_s - b N_b w0 (slip work less the collisional dissipation at the base)."""
    r_flow = h0 / eta0
    r_slip = w0 / (prm[BSLIP] * N_b)
    S_b = u0 / (r_flow + r_slip)
    u_s = S_b * r_slip
    return S_b, u_s, S_b * u_s - prm[BDISS] * N_b * w0


@subroutine
def collisional_fraction(nu, dz, i, nu_c):
    """The collisional fraction phi of cell i from the local nu slope (0 in the bed, 1
    in the flow, linear across a cell the interface passes through)."""
    N = nu.shape[0]
    if i == 0:
        dnu = (nu[1] - nu[0]) / (0.5 * (dz[0] + dz[1])) * dz[0]
    elif i == N - 1:
        dnu = (nu[i] - nu[i - 1]) / (0.5 * (dz[i] + dz[i - 1])) * dz[i]
    else:
        dnu = (nu[i + 1] - nu[i - 1]) / (0.5 * dz[i - 1] + dz[i] + 0.5 * dz[i + 1]) * dz[i]
    span = abs(dnu)
    if span > 1e-300:
        return min(1.0, max(0.0, 0.5 + (nu_c - nu[i]) / span))
    return 1.0 if nu[i] < nu_c else 0.0


@subroutine
def top_state(T_h, prm):
    """Top of the collisional layer: p_h the fixed load (``top = "fixed_load"``, the
    default; nu_h NaN here, see below), or nu_h from the mean-free-path reading of (3.12)
    and p_h from (2.1) (``top = "mean_free_path"``)."""
    if prm[TOPC] == 0.0:
        nu_h = cl.top_volume_fraction(T_h)
        return nu_h, cell_pressure(nu_h, T_h, prm)
    # the fixed load: nu_h enters no residual, so the kernels leave it out (inverting the
    # equation of state in every entry point cost a third more compile time);
    # ColumnProblem.top_point computes it where it is reported
    return math.nan, prm[PTOP]


@subroutine
def top_extrapolation(lnT1, lnT2, dz1, dz2):
    """ln T at the top z = h, extrapolated linearly in ln T through the centres of the two
    top cells (thicknesses dz1 of the top cell, dz2 of the one below, so at depths dz1/2
    and dz1 + dz2/2): second order for a smooth T, positive by construction.

    The top condition of both problems.  T is continuous at h as in the BVP, and the
    energy flux through the top face is (3.14) at this T_h: a Neumann condition.  (Setting
    the face flux of the constitutive law (2.7), one-sided through T_h and the two top
    cells, equal to (3.14) instead has a second, grid-independent root with T_h ~ 2000
    T_N, an artefact of the discretisation: docs/study_low_slopes.md,
    sections 5 and 11.)"""
    return lnT1 + (lnT1 - lnT2) * (dz1 / (dz1 + dz2))


@subroutine
def harmonic(a, b):
    return 2.0 * a * b / (a + b)


@subroutine
def top_cells(nu, T, dm):
    """What the top condition reads of the two top cells N-1, N-2: ln T and the
    thickness dz of each."""
    N = dm.shape[0]
    return (math.log(T[N - 1]), math.log(T[N - 2]), dm[N - 1] / nu[N - 1],
            dm[N - 2] / nu[N - 2])


@subroutine
def column_terms(nu, T, u, dm, prm, cell_diag, face_diag, top, T_h):
    """Fluxes and sources of the column for cell states (nu, T, u) and the top
    temperature T_h: the part of the residual shared by the steady and the physical-time
    problems.  Both carry ln T_h as an unknown and the top condition as an equation:
    top[TOP_F] is its mismatch.

    Only entry points call it (:func:`evaluate`, :func:`physical_rhs`,
    :func:`physical_diagnostics` and the exact Jacobians), so Numba compiles it once (the
    rule in ``_numba``).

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

    # top state: T continuous at h (top_extrapolation); the face carries (3.14)
    lnT1, lnT2, dz1, dz2 = top_cells(nu, T, dm)
    top[TOP_F] = math.log(T_h) - top_extrapolation(lnT1, lnT2, dz1, dz2)
    nu_h, p_h = top_state(T_h, prm)
    s_h = p_h * prm[TAN]
    Q_h = cl.top_energy_flux(p_h, T_h, prm[TAN])
    top[TOP_TH] = T_h
    top[TOP_NUH] = nu_h
    top[TOP_PH] = p_h
    top[TOP_UH] = u[N - 1] + s_h * 0.5 * dz[N - 1] / eta[N - 1]
    top[TOP_FSCALE] = 1.0                      # F is a difference of ln T

    # faces: f = 0 base, f = N top; face f lies between cells f-1 and f
    grad_u = np.empty(N + 1)
    if prm[BASE] == 0.0:
        face_diag[0, SFACE] = eta[0] * u[0] / (0.5 * dz[0])       # no slip at the base
        grad_u[0] = u[0] / (0.5 * dz[0])
        face_diag[0, WORK] = face_diag[0, SFACE] * u[0]
        face_diag[0, QFACE] = 0.0                                   # no flux through the base
    else:
        N_b = cell_diag[0, PCELL] - cl.p_elastic(nu[0], kn, nu_c, prm[AEL])
        S_b, u_s, Q_b = bumpy_base(u[0], eta[0], 0.5 * dz[0], N_b, math.sqrt(T[0]), prm)
        face_diag[0, SFACE] = S_b
        grad_u[0] = S_b / eta[0]
        face_diag[0, WORK] = S_b * (u[0] - u_s)    # the slip work S_b u_s is in Q_b
        face_diag[0, QFACE] = Q_b
    for f in range(1, N):
        a, b = f - 1, f
        dzc = 0.5 * (dz[a] + dz[b])
        du = (u[b] - u[a]) / dzc
        sf = harmonic(eta[a], eta[b]) * du
        grad_u[f] = du
        face_diag[f, SFACE] = sf
        face_diag[f, WORK] = sf * (u[b] - u[a])
        # the geometric mean as a product of roots: T[a] * T[b] underflows to 0 for two
        # cells below T ~ 1e-162 (a Newton iterate can go there)
        T_face = math.sqrt(T[a]) * math.sqrt(T[b])
        q = -harmonic(kT[a], kT[b]) * (T[b] - T[a]) / dzc
        # nu'-part of the collisional flux, K (ln G)', G capped at the singular point
        nua = capped_nu(nu[a], T_face, prm)
        nub = capped_nu(nu[b], T_face, prm)
        if nua != nub:
            coeff = nu_flux_coefficient(0.5 * (nua + nub), T_face, prm)
            q -= coeff * (math.log(cl.G_of(nub, nu_c)) - math.log(cl.G_of(nua, nu_c))) / dzc
        face_diag[f, QFACE] = q
    face_diag[N, SFACE] = s_h
    face_diag[N, QFACE] = Q_h
    face_diag[N, WORK] = 0.0
    grad_u[N] = s_h / eta[N - 1]

    for i in range(N):
        phi = collisional_fraction(nu, dz, i, nu_c)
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
        cell_diag[i, WALLF] = (2.0 * wall_mu(u[i], w, prm)[0]
                               * cell_diag[i, PCELL] * dz[i] / prm[WALL])
        cell_diag[i, NUCELL] = nu[i]
        cell_diag[i, ETA] = eta[i]


@subroutine
def steady_state_in_domain(x):
    """Explicit domain check of a steady state vector: ln p and ln T finite and within
    +-LN_LIMIT (so p, T are positive normal numbers and no closure divides by zero), u
    finite.  Trial states outside it are refused before any closure is evaluated."""
    for k in range(x.shape[0]):
        v = x[k]
        if not math.isfinite(v):
            return False
        if k % NS != S_U and abs(v) > LN_LIMIT:
            return False
    return True


@subroutine
def physical_state_in_domain(y):
    """Explicit domain check of a physical-time state vector: every entry finite, ln nu,
    ln T and ln T_h within +-LN_LIMIT."""
    cells = NT * ((y.shape[0] - NT_EXTRA) // NT)
    for k in range(y.shape[0]):
        v = y[k]
        if not math.isfinite(v):
            return False
        var = k % NT
        if (k >= cells or var == T_LNNU or var == T_LNT) and abs(v) > LN_LIMIT:
            return False
    return True


# admissible physical-time states: nu < 0.75, T and T_h within (1e-40, 1e6)
LN_NU_MAX = math.log(0.75)
LN_T_MIN, LN_T_MAX = math.log(1e-40), math.log(1e6)


@jit
def physical_admissible(y):
    """The state bounds of :data:`LN_NU_MAX` etc., tested in logarithms (any y; NaN is not
    admissible).  The collisional top, nu_h < nu_c, is the caller's to test (a closure
    of ln T_h alone: plain Python, see ``_numba`` for why not here)."""
    cells = (y.shape[0] - NT_EXTRA) // NT
    for i in range(cells):
        if not (y[NT * i + T_LNNU] < LN_NU_MAX and LN_T_MIN < y[NT * i + T_LNT] < LN_T_MAX):
            return False
    ln_T_h = y[NT * cells]
    return LN_T_MIN < ln_T_h < LN_T_MAX


@jit
def physical_error_weights(y, rtol, w):
    """Weights of the local-error norm of physical time, into w: ln nu absolute (relative
    in nu), ln T and ln T_h absolute at 10 rtol, u and v relative to |u|, |v| with a floor
    of 1e-3 of the flow speed max(1, max |u|)."""
    cells = (y.shape[0] - NT_EXTRA) // NT
    speed = 1.0
    for i in range(cells):
        speed = max(speed, abs(y[NT * i + T_U]))
    for i in range(cells):
        w[NT * i + T_LNNU] = 1.0 / rtol
        w[NT * i + T_LNT] = 1.0 / (10.0 * rtol)
        w[NT * i + T_U] = 1.0 / (rtol * (abs(y[NT * i + T_U]) + 1e-3 * speed))
        w[NT * i + T_V] = 1.0 / (rtol * (abs(y[NT * i + T_V]) + 1e-3 * speed))
    for k in range(NT * cells, y.shape[0]):
        w[k] = 1.0 / (10.0 * rtol)


@subroutine
def steady_cell_states(x, prm, nu, T, u, P):
    """The cell states of x = (ln p, ln T, u) per cell (layout column.STEADY): P, T, u, and
    nu from the equation of state."""
    for i in range(nu.shape[0]):
        P[i] = math.exp(x[NS * i + S_LNP])
        T[i] = math.exp(x[NS * i + S_LNT])
        u[i] = x[NS * i + S_U]
        nu[i] = nu_of_pressure(P[i], T[i], prm)


@subroutine
def steady_rows(P, dm, mc, M, prm, cell_diag, face_diag, top, R, scale):
    """The steady residual R, and a magnitude ``scale`` per row for the convergence test,
    from the cell pressures and the terms of :func:`column_terms`."""
    N = dm.shape[0]
    p_h = top[TOP_PH]
    R[NS * N] = top[TOP_F]
    scale[NS * N] = top[TOP_FSCALE]
    for i in range(N):
        r_z, r_e, r_x = NS * i + S_LNP, NS * i + S_LNT, NS * i + S_U
        # z-momentum (quasi-static)
        if i < N - 1:
            R[r_z] = P[i + 1] - P[i] + prm[COS] * (mc[i + 1] - mc[i])
        else:
            R[r_z] = P[i] - p_h - prm[COS] * (M - mc[i])
        scale[r_z] = P[i]
        # fluctuation energy
        q_up, q_dn = face_diag[i + 1, QFACE], face_diag[i, QFACE]
        prod, gam = cell_diag[i, PROD], cell_diag[i, GAMMA]
        R[r_e] = -(q_up - q_dn) + prod - gam
        scale[r_e] = abs(q_up) + abs(q_dn) + abs(prod) + abs(gam)
        # x-momentum
        s_up, s_dn = face_diag[i + 1, SFACE], face_diag[i, SFACE]
        wallf = cell_diag[i, WALLF]
        R[r_x] = s_up - s_dn + dm[i] * prm[SIN] - wallf
        scale[r_x] = abs(s_up) + abs(s_dn) + dm[i] * prm[SIN] + abs(wallf)


@jit
def evaluate(x, dm, mc, M, prm, R, scale, cell_diag, face_diag, top):
    """Steady residual R for x = (ln p, ln T, u) per cell and ln T_h (layout
    column.STEADY), a magnitude ``scale`` per row for the convergence test, and the
    diagnostics of :func:`column_terms`.  The last row is the top condition (T continuous
    at h, :func:`top_extrapolation`).  Returns False (R = NaN) for a state
    outside the domain.

    ``jacobian.steady_residual_jacobian`` repeats these few calls (the rule in
    ``_numba``: the subroutines an entry point calls are called by entry points only)."""
    N = dm.shape[0]
    if not steady_state_in_domain(x):
        R[:] = np.nan
        scale[:] = 1.0
        return False
    nu, T, u, P = np.empty(N), np.empty(N), np.empty(N), np.empty(N)
    steady_cell_states(x, prm, nu, T, u, P)
    column_terms(nu, T, u, dm, prm, cell_diag, face_diag, top, math.exp(x[NS * N]))
    steady_rows(P, dm, mc, M, prm, cell_diag, face_diag, top, R, scale)
    return True


@jit
def steady_residual(x, dm, mc, M, prm, R):
    """The steady residual alone (what the finite-difference Jacobian differentiates)."""
    N = dm.shape[0]
    scale = np.empty(NS * N + NS_EXTRA)
    cell_diag = np.empty((N, NDIAG_CELL))
    face_diag = np.empty((N + 1, NDIAG_FACE))
    top = np.empty(NTOP)
    evaluate(x, dm, mc, M, prm, R, scale, cell_diag, face_diag, top)


@jit
def physical_rhs(y, dm, mc, M, prm, f):
    """Right-hand side f of dy/dt = f(y) for the full unsteady balances in the mass
    coordinate, y = (ln nu_i, ln T_i, u_i, v_{i+1/2}) per cell (layout column.PHYSICAL,
    v at the upper face), then ln T_h:

        d ln nu / dt = -nu dv/dm
        (3/2) dm dT/dt = -dQ + P_s - (p - p_elastic - sigma) dv - Gamma dz
        dm du/dt = ds + dm sin(theta) - 2 mu_w p dz / W
        dm_f dv/dt = -d(p - sigma) - dm_f cos(theta)

        0 = F(T_h; two top cells)   (the top condition, algebraic)

    with sigma = (4/3) eta_n dv/dz the viscous normal stress that damps the vertical motion
    (it vanishes at steady state); the top face carries the load p_h.  eta_n is the shear
    viscosity eta bounded by prm[ETA_N_MAX]: eta_n = eta / (1 + eta / eta_max).  In a cold
    bed eta ~ p / T^1/2 reaches 1e8 and more, and the elastic bed (modulus
    nu a_el k_n ~ 1e3) would take eta / (nu a_el k_n) ~ 1e5 time units to consolidate under
    the unbounded stress; with the bound it settles in ~eta_max / 1e3, while the
    collisional flow (eta of order 1) is untouched.  The compression work on the
    fluctuation energy uses the rate-dependent part of the pressure only: the elastic part
    stores its work reversibly in the contacts (docs/model.md, departures).
    Returns False (f = NaN) for a state outside the domain."""
    N = dm.shape[0]
    if not physical_state_in_domain(y):
        f[:] = np.nan
        return False
    nu, T, u, dv = np.empty(N), np.empty(N), np.empty(N), np.empty(N)
    cell_diag, face_diag = np.empty((N, NDIAG_CELL)), np.empty((N + 1, NDIAG_FACE))
    top = np.empty(NTOP)
    physical_cell_states(y, nu, T, u, dv)
    column_terms(nu, T, u, dm, prm, cell_diag, face_diag, top, math.exp(y[NT * N]))
    physical_rows(dm, prm, nu, T, dv, np.empty(N), np.empty(N), cell_diag, face_diag, top, f)
    return True


@jit
def physical_diagnostics(y, dm, prm, cell_diag, face_diag, top):
    """The diagnostics of :func:`column_terms` at a physical-time state y.  Returns False
    for a state outside the domain."""
    N = dm.shape[0]
    if not physical_state_in_domain(y):
        return False
    nu, T, u, dv = np.empty(N), np.empty(N), np.empty(N), np.empty(N)
    physical_cell_states(y, nu, T, u, dv)
    column_terms(nu, T, u, dm, prm, cell_diag, face_diag, top, math.exp(y[NT * N]))
    return True


@subroutine
def physical_cell_states(y, nu, T, u, dv):
    """The cell states of y (layout column.PHYSICAL) and the jumps dv_i = v_{i+1/2} -
    v_{i-1/2} of the face velocities across each cell (v = 0 at the impermeable base)."""
    for i in range(nu.shape[0]):
        nu[i] = math.exp(y[NT * i + T_LNNU])
        T[i] = math.exp(y[NT * i + T_LNT])
        u[i] = y[NT * i + T_U]
        v_dn = y[NT * (i - 1) + T_V] if i > 0 else 0.0
        dv[i] = y[NT * i + T_V] - v_dn


@subroutine
def physical_rows(dm, prm, nu, T, dv, sig, rate_p, cell_diag, face_diag, top, f):
    """f of :func:`physical_rhs` from the cell states and the terms of
    :func:`column_terms`; sig and rate_p receive the viscous normal stresses and the
    pressures that work on the fluctuations, p - p_elastic - sigma (the exact Jacobian
    reads them)."""
    N = dm.shape[0]
    f[NT * N] = top[TOP_F]
    for i in range(N):
        eta = cell_diag[i, ETA]
        eta_n = eta / (1.0 + eta / prm[ETA_N_MAX])     # bounded: see physical_rhs
        sig[i] = (4.0 / 3.0) * eta_n * nu[i] * dv[i] / dm[i]
    for i in range(N):
        normal = cell_diag[i, PCELL] - sig[i]
        rate_p[i] = normal - cl.p_elastic(nu[i], prm[KN], prm[NUC], prm[AEL])
        f[NT * i + T_LNNU] = -nu[i] * dv[i] / dm[i]
        energy = (-(face_diag[i + 1, QFACE] - face_diag[i, QFACE]) + cell_diag[i, PROD]
                  - cell_diag[i, GAMMA] - rate_p[i] * dv[i])
        f[NT * i + T_LNT] = energy / (1.5 * dm[i] * T[i])
        f[NT * i + T_U] = (face_diag[i + 1, SFACE] - face_diag[i, SFACE] + dm[i] * prm[SIN]
                           - cell_diag[i, WALLF]) / dm[i]
        if i < N - 1:
            dmf = 0.5 * (dm[i] + dm[i + 1])
            above = cell_diag[i + 1, PCELL] - sig[i + 1]
        else:
            dmf = 0.5 * dm[i]
            above = top[TOP_PH]
        f[NT * i + T_V] = -(above - normal) / dmf - prm[COS]


# ---------------------------------------- coloured finite-difference Jacobians
# Cells j, j+3, j+6, ... never share a row of a three-cell stencil, so 3 n colours give
# the whole band with 3 n residual evaluations: O(N) work, no Python loop.

@subroutine
def fd_step(xj, var, is_log, fine_log):
    """Finite-difference increment: absolute for ln variables (``fine_log`` for ln nu of
    physical time: the near-singular zone below nu_c is ~2e-7 wide in nu), relative for
    velocities."""
    if not is_log:
        return 1e-7 * (abs(xj) + 1e-6)
    return 1e-9 if fine_log else 1e-7


@subroutine
def fd_perturb(x, xp, colour, nvar, log_vars, fine_var):
    """Perturb every unknown of one colour; returns the variable index of the colour."""
    cell0, var = colour // nvar, colour % nvar
    ncell = x.shape[0] // nvar
    for c in range(cell0, ncell, 3):
        j = nvar * c + var
        xp[j] = x[j] + fd_step(x[j], var, var < log_vars, var == fine_var)
    return var


@subroutine
def fd_scatter(x, xp, colour, nvar, R0, R1, ab):
    """Difference quotients of one colour into band storage; restores ``xp``.  Rows after
    the cells (the top condition) depend on the two top cells."""
    n = x.shape[0]
    ncell = n // nvar
    ku = 2 * nvar - 1
    cell0, var = colour // nvar, colour % nvar
    for c in range(cell0, ncell, 3):
        j = nvar * c + var
        h = xp[j] - x[j]
        lo = max(0, nvar * (c - 1))
        hi = min(n, nvar * (c + 2))
        if c >= ncell - 2:
            hi = n
        for i in range(lo, hi):
            ab[ku + i - j, j] = (R1[i] - R0[i]) / h
        xp[j] = x[j]


@jit
def steady_jacobian_fd(x, dm, mc, M, prm, R0, ab):
    """dR/dx of :func:`steady_residual` in LAPACK band storage (l = 2 NS, u = 2 NS - 1:
    the top condition after the cells reaches back two cells)."""
    ab[:, :] = 0.0
    n = x.shape[0]
    R1 = np.empty(n)
    xp = x.copy()
    for colour in range(3 * NS):
        fd_perturb(x, xp, colour, NS, 2, -1)          # ln p, ln T are logarithms
        steady_residual(xp, dm, mc, M, prm, R1)
        fd_scatter(x, xp, colour, NS, R0, R1, ab)
    for j in range(NS * dm.shape[0], n):
        xp[j] = x[j] + 1e-7
        steady_residual(xp, dm, mc, M, prm, R1)
        fd_scatter_extra(x, xp, j, NS, R0, R1, ab)


@subroutine
def fd_scatter_extra(x, xp, j, nvar, R0, R1, ab):
    """Difference quotients of an unknown after the cells (ln T_h, perturbed in xp[j]):
    it enters the top cell's rows and the rows after the cells; restores ``xp``."""
    n = x.shape[0]
    ku = 2 * nvar - 1
    h = xp[j] - x[j]
    for i in range(nvar * (n // nvar - 1), n):     # fewer extras than cell unknowns
        ab[ku + i - j, j] = (R1[i] - R0[i]) / h
    xp[j] = x[j]


@jit
def physical_jacobian_fd(y, dm, mc, M, prm, f0, ab):
    """df/dy of :func:`physical_rhs` in LAPACK band storage (l = 2 NT, u = 2 NT - 1: the
    top condition after the cells reaches back two cells)."""
    ab[:, :] = 0.0
    f1 = np.empty(y.shape[0])
    yp = y.copy()
    for colour in range(3 * NT):
        fd_perturb(y, yp, colour, NT, 2, T_LNNU)      # ln nu, ln T are logarithms
        physical_rhs(yp, dm, mc, M, prm, f1)
        fd_scatter(y, yp, colour, NT, f0, f1, ab)
    for j in range(NT * dm.shape[0], y.shape[0]):
        yp[j] = y[j] + 1e-7
        physical_rhs(yp, dm, mc, M, prm, f1)
        fd_scatter_extra(y, yp, j, NT, f0, f1, ab)
