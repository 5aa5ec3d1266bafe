"""Files of results: the result contract (.npz / .csv / .nc) and measured profiles.  The
result types (:class:`~ekt_transient.results.Profile`, :data:`~ekt_transient.results.UNITS`,
the headline fields, regimes and validity bounds) are in :mod:`ekt_transient.results`
and re-exported here; the primitives under the files (the atomic writer, NetCDF, the CSV
tables and their JSON sidecars) are in :mod:`ekt_transient.files` and re-exported here.

Every file is written through :func:`~ekt_transient.files.atomic_output`; a ``.csv`` is a
plain table whose metadata is in the sidecar ``x.csv.json``
(:func:`~ekt_transient.files.write_csv`).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import fileio
from ._typing import StrPath
from .files import (  # noqa: F401  (re-exported: the package's writers import them from io)
    ResultFileError,
    atomic_output,
    atomic_write_bytes,
    check_output_folder,
    interrupt_handled,
    load_npz,
    netcdf_attribute,
    not_a,
    npz_bytes,
    read_sidecar,
    read_table,
    shielded,
    sidecar_path,
    write_csv,
    write_netcdf,
)
from .results import (  # noqa: F401  (re-exported: the result types' former home)
    DENSE_TOP,
    DERIVED_FIELDS,
    EXPANDING_DENSITY,
    HEADLINE_FIELDS,
    NEAR_END_GAP,
    PROFILE_FIELDS,
    PROVENANCE_FIELDS,
    REGIME_CODES,
    REGIMES,
    SCALAR_FIELDS,
    TOP_BOUNDS,
    UNITS,
    Profile,
    attributes,
    past_top_bounds,
)

#: the measured fields a data file may hold (z first), and their standard deviations
DATA_FIELDS = ("nu", "u", "T", "p", "s")
DATA_COLUMNS = ("z",) + DATA_FIELDS + tuple(f"{k}_sd" for k in DATA_FIELDS)
CONTROL_META = {"case.mass_holdup": ("M", "mass_holdup"),
                "case.inclination_deg": ("theta", "theta_deg", "inclination_deg"),
                "case.wall_spacing": ("W", "wall_spacing")}


# ------------------------------------------------------------- measured data
@dataclass
class MeasuredProfile:
    """Measured (DEM or experimental) profiles, to overlay or to fit: ``columns`` maps
    some of z, nu, u, T, p, s (z always present) and their standard deviations
    (``u_sd`` ...) to arrays; ``meta`` holds the ``# key = value`` header lines."""
    columns: dict
    label: str
    path: str = ""
    meta: dict = field(default_factory=dict)
    #: the file's columns left out (a result's Q and m, any other name) and what the
    #: control parameters came from: what :meth:`note` tells the user
    ignored: list = field(default_factory=list)
    source: str = ""

    def note(self) -> str:
        """One line: the columns used and ignored, and where M, theta, W came from."""
        used = ", ".join(self.columns)
        left = f"; ignored {', '.join(self.ignored)}" if self.ignored else ""
        return f"data file {self.path}: {self.source or 'measured profiles'}, columns {used}{left}"

    def control(self) -> dict:
        """The control parameters the header gives (``# M = 25``, ``# theta = 30``,
        ``# W = 30``, or their case-file names) as ``case.key`` overrides."""
        out = {}
        for key, names in CONTROL_META.items():
            for name in names:
                if name in self.meta:
                    try:
                        out[key] = float(self.meta[name])
                    except ValueError:
                        raise ResultFileError(f"data file {self.path}: # {name} ="
                                              f" {self.meta[name]!r} is not a number") from None
        return out


def read_measured(path: StrPath, label: str | None = None) -> MeasuredProfile:
    """Read a measured profile: a CSV whose first non-comment line is a header naming any
    of ``z, nu, u, T, p, s`` (``z`` required) and standard deviations ``nu_sd, u_sd, ...``,
    in the package's units (z/d, u/(g d)^1/2, T/(g d), p and s /(rho_p g d)); empty
    fields are missing values.  Metadata: ``label`` names the data in the legend (else the
    file name), ``M``, ``theta``, ``W`` give the run's control parameters (``ekt fit``).
    They are read from the sidecar ``FILE.csv.json`` that :func:`write_measured` writes,
    or from ``# key = value`` lines (``# M = 25``) in a file written by hand (other ``#``
    lines are comments).

    A result of ``ekt steady``/``ekt bvp`` (.npz, .nc, or a .csv with its sidecar) is read
    as data too: its z, nu, u, T, p, s, with its M, theta and W.  Columns of other names
    are left out (``ignored``; :meth:`MeasuredProfile.note` says which were used).

    Raises
    ------
    ResultFileError
        Missing file, repeated columns, no z, no field, or a row that is not numbers.
    """
    path = Path(path)
    if path.suffix.lower() in (".npz", ".nc"):
        return _measured_from_result(read_result(path), path, label)
    header, rows, meta = read_table(path, "data file")
    if meta.get("kind") == "result" or tuple(header) == PROFILE_FIELDS:
        return _measured_from_result(read_result(path), path, label)
    if meta.get("kind") in ("sweep", "branch"):
        raise ResultFileError(f"data file {path} is a {meta['kind']} table, not profiles: give a"
                              " result of ekt steady or measured profiles (z and any of"
                              f" {', '.join(DATA_FIELDS)})")
    unknown = [c for c in header if c not in DATA_COLUMNS]
    if len(set(header)) != len(header):
        raise ResultFileError(f"data file {path}: a column is named twice in {','.join(header)!r}")
    if "z" not in header:
        raise ResultFileError(f"data file {path}: no z column in the header {','.join(header)!r}"
                              f" (columns are z and any of {', '.join(DATA_COLUMNS[1:])})")
    table = [[r[k] for k in header] for r in fileio.read_rows(path, header, rows, "data file")]
    if not table:
        raise ResultFileError(f"data file {path} has no data rows")
    if len(header) - len(unknown) < 2:
        raise ResultFileError(f"data file {path}: no column of {', '.join(DATA_FIELDS)} beside z"
                              f" (its columns: {', '.join(header)})")
    columns = {key: np.asarray(table, dtype=float)[:, i] for i, key in enumerate(header)
               if key not in unknown}
    if not np.all(np.isfinite(columns["z"])):
        raise ResultFileError(f"data file {path}: every row needs a finite z")
    for key in ("format", "kind", "columns", "units"):
        meta.pop(key, None)
    given = [names[0] for key, names in CONTROL_META.items() if any(n in meta for n in names)]
    source = "measured profiles" + (f" ({', '.join(given)} from its metadata)" if given else "")
    return MeasuredProfile(columns, label or str(meta.get("label") or path.stem), str(path), meta,
                           ignored=unknown, source=source)


def _measured_from_result(result: Profile, path: Path, label: str | None) -> MeasuredProfile:
    """A result of ``ekt steady`` (or ``ekt bvp``) as data: its profiles of DATA_FIELDS
    (Q and m are left out), its M, theta, W as the run's control parameters."""
    columns = {k: np.asarray(getattr(result, k), dtype=float) for k in ("z",) + DATA_FIELDS}
    if result.regime == "rest":       # s is NaN and T = 0 in a static pile: not data
        columns.pop("s")
    meta = dict(M=result.M, theta=result.theta_deg, W=result.W)
    return MeasuredProfile(columns, label or result.label or path.stem, str(path), meta,
                           ignored=[k for k in PROFILE_FIELDS if k not in columns],
                           source=f"a result of ekt {result.solver or 'steady'} (M = {result.M:g},"
                                  f" theta = {result.theta_deg:g}, W = {result.W:g})")


def write_measured(path: StrPath, data: MeasuredProfile) -> Path:
    """Write measured profiles as :func:`read_measured` reads them: a header of the
    columns, one row per height (:func:`~ekt_transient.files.write_csv`); the label and ``data.meta`` in the
    sidecar ``path.json``."""
    keys = [k for k in DATA_COLUMNS if k in data.columns]
    meta = {**data.meta, "kind": "measured", "label": data.label}
    return write_csv(path, {k: np.asarray(data.columns[k], dtype=float) for k in keys}, meta,
                     units=UNITS)


def write_result(path: StrPath, result: Profile) -> Path:
    """Write a result through the file layer (:func:`ekt_transient.fileio.write`):
    ``.npz`` (the contract), ``.csv`` (the profiles as a plain table, the scalars, the
    case and the units in the JSON sidecar ``x.csv.json``) or ``.nc`` (NetCDF 3 via scipy,
    readable without xarray).

    Parameters
    ----------
    path : str or pathlib.Path
        Output file; its suffix chooses the format.
    result : Profile
        What to write.

    Returns
    -------
    pathlib.Path
    """
    return fileio.write(result, path)


def read_result(path: StrPath) -> Profile:
    """Read a result written by :func:`write_result` (.npz, .csv or .nc), also in the
    layouts of earlier versions (no ``kind`` in an .npz, ``# key = value`` CSV headers).

    Parameters
    ----------
    path : str or pathlib.Path

    Returns
    -------
    Profile

    Raises
    ------
    ResultFileError
        Missing, unreadable, or not a result (e.g. a history: the message says so).
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in fileio.FORMATS and path.is_file():
        raise ResultFileError(not_a(path, "a result file"))
    if suffix in (".csv", ".nc") and not path.exists():
        raise ResultFileError(f"result file {path} does not exist")
    try:
        ds = fileio.read(path, "result file")
    except ResultFileError:
        raise
    except Exception as exc:
        raise ResultFileError(f"result file {path} cannot be read: {exc}") from None
    if suffix == ".csv" and tuple(ds.variables) != PROFILE_FIELDS:
        raise ResultFileError(f"result file {path}: header must be {','.join(PROFILE_FIELDS)}")
    if suffix == ".nc" and ("z" not in ds or "point" not in ds.dims):
        raise ResultFileError(f"{path} is not a steady result (no profiles along 'point')")
    if ds.kind != "result":
        raise ResultFileError(f"{path} is a {ds.kind} file, not a steady result"
                              + (" (use ekt animate or ekt spacetime)" if ds.kind == "history" else ""))
    if suffix == ".npz":
        missing = [k for k in PROFILE_FIELDS if k not in ds]
        if missing:
            raise ResultFileError(f"result file {path} lacks {', '.join(missing)}")
    return Profile.from_dataset(ds, path, path.stem)
