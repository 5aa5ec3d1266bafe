"""
Stopping and starting angles
============================

Where the flow stops, and where it starts, against the sidewall spacing W for a deep bed,
each by its definition:

* theta_stop of the steady branch: where the flowing branch ends when the slope is lowered
  (``ekt branch`` from 30 deg downwards), with the default fixed-load top and with the
  other reading of (3.12), ``[model] top = "mean_free_path"`` (docs/model.md 10.3);
* theta_stop of the tilting table: a steady flow at 30 deg lowered slowly in physical time
  (``ekt run --ramp 30:18:RATE``, fixed-load top) comes to rest at this slope (the run's
  ``theta_stop``); it lags the branch end by less as RATE falls;
* theta_start: the lowest slope at which a loose packing released at rest relaxes to the
  flowing state instead of jamming (``solve_steady(..., routes=False)``, fixed-load top).

Between theta_stop and theta_start both outcomes exist: hysteresis.  Which definitions
exist in this model: both theta_stop, and theta_start of a released packing.  A theta_start
of a pile at rest, raised until it moves, does not exist here: a pile at rest is rigid (in
the bed the shear produces no fluctuation energy and du/dz vanishes at T = 0), so a raising
ramp carries it unmoved to any slope (docs/histories.md, "Coming to rest").

    python examples/stopping_angle.py [--M 37] [--W 10 20 30 50] [--cells 100] [--rate 0.003] [--out stopping]

About ten minutes.  ``--fast`` (the documentation's gallery) does W = 10 and 30 on 50
cells, a ramp of 0.01 deg per time unit and theta_start to 0.2 deg.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from ekt_transient import (
    paper_case,  # noqa: E402
    solve_steady,  # noqa: E402
)
from ekt_transient.branch import trace  # noqa: E402
from ekt_transient.controller import RunFailed, run_history  # noqa: E402
from ekt_transient.plotting import save_figure  # noqa: E402
from ekt_transient.pseudotime import ConvergenceError  # noqa: E402

FIXED = dict(top="fixed_load")            # the default, named for the reader
MFP = dict(top="mean_free_path")


def branch_end(M, W, cells, model) -> float:
    """The lowest slope of the steady branch traced down from 30 deg."""
    branch = trace(paper_case(M, 30.0, W).with_model(**model), "theta", 30.0, 15.0,
                   cells=cells, stability=False)
    return float(branch.column("theta_deg").min())


def ramp_stop(M, W, cells, rate) -> float:
    """The slope at which the fixed-load flow, lowered from its 30 deg steady state at
    ``rate`` degrees per time unit, comes to rest (NaN if it does not by 18 deg)."""
    case = paper_case(M, 18.0, W).with_model(**FIXED)
    start = solve_steady(paper_case(M, 30.0, W).with_model(**FIXED), cells=cells)
    ramp = case.with_schedule([[0.0, 30.0], [12.0 / rate, 18.0]])
    try:
        history = run_history(ramp, 12.0 / rate + 500.0, snapshots=20, cells=cells, start=start)
    except RunFailed as exc:
        print(f"  ramp at W = {W:g} failed: {str(exc).splitlines()[0][:160]}")
        return float("nan")
    return float(history.theta_stop)


def starts_flowing(M, theta, W, cells) -> bool:
    """Does the loose packing released at rest relax to a flowing state (not jam)?"""
    try:
        r = solve_steady(paper_case(M, theta, W).with_model(**FIXED), cells=cells, routes=False)
    except ConvergenceError:
        return False
    return r.regime != "rest" and r.u_top > 0.1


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


def angles_figure(rows, M, cells, rate):
    fig, ax = plt.subplots(figsize=(6.4, 5.2))
    Ws = [r["W"] for r in rows]
    ax.plot(Ws, [r["theta_start"] for r in rows], "o-", color="C1",
            label="θ_start: a packing released at rest flows (fixed load)")
    ax.plot(Ws, [r["stop_branch_fixed"] for r in rows], "s-", color="C2",
            label="θ_stop: end of the steady branch (fixed load)")
    ax.plot(Ws, [r["stop_ramp_fixed"] for r in rows], "v--", color="C2", mfc="none",
            label=f"θ_stop: lowered at {rate:g}°/unit, comes to rest (fixed load)")
    ax.plot(Ws, [r["stop_branch_mfp"] for r in rows], "s:", color="C0",
            label="θ_stop: end of the steady branch (mean-free-path top, ν_h → ν_c)")
    ax.fill_between(Ws, [r["stop_branch_fixed"] for r in rows],
                    [r["theta_start"] for r in rows], color="0.9",
                    label="hysteresis: flowing and static both exist (fixed load)")
    ax.set_xlabel("sidewall spacing W/d")
    ax.set_ylabel("inclination θ (°)")
    ax.set_title(f"Stopping and starting angles, M = {M:g} (N = {cells})")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7.5, loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=1,
              frameon=False)
    fig.tight_layout()
    return fig


def main(argv=None):
    ap = argparse.ArgumentParser(description="Where the flow stops, and where it starts:"
                                 " theta_stop and theta_start against the sidewall spacing W.")
    ap.add_argument("--M", type=float, default=37.0)
    ap.add_argument("--W", type=float, nargs="+", default=[10.0, 20.0, 30.0, 50.0])
    ap.add_argument("--cells", type=int, default=100)
    ap.add_argument("--rate", type=float, default=0.003, help="lowering rate of the tilting"
                    " table, degrees per time unit")
    ap.add_argument("--out", default="stopping")
    ap.add_argument("--fast", action="store_true", help="for the documentation: W = 10 and 30,"
                    " 50 cells, a ramp of 0.01 deg per time unit, theta_start to 0.2 deg")
    args = ap.parse_args(argv)
    tol = 0.05
    if args.fast:
        args.W, args.cells, args.rate, tol = [10.0, 30.0], min(args.cells, 50), 0.01, 0.2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for W in args.W:
        row = dict(W=W, stop_branch_mfp=branch_end(args.M, W, args.cells, MFP),
                   stop_branch_fixed=branch_end(args.M, W, args.cells, FIXED),
                   stop_ramp_fixed=ramp_stop(args.M, W, args.cells, args.rate))
        row["theta_start"] = theta_start(args.M, W, args.cells, lo=row["stop_branch_fixed"],
                                         tol=tol)
        rows.append(row)
        print(f"W = {W:4g}: theta_stop = {row['stop_branch_mfp']:.2f} deg (branch end, mean-free-"
              f"path top), {row['stop_branch_fixed']:.2f} deg (branch end, fixed load),"
              f" {row['stop_ramp_fixed']:.2f} deg (lowered at {args.rate:g} deg/unit, fixed"
              f" load); theta_start = {row['theta_start']:.2f} deg (fixed load)", flush=True)
    (out / "stopping_angle.json").write_text(json.dumps(rows, indent=1))
    save_figure(angles_figure(rows, args.M, args.cells, args.rate), out / "stopping_angle.png")
    print(f"wrote {out}/stopping_angle.png and stopping_angle.json")


if __name__ == "__main__":
    main()
