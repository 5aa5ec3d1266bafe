"""Benchmark: steady state from the loose packing, (M, theta, W) = (25, 30 deg, 30).

Reports, per N, the median wall time of 5 warm runs (Numba cache warm), pseudo-steps and
Newton iterations (all grid levels), the average time per Newton iteration over the run
(grid sequencing puts most iterations on the coarse levels), the median cost of one Newton
iteration at N itself (residual + coloured Jacobian + banded solve) and that per cell, and
once the cold-start time of the CLI with an empty Numba cache.  Timings are not tests: this
machine is shared; ratios from one run are what to compare.

    python benchmarks/bench_steady.py [--repeat 5] [--cells 100 200 400 800 1600] [--cold]
"""
from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from ekt_transient import paper_case  # noqa: E402
from ekt_transient.steady import solve_steady  # noqa: E402


def bvp_time(case, repeat):
    """Median time of the BVP alone (guess given) and with its default guess."""
    from ekt_transient.bvp import solve_bvp_case

    guess = solve_steady(case, cells=400)
    solve_bvp_case(case, guess=guess)  # warm
    alone, total = [], []
    for _ in range(repeat):
        t = time.perf_counter()
        solve_bvp_case(case, guess=guess)
        alone.append(time.perf_counter() - t)
        t = time.perf_counter()
        solve_bvp_case(case)
        total.append(time.perf_counter() - t)
    return statistics.median(alone), statistics.median(total)


def newton_iteration_cost(case, N, repeat=20):
    """Median time of one Newton iteration at N (residual, coloured Jacobian, banded
    solve) on the steady state: what one pseudo-step costs on the finest level."""
    import math

    from scipy.linalg import solve_banded

    from ekt_transient.column import Column, pack
    from ekt_transient.steady import SteadyProblem

    r = solve_steady(case, cells=N)
    prob = SteadyProblem(case, Column.graded(case.M, N, case.numerics.grading, math.cos(case.theta)))
    x = pack(r.p[1:-1], r.T[1:-1], r.u[1:-1])
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        R, _ = prob.residual(x)
        ab = prob.jacobian(x, R)
        ab[5, :] += prob.mass(x)
        solve_banded((5, 5), ab, R, check_finite=False)
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--cells", type=int, nargs="+", default=[100, 200, 400, 800, 1600])
    ap.add_argument("--cold", action="store_true", help="also time a cold start (empty cache)")
    args = ap.parse_args(argv)
    case = paper_case(25.0, 30.0, 30.0)
    solve_steady(case, cells=50)  # warm the Numba cache and the process
    print(f"{'N':>6} {'median s':>9} {'min s':>8} {'steps':>6} {'Newton':>7} "
          f"{'ms/Newton(avg)':>14} {'ms/Newton@N':>11} {'us/cell':>8}")
    for N in args.cells:
        times, last = [], None
        for _ in range(args.repeat):
            t = time.perf_counter()
            last = solve_steady(case, cells=N)
            times.append(time.perf_counter() - t)
        med = statistics.median(times)
        newton = last.stats["newton_iterations"]
        at_n = newton_iteration_cost(case, N)
        print(f"{N:>6} {med:>9.3f} {min(times):>8.3f} {last.stats['steps']:>6} {newton:>7} "
              f"{1e3 * med / newton:>14.3f} {1e3 * at_n:>11.3f} {1e6 * at_n / N:>8.2f}")
    alone, total = bvp_time(case, args.repeat)
    print(f"BVP (solve_bvp, tol 1e-6) median s: {alone:.3f} from a given guess, "
          f"{total:.3f} including its default guess (ekt steady at N = 400)")
    if args.cold:
        with tempfile.TemporaryDirectory() as cache:
            env = dict(os.environ, NUMBA_CACHE_DIR=cache)
            out = Path(cache) / "s.npz"
            t = time.perf_counter()
            subprocess.run([sys.executable, "-m", "ekt_transient", "steady",
                            str(ROOT / "runs/paper_M25_theta30_W30.toml"), "-o", str(out),
                            "--quiet"], check=True, env=env, capture_output=True)
            print(f"cold start (empty Numba cache), ekt steady N=200: {time.perf_counter() - t:.1f} s")


if __name__ == "__main__":
    main()
