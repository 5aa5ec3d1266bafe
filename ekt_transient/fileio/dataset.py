"""The one in-memory form of every file: named arrays with dimensions, and attributes."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class Dataset:
    """What a result is in a file (an xarray-like dict of named arrays).

    Attributes
    ----------
    kind : str
        What it is (``"result"``, ``"history"``, ``"sweep"``, ``"branch"``, ``"measured"``
        or a kind of another problem).
    dims : dict
        Dimension name -> size.
    variables : dict
        Name -> (dimension names, array, attributes); the attribute ``units`` is the
        variable's units, ``coordinates`` (NetCDF, CF) names its coordinate.
    attrs : dict
        Scalars and text: numbers, flags, strings.
    """
    kind: str
    dims: dict[str, int] = field(default_factory=dict)
    variables: dict[str, tuple[tuple[str, ...], np.ndarray, dict]] = field(default_factory=dict)
    attrs: dict = field(default_factory=dict)

    def add(self, name: str, dims: tuple[str, ...], values, units: str = "", **attrs) -> None:
        """Add a variable along ``dims`` (their sizes taken from ``values``)."""
        values = np.asarray(values)
        if values.ndim != len(dims):
            raise ValueError(f"variable {name}: {values.ndim}-D values along {dims}")
        for dim, size in zip(dims, values.shape):
            if self.dims.setdefault(dim, size) != size:
                raise ValueError(f"variable {name}: dimension {dim} is {self.dims[dim]}, not {size}")
        self.variables[name] = (tuple(dims), values, {"units": units, **attrs} if units else attrs)

    def __getitem__(self, name: str) -> np.ndarray:
        return self.variables[name][1]

    def __contains__(self, name: object) -> bool:
        return name in self.variables

    def units(self) -> dict[str, str]:
        return {k: a["units"] for k, (_, _, a) in self.variables.items() if "units" in a}
