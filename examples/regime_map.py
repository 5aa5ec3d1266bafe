"""
The regime map
==============

The regime map of the model: the box M in {10, 15, 20, 25, 30, 37, 45, 60} x theta in
{20, 22, ..., 50} deg x W in {10, 20, 30, 50} (512 cases) by ``ekt sweep`` on 2 workers,
with the regime maps, the flux against theta and the sidewall scaling::

    python examples/regime_map.py [--out regime_map] [--workers 2] [--cells 200] [--fast]

``--fast`` (the documentation's gallery) solves a coarser box, M in {15, 25, 37} x theta in
{20, 24, ..., 48} x W in {20, 50}, on 100 cells in one process.  Needs xarray
(``pip install -e ".[xarray]"``).  The command-line equivalent::

    ekt sweep --M 10,15,20,25,30,37,45,60 --theta 20:50:2 --W 10,20,30,50 --workers 2 -o regime_map.nc
    ekt plot-sweep regime_map.nc -o regime_map.png
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from ekt_transient import paper_case
from ekt_transient.plotting import save_figure, sweep_figure
from ekt_transient.sweep import SweepOptions, sweep

M = [10, 15, 20, 25, 30, 37, 45, 60]
THETA = list(range(20, 51, 2))
W = [10, 20, 30, 50]


def print_findings(ds):
    """What the docs' sweeps page says of the box, as this run found it: the end of the
    flowing branch per W over M, and how far the flux over a bed depends on M."""
    regime = ds.regime.transpose("M", "theta_deg", "W").values.astype(str)
    stop = ds.theta_stop.transpose("M", "theta_deg", "W").values
    flux = ds.flux.transpose("M", "theta_deg", "W").values
    Ms = ds.M.values
    for k, w in enumerate(ds.W.values):
        ends = {float(m): float(np.nanmax(stop[i, :, k])) for i, m in enumerate(Ms)
                if np.any(regime[i, :, k] == "rest")}
        if ends:
            print(f"W = {w:g}: theta_stop {min(ends.values()):.2f} to {max(ends.values()):.2f} deg"
                  f" over M = {', '.join(f'{m:g}' for m in ends)}")
        else:
            print(f"W = {w:g}: no line of theta reached rest")
        spread = [np.max(f) / np.min(f) - 1 for j in range(flux.shape[1])
                  if (f := flux[regime[:, j, k] == "bed", j, k]).size > 1]
        if spread:
            print(f"W = {w:g}: over a bed the flux at each theta is the same for every M to"
                  f" within {100 * max(spread):.1f} % (largest spread over M, {len(spread)} slopes)")


def main(argv=None):
    ap = argparse.ArgumentParser(description="The regime map of the model over a box of M,"
                                 " theta and W, by ekt sweep.")
    ap.add_argument("--out", default="regime_map")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--cells", type=int, default=200)
    ap.add_argument("--fast", action="store_true", help="for the documentation: a coarser box"
                    " on 100 cells, one worker")
    args = ap.parse_args(argv)
    grid = (M, THETA, W)
    if args.fast:
        grid = ([15, 25, 37], list(range(20, 49, 4)), [20, 50])
        args.cells, args.workers = min(args.cells, 100), 1
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    ds = sweep(paper_case(25.0, 30.0, 30.0), *grid, cells=args.cells,
               output=out / "regime_map.nc", options=SweepOptions(workers=args.workers))
    wall = time.perf_counter() - start
    counts = {str(k): int((ds.regime == k).sum()) for k in ("bed", "no bed", "rest", "")}
    print(f"{ds.regime.size} cases in {wall:.1f} s on {args.workers} workers: {counts}"
          " ('' = failed)")
    print_findings(ds)
    for kind in ("all", "map", "flux", "scaling"):
        save_figure(sweep_figure(ds, kind=kind), out / f"regime_{kind}.png")
    print(f"wrote {out}/regime_map.nc and regime_*.png")


if __name__ == "__main__":
    main()
