"""
The paper's figures 2-5
=======================

The paper's figures 2-5 from this package: pseudo-time steady states (lines) and the
two-region BVP (markers) for the three paper cases (figure 6, the wall friction, is
``wall_friction_laws.py``: the laws as model options, and C fitted to profiles)::

    python examples/paper_figures.py [--cells 400] [--out figures] [--fast]

``--fast`` (the documentation's gallery) solves on 200 cells.

Writes fig2_pressure_shear.png, fig3_temperature.png, fig4_velocity.png,
fig5_volume_fraction.png and overview.png.  Needs the package
installed (``pip install -e .``); the case files are read from ``runs/`` next to this
folder.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ekt_transient import (
    load_case,  # noqa: E402
    solve_steady,  # noqa: E402
)
from ekt_transient.bvp import solve_bvp_case  # noqa: E402
from ekt_transient.plotting import (  # noqa: E402
    NU_C,
    case_text,
    mark_base,
    profile_figure,
    save_figure,
    u_axis_floor,
)

# (sphinx-gallery runs an example without __file__, with sys.argv[0] set to it)
RUNS = Path(globals().get("__file__", sys.argv[0])).resolve().parents[1] / "runs"
CASES = ["paper_M25_theta30_W30", "paper_M25_theta25_W30", "paper_M37_theta35_W20"]
COLOURS = ["C0", "C1", "C2"]
STYLES = ["-", "--", "-."]
MARKERS = ["o", "^", "s"]
UNITS = dict(p=r"$p/(\rho_p g d)$", s=r"$s/(\rho_p g d)$", T=r"$T/(g d)$",
             u=r"$u/(g d)^{1/2}$", nu=r"$\nu$")


def solve_all(cells):
    out = []
    for name in CASES:
        case = load_case(RUNS / f"{name}.toml")
        steady = solve_steady(case, cells=cells)
        bvp = solve_bvp_case(case, guess=steady)
        print(f"{name}: pseudo-time delta {steady.delta:.2f} h {steady.h:.2f} | "
              f"BVP delta {bvp.delta:.2f} h {bvp.h:.2f}")
        out.append((case, steady, bvp))
    return out


def _every(result, count=40):
    """Indices of about ``count`` points evenly spaced in z (the BVP's nodes crowd at the
    interface)."""
    z = np.asarray(result.z)
    return np.unique(np.clip(np.searchsorted(z, np.linspace(z[0], z[-1], count)), 0, len(z) - 1))


def profile_panels(solutions, keys, logs, path, zoom_bed=False):
    """One panel per key (plus the bed's volume fraction zoomed if ``zoom_bed``); a colour,
    line style and marker per case; the legend below the panels, one column per case."""
    panels = list(zip(keys, logs)) + ([("nu", False)] if zoom_bed else [])
    wide = len(panels) > 1
    fig, axes = plt.subplots(1, len(panels), figsize=(4.6 * len(panels) + (0.2 if wide else 3.2), 5.6),
                             sharey=True, squeeze=False, layout="constrained")
    axes = axes[0]
    handles = []
    for (case, tr, bv), colour, ls, mk in zip(solutions, COLOURS, STYLES, MARKERS):
        pick = _every(bv)
        for ax, (key, log) in zip(axes, panels):
            x_t, x_b = np.asarray(getattr(tr, key)), np.asarray(getattr(bv, key))[pick]
            keep_t, keep_b = (x_t > 0, x_b > 0) if log else (slice(None), slice(None))
            (lt,) = ax.plot(x_t[keep_t], tr.z[keep_t], color=colour, ls=ls, lw=1.5)
            (lb,) = ax.plot(x_b[keep_b], bv.z[pick][keep_b], color=colour, ls="none", marker=mk,
                            ms=4.5, mfc="none", mew=1.0)
            ax.axhline(tr.delta, color=colour, ls=(0, (5, 3)), lw=0.8, alpha=0.8)
        lt.set_label(f"{case_text(case.M, case.theta_deg, case.W)}: pseudo-time")
        lb.set_label(f"{case_text(case.M, case.theta_deg, case.W)}: BVP")
        handles += [lt, lb]
    for ax, (key, log) in zip(axes, panels):
        if log:
            ax.set_xscale("log")
        ax.set_xlabel(UNITS[key])
        ax.grid(alpha=0.3)
        if key == "u":
            ax.set_xlim(left=u_axis_floor([tr for _, tr, _ in solutions]
                                          + [bv for _, _, bv in solutions]))
            mark_base(ax)
        if key == "nu":
            ax.axvline(NU_C, color="k", ls=":", lw=1.2)
    if zoom_bed:
        axes[-2].set_xlim(0.0, 0.65)
        axes[-1].set_xlim(0.574, 0.604)
        axes[-1].set_xlabel(r"$\nu$ (bed, zoomed)")
    axes[0].set_ylabel(r"$z/d$")
    axes[0].set_ylim(0, 82)
    notes = [plt.Line2D([], [], color="0.3", ls=(0, (5, 3)), lw=0.8, label="interface δ")]
    if "nu" in keys:
        notes.append(plt.Line2D([], [], color="k", ls=":", lw=1.2, label=f"ν$_c$ = {NU_C:g}"))
    if "u" in keys:
        notes.append(plt.Line2D([], [], color="k", ls="none", marker="<", ms=7,
                                label="base z = 0 (u = 0)"))
    if wide:   # below the panels, one column per case (matplotlib fills columns first);
        # the key to the other lines in the empty upper right of the last panel
        fig.legend(handles=handles, loc="outside lower center", ncol=len(solutions),
                   frameon=False, fontsize=9)
        axes[-1].legend(handles=notes, loc="upper right", fontsize=9)
    else:      # beside the panel
        fig.legend(handles=handles + notes, loc="outside right upper", frameon=False, fontsize=9)
    save_figure(fig, path)


def main(argv=None):
    ap = argparse.ArgumentParser(description="The paper's figures 2-5: pseudo-time steady states"
                                 " and the two-region BVP for the three paper cases.")
    ap.add_argument("--cells", type=int, default=400)
    ap.add_argument("--out", default="figures")
    ap.add_argument("--fast", action="store_true", help="for the documentation: --cells 200")
    args = ap.parse_args(argv)
    if args.fast:
        args.cells = min(args.cells, 200)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    sol = solve_all(args.cells)
    profile_panels(sol, ["p", "s"], [False, False], out / "fig2_pressure_shear.png")
    profile_panels(sol, ["T"], [True], out / "fig3_temperature.png")
    profile_panels(sol, ["u"], [True], out / "fig4_velocity.png")
    profile_panels(sol, ["nu"], [False], out / "fig5_volume_fraction.png", zoom_bed=True)
    results = [r for _, tr, bv in sol for r in (tr, bv)]
    save_figure(profile_figure(results, title="The paper's three cases: pseudo-time steady"
                               " states (lines) and the two-region BVP (open circles)"),
                out / "overview.png")
    readings = top_readings(load_case(RUNS / "paper_M25_theta25_W30.toml"), args.cells)
    save_figure(profile_figure(readings, labels=[r.label for r in readings],
                               title="(M, θ, W) = (25, 25°, 30): the two readings of the lost"
                               " (3.12), pseudo-time (lines) and BVP (markers)"),
                out / "top_readings.png")
    print(f"wrote figures to {out}/")


def top_readings(case, cells):
    """The 25 deg case with each reading of (3.12): the fixed load (the default) and the
    mean free path, by pseudo-time and by the BVP, labelled, with a line each."""
    results = []
    for top in ("fixed_load", "mean_free_path"):
        c = case.with_model(top=top)
        steady = solve_steady(c, cells=cells)
        bvp = solve_bvp_case(c, guess=steady)
        what = ("fixed load p_h = 2^½/36 (the default)" if top == "fixed_load" else
                f"mean free path, p_h = {steady.p_h:.2f}{' (outside its range)' * steady.outside_top_range}")
        steady.label, bvp.label = f"{what}: pseudo-time", f"{what}: BVP"
        print(f"(25, 25 deg, 30), top = {top}: flux {steady.flux:.4f} (BVP {bvp.flux:.4f}),"
              f" delta {steady.delta:.2f}, p(0) {steady.p0:.3f} against the weight"
              f" {case.M * np.cos(case.theta):.3f}, nu_h {steady.nu_h:.2f}")
        results += [steady, bvp]
    return results


if __name__ == "__main__":
    main()
