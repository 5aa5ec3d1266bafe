"""
Wall-friction laws, a fitted C, and a bumpy base
================================================

The argument of the paper's figure 6 and Appendix A, made with the solver rather than
with the formula:

1. The three paper cases, (25, 30 deg, 30), (25, 25 deg, 30) and (37, 35 deg, 20), are
   solved with each sidewall law of ``[model] wall_friction``: Louge (A 2) with the
   paper's fitted C = 0.14 (the default), Jenkins (1992) (A 1), and a constant
   mu_w = mu = 0.5.  Along each column the effective wall friction is recovered from the
   profiles as the paper recovers it from the DEM, mu_w = (tan theta - ds/dp) W nu
   cos(theta) / (2 p), and drawn against u / T^1/2 beside the laws (A 1), (A 2, C = 0.46)
   and (A 2, C = 0.14).  The law decides how fast the same hold-up flows.
2. ``ekt fit``'s function fits C to profiles that the solver made with C = 0.25 (u, nu, T
   at 40 heights of two cases, 1 % noise), starting from C = 0.14, and recovers it.
3. The base temperature with the paper's adiabatic, no-slip base and with
   ``[model] base = "bumpy"`` (Richman-type slip and energy flux, docs/model.md), for the
   three cases.

Run it as::

    python examples/wall_friction_laws.py [--out wall_friction] [--cells 200] [--fast]

``--fast`` (the documentation's gallery): N = 100.
"""
from __future__ import annotations

import argparse
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ekt_transient import (  # noqa: E402
    closures,
    paper_case,
    solve_steady,  # noqa: E402
)
from ekt_transient.fit import fit, sample  # noqa: E402
from ekt_transient.plotting import fit_figure, save_figure  # noqa: E402

CASES = [(25, 30, 30), (25, 25, 30), (37, 35, 20)]
LAWS = {"louge": "Louge (A 2), C = 0.14 (default)", "jenkins1992": "Jenkins (1992) (A 1)",
        "constant": r"constant $\mu_w = \mu$ = 0.5"}
COLOURS = ("C0", "C3", "C2")
MARKERS = ("o", "s", "^")


def recovered_wall_friction(case, r):
    """mu_w = (tan theta - ds/dp) W nu cos(theta) / (2 p) along the column (the paper's
    extraction from the DEM, Appendix A), and u / T^1/2 there."""
    z, p, s, nu = r.z[1:-1], r.p[1:-1], r.s[1:-1], r.nu[1:-1]
    ds_dp = np.gradient(s, z) / np.gradient(p, z)
    mu_w = (math.tan(case.theta) - ds_dp) * case.W * nu * math.cos(case.theta) / (2 * p)
    return r.u[1:-1] / np.sqrt(r.T[1:-1]), mu_w


def laws_figure(solved, path):
    fig, axes = plt.subplots(1, 3, figsize=(13.5, 4.4), sharey=True, layout="constrained")
    e_n, e_t, mu = 0.88, 1.0, 0.5
    xs = np.linspace(0, 15, 400)
    k = closures.jenkins_wall_slope(e_n, e_t)
    for ax, (law, title) in zip(axes, LAWS.items()):
        for (c3, colour, mk) in zip(CASES, COLOURS, MARKERS):
            case, r = solved[law, c3]
            x, mu_w = recovered_wall_friction(case, r)
            keep = x > 0.05
            ax.plot(x[keep][::3], mu_w[keep][::3], mk, ms=4, mfc="none", color=colour,
                    label=f"M = {c3[0]}, θ = {c3[1]}°, W = {c3[2]}: flux {r.flux:.2f}")
        ax.plot(xs, np.minimum(k * xs, mu), "k-.", lw=1, label="(A 1) Jenkins (1992)")
        ax.plot(xs, mu * (1 - np.exp(-0.46 * xs)), "k--", lw=1, label="(A 2) C = 0.46 (Louge 1994)")
        ax.plot(xs, mu * (1 - np.exp(-0.14 * xs)), "k-", lw=1, label="(A 2) C = 0.14 (the paper's fit)")
        ax.set_xlim(0, 15)
        ax.set_ylim(0, 0.62)
        ax.set_xlabel(r"$u/T^{1/2}$")
        ax.set_title(f"wall_friction = {law}: {title}", fontsize=9)
        ax.legend(fontsize=7, loc="lower right")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel(r"$\mu_w$ recovered from the profiles")
    fig.suptitle("Effective sidewall friction along the column for each law (points) beside the"
                 " laws of Appendix A (lines)", fontsize=10)
    save_figure(fig, path)


def base_figure(solved, path):
    fig, axes = plt.subplots(1, 3, figsize=(12, 4.2), layout="constrained")
    for ax, c3 in zip(axes, CASES):
        for key, style, label in (("adiabatic", "k-", "adiabatic, no-slip base (the paper)"),
                                  ("bumpy", "C1--", 'base = "bumpy" (Richman-type)')):
            _, r = solved[key, c3]
            zone = r.z < 0.6 * r.delta if r.has_bed else r.z < 0.3 * r.h
            ax.semilogx(r.T[zone], r.z[zone], style, label=f"{label}: T(0) = {r.T[0]:.2e}")
        ax.set_title(f"M = {c3[0]}, θ = {c3[1]}°, W = {c3[2]}", fontsize=9)
        ax.set_xlabel(r"$T/(g d)$")
        ax.legend(fontsize=7, loc="upper left")
    axes[0].set_ylabel(r"$z/d$ (lower bed)")
    fig.suptitle("Temperature in the lower bed: the bumpy base slips and feeds fluctuation energy"
                 " into the bed", fontsize=10)
    save_figure(fig, path)


def synthetic_data(C, cells, rng):
    """u, nu, T of two cases solved at wall_friction_constant = C, at 40 heights, 1 % noise."""
    data = []
    for M, theta, W in ((25, 30, 30), (37, 35, 20)):
        truth = solve_steady(paper_case(M, theta, W, cells=cells).with_overrides(
            **{"material.wall_friction_constant": C}))
        data.append(sample(truth, np.linspace(0.5, 0.95 * truth.h, 40), ("u", "nu", "T"), 0.01,
                           rng, label=f"synthetic, C = {C}: M = {M}, θ = {theta}°, W = {W}"))
    return data


def main(argv=None):
    ap = argparse.ArgumentParser(description="Wall-friction laws, a fitted C and a bumpy base.")
    ap.add_argument("--out", default="wall_friction", help="output folder (default wall_friction)")
    ap.add_argument("--cells", type=int, default=200, help="mass cells N (default 200)")
    ap.add_argument("--fast", action="store_true", help="for the documentation: N = 100")
    args = ap.parse_args(argv)
    cells = 100 if args.fast else args.cells
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    solved = {}
    print(f"{'case':>16} {'law':>12} {'flux':>9} {'delta':>8} {'u_top':>8} {'s(0)':>8}")
    for c3 in CASES:
        case = paper_case(*c3, cells=cells)
        for law in LAWS:
            c = case.with_model(wall_friction=law)
            r = solve_steady(c)
            solved[law, c3] = (c, r)
            print(f"{str(c3):>16} {law:>12} {r.flux:9.4f} {r.delta:8.3f} {r.u_top:8.4f} {r.s0:8.4f}")
        solved["adiabatic", c3] = solved["louge", c3]
        c = case.with_model(base="bumpy")
        solved["bumpy", c3] = (c, solve_steady(c))
    laws_figure(solved, out / "wall_friction_laws.png")

    print("\nbase temperature T(0), adiabatic -> bumpy base; slip u(0):")
    for c3 in CASES:
        flat, bumpy = solved["adiabatic", c3][1], solved["bumpy", c3][1]
        print(f"  {c3}: {flat.T[0]:.3e} -> {bumpy.T[0]:.3e} ({bumpy.T[0] / flat.T[0]:.3g} x),"
              f" u(0) = {bumpy.u[0]:.3e}, flux {flat.flux:.4f} -> {bumpy.flux:.4f}")
    base_figure(solved, out / "bumpy_base.png")

    data = synthetic_data(0.25, cells, np.random.default_rng(2026))
    result = fit(paper_case(25, 30, 30, cells=cells), data, ["wall_friction_constant"],
                 ["u", "nu", "T"])
    print("\nfit of C to synthetic profiles made at C = 0.25 (1 % noise), from C = 0.14:")
    print(result.summary())
    deviation = abs(result.values[0] - 0.25) / result.errors[0]
    print(f"recovered C = {result.values[0]:.5f} +- {result.errors[0]:.1e}:"
          f" {deviation:.2f} standard errors from the truth")
    save_figure(fit_figure(result), out / "fit_C.png")
    print(f"wrote {out}/wall_friction_laws.png, bumpy_base.png, fit_C.png")


if __name__ == "__main__":
    main()
