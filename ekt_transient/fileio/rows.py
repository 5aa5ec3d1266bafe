"""The one row reader of the package's CSV tables (results, branches, sweeps, measured
data), with one set of messages."""
from __future__ import annotations

import math
from collections.abc import Collection, Iterable

from ..files import ResultFileError


def _cell(value: str, text: bool, flag: bool):
    if text:
        return value
    if flag:
        return bool(int(float(value)))
    return float(value) if value else math.nan


def read_rows(path, header: list, rows: Iterable, what: str, *,
              text: Collection[str] = (), flags: Collection[str] = ()) -> list[dict]:
    """The rows (``(line number, cells)``, :func:`~ekt_transient.files.read_table`) as
    records: column name -> float (an empty cell NaN), text for the columns ``text``, bool
    for ``flags`` (0/1).  ResultFileError, saying the file and line, for a row of another
    length or a cell that is not a number."""
    out = []
    for number, cells in rows:
        if len(cells) != len(header):
            raise ResultFileError(f"{what} {path} line {number}: {len(cells)} values for"
                                  f" {len(header)} columns")
        try:
            out.append({k: _cell(v, k in text, k in flags) for k, v in zip(header, cells)})
        except ValueError:
            raise ResultFileError(f"{what} {path} line {number}: {','.join(cells)!r} is"
                                  " not numbers") from None
    return out
