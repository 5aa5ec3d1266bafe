"""Files: the steady-result contract (.npz / .csv), written atomically.

A steady result is an ``.npz`` holding 1-D arrays from base to top::

    z, nu, u, T, p, s, Q, m

and scalars ``delta`` (bed-flow interface; NaN when there is no bed), ``h`` (top),
``p_h`` (top load), ``M``, ``theta_deg``, ``W``, ``converged``, plus solver statistics
(any further scalar, e.g. ``steps``, ``newton_iterations``, ``wall_time``, ``residual``).
"""
from __future__ import annotations

import io as _io
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

PROFILE_FIELDS = ("z", "nu", "u", "T", "p", "s", "Q", "m")
SCALAR_FIELDS = ("delta", "h", "p_h", "M", "theta_deg", "W", "converged")


class ResultFileError(ValueError):
    """A result file that is missing, unreadable or breaks the contract."""


@dataclass
class SteadyResult:
    """Profiles of a steady state from base (index 0) to top, and its scalars."""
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

    def profiles(self) -> dict:
        return {k: np.asarray(getattr(self, k), dtype=float) for k in PROFILE_FIELDS}

    def scalars(self) -> dict:
        out = {k: getattr(self, k) for k in SCALAR_FIELDS}
        out.update(self.stats)
        return out


def atomic_write_bytes(path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file in the same folder and a rename,
    so that a reader (or a killed run) never sees a truncated file."""
    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=folder)
    try:
        umask = os.umask(0)
        os.umask(umask)
        os.fchmod(fd, 0o666 & ~umask)  # mkstemp makes 0600; give the file the usual mode
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def npz_bytes(arrays: dict) -> bytes:
    buffer = _io.BytesIO()
    np.savez(buffer, **arrays)
    return buffer.getvalue()


def write_result(path, result: SteadyResult) -> Path:
    """Write a steady result: ``.npz`` (the contract) or ``.csv`` (profiles with a header,
    scalars as ``# key = value`` comment lines)."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".npz":
        arrays = result.profiles()
        for key, value in result.scalars().items():
            arrays[key] = np.asarray(value)
        arrays["label"] = np.asarray(result.label)
        atomic_write_bytes(path, npz_bytes(arrays))
    elif suffix == ".csv":
        atomic_write_bytes(path, csv_text(result).encode())
    else:
        raise ResultFileError(f"output {path}: unknown format {suffix!r}; use .npz or .csv")
    return path


def csv_text(result: SteadyResult) -> str:
    lines = [f"# {key} = {value}" for key, value in result.scalars().items()]
    if result.label:
        lines.append(f"# label = {result.label}")
    lines.append(",".join(PROFILE_FIELDS))
    table = np.column_stack([result.profiles()[k] for k in PROFILE_FIELDS])
    buffer = _io.StringIO()
    np.savetxt(buffer, table, delimiter=",", fmt="%.17g")
    return "\n".join(lines) + "\n" + buffer.getvalue()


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
    if value.dtype.kind == "b":
        return bool(value)
    if value.dtype.kind in "iu":
        return int(value)
    if value.dtype.kind == "f":
        return float(value)
    return str(value)


def read_result(path) -> SteadyResult:
    """Read a steady result written by :func:`write_result` (npz or csv)."""
    path = Path(path)
    if path.suffix.lower() == ".csv":
        if not path.exists():
            raise ResultFileError(f"result file {path} does not exist")
        try:
            return _read_csv(path)
        except ResultFileError:
            raise
        except Exception as exc:
            raise ResultFileError(f"result file {path} cannot be read: {exc}") from None
    contents = load_npz(path, "result file")
    missing = [k for k in PROFILE_FIELDS + SCALAR_FIELDS if k not in contents]
    if missing:
        raise ResultFileError(f"result file {path} lacks {', '.join(missing)}")
    profiles = {k: np.asarray(contents.pop(k), dtype=float) for k in PROFILE_FIELDS}
    if len({v.shape for v in profiles.values()}) != 1 or profiles["z"].ndim != 1:
        raise ResultFileError(f"result file {path}: profiles must be 1-D arrays of one length")
    scalars = {k: _scalar(contents.pop(k)) for k in SCALAR_FIELDS}
    label = str(contents.pop("label", path.stem)) or path.stem
    stats = {k: _scalar(v) for k, v in contents.items() if np.asarray(v).ndim == 0}
    scalars["converged"] = bool(scalars["converged"])
    return SteadyResult(**profiles, **scalars, stats=stats, label=label)


def _read_csv(path: Path) -> SteadyResult:
    text = path.read_text()
    scalars, label = {}, path.stem
    header_line = None
    body = []
    for line in text.splitlines():
        if line.startswith("#"):
            key, _, value = line[1:].partition("=")
            key, value = key.strip(), value.strip()
            if key == "label":
                label = value
            else:
                scalars[key] = value
        elif header_line is None:
            header_line = line
        elif line.strip():
            body.append(line)
    if header_line is None or tuple(header_line.split(",")) != PROFILE_FIELDS:
        raise ResultFileError(f"result file {path}: header must be {','.join(PROFILE_FIELDS)}")
    table = np.loadtxt(_io.StringIO("\n".join(body)), delimiter=",", ndmin=2)
    profiles = {k: table[:, i] for i, k in enumerate(PROFILE_FIELDS)}

    def parse(value: str):
        if value in ("True", "False"):
            return value == "True"
        try:
            number = float(value)
        except ValueError:
            return value
        return int(number) if value.lstrip("-").isdigit() else number

    parsed = {k: parse(v) for k, v in scalars.items()}
    missing = [k for k in SCALAR_FIELDS if k not in parsed]
    if missing:
        raise ResultFileError(f"result file {path} lacks {', '.join(missing)}")
    core = {k: parsed.pop(k) for k in SCALAR_FIELDS}
    core["converged"] = bool(core["converged"])
    return SteadyResult(**profiles, **core, stats=parsed, label=label)
