"""``ekt steady`` for a case file whose ``[geometry]`` says ``kind = "cross_section"``:
the steady cross-section from the column's steady state, written as a cross-section npz
(``xsection.solve.CrossSectionResult``)."""
from __future__ import annotations

import sys

from ..case import CaseError
from ..pseudotime import ConvergenceError
from .case import load_cross_section_case


def steady(args) -> int:
    """Solve and write; exit 0, 1 (no steady state) or 2 (the case file)."""
    from ..routes import solve_steady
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


#: ``ekt run`` options a cross-section run takes (the rest are the column's alone)
RUN_OPTIONS = ("case", "output", "t_end", "protocol", "cells", "quiet")


def run(args) -> int:
    """``ekt run`` of a cross-section case: the physical-time march
    (``xsection.dynamics.run_cross_section``) to ``--t-end`` (``--protocol dem``: the DEM
    preparation), written as one npz: the history (t, flux, h, u_top at the centre and the
    wall) and the final state as a cross-section result (``final_*``).  Histories with
    snapshots, checkpoints and restart are the column's alone (not built here): asking for
    them is exit 2."""
    import numpy as np

    from ..controller import dem_protocol
    from ..files import atomic_write_bytes, npz_bytes
    from .dynamics import run_cross_section, steady_state_of
    from .problem import CrossSection
    from .solve import make_result

    unsupported = [k for k, v in vars(args).items()
                   if k not in RUN_OPTIONS and k != "func" and v not in (None, False, "", [])
                   and k not in ("command", "steep_deg")]
    if unsupported or getattr(args, "restart", None):
        print(f"error: ekt run of a cross-section case takes --t-end, --protocol, --cells and"
              f" -o only (not --{(unsupported or ['restart'])[0].replace('_', '-')})",
              file=sys.stderr)
        return 2
    try:
        case, geometry = load_cross_section_case(args.case)
    except CaseError as exc:
        print(f"error: {args.case}: {exc}", file=sys.stderr)
        return 2
    if args.t_end is None:
        print("error: the following arguments are required: --t-end", file=sys.stderr)
        return 2
    t_end = float(args.t_end)
    if args.protocol == "dem":
        case = dem_protocol(case)
    cells = int(args.cells) if getattr(args, "cells", None) else case.numerics.cells
    try:
        problem, state, hist = run_cross_section(
            case, geometry.span_cells, cells, t_end, half=geometry.half, walls=geometry.walls,
            wall_friction=geometry.wall_friction, wall_restitution=geometry.wall_restitution)
    except ConvergenceError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    steady = CrossSection(case, geometry.span_cells, cells, half=geometry.half,
                          walls=geometry.walls, wall_friction=geometry.wall_friction,
                          wall_restitution=geometry.wall_restitution)
    final = make_result(steady, steady_state_of(problem, state.y), False)
    arrays = {k: np.asarray(v) for k, v in hist.items()}
    arrays.update({f"final_{k}": v for k, v in final.to_arrays().items()})
    arrays["kind"] = np.asarray("cross_section_history")
    arrays["steps"] = np.asarray(state.stats.steps)
    path = args.output or f"{case.name}_xsection_history.npz"
    atomic_write_bytes(path, npz_bytes(arrays))
    print(f"wrote {path}: to t = {state.t:g}, {state.stats.steps} steps; final state: "
          f"{final.summary()} (steady residual {final.residual:.2e})")
    return 0
