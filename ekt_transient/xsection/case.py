"""The ``[geometry]`` table of a case file: which geometry a case is solved in.

    [geometry]
    kind = "cross_section"    # "column" (the default) | "cross_section"
    span_cells = 8            # columns across the span (across the half span if span = "half")
    span = "half"             # "half" (mirror plane at y = 0) | "full"
    walls = "jenkins"         # "jenkins" (flat frictional walls) | "free" (frictionless, adiabatic)
    wall_friction = 0.5       # mu, wall-grain friction (a number of the wall, not fitted)
    wall_restitution = 0.88   # e_w, wall-grain normal restitution

Validated as every table of ``case.py`` is (one line naming the field and its range, a
``CaseError``: exit 2 on the command line); the rest of the file is the column's case
(``case.case_from_dict``).  Kept apart from ``case.py`` so that the column's tables stay
as they are: a case file without ``[geometry]`` is a column case, as before.
"""
from __future__ import annotations

import tomllib
from dataclasses import dataclass, fields
from pathlib import Path

from ..case import Case, CaseError, _check_value, _choice, _spec, case_from_dict

KINDS = ("column", "cross_section")


@dataclass(frozen=True)
class Geometry:
    kind: str = _choice("column", KINDS, doc="geometry")
    span_cells: int = _spec(8, 1, None, lo_closed=True, kind="int",
                            doc="columns across the (half) span")
    span: str = _choice("half", ("half", "full"), doc="half span with a mirror plane, or full")
    walls: str = _choice("jenkins", ("jenkins", "free"), doc="sidewall conditions")
    wall_friction: float = _spec(0.5, 0.0, None, lo_closed=True, doc="mu, wall-grain friction")
    wall_restitution: float = _spec(0.88, 0.0, 1.0, hi_closed=True,
                                    doc="e_w, wall-grain normal restitution")

    @property
    def half(self) -> bool:
        return self.span == "half"


def geometry_from_dict(table) -> Geometry:
    if not isinstance(table, dict):
        raise CaseError(f"geometry must be a table, got {table!r}")
    known = {f.name: f for f in fields(Geometry)}
    for key in table:
        if key not in known:
            raise CaseError(f"unknown key geometry.{key}; allowed: " + ", ".join(known))
    return Geometry(**{k: _check_value("geometry", k, v, known[k].metadata)
                       for k, v in table.items()})


def read_geometry(path) -> Geometry | None:
    """The file's ``[geometry]`` table, None when it has none (or cannot be read: the
    column's loader then says what is wrong with the file)."""
    try:
        data = tomllib.loads(Path(path).read_text())
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError):
        return None
    return geometry_from_dict(data["geometry"]) if "geometry" in data else None


def load_cross_section_case(path) -> tuple[Case, Geometry]:
    """(the column's case, the geometry) of a case file with a ``[geometry]`` table."""
    data = tomllib.loads(Path(path).read_text())
    geometry = geometry_from_dict(data.pop("geometry", {}))
    return case_from_dict(data, name=Path(path).stem), geometry
