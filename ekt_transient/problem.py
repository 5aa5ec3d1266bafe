"""What every problem on the column shares: the case, the mass grid, the kernels'
parameter vector, the profile assembly of the result contract and the steady residual
measure.  The steady problem (``steady.py``) and the physical-time problem
(``dynamics.py``) derive from :class:`ColumnProblem` as equals.
"""
from __future__ import annotations

import math

import numpy as np

from . import kernels
from .banded import BandedLinearAlgebra
from .case import CONTROLS, Case, dump_toml
from .column import STEADY, Column
from .results import Profile


class ColumnProblem(BandedLinearAlgebra):
    """The case, the mass grid and the kernels' parameter vector (own to this problem);
    its Jacobians are band matrices, factored by ``banded.BandedLU`` (the steppers'
    ``factor`` hook).

    Parameters
    ----------
    case : Case
        The validated case.
    column : Column
        The Lagrangian mass grid.
    eta_n_max : float
        Bound on the viscosity of the viscous normal stress (physical time only).
    """

    def __init__(self, case: Case, column: Column, eta_n_max: float = 1e300):
        self.case = case
        self.column = column
        self.prm = kernels.make_params(case.material, case.theta, case.W, eta_n_max, case.model)
        self.dm = column.dm
        self.mc = column.centres
        self.M = column.M
        self.N = column.cells
        self._theta_deg = case.theta_deg

    @property
    def theta_deg(self) -> float:
        """The slope the kernels currently see (a slope schedule moves it)."""
        return self._theta_deg

    def set_inclination(self, theta_deg: float) -> None:
        """The current slope of a slope schedule: sin, cos, tan in the kernels.  The case
        keeps its schedule; to change the case's angle use :meth:`set_parameter`."""
        self._theta_deg = float(theta_deg)
        kernels.set_inclination(self.prm, theta_deg)

    def parameter(self, name: str) -> float:
        """The current value of the control parameter ``name`` ("theta" in degrees, "M",
        "W"), as the kernels see it."""
        if name == "theta":
            return self.theta_deg
        if name == "W":
            return float(self.prm[kernels.WALL])
        if name == "M":
            return float(self.M)
        raise ValueError(f"parameter = {name!r}; allowed: {', '.join(CONTROLS)}")

    def set_parameter(self, name: str, value: float) -> None:
        """Set the control parameter ``name`` ("theta" in degrees, or "W") in the kernels'
        parameters and in ``case`` together, so that the results' labels and
        ``case_toml`` say what the kernels use.

        Raises
        ------
        case.CaseError
            ``value`` is outside the field's range (nothing is changed).
        ValueError
            ``name`` is not "theta" or "W" (M sets the mass grid: a new problem, e.g.
            ``SteadyProblem.with_mass``).
        """
        if name not in ("theta", "W"):
            raise ValueError(f"parameter = {name!r}; allowed: theta, W (M sets the mass"
                             " grid: make a new problem)")
        value = float(value)
        current = self.case.theta_deg if name == "theta" else self.case.W
        if value == self.parameter(name) and value == current:
            return
        self.case = self.case.with_control(**{name: value})  # validates
        if name == "theta":
            self.set_inclination(value)
        else:
            self.prm[kernels.WALL] = value

    def top_point(self, T_h: float) -> tuple[float, float]:
        """(nu_h, p_h) of the top condition at T_h: (3.12) with (2.1), or the fixed load
        with nu_h from the equation of state at (p_h, T_h)."""
        nu_h, p_h = kernels.top_state(T_h, self.prm)
        if not math.isfinite(nu_h):
            nu_h = float(kernels.nu_of_pressure(p_h, T_h, self.prm))
        return float(nu_h), float(p_h)

    def collisional_top(self, ln_T_h: float) -> bool:
        """nu_h < nu_c at the top temperature exp(ln_T_h), by the top condition
        (:meth:`top_point`): a top at nu_c is where the flowing branch ends (both problems'
        admissibility)."""
        return bool(self.top_point(math.exp(ln_T_h))[0] < self.prm[kernels.NUC])

    def top_temperature(self, nu, T) -> float:
        """T_h of the top condition for given cell states (``kernels.top_extrapolation``):
        the value the unknown ln T_h takes at any converged state."""
        with np.errstate(all="ignore"):
            lnT1, lnT2, dz1, dz2 = kernels.top_cells(nu, T, self.dm)
            return float(math.exp(kernels.top_extrapolation(lnT1, lnT2, dz1, dz2)))

    def steady_residual_norm(self, p, T, u, T_h) -> float:
        """Max local relative residual of the steady equations at cell states (p, T, u)
        and top temperature T_h: the measure ``ekt steady`` converges on, for any problem
        on this column."""
        x = STEADY.pack(self.N, ln_p=np.log(p), ln_T=np.log(T), u=u, ln_T_h=np.log(T_h))
        R = np.empty(x.size)
        scale = np.empty(x.size)
        cell = np.empty((self.N, kernels.NDIAG_CELL))
        face = np.empty((self.N + 1, kernels.NDIAG_FACE))
        top = np.empty(kernels.NTOP)
        kernels.evaluate(x, self.dm, self.mc, self.M, self.prm, R, scale, cell, face, top)
        return float(np.max(np.abs(R) / np.maximum(scale, 1e-300)))

    def profiles(self, nu, T, u, cell, face, top, base):
        """The result contract's profiles (base, cell centres, top) from the cell states and
        the diagnostics of ``kernels.column_terms``; ``base`` = (nu, T, p) at z = 0.
        Returns (profiles, h, delta)."""
        dz = cell[:, kernels.DZ]
        z_faces = np.concatenate([[0.0], np.cumsum(dz)])
        h = float(z_faces[-1])
        T_h, nu_h, p_h, u_h = (top[k] for k in (kernels.TOP_TH, kernels.TOP_NUH,
                                                 kernels.TOP_PH, kernels.TOP_UH))
        if not math.isfinite(nu_h):
            nu_h = self.top_point(T_h)[0]        # the fixed load's (kernels.top_state)
        nu_base, T_base, p_base = base
        s_face, Q_face = face[:, kernels.SFACE], face[:, kernels.QFACE]

        # the slip velocity on a bumpy base: the half cell's shear rate S_b / eta_0 below u_0
        u_base = (0.0 if self.prm[kernels.BASE] == 0.0
                  else float(u[0] - s_face[0] * 0.5 * dz[0] / cell[0, kernels.ETA]))

        def at_centres(f):
            return np.concatenate([[f[0]], 0.5 * (f[1:] + f[:-1]), [f[-1]]])

        prof = dict(
            z=np.concatenate([[0.0], z_faces[:-1] + 0.5 * dz, [h]]),
            nu=np.concatenate([[nu_base], nu, [nu_h]]),
            u=np.concatenate([[u_base], u, [u_h]]),
            T=np.concatenate([[T_base], T, [T_h]]),
            p=np.concatenate([[p_base], cell[:, kernels.PCELL], [p_h]]),
            s=at_centres(s_face),
            Q=at_centres(Q_face),
            m=np.concatenate([[0.0], self.mc, [self.M]]),
        )
        return prof, h, interface_height(prof["z"], prof["nu"], self.prm[kernels.NUC])

    def budget(self, u, cell, face, top) -> dict[str, float]:
        """The energy budget of a state from its terms (cell, face, top: as the kernels
        give them, ``kernels.column_terms``) and the cell velocities u: the power of
        gravity, the sidewall friction's work, the shear work on the faces below the top,
        production and dissipation of fluctuation energy, the energy flux into the column
        at the top (-Q_h) and at the base, the top traction's work s_h u_h.  Both
        problems' ``energy_budget`` and the history's snapshots read it."""
        N = self.N
        return dict(
            gravity=float(self.prm[kernels.SIN] * np.sum(self.dm * u)),
            wall_work=float(np.sum(cell[:, kernels.WALLF] * u)),
            shear_work=float(np.sum(face[:N, kernels.WORK])),
            production=float(np.sum(cell[:, kernels.PROD])),
            dissipation=float(np.sum(cell[:, kernels.GAMMA])),
            top_energy_flux=float(-face[N, kernels.QFACE]),
            top_work=float(face[N, kernels.SFACE] * top[kernels.TOP_UH]),
            base_energy_flux=float(face[0, kernels.QFACE]))

    def make_profile(self, prof, h, delta, p_h, converged, stats, solver, route="",
                     label="") -> Profile:
        """A :class:`~ekt_transient.results.Profile` with this problem's case and provenance."""
        return Profile(**prof, delta=delta, h=h, p_h=float(p_h), M=self.M,
                       theta_deg=self.theta_deg, W=self.case.W, converged=bool(converged),
                       stats=stats, label=label, case_toml=dump_toml(self.case),
                       solver=solver, route=route)


def interface_height(z, nu, nu_c):
    """Height of the bed surface, where nu falls through nu_c (topmost crossing); NaN when
    there is no bed.

    Just above the bed the collisional cells sit within ~1e-6 of nu_c (the near-singular
    layer, docs/model.md), so interpolating nu across the crossing would put the interface
    on a cell centre.  Instead the smooth bed profile is extrapolated linearly from its two
    top cells up to nu_c, clipped to the crossing interval."""
    above = nu >= nu_c
    if not above.any():
        return math.nan
    k = int(np.nonzero(above)[0][-1])
    if k == len(z) - 1:
        return float(z[-1])
    crossing = z[k] + (nu[k] - nu_c) / (nu[k] - nu[k + 1]) * (z[k + 1] - z[k])
    if k >= 1 and above[k - 1] and nu[k - 1] > nu[k]:
        extrapolated = z[k] + (nu[k] - nu_c) * (z[k] - z[k - 1]) / (nu[k - 1] - nu[k])
        return float(min(max(extrapolated, z[k]), z[k + 1]))
    return float(crossing)
