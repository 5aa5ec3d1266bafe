"""Benchmark: a theta line of 31 angles (20..50 deg) at (M, W) = (25, 30), N = 200, by
`ekt sweep` (stepping along the line, each state relaxed from its neighbour) against 31
separate steady solves, all in one run on this machine.  Timings are not tests: report the ratios.

    python benchmarks/bench_sweep.py [--cells 200] [--cli] [--smoke]

--cli also times 31 separate `ekt steady` processes (what a shell loop costs, Numba
cache warm) and `ekt sweep` as one process.  ``--smoke`` is the smallest run (three
angles, N = 50, with --cli), seconds long: CI runs it (tests/test_benchmarks.py) so that the
benchmark cannot silently break.
"""
from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from ekt_transient import paper_case, solve_steady
from ekt_transient.sweep import run_sweep

THETAS = [20.0 + k for k in range(31)]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cells", type=int, default=200)
    ap.add_argument("--cli", action="store_true")
    ap.add_argument("--smoke", action="store_true", help="the smallest run, for CI: three"
                    " angles, N = 50, with --cli")
    args = ap.parse_args(argv)
    thetas = THETAS
    if args.smoke:
        thetas, args.cells, args.cli = THETAS[::15], 50, True
    n = len(thetas)
    case = paper_case(25.0, 30.0, 30.0)
    solve_steady(case, cells=50)                       # warm the process and the cache
    with tempfile.TemporaryDirectory() as scratch:
        t = time.perf_counter()
        records = run_sweep(case, [25.0], thetas, [30.0], Path(scratch) / "line.nc",
                            cells=args.cells)
        line = time.perf_counter() - t
    t = time.perf_counter()
    for theta in thetas:
        solve_steady(paper_case(25.0, theta, 30.0), cells=args.cells)
    separate = time.perf_counter() - t
    regimes = {}
    for r in records:
        regimes[r["regime"]] = regimes.get(r["regime"], 0) + 1
    print(f"theta line of {n} angles, N = {args.cells} ({regimes}):")
    print(f"  sweep (stepping along the line):     {line:7.2f} s  {n / line:6.1f} cases/s")
    print(f"  {n} separate solve_steady calls:      {separate:7.2f} s  {n / separate:6.1f}"
          f" cases/s  (ratio {separate / line:.1f})")
    if args.cli:
        step = thetas[1] - thetas[0]
        with tempfile.TemporaryDirectory() as scratch:
            t = time.perf_counter()
            for theta in thetas:
                subprocess.run([sys.executable, "-m", "ekt_transient", "steady", "--M", "25",
                                "--theta", str(theta), "--W", "30", "--cells", str(args.cells),
                                "-o", f"{scratch}/s.npz", "--quiet"], check=True,
                               capture_output=True)
            shell = time.perf_counter() - t
            t = time.perf_counter()
            subprocess.run([sys.executable, "-m", "ekt_transient", "sweep", "--M", "25",
                            "--theta", f"{thetas[0]:g}:{thetas[-1]:g}:{step:g}", "--W", "30",
                            "--cells", str(args.cells), "-o", f"{scratch}/line.csv", "--quiet"],
                           check=True, capture_output=True)
            one = time.perf_counter() - t
        print(f"  {n} `ekt steady` processes:           {shell:7.2f} s  {n / shell:6.1f} cases/s")
        print(f"  one `ekt sweep` process:             {one:7.2f} s  {n / one:6.1f}"
              f" cases/s  (ratio {shell / one:.1f})")


if __name__ == "__main__":
    main()
