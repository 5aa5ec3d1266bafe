"""Benchmark: the steady cross-section (docs/cross_section.md) of (25, 30 deg, 30) with
the fixed-load top, started from the column's steady state, on the half span.

Reports, warm (Numba cache and process), on one process: the column's steady solve at N;
the cross-section's relaxation from the column state at each span resolution (columns
across the half span), its pseudo-steps, regime trials, and the ratio of its time to the
column's solve and to one sparse factorisation of its Newton matrix at the steady state;
the cost of one Jacobian and one factorisation; and SuperLU's column orderings against
each other on that matrix (COLAMD, the default, MMD_AT_PLUS_A, MMD_ATA, NATURAL).
UMFPACK (scikit-umfpack) and PARDISO (pypardiso) are not installed here: SuperLU is the
only sparse direct solver measured.  Timings are not tests: this machine is shared.

    python benchmarks/bench_xsection.py [--cells 60] [--span 3 6 8] [--repeat 3] [--smoke]

``--smoke`` is the smallest run (N = 40, 2 and 3 columns), seconds long: CI runs it
(tests/test_benchmarks.py).
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from ekt_transient import paper_case, solve_steady  # noqa: E402
from ekt_transient.linalg import SparseLU  # noqa: E402
from ekt_transient.xsection.solve import solve_cross_section  # noqa: E402

ORDERINGS = ("COLAMD", "MMD_AT_PLUS_A", "MMD_ATA", "NATURAL")


def median_time(fn, repeat):
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--cells", type=int, default=60)
    ap.add_argument("--span", type=int, nargs="+", default=[3, 6, 8],
                    help="columns across the half span (default 3 6 8)")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--smoke", action="store_true", help="N = 40, 2 and 3 columns, one repeat")
    args = ap.parse_args(argv)
    if args.smoke:
        args.cells, args.span, args.repeat = 40, [2, 3], 1
    case = paper_case(25.0, 30.0, 30.0).with_model(top="fixed_load")
    N = args.cells
    solve_cross_section(case, 2, 40, half=True, start=solve_steady(case, cells=40))  # warm
    t_col = median_time(lambda: solve_steady(case, cells=N), max(args.repeat, 3))
    column = solve_steady(case, cells=N)
    print(f"(25, 30, 30), fixed-load top, half span, N = {N}: column steady solve {t_col:.3f} s")
    print(f"{'columns':>7} {'unknowns':>8} {'nnz(J)':>8} {'nnz(LU)':>8} {'solve s':>8} "
          f"{'steps':>6} {'trials':>6} {'J s':>7} {'LU s':>7} {'x column':>8} {'x LU':>7} "
          f"{'flux':>8}")
    last = None
    for ny in args.span:
        times, res = [], None
        for _ in range(args.repeat):
            t = time.perf_counter()
            res, problem, x = solve_cross_section(case, ny, N, half=True, start=column)
            times.append(time.perf_counter() - t)
        t_solve = statistics.median(times)
        R, scale, J = problem.residual_and_jacobian(x)
        weight = 1.0 / np.maximum(scale, 1e-300)
        d = problem.mass(x)
        t_jac = median_time(lambda p=problem, s=x: p.residual_and_jacobian(s),
                            max(args.repeat, 3))
        t_lu = median_time(lambda A=J, m=d, w=weight: SparseLU(A, -1.0, m, w),
                           max(args.repeat, 3))
        lu = SparseLU(J, -1.0, d, weight)
        nnz_lu = lu.lu.L.nnz + lu.lu.U.nnz if lu.lu is not None else 0
        print(f"{ny:>7} {problem.n:>8} {J.nnz:>8} {nnz_lu:>8} {t_solve:>8.2f} "
              f"{res.stats['steps']:>6} {res.stats['regime_trials']:>6} {t_jac:>7.3f} "
              f"{t_lu:>7.4f} {t_solve / t_col:>8.0f} {t_solve / t_lu:>7.0f} {res.flux:>8.4f}",
              flush=True)
        last = (problem, J, d, weight)
    problem, J, d, weight = last
    print(f"\nSuperLU column orderings on the Newton matrix of the {problem.Ny}-column state "
          f"({problem.n} unknowns): median factorisation s, nnz(L + U)")
    for order in ORDERINGS:
        t = median_time(lambda o=order: SparseLU(J, -1.0, d, weight, permc_spec=o),
                        max(args.repeat, 3))
        lu = SparseLU(J, -1.0, d, weight, permc_spec=order)
        print(f"{order:>14} {t:>8.4f} {lu.lu.L.nnz + lu.lu.U.nnz if lu.lu else 0:>9}")


if __name__ == "__main__":
    main()
