"""Does every mode give the same answer to "does it flow?"

For each case and top condition: ``ekt steady``, the end of ``ekt run --protocol dem
--t-end 3000``, a lowering ramp from the 30 deg steady state (0.01 deg per time unit to
the case's slope, then held for 3000), ``ekt sweep`` over the cases' slopes of one (M, W),
and ``ekt branch`` traced down from 30 deg (its regime at the case's slope: below the
branch's lowest slope, rest with the fixed load and "no state" with the mean-free-path
top), at N cells.  A row gives each mode's regime, flux and delta (or why it failed), and
whether they agree: the same regime and, when flowing, the flux within 1 % and delta
within 1 d (the branch: its regime).  Where a steady flow exists that physical time does
not reach, the run's summary names it (``steady_flux``), and the row says so.

    python studies/modes_agree.py [--cells 200] [--tops fixed_load mean_free_path] [--out DIR] [--smoke]

Results are cached in ``studies/results/modes_agree/`` (delete to recompute); the table
is printed as Markdown.  Several minutes per top condition on one core.  ``--smoke`` (one
case, 50 cells, nothing written), seconds long: CI runs it (tests/test_studies.py).
"""
from __future__ import annotations

import argparse
import json
import math
import tempfile
import time
from pathlib import Path

import numpy as np

from ekt_transient import paper_case, solve_steady
from ekt_transient.branch import trace
from ekt_transient.controller import run_history
from ekt_transient.pseudotime import ConvergenceError
from ekt_transient.sweep import run_sweep

CASES = ([(25, th, 30) for th in (18, 20, 21, 21.5, 22, 22.5, 23, 24)]
         + [(37, th, 20) for th in (21, 22, 23, 24)]
         + [(15, th, 10) for th in (22, 23, 24, 25)])
RAMP_RATE = 0.01
HOLD = 3000.0


STOPPED = ("rest", "no state")     # the answers below the end of the flowing branch


def outcome(result) -> dict:
    stopped = result.regime in STOPPED
    return dict(regime=result.regime, flux=0.0 if stopped else result.flux,
                delta=result.delta if math.isfinite(result.delta) and not stopped else None,
                t_stop=result.stats.get("t_stop"), steps=result.stats.get("steps"),
                steady_flux=result.stats.get("steady_flux"))


def line_modes(M, W, thetas, top, cells) -> dict:
    """ekt sweep over ``thetas`` and ekt branch from 30 deg down, for one (M, W): the
    sweep's record and the branch's regime at each slope."""
    case = paper_case(M, 30.0, W).with_model(top=top)
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        records = run_sweep(case, [M], thetas, [W], f"{tmp}/s.csv", cells=cells)
    for rec in records:
        out.setdefault(rec["theta_deg"], {})["sweep"] = dict(
            regime=rec.get("regime") or "failed", error=str(rec.get("error", ""))[:120],
            flux=0.0 if rec.get("regime") in STOPPED else rec.get("flux"),
            delta=rec.get("delta") if rec.get("regime") not in STOPPED and
            math.isfinite(rec.get("delta", math.nan)) else None)
    branch = trace(case, "theta", 30.0, min(thetas) - 1.0, cells=cells, stability=False)
    theta = branch.column("theta_deg")
    lowest = float(theta.min())
    for th in thetas:
        if th < lowest:
            regime = "no state" if top == "mean_free_path" else "rest"
        else:   # the first point of the traced branch at or below th
            below = np.nonzero(theta <= th + 1e-9)[0]
            k = int(below[0]) if below.size else -1
            regime = str(branch.column("regime")[k])
        out.setdefault(th, {})["branch"] = dict(regime=regime, flux=None, delta=None,
                                                 theta_stop=lowest)
    return out


def failed(exc) -> dict:
    return dict(regime="failed", error=str(exc).split(";")[0][:120])


def run_case(M, theta, W, top, cells) -> dict:
    case = paper_case(M, theta, W).with_model(top=top)
    row = {}
    try:
        row["steady"] = outcome(solve_steady(case, cells=cells))
    except ConvergenceError as exc:
        row["steady"] = failed(exc)
    try:
        row["dem"] = outcome(run_history(case, HOLD, snapshots=5, cells=cells,
                                         protocol="dem").final)
    except ConvergenceError as exc:
        row["dem"] = failed(exc)
    try:
        start = solve_steady(paper_case(M, 30, W).with_model(top=top), cells=cells)
        ramp_end = (30.0 - theta) / RAMP_RATE
        ramped = case.with_schedule([[0.0, 30.0], [ramp_end, theta]])
        row["ramp"] = outcome(run_history(ramped, ramp_end + HOLD, snapshots=5, cells=cells,
                                          start=start).final)
    except ConvergenceError as exc:
        row["ramp"] = failed(exc)
    return row


MODES = ("steady", "dem", "ramp", "sweep", "branch")


def agree(row) -> bool:
    modes = [row[m] for m in MODES if m in row]
    if len({m["regime"] for m in modes}) != 1 or modes[0]["regime"] == "failed":
        return False
    if modes[0]["regime"] in STOPPED:
        return True
    f0, d0 = modes[0]["flux"], modes[0]["delta"]
    for m in modes[1:]:
        if m["flux"] is None:          # the branch: its regime only
            continue
        if abs(m["flux"] / f0 - 1.0) > 0.01:
            return False
        if (d0 is None) != (m["delta"] is None) or (d0 is not None and abs(m["delta"] - d0) > 1.0):
            return False
    return True


def named(row) -> bool:
    """Where the regimes differ: every answer names the other (a run ending with no state
    names the steady flow it did not reach, and that flow's summary says a slowing flow can
    reach the end of the top's range first)."""
    flux = row["dem"].get("steady_flux")
    return (row["steady"]["regime"] in ("bed", "no bed") and row["dem"]["regime"] == "no state"
            and flux is not None and math.isfinite(flux)
            and abs(flux / row["steady"]["flux"] - 1.0) < 0.01)


def cell_text(m) -> str:
    if m["regime"] == "failed":
        return f"failed: {m['error']}"
    if m["regime"] in STOPPED:
        t = m.get("t_stop")
        steps = f", {m['steps']} steps" if m.get("steps") and m["regime"] == "no state" else ""
        stop = f" (θ_stop {m['theta_stop']:.2f})" if m.get("theta_stop") else ""
        return m["regime"] + (f" (t_stop {t:.0f})" if t and math.isfinite(t) else "") + steps + stop
    if m["flux"] is None:
        return m["regime"]
    return f"{m['regime']}, flux {m['flux']:.4g}, δ {m['delta']:.2f}" if m["delta"] is not None \
        else f"{m['regime']}, flux {m['flux']:.4g}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cells", type=int, default=200)
    ap.add_argument("--tops", nargs="+", default=["fixed_load", "mean_free_path"])
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "modes_agree"))
    ap.add_argument("--smoke", action="store_true", help="one case, 50 cells (CI)")
    args = ap.parse_args(argv)
    out = Path(args.out)
    if not args.smoke:             # a smoke run writes nothing
        out.mkdir(parents=True, exist_ok=True)
    cases = CASES[-1:] if args.smoke else CASES
    cells = 50 if args.smoke else args.cells
    for top in args.tops:
        cache = out / f"{top}_N{cells}.json"
        table = json.loads(cache.read_text()) if cache.exists() and not args.smoke else {}
        print(f"\n### top = {top}, N = {cells}\n")
        print("| case (M, θ, W) | ekt steady | DEM protocol | ramp from 30° | ekt sweep |"
              " ekt branch | agree |")
        print("|---|---|---|---|---|---|---|")
        lines: dict = {}
        for M, theta, W in cases:
            lines.setdefault((M, W), []).append(theta)
        for M, theta, W in cases:
            key = f"{M}_{theta}_{W}"
            if "steady" not in table.get(key, {}) or "sweep" not in table[key]:
                t0 = time.perf_counter()
                if "steady" not in table.get(key, {}):
                    table.setdefault(key, {}).update(run_case(M, theta, W, top, cells))
                if "sweep" not in table[key]:
                    line = line_modes(M, W, lines[(M, W)], top, cells)
                else:
                    line = {}
                for th, modes in line.items():
                    table.setdefault(f"{M}_{th:g}_{W}" if th != int(th) else f"{M}_{int(th)}_{W}",
                                     {}).update(modes)
                table[key]["seconds"] = time.perf_counter() - t0
                if not args.smoke:
                    cache.write_text(json.dumps(table, indent=1))
            row = table[key]
            verdict = "yes" if agree(row) else ("named" if named(row) else "**no**")
            print(f"| ({M}, {theta}, {W}) | {cell_text(row['steady'])} | {cell_text(row['dem'])} |"
                  f" {cell_text(row['ramp'])} | {cell_text(row['sweep'])} |"
                  f" {cell_text(row['branch'])} | {verdict} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
