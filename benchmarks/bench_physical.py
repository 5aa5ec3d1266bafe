"""Benchmark: physical time, the DEM protocol (70 deg for 10, lowered over 10 to the case's
angle) at N = 200 to t = 3000, for the paper's cases and the two low-slope cases that used
to stall ((25, 24, 30), (37, 28, 20)).

Reports per case the median wall time of ``--repeat`` runs (Numba cache warm, one
process), accepted and rejected steps, Newton iterations, Jacobian evaluations and LU
factorizations, and the final steady residual.  Timings are not tests: this machine is
shared; compare ratios from one run.

    python benchmarks/bench_physical.py [--repeat 5] [--t-end 3000] [--cells 200]
                                        [--jacobian-age 1] [--smoke]

``--smoke`` is the smallest run (N = 40 to t = 40, one repeat), seconds long: CI runs it
(tests/test_benchmarks.py) so that the benchmark cannot silently break.
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from ekt_transient import paper_case  # noqa: E402
from ekt_transient.bdf2 import BDF2, TimeOptions  # noqa: E402
from ekt_transient.controller import dem_protocol  # noqa: E402
from ekt_transient.dynamics import PhysicalTimeProblem  # noqa: E402

CASES = [(25.0, 30.0, 30.0), (37.0, 35.0, 20.0), (37.0, 30.0, 20.0), (25.0, 24.0, 30.0),
         (37.0, 28.0, 20.0)]


def run_physical(case, t_end, cells, options):
    """BDF2 alone (no output cadence) from the loose packing to t_end: (Profile, problem, y)."""
    problem = PhysicalTimeProblem.for_case(case, cells)
    state = BDF2.start(problem, problem.loose_packing(), 0.0, options).advance_to(t_end)
    return problem.to_result(state.y, state.t, state.stats, label=case.name), problem, state.y


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--t-end", type=float, default=3000.0)
    ap.add_argument("--cells", type=int, default=200)
    ap.add_argument("--jacobian-age", type=int, default=TimeOptions().jacobian_age,
                    help="steps a Jacobian is reused (1: evaluated every step)")
    ap.add_argument("--smoke", action="store_true", help="the smallest run, for CI: N = 40,"
                    " t_end = 40 (past the protocol's slope change), one repeat")
    args = ap.parse_args(argv)
    if args.smoke:
        args.cells, args.t_end, args.repeat = 40, 40.0, 1
    options = TimeOptions(jacobian_age=args.jacobian_age)
    run_physical(dem_protocol(paper_case(25.0, 30.0, 30.0)), 1.0, cells=20, options=options)
    print(f"DEM protocol to t = {args.t_end:g}, N = {args.cells}, jacobian_age = {args.jacobian_age}")
    print(f"{'case':>16} {'median s':>9} {'steps':>6} {'rejected':>9} {'Newton':>7} {'J':>6} "
          f"{'LU':>6} {'ms/step':>8} {'residual':>9}")
    for c3 in CASES:
        case = dem_protocol(paper_case(*c3))
        times = []
        for _ in range(args.repeat):
            t = time.perf_counter()
            result, problem, y = run_physical(case, args.t_end, cells=args.cells, options=options)
            times.append(time.perf_counter() - t)
        st = result.stats
        med = statistics.median(times)
        steps, rej = st["steps"], st["rejected_steps"]
        print(f"{str(tuple(int(v) for v in c3)):>16} {med:>9.2f} {steps:>6} "
              f"{rej:>5} ({100 * rej / (steps + rej):2.0f}%) {st['newton_iterations']:>7} "
              f"{st.get('jacobians', 0):>6} {st.get('factorizations', 0):>6} "
              f"{1e3 * med / (steps + rej):>8.2f} {st['steady_residual']:>9.2e}", flush=True)


if __name__ == "__main__":
    main()
