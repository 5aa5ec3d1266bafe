"""Benchmark: steady state from the loose packing, (M, theta, W) = (25, 30 deg, 30).

Reports, per N, the median wall time of 5 warm runs (Numba cache warm), pseudo-steps and
Newton iterations (all grid levels), the average time per Newton iteration over the run
(grid sequencing puts most iterations on the coarse levels), the median cost of one Newton
iteration at N itself and that per cell; then the split of one Newton iteration at N as
the stepper does it (the Jacobian, which evaluates the residual with it; the residual of
the line-search trial; the banded solve, ``banded.solve_band``, with LAPACK's
``scipy.linalg.solve_banded`` on the same matrix beside it; the rest, Python overhead:
pseudo-time masses, the step limit, the norms), the cost of the exact Jacobian in
residual evaluations ((fused call - residual) / residual) and, for comparison, of the
coloured finite-difference one; and once the cold-start time of the CLI with an empty Numba
cache.  ``--jacobian fd`` runs the solves with the finite-difference Jacobian instead (the
before/after comparison).  Timings are not tests: this machine is shared; ratios from one
run are what to compare.

    python benchmarks/bench_steady.py [--repeat 5] [--cells 100 200 400 800 1600] [--cold]
                                      [--jacobian exact|fd] [--smoke]

``--smoke`` is the smallest run (N = 50, one repeat, no BVP), seconds long: CI runs it
(tests/test_benchmarks.py) so that the benchmark cannot silently break.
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

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from ekt_transient import paper_case, solve_steady  # noqa: E402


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


def steady_problem_and_state(case, N):
    """The steady problem at N and its converged state vector."""
    import math

    from ekt_transient.column import STEADY, Column
    from ekt_transient.steady import SteadyProblem

    r = solve_steady(case, cells=N)
    prob = SteadyProblem(case, Column.graded(case.M, N, case.numerics.grading, math.cos(case.theta)),
                         temperature_lag=100.0)
    extra = {"ln_T_h": math.log(r.T[-1])} if "ln_T_h" in STEADY.extras else {}
    x = STEADY.pack(N, ln_p=np.log(r.p[1:-1]), ln_T=np.log(r.T[1:-1]), u=r.u[1:-1], **extra)
    return prob, x


def median_time(fn, repeat):
    fn()
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def newton_iteration_split(case, N, repeat=40):
    """Median times (s) at N of one Newton iteration as ``pseudotime.pseudo_time`` does
    it, on the steady state, and its parts: the Jacobian (problem.jacobian, which evaluates
    the residual with it), the residual of the line-search trial, the banded solve and the
    rest; plus the Jacobian's cost in residual evaluations (exact and finite-difference)."""
    from scipy.linalg import solve_banded

    from ekt_transient import jacobian, kernels
    from ekt_transient.banded import BandedLU, solve_band
    from ekt_transient.pseudotime import scaled_norms

    prob, x = steady_problem_and_state(case, N)
    l, u = prob.bands
    R, scale = prob.residual(x)
    cell = np.empty((N, kernels.NDIAG_CELL))
    face = np.empty((N + 1, kernels.NDIAG_FACE))
    top = np.empty(kernels.NTOP)
    ab = prob.jacobian(x, R)
    Rw, sw = np.empty_like(R), np.empty_like(R)

    def one_iteration():
        # as pseudotime.pseudo_time: the fused call of the trial state gives the next
        # iteration's Jacobian, so an iteration is one fused call, one solve and the rest
        R_new, scale_new, abi = prob.residual_and_jacobian(x)
        weight = 1.0 / np.maximum(scale_new, 1e-300)
        dx = BandedLU(abi, (l, u), -1.0, prob.mass(x) / 1.0, weight).solve(R * weight)
        dx = prob.limit(x, dx, 1.0)
        scaled_norms(R_new, scale_new, prob.row_groups)
        prob.admissible(x + 1e-12 * dx)

    t_res = median_time(lambda: prob.residual(x), repeat)
    t_jac = median_time(lambda: prob.jacobian(x, R), repeat)
    t_solve = median_time(lambda: solve_band(-ab, (l, u), R), repeat)
    t_lapack = median_time(lambda: solve_banded((l, u), -ab, R, check_finite=False), repeat)
    t_iter = median_time(one_iteration, repeat)
    t_kernel = median_time(lambda: kernels.evaluate(x, prob.dm, prob.mc, prob.M, prob.prm, Rw, sw,
                                                    cell, face, top), repeat)
    t_fused = median_time(lambda: jacobian.steady_residual_jacobian(
        x, prob.dm, prob.mc, prob.M, prob.prm, Rw, sw, cell, face, top, ab), repeat)
    t_fd = median_time(lambda: kernels.steady_jacobian_fd(x, prob.dm, prob.mc, prob.M, prob.prm,
                                                          R, ab), max(5, repeat // 4))
    return dict(iteration=t_iter, jacobian=t_jac, residual=t_res, solve=t_solve, lapack=t_lapack,
                overhead=t_iter - t_jac - t_solve,
                exact_cost=(t_fused - t_kernel) / t_kernel, fd_cost=t_fd / t_kernel)


def use_fd_jacobian():
    """Make SteadyProblem use the coloured finite-difference Jacobian (the before case)."""
    from ekt_transient import kernels
    from ekt_transient.steady import SteadyProblem

    def jacobian_fd(self, x, R):
        l, u = self.bands
        ab = np.empty((l + u + 1, x.size))
        kernels.steady_jacobian_fd(x, self.dm, self.mc, self.M, self.prm, R, ab)
        return ab

    def residual_and_jacobian_fd(self, x):
        R, scale = self.residual(x)
        return R, scale, jacobian_fd(self, x, R)

    # the stepper asks for R and J together: both now come from the residual kernel
    SteadyProblem.jacobian = jacobian_fd
    SteadyProblem.residual_and_jacobian = residual_and_jacobian_fd


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--cells", type=int, nargs="+", default=[100, 200, 400, 800, 1600])
    ap.add_argument("--cold", action="store_true", help="also time a cold start (empty cache)")
    ap.add_argument("--jacobian", choices=("exact", "fd"), default="exact",
                    help="Jacobian of the solves: exact (the package's) or finite differences")
    ap.add_argument("--no-bvp", action="store_true", help="skip the BVP timing")
    ap.add_argument("--smoke", action="store_true", help="the smallest run, for CI: N = 50,"
                    " one repeat, no BVP, no cold start")
    args = ap.parse_args(argv)
    split_repeat = 40
    if args.smoke:
        args.cells, args.repeat, args.no_bvp, args.cold, split_repeat = [50], 1, True, False, 2
    if args.jacobian == "fd":
        use_fd_jacobian()
    case = paper_case(25.0, 30.0, 30.0)
    solve_steady(case, cells=50)  # warm the Numba cache and the process
    print(f"solves with the {args.jacobian} Jacobian")
    print(f"{'N':>6} {'median s':>9} {'min s':>8} {'steps':>6} {'Newton':>7} "
          f"{'ms/Newton(avg)':>14} {'ms/Newton@N':>11} {'us/cell':>8}")
    splits = {}
    for N in args.cells:
        times, last = [], None
        for _ in range(args.repeat):
            t = time.perf_counter()
            last = solve_steady(case, cells=N)
            times.append(time.perf_counter() - t)
        med = statistics.median(times)
        newton = last.stats["newton_iterations"]
        splits[N] = sp = newton_iteration_split(case, N, split_repeat)
        print(f"{N:>6} {med:>9.3f} {min(times):>8.3f} {last.stats['steps']:>6} {newton:>7} "
              f"{1e3 * med / newton:>14.3f} {1e3 * sp['iteration']:>11.3f} "
              f"{1e6 * sp['iteration'] / N:>8.2f}")
    print(f"\none Newton iteration at N (ms; {args.jacobian} Jacobian): the fused residual + "
          "Jacobian call, the banded solve (LAPACK's solve_banded beside it), the rest (Python); "
          "the residual alone for scale; Jacobian cost in residual evaluations, exact and "
          "finite-difference")
    print(f"{'N':>6} {'iteration':>9} {'R+J':>9} {'R alone':>9} {'solve':>7} {'LAPACK':>7} "
          f"{'rest':>7} {'exact J/R':>9} {'FD J/R':>7}")
    for N, sp in splits.items():
        print(f"{N:>6} {1e3 * sp['iteration']:>9.3f} {1e3 * sp['jacobian']:>9.3f} "
              f"{1e3 * sp['residual']:>9.3f} {1e3 * sp['solve']:>7.3f} {1e3 * sp['lapack']:>7.3f} "
              f"{1e3 * sp['overhead']:>7.3f} "
              f"{sp['exact_cost']:>9.2f} {sp['fd_cost']:>7.2f}")
    if not args.no_bvp:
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
