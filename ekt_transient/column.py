"""The finite-volume column in the Lagrangian mass coordinate m in [0, M].

Cells have fixed mass ``dm``; heights follow from dz = dm / nu, so mass is conserved
exactly.  The mass grid is graded smoothly (a fixed analytic map, the same for every N) so
that the dilute top (small nu, where a unit of mass is many diameters tall) gets finer
mass cells than the dense bed.

State layouts (:data:`STEADY`, :data:`PHYSICAL`): the unknowns of each cell, cell-major in
one vector, so that every residual of cell i depends on cells i-1, i, i+1 only and the
Jacobian is banded with bandwidth 2 n - 1 on either side of the diagonal.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

# p_h of a dilute top, 2^1/2 / 36 (docs/model.md), used only to grade the grid
DILUTE_TOP_PRESSURE = math.sqrt(2.0) / 36.0


@dataclass(frozen=True)
class Layout:
    """The unknowns of one cell (their names, in storage order) and the equation each
    row of a cell is: the one record that kernels, problems, histories, the benchmarks
    and the Jacobians read.  A state vector holds ``n`` values per cell, cell-major,
    then the ``extras`` (unknowns of the column as a whole, e.g. ln T_h), whose rows are
    the ``extra_equations``."""
    fields: tuple[str, ...]
    equations: tuple[str, ...]
    extras: tuple[str, ...] = ()
    extra_equations: tuple[str, ...] = ()

    @property
    def n(self) -> int:
        return len(self.fields)

    @property
    def bands(self) -> tuple[int, int]:
        """(lower, upper) bandwidths of a three-cell stencil; the extras' rows reach back
        over the two top cells."""
        lower = 2 * self.n if self.extras else 2 * self.n - 1
        return (lower, 2 * self.n - 1)

    def size(self, cells: int) -> int:
        return self.n * cells + len(self.extras)

    def cells_of(self, x: np.ndarray) -> int:
        return (x.shape[0] - len(self.extras)) // self.n

    def index(self, name: str) -> int:
        return self.fields.index(name)

    def view(self, x: np.ndarray, name: str) -> np.ndarray:
        """The values of one cell unknown in every cell (a strided view of ``x``), or of
        an extra (a length-1 view)."""
        cells = self.cells_of(x)
        if name in self.extras:
            k = self.n * cells + self.extras.index(name)
            return x[k:k + 1]
        return x[self.index(name):self.n * cells:self.n]

    def pack(self, cells: int, **values) -> np.ndarray:
        """A state vector from one array (or scalar) per unknown, every unknown given."""
        missing = (set(self.fields) | set(self.extras)) - set(values)
        if missing:
            raise ValueError(f"pack: missing {', '.join(sorted(missing))}")
        x = np.empty(self.size(cells))
        for name, value in values.items():
            self.view(x, name)[:] = value
        return x

    def describe(self, row: int, cells: int) -> tuple[str, int]:
        """(equation name, cell index) of a row of the residual."""
        if row >= self.n * cells:
            return self.extra_equations[row - self.n * cells], cells - 1
        return self.equations[row % self.n], row // self.n


#: steady problem: ln p, ln T, u per cell (nu from the equation of state)
STEADY = Layout(fields=("ln_p", "ln_T", "u"),
                equations=("z-momentum (hydrostatic)", "fluctuation energy", "x-momentum"),
                extras=("ln_T_h",), extra_equations=("top condition (T continuous at h)",))
#: physical time: ln nu, ln T, u per cell and the vertical velocity v at its upper face;
#: ln T_h with the top condition as an algebraic equation (a DAE of index 1)
PHYSICAL = Layout(fields=("ln_nu", "ln_T", "u", "v"),
                  equations=("mass", "fluctuation energy", "x-momentum", "z-momentum"),
                  extras=("ln_T_h",), extra_equations=("top condition (T continuous at h)",))


@dataclass(frozen=True)
class Column:
    """Mass faces from base to top and the derived cell data."""
    faces: np.ndarray   # (N+1,) mass coordinate of faces, 0 .. M

    @property
    def cells(self) -> int:
        return len(self.faces) - 1

    @property
    def dm(self) -> np.ndarray:
        return np.diff(self.faces)

    @property
    def centres(self) -> np.ndarray:
        return 0.5 * (self.faces[1:] + self.faces[:-1])

    @property
    def M(self) -> float:
        return float(self.faces[-1])

    @classmethod
    def graded(cls, M: float, cells: int, grading: float = 0.5, cos_theta: float = 1.0,
               p_top: float = DILUTE_TOP_PRESSURE) -> Column:
        """Faces equally spaced in the blended coordinate

            xi(m) = (1 - g) m / M + g ln(p_base / p(m)) / ln(p_base / p_top),

        with the hydrostatic estimate p(m) = p_top + cos(theta) (M - m).  In a dilute top
        nu ~ p / T, so equal steps in ln p are roughly equal steps in height: ``g`` is the
        share of the cells that resolve the dilute top (g = 0: uniform in mass)."""
        if not 0.0 <= grading <= 1.0:
            raise ValueError(f"grading = {grading} is outside [0, 1]")
        p_base = p_top + cos_theta * M
        m = np.linspace(0.0, M, 20001)
        xi_of_m = ((1.0 - grading) * m / M
                   + grading * np.log(p_base / (p_top + cos_theta * (M - m))) / math.log(p_base / p_top))
        faces = np.interp(np.linspace(0.0, 1.0, cells + 1), xi_of_m, m)
        # polish the interpolated inverse with Newton steps on the exact map
        target = np.linspace(0.0, 1.0, cells + 1)
        for _ in range(4):
            p = p_top + cos_theta * (M - faces)
            xi = (1.0 - grading) * faces / M + grading * np.log(p_base / p) / math.log(p_base / p_top)
            dxi = (1.0 - grading) / M + grading * cos_theta / (p * math.log(p_base / p_top))
            # kept inside [0, M]: in a deep column (M ~ 1e5) the top cells hold less mass
            # than the table's spacing, and a step past M took ln of a negative pressure
            faces = np.clip(faces - (xi - target) / dxi, 0.0, M)
        faces[0], faces[-1] = 0.0, M
        return cls(faces=faces)

def pack(p, T, u, T_h) -> np.ndarray:
    """Steady state vector from p, T, u per cell and the top temperature T_h."""
    return STEADY.pack(len(p), ln_p=np.log(p), ln_T=np.log(T), u=u, ln_T_h=math.log(T_h))


def unpack(x: np.ndarray):
    """(p, T, u) per cell and T_h of a steady state vector."""
    return (np.exp(STEADY.view(x, "ln_p")), np.exp(STEADY.view(x, "ln_T")),
            STEADY.view(x, "u").copy(), float(np.exp(STEADY.view(x, "ln_T_h")[0])))
