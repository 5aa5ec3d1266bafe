"""``ekt steady`` for a case file whose ``[geometry]`` says ``kind = "cross_section"``:
the steady cross-section from the column's steady state, written as a cross-section npz
(``xsection.solve.CrossSectionResult``)."""
from __future__ import annotations

import sys

from ..case import CaseError
from ..stepper import ConvergenceError
from .case import load_cross_section_case


def steady(args) -> int:
    """Solve and write; exit 0, 1 (no steady state) or 2 (the case file)."""
    from ..steady import solve_steady
    from .solve import solve_cross_section

    try:
        case, geometry = load_cross_section_case(args.case)
    except CaseError as exc:
        print(f"error: {args.case}: {exc}", file=sys.stderr)
        return 2
    cells = case.numerics.cells
    try:
        column = solve_steady(case, cells=cells)
        result, _, _ = solve_cross_section(case, geometry.span_cells, cells, half=geometry.half,
                                           walls=geometry.walls, start=column,
                                           wall_friction=geometry.wall_friction,
                                           wall_restitution=geometry.wall_restitution)
    except ConvergenceError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    path = args.output or f"{case.name}_xsection.npz"
    result.write(path)
    print(f"wrote {path}: {result.summary()}; {result.stats['steps']} pseudo-steps,"
          f" {result.stats['wall_time']:.2f} s")
    return 0
