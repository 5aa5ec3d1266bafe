"""Histories of physical-time runs: snapshots at a requested cadence and per-snapshot
diagnostics, written as one ``.npz``.

History contract: ``t`` (n_t,); (n_t, N) arrays ``z, nu, u, T, p, s`` at cell centres; (n_t,)
diagnostics ``delta`` (NaN while there is no bed), ``h``, ``flux`` = int nu u dz,
``mass`` = int nu dz, ``kinetic`` = int nu (u^2 + v^2)/2 dz, ``fluctuation`` =
int (3/2) nu T dz, the energy-budget terms ``production``, ``dissipation``, ``wall_work``,
``top_energy_flux`` (energy fed through the top, -Q_h), ``top_work`` (s_h u_h) and
``base_energy_flux`` (fed through the base, Q_0: zero on the paper's adiabatic base),
``theta_deg`` and ``steady_residual``; scalars ``M``, ``W``, ``cells``.

A :class:`History` is both what a run records and what :func:`read_history` returns: its
arrays read by name (``h["t"]``, ``h["nu"]``, ``h.keys()``), ``h.to_xarray()``.
"""
from __future__ import annotations

import math
from collections.abc import Iterable, Iterator
from typing import TYPE_CHECKING, Any

import numpy as np

from . import fileio, kernels
from ._typing import StrPath
from ._version import __version__
from .case import dump_toml
from .dynamics import REST_KINETIC, PhysicalTimeProblem
from .fileio import Dataset
from .fileio.netcdf import global_attributes
from .io import (
    REGIME_CODES,
    UNITS,
    Profile,
    ResultFileError,
    atomic_write_bytes,
    load_npz,
    npz_bytes,
)
from .problem import interface_height

if TYPE_CHECKING:
    import xarray as xr

SNAPSHOT_FIELDS = ("z", "nu", "u", "T", "p", "s")
DIAGNOSTICS = ("delta", "h", "flux", "mass", "kinetic", "fluctuation", "production",
               "dissipation", "wall_work", "top_energy_flux", "top_work", "base_energy_flux",
               "theta_deg", "steady_residual", "regime")


def snapshot(problem: PhysicalTimeProblem, y: np.ndarray) -> tuple[dict, dict]:
    """Profiles and diagnostics of one state of a PhysicalTimeProblem (its energy budget:
    ``ColumnProblem.budget``, the terms ``energy_budget`` gives)."""
    nu, T, u, _ = problem.cell_states(y)
    cell, face, top = problem.state_terms(y)
    dz = cell[:, kernels.DZ]
    z = np.cumsum(dz) - 0.5 * dz
    s_cell = 0.5 * (face[1:, kernels.SFACE] + face[:-1, kernels.SFACE])
    prof = dict(z=z, nu=nu, u=u, T=T, p=cell[:, kernels.PCELL], s=s_cell)
    delta = interface_height(z, nu, problem.prm[kernels.NUC])
    diag = dict(
        delta=delta, h=float(np.sum(dz)), flux=float(np.sum(nu * u * dz)),
        mass=float(np.sum(nu * dz)),
        kinetic=problem.kinetic_energy(y),
        fluctuation=float(np.sum(1.5 * problem.dm * T)),
        theta_deg=problem.theta_deg,
        steady_residual=problem.steady_residual(y),
    )
    budget = problem.budget(u, cell, face, top)
    diag.update({k: budget[k] for k in ("production", "dissipation", "wall_work",
                                        "top_energy_flux", "top_work", "base_energy_flux")})
    at_rest = problem.in_bed(y) and diag["kinetic"] / problem.M < REST_KINETIC
    regime = "rest" if at_rest else (
        "bed" if math.isfinite(delta) else "no bed")
    diag["regime"] = REGIME_CODES[regime]
    return prof, diag


class History:
    """The snapshots of a physical-time run: recorded during the run (``History(problem,
    times)``: ``times`` are the output times, the integrator stops on them) or read from a
    file (:func:`read_history`).

    Its arrays (the history contract, module docstring) read by name as from a dict:
    ``h["t"]``, ``h["nu"][k]``, ``"delta" in h``, ``h.keys()``, ``dict(h)``;
    :meth:`arrays` gives them all, :meth:`to_xarray` as a Dataset, :meth:`write` to a file.
    ``final`` is the last state as a :class:`~ekt_transient.results.Profile` after
    ``controller.run_history`` (None for a history read from a file).
    """

    def __init__(self, problem: PhysicalTimeProblem | None, times: Iterable[float]) -> None:
        self.problem = problem
        self.times = np.asarray(sorted(times), dtype=float)
        # Any: a list while a run records, the array of a history read from a file
        self.t: Any = []
        self.profiles: dict[str, list[np.ndarray]] = {k: [] for k in SNAPSHOT_FIELDS}
        self.diagnostics: dict[str, list[float]] = {k: [] for k in DIAGNOSTICS}
        self._next = 0
        self._stored: dict | None = None  # the arrays of a history read from a file
        # the last state (controller.run_history sets it)
        self.final: Profile | None = None
        self.t_stop = math.nan   # when the column came to rest (controller.RestCriterion)
        self.theta_stop = math.nan   # the slope then
        self.t_no_state = math.nan   # when the top reached the end of its range (the
                                     # mean-free-path top: controller.NoStateCriterion)
        self.t_expanding = math.nan  # when the column was found expanding without bound
        self.failure = ""        # why the run failed, for a history written up to there

    @classmethod
    def from_arrays(cls, arrays: dict) -> History:
        """A history of the arrays of the contract (as a file holds them)."""
        history = cls(None, np.asarray(arrays["t"], dtype=float))
        history._stored = dict(arrays)
        history.t = np.asarray(arrays["t"], dtype=float)
        history._next = len(history.t)
        return history

    def to_checkpoint(self) -> dict[str, np.ndarray]:
        """The history recorded so far as a checkpoint's ``history_*`` arrays
        (:meth:`from_checkpoint` continues from them)."""
        data = {"history_next": np.asarray(self._next), "history_t": np.asarray(self.t)}
        for k in SNAPSHOT_FIELDS:
            data[f"history_{k}"] = np.asarray(self.profiles[k]).reshape(len(self.t), -1)
        for k in DIAGNOSTICS:
            data[f"history_d_{k}"] = np.asarray(self.diagnostics[k], dtype=float)
        return data

    @classmethod
    def from_checkpoint(cls, problem: PhysicalTimeProblem, times: Iterable[float],
                        data: Any) -> History:
        """The history of a run to ``times`` as its checkpoint ``data`` holds it
        (:meth:`to_checkpoint`), recording on from there."""
        history = cls(problem, times)
        history._next = int(data["history_next"])
        history.t = list(map(float, data["history_t"]))
        for k in SNAPSHOT_FIELDS:
            history.profiles[k] = list(data[f"history_{k}"])
        for k in DIAGNOSTICS:
            # (checkpoints from before the base had options lack its flux: zero there)
            history.diagnostics[k] = list(data.get(f"history_d_{k}", np.zeros(len(history.t))))
        return history

    # ---------------------------------------------------------- mapping access
    def keys(self) -> list[str]:
        if self._stored is not None:
            return list(self._stored)
        return ["kind", "t", *SNAPSHOT_FIELDS, *DIAGNOSTICS, *self._metadata()]

    def __getitem__(self, key: str) -> Any:
        if self._stored is not None:
            return self._stored[key]
        if key == "t":
            return np.asarray(self.t)
        if key in self.profiles:
            return np.asarray(self.profiles[key])
        if key in self.diagnostics:
            return np.asarray(self.diagnostics[key], dtype=float)
        if key == "kind":
            return np.asarray("history")
        return self._metadata()[key]

    def __contains__(self, key: object) -> bool:
        return key in self.keys()

    def __iter__(self) -> Iterator[str]:
        return iter(self.keys())

    def get(self, key: str, default: Any = None) -> Any:
        return self[key] if key in self else default

    def __repr__(self) -> str:
        t = np.asarray(self["t"], dtype=float)
        span = f"t = {t[0]:.4g} .. {t[-1]:.4g}" if t.size else "no snapshots"
        label = str(self["label"]) if "label" in self else "history"
        case = "".join(f", {key}={float(self[key]):g}" for key in ("M", "W", "cells")
                       if key in self)
        return f"History({label}: {t.size} snapshots, {span}{case})"

    def _metadata(self) -> dict:
        assert self.problem is not None, "a history read from a file has its metadata stored"
        return {"M": np.asarray(self.problem.M), "W": np.asarray(self.problem.case.W),
                "cells": np.asarray(self.problem.N),
                "case_toml": np.asarray(dump_toml(self.problem.case)),
                "label": np.asarray(self.problem.case.name),
                "version": np.asarray(__version__),
                "t_stop": np.asarray(self.t_stop), "theta_stop": np.asarray(self.theta_stop),
                "t_no_state": np.asarray(self.t_no_state),
                "t_expanding": np.asarray(self.t_expanding),
                "failure": np.asarray(self.failure)}

    def observe(self, t: float, y: np.ndarray, *rest: object) -> float | None:
        """At a stopping point of the run (``controller.Run.observe``): record the snapshots
        due by ``t``; return the next output time (None: none left)."""
        while self._next < len(self.times) and t >= self.times[self._next] * (1 - 1e-12) - 1e-300:
            self.record(t, y)
            self._next += 1
        return self.times[self._next] if self._next < len(self.times) else None

    def record(self, t: float, y: np.ndarray) -> None:
        assert self.problem is not None, "a history read from a file records nothing"
        prof, diag = snapshot(self.problem, y)
        self.t.append(float(t))
        for k in SNAPSHOT_FIELDS:
            self.profiles[k].append(prof[k])
        for k in DIAGNOSTICS:
            self.diagnostics[k].append(diag[k])

    def arrays(self) -> dict:
        """The history contract as arrays (what :meth:`write` stores)."""
        if self._stored is not None:
            return dict(self._stored)
        out = {"kind": np.asarray("history"), "t": np.asarray(self.t)}
        for k in SNAPSHOT_FIELDS:
            out[k] = np.asarray(self.profiles[k])
        for k in DIAGNOSTICS:
            out[k] = np.asarray(self.diagnostics[k], dtype=float)
        out.update(self._metadata())
        return out

    def write(self, path: StrPath) -> None:
        """Write the history: ``.npz`` (the contract) or ``.nc`` (NetCDF)."""
        suffix = str(path).lower().rsplit(".", 1)[-1]
        if suffix == "nc":
            write_history_netcdf(path, self.arrays())
        elif suffix == "npz":
            atomic_write_bytes(path, npz_bytes(self.arrays()))
        else:
            raise ResultFileError(f"history output {path} must end in .npz or .nc")

    def to_xarray(self) -> xr.Dataset:
        """The history as an ``xarray.Dataset`` (:func:`history_to_xarray`)."""
        return history_to_xarray(self.arrays())


def _read_history_netcdf(path) -> dict:
    """The arrays of a NetCDF history (:func:`write_history_netcdf`) under the names of the
    .npz contract."""
    from pathlib import Path

    from scipy.io import netcdf_file

    if not Path(path).exists():
        raise ResultFileError(f"history {path} does not exist")
    try:
        with netcdf_file(path, "r", mmap=False) as nc:
            # the time dimension is "t" (its coordinate); files written before called it "time"
            if "t" not in nc.dimensions and "time" not in nc.dimensions:
                raise ResultFileError(f"{path} is not a history (no time dimension 't'; a steady"
                                      " result? use ekt plot)")
            data = {k: np.array(v[:], dtype=float) for k, v in nc.variables.items()}
            attrs = global_attributes(nc)
    except ResultFileError:
        raise
    except Exception as exc:   # not NetCDF 3, truncated ...
        raise ResultFileError(f"history {path} cannot be read: {exc}") from None

    def attribute(key):
        value = np.asarray(attrs[key])
        return value.tobytes().decode() if value.dtype.kind == "S" else value.reshape(-1)[0]

    data["kind"] = np.asarray("history")
    for key, name in (("M", "mass_holdup"), ("W", "wall_spacing"), ("cells", "cells"),
                      ("case_toml", "case_toml"), ("label", "label"), ("version", "version"),
                      ("t_stop", "t_stop"), ("theta_stop", "theta_stop"),
                      ("t_no_state", "t_no_state"), ("t_expanding", "t_expanding"),
                      ("failure", "failure")):
        if name in attrs:
            data[key] = np.asarray(attribute(name))
    return data


def read_history(path: StrPath) -> History:
    """Read a history written by ``ekt run``: ``.npz`` (``-o``) or NetCDF ``.nc``
    (``--netcdf``); checks the contract.

    Returns
    -------
    History
        Its arrays by name (``h["t"]``, ``h["nu"]`` ...), ``h.to_xarray()``.

    Raises
    ------
    ResultFileError
        Missing, unreadable, or not a history (e.g. a steady result: the message says so).
    """
    if str(path).lower().endswith(".nc"):
        data = _read_history_netcdf(path)
    else:
        data = load_npz(path, "history")
    kind = str(data.get("kind", ""))
    if kind == "result" or (not kind and "t" not in data and "z" in data):
        raise ResultFileError(f"{path} is a steady result, not a history (use ekt plot)")
    if kind and kind != "history":
        raise ResultFileError(f"{path} is a {kind} file, not a history (ekt run -o h.npz"
                              " writes one)")
    if "base_energy_flux" not in data and "t" in data:
        # written before the base had options: the paper's adiabatic base fed nothing
        data["base_energy_flux"] = np.zeros(np.shape(data["t"]))
    if "regime" not in data and "t" in data and "delta" in data:
        # written before snapshots carried their regime: bed or not, from delta
        data["regime"] = np.where(np.isfinite(data["delta"]), 1.0, 0.0)
    missing = [k for k in ("t",) + SNAPSHOT_FIELDS + DIAGNOSTICS if k not in data]
    if missing:
        raise ResultFileError(f"history {path} lacks {', '.join(missing)}")
    if data["t"].size == 0:
        raise ResultFileError(f"history {path} has no snapshots")
    return History.from_arrays(data)


def output_times(t_end: float, snapshots: int | None = None, every: float | None = None,
                 corners: Iterable[float] = (), log: bool = False) -> list[float]:
    """Snapshot times including t = 0 and t_end: ``snapshots`` evenly spaced (default 50),
    or every ``every``, or (``log``) ``snapshots`` spaced evenly in ln t from t_end / 10^4,
    where a run that settles changes fastest; with the ``corners`` of a slope schedule
    inside (0, t_end) added, so that every change of the schedule is a snapshot."""
    if every is not None:
        # (arange's last point can fall a rounding error short of t_end: not a snapshot)
        times = [t for t in np.arange(0.0, t_end, every) if t < t_end * (1 - 1e-9)] + [t_end]
    elif log:
        k = snapshots or 50
        times = [0.0] + list(np.geomspace(t_end * 1e-4, t_end, k - 1))
    else:
        k = snapshots or 50
        times = list(np.linspace(0.0, t_end, k))
    times += [float(c) for c in corners if 0.0 < c < t_end]
    return sorted(set(float(t) for t in times))


def _history_attributes(arrays: dict) -> dict:
    attrs = {"title": "ekt_transient history", "mass_holdup": float(arrays["M"]),
             "wall_spacing": float(arrays["W"]), "cells": int(arrays["cells"])}
    theta = np.asarray(arrays["theta_deg"], dtype=float)
    attrs["inclination_deg_final"] = float(theta[-1])
    for key in ("case_toml", "label", "version", "failure"):
        if key in arrays and str(arrays[key]):
            attrs[key] = str(arrays[key])
    for key in ("t_stop", "theta_stop", "t_no_state", "t_expanding"):
        if key in arrays:
            attrs[key] = float(arrays[key])
    if "case_toml" in arrays:
        import tomllib

        material = tomllib.loads(str(arrays["case_toml"])).get("material", {})
        for key, value in material.items():
            attrs[f"material_{key}"] = float(value)
    return attrs


def history_dataset(arrays: dict) -> Dataset:
    """A history's arrays as the file layer's Dataset (what its NetCDF holds): dimensions
    (t, cell) with ``t`` the coordinate variable of its dimension and ``z`` (t, cell) named
    as the coordinate of the profiles (CF ``coordinates``), units per variable, theta(t)
    as the variable ``theta_deg``, the case (``case_toml``), the material and the control
    parameters as attributes."""
    ds = Dataset("history", attrs=_history_attributes(arrays))
    ds.add("t", ("t",), np.asarray(arrays["t"], dtype=float), UNITS["t"])
    for k in SNAPSHOT_FIELDS:
        ds.add(k, ("t", "cell"), np.asarray(arrays[k], dtype=float), UNITS[k],
               **({} if k == "z" else {"coordinates": "z"}))
    for k in DIAGNOSTICS:
        ds.add(k, ("t",), np.asarray(arrays[k], dtype=float), UNITS[k])
    return ds


def write_history_netcdf(path: StrPath, arrays: dict) -> None:
    """The history as NetCDF 3 (scipy.io) through the file layer (:func:`history_dataset`),
    written atomically.  ``xarray.open_dataset`` gives the Dataset of :meth:`History.to_xarray`."""
    fileio.write(history_dataset(arrays), path, "history output")


def history_to_xarray(arrays: dict) -> xr.Dataset:
    """A history's arrays as an ``xarray.Dataset`` (needs xarray): dimensions (t, cell);
    ``t`` is the coordinate of its own dimension (``ds.sel(t=10.0)``, ``ds.interp(t=...)``)
    and ``z`` (t, cell), the heights of the cell centres, the coordinate of the profiles
    (it moves with the column, so it cannot be a dimension)."""
    try:
        import xarray as xr
    except ImportError:
        raise ImportError("to_xarray needs xarray: pip install xarray") from None
    data: dict[str, tuple] = {k: (("t", "cell"), arrays[k], {"units": UNITS[k]})
                              for k in SNAPSHOT_FIELDS if k != "z"}
    data.update({k: ("t", arrays[k], {"units": UNITS[k]}) for k in DIAGNOSTICS})
    coords = {"t": ("t", arrays["t"], {"units": UNITS["t"]}),
              "z": (("t", "cell"), arrays["z"], {"units": UNITS["z"]})}
    return xr.Dataset(data, coords=coords, attrs=_history_attributes(arrays))
