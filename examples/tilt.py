"""
Tilting the slope
=================

Raise and lower the slope under a flowing steady state and watch the bed erode and grow:
(25, 30 deg, 30) at steady state, tilted to 33 deg (the bed erodes), back to 30, then to
27 deg (the bed grows).  Seconds, once the Numba kernels are compiled::

    python examples/tilt.py [--out tilt] [--cells 100] [--fast]

It is already short: ``--fast`` (the documentation's gallery) changes nothing.  Needs the
package installed (``pip install -e .``); the case file is read from
``runs/`` next to this folder.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from ekt_transient import load_case, solve_steady
from ekt_transient.controller import Run, RunSettings
from ekt_transient.history import output_times
from ekt_transient.plotting import save_figure, spacetime_figure

# the case files, next to this folder (the package itself is the installed one)
# (sphinx-gallery runs an example without __file__, with sys.argv[0] set to it)
RUNS = Path(globals().get("__file__", sys.argv[0])).resolve().parents[1] / "runs"

SCHEDULE = [[0, 30], [10, 33], [150, 33], [160, 30], [300, 30], [310, 27], [450, 27]]


def main(argv=None):
    ap = argparse.ArgumentParser(description="Raise and lower the slope under a flowing steady"
                                 " state and watch the bed erode and grow.")
    ap.add_argument("--out", default="tilt", help="output folder (default tilt)")
    ap.add_argument("--cells", type=int, default=100, help="mass cells N (default 100)")
    ap.add_argument("--fast", action="store_true", help="accepted for a uniform command line"
                    " (the run is already short)")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    case = load_case(RUNS / "paper_M25_theta30_W30.toml")
    start = solve_steady(case, cells=args.cells)
    t_end = float(SCHEDULE[-1][0])
    run = Run(case.with_schedule(SCHEDULE), RunSettings(t_end, output_times(t_end, 181)),
              cells=args.cells)
    history = run.run(run.problem.from_profile(start))
    arrays = history.arrays()
    history.write(out / "history.npz")
    for t_mark in (0, 150, 300, 450):
        k = int(np.argmin(np.abs(arrays["t"] - t_mark)))
        print(f"t = {arrays['t'][k]:5.0f}  theta = {arrays['theta_deg'][k]:4.1f}  "
              f"delta = {arrays['delta'][k]:6.2f}  flux = {arrays['flux'][k]:6.2f}")
    save_figure(spacetime_figure(arrays), out / "spacetime.png")
    print(f"wrote {out}/history.npz, spacetime.png")


if __name__ == "__main__":
    main()
