"""Steep slopes: what each mode answers at theta = 40 ... 89 deg.

For (M, W) = (25, 30) and (37, 20) and each theta, all at N = --cells (ekt's default 200):
``ekt steady``, ``ekt run`` from the loose packing to t = 3000 (a snapshot every 20: the
cadence of the expansion test, controller.ExpansionCriterion) and ``ekt sweep`` (the line
of these angles, solved from the steepest down as a sweep does).  Each cell is the mode's answer: the
regime with h and the flux, "expanding" (no steady state: the column's top rises ever
faster, with M/h below 1e-3 when it is called so), or "failed" with where.

    python studies/steep_slopes.py [--cells 200] [--thetas 40 50 60 70 80 89] [--smoke]

The Markdown table is printed (docs/steady.md, "Steep slopes", quotes it), then the
expanding rows of (25, 30) with the mean-free-path top, and then the evidence behind
"expanding": the run at (25, 70 deg, 30), N = 50, without the expansion
test, to t = 6000 or its failure.  A few minutes
on one core; ``--smoke`` (one angle, N = 50), seconds long.
"""
from __future__ import annotations

import argparse
import math

import numpy as np

from ekt_transient import paper_case, solve_steady
from ekt_transient.case import dump_toml
from ekt_transient.controller import RunFailed, RunOptions, run_history
from ekt_transient.pseudotime import ConvergenceError
from ekt_transient.sweep import Line, solve_line

LINES = [(25.0, 30.0), (37.0, 20.0)]
THETAS = [40.0, 50.0, 60.0, 70.0, 80.0, 89.0]
RUN_TIME, RUN_EVERY = 3000.0, 20.0


def answer(regime: str, h: float, flux: float, converged: bool = True, t: float = math.nan) -> str:
    if regime == "expanding":
        return f"expanding (h = {h:.3g}" + (f" at t = {t:.4g})" if math.isfinite(t) else ")")
    if regime == "rest":
        return "rest"
    state = f"{regime}, h = {h:.4g}, flux = {flux:.4g}"
    return state if converged else state + " (not steady at the end)"


def failure(text: str) -> str:
    """A failure's first reason and, if there, what physical time said (the last route)."""
    parts = [p.strip() for p in text.split(";")]
    last = [p for p in parts if p.startswith("physical time")]
    return "failed: " + parts[0][:70] + (f"; {last[0][:160]}" if last else "")


def steady_answer(M, theta, W, cells, model=None) -> str:
    try:
        r = solve_steady(paper_case(M, theta, W).with_model(**(model or {})), cells=cells)
    except ConvergenceError as exc:
        return failure(str(exc))
    return answer(r.regime, r.h, r.flux, t=r.stats.get("t_expanding", math.nan))


def run_answer(M, theta, W, cells, model=None) -> str:
    try:
        h = run_history(paper_case(M, theta, W).with_model(**(model or {})), RUN_TIME,
                        cells=cells, options=RunOptions(every=RUN_EVERY))
    except RunFailed as exc:
        return (f"failed at t = {exc.history.t[-1]:.3g} (h = {exc.history.diagnostics['h'][-1]:.3g}):"
                f" {str(exc).split(':')[0][:60]}")
    r = h.final
    return answer(r.regime, r.h, r.flux, r.stats["steady_residual"] < 1e-4,
                  t=r.stats.get("t_expanding", math.nan))


def sweep_answers(M, W, thetas, cells) -> dict:
    records = solve_line(dump_toml(paper_case(M, thetas[0], W)),
                         Line(M, W, tuple(sorted(thetas, reverse=True))), cells)
    out = {}
    for r in records:
        if r["regime"]:
            out[r["theta_deg"]] = answer(r["regime"], r["h"], r["flux"], t=math.nan)
        else:
            out[r["theta_deg"]] = failure(r["error"])
    return out


def evidence(M=25.0, theta=70.0, W=30.0, t_end=6000.0, cells=50) -> None:
    """The run without the expansion test, to its end or its failure: the mean velocity,
    the kinetic energy per hold-up and the height at every 300 time units."""
    from ekt_transient.controller import Run, RunSettings
    from ekt_transient.history import output_times

    run = Run(paper_case(M, theta, W), RunSettings(t_end, output_times(t_end, every=300.0),
                                                   expansion=None), cells=cells)
    try:
        run.run()
        end = f"reached t = {t_end:g}"
    except RunFailed as exc:
        end = f"failed: {str(exc).split(':')[0]}"
    h = run.history
    print(f"\n({M:g}, {theta:g} deg, {W:g}), N = {cells}, physical time without the expansion"
          f" test ({end}):\n")
    print("| t | mean velocity ∫u dm / M | K / M | h |")
    print("|---|---|---|---|")
    for k, t in enumerate(h.t):
        u = np.asarray(h.profiles["u"][k])
        print(f"| {t:.0f} | {np.sum(run.problem.dm * u) / M:.4g} |"
              f" {h.diagnostics['kinetic'][k] / M:.3g} | {h.diagnostics['h'][k]:.3g} |")


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cells", type=int, default=200)
    parser.add_argument("--thetas", type=float, nargs="+", default=THETAS)
    parser.add_argument("--smoke", action="store_true", help="theta = 70 at N = 50, (25, 30) only")
    args = parser.parse_args(argv)
    lines, thetas, cells = LINES, args.thetas, args.cells
    if args.smoke:
        lines, thetas, cells = LINES[:1], [70.0], 50
    print(f"| M | W | θ (deg) | tan θ | ekt steady | ekt run (t ≤ {RUN_TIME:g}) | ekt sweep |")
    print("|---|---|---|---|---|---|---|")
    for M, W in lines:
        swept = sweep_answers(M, W, thetas, cells)
        for theta in thetas:
            print(f"| {M:g} | {W:g} | {theta:g} | {math.tan(math.radians(theta)):.3g} |"
                  f" {steady_answer(M, theta, W, cells)} | {run_answer(M, theta, W, cells)} |"
                  f" {swept[theta]} |", flush=True)
    if not args.smoke:
        other_top(cells)
        evidence()


def other_top(cells, M=25.0, W=30.0, thetas=(70.0, 80.0)) -> None:
    """The expanding rows with the mean-free-path top (docs/model.md 10.3) instead of the
    default fixed load: the answer does not hang on the top condition."""
    print(f"\nWith [model] top = \"mean_free_path\", (M, W) = ({M:g}, {W:g}):\n")
    print(f"| θ (deg) | ekt steady | ekt run (t ≤ {RUN_TIME:g}) |")
    print("|---|---|---|")
    for theta in thetas:
        model = dict(top="mean_free_path")
        print(f"| {theta:g} | {steady_answer(M, theta, W, cells, model)} |"
              f" {run_answer(M, theta, W, cells, model)} |", flush=True)


if __name__ == "__main__":
    main()
