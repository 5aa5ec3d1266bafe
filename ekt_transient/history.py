"""Histories of physical-time runs: snapshots at a requested cadence and per-snapshot
diagnostics, written as one ``.npz``.

History contract: ``t`` (K,); (K, N) arrays ``z, nu, u, T, p, s`` at cell centres; (K,)
diagnostics ``delta`` (NaN while there is no bed), ``h``, ``flux`` = int nu u dz,
``mass`` = int nu dz, ``kinetic`` = int nu (u^2 + v^2)/2 dz, ``fluctuation`` =
int (3/2) nu T dz, the energy-budget terms ``production``, ``dissipation``, ``wall_work``,
``top_energy_flux`` (energy fed through the top, -Q_h) and ``top_work`` (s_h u_h),
``theta_deg`` and ``steady_residual``; scalars ``M``, ``W``, ``cells``.
"""
from __future__ import annotations

import math

import numpy as np

from . import kernels as K
from .io import atomic_write_bytes, npz_bytes

SNAPSHOT_FIELDS = ("z", "nu", "u", "T", "p", "s")
DIAGNOSTICS = ("delta", "h", "flux", "mass", "kinetic", "fluctuation", "production",
               "dissipation", "wall_work", "top_energy_flux", "top_work", "theta_deg",
               "steady_residual")


def snapshot(problem, y):
    """Profiles and diagnostics of one state of a TransientProblem."""
    from .steady import interface_height

    N = problem.N
    nu, T, u, v = np.exp(y[0::4]), np.exp(y[1::4]), y[2::4], y[3::4]
    cell = np.empty((N, K.NDIAG_CELL))
    face = np.empty((N + 1, K.NDIAG_FACE))
    top = np.empty(4)
    K.column_terms(nu, T, u, problem.dm, problem.prm, cell, face, top)
    dz = cell[:, K.DZ]
    z = np.cumsum(dz) - 0.5 * dz
    v_centre = 0.5 * (v + np.concatenate([[0.0], v[:-1]]))
    s_cell = 0.5 * (face[1:, K.SFACE] + face[:-1, K.SFACE])
    T_h, nu_h, p_h, u_h = top
    prof = dict(z=z, nu=nu, u=u, T=T, p=cell[:, K.PCELL], s=s_cell)
    delta = interface_height(z, nu, problem.prm[K.NUC])
    diag = dict(
        delta=delta, h=float(np.sum(dz)), flux=float(np.sum(nu * u * dz)),
        mass=float(np.sum(nu * dz)),
        kinetic=float(np.sum(problem.dm * 0.5 * (u ** 2 + v_centre ** 2))),
        fluctuation=float(np.sum(1.5 * problem.dm * T)),
        production=float(np.sum(cell[:, K.PROD])), dissipation=float(np.sum(cell[:, K.GAMMA])),
        wall_work=float(np.sum(cell[:, K.WALLF] * u)),
        top_energy_flux=float(-face[N, K.QFACE]), top_work=float(face[N, K.SFACE] * u_h),
        theta_deg=math.degrees(math.atan2(problem.prm[K.SIN], problem.prm[K.COS])),
        steady_residual=problem.steady_residual(y),
    )
    return prof, diag


class History:
    """Collects snapshots; ``times`` are the output times (the integrator stops on them)."""

    def __init__(self, problem, times):
        self.problem = problem
        self.times = np.asarray(sorted(times), dtype=float)
        self.t = []
        self.profiles = {k: [] for k in SNAPSHOT_FIELDS}
        self.diagnostics = {k: [] for k in DIAGNOSTICS}
        self._next = 0

    def observe(self, t, y, *rest):
        """bdf2 observer: record when an output time is reached; return the next one."""
        while self._next < len(self.times) and t >= self.times[self._next] * (1 - 1e-12) - 1e-300:
            self.record(t, y)
            self._next += 1
        return self.times[self._next] if self._next < len(self.times) else None

    def record(self, t, y):
        prof, diag = snapshot(self.problem, y)
        self.t.append(float(t))
        for k in SNAPSHOT_FIELDS:
            self.profiles[k].append(prof[k])
        for k in DIAGNOSTICS:
            self.diagnostics[k].append(diag[k])

    def arrays(self) -> dict:
        out = {"t": np.asarray(self.t)}
        for k in SNAPSHOT_FIELDS:
            out[k] = np.asarray(self.profiles[k])
        for k in DIAGNOSTICS:
            out[k] = np.asarray(self.diagnostics[k], dtype=float)
        out["M"] = np.asarray(self.problem.M)
        out["W"] = np.asarray(self.problem.case.W)
        out["cells"] = np.asarray(self.problem.N)
        return out

    def write(self, path) -> None:
        atomic_write_bytes(path, npz_bytes(self.arrays()))


def output_times(t_end: float, snapshots: int | None = None, every: float | None = None):
    """Snapshot times including t = 0 and t_end."""
    if every is not None:
        times = list(np.arange(0.0, t_end, every)) + [t_end]
    else:
        k = snapshots or 50
        times = list(np.linspace(0.0, t_end, k))
    return sorted(set(float(t) for t in times))


UNITS = dict(t="(d/g)^1/2", z="d", nu="1", u="(g d)^1/2", T="g d", p="rho_p g d", s="rho_p g d",
             delta="d", h="d", flux="rho_p d (g d)^1/2", mass="rho_p d",
             kinetic="rho_p g d^2", fluctuation="rho_p g d^2", production="rho_p (g d)^3/2",
             dissipation="rho_p (g d)^3/2", wall_work="rho_p (g d)^3/2",
             top_energy_flux="rho_p (g d)^3/2", top_work="rho_p (g d)^3/2", theta_deg="degree",
             steady_residual="1")


def write_netcdf(path, arrays: dict) -> None:
    """The history as NetCDF (classic format via scipy.io): dimensions (time, cell),
    units as attributes; written to a temporary file and renamed."""
    import os
    import tempfile
    from pathlib import Path

    from scipy.io import netcdf_file

    path = Path(path)
    fd, tmp = tempfile.mkstemp(suffix=".nc", dir=path.parent if str(path.parent) else ".")
    os.close(fd)
    try:
        with netcdf_file(tmp, "w") as nc:
            nc.title = "ekt_transient history"
            nc.mass_holdup = float(arrays["M"])
            nc.wall_spacing = float(arrays["W"])
            K, N = arrays["z"].shape
            nc.createDimension("time", K)
            nc.createDimension("cell", N)
            var = nc.createVariable("t", "d", ("time",))
            var[:] = arrays["t"]
            var.units = UNITS["t"]
            for key in SNAPSHOT_FIELDS:
                var = nc.createVariable(key, "d", ("time", "cell"))
                var[:] = arrays[key]
                var.units = UNITS[key]
            for key in DIAGNOSTICS:
                var = nc.createVariable(key, "d", ("time",))
                var[:] = arrays[key]
                var.units = UNITS[key]
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
