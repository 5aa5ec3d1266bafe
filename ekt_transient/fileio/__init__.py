"""The file layer, in PyClaw's style: every result kind is written as a
:class:`~ekt_transient.fileio.Dataset` (named arrays with their dimensions, and
attributes) by one writer per format and read back by one reader per format, chosen by
the path's suffix::

    fileio.write(result, "s.nc")      # anything with to_dataset(), or a Dataset
    ds = fileio.read("s.nc")          # the Dataset; Profile.from_dataset(ds) ...

Formats: ``fileio.npz`` (the contract), ``fileio.csv`` (a plain table + JSON sidecar; one
dimension only) and ``fileio.netcdf`` (NetCDF 3 via scipy).  The public readers and writers
of the package (``read_result``/``write_result``, ...) are thin wrappers of these."""
from __future__ import annotations

from pathlib import Path
from typing import Protocol

from ..files import ResultFileError, check_output_folder
from . import csv, netcdf, npz  # noqa: F401  (the formats, fileio.csv ...)
from .dataset import Dataset
from .rows import read_rows

__all__ = ["Dataset", "Writable", "write", "read", "read_rows", "FORMATS"]

#: suffix -> format module name
FORMATS = {".npz": "npz", ".csv": "csv", ".nc": "netcdf"}


class Writable(Protocol):
    """What :func:`write` takes besides a :class:`Dataset`: a result that says itself as one."""

    def to_dataset(self) -> Dataset: ...


def _format(path: Path, what: str):
    from importlib import import_module

    name = FORMATS.get(path.suffix.lower())
    if name is None:
        raise ResultFileError(f"{what} {path}: unknown format {path.suffix!r}; use"
                              f" {', '.join(FORMATS)}")
    return import_module(f"{__name__}.{name}")


def write(result: Writable | Dataset, path, what: str = "output") -> Path:
    """Write ``result`` (a :class:`Dataset`, or anything with ``to_dataset()``) to
    ``path`` in the format of its suffix, atomically."""
    path = Path(path)
    ds = result if isinstance(result, Dataset) else result.to_dataset()
    module = _format(path, what)
    check_output_folder(path)
    module.write(ds, path)
    return path


def read(path, what: str = "file") -> Dataset:
    """The :class:`Dataset` in ``path`` (format by its suffix); ResultFileError naming
    ``what`` if it is missing, unreadable or not one the package wrote."""
    path = Path(path)
    return _format(path, what).read(path, what)
