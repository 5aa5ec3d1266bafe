"""
Stopping and starting angles
============================

Where the flow stops, and where it starts: theta_stop and theta_start against the
sidewall spacing W for a deep bed.

theta_stop is where the flowing steady branch ends when the slope is lowered from a
flowing state (the DEM path: ``ekt branch`` from 30 deg downwards; below it the column comes
to rest); theta_start is the lowest slope at which a loose packing released at rest
(``solve_steady(..., routes=False)``, the relaxation without stepping in theta) reaches the
flowing state instead of jamming.  Between the two both outcomes exist: hysteresis.

    python examples/stopping_angle.py [--M 37] [--W 10 20 30 50] [--cells 100] [--out stopping]

A few minutes.  ``--fast`` (the documentation's gallery) does W = 10 and 30 on 50 cells,
with theta_start to 0.2 deg.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from ekt_transient import paper_case  # noqa: E402
from ekt_transient.branch import trace  # noqa: E402
from ekt_transient.plotting import branch_figure, save_figure  # noqa: E402
from ekt_transient.steady import solve_steady  # noqa: E402
from ekt_transient.stepper import ConvergenceError  # noqa: E402


def starts_flowing(M, theta, W, cells) -> bool:
    """Does the loose packing released at rest relax to a flowing state (not jam)?"""
    try:
        r = solve_steady(paper_case(M, theta, W), cells=cells, routes=False)
    except ConvergenceError:
        return False
    return r.u_top > 0.1


def theta_start(M, W, cells, lo, hi=35.0, tol=0.05) -> float:
    """Bisection for the lowest slope at which the released packing flows."""
    if not starts_flowing(M, hi, W, cells):
        return float("nan")
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        if starts_flowing(M, mid, W, cells):
            hi = mid
        else:
            lo = mid
    return hi


def plot_angles(rows, M, cells, path):
    fig, ax = plt.subplots(figsize=(6, 5))
    Ws = [r["W"] for r in rows]
    ax.plot(Ws, [r["theta_start"] for r in rows], "o-", color="C1",
            label="θ_start: a packing released at rest flows")
    ax.plot(Ws, [r["theta_stop"] for r in rows], "s-", color="C0",
            label="θ_stop: end of the flowing branch")
    ax.plot(Ws, [r["theta_stable"] for r in rows], "v--", color="C0", mfc="none",
            label="lowest point found stable in physical time")
    ax.fill_between(Ws, [r["theta_stop"] for r in rows], [r["theta_start"] for r in rows],
                    color="0.9", label="between the branch end and θ_start")
    ax.set_xlabel("sidewall spacing W/d")
    ax.set_ylabel("inclination θ (°)")
    ax.set_title(f"Stopping and starting angles, M = {M:g} (N = {cells})")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.15), ncol=2,
              frameon=False)
    fig.tight_layout()
    save_figure(fig, path)


def main(argv=None):
    ap = argparse.ArgumentParser(description="Where the flow stops, and where it starts:"
                                 " theta_stop and theta_start against the sidewall spacing W.")
    ap.add_argument("--M", type=float, default=37.0)
    ap.add_argument("--W", type=float, nargs="+", default=[10.0, 20.0, 30.0, 50.0])
    ap.add_argument("--cells", type=int, default=100)
    ap.add_argument("--out", default="stopping")
    ap.add_argument("--fast", action="store_true", help="for the documentation: W = 10 and 30,"
                    " 50 cells, theta_start to 0.2 deg")
    args = ap.parse_args(argv)
    tol = 0.05
    if args.fast:
        args.W, args.cells, tol = [10.0, 30.0], min(args.cells, 50), 0.2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for W in args.W:
        branch = trace(paper_case(args.M, 30.0, W), "theta", 30.0, 15.0, cells=args.cells,
                       stability=True)
        branch.write(out / f"branch_W{W:g}.csv")
        save_figure(branch_figure(branch), out / f"branch_W{W:g}.png")
        theta = branch.column("theta_deg")
        stable = branch.column("stable")
        stop = float(theta.min())
        stable_theta = theta[stable == 1.0]
        loss = float(stable_theta.min()) if stable_theta.size else float("nan")
        start = theta_start(args.M, W, args.cells, lo=stop, tol=tol)
        rows.append(dict(W=W, theta_stop=stop, theta_stable=loss, theta_start=start,
                         folds=branch.folds, ended=branch.stopped))
        print(f"W = {W:4g}: theta_stop = {stop:.2f} deg (branch end), stable in physical time"
              f" down to {loss:.2f} deg, theta_start = {start:.2f} deg; {branch.summary()}",
              flush=True)
    (out / "stopping_angle.json").write_text(json.dumps(rows, indent=1))
    plot_angles(rows, args.M, args.cells, out / "stopping_angle.png")
    print(f"wrote {out}/stopping_angle.png, stopping_angle.json and the branches")


if __name__ == "__main__":
    main()
