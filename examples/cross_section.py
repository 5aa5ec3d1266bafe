"""
The cross-section between the sidewalls
=======================================

The steady cross-section (docs/cross_section.md) of the paper's cases, the walls acting
through their own conditions (flat, frictional: wall-grain friction mu = 0.5 and
restitution e_w = 0.88, nothing fitted), against the column with the paper's fitted wall
friction (Louge's law, C = 0.14); both with the fixed-load top.  Reports the span
averages, the effective wall friction mu_w = (wall shear traction) / (wall pressure)
that the cross-section produces against u/T^1/2 (on the paper's figure-6 axes, with
Louge's law at C = 0.14 and the C that fits it), and narrow (W = 10) against wide
(W = 50) channels::

    python examples/cross_section.py [--out cross_section] [--cells 60] [--span 8] [--fast]

``--fast`` solves (25, 30 deg, 30) alone on a coarse grid (N = 40, 3 columns across the
half span), seconds long.  ``--span`` columns across the half span at W = 30; other
widths keep the column width W / (2 Ny).  The half span with a mirror plane at y = 0 is used (the full
span finds the same symmetric state: tests/test_xsection.py).
"""
from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from scipy.optimize import minimize_scalar  # noqa: E402

from ekt_transient import (
    paper_case,  # noqa: E402
    solve_steady,  # noqa: E402
)
from ekt_transient.pseudotime import ConvergenceError  # noqa: E402
from ekt_transient.xsection.solve import solve_cross_section  # noqa: E402

PAPER_CASES = [(25.0, 30.0, 30.0), (25.0, 25.0, 30.0), (37.0, 35.0, 20.0)]
WIDTHS = [(25.0, 30.0, 10.0), (25.0, 30.0, 50.0)]


def louge(x, C, mu=0.5):
    return mu * (1.0 - np.exp(-C * x))


def fit_C(x, mu_w, mu=0.5):
    """The C of Louge's law mu (1 - exp(-C x)) that fits (x, mu_w) in least squares."""
    ok = np.isfinite(x) & np.isfinite(mu_w) & (x > 0)
    res = minimize_scalar(lambda C: float(np.sum((louge(x[ok], C, mu) - mu_w[ok]) ** 2)),
                          bounds=(1e-4, 20.0), method="bounded")
    return float(res.x)


def mirrored(res, name):
    """A (Ny, N) field of a half-span result over the full span (y < 0 mirrored)."""
    f = getattr(res, name)
    return np.concatenate([f[::-1], f]) if res.half else f


def full_y(res):
    return np.concatenate([-res.y[::-1], res.y]) if res.half else res.y


def corners(res):
    """Cell corners (Ny + 1, N + 1) in (y, z) for pcolormesh: the y faces, and the face
    heights of neighbouring columns averaged."""
    y = full_y(res)
    dy = y[1] - y[0]
    yf = np.concatenate([y - 0.5 * dy, [y[-1] + 0.5 * dy]])
    z = mirrored(res, "z")
    nu = mirrored(res, "nu")
    zf = np.zeros((len(y), nu.shape[1] + 1))
    for j in range(len(y)):
        # centres z_i = (z_{i-1/2} + z_{i+1/2}) / 2 => the faces, from z = 0 up
        zc = z[j]
        faces = np.empty(len(zc) + 1)
        faces[0] = 0.0
        for i in range(len(zc)):
            faces[i + 1] = 2.0 * zc[i] - faces[i]
        zf[j] = faces
    Z = np.empty((len(y) + 1, nu.shape[1] + 1))
    Z[1:-1] = 0.5 * (zf[1:] + zf[:-1])
    Z[0], Z[-1] = zf[0], zf[-1]
    Y = np.repeat(yf[:, None], nu.shape[1] + 1, axis=1)
    return Y, Z


def fields_figure(res, title):
    Y, Z = corners(res)
    y = full_y(res)
    fig, axes = plt.subplots(2, 2, figsize=(11, 8), constrained_layout=True)
    nu, u, T = mirrored(res, "nu"), mirrored(res, "u"), mirrored(res, "T")
    h, delta, u_h = (np.concatenate([a[::-1], a]) if res.half else a
                     for a in (res.h, res.delta, res.u_h))
    ax = axes[0, 0]
    pc = ax.pcolormesh(Y, Z, nu, cmap="viridis", shading="flat")
    fig.colorbar(pc, ax=ax, label="ν")
    ax.plot(y, h, "w-", lw=1.5, label="free surface h(y)")
    ax.plot(y, delta, "r--", lw=1.5, label="bed surface δ(y)")
    ax.legend(loc="upper center", fontsize=8)
    ax.set(xlabel="y", ylabel="z", title="volume fraction ν(y, z)")
    ax = axes[0, 1]
    zc = mirrored(res, "z")
    Yc = np.repeat(y[:, None], zc.shape[1], axis=1)
    pc = ax.pcolormesh(Y, Z, u, cmap="magma", shading="flat")
    fig.colorbar(pc, ax=ax, label="u")
    cs = ax.contour(Yc, zc, u, levels=10, colors="w", linewidths=0.7)
    ax.clabel(cs, fontsize=7, fmt="%.1f")
    ax.plot(y, delta, "c--", lw=1.2)
    ax.set(xlabel="y", ylabel="z", title="down-slope velocity u(y, z)")
    ax = axes[1, 0]
    pc = ax.pcolormesh(Y, Z, np.log10(T), cmap="inferno", shading="flat")
    fig.colorbar(pc, ax=ax, label="log₁₀ T")
    ax.plot(y, delta, "c--", lw=1.2)
    ax.set(xlabel="y", ylabel="z", title="granular temperature (log scale)")
    ax = axes[1, 1]
    ax.plot(y, u_h, "o-", label="surface velocity u(y, h)")
    ax.set(xlabel="y", ylabel="u(y, h)", title="surface velocity across the channel")
    ax2 = ax.twinx()
    # the isobar tilt: the lateral pressure gradient at fixed height that no secondary
    # flow balances in this model (docs/cross_section.md section 2)
    tilt = np.gradient(zc[:, zc.shape[1] // 2], y)
    ax2.plot(y, tilt, "s--", color="C3", label="isobar slope ∂z/∂y|ₘ at mid mass")
    ax2.set_ylabel("∂z/∂y at fixed m", color="C3")
    ax.legend(loc="lower center", fontsize=8)
    ax2.legend(loc="upper center", fontsize=8)
    fig.suptitle(title)
    return fig


def span_figure(pairs):
    fig, axes = plt.subplots(1, 4, figsize=(14, 4.5), constrained_layout=True, sharey=True)
    for k, (label, res, col) in enumerate(pairs):
        zg = np.linspace(0.0, max(res.h.max(), col.h), 400)
        avg = res.span_average(zg)
        c = f"C{k}"
        for ax, name in zip(axes, ("u", "nu", "T", "p")):
            ax.plot(avg[name], zg, "-", color=c, label=f"{label} cross-section")
            ax.plot(getattr(col, name), col.z, ":", color=c, label=f"{label} column (C = 0.14)")
    for ax, name in zip(axes, ("u", "ν", "T", "p")):
        ax.set_xlabel(name)
    axes[2].set_xscale("log")
    axes[0].set_ylabel("z")
    axes[0].legend(fontsize=7)
    fig.suptitle("span averages at fixed height (solid) against the column (dotted)")
    return fig


def wall_figure(points, C_wall, C_col):
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.5), constrained_layout=True)
    xs = np.linspace(0, 20, 200)
    for ax, key, C, what in ((axes[0], "x_wall", C_wall, "u_s / T^½ at the wall"),
                             (axes[1], "x_col", C_col, "span-averaged ū / T̄^½")):
        for label, pts in points.items():
            ax.plot(pts[key], pts["mu_w"], ".", ms=4, label=label)
        ax.plot(xs, louge(xs, 0.14), "k-", label="Louge, C = 0.14 (the paper's fit)")
        ax.plot(xs, louge(xs, C), "k--", label=f"Louge, C = {C:.3g} (fitted here)")
        ax.plot(xs, np.minimum(0.263 * xs, 0.5), "k:", lw=0.8, label="min(k x, μ) (A 1)")
        ax.set(xlabel=what, ylabel="μ_w = wall shear traction / wall pressure", xlim=(0, 20),
               ylim=(0, 0.55))
        ax.legend(fontsize=7)
    fig.suptitle("effective wall friction of the cross-section (the paper's figure-6 axes)")
    return fig


def wall_points(res):
    """(x_wall, x_col, mu_w) of the wall cells with a finite ratio: u_s / T^1/2 of the
    wall, u/T^1/2 of the span averages at the wall cells' heights, S / p."""
    avg = res.span_average(res.wall_z)
    return dict(x_wall=res.wall_ratio, x_col=avg["u"] / np.sqrt(avg["T"]), mu_w=res.wall_mu,
                z=res.wall_z)


def main(argv=None):
    # (a literal: sphinx-gallery runs the script without its module docstring)
    ap = argparse.ArgumentParser(description="The steady cross-section of the paper's cases"
                                 " against the column: span averages, the effective wall"
                                 " friction and the C that fits it, narrow and wide channels.")
    ap.add_argument("--out", default="cross_section")
    ap.add_argument("--cells", type=int, default=60, help="mass cells per column (default 60)")
    ap.add_argument("--span", type=int, default=8, help="columns across the half span (default 8)")
    ap.add_argument("--fast", action="store_true", help="(25, 30, 30) alone, N = 40, 3 columns")
    ap.add_argument("--tilt", type=int, default=0, choices=(0, 1, 2),
                    help="the non-orthogonality correction (CrossSection's tilt,"
                    " docs/cross_section.md section 4): 0 none (default), 1 the lateral faces,"
                    " 2 and the tilted faces of constant mass")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    cases = [PAPER_CASES[0]] if args.fast else PAPER_CASES + WIDTHS
    N, Ny = (40, 3) if args.fast else (args.cells, args.span)
    rows, pairs, points = [], [], {}
    results = {}
    for M, theta, W in cases:
        case = paper_case(M, theta, W).with_model(top="fixed_load")
        col = solve_steady(case, cells=N)
        label = f"({M:g}, {theta:g}°, {W:g})"
        # the same column width W / (2 Ny) as at W = 30 (>= 2 columns)
        ny = Ny if W == 30.0 else max(2, round(Ny * W / 30.0))
        try:
            res, problem, x = solve_cross_section(case, ny, N, half=True, start=col,
                                                  tilt=args.tilt)
        except ConvergenceError as exc:
            print(f"{label}: no steady cross-section found ({ny} columns, N = {N}): {exc}")
            continue
        results[label] = res
        res.write(out / f"xsection_M{M:g}_theta{theta:g}_W{W:g}.npz")
        centre_u = res.u_h[0]
        rows.append((label, col.flux, res.flux, col.h, res.mean_h, col.delta, res.mean_delta,
                     col.u_top, res.mean_u_top, centre_u, res.u_h[-1], res.stats["wall_time"]))
        pts = wall_points(res)
        points[label] = pts
        pairs.append((label, res, col))
    print(f"{'case':>16} {'flux col':>9} {'flux xs':>9} {'h col':>7} {'h xs':>7} {'δ col':>7}"
          f" {'δ xs':>7} {'u_top col':>9} {'u_top xs':>9} {'u_h(0)':>8} {'u_h(W/2)':>8} {'s':>6}")
    for r in rows:
        print(f"{r[0]:>16} " + " ".join(f"{v:9.4f}" if i < 2 else f"{v:7.3f}" if i < 6 else f"{v:9.4f}"
                                        for i, v in enumerate(r[1:-1])) + f" {r[-1]:6.1f}")
    allx_w = np.concatenate([p["x_wall"] for p in points.values()])
    allx_c = np.concatenate([p["x_col"] for p in points.values()])
    allmu = np.concatenate([p["mu_w"] for p in points.values()])
    C_wall, C_col = fit_C(allx_w, allmu), fit_C(allx_c, allmu)
    print(f"effective wall friction: Louge's C fitted to mu_w(u_s/T^1/2 at the wall) = "
          f"{C_wall:.4g}; to mu_w(span-averaged u/T^1/2) = {C_col:.4g}; the paper's C = 0.14")
    for label, pts in points.items():
        ok = np.isfinite(pts["x_col"])
        print(f"  {label}: C fitted on this case alone (span-averaged x) = "
              f"{fit_C(pts['x_col'][ok], pts['mu_w'][ok]):.4g}; mu_w range "
              f"{np.nanmin(pts['mu_w']):.3f}..{np.nanmax(pts['mu_w']):.3f}")
    first = next(iter(results))
    fig = fields_figure(results[first], f"cross-section {first}, flat frictional walls")
    fig.savefig(out / "fields.png", dpi=110)
    span_figure(pairs[:3]).savefig(out / "span_averages.png", dpi=110)
    wall_figure(points, C_wall, C_col).savefig(out / "wall_friction.png", dpi=110)
    if not args.fast:
        for label in (lb for lb in ("(25, 30°, 10)", "(25, 30°, 50)") if lb in results):
            fields_figure(results[label], f"cross-section {label}").savefig(
                out / f"fields_W{label.split(', ')[-1].rstrip(')')}.png", dpi=110)
    print(f"wrote {out}/fields.png, span_averages.png, wall_friction.png and the npz results")


if __name__ == "__main__":
    main()
