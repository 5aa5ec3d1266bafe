"""The steady cross-section: Ny mass columns across the span y in [-W/2, W/2] (or the
half span [0, W/2] with a mirror plane at y = 0), each the column's finite-volume mass
column, coupled by the lateral fluxes and closed at the sidewalls by flat frictional
walls (docs/cross_section.md).

The state is the columns' steady states one after another (column.STEADY per column:
ln p, ln T, u per cell, then ln T_h); the residual is each column's own (the column's
kernels with no span-averaged wall force) plus the lateral terms
(:mod:`~ekt_transient.xsection.kernels`).  The Jacobian is a scipy.sparse matrix: the
column blocks exact (the column's analytic banded Jacobian), the lateral blocks by
coloured central differences (27 colours: the lateral rows of cell (j, i) read the cells
(j +- 1, i +- 1)); it is factored by SuperLU through ``linalg.SparseLinearAlgebra``, so
``pseudotime.pseudo_time`` relaxes it unchanged.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from .. import kernels as K
from ..case import Case
from ..closures import jenkins_wall_slope
from ..column import STEADY
from ..linalg import SparseLinearAlgebra
from ..steady import SteadyProblem
from . import kernels as XK

WALL_KINDS = ("jenkins", "free")
#: relative step of the lateral blocks' central differences (in ln p, ln T; u: times
#: max(1, |u|))
FD_STEP = 1e-6


#: mu_w of the columns' span-averaged wall force: the case validation asks for > 0, and
#: 1e-300 p adds nothing to any term of O(1e-280) or more (every term there is)
NO_WALL_FRICTION = 1e-300


def column_case(case: Case) -> Case:
    """The case of every column of the cross-section: the case's own with no span-averaged
    wall force (``wall_friction = "constant"``, coefficient :data:`NO_WALL_FRICTION`):
    the walls act through the boundary conditions of the outer columns instead."""
    return case.with_overrides(**{"model.wall_friction": "constant",
                                  "model.wall_friction_coefficient": NO_WALL_FRICTION})


class CrossSection(SparseLinearAlgebra):
    """The steady cross-section problem (``pseudotime.PseudoTimeProblem``).

    Parameters
    ----------
    case : Case
        The case; its W is the span, its ``[model]`` base and top apply to every column.
    span_cells : int
        Columns across the span (across the half span when ``half``).
    cells : int
        Mass cells per column (the column's graded grid).
    half : bool
        Solve y in [0, W/2] with a mirror plane at y = 0 (an option, not an assumption:
        compare with the full span).
    walls : str
        "jenkins" (flat frictional walls, the default) or "free" (frictionless and
        adiabatic: the reduction to the column).
    wall_friction, wall_restitution : float, optional
        The wall-grain friction mu and normal restitution e_w (default: the material's
        ``friction`` and ``restitution_normal``).
    """

    def __init__(self, case: Case, span_cells: int, cells: int, half: bool = False,
                 walls: str = "jenkins", wall_friction: float | None = None,
                 wall_restitution: float | None = None, temperature_lag: float = 100.0,
                 tilt: bool | int = False):
        if walls not in WALL_KINDS:
            raise ValueError(f"walls = {walls!r}; allowed: {', '.join(WALL_KINDS)}")
        self.case = case
        self.col = self.column_problem(column_case(case), cells, temperature_lag)
        self.Ny, self.N, self.half, self.walls = int(span_cells), int(cells), bool(half), walls
        # lateral gradients at fixed height (the non-orthogonality correction, section 4 (a)
        # of docs/cross_section.md); its Jacobian holds the cells' heights fixed
        # (0: off; 1 or True: the lateral faces; 2: and the tilted faces of constant mass)
        self.tilt = int(tilt)
        self.W = float(case.W)
        width = 0.5 * self.W if half else self.W
        self.dy = width / self.Ny
        left = -0.5 * self.W if not half else 0.0
        self.y = left + (np.arange(self.Ny) + 0.5) * self.dy
        mat = case.material
        self.mu_wall = mat.friction if wall_friction is None else float(wall_friction)
        self.e_wall = mat.restitution_normal if wall_restitution is None else float(wall_restitution)
        self.k_wall = jenkins_wall_slope(mat.restitution_normal, mat.restitution_tangential)
        kind = "jenkins" if walls == "jenkins" else "free"
        self.wall = XK.wall_parameters("symmetry" if half else kind, kind, self.k_wall,
                                       self.mu_wall, self.e_wall)
        self.nc = self.layout.size(self.N)
        self.n = self.nc * self.Ny
        if hasattr(self.col, "row_groups"):
            self.row_groups = np.tile(self.col.row_groups, self.Ny)
        self._pattern()

    @staticmethod
    def column_problem(case, cells, temperature_lag):
        return SteadyProblem.for_case(case, cells, temperature_lag)

    # ------------------------------------------------------------------ layout
    def columns(self, x: np.ndarray) -> np.ndarray:
        """x as (Ny, nc): one column's steady state per row (a view)."""
        return x.reshape(self.Ny, self.nc)

    # what the lateral terms read of a cell and which of its rows they enter (the
    # physical-time problem, xsection.dynamics, reads ln nu instead of ln p)
    layout = STEADY
    inputs = (K.S_LNP, K.S_LNT, K.S_U)
    rows_e_x = (K.S_LNT, K.S_U)

    def properties(self, a, b):
        """The cells' own properties (nu, T, dz, eta, kappa, p) from the first two inputs."""
        out = tuple(np.empty(a.shape) for _ in range(6))
        XK.cell_properties(a, b, self.col.dm, self.col.prm, *out)
        return out

    @staticmethod
    def heights_of(dz):
        """Cell-centre heights (Ny, N) of the cells' heights dz."""
        return np.cumsum(dz, axis=1) - 0.5 * dz

    def row_terms(self, Re, Rx, props):
        """The lateral terms as they enter the rows (steady: as they are)."""
        return Re, Rx

    def cell_fields(self, x: np.ndarray):
        """The three inputs of the lateral terms of every cell (steady: ln p, ln T, u), each
        (Ny, N) (copies)."""
        n = self.layout.n
        X = self.columns(x)[:, :n * self.N].reshape(self.Ny, self.N, n)
        return tuple(np.ascontiguousarray(X[:, :, k]) for k in self.inputs)

    def extrude(self, x_column: np.ndarray) -> np.ndarray:
        """The cross-section state of a column state (the 1-D state across the span)."""
        return np.tile(np.asarray(x_column, dtype=float), self.Ny)

    def _pattern(self):
        """Index arrays of the sparse Jacobian: the band of every column block and the
        lateral blocks' entries for each of the 27 colours."""
        l, u = self.col.bands
        nc, Ny, N = self.nc, self.Ny, self.N
        flat, rows, cols = [], [], []
        for k in range(l + u + 1):
            j = np.arange(nc)
            i = j + k - u
            ok = (i >= 0) & (i < nc)
            flat.append(k * nc + j[ok])
            rows.append(i[ok])
            cols.append(j[ok])
        flat_a, rows_a, cols_a = (np.concatenate(a) for a in (flat, rows, cols))
        offs = (np.arange(Ny) * nc)[:, None]
        self._band_flat = flat_a
        self._band_rows = (offs + rows_a[None, :]).ravel()
        self._band_cols = (offs + cols_a[None, :]).ravel()
        # lateral: row cell (j, i), rows e and x; source cell (j + dj, i + di), var k
        J, I = np.meshgrid(np.arange(Ny), np.arange(N), indexing="ij")
        self._colours = []
        # the lateral rows of cell (j, i) read cells (j +- 1, i +- 1); with the tilted
        # faces (tilt = 2) cells (j +- 1, i +- 2)
        reach = 2 if self.tilt >= 2 else 1
        ni = 2 * reach + 1
        for cj in range(3):
            for ci in range(ni):
                mask = (J % 3 == cj) & (I % ni == ci)
                entries = []
                for dj in (-1, 0, 1):
                    for di in range(-reach, reach + 1):
                        sj, si = J + dj, I + di
                        ok = (sj >= 0) & (sj < Ny) & (si >= 0) & (si < N)
                        ok &= (np.where(ok, sj, 0) % 3 == cj) & (np.where(ok, si, 0) % ni == ci)
                        rj, ri = J[ok], I[ok]
                        entries.append((rj, ri, sj[ok], si[ok]))
                rj = np.concatenate([e[0] for e in entries])
                ri = np.concatenate([e[1] for e in entries])
                sj = np.concatenate([e[2] for e in entries])
                si = np.concatenate([e[3] for e in entries])
                self._colours.append((mask, rj, ri, sj, si))

    # ------------------------------------------------------------------ terms
    def lateral(self, lnp, lnT, u):
        """(Re, Rx, Se, Sx, diag) of the lateral terms for cell fields (Ny, N)."""
        Ny, N = lnp.shape
        Re, Rx, Se, Sx = (np.empty((Ny, N)) for _ in range(4))
        diag = np.empty((Ny, N, len(XK.LAT_NAMES)))
        props = self.properties(lnp, lnT)
        XK.assemble(*props, u, self.dy, self.col.prm, self.wall, Re, Rx, Se, Sx, diag,
                    self.heights_of(props[2]), float(self.tilt))
        Re, Rx = self.row_terms(Re, Rx, props)
        Se, Sx = self.row_terms(Se, Sx, props)
        return Re, Rx, Se, Sx, diag

    def _columns_terms(self, x, with_jacobian=True):
        X = self.columns(x)
        R = np.empty(self.n)
        scale = np.empty(self.n)
        abs_ = []
        diags = []
        for j in range(self.Ny):
            Rj, sj, cell, face, top, ab = self.col._residual_and_jacobian(np.ascontiguousarray(X[j]))
            R[j * self.nc:(j + 1) * self.nc] = Rj
            scale[j * self.nc:(j + 1) * self.nc] = sj
            abs_.append(ab)
            diags.append((cell, face, top))
        return R, scale, abs_, diags

    def _add_lateral(self, R, scale, x):
        lnp, lnT, u = self.cell_fields(x)
        if not (np.all(np.abs(lnp) < K.LN_LIMIT) and np.all(np.abs(lnT) < K.LN_LIMIT)):
            R[:] = np.nan
            return None
        Re, Rx, Se, Sx, diag = self.lateral(lnp, lnT, u)
        n = self.layout.n
        re, rx = self.rows_e_x
        Rv = R.reshape(self.Ny, self.nc)[:, :n * self.N].reshape(self.Ny, self.N, n)
        Rv[:, :, re] += Re
        Rv[:, :, rx] += Rx
        if scale is not None:
            Sv = scale.reshape(self.Ny, self.nc)[:, :n * self.N].reshape(self.Ny, self.N, n)
            Sv[:, :, re] += Se
            Sv[:, :, rx] += Sx
        return diag

    def residual(self, x):
        """(R, scale): every column's steady rows with the lateral terms added."""
        R, scale, _, _ = self._columns_terms(x)
        self._add_lateral(R, scale, x)
        return R, scale

    def lateral_jacobian(self, x):
        """(rows, cols, values) of d(lateral terms)/dx by coloured central differences:
        the cells' own properties (the equation of state, viscosity, conductivity) at
        +- h for every cell at once, then per colour the assembly with the perturbed
        cells' properties."""
        lnp, lnT, u = self.cell_fields(x)
        Ny, N = lnp.shape
        shape = (Ny, N)

        props = self.properties

        base = props(lnp, lnT)
        buf = tuple(np.empty(shape) for _ in range(4))
        diag = np.empty((Ny, N, len(XK.LAT_NAMES)))

        zc = self.heights_of(base[2])     # held fixed: the heights' Jacobian is left out

        def assemble(pr, uu):
            Re, Rx, Se, Sx = (np.empty(shape) for _ in range(4))
            XK.assemble(*pr, uu, self.dy, self.col.prm, self.wall, Re, Rx, Se, Sx, diag,
                        zc, float(self.tilt))
            return self.row_terms(Re, Rx, pr)

        rows, cols, vals = [], [], []
        nc, NS = self.nc, self.layout.n
        del buf
        for k in range(3):
            if k == 2:
                h = FD_STEP * np.maximum(1.0, np.abs(u))
                plus_p, minus_p = base, base
            else:
                h = np.full(shape, FD_STEP)
                plus_p = props(lnp + h, lnT) if k == 0 else props(lnp, lnT + h)
                minus_p = props(lnp - h, lnT) if k == 0 else props(lnp, lnT - h)
            for mask, rj, ri, sj, si in self._colours:
                if k == 2:
                    Rp = assemble(base, np.where(mask, u + h, u))
                    Rm = assemble(base, np.where(mask, u - h, u))
                else:
                    Rp = assemble(tuple(np.where(mask, a, b) for a, b in zip(plus_p, base)), u)
                    Rm = assemble(tuple(np.where(mask, a, b) for a, b in zip(minus_p, base)), u)
                step = 2.0 * h[sj, si]
                col_index = sj * nc + NS * si + self.inputs[k]
                for slot, which in ((self.rows_e_x[0], 0), (self.rows_e_x[1], 1)):
                    rows.append(rj * nc + NS * ri + slot)
                    cols.append(col_index)
                    vals.append((Rp[which][rj, ri] - Rm[which][rj, ri]) / step)
        return np.concatenate(rows), np.concatenate(cols), np.concatenate(vals)

    def residual_and_jacobian(self, x):
        """(R, scale, J): J a scipy.sparse CSC matrix."""
        R, scale, abs_, _ = self._columns_terms(x)
        if self._add_lateral(R, scale, x) is None or not np.all(np.isfinite(R)):
            R[:] = np.nan
            return R, scale, sp.identity(self.n, format="csc")
        band = np.concatenate([ab.ravel()[self._band_flat] for ab in abs_])
        lr, lc, lv = self.lateral_jacobian(x)
        J = sp.csc_matrix((np.concatenate([band, lv]),
                           (np.concatenate([self._band_rows, lr]),
                            np.concatenate([self._band_cols, lc]))), shape=(self.n, self.n))
        return R, scale, J

    def jacobian(self, x, R):
        return self.residual_and_jacobian(x)[2]

    # ------------------------------------------------------------------ stepper protocol
    def mass(self, x):
        X = self.columns(x)
        return np.concatenate([self.col.mass(np.ascontiguousarray(X[j])) for j in range(self.Ny)])

    def limit(self, x, dx, cap):
        """The column's bound on the steps of ln p, ln T, ln T_h, over every column at once."""
        D = self.columns(dx)
        cells = D[:, :STEADY.n * self.N].reshape(self.Ny, self.N, STEADY.n)
        biggest = max(float(np.max(np.abs(cells[:, :, K.S_LNP]))),
                      float(np.max(np.abs(cells[:, :, K.S_LNT]))),
                      float(np.max(np.abs(D[:, -1]))))
        return dx * (cap / biggest) if biggest > cap else dx

    def admissible(self, x):
        X = self.columns(x)
        return all(self.col.admissible(np.ascontiguousarray(X[j])) for j in range(self.Ny))

    def describe(self, row):
        j, r = divmod(int(row), self.nc)
        equation, cell = self.col.describe(r)
        return f"{equation} of span column {j}", cell

    def per_equation(self, scaled):
        out: dict = {}
        for j in range(self.Ny):
            part = self.col.per_equation(scaled[j * self.nc:(j + 1) * self.nc])
            for k, v in part.items():
                out[k] = max(out.get(k, 0.0), v)
        return out
