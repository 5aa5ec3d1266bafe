"""A :class:`~.dataset.Dataset` as ``.npz`` (the contract): every variable an array of its
name, every attribute a 0-d array, ``kind`` and ``dimensions`` (JSON: variable -> its
dimension names) beside them.  Files written before ``kind``/``dimensions`` read too: 1-D
arrays along ``point``, others along ``dim_0, dim_1, ...``."""
from __future__ import annotations

import json

import numpy as np

from ..files import atomic_write_bytes, load_npz, npz_bytes
from .dataset import Dataset

RESERVED = ("kind", "dimensions")


def write(ds: Dataset, path) -> None:
    arrays = {k: np.asarray(v) for k, (_, v, _) in ds.variables.items()}
    for key, value in ds.attrs.items():
        arrays[key] = np.asarray(value)
    arrays["kind"] = np.asarray(ds.kind)
    arrays["dimensions"] = np.asarray(json.dumps({k: d for k, (d, _, _) in ds.variables.items()}))
    atomic_write_bytes(path, npz_bytes(arrays))


def scalar(value):
    """A 0-d (or one-element) array as a Python number, flag or text."""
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


def guess_kind(contents: dict) -> str:
    """The kind of an .npz written before it said so: a history has times and 2-D heights."""
    if "t" in contents and np.ndim(contents.get("z", 0)) == 2:
        return "history"
    return "result"


def read(path, what: str = "file") -> Dataset:
    contents = load_npz(path, what)
    kind = str(contents.pop("kind")) if "kind" in contents else guess_kind(contents)
    dims = json.loads(str(contents.pop("dimensions"))) if "dimensions" in contents else {}
    ds = Dataset(kind)
    for key, value in contents.items():
        if np.ndim(value) == 0:
            ds.attrs[key] = scalar(value)
        else:
            names = dims.get(key) or (("point",) if np.ndim(value) == 1
                                      else tuple(f"dim_{i}" for i in range(np.ndim(value))))
            ds.add(key, tuple(names), value)
    return ds
