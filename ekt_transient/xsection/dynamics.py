"""The cross-section in physical time: every column's unsteady balances (the column's
``dynamics.PhysicalTimeProblem``: ln nu, ln T, u, v per cell and ln T_h, the z-momentum
with its vertical motion) plus the lateral terms of the energy and x-momentum rows,
marched by the same ``timestepper.BDF2`` as the column through its sparse linear algebra
(``timestepper.TimeProblem``).  As in the steady problem there is no lateral mass flux
(docs/cross_section.md, section 2): each column keeps its mass exactly."""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from .. import kernels as K
from ..column import PHYSICAL
from ..dynamics import PhysicalTimeProblem
from . import kernels as XK
from .problem import CrossSection


class CrossSectionTime(CrossSection):
    """dy/dt = f(y) of the cross-section: the columns' physical-time states one after
    another (column.PHYSICAL per column).  Parameters as :class:`CrossSection`."""

    layout = PHYSICAL
    inputs = (K.T_LNNU, K.T_LNT, K.T_U)
    rows_e_x = (K.T_LNT, K.T_U)

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.mass = np.tile(self.col.mass, self.Ny)

    @staticmethod
    def column_problem(case, cells, temperature_lag):
        return PhysicalTimeProblem.for_case(case, cells)

    def properties(self, a, b):
        out = tuple(np.empty(a.shape) for _ in range(6))
        XK.cell_properties_nu(a, b, self.col.dm, self.col.prm, *out)
        return out

    def row_terms(self, Re, Rx, props):
        """d ln T / dt and du/dt of the lateral terms: the energy over (3/2) dm T, the
        force over dm (kernels.physical_rows)."""
        T = props[1]
        dm = self.col.dm[None, :]
        return Re / (1.5 * dm * T), Rx / dm

    # ---- timestepper.TimeProblem
    def set_time(self, t: float) -> None:
        self.col.set_time(t)

    def rhs(self, y):
        Y = self.columns(y)
        f = np.concatenate([self.col.rhs(np.ascontiguousarray(Y[j])) for j in range(self.Ny)])
        if np.all(np.isfinite(f)):
            if self._add_lateral(f, None, y) is None:
                f[:] = np.nan
        return f

    def rhs_and_jacobian(self, y):
        Y = self.columns(y)
        fs, abs_ = [], []
        for j in range(self.Ny):
            fj, ab = self.col.rhs_and_jacobian(np.ascontiguousarray(Y[j]))
            fs.append(fj)
            abs_.append(ab)
        f = np.concatenate(fs)
        if not np.all(np.isfinite(f)) or self._add_lateral(f, None, y) is None:
            f[:] = np.nan
            return f, sp.identity(self.n, format="csc")
        band = np.concatenate([ab.ravel()[self._band_flat] for ab in abs_])
        lr, lc, lv = self.lateral_jacobian(y)
        J = sp.csc_matrix((np.concatenate([band, lv]),
                           (np.concatenate([self._band_rows, lr]),
                            np.concatenate([self._band_cols, lc]))), shape=(self.n, self.n))
        return f, J

    def error_weights(self, y, rtol):
        Y = self.columns(y)
        return np.concatenate([self.col.error_weights(np.ascontiguousarray(Y[j]), rtol)
                               for j in range(self.Ny)])

    def admissible(self, y):
        Y = self.columns(y)
        return all(self.col.admissible(np.ascontiguousarray(Y[j])) for j in range(self.Ny))

    def heights(self, y) -> np.ndarray:
        """h(y) of every column: the sum of its cells' dm / nu."""
        Y = self.columns(y)
        nu = np.exp(Y[:, :PHYSICAL.n * self.N].reshape(self.Ny, self.N, PHYSICAL.n)[:, :, K.T_LNNU])
        return np.sum(self.col.dm[None, :] / nu, axis=1)
