"""
Bed formation
=============

Watch an erodible bed form: the paper's DEM preparation (a loose packing flowing at 70
deg until fully mobile, then the slope lowered to 30 deg) run to the flowing steady state,
with an animation and a space-time diagram (its timing is in docs/benchmarks.md; the first
run on a machine also compiles the Numba kernels)::

    python examples/bed_formation.py [--out bed_formation] [--cells 100] [--t-end 600]

``--fast`` (the documentation's gallery) stops at t = 100, with fewer frames.  Needs the
package installed (``pip install -e .``); the case file is read from ``runs/`` next to
this folder.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from ekt_transient import load_case
from ekt_transient.controller import Run, RunSettings, dem_protocol
from ekt_transient.plotting import save_animation, save_figure, spacetime_figure

# the case files, next to this folder (the package itself is the installed one)
# (sphinx-gallery runs an example without __file__, with sys.argv[0] set to it)
RUNS = Path(globals().get("__file__", sys.argv[0])).resolve().parents[1] / "runs"


def main(argv=None):
    ap = argparse.ArgumentParser(description="Watch an erodible bed form under the DEM preparation.")
    ap.add_argument("--out", default="bed_formation", help="output folder (default bed_formation)")
    ap.add_argument("--cells", type=int, default=100, help="mass cells N (default 100)")
    ap.add_argument("--t-end", type=float, default=600.0, help="end time, units (d/g)^1/2 (default 600)")
    ap.add_argument("--fast", action="store_true", help="a short run for the documentation:"
                    " --t-end 100, fewer frames")
    args = ap.parse_args(argv)
    if args.fast:
        args.t_end = min(args.t_end, 100.0)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    case = dem_protocol(load_case(RUNS / "paper_M25_theta30_W30.toml"))
    # dense output while the bed forms, sparse afterwards
    early = min(60.0, args.t_end)
    times = np.unique(np.concatenate([np.linspace(0, early, 61 if args.fast else 121),
                                      np.linspace(early, args.t_end, 10 if args.fast else 40)]))
    run = Run(case, RunSettings(args.t_end, times), cells=args.cells)
    history = run.run()
    history.write(out / "history.npz")
    arrays = history.arrays()
    d = arrays["delta"]
    first = arrays["t"][np.argmax(np.isfinite(d))]
    print(f"bed first seen at t = {first:.1f}; delta = {d[-1]:.2f}, h = {arrays['h'][-1]:.2f} "
          f"at t = {arrays['t'][-1]:.0f}")
    frames = save_animation(arrays, out / "bed.gif")
    save_figure(spacetime_figure(arrays), out / "spacetime.png")
    print(f"wrote {out}/history.npz, bed.gif ({frames} frames), spacetime.png")


if __name__ == "__main__":
    main()
