"""The finite-volume column in the Lagrangian mass coordinate m in [0, M].

Cells have fixed mass ``dm``; heights follow from dz = dm / nu, so mass is conserved
exactly.  The mass grid is graded smoothly (a fixed analytic map, the same for every N) so
that the dilute top (small nu, where a unit of mass is many diameters tall) gets finer
mass cells than the dense bed.

State layout: per cell ``(ln p, ln T, u)`` (nu follows from the equation of state), cell-major in one vector of length 3 N, so
that every residual of cell i depends on cells i-1, i, i+1 only (bandwidth 5).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

NVAR = 3
# p_h of a dilute top, 2^1/2 / 36 (MODEL.md), used only to grade the grid
DILUTE_TOP_PRESSURE = math.sqrt(2.0) / 36.0
LN_P, LN_T, VEL = 0, 1, 2
FIELD_NAMES = ("pressure", "temperature", "velocity")
EQUATION_NAMES = ("z-momentum (hydrostatic)", "fluctuation energy", "x-momentum")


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
               p_top: float = DILUTE_TOP_PRESSURE) -> "Column":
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
            faces = faces - (xi - target) / dxi
        faces[0], faces[-1] = 0.0, M
        return cls(faces=faces)

def pack(p, T, u) -> np.ndarray:
    x = np.empty(NVAR * len(p))
    x[LN_P::NVAR], x[LN_T::NVAR], x[VEL::NVAR] = np.log(p), np.log(T), u
    return x


def unpack(x: np.ndarray):
    """(p, T, u) per cell."""
    return np.exp(x[LN_P::NVAR]), np.exp(x[LN_T::NVAR]), x[VEL::NVAR].copy()
