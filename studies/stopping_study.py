"""Where the flow over a deep bed stops, for each top condition, against the
superstable-heap law of Taberlet et al. (2003), tan theta = mu_b + mu_w (h - delta)/W
(issue 21, item 6; docs/stopping.md).

For every top condition (``[model] top``: "paper", (3.12)-(3.14); "fixed_load", p_h = the
dilute ballistic layer's 2^1/2/36) and every W, the steady branch is traced down in theta
from ``--theta-from`` by pseudo-arclength continuation (``branch.trace``, as ``ekt branch``)
at the hold-up M.  Every point of the branch is a flowing steady state; each records
theta, h - delta, the flux, the top load over the weight p_h / (M cos theta) and nu_h.
The stop is the lowest theta of the branch (theta_stop) and h_stop = h - delta there; the
trace itself ends where the arclength step collapses or a solve fails, which is recorded.
A grid check repeats one W at other N, an M check at other hold-ups.  The law is fitted by
linear least squares (a) to the stop points over W and (b) to every point of every W on
the part of the branch above the stop (the states a slowly lowered slope passes through),
and (c) to all points with a bed.

    python studies/stopping_study.py [--W 10 20 30 40 50] [--M 37] [--cells 200]
        [--tops fixed_load mean_free_path] [--grid 100 400] [--grid-W 30] [--M-check 25 60]
        [--out studies/results/stopping] [--figure docs/stopping_taberlet.png] [--smoke]

Each trace is cached as one JSON file in ``--out`` (written atomically), so a second call
only reprints the tables and redraws; delete a file to recompute it.  About 2.5 min on one
core, ``nice``d.  No timings are asserted.  ``--smoke`` is the smallest run (W = 30, N = 50,
the paper's top, no checks; the cache and the figure in a temporary folder unless --out
and --figure are given), seconds long: CI runs it (tests/test_studies.py) so that the
study cannot silently break.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from ekt_transient import solve_steady  # noqa: E402
from ekt_transient.branch import TraceOptions, trace  # noqa: E402
from ekt_transient.case import paper_case  # noqa: E402
from ekt_transient.io import atomic_write_bytes  # noqa: E402
from ekt_transient.plotting import save_figure  # noqa: E402

TOPS = ("fixed_load", "mean_free_path")
TOP_LABELS = {"paper": "paper's top (3.12)-(3.14)", "fixed_load": "fixed load p_h = 2^½/36"}


def run_trace(top, M, W, cells, theta_from, theta_to, ds_max):
    """The branch from theta_from downwards: one record per point, the stop, the end."""
    case = paper_case(M, theta_from, W).with_model(top=top)
    points = []

    def keep(rec):
        points.append({k: (rec[k] if isinstance(rec[k], str) else float(rec[k]))
                       for k in ("theta_deg", "h", "delta", "flux", "u_top", "nu_h", "p_h",
                                 "regime")})

    t0 = time.perf_counter()
    try:
        branch = trace(case, "theta", theta_from, theta_to, cells=cells, stability=False,
                       options=TraceOptions(ds=0.5 * ds_max, ds_max=ds_max, progress=keep))
        stopped, folds = branch.stopped, branch.folds
    except Exception as err:   # noqa: BLE001 - a failed solve ends the branch; keep its points
        stopped, folds = f"failed: {type(err).__name__}: {err}", []
    for p in points:
        p["flowing"] = p["h"] - p["delta"]
        p["load"] = p["p_h"] / (M * math.cos(math.radians(p["theta_deg"])))
    return dict(top=top, M=M, W=W, cells=cells, theta_from=theta_from, ds_max=ds_max,
                points=points, stopped=stopped, folds=folds,
                wall_time=time.perf_counter() - t0)


def cached_trace(out, top, M, W, cells, theta_from, theta_to, ds_max):
    path = out / f"{top}_M{M:g}_W{W:g}_N{cells}_from{theta_from:g}_ds{ds_max:g}.json"
    if path.exists():
        return json.loads(path.read_text())
    print(f"  tracing top = {top}, M = {M:g}, W = {W:g}, N = {cells} ...", flush=True)
    result = run_trace(top, M, W, cells, theta_from, theta_to, ds_max)
    atomic_write_bytes(path, json.dumps(result, indent=1).encode())
    return result


def stop_of(result):
    """theta_stop, h_stop (at the lowest theta of the branch's bed points) and the index."""
    pts = result["points"]
    bed = [i for i, p in enumerate(pts) if p["regime"] == "bed"]
    if not bed:
        return None
    i = min(bed, key=lambda j: pts[j]["theta_deg"])
    return dict(i=i, theta=pts[i]["theta_deg"], h_stop=pts[i]["flowing"],
                flux=pts[i]["flux"], load=pts[i]["load"], nu_h=pts[i]["nu_h"],
                end_theta=pts[-1]["theta_deg"], end_h=pts[-1]["flowing"],
                end_flux=pts[-1]["flux"], past_fold=len(pts) - 1 - i,
                start_regime=pts[0]["regime"], stopped=result["stopped"])


def wall_split(top, M, W, cells, theta):
    """The x-momentum balance of the flowing layer of ``solve_steady`` at theta:
    sin(theta) m_f + s_h = s(delta) + F_w, with m_f the hold-up above delta and
    F_w = int_delta^h 2 mu_w p dz / W the sidewalls' drag on it.  Divided by p(delta) it is
    Taberlet's law, tan(theta) = s(delta)/p(delta) + mu_eff (h - delta)/W, which defines the
    bed-surface friction and the effective wall coefficient mu_eff = F_w W / (p(delta)
    (h - delta)) of this state; mean_mu_w is the p-weighted mean of mu_w over the layer."""
    case = paper_case(M, theta, W).with_model(top=top)
    r = solve_steady(case, cells=cells)
    if r.regime != "bed":
        return dict(theta=theta, regime=r.regime)
    z, nu, u, T, p, s = (np.asarray(a, float) for a in (r.z, r.nu, r.u, r.T, r.p, r.s))
    mat = case.material
    mu_w = mat.friction * (1.0 - np.exp(-mat.wall_friction_constant * np.abs(u)
                                        / np.sqrt(np.maximum(T, 1e-300))))
    keep = z >= r.delta
    zf = np.concatenate([[r.delta], z[keep]])

    def at_delta(a):
        return np.concatenate([[np.interp(r.delta, z, a)], a[keep]])

    pf, nuf, mwf = at_delta(p), at_delta(nu), at_delta(mu_w)
    F_w = 2.0 / W * np.trapezoid(mwf * pf, zf)
    m_f = np.trapezoid(nuf, zf)
    th = math.radians(theta)
    s_d, p_d = float(np.interp(r.delta, z, s)), float(pf[0])
    drive = math.sin(th) * m_f + r.p_h * math.tan(th)
    return dict(theta=theta, regime="bed", flowing=r.h - r.delta, m_f=float(m_f),
                bed_friction=s_d / p_d, mu_eff=F_w * W / (p_d * (r.h - r.delta)),
                mean_mu_w=float(np.trapezoid(mwf * pf, zf) / np.trapezoid(pf, zf)),
                imbalance=(drive - s_d - F_w) / drive, p_h=r.p_h)


def cached_split(out, top, M, W, cells, theta):
    path = out / f"split_{top}_M{M:g}_W{W:g}_N{cells}_theta{theta:.3f}.json"
    if path.exists():
        return json.loads(path.read_text())
    result = wall_split(top, M, W, cells, theta)
    atomic_write_bytes(path, json.dumps(result, indent=1).encode())
    return result


def fit_taberlet(x, tan_theta):
    """Least squares tan theta = mu_b + mu_w x: (mu_b, mu_w, their standard errors, the
    rms residual, the number of points)."""
    x, y = np.asarray(x, float), np.asarray(tan_theta, float)
    A = np.column_stack([np.ones_like(x), x])
    coef, *_ = np.linalg.lstsq(A, y, rcond=None)
    r = y - A @ coef
    dof = max(len(y) - 2, 1)
    cov = (r @ r / dof) * np.linalg.inv(A.T @ A)
    return dict(mu_b=float(coef[0]), mu_w=float(coef[1]), se_b=float(math.sqrt(cov[0, 0])),
                se_w=float(math.sqrt(cov[1, 1])), rms=float(math.sqrt(np.mean(r * r))),
                n=len(y))


def fits_for(results):
    """The three fits of one top condition over its W's."""
    stops, upper, every = [], [], []
    for res in results:
        s = stop_of(res)
        if s is None:
            continue
        W = res["W"]
        stops.append((s["h_stop"] / W, math.tan(math.radians(s["theta"]))))
        for j, p in enumerate(res["points"]):
            if p["regime"] != "bed":
                continue
            xy = (p["flowing"] / W, math.tan(math.radians(p["theta_deg"])))
            every.append(xy)
            if j <= s["i"]:
                upper.append(xy)
    out = {}
    for name, xy in (("stops", stops), ("above the stop", upper), ("all bed points", every)):
        if len(xy) >= 3:
            out[name] = fit_taberlet(*zip(*xy))
    return out


def table(header, rows):
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def stop_rows(results):
    rows = []
    for res in results:
        s = stop_of(res)
        if s is None:
            rows.append([res["top"], f"{res['M']:g}", f"{res['W']:g}", res["cells"],
                         "no bed point", "", "", "", "", "", res["stopped"]])
            continue
        rows.append([res["top"], f"{res['M']:g}", f"{res['W']:g}", res["cells"],
                     f"{s['theta']:.3f}", f"{s['h_stop']:.2f}", f"{s['flux']:.3g}",
                     f"{s['load']:.3g}", f"{s['nu_h']:.4f}",
                     f"{s['end_theta']:.3f} / {s['end_h']:.2f} / {s['end_flux']:.3g}"
                     f" ({s['past_fold']} points past the stop)", res["stopped"]])
    return rows


STOP_HEADER = ["top", "M", "W", "N", "θ_stop (°)", "h_stop = h − δ", "flux at the stop",
               "p_h / (M cos θ)", "ν_h", "end of the trace: θ / h − δ / flux", "why it ended"]


def draw(results_by_top, fits, path):
    """tan theta against (h - delta)/W per top condition (one panel each), and
    theta_stop(W), h_stop(W) for every top condition."""
    tops = list(results_by_top)
    fig, axes = plt.subplots(2, 2, figsize=(12, 10.5))
    Ws = sorted({r["W"] for rs in results_by_top.values() for r in rs})
    colours = {W: plt.cm.viridis(k / max(len(Ws) - 1, 1) * 0.9) for k, W in enumerate(Ws)}
    markers = {"mean_free_path": "o", "fixed_load": "s"}
    top_colour = {"mean_free_path": "C0", "fixed_load": "C3"}
    for ax, top in zip(axes[0], tops):
        xmax = 0.0
        for res in results_by_top[top]:
            s = stop_of(res)
            if s is None:
                continue
            W, c = res["W"], colours[res["W"]]
            x = np.array([p["flowing"] / W for p in res["points"]])
            y = np.tan(np.radians([p["theta_deg"] for p in res["points"]]))
            bed = np.array([p["regime"] == "bed" for p in res["points"]])
            i = s["i"]
            up = bed[:i + 1]
            ax.plot(x[:i + 1][up], y[:i + 1][up], markers[top] + "-", color=c, ms=4, lw=0.8,
                    label=f"W = {W:g}: branch down to the stop")
            ax.plot(x[i:], y[i:], ":", color=c, lw=1)
            ax.plot(x[i + 1:], y[i + 1:], markers[top], mfc="none", color=c, ms=4)
            ax.plot(x[i], y[i], "*", color=c, mec="k", ms=15, zorder=5)
            xmax = max(xmax, float(x[bed].max()))
        xs = np.linspace(0.0, xmax * 1.03, 50)
        for name, style, what in (("stops", "k-", "the stop points"),
                                  ("above the stop", "k--", "all points down to the stops")):
            f = fits.get(top, {}).get(name)
            if f:
                ax.plot(xs, f["mu_b"] + f["mu_w"] * xs, style, lw=1.2,
                        label=f"fit to {what}: μ_b = {f['mu_b']:.3f}, μ_w = {f['mu_w']:.3f},"
                              f" rms {f['rms']:.1e}")
        ax.plot([], [], "*", color="0.6", mec="k", ms=12,
                label="stop: the lowest θ of the branch (θ_stop, h_stop)")
        ax.plot([], [], markers[top], mfc="none", color="0.5", ls=":",
                label="past the stop: the branch turns back up in θ")
        lo, hi = ax.get_ylim()
        ax.set_ylim(lo, hi + 0.5 * (hi - lo))     # room for the legend above the branches
        ax.set_xlabel("(h − δ) / W")
        ax.set_ylabel("tan θ")
        ax.set_title(f"{TOP_LABELS[top]}: the steady branch from 30°", fontsize=10)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper left")
    ax_t, ax_h = axes[1]
    for top in tops:
        rows = [(r["W"], stop_of(r)) for r in results_by_top[top]]
        rows = [(W, s) for W, s in rows if s is not None]
        Wa = np.array([W for W, _ in rows], float)
        hs = np.array([s["h_stop"] for _, s in rows])
        ax_t.plot(Wa, [s["theta"] for _, s in rows], markers[top] + "-", color=top_colour[top],
                  label=f"θ_stop, {TOP_LABELS[top]}")
        ax_t.plot(Wa, [s["end_theta"] for _, s in rows], markers[top] + ":", mfc="none",
                  color=top_colour[top], label=f"θ where the trace ended, {TOP_LABELS[top]}")
        f = fits.get(top, {}).get("stops")
        if f:
            ax_t.plot(Wa, np.degrees(np.arctan(f["mu_b"] + f["mu_w"] * hs / Wa)), "-",
                      color="0.6", lw=3, alpha=0.5, zorder=0)
        ax_h.plot(Wa, hs, markers[top] + "-", color=top_colour[top],
                  label=f"h_stop, {TOP_LABELS[top]}")
        ax_h.plot(Wa, [s["end_h"] for _, s in rows], markers[top] + ":", mfc="none",
                  color=top_colour[top], label=f"h − δ where the trace ended, {TOP_LABELS[top]}")
    ax_t.plot([], [], "-", color="0.6", lw=3, alpha=0.5,
              label="the fit to the stops, at each h_stop(W)")
    ax_t.set_ylabel("θ (°)")
    ax_t.set_title("stopping angle", fontsize=10)
    ax_h.set_ylabel("flowing thickness h − δ (d)")
    ax_h.set_title("flowing thickness at the stop", fontsize=10)
    for ax in (ax_t, ax_h):
        ax.set_xlabel("sidewall spacing W / d")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    ax_h.set_ylim(bottom=0.0)
    M = results_by_top[tops[0]][0]["M"]
    N = results_by_top[tops[0]][0]["cells"]
    fig.suptitle("Flow over a deep bed down to the stop, against Taberlet et al. (2003):"
                 f" tan θ = μ_b + μ_w (h − δ)/W  (M = {M:g}, N = {N})", fontsize=11)
    fig.tight_layout()
    save_figure(fig, path)


def main(argv=None):
    ap = argparse.ArgumentParser(description="theta_stop(W), h_stop(W) per top condition and"
                                 " the fit of tan theta = mu_b + mu_w (h - delta)/W.")
    ap.add_argument("--W", type=float, nargs="+", default=[10.0, 20.0, 30.0, 40.0, 50.0])
    ap.add_argument("--M", type=float, default=37.0, help="hold-up (deep enough for a bed)")
    ap.add_argument("--cells", type=int, default=200)
    ap.add_argument("--tops", nargs="+", default=list(TOPS), choices=TOPS)
    ap.add_argument("--theta-from", type=float, default=30.0)
    ap.add_argument("--theta-to", type=float, default=10.0)
    ap.add_argument("--ds-max", type=float, default=0.5,
                    help="largest arclength step (small enough to sample the stop)")
    ap.add_argument("--grid", type=int, nargs="*", default=[100, 400],
                    help="other N for the grid check at --grid-W")
    ap.add_argument("--grid-W", type=float, default=30.0)
    ap.add_argument("--M-check", type=float, nargs="*", default=[25.0, 60.0],
                    help="other hold-ups at --grid-W")
    ap.add_argument("--split-above", type=float, default=0.05,
                    help="the wall-friction split is taken this far (deg) above theta_stop")
    ap.add_argument("--split-thetas", type=float, nargs="*", default=[26.0, 28.0, 30.0],
                    help="the split also at these slopes (deg), up the branch")
    ap.add_argument("--out", help="cache folder, one JSON per trace (default"
                    " studies/results/stopping)")
    ap.add_argument("--figure", help="the figure (default docs/stopping_taberlet.png)")
    ap.add_argument("--smoke", action="store_true", help="the smallest run, for CI: W = 30,"
                    " N = 50, the paper's top, no checks, into a temporary folder")
    args = ap.parse_args(argv)
    if args.smoke:
        args.W, args.cells, args.tops = [30.0], 50, ["fixed_load"]
        args.grid, args.M_check, args.split_thetas = [], [], []
        with tempfile.TemporaryDirectory() as scratch:
            args.out = args.out or scratch
            args.figure = args.figure or str(Path(scratch) / "stopping_taberlet.png")
            return study(args)
    args.out = args.out or str(ROOT / "studies" / "results" / "stopping")
    args.figure = args.figure or str(ROOT / "docs" / "stopping_taberlet.png")
    return study(args)


def study(args) -> None:
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()

    def get(top, M, W, N):
        return cached_trace(out, top, M, W, N, args.theta_from, args.theta_to, args.ds_max)

    main_runs = {top: [get(top, args.M, W, args.cells) for W in args.W] for top in args.tops}
    grid_runs = [get(top, args.M, args.grid_W, N) for top in args.tops
                 for N in sorted({*args.grid, args.cells})]
    m_runs = [get(top, M, args.grid_W, args.cells) for top in args.tops
              for M in sorted({*args.M_check, args.M})]
    fits = {top: fits_for(runs) for top, runs in main_runs.items()}
    splits = []
    for top in args.tops:
        for res in main_runs[top]:
            st = stop_of(res)
            if st is not None:
                theta = round(st["theta"] + args.split_above, 3)
                splits.append((top, res["W"], cached_split(out, top, args.M, res["W"],
                                                           args.cells, theta)))
            for theta in args.split_thetas:
                splits.append((top, res["W"], cached_split(out, top, args.M, res["W"],
                                                           args.cells, theta)))

    print(f"\n## Stops, M = {args.M:g}, N = {args.cells}\n")
    print(table(STOP_HEADER, [r for top in args.tops for r in stop_rows(main_runs[top])]))
    print(f"\n## Grid check, W = {args.grid_W:g}\n")
    print(table(STOP_HEADER, stop_rows(grid_runs)))
    print(f"\n## Hold-up check, W = {args.grid_W:g}\n")
    print(table(STOP_HEADER, stop_rows(m_runs)))
    print("\n## Fits of tan θ = μ_b + μ_w (h − δ)/W\n")
    rows = [[top, name, f["n"], f"{f['mu_b']:.4f} ± {f['se_b']:.4f}",
             f"{f['mu_w']:.4f} ± {f['se_w']:.4f}", f"{f['rms']:.2e}"]
            for top in args.tops for name, f in fits[top].items()]
    print(table(["top", "fitted to", "points", "μ_b ± s.e.", "μ_w ± s.e.",
                 "rms residual in tan θ"], rows))
    print(f"\n## The balance of the flowing layer {args.split_above:g}° above the stop and"
          f" at {', '.join(f'{t:g}' for t in args.split_thetas)}°\n")
    rows = []
    for top, W, d in splits:
        if d["regime"] != "bed":
            rows.append([top, f"{W:g}", f"{d['theta']:.3f}", d["regime"], "", "", "", "", ""])
            continue
        rows.append([top, f"{W:g}", f"{d['theta']:.3f}", f"{d['flowing']:.2f}",
                     f"{math.tan(math.radians(d['theta'])):.4f}", f"{d['bed_friction']:.4f}",
                     f"{d['mu_eff']:.4f}", f"{d['mean_mu_w']:.4f}", f"{d['imbalance']:.1e}"])
    print(table(["top", "W", "θ (°)", "h − δ", "tan θ", "s(δ)/p(δ)", "μ_eff",
                 "p-weighted mean μ_w", "balance residual"], rows))
    draw(main_runs, fits, args.figure)
    spent = sum(r["wall_time"] for rs in main_runs.values() for r in rs)
    spent += sum(r["wall_time"] for r in grid_runs + m_runs if r["cells"] != args.cells
                 or r["M"] != args.M)
    atomic_write_bytes(out / "fits.json", json.dumps(fits, indent=1).encode())
    print(f"\nwrote {args.figure}; traces took {spent:.0f} s when computed, this call"
          f" {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
