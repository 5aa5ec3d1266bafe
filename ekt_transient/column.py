"""The finite-volume column in the Lagrangian mass coordinate m in [0, M].

Cells have fixed mass ``dm``; heights follow from dz = dm / nu, so mass is conserved
exactly.  The mass grid is graded smoothly so that the dilute top (small nu, where a unit
of mass is many diameters tall) gets finer mass cells than the dense bed.

State layout: per cell ``(ln p, ln T, u)`` (nu follows from the equation of state), cell-major in one vector of length 3 N, so
that every residual of cell i depends on cells i-1, i, i+1 only (bandwidth 5).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

NVAR = 3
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
    def graded(cls, M: float, cells: int, grading: float = 0.2) -> "Column":
        """Cells whose mass falls geometrically-smoothly from base to top:
        dm/dxi ∝ exp(-a xi), with dm_top / dm_base = grading."""
        xi = np.linspace(0.0, 1.0, cells + 1)
        if abs(grading - 1.0) < 1e-12:
            faces = M * xi
        else:
            a = -math.log(grading)
            faces = M * (1.0 - np.exp(-a * xi)) / (1.0 - math.exp(-a))
        faces[0], faces[-1] = 0.0, M
        return cls(faces=faces)


def pack(p, T, u) -> np.ndarray:
    x = np.empty(NVAR * len(p))
    x[LN_P::NVAR], x[LN_T::NVAR], x[VEL::NVAR] = np.log(p), np.log(T), u
    return x


def unpack(x: np.ndarray):
    """(p, T, u) per cell."""
    return np.exp(x[LN_P::NVAR]), np.exp(x[LN_T::NVAR]), x[VEL::NVAR].copy()
