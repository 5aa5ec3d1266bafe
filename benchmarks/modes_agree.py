"""Does every mode give the same answer to "does it flow?" (issue 21)?

For each case and top condition: ``ekt steady``, the end of ``ekt run --protocol dem
--t-end 3000``, and a lowering ramp from the 30 deg steady state (0.01 deg per time unit
to the case's slope, then held for 3000), at N cells.  A row gives each mode's regime,
flux and delta (or why it failed), and whether they agree: the same regime and, when
flowing, the flux within 1 % and delta within 1 d.

    python benchmarks/modes_agree.py [--cells 200] [--tops fixed_load mean_free_path] [--out DIR] [--smoke]

Results are cached in ``benchmarks/results/modes_agree/`` (delete to recompute); the table
is printed as Markdown.  Several minutes per top condition on one core.  ``--smoke`` (one
case, 50 cells, nothing written), seconds long: CI runs it (tests/test_benchmarks.py).
"""
from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

from ekt_transient import paper_case
from ekt_transient.controller import run_history
from ekt_transient.steady import solve_steady
from ekt_transient.stepper import ConvergenceError

CASES = ([(25, th, 30) for th in (18, 20, 21, 21.5, 22, 22.5, 23, 24)]
         + [(37, th, 20) for th in (21, 22, 23, 24)]
         + [(15, th, 10) for th in (22, 23, 24, 25)])
RAMP_RATE = 0.01
HOLD = 3000.0


def outcome(result) -> dict:
    return dict(regime=result.regime, flux=result.flux if result.regime != "rest" else 0.0,
                delta=result.delta if math.isfinite(result.delta) else None,
                t_stop=result.stats.get("t_stop"))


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


def agree(row) -> bool:
    modes = [row[m] for m in ("steady", "dem", "ramp")]
    if len({m["regime"] for m in modes}) != 1 or modes[0]["regime"] == "failed":
        return False
    if modes[0]["regime"] == "rest":
        return True
    f0, d0 = modes[0]["flux"], modes[0]["delta"]
    for m in modes[1:]:
        if abs(m["flux"] / f0 - 1.0) > 0.01:
            return False
        if (d0 is None) != (m["delta"] is None) or (d0 is not None and abs(m["delta"] - d0) > 1.0):
            return False
    return True


def cell_text(m) -> str:
    if m["regime"] == "failed":
        return f"failed: {m['error']}"
    if m["regime"] == "rest":
        t = m.get("t_stop")
        return "rest" + (f" (t_stop {t:.0f})" if t else "")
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
        print("| case (M, θ, W) | ekt steady | DEM protocol | ramp from 30° | agree |")
        print("|---|---|---|---|---|")
        for M, theta, W in cases:
            key = f"{M}_{theta}_{W}"
            if key not in table:
                t0 = time.perf_counter()
                table[key] = run_case(M, theta, W, top, cells)
                table[key]["seconds"] = time.perf_counter() - t0
                if not args.smoke:
                    cache.write_text(json.dumps(table, indent=1))
            row = table[key]
            print(f"| ({M}, {theta}, {W}) | {cell_text(row['steady'])} | {cell_text(row['dem'])} |"
                  f" {cell_text(row['ramp'])} | {'yes' if agree(row) else '**no**'} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
