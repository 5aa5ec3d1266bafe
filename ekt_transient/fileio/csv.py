"""A one-dimensional :class:`~.dataset.Dataset` as a plain CSV table (a header line, one
row per entry) with its metadata (kind, dimension, attributes, units) in the JSON sidecar
``x.csv.json`` (:func:`~ekt_transient.files.write_csv`).  Files written before sidecars
(``# key = value`` lines) read too."""
from __future__ import annotations

import numpy as np

from ..files import ResultFileError, read_table, write_csv
from .dataset import Dataset
from .rows import read_rows

#: sidecar entries that are the table's, not the dataset's attributes
TABLE_META = ("format", "kind", "columns", "units", "dimension", "text_columns")


def write(ds: Dataset, path) -> None:
    if len(ds.dims) != 1:
        raise ResultFileError(f"output {path}: a CSV table has one dimension, this {ds.kind}"
                              f" has {len(ds.dims)} ({', '.join(ds.dims)}): use .npz or .nc")
    (dim,) = ds.dims
    columns = {k: v for k, (_, v, _) in ds.variables.items()}
    text = [k for k, v in columns.items() if np.asarray(v).dtype.kind in "US"]
    meta = {"kind": ds.kind, "dimension": dim, **({"text_columns": text} if text else {}),
            **ds.attrs}
    write_csv(path, columns, meta, units=ds.units())


def read(path, what: str = "file") -> Dataset:
    header, rows, meta = read_table(path, what)
    text = meta.get("text_columns", ())
    records = read_rows(path, header, rows, what, text=text)
    units = meta.get("units", {})
    ds = Dataset(str(meta.get("kind", "result")))
    dim = str(meta.get("dimension", "point"))
    for name in header:
        values = [r[name] for r in records]
        ds.add(name, (dim,), np.array(values, dtype=str if name in text else float),
               units.get(name, ""))
    ds.dims.setdefault(dim, len(records))
    ds.attrs = {k: v for k, v in meta.items() if k not in TABLE_META}
    return ds
