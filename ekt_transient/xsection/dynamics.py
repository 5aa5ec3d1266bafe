"""The cross-section in physical time: every column's unsteady balances (the column's
``dynamics.PhysicalTimeProblem``: ln nu, ln T, u, v per cell and ln T_h, the z-momentum
with its vertical motion) plus the lateral terms of the energy and x-momentum rows,
marched by the same ``bdf2.BDF2`` as the column through its sparse linear algebra
(``bdf2.TimeProblem``).  As in the steady problem there is no lateral mass flux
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
    # TimeProblem.mass is an array (1: differential rows, 0: the top condition), where the
    # steady problem's is a method of the state
    mass: np.ndarray  # type: ignore[assignment]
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

    # ---- bdf2.TimeProblem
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


def steady_state_of(problem: CrossSectionTime, y) -> np.ndarray:
    """The steady cross-section state (``CrossSection`` layout: ln p, ln T, u, ln T_h per
    column) of a physical-time state: p from the equation of state of each cell."""
    from ..column import STEADY

    Y = problem.columns(y)
    out = []
    for j in range(problem.Ny):
        nu, T, u, _ = problem.col.cell_states(np.ascontiguousarray(Y[j]))
        p = np.array([K.cell_pressure(a, b, problem.col.prm) for a, b in zip(nu, T)])
        out.append(STEADY.pack(problem.N, ln_p=np.log(p), ln_T=np.log(T), u=u,
                               ln_T_h=float(Y[j, -1])))
    return np.concatenate(out)


def run_cross_section(case, span_cells: int, cells: int, t_end: float, half: bool = True,
                      walls: str = "jenkins", y0=None, outputs: int = 50, options=None,
                      progress=None, **wall):
    """March the cross-section of ``case`` (a slope schedule followed, e.g.
    ``controller.dem_protocol``) from ``y0`` (default: the loose packing in every column)
    to ``t_end`` with BDF2.  Returns (problem, final BDF2State, history) with the history
    a dict of arrays at ``outputs`` times: t, flux (span-averaged int nu u dz), mean h,
    u_top at the centre and at the wall, max over columns of the steady residual is left to
    the caller (``steady_state_of`` and ``CrossSection.residual``)."""
    from ..bdf2 import BDF2, TimeOptions
    from ..column import PHYSICAL
    from .problem import column_case

    problem = CrossSectionTime(case, span_cells, cells, half=half, walls=walls, **wall)
    if y0 is None:
        column = PhysicalTimeProblem.for_case(column_case(case), cells)
        y0 = problem.extrude(column.loose_packing())
    stepper = BDF2.start(problem, y0, 0.0, options or TimeOptions())
    hist: dict = {k: [] for k in ("t", "flux", "h", "u_top_centre", "u_top_wall")}
    dm = problem.col.dm
    for t in np.linspace(0.0, t_end, outputs + 1)[1:]:
        stepper.advance_to(float(t), progress)
        Y = problem.columns(stepper.y)
        u = Y[:, K.T_U:PHYSICAL.n * cells:PHYSICAL.n]
        hist["t"].append(stepper.t)
        hist["flux"].append(float(np.mean(np.sum(dm[None, :] * u, axis=1))))
        hist["h"].append(float(np.mean(problem.heights(stepper.y))))
        hist["u_top_centre"].append(float(u[0, -1]))
        hist["u_top_wall"].append(float(u[-1, -1]))
    return problem, stepper.state, {k: np.array(v) for k, v in hist.items()}
