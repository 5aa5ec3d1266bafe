"""A :class:`~.dataset.Dataset` as NetCDF 3 (scipy.io, readable without xarray; xarray
opens it as a Dataset of the same names): its variables as float64 with their ``units``
(and CF ``coordinates``), its attributes as global attributes beside ``title`` and
``kind``."""
from __future__ import annotations

import numpy as np

from ..files import ResultFileError, write_netcdf
from .dataset import Dataset
from .npz import scalar

RESERVED = ("title", "kind")


def write(ds: Dataset, path) -> None:
    variables = {}
    for name, (dims, values, attrs) in ds.variables.items():
        extra = {k: v for k, v in attrs.items() if k != "units"}
        variables[name] = (dims, values, attrs.get("units", ""), extra)
    write_netcdf(path, ds.dims, variables,
                 {"title": f"ekt_transient {ds.kind}", "kind": ds.kind, **ds.attrs})


def global_attributes(nc) -> dict:
    """The global attributes of an open ``scipy.io.netcdf_file``.  scipy has no public
    listing of them: it sets each as a Python attribute of the file object and keeps the
    names only in ``_attributes`` (the one private name the package reads, here alone)."""
    return dict(nc._attributes)


def _variable(var, extra: dict):
    """(dims, values, attributes) of a variable: numbers as float64, a char array (text
    along its last dimension, as a sweep's regime) as strings."""
    values = np.array(var[:])
    dims = tuple(var.dimensions)
    if values.dtype.kind == "S":
        width = values.shape[-1] if values.ndim else 1
        text = np.ascontiguousarray(values).view(f"S{width}").reshape(values.shape[:-1])
        return dims[:-1], np.char.decode(text).astype(str), extra
    return dims, values.astype(float), extra


def read(path, what: str = "file") -> Dataset:
    from scipy.io import netcdf_file

    if not path.is_file():
        raise ResultFileError(f"{what} {path} does not exist")
    try:
        with netcdf_file(path, "r", mmap=False) as nc:
            attrs = {k: scalar(v) for k, v in global_attributes(nc).items()}
            ds = Dataset(str(attrs.pop("kind", "result")))
            attrs.pop("title", None)
            for name, var in nc.variables.items():
                extra = {k: getattr(var, k).decode() if isinstance(getattr(var, k), bytes)
                         else str(getattr(var, k)) for k in ("units", "coordinates")
                         if hasattr(var, k)}
                ds.variables[name] = _variable(var, extra)
            ds.dims = {k: int(v) for k, v in nc.dimensions.items() if v is not None}
    except (OSError, TypeError, ValueError) as exc:
        raise ResultFileError(f"{what} {path} cannot be read: {exc}") from None
    ds.attrs = attrs
    return ds
