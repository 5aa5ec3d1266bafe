"""
Tutorial
========

A guided tour of ekt_transient: the paper's three cases from case file to table and
figures, by pseudo-time relaxation and by the two-region BVP, and a bed forming in time::

    python examples/tutorial.py [--out tutorial_out] [--cells 200] [--t-end 1500]
                                [--history-cells 100] [--fast]

Needs the package installed (``pip install -e .`` from the repository root); the case
files are read from ``runs/`` next to this folder.  Writes into ``--out``::

    steady_<case>.npz, bvp_<case>.npz   the six steady results (read them with read_result)
    table.md                            headline numbers, pseudo-time vs BVP, and the history
    overview.png                        the paper's figure 2-5 layout, all three cases
    history.npz                         the DEM-protocol history of the first case
    spacetime.png                       nu(z, t), delta(t), h(t), flux(t), theta(t)
    history_vs_steady.png               the end of the history against the steady state

It prints how long it took (timings: ``benchmarks/``); ``tests/test_tutorial.py`` runs it
in full and checks what it prints.  ``--fast`` (the documentation's gallery) ends the history at t = 300,
where its bed is in place but its dilute top is still relaxing.

Read it top to bottom: each step says what is computed, why, and what to look at.
Everything is dimensionless with the particle density rho_p, diameter d and gravity g, as
in docs/model.md, where the equations are written out with the paper's numbering.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from ekt_transient import load_case, solve_steady, write_result
from ekt_transient.bvp import solve_bvp_case
from ekt_transient.controller import Run, RunSettings, dem_protocol
from ekt_transient.plotting import profile_figure, save_figure, spacetime_figure
from ekt_transient.progress import Progress

# The three cases of the paper's figures 2-5, (M, theta, W) = (25, 30 deg, 30),
# (25, 25 deg, 30) and (37, 35 deg, 20).  The case files sit in runs/ at the root of the
# repository, found here relative to this file (not to the working folder).
# (sphinx-gallery runs an example without __file__, with sys.argv[0] set to it)
RUNS = Path(globals().get("__file__", sys.argv[0])).resolve().parents[1] / "runs"
CASES = ["paper_M25_theta30_W30", "paper_M25_theta25_W30", "paper_M37_theta35_W20"]

# The headline numbers of a steady flow, as attributes of a result (ekt_transient.Profile):
# bed surface delta, top of the collisional flow h, base pressure p(0) and shear stress
# s(0), velocity at the top u_top, and the mass flux per unit width int nu u dz.
COLUMNS = [("delta", "δ", "{:.3f}"), ("h", "h", "{:.3f}"), ("p0", "p(0)", "{:.4f}"),
           ("s0", "s(0)", "{:.4f}"), ("u_top", "u_top", "{:.4f}"), ("flux", "flux", "{:.4f}")]


def say(text=""):
    print(text, flush=True)


def step(title):
    say(f"\n=== {title} ===")


def relative(a, b):
    """(a - b)/|b|, the relative difference of a from the reference b."""
    return (a - b) / abs(b)


def table_rows(rows):
    """A markdown table from rows (case, method, values, is_difference): values maps the
    keys of COLUMNS to numbers, printed in the column's format, or to relative
    differences (is_difference), printed as signed exponentials."""
    lines = ["| case | method | " + " | ".join(head for _, head, _ in COLUMNS) + " |",
             "|---|---|" + "---|" * len(COLUMNS)]
    for case, method, values, is_difference in rows:
        cells = [f"{values[k]:+.1e}" if is_difference else fmt.format(values[k])
                 for k, _, fmt in COLUMNS]
        lines.append(f"| {case} | {method} | " + " | ".join(cells) + " |")
    return lines


def headline(result):
    return {k: getattr(result, k) for k, _, _ in COLUMNS}


def main(argv=None):
    ap = argparse.ArgumentParser(description="A guided tour of ekt_transient: the paper's"
                                 " three cases by pseudo-time relaxation and the BVP, and a bed"
                                 " forming in time.")
    ap.add_argument("--out", default="tutorial_out", help="output folder, created if needed"
                    " (default tutorial_out)")
    ap.add_argument("--cells", type=int, default=200, help="mass cells N of the steady"
                    " states (default 200)")
    ap.add_argument("--t-end", type=float, default=1500.0, help="end time of the DEM-protocol"
                    " history, units (d/g)^1/2 (default 1500)")
    ap.add_argument("--history-cells", type=int, default=100, help="mass cells N of the"
                    " history (default 100)")
    ap.add_argument("--fast", action="store_true", help="a shorter history for the"
                    " documentation: --t-end 300")
    args = ap.parse_args(argv)
    if args.fast:
        args.t_end = min(args.t_end, 300.0)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    clock = time.monotonic()

    # ------------------------------------------------------------------ step 1
    step("1. Case files")
    # A case file is TOML.  Only [case] is required: the mass hold-up M (particle mass
    # per unit basal area, in rho_p d), the inclination theta in degrees and the sidewall
    # spacing W in diameters.  [material] (restitution, friction, stiffness, nu_c, the
    # wall-friction constant C and the bed's elastic coefficient) defaults to the DEM
    # material of the paper; [numerics] holds the number of mass cells N.  load_case
    # validates every field and takes overrides in "section.key" form.
    cases = [load_case(RUNS / f"{name}.toml", {"numerics.cells": args.cells}) for name in CASES]
    for case in cases:
        m = case.material
        say(f"{case.name}: M = {case.M:g}, theta = {case.theta_deg:g} deg, W = {case.W:g}; "
            f"e_n = {m.restitution_normal:g}, eps = {m.effective_restitution:g}, "
            f"nu_c = {m.critical_volume_fraction:g}, N = {case.numerics.cells}")
    # (On the command line: `ekt check runs/paper_M25_theta30_W30.toml` prints the case
    # fully resolved, defaults included.)

    # ------------------------------------------------------------------ step 2
    step("2. Steady states by pseudo-time relaxation")
    # solve_steady releases a loose packing (nu0 = 0.5, T0 = 1/3, at rest) and relaxes the
    # mass, momentum and fluctuation-energy balances of a Lagrangian column of N cells of
    # fixed mass in pseudo-time until every equation's residual is below 1e-8 of its
    # terms.  Nothing is imposed about the bed: the bed-flow interface delta is simply
    # where the volume fraction crosses nu_c, and the bed (nu > nu_c, a slowly creeping
    # solid with an elastic pressure) and the collisional flow above it come out together.
    steady = []
    for case in cases:
        result = solve_steady(case)
        write_result(out / f"steady_{case.name}.npz", result)
        say(f"{case.name}: {result.summary()}")
        say(f"    route {result.route}, {result.stats['steps']} pseudo-steps, "
            f"residual {result.stats['residual']:.1e}, {result.stats['wall_time']:.2f} s")
        steady.append(result)
    # A result is an ekt_transient.Profile: arrays z, nu, u, T, p, s, Q, m from the base
    # (index 0) to the top (index -1), the scalars above, and its provenance
    # (result.case_toml is the resolved case, loadable again).  `dense top` in a summary
    # flags nu at the top above 0.3, outside the dilute-top assumption of the paper's
    # top boundary conditions: it is the case for the low slope, 25 deg.

    # ------------------------------------------------------------------ step 3
    step("3. The paper's two-region boundary-value problem, seeded by pseudo-time")
    # The paper solves the steady equations as a BVP in two regions, bed and collisional
    # flow, joined at an imposed interface, with delta and h as unknown parameters.  Its
    # ODEs are near-singular at the interface (the coefficient of nu' vanishes as nu ->
    # nu_c), so a BVP solver needs a good first guess; the pseudo-time steady state is
    # one.  The collisional region starts a hair below nu_c, at nu_c - 2 g_s(T_delta)
    # where g_s is the gap at which that coefficient changes sign, and the pressure (not
    # nu) is continuous there: see "How the solver works" on the documentation site
    # (docs/solver.md).
    bvp = []
    for case, guess in zip(cases, steady):
        result = solve_bvp_case(case, guess=guess)
        write_result(out / f"bvp_{case.name}.npz", result)
        say(f"{case.name}: {result.summary()}")
        say(f"    eps_i = {result.stats['eps_i']:.2e}, {result.stats['nodes']} nodes, "
            f"{result.stats['wall_time']:.2f} s")
        bvp.append(result)

    # ------------------------------------------------------------------ step 4
    step("4. Pseudo-time against BVP: the headline numbers")
    # The two methods solve the same steady equations by different discretisations:
    # finite volumes on N mass cells, and collocation (solve_bvp, tolerance 1e-6) with
    # the interface imposed.  They differ by the finite-volume discretisation error, which
    # is largest for delta (the bed surface is resolved to about a cell) and small for
    # the integrated quantities.
    rows = []
    for case, tr, bv in zip(cases, steady, bvp):
        a, b = headline(tr), headline(bv)
        rows.append((case.name, f"pseudo-time N={args.cells}", a, False))
        rows.append((case.name, "BVP", b, False))
        rows.append((case.name, "BVP vs pseudo-time (rel.)",
                     {k: relative(b[k], a[k]) for k in a}, True))
    lines = table_rows(rows)
    say("\n".join(lines))

    # ------------------------------------------------------------------ step 5
    step("5. Figures")
    # profile_figure draws the layout of the paper's figures 2-5: p, s, T (log), u (log)
    # and nu against z, and nu zoomed on the bed, the interface of each result dashed and
    # nu_c dotted.  By default a BVP result is drawn with markers and a pseudo-time one
    # with lines, as in the paper's figures (theory lines, DEM symbols).  On the log
    # axes the base is honest: T(0) is drawn; u(0) = 0 is marked by a symbol at z = 0.
    # It returns the matplotlib Figure; save_figure writes it (atomically) and closes it.
    # (Command line: `ekt plot steady.npz bvp.npz -o fig.png`, with --style, --label,
    # --data for measured profiles and --title.)
    results = [r for pair in zip(steady, bvp) for r in pair]
    fig = profile_figure(results, title="The paper's three cases: pseudo-time steady states"
                                        " (lines) and the two-region BVP (markers)")
    save_figure(fig, out / "overview.png")
    say(f"wrote {out / 'overview.png'}")

    # ------------------------------------------------------------------ step 6
    step("6. A bed forming in time: the DEM preparation")
    # Now physical time: the full unsteady balances (vertical velocity included), BDF2
    # with error control.  protocol="dem" prepares the column as the paper's DEM did: the
    # loose packing flows at 70 deg for 10 time units, until it is sheared throughout with
    # no bed; the slope is then lowered to the case's 30 deg over 10 time units.  The
    # column collapses, a bed appears at the base and grows, and the flow above it sheds
    # its excess energy.  Time is in units of (d/g)^1/2.
    case = load_case(RUNS / f"{CASES[0]}.toml")
    # Snapshots every 0.5 time units while the bed forms, then 60 more to t_end: the
    # first snapshot with a bed tells when it appears to within 0.5.
    times = np.unique(np.concatenate([np.arange(0.0, min(60.0, args.t_end), 0.5),
                                      np.linspace(min(60.0, args.t_end), args.t_end, 61)]))
    run = Run(dem_protocol(case), RunSettings(args.t_end, times), cells=args.history_cells)
    progress = Progress(f"history {case.name} N={args.history_cells}")
    history = run.run(progress=progress.physical)
    progress.close()
    final = run.problem.to_result(*run.final, label=case.name)   # the last state, a Profile
    history.write(out / "history.npz")          # read back with ekt_transient.history.read_history
    arrays = history.arrays()                   # t, (K, N) profiles, (K,) diagnostics
    d = arrays["delta"]
    first = arrays["t"][np.argmax(np.isfinite(d))] if np.isfinite(d).any() else np.nan
    say(f"bed first seen at t = {first:.1f}; at t = {arrays['t'][-1]:.0f}: {final.summary()}")
    # (In one call: ekt_transient.controller.run_history(case, t_end, protocol="dem"),
    # with evenly spaced snapshots; it returns the history with .final.)
    # The space-time diagram: nu(z, t) in two colour scales (collisional flow below nu_c,
    # bed above), delta(t) and h(t) drawn over it, and panels of the flux and theta(t).
    # (Command line: `ekt run CASE --protocol dem --t-end 1500 -o h.npz`, then
    # `ekt spacetime h.npz -o st.png` or `ekt animate h.npz -o bed.gif`.)
    save_figure(spacetime_figure(arrays), out / "spacetime.png")
    say(f"wrote {out / 'spacetime.png'}")

    # Where has the history arrived?  Compare its last state with the steady state of
    # the same case on the same grid (the steady states at N = 200 and N = 100 differ by
    # the discretisation error: 0.03 in delta, 0.4 % in the flux).  The bed settles
    # within a few tens of time units of the slope change, and p(0) and s(0) are then at
    # their steady values (the weight of the column is carried); but the dilute top of
    # the flow, expanded and heated while the slope was steep, cools and contracts
    # slowly: the slowest mode decays with an e-folding time of about 170 time units for
    # this case.  At t = 300 the top would still be higher, hotter and faster than in the
    # steady state; by the default t = 1500 (no slower: the time step grows as the flow
    # settles) h, u_top and the flux are within 0.1 % of it (history_vs_steady.png).
    reference = solve_steady(case, cells=args.history_cells)
    a, b = headline(reference), headline(final)
    history_rows = [(case.name, f"steady N={args.history_cells}", a, False),
                    (case.name, f"history at t = {args.t_end:g}", b, False),
                    (case.name, "history vs steady (rel.)", {k: relative(b[k], a[k]) for k in a},
                     True)]
    more = table_rows(history_rows)
    say("\n".join(more))
    gap = history_rows[-1][2]
    state = ("has reached the steady state" if max(abs(gap[k]) for k in ("h", "u_top", "flux")) < 1e-2
             else "has its bed in place, but its top is still relaxing")
    say(f"the history {state}: delta {gap['delta']:+.1e}, h {gap['h']:+.2%}, "
        f"u_top {gap['u_top']:+.2%}, flux {gap['flux']:+.2%} from the steady values")
    reference.label = f"steady state, N = {args.history_cells}"
    final.label = f"DEM-protocol history at t = {args.t_end:g}"
    fig = profile_figure([reference, final], styles=["line", "markers"],
                         labels=[reference.label, final.label])
    save_figure(fig, out / "history_vs_steady.png")
    say(f"wrote {out / 'history_vs_steady.png'}")

    # ------------------------------------------------------------------ the table file
    text = ["# ekt_transient tutorial: the paper's three cases", "",
            f"Pseudo-time steady states (solve_steady, N = {args.cells}) and the two-region BVP"
            " (solve_bvp_case seeded by them); relative differences are (BVP - pseudo-time)"
            " / |pseudo-time|.", "", *lines, "",
            f"## DEM-protocol history of {case.name} (N = {args.history_cells}) against the"
            " steady state", "", *more, ""]
    (out / "table.md").write_text("\n".join(text))
    say(f"\nwrote {out / 'table.md'}; tutorial done in {time.monotonic() - clock:.0f} s")


if __name__ == "__main__":
    main()
