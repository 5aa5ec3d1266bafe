"""Files: the result contract (.npz / .csv / .nc) and the one atomic writer.

A result (:class:`Profile`) holds 1-D profiles from base to top::

    z, nu, u, T, p, s, Q, m

its scalars ``delta`` (bed-flow interface; NaN when there is no bed), ``h`` (top), ``p_h``
(top load), ``M``, ``theta_deg``, ``W``, ``converged``; the headline numbers ``flux``
(int nu u dz, trapezoid rule on the profile), ``u_top``, ``s0``, ``p0``, ``nu_h``,
``T_base``; its provenance (``case_toml``: the fully resolved case, loadable again;
``version``; ``solver``; ``route``) and solver statistics (``cells``, ``steps``,
``residual``, ``wall_time`` ...).  Every file is written through :func:`atomic_output`.
"""
from __future__ import annotations

import contextlib
import io as _io
import math
import os
import tempfile
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ._version import __version__
from .case import Model

PROFILE_FIELDS = ("z", "nu", "u", "T", "p", "s", "Q", "m")
SCALAR_FIELDS = ("delta", "h", "p_h", "M", "theta_deg", "W", "converged")
HEADLINE_FIELDS = ("flux", "u_top", "s0", "p0", "nu_h", "T_base", "dense_top")
PROVENANCE_FIELDS = ("case_toml", "version", "solver", "route", "regime")
REGIMES = ("bed", "no bed", "rest")
UNITS = dict(z="d", nu="1", u="(g d)^1/2", T="g d", p="rho_p g d", s="rho_p g d",
             Q="rho_p (g d)^3/2", m="rho_p d", delta="d", h="d", p_h="rho_p g d",
             M="rho_p d", theta_deg="degree", W="d", flux="rho_p d (g d)^1/2",
             u_top="(g d)^1/2", s0="rho_p g d", p0="rho_p g d", nu_h="1", T_base="g d")
DENSE_TOP = 0.3   # nu_h above this: outside the dilute-top assumption of (3.12)-(3.14)


class ResultFileError(ValueError):
    """A result file that is missing, unreadable or breaks the contract."""


@dataclass
class Profile:
    """A column state as profiles from base (index 0) to top, its scalars, headline
    numbers and provenance: what ``ekt steady``, ``ekt bvp`` and the end of ``ekt run``
    return.

    Attributes
    ----------
    z, nu, u, T, p, s, Q, m : numpy.ndarray
        Height, volume fraction, velocity, temperature, pressure, shear stress, energy
        flux and partial hold-up from the base (z = 0) to the top (z = h); units in
        ``UNITS``.
    delta, h, p_h : float
        Bed surface (NaN without a bed), top of the flow and top load.
    M, theta_deg, W : float
        The control parameters.
    converged : bool
        Whether the solver met its tolerance.
    stats : dict
        Solver statistics (``cells``, ``steps``, ``residual``, ``wall_time`` ...).
    label : str
        Name used in figures.
    case_toml, solver, route, version : str
        Provenance: the resolved case, the solver (``steady``, ``bvp``, ``physical``), the
        route it took, the package version.
    """
    z: np.ndarray
    nu: np.ndarray
    u: np.ndarray
    T: np.ndarray
    p: np.ndarray
    s: np.ndarray
    Q: np.ndarray
    m: np.ndarray
    delta: float
    h: float
    p_h: float
    M: float
    theta_deg: float
    W: float
    converged: bool
    stats: dict = field(default_factory=dict)
    label: str = ""
    case_toml: str = ""
    solver: str = ""
    route: str = ""
    version: str = __version__
    regime: str = ""

    def __post_init__(self):
        if not self.regime:
            self.regime = "bed" if math.isfinite(self.delta) else "no bed"

    # ---------------------------------------------------------- headline numbers
    @property
    def flux(self) -> float:
        """Mass flux int nu u dz (trapezoid rule on the profile), units rho_p d (g d)^1/2."""
        nu, u, z = (np.asarray(a, dtype=float) for a in (self.nu, self.u, self.z))
        return float(np.sum(0.5 * (nu[1:] * u[1:] + nu[:-1] * u[:-1]) * np.diff(z)))

    @property
    def u_top(self) -> float:
        return float(self.u[-1])

    @property
    def s0(self) -> float:
        """Shear stress at the base."""
        return float(self.s[0])

    @property
    def p0(self) -> float:
        """Pressure at the base."""
        return float(self.p[0])

    @property
    def nu_h(self) -> float:
        """Volume fraction at the top of the collisional flow."""
        return float(self.nu[-1])

    @property
    def T_base(self) -> float:
        return float(self.T[0])

    @property
    def dense_top(self) -> bool:
        """nu_h > 0.3: outside the dilute ballistic top that (3.12)-(3.14) assume (never
        for a column at rest)."""
        return self.regime != "rest" and self.nu_h > DENSE_TOP

    @property
    def model_options(self) -> str:
        """The options of the case's ``[model]`` table that differ from the paper's
        (``case.Model.describe``), read from ``case_toml``; "" for the paper's model."""
        if not self.case_toml:
            return ""
        try:
            table = tomllib.loads(self.case_toml).get("model", {})
            return Model(**table).describe()
        except (tomllib.TOMLDecodeError, TypeError):
            return ""

    @property
    def has_bed(self) -> bool:
        return bool(math.isfinite(self.delta))

    # ------------------------------------------------------------------- views
    def profiles(self) -> dict:
        return {k: np.asarray(getattr(self, k), dtype=float) for k in PROFILE_FIELDS}

    def headline(self) -> dict:
        return {k: getattr(self, k) for k in HEADLINE_FIELDS}

    def scalars(self) -> dict:
        """Every scalar the files carry: contract, headline, provenance, statistics."""
        out = {k: getattr(self, k) for k in SCALAR_FIELDS}
        out.update(self.headline())
        out.update({k: getattr(self, k) for k in PROVENANCE_FIELDS})
        out.update(self.stats)
        return out

    def summary(self) -> str:
        """One line with the regime and the headline numbers (the CLI's summary)."""
        options = self.model_options
        model = f"; model: {options}" if options else ""
        if self.regime == "rest":
            t_stop = self.stats.get("t_stop", math.nan)
            if math.isfinite(t_stop):
                return (f"at rest: the column came to rest at t_stop = {t_stop:.6g} (theta ="
                        f" {self.theta_deg:g} deg); h = {self.h:.3f}, p(0) = {self.p0:.4f}{model}")
            stop = self.stats.get("theta_stop", math.nan)
            where = (f"ends at theta = {stop:.2f} deg" if math.isfinite(stop)
                     else "was not found above this slope")
            return (f"at rest: the flowing branch for M = {self.M:g}, W = {self.W:g} {where}"
                    f" (theta = {self.theta_deg:g} deg); h = {self.h:.3f}, p(0) = {self.p0:.4f}{model}")
        bed = f"delta = {self.delta:.3f}" if self.has_bed else "no bed"
        dense = f", dense top (nu_h = {self.nu_h:.2f})" if self.dense_top else ""
        return (f"{bed}, h = {self.h:.3f}, flux = {self.flux:.4f}, u_top = {self.u_top:.4f}, "
                f"s(0) = {self.s0:.4f}, p(0) = {self.p0:.4f}{dense}{model}")

    def __repr__(self) -> str:
        return (f"Profile({self.label or 'result'}: M={self.M:g}, theta={self.theta_deg:g} deg, "
                f"W={self.W:g}, {self.solver or 'solver?'}, {len(self.z)} points, "
                f"{self.summary()}, converged={self.converged})")

    def to_xarray(self):
        """The profile as an ``xarray.Dataset`` (dimension ``point`` from base to top; the
        scalars as attributes).  Needs xarray (``pip install xarray``)."""
        try:
            import xarray as xr
        except ImportError:
            raise ImportError("to_xarray needs xarray: pip install xarray") from None
        data = {k: ("point", v, {"units": UNITS[k]}) for k, v in self.profiles().items()}
        return xr.Dataset(data, attrs=_attributes(self))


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


def read_measured(path, label=None) -> MeasuredProfile:
    """Read a measured profile: a CSV whose first non-comment line is a header naming any
    of ``z, nu, u, T, p, s`` (``z`` required) and standard deviations ``nu_sd, u_sd, ...``,
    in the package's units (z/d, u/(g d)^1/2, T/(g d), p and s /(rho_p g d)); ``#`` lines
    are comments, ``# key = value`` lines are metadata: ``# label = TEXT`` names the data in
    the legend (else the file name), ``# M = 25``, ``# theta = 30``, ``# W = 30`` give the
    run's control parameters (``ekt fit``); empty fields are missing values.

    Raises
    ------
    ResultFileError
        Missing file, unknown or repeated columns, no z, or a row that is not numbers.
    """
    path = Path(path)
    if not path.is_file():
        raise ResultFileError(f"data file {path} does not exist")
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise ResultFileError(f"data file {path} cannot be read: {exc}") from None
    header, rows, meta = None, [], {}
    for number, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line:
            continue
        if line.startswith("#"):
            key, sep, value = line[1:].partition("=")
            if sep:
                meta[key.strip()] = value.strip()
            continue
        cells = [c.strip() for c in line.split(",")]
        if header is None:
            header = cells
            unknown = [c for c in header if c not in DATA_COLUMNS]
            if unknown:
                raise ResultFileError(
                    f"data file {path}: unknown column{'s' * (len(unknown) > 1)} "
                    f"{', '.join(repr(c) for c in unknown)}; columns are any of "
                    f"{', '.join(DATA_COLUMNS)} (z required)")
            if len(set(header)) != len(header):
                raise ResultFileError(f"data file {path}: a column is named twice in {line!r}")
            if "z" not in header:
                raise ResultFileError(f"data file {path}: no z column in the header {line!r}"
                                      f" (columns are z and any of {', '.join(DATA_COLUMNS[1:])})")
            continue
        if len(cells) != len(header):
            raise ResultFileError(f"data file {path} line {number}: {len(cells)} values for"
                                  f" {len(header)} columns")
        try:
            rows.append([float(c) if c else math.nan for c in cells])
        except ValueError:
            raise ResultFileError(f"data file {path} line {number}: {line!r} is not numbers"
                                  ) from None
    if header is None:
        raise ResultFileError(f"data file {path} has no header line (e.g. z,nu,u)")
    if not rows:
        raise ResultFileError(f"data file {path} has no data rows")
    if len(header) < 2:
        raise ResultFileError(f"data file {path}: only z; add a column of nu, u, T, p or s")
    table = np.asarray(rows, dtype=float)
    columns = {key: table[:, i] for i, key in enumerate(header)}
    if not np.all(np.isfinite(columns["z"])):
        raise ResultFileError(f"data file {path}: every row needs a finite z")
    return MeasuredProfile(columns, label or meta.get("label") or path.stem, str(path), meta)



def write_measured(path, data: MeasuredProfile) -> Path:
    """Write measured profiles as :func:`read_measured` reads them: ``# key = value``
    lines from ``data.meta`` (and the label), a header of its columns, one row per height."""
    keys = [k for k in DATA_COLUMNS if k in data.columns]
    lines = [f"# label = {data.label}"] + [f"# {k} = {v}" for k, v in data.meta.items()
                                           if k != "label"]
    lines.append(",".join(keys))
    table = np.column_stack([np.asarray(data.columns[k], dtype=float) for k in keys])
    lines += [",".join("" if not math.isfinite(v) else repr(float(v)) for v in row) for row in table]
    atomic_write_bytes(path, ("\n".join(lines) + "\n").encode())
    return Path(path)


#: the former name of :class:`Profile` (it is also what physical time and the BVP return)
SteadyResult = Profile


# ------------------------------------------------------------------ writing
@contextlib.contextmanager
def atomic_output(path):
    """Yield a temporary path in the folder of ``path``; on success it is synced and renamed
    to ``path``, so that a reader (or a killed run) never sees a truncated file; on error
    it is removed.  The one place in the package where files are committed."""
    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp" + path.suffix, dir=folder)
    os.close(fd)
    try:
        yield Path(tmp)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; give the file the usual mode
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def atomic_write_bytes(path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (:func:`atomic_output`)."""
    with atomic_output(path) as tmp, open(tmp, "wb") as fh:
        fh.write(data)


def npz_bytes(arrays: dict) -> bytes:
    buffer = _io.BytesIO()
    np.savez(buffer, **arrays)
    return buffer.getvalue()


def check_output_folder(path) -> None:
    """ResultFileError unless the folder of ``path`` exists (checked before any work)."""
    parent = Path(path).parent
    if str(parent) and not parent.is_dir():
        raise ResultFileError(f"output folder {parent} does not exist")


def write_result(path, result: Profile) -> Path:
    """Write a result: ``.npz`` (the contract), ``.csv`` (profiles with a header, scalars
    as ``# key = value`` lines, the case as ``# case_toml | ...`` lines) or ``.nc``
    (NetCDF 3 via scipy, readable without xarray).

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
    path = Path(path)
    suffix = path.suffix.lower()
    check_output_folder(path)
    if suffix == ".npz":
        arrays = result.profiles()
        for key, value in result.scalars().items():
            arrays[key] = np.asarray(value)
        arrays["label"] = np.asarray(result.label)
        atomic_write_bytes(path, npz_bytes(arrays))
    elif suffix == ".csv":
        atomic_write_bytes(path, csv_text(result).encode())
    elif suffix == ".nc":
        write_netcdf_result(path, result)
    else:
        raise ResultFileError(f"output {path}: unknown format {suffix!r}; use .npz, .csv or .nc")
    return path


def csv_text(result: Profile) -> str:
    lines = []
    for key, value in result.scalars().items():
        if key == "case_toml":
            continue
        lines.append(f"# {key} = {value}")
    if result.label:
        lines.append(f"# label = {result.label}")
    lines += [f"# case_toml | {line}" for line in result.case_toml.splitlines()]
    lines.append(",".join(PROFILE_FIELDS))
    table = np.column_stack([result.profiles()[k] for k in PROFILE_FIELDS])
    buffer = _io.StringIO()
    np.savetxt(buffer, table, delimiter=",", fmt="%.17g")
    return "\n".join(lines) + "\n" + buffer.getvalue()


def _attributes(result: Profile) -> dict:
    """Scalars as NetCDF/xarray attributes: numbers as float64 or int, booleans as 0/1."""
    attrs = {"title": "ekt_transient result", "label": result.label}
    for key, value in result.scalars().items():
        if isinstance(value, (bool, np.bool_)):
            attrs[key] = np.int32(bool(value))
        elif isinstance(value, (int, np.integer)):
            attrs[key] = np.int32(value)
        elif isinstance(value, (float, np.floating)):
            attrs[key] = np.float64(value)
        else:
            attrs[key] = str(value)
    return attrs


def netcdf_attribute(value):
    """A value as scipy's NetCDF writer keeps it (float64 stays float64)."""
    if isinstance(value, (float, np.floating)):
        return np.array([value], dtype=np.float64)
    if isinstance(value, (bool, np.bool_, int, np.integer)):
        return np.array([int(value)], dtype=np.int32)
    return str(value)


def write_netcdf(path, dimensions: dict, variables: dict, attributes: dict) -> None:
    """Write NetCDF 3 (scipy.io) atomically: ``dimensions`` name -> size, ``variables``
    name -> (dims, array, units), ``attributes`` name -> value."""
    from scipy.io import netcdf_file

    with atomic_output(path) as tmp:
        with netcdf_file(tmp, "w") as nc:
            for key, value in attributes.items():
                setattr(nc, key, netcdf_attribute(value))
            for name, size in dimensions.items():
                nc.createDimension(name, size)
            for name, (dims, values, units) in variables.items():
                var = nc.createVariable(name, "d", dims)
                var[:] = np.asarray(values, dtype=float)
                var.units = units


def write_netcdf_result(path, result: Profile) -> None:
    profiles = result.profiles()
    write_netcdf(path, {"point": len(result.z)},
                 {k: (("point",), v, UNITS[k]) for k, v in profiles.items()},
                 _attributes(result))


# ------------------------------------------------------------------ reading
def load_npz(path, what: str) -> dict:
    """All arrays of an .npz, or ResultFileError naming ``what`` if missing or unreadable."""
    path = Path(path)
    if not path.exists():
        raise ResultFileError(f"{what} {path} does not exist")
    try:
        with np.load(path, allow_pickle=False) as data:
            return {k: data[k] for k in data.files}
    except Exception as exc:  # zipfile, pickle, value errors: all mean "not our file"
        raise ResultFileError(f"{what} {path} cannot be read: {exc}") from None


def _scalar(value):
    value = np.asarray(value)
    if value.size == 1 and value.ndim == 1:
        value = value.reshape(())
    if value.dtype.kind == "b":
        return bool(value)
    if value.dtype.kind in "iu":
        return int(value)
    if value.dtype.kind == "f":
        return float(value)
    if value.dtype.kind == "S":
        return value.tobytes().decode()
    return str(value)


def _profile_from(path, profiles: dict, scalars: dict, label: str) -> Profile:
    missing = [k for k in SCALAR_FIELDS if k not in scalars]
    if missing:
        raise ResultFileError(f"result file {path} lacks {', '.join(missing)}")
    if len({np.shape(v) for v in profiles.values()}) != 1 or np.ndim(profiles["z"]) != 1:
        raise ResultFileError(f"result file {path}: profiles must be 1-D arrays of one length")
    core = {k: scalars.pop(k) for k in SCALAR_FIELDS}
    core["converged"] = bool(core["converged"])
    provenance = {k: str(scalars.pop(k)) for k in PROVENANCE_FIELDS if k in scalars}
    for k in HEADLINE_FIELDS + ("label", "title"):
        scalars.pop(k, None)   # derived from the profiles on reading
    return Profile(**profiles, **core, **provenance, stats=scalars, label=label)


def _kind_of(contents: dict) -> str:
    if "kind" in contents:
        return str(contents["kind"])
    if "t" in contents and np.ndim(contents.get("z", 0)) == 2:
        return "history"
    return "result"


def read_result(path) -> Profile:
    """Read a result written by :func:`write_result` (.npz, .csv or .nc).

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
    if suffix in (".csv", ".nc"):
        if not path.exists():
            raise ResultFileError(f"result file {path} does not exist")
        try:
            return _read_csv(path) if suffix == ".csv" else _read_netcdf(path)
        except ResultFileError:
            raise
        except Exception as exc:
            raise ResultFileError(f"result file {path} cannot be read: {exc}") from None
    contents = load_npz(path, "result file")
    kind = _kind_of(contents)
    if kind != "result":
        raise ResultFileError(f"{path} is a {kind} file, not a steady result"
                              + (" (use ekt animate or ekt spacetime)" if kind == "history" else ""))
    missing = [k for k in PROFILE_FIELDS if k not in contents]
    if missing:
        raise ResultFileError(f"result file {path} lacks {', '.join(missing)}")
    profiles = {k: np.asarray(contents.pop(k), dtype=float) for k in PROFILE_FIELDS}
    label = str(contents.pop("label", path.stem)) or path.stem
    scalars = {k: _scalar(v) for k, v in contents.items() if np.asarray(v).ndim == 0}
    return _profile_from(path, profiles, scalars, label)


def _parse(value: str):
    if value in ("True", "False"):
        return value == "True"
    try:
        number = float(value)
    except ValueError:
        return value
    return int(number) if value.lstrip("-").isdigit() else number


def _read_csv(path: Path) -> Profile:
    text = path.read_text()
    scalars, label, toml_lines = {}, path.stem, []
    header_line = None
    body = []
    for line in text.splitlines():
        if line.startswith("# case_toml |"):
            toml_lines.append(line[len("# case_toml | "):])
        elif line.startswith("#"):
            key, _, value = line[1:].partition("=")
            key, value = key.strip(), value.strip()
            if key == "label":
                label = value
            else:
                scalars[key] = _parse(value)
        elif header_line is None:
            header_line = line
        elif line.strip():
            body.append(line)
    if header_line is None or tuple(header_line.split(",")) != PROFILE_FIELDS:
        raise ResultFileError(f"result file {path}: header must be {','.join(PROFILE_FIELDS)}")
    table = np.loadtxt(_io.StringIO("\n".join(body)), delimiter=",", ndmin=2)
    profiles = {k: table[:, i] for i, k in enumerate(PROFILE_FIELDS)}
    if toml_lines:
        scalars["case_toml"] = "\n".join(toml_lines) + "\n"
    for key in ("solver", "route", "version"):
        if key in scalars:
            scalars[key] = str(scalars[key])
    return _profile_from(path, profiles, scalars, label)


def _read_netcdf(path: Path) -> Profile:
    from scipy.io import netcdf_file

    with netcdf_file(path, "r", mmap=False) as nc:
        if "z" not in nc.variables or "point" not in nc.dimensions:
            raise ResultFileError(f"{path} is not a steady result (no profiles along 'point')")
        profiles = {k: np.array(nc.variables[k][:], dtype=float) for k in PROFILE_FIELDS}
        scalars = {k: _scalar(v) for k, v in nc._attributes.items()}
    label = str(scalars.pop("label", path.stem)) or path.stem
    return _profile_from(path, profiles, scalars, label)
