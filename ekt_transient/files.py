"""The bottom floor of the package's files: the one atomic writer, ``.npz`` bytes, NetCDF 3
(scipy), and the CSV tables with their JSON sidecars.  :mod:`ekt_transient.io` builds
the result contract on them and re-exports these names.
"""
from __future__ import annotations

import contextlib
import csv
import io as _io
import json
import math
import os
import signal
import tempfile
from pathlib import Path

import numpy as np

from .filekinds import describe_file, not_a  # noqa: F401  (re-exported)


class ResultFileError(ValueError):
    """A result file that is missing, unreadable or breaks the contract."""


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


#: an interrupt received and not yet caught by the package's code: the command line's
#: handler (``cli_args.interrupts``) raises KeyboardInterrupt, and raises it again a moment
#: later while this holds, since Python drops an exception raised inside a finalizer
#: ("Exception ignored in ...") and the command would run on
INTERRUPT = {"pending": False}
RETRY_SECONDS = 0.25


def interrupt_handled() -> None:
    """Where an interrupt is caught and acted on (a run writing its history, the command
    line's last line): no retry is due."""
    INTERRUPT["pending"] = False
    with contextlib.suppress(ValueError):    # not the main thread: no timer of ours
        signal.setitimer(signal.ITIMER_REAL, 0.0)


@contextlib.contextmanager
def shielded():
    """SIGINT and SIGTERM held back while what an interrupted command keeps is made and
    written (a run's history so far): a second Ctrl-C cannot cut it short.  They are
    delivered on exit."""
    sigs = {signal.SIGINT, signal.SIGTERM}
    old = signal.pthread_sigmask(signal.SIG_BLOCK, sigs)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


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


def netcdf_attribute(value):
    """A value as scipy's NetCDF writer keeps it (float64 stays float64)."""
    if isinstance(value, (float, np.floating)):
        return np.array([value], dtype=np.float64)
    if isinstance(value, (bool, np.bool_, int, np.integer)):
        return np.array([int(value)], dtype=np.int32)
    return str(value)


def write_netcdf(path, dimensions: dict, variables: dict, attributes: dict) -> None:
    """Write NetCDF 3 (scipy.io) atomically: ``dimensions`` name -> size, ``variables``
    name -> (dims, array, units) or (dims, array, units, {attribute: text}),
    ``attributes`` name -> value."""
    from scipy.io import netcdf_file

    with atomic_output(path) as tmp:
        with netcdf_file(tmp, "w") as nc:
            for key, value in attributes.items():
                setattr(nc, key, netcdf_attribute(value))
            for name, size in dimensions.items():
                nc.createDimension(name, size)
            for name, (dims, values, units, *extra) in variables.items():
                var = nc.createVariable(name, "d", dims)
                var[:] = np.asarray(values, dtype=float)
                var.units = units
                for key, text in (extra[0] if extra else {}).items():
                    setattr(var, key, text)


def load_npz(path, what: str) -> dict:
    """All arrays of an .npz, or ResultFileError naming ``what`` if missing or unreadable
    (saying what the file is instead, :func:`~ekt_transient.filekinds.describe_file`)."""
    path = Path(path)
    if not path.exists():
        raise ResultFileError(f"{what} {path} does not exist")
    try:
        with open(path, "rb") as fh:
            zipped = fh.read(4) == b"PK\x03\x04"
    except OSError as exc:
        raise ResultFileError(f"{what} {path} cannot be read: {exc.strerror}") from None
    if not zipped:
        raise ResultFileError(not_a(path, f"an .npz {what}"))
    try:
        with np.load(path, allow_pickle=False) as data:
            return {k: data[k] for k in data.files}
    except ValueError as exc:
        if "pickle" in str(exc):
            raise ResultFileError(f"{what} {path} holds pickled Python objects, which"
                                  " ekt_transient does not read (it writes none)") from None
        raise ResultFileError(f"{what} {path} is a damaged .npz file: {exc}") from None
    except Exception as exc:  # zipfile and OS errors: a truncated or damaged file
        raise ResultFileError(f"{what} {path} is a damaged .npz file ({type(exc).__name__}:"
                              f" {exc})") from None


# ------------------------------------------------------------------ CSV tables
#: the text fields of the tables' metadata (every other value is a number or a flag)
TEXT_META = ("kind", "format", "label", "case_toml", "solver", "route", "version", "regime",
             "title", "case", "parameter", "stopped", "error")


def sidecar_path(path) -> Path:
    """Where the metadata of the CSV ``path`` is kept: ``path`` + ``.json``."""
    return Path(str(path) + ".json")


def _csv_cell(value) -> str:
    if isinstance(value, (bool, np.bool_)):
        return str(int(value))
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    if isinstance(value, (float, np.floating)):
        return repr(float(value))          # shortest text that reads back to the same float
    # text cells hold no delimiter, quote or comment sign, so that any CSV reader splits
    # the line alike (numpy.genfromtxt knows no quoting and cuts lines at '#')
    return " ".join(str(value).split()).replace(",", ";").replace('"', "'").replace("#", "")


def _json_ready(value):
    """JSON of strict readers: NaN as null, infinities as "inf" / "-inf"."""
    if isinstance(value, dict):
        return {str(k): _json_ready(v) for k, v in value.items()}
    if isinstance(value, (list, tuple, np.ndarray)):
        return [_json_ready(v) for v in value]
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        value = float(value)
        return value if math.isfinite(value) else (None if math.isnan(value) else
                                                   ("inf" if value > 0 else "-inf"))
    return str(value)


def _from_json(key, value):
    if isinstance(value, dict):
        return {k: _from_json(k, v) for k, v in value.items()}
    if isinstance(value, list):
        return [_from_json(key, v) for v in value]
    if key in TEXT_META:
        return value
    if value is None:
        return math.nan
    return float(value) if value in ("inf", "-inf") else value


def write_csv(path, columns: dict, meta: dict, *, units: dict) -> Path:
    """The package's one CSV writer: a header line naming the columns, then one row per
    entry; nothing else, so that ``numpy.genfromtxt(f, names=True, delimiter=",")`` and
    ``pandas.read_csv(f)`` read it as it is.  Numbers are written to round-trip exactly
    (``nan`` for a missing one), flags as 0/1.  The metadata (``meta``, the column names
    and their units) go to the JSON sidecar :func:`sidecar_path`; both files are
    written through :func:`atomic_output`, the sidecar first.

    Parameters
    ----------
    path : str or pathlib.Path
    columns : dict
        Column name -> sequence (numbers, flags or text), all of one length.
    meta : dict
        JSON-able metadata (``kind`` says what the table is).
    units : dict
        Units by name (``io.UNITS``); the sidecar gives those of the columns.

    Returns
    -------
    pathlib.Path
    """
    names = list(columns)
    cells = [[_csv_cell(v) for v in columns[k]] for k in names]
    text = ",".join(names) + "\n" + "".join(",".join(row) + "\n" for row in zip(*cells))
    side = {"format": "ekt_transient table", **meta, "columns": names,
            "units": {k: units[k] for k in names if k in units}}
    with atomic_output(path) as tmp:
        tmp.write_text(text)
        with atomic_output(sidecar_path(path)) as tmp_meta:
            tmp_meta.write_text(json.dumps(_json_ready(side), indent=1) + "\n")
    return Path(path)


def _parse(value: str):
    if value in ("True", "False"):
        return value == "True"
    try:
        number = float(value)
    except ValueError:
        return value
    return int(number) if value.lstrip("-").isdigit() else number


def read_sidecar(path, what: str = "table") -> dict | None:
    """The metadata of the CSV ``path`` from its sidecar ``path.json``; None without one."""
    side = sidecar_path(path)
    if not side.is_file():
        return None
    try:
        meta = json.loads(side.read_text())
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise ResultFileError(f"{what} {path}: its metadata {side.name} cannot be read:"
                              f" {exc}") from None
    if not isinstance(meta, dict):
        raise ResultFileError(f"{what} {path}: {side.name} is not a JSON object")
    return {k: _from_json(k, v) for k, v in meta.items()}


def read_table(path, what: str = "table") -> tuple[list, list, dict]:
    """``(header, rows, meta)`` of a CSV table the package wrote: the header's names, the
    rows as ``(line number, list of text cells)``, and the metadata from the sidecar (:func:`read_sidecar`),
    or, for a file written before sidecars, from its ``# key = value`` lines (and the
    case from its ``# case_toml | ...`` lines).

    Raises
    ------
    ResultFileError
        Missing or unreadable file, no header, or a sidecar naming other columns.
    """
    path = Path(path)
    if not path.is_file():
        raise ResultFileError(f"{what} {path} does not exist")
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise ResultFileError(f"{what} {path} cannot be read: {exc}") from None
    meta, toml_lines, lines, numbers = {}, [], [], []
    for number, line in enumerate(text.splitlines(), start=1):
        if line.startswith("# case_toml |"):
            toml_lines.append(line[len("# case_toml | "):])
        elif line.lstrip().startswith("#"):
            key, sep, value = line.lstrip()[1:].partition("=")
            if sep:
                meta[key.strip()] = _parse(value.strip())
        elif line.strip():
            lines.append(line)
            numbers.append(number)
    if toml_lines:
        meta["case_toml"] = "\n".join(toml_lines) + "\n"
    if not lines:
        raise ResultFileError(f"{what} {path} has no header line")
    header, *cells = [[c.strip() for c in row] for row in csv.reader(lines)]
    rows = list(zip(numbers[1:], cells))
    side = read_sidecar(path, what)
    if side is not None:
        if side.get("columns", header) != header:
            raise ResultFileError(f"{what} {path}: its metadata {sidecar_path(path).name}"
                                  f" names the columns {','.join(side['columns'])}, the file"
                                  f" {','.join(header)}: they were not written together")
        meta.update(side)
    return header, rows, meta


