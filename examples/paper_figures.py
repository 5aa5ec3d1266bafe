"""The paper's figures 2-6 from this package: transient steady states (lines) and the
two-region BVP (markers) for the three paper cases, and the effective wall friction.

    python examples/paper_figures.py [--cells 400] [--out figures]

Writes fig2_pressure_shear.png, fig3_temperature.png, fig4_velocity.png,
fig5_volume_fraction.png, fig6_wall_friction.png and overview.png.
"""
from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from ekt_transient import load_case  # noqa: E402
from ekt_transient.bvp import solve_bvp_case  # noqa: E402
from ekt_transient.plotting import plot_results, save_figure  # noqa: E402
from ekt_transient.steady import solve_steady  # noqa: E402

CASES = ["paper_M25_theta30_W30", "paper_M25_theta25_W30", "paper_M37_theta35_W20"]
STYLES = ["-", "--", "-."]
MARKERS = ["o", "^", "x"]


def label(case):
    return f"M = {case.M:g}, θ = {case.theta_deg:g}°, W = {case.W:g}"


def solve_all(cells):
    out = []
    for name in CASES:
        case = load_case(ROOT / "runs" / f"{name}.toml")
        transient = solve_steady(case, cells=cells)
        bvp = solve_bvp_case(case, guess=transient)
        print(f"{name}: transient delta {transient.delta:.2f} h {transient.h:.2f} | "
              f"BVP delta {bvp.delta:.2f} h {bvp.h:.2f}")
        out.append((case, transient, bvp))
    return out


def profile_panels(solutions, keys, xlabels, logs, path):
    fig, axes = plt.subplots(1, len(keys), figsize=(4.2 * len(keys), 5), sharey=True, squeeze=False)
    axes = axes[0]
    for (case, tr, bv), ls, mk in zip(solutions, STYLES, MARKERS):
        every = max(1, len(bv.z) // 60)
        for ax, key, log in zip(axes, keys, logs):
            x_t, x_b = getattr(tr, key), getattr(bv, key)
            keep_t, keep_b = (x_t > 0, x_b > 0) if log else (slice(None), slice(None))
            ax.plot(x_t[keep_t], tr.z[keep_t], "k" + ls, lw=1.3, label=label(case) + " (transient)")
            ax.plot(x_b[keep_b][::every], bv.z[keep_b][::every], "k" + mk, ms=4, mfc="none",
                    label="BVP")
            if log:
                ax.set_xscale("log")
    for ax, xl in zip(axes, xlabels):
        ax.set_xlabel(xl)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("z (diameters)")
    axes[0].set_ylim(0, 90)
    axes[-1].legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    save_figure(fig, path)


def wall_friction_figure(solutions, path):
    """mu_w = (tan theta - ds/dp) W nu cos(theta) / (2 p), from the solutions' profiles,
    as the paper extracts it from the DEM, against u / T^1/2."""
    fig, ax = plt.subplots(figsize=(6, 4.5))
    e_n, e_t, mu = 0.88, 1.0, 0.5
    for (case, tr, bv), mk in zip(solutions, MARKERS):
        th = case.theta
        z, p, s, nu = tr.z[1:-1], tr.p[1:-1], tr.s[1:-1], tr.nu[1:-1]
        ds_dp = np.gradient(s, z) / np.gradient(p, z)
        mu_w = (math.tan(th) - ds_dp) * case.W * nu * math.cos(th) / (2 * p)
        x = tr.u[1:-1] / np.sqrt(tr.T[1:-1])
        ax.plot(x[::4], mu_w[::4], mk, ms=4, mfc="none", color="0.3", label=label(case))
    xs = np.linspace(0, 15, 300)
    ax.plot(xs, np.minimum(math.sqrt(3 / 7) * (1 + e_t) / (1 + e_n) * xs, mu), "k-.",
            label="Jenkins (1992)")
    ax.plot(xs, mu * (1 - np.exp(-0.46 * xs)), "k--", label="Louge (1994), C = 0.46")
    ax.plot(xs, mu * (1 - np.exp(-0.14 * xs)), "k-", label="C = 0.14 (this model)")
    ax.set_xlim(0, 15)
    ax.set_ylim(0, 0.7)
    ax.set_xlabel("u / T$^{1/2}$")
    ax.set_ylabel("μ$_w$")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    save_figure(fig, path)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cells", type=int, default=400)
    ap.add_argument("--out", default="figures")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    sol = solve_all(args.cells)
    profile_panels(sol, ["p", "s"], ["pressure p", "shear stress s"], [False, False],
                   out / "fig2_pressure_shear.png")
    profile_panels(sol, ["T"], ["granular temperature T"], [True], out / "fig3_temperature.png")
    profile_panels(sol, ["u"], ["x-velocity u"], [True], out / "fig4_velocity.png")
    profile_panels(sol, ["nu"], ["volume fraction ν"], [False], out / "fig5_volume_fraction.png")
    wall_friction_figure(sol, out / "fig6_wall_friction.png")
    results = [r for _, tr, bv in sol for r in (tr, bv)]
    plot_results(results, out / "overview.png", markers=[False, True] * len(sol))
    print(f"wrote figures to {out}/")


if __name__ == "__main__":
    main()
