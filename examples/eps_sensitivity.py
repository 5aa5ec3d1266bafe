"""
Where the BVP's collisional region starts
=========================================

Sensitivity of the BVP to where the collisional region is stopped (eps_i), and the
pressure jump left by the paper's literal nu-continuity, for the three paper cases::

    python examples/eps_sensitivity.py [--fast] [--out DIR]

A few minutes (pseudo-time at N = 1600 and 400, nine BVPs per case).  ``--fast`` (the
documentation's gallery) does the first case only, with pseudo-time at N = 800 and the
guess at N = 200, and without the BVPs at eps_i >= 1e-5 (the slowest).  With ``--out`` it
draws delta against eps_i and the pressure jump of the nu-continuous interface (the
gallery's thumbnail).  Needs the
package installed (``pip install -e .``); the case files are
read from ``runs/`` next to this folder.
"""
from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

from ekt_transient import load_case, solve_steady
from ekt_transient.bvp import BVPError, solve_bvp_case

# the case files, next to this folder (the package itself is the installed one)
# (sphinx-gallery runs an example without __file__, with sys.argv[0] set to it)
RUNS = Path(globals().get("__file__", sys.argv[0])).resolve().parents[1] / "runs"

CASES = ["paper_M25_theta30_W30", "paper_M25_theta25_W30", "paper_M37_theta35_W20"]


def row(tag, r, hydro):
    flux = np.trapezoid(r.nu * r.u, r.z)
    jump = r.stats.get("pressure_jump", 0.0)
    return (f"{tag:<26} eps_i {r.stats.get('eps_i', math.nan):8.2e}  delta {r.delta:8.4f}  "
            f"h {r.h:8.4f}  s(0) {r.s[0]:7.4f}  u_top {r.u[-1]:8.4f}  flux {flux:8.4f}  "
            f"p(0)/(p_h+M cos) - 1 {r.p[0] / hydro - 1:+.2e}  jump {jump:+.3e}")


def main(argv=None):
    ap = argparse.ArgumentParser(description="Sensitivity of the BVP to where the collisional"
                                 " region is stopped, for the three paper cases.")
    ap.add_argument("--fast", action="store_true", help="for the documentation: the first case,"
                    " pseudo-time N = 800, guess N = 200, eps_i < 1e-5")
    ap.add_argument("--out", help="folder for the figure eps_sensitivity.png (default: none"
                    " written)")
    args = ap.parse_args(argv)
    fine_cells, guess_cells = (800, 200) if args.fast else (1600, 400)
    solved = {}    # case -> (pseudo-time delta, [(interface, eps_i, delta, pressure jump)])
    for name in CASES[:1] if args.fast else CASES:
        case = load_case(RUNS / f"{name}.toml")
        fine = solve_steady(case, cells=fine_cells)
        guess = solve_steady(case, cells=guess_cells)
        def hydro(r, case=case):
            return r.p_h + case.M * math.cos(case.theta)

        print(f"\n{name}")
        print(row(f"pseudo-time N={fine_cells}", fine, hydro(fine)))
        solved[name] = (fine.delta, [])
        runs = [("p-continuous, 1.2 x gap", dict(eps_factor=1.2)),
                ("p-continuous, 2 x gap", dict(eps_factor=2.0)),
                ("p-continuous, 4 x gap", dict(eps_factor=4.0))]
        runs += [(f"p-continuous, eps {e:g}", dict(eps_i=e)) for e in (1e-6, 3e-6, 1e-5)]
        runs += [(f"nu-continuous, eps {e:g}", dict(eps_i=e, interface="volume_fraction"))
                 for e in (1e-6, 1e-5, 1e-4)]
        if args.fast:
            runs = [(tag, kw) for tag, kw in runs if kw.get("eps_i", 0.0) < 1e-5]
        for tag, kw in runs:
            try:
                r = solve_bvp_case(case, guess=guess, **kw)
                print(row(tag, r, hydro(r)))
                solved[name][1].append((kw.get("interface", "pressure"), r.stats["eps_i"],
                                        r.delta, r.stats.get("pressure_jump", 0.0)))
            except BVPError as exc:
                print(f"{tag:<26} not solved: {exc}")


    if args.out:
        figure(solved, Path(args.out) / "eps_sensitivity.png")


def figure(solved, path):
    """delta of each BVP against eps_i (the pseudo-time state's dashed), and the pressure
    jump the nu-continuous interface leaves."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ekt_transient.plotting import save_figure

    path.parent.mkdir(parents=True, exist_ok=True)
    fig, (a, b) = plt.subplots(1, 2, figsize=(9, 3.6), layout="constrained")
    for k, (name, (delta, rows)) in enumerate(solved.items()):
        colour = f"C{k}"
        for interface, marker in (("pressure", "o"), ("volume_fraction", "s")):
            pts = sorted((e, d, j) for i, e, d, j in rows if i == interface)
            if pts:
                e, d, j = map(np.asarray, zip(*pts))
                a.semilogx(e, d, marker=marker, color=colour, ls="-" if marker == "o" else ":",
                           label=f"{name}, {'p' if interface == 'pressure' else 'nu'} continuous")
                if interface == "volume_fraction":
                    b.semilogx(e, np.abs(j), marker=marker, color=colour, label=name)
        a.axhline(delta, color=colour, ls="--", lw=0.8)
    a.set(xlabel="eps_i = nu_c - nu where the collisional region starts", ylabel="delta (d)",
          title="bed surface (dashed: pseudo-time)")
    b.set(xlabel="eps_i", ylabel="|pressure jump| (rho_p g d)",
          title="jump of p, nu-continuous interface")
    a.legend(fontsize=7)
    from matplotlib.ticker import NullFormatter

    for ax in (a, b):
        ax.xaxis.set_minor_formatter(NullFormatter())   # decades only: the labels overlap
    save_figure(fig, path)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
