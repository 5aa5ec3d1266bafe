"""Low slopes at (M, W) = (25, 30): the two families of discrete steady states, their
energy budgets, a grid study and the two-region BVP (docs/study_low_slopes.md).

Families:

* ``dense``: the branch the steady solver follows down in theta (``ekt steady``:
  relaxation, else stepping in theta from a steeper slope); a dense top carrying a
  load p_h of the order of the column's weight or more;
* ``hot``: the end state of physical time after the DEM preparation
  (``ekt run --protocol dem --t-end 3000``); below ~22.5 deg a hot, dilute top point over a
  dense top cell.

For every (family, theta, N) it records the energy budget of the steady state
(``SteadyProblem.energy_budget``, the terms the histories record: shear work, production,
dissipation, sidewall friction, the top supply -Q_h (3.14; ``top_supply`` here is that
flux, not its ratio to production as in a Profile's headline), the top traction's work,
the base flux), the top
face (T_h, nu_h, p_h, the top cell's T and nu, the T jump, p_h / (M cos theta), and the
two parts of the one-sided conducted flux at the top face, by the retired top face this
study examined: a record of it, not the package's condition), and the steady residual of the
state in ``ekt steady``'s own equations.  ``--bvp`` also tries the paper's two-region BVP
(``ekt bvp``) seeded from each family.

    python studies/low_slopes_study.py [--bvp] [--roots] [--tables] [--figures]
        [--thetas 10 15 18 20 21 22 23 24 26] [--grid-thetas 10 18 20 22 24]
        [--cells 100 200 400 800 1600] [--out DIR] [--smoke]

Results go to DIR/low_slopes.json (default studies/results/; resumable: cached entries
are not recomputed, delete the file to redo them); ``--figures`` draws docs/low_slopes_*.png
(recomputing the profiles it draws) and ``--tables`` prints the markdown tables of
docs/low_slopes.md.  A full run takes ~10 min on one core, the figures ~3 min more.
No timings are asserted.  ``--smoke`` is the smallest run (one slope, 26 deg, both
families at N = 200, the tables; into a temporary folder unless --out is given), seconds
long: CI runs it (tests/test_studies.py) so that the study cannot silently break.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import signal
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from ekt_transient import closures as cl  # noqa: E402
from ekt_transient import kernels, solve_steady  # noqa: E402
from ekt_transient.case import paper_case  # noqa: E402
from ekt_transient.column import unpack  # noqa: E402
from ekt_transient.controller import run_history  # noqa: E402
from ekt_transient.pseudotime import ConvergenceError  # noqa: E402
from ekt_transient.steady import SteadyProblem  # noqa: E402

M, W = 25.0, 30.0
T_END = 3000.0
# a DEM end state whose steady residual is above this is still moving (the swelling runs at
# 22 deg have 1e-5; the settled ones 1e-11 .. 3e-8)
NOT_STEADY = 1e-6


# ------------------------------------------------------------------ the retired top face
# A record of the retired top face, not the package's: the top condition this study
# examined (until issue 21, item 2), the face flux of (2.7), one-sided second order through
# T_h and the two top cells with the top point's coefficients, set equal to (3.14).  Kept
# here, in plain Python over the kernels' closures, to show its two roots (``--roots``) and
# the split of its flux in the tables; the package uses kernels.top_extrapolation.
def one_sided_slope(v0, v1, v2, d1, d2):
    """Derivative at the boundary of the quadratic through (0, v0), (-d1, v1), (-d2, v2)."""
    return v0 * (1.0 / d1 + 1.0 / d2) - v1 * d2 / (d1 * (d2 - d1)) + v2 * d1 / (d2 * (d2 - d1))


def earlier_top_cells(nu, T, dm, prm):
    N = dm.shape[0]
    dz1, dz2 = dm[N - 1] / nu[N - 1], dm[N - 2] / nu[N - 2]
    lnG1 = math.log(cl.G_of(kernels.capped_nu(nu[N - 1], T[N - 1], prm), prm[kernels.NUC]))
    lnG2 = math.log(cl.G_of(kernels.capped_nu(nu[N - 2], T[N - 2], prm), prm[kernels.NUC]))
    return T[N - 1], T[N - 2], lnG1, lnG2, 0.5 * dz1, dz1 + 0.5 * dz2


def earlier_top_flux_mismatch(lnTh, T1, T2, lnG1, lnG2, d1, d2, prm):
    T_h = math.exp(lnTh)
    nu_h, p_h = kernels.top_state(T_h, prm)
    nu_h = min(nu_h, kernels.capped_nu(nu_h, T_h, prm))
    lnGh = math.log(cl.G_of(nu_h, prm[kernels.NUC]))
    Q = (-kernels.conductivity(nu_h, T_h, prm) * one_sided_slope(T_h, T1, T2, d1, d2)
         - kernels.nu_flux_coefficient(nu_h, T_h, prm) * one_sided_slope(lnGh, lnG1, lnG2, d1, d2))
    return Q - cl.top_energy_flux(p_h, T_h, prm[kernels.TAN])


# ------------------------------------------------------------------ diagnostics
def top_face_split(problem: SteadyProblem, nu, T, T_h):
    """The conducted flux at the top face, as the earlier top condition computed it,
    split into its T' part -kappa_h dT/dz and its nu' part -K_h d(ln G)/dz (the
    coefficients at the top point (nu_h, T_h), the slopes one-sided through the two top
    cells), with the half height d1 of the top cell."""
    prm = problem.prm
    T1, T2, lnG1, lnG2, d1, d2 = earlier_top_cells(nu, T, problem.dm, prm)
    nu_h, _ = kernels.top_state(T_h, prm)
    nu_h = min(nu_h, kernels.capped_nu(nu_h, T_h, prm))
    lnGh = math.log(cl.G_of(nu_h, prm[kernels.NUC]))
    dT = one_sided_slope(T_h, T1, T2, d1, d2)
    dlnG = one_sided_slope(lnGh, lnG1, lnG2, d1, d2)
    kappa = kernels.conductivity(nu_h, T_h, prm)
    K = kernels.nu_flux_coefficient(nu_h, T_h, prm)
    return dict(q_T=-kappa * dT, q_nu=-K * dlnG, kappa_h=kappa, K_h=K, d1=d1,
                dlnG_jump=lnGh - lnG1)


def describe(problem: SteadyProblem, x) -> dict:
    """Energy budget, top face and headline numbers of a steady state x of ``problem``."""
    R, scale, cell, face, top = problem.diagnostics(x)
    prm = problem.prm
    N = problem.N
    _, T, u, _ = unpack(x)
    nu = cell[:, kernels.NUCELL]
    dz = cell[:, kernels.DZ]
    cos_t = prm[kernels.COS]
    T_h, nu_h, p_h, u_h = (float(top[k]) for k in (kernels.TOP_TH, kernels.TOP_NUH,
                                                    kernels.TOP_PH, kernels.TOP_UH))
    s_h = float(face[N, kernels.SFACE])
    budget = problem.energy_budget(x)          # the package's budget, as the histories'
    gravity, shear_work, wall = budget["gravity"], budget["shear_work"], budget["wall_work"]
    production, dissipation = budget["production"], budget["dissipation"]
    top_supply, base = budget["top_energy_flux"], budget["base_energy_flux"]
    split = top_face_split(problem, nu, T, T_h)
    bed = nu >= prm[kernels.NUC]
    z = np.cumsum(dz) - 0.5 * dz
    delta = float(z[np.nonzero(bed)[0][-1]] + 0.5 * dz[np.nonzero(bed)[0][-1]]) if bed.any() \
        else math.nan
    return dict(
        N=N, flux=float(np.sum(nu * u * dz)), h=float(np.sum(dz)), delta_face=delta,
        u_top=u_h, T_h=T_h, nu_h=nu_h, p_h=p_h, T_top_cell=float(T[-1]),
        nu_top_cell=float(nu[-1]), T_jump=T_h / float(T[-1]),
        load_ratio=p_h / (M * cos_t),
        residual=float(np.max(np.abs(R) / np.maximum(scale, 1e-300))),
        # mechanical energy: gravity + s_h u_N = wall + shear work (discretely exact);
        # the history's top_work is s_h u_h (u at the top point)
        gravity=gravity, top_work=budget["top_work"], top_work_cell=s_h * float(u[-1]),
        wall_work=wall, shear_work=shear_work, production=production,
        bed_shear_work=shear_work - production, dissipation=dissipation,
        top_supply=top_supply, base_flux=base,
        mech_imbalance=gravity + s_h * float(u[-1]) - wall - shear_work,
        energy_imbalance=production + top_supply + base - dissipation,
        supply_over_production=top_supply / production if production > 0 else math.inf,
        **split)


# ------------------------------------------------------------------ families
def dense(theta: float, N: int) -> dict:
    """``ekt steady`` at N: the flowing state on the branch followed down in theta, or
    the rest answer with the end of that branch."""
    case = paper_case(M, theta, W)
    t0 = time.perf_counter()
    prof = solve_steady(case, cells=N)
    wall = time.perf_counter() - t0
    if prof.regime == "rest":
        return dict(N=N, regime="rest", theta_stop=prof.stats.get("theta_stop"), wall=wall,
                    route=prof.route)
    problem = SteadyProblem.for_case(case, N)
    out = describe(problem, problem.state_from_profile(prof))
    out.update(regime=prof.regime, route=prof.route, wall=wall)
    return out


def hot(theta: float, N: int) -> dict:
    """The end state of ``ekt run --protocol dem --t-end 3000`` at N, described with the
    steady problem's own diagnostics (v = 0 at a steady state: the same terms)."""
    case = paper_case(M, theta, W)
    t0 = time.perf_counter()
    hist = run_history(case, T_END, snapshots=20, cells=N, protocol="dem")
    wall = time.perf_counter() - t0
    prof = hist.final
    problem = SteadyProblem.for_case(case, N)
    assert np.allclose(problem.mc, prof.m[1:-1]), "the steady and physical columns differ"
    out = describe(problem, problem.state_from_profile(prof))
    d = hist.arrays()
    # the history's own budget of the last snapshot (the same terms, for the record)
    out["history"] = {k: float(d[k][-1]) for k in ("production", "dissipation", "wall_work",
                                                   "top_energy_flux", "top_work",
                                                   "base_energy_flux", "flux")}
    out["history_flux_t"] = [float(v) for v in d["flux"]]
    out["history_t"] = [float(v) for v in d["t"]]
    out.update(regime=prof.regime, wall=wall, t_end=T_END)
    return out


def profile_of(family: str, theta: float, N: int):
    """The profile itself (for the figures and the BVP seed)."""
    case = paper_case(M, theta, W)
    if family == "dense":
        return solve_steady(case, cells=N)
    return run_history(case, T_END, snapshots=5, cells=N, protocol="dem").final


# ------------------------------------------------------------------ the continuum across the jump
def isobar(theta: float, r: dict, n: int = 400) -> dict:
    """What the continuum law (2.7) needs to carry the top supply across the jump of a
    state ``r`` (a ``describe`` record): along the isobar p = p_h from the top cell's T
    to T_h, the conductivity at fixed pressure kappa_p = kappa - (f5 w^3 / D) p_T / p_nu
    (the denominator of (3.4) over D p_nu, docs/model.md 7.1), and the height
    H = int kappa_p dT / |Q_h| and mass int nu kappa_p dT / |Q_h| of a layer that conducts
    |Q_h| up that temperature rise (Q taken constant through it)."""
    prm = paper_problem(theta, 100).prm
    e, kn, nuc, ael = prm[kernels.E], prm[kernels.KN], prm[kernels.NUC], prm[kernels.AEL]
    p, Q = r["p_h"], abs(r["top_supply"])
    Ts = np.geomspace(r["T_top_cell"], r["T_h"], n)
    nus = np.array([cl.volume_fraction_of_pressure(p, T, e, kn, nuc, ael) for T in Ts])

    def P(nu, T):
        return cl.pressure(nu, T, e, kn, nuc, ael)

    kap = np.empty(n)
    for i, (nu, T) in enumerate(zip(nus, Ts)):
        kappa = cl.conductivity(nu, T, e, kn, nuc)
        f5w3_D = cl.nu_flux_coefficient(nu, T, e, kn, nuc) * cl.G_nu(nu, nuc) / cl.G_of(nu, nuc)
        hT, hn = 1e-6 * T, 1e-7 * nu
        p_T = (P(nu, T + hT) - P(nu, T - hT)) / (2 * hT)
        p_nu = (P(nu + hn, T) - P(nu - hn, T)) / (2 * hn)
        kap[i] = kappa - f5w3_D * p_T / p_nu
    return dict(T=Ts.tolist(), nu=nus.tolist(), kappa_p=kap.tolist(),
                kappa_p_min=float(kap.min()), kappa_p_max=float(kap.max()),
                height=float(np.trapezoid(kap, Ts) / Q),
                mass=float(np.trapezoid(kap * nus, Ts) / Q),
                top_cell_mass=float(2 * r["d1"] * r["nu_top_cell"]))


def paper_problem(theta: float, N: int) -> SteadyProblem:
    return SteadyProblem.for_case(paper_case(M, theta, W), N)


def top_roots(family: str, theta: float, N: int) -> dict:
    """The roots in T_h of the top flux condition for the final state's two top cells
    held fixed (``earlier_top_flux_mismatch`` scanned in ln T_h), with the state's T_h and
    the lowest admissible T_h = 2^1/2 / (36 nu_c) (nu_h < nu_c by (3.12))."""
    prof = profile_of(family, theta, N)
    problem = paper_problem(theta, N)
    prm = problem.prm
    T1, T2, lnG1, lnG2, d1, d2 = earlier_top_cells(prof.nu[1:-1], prof.T[1:-1], problem.dm, prm)
    ls = np.linspace(math.log(T1) - 8.0, math.log(T1) + 14.0, 4001)
    with np.errstate(all="ignore"):
        F = np.array([earlier_top_flux_mismatch(a, T1, T2, lnG1, lnG2, d1, d2, prm) for a in ls])
    ok = np.isfinite(F[:-1]) & np.isfinite(F[1:]) & (np.sign(F[:-1]) != np.sign(F[1:]))
    roots = [float(math.exp(0.5 * (a + b))) for a, b in zip(ls[:-1][ok], ls[1:][ok])]
    return dict(T_h=float(prof.T[-1]), T_top_cell=float(T1), roots=roots,
                T_h_min=math.sqrt(2.0) / (36.0 * prm[kernels.NUC]))


# ------------------------------------------------------------------ BVP
class Timeout(Exception):
    pass


def _alarm(signum, frame):
    raise Timeout()


def bvp_try(theta: float, guess, seconds: int = 120) -> dict:
    """``solve_bvp_case`` seeded by ``guess``: converged (with its numbers and whether T
    is continuous at h) or why not."""
    from ekt_transient.bvp import BVPError, solve_bvp_case
    case = paper_case(M, theta, W)
    signal.signal(signal.SIGALRM, _alarm)
    signal.alarm(seconds)
    t0 = time.perf_counter()
    try:
        sol = solve_bvp_case(case, guess=guess)
    except (BVPError, Timeout, ArithmeticError) as exc:
        # (an OverflowError escapes solve_bvp_case from a wild iterate: math.exp in its
        # interface condition, bvp.TwoRegionBVP.gap)
        why = str(exc) or f"no answer within {seconds} s"
        if isinstance(exc, ArithmeticError):
            why = f"{type(exc).__name__} inside solve_bvp_case: {exc}"
        return dict(ok=False, why=why,
                    wall=time.perf_counter() - t0)
    finally:
        signal.alarm(0)
    return dict(ok=True, flux=sol.flux, T_h=float(sol.T[-1]), nu_h=float(sol.nu[-1]),
                p_h=sol.p_h, h=sol.h, delta=sol.delta, wall=time.perf_counter() - t0,
                T_below_top=float(sol.T[-2]))


def bvp_step_down(data: dict, start: float, stop: float, steps=(0.5, 0.1, 0.02),
                  seconds: int = 120) -> dict:
    """Step the BVP down in theta from its solution at ``start`` (seeded by the dense
    family at N = 400) towards ``stop``: each solve seeded by the last; the step is cut
    (``steps``) on failure.  Returns the solved angles with flux, T_h, nu_h, p_h and the
    last failure."""
    from ekt_transient.bvp import BVPError, solve_bvp_case
    seed = profile_of("dense", start, 400)
    signal.signal(signal.SIGALRM, _alarm)
    path, why = [], ""
    theta, last, k = start, None, 0
    while theta >= stop - 1e-9:
        signal.alarm(seconds)
        try:
            sol = solve_bvp_case(paper_case(M, theta, W), guess=seed if last is None else last)
        except (BVPError, Timeout) as exc:
            why = f"{theta:.3f} deg: {exc or 'timeout'}"
            if last is None or k + 1 >= len(steps):
                break
            theta += steps[k] - steps[k + 1]     # back to the last solved angle, finer step
            k += 1
            continue
        finally:
            signal.alarm(0)
        last = sol
        path.append(dict(theta=theta, flux=sol.flux, T_h=float(sol.T[-1]),
                         nu_h=float(sol.nu[-1]), p_h=sol.p_h, h=sol.h, delta=sol.delta))
        print(f"bvp {theta:.3f}: flux {sol.flux:.4g} nu_h {sol.nu[-1]:.4f} p_h {sol.p_h:.4g}",
              flush=True)
        theta = round(theta - steps[k], 6)
    return dict(path=path, stopped=why)


# ------------------------------------------------------------------ driver
def load(path: Path) -> dict:
    return json.loads(path.read_text()) if path.exists() else {}


def save(path: Path, data: dict) -> None:
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(data, indent=1, default=float))
    os.replace(tmp, path)     # atomic: an interrupted run keeps what it had


def compute(args, path: Path) -> dict:
    data = load(path)
    jobs = [(fam, th, 200) for th in args.thetas for fam in ("dense", "hot")]
    jobs += [(fam, th, n) for th in args.grid_thetas for n in args.cells
             for fam in ("dense", "hot")]
    for fam, th, n in dict.fromkeys(jobs):
        key = f"{fam}/{th:g}/{n}"
        if key in data:
            continue
        try:
            data[key] = (dense if fam == "dense" else hot)(th, n)
        except (ConvergenceError, RuntimeError) as exc:
            data[key] = dict(N=n, regime="failed", why=str(exc))
        r = data[key]
        print(f"{key:16s} {r.get('regime'):6s} flux {r.get('flux', math.nan):9.4g}"
              f" T_h {r.get('T_h', math.nan):9.3g} T_N {r.get('T_top_cell', math.nan):9.3g}"
              f" p_h/W {r.get('load_ratio', math.nan):7.3g}"
              f" supply/prod {r.get('supply_over_production', math.nan):7.3g}", flush=True)
        save(path, data)
    for key in [k for k in data if k.startswith("hot/")]:
        r = data[key]
        _, th, n = key.split("/")
        ikey = f"isobar/{th}/{n}"
        if (ikey not in data and r.get("regime") in ("bed", "no bed")
                and r["residual"] < NOT_STEADY and r["T_jump"] > 10):
            data[ikey] = isobar(float(th), r)
            save(path, data)
    for fam, th, n in (("hot", 20, 400), ("hot", 10, 200), ("dense", 22, 400),
                       ("dense", 24, 400), ("dense", 26, 400)):
        key = f"roots/{fam}/{th:g}/{n}"
        if key not in data and args.roots:
            data[key] = top_roots(fam, th, n)
            print(key, data[key], flush=True)
            save(path, data)
    if args.bvp:
        # "bvp/continued": the key earlier study files have
        if "bvp/continued" not in data:
            data["bvp/continued"] = bvp_step_down(data, max(args.thetas), min(args.thetas))
            save(path, data)
        for th in args.thetas:
            for fam in ("dense", "hot"):
                key = f"bvp/{fam}/{th:g}"
                if key in data:
                    continue
                n_seed = next((n for n in (400, 200, 800, 100) if data.get(f"{fam}/{th:g}/{n}", {})
                               .get("regime") in ("bed", "no bed")), None)
                if n_seed is None:
                    data[key] = dict(ok=False, why=f"no {fam} state to seed from")
                else:
                    data[key] = bvp_try(th, profile_of(fam, th, n_seed))
                    data[key]["seed_cells"] = n_seed
                print(key, data[key], flush=True)
                save(path, data)
    return data


# ------------------------------------------------------------------ tables
def fmt(v, spec=".3g"):
    return "—" if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, spec)


def tables(data: dict, thetas, grid_thetas, cells) -> str:
    out = []
    out.append("| family | θ | regime | flux | gravity work | shear work | production | bed shear work "
               "| dissipation | wall work | top supply −Q_h | top work s_h u_h | base | supply / production "
               "| p_h / (M cos θ) | energy imbalance | steady residual |")
    out.append("|" + "---|" * 17)
    for fam in ("dense", "hot"):
        for th in thetas:
            r = data.get(f"{fam}/{th:g}/200")
            if r is None:
                continue
            if r["regime"] in ("rest", "failed"):
                extra = (f"branch ends at {r['theta_stop']:.2f}°" if r["regime"] == "rest"
                         else r.get("why", ""))
                out.append(f"| {fam} | {th:g} | {r['regime']} ({extra}) |" + " |" * 14)
                continue
            out.append("| " + " | ".join([fam, f"{th:g}", r["regime"], fmt(r["flux"], ".4g")]
                                         + [fmt(r[k]) for k in ("gravity", "shear_work", "production",
                                                                "bed_shear_work", "dissipation",
                                                                "wall_work", "top_supply",
                                                                "top_work", "base_flux",
                                                                "supply_over_production",
                                                                "load_ratio")]
                                         + [fmt(r["energy_imbalance"], ".1e"),
                                            fmt(r["residual"], ".0e")]) + " |")
    out.append("")
    out.append("| family | θ | N | flux | T_h | T top cell | T_h / T_N | ν_h | ν top cell "
               "| p_h / (M cos θ) | d1 | −κ_h T′ | −K_h (ln G)′ | residual |")
    out.append("|" + "---|" * 14)
    for fam in ("dense", "hot"):
        for th in grid_thetas:
            for n in cells:
                r = data.get(f"{fam}/{th:g}/{n}")
                if r is None:
                    continue
                if r["regime"] in ("rest", "failed"):
                    extra = (f"rest: branch ends at {r['theta_stop']:.2f}°"
                             if r["regime"] == "rest" else "failed")
                    out.append(f"| {fam} | {th:g} | {n} | {extra} |" + " |" * 10)
                    continue
                out.append("| " + " | ".join(
                    [fam, f"{th:g}", str(n), fmt(r["flux"], ".5g"), fmt(r["T_h"], ".4g"),
                     fmt(r["T_top_cell"], ".3g"), fmt(r["T_jump"], ".4g"), fmt(r["nu_h"], ".3g"),
                     fmt(r["nu_top_cell"], ".3g"), fmt(r["load_ratio"], ".3g"), fmt(r["d1"], ".2e"),
                     fmt(r["q_T"], ".3g"), fmt(r["q_nu"], ".3g"), fmt(r["residual"], ".0e")]) + " |")
    bvp = [(k, v) for k, v in data.items() if k.startswith("bvp/") and k != "bvp/continued"]
    if bvp:
        out.append("")
        out.append("| BVP seeded from | θ | outcome | flux | T_h | ν_h | p_h |")
        out.append("|---|---|---|---|---|---|---|")
        for k, v in sorted(bvp, key=lambda kv: (kv[0].split("/")[1], float(kv[0].split("/")[2]))):
            _, fam, th = k.split("/")
            if v["ok"]:
                out.append(f"| {fam} | {th} | converged | {v['flux']:.4g} | {v['T_h']:.4g} | "
                           f"{v['nu_h']:.3g} | {v['p_h']:.3g} |")
            else:
                out.append(f"| {fam} | {th} | {v['why'][:120]} | | | | |")
    cont = data.get("bvp/continued")
    if cont:
        out.append("")
        out.append("| BVP stepped down in θ | flux | T_h | ν_h | p_h / (M cos θ) | h | δ |")
        out.append("|---|---|---|---|---|---|---|")
        for r in cont["path"]:
            load = r["p_h"] / (M * math.cos(math.radians(r["theta"])))
            out.append(f"| {r['theta']:.3f} | {r['flux']:.4g} | {r['T_h']:.4g} | {r['nu_h']:.4f} "
                       f"| {load:.3g} | {r['h']:.4g} | {r['delta']:.4g} |")
        out.append(f"| stopped: {cont['stopped'][:150]} | | | | | | |")
    roots = [(k, v) for k, v in data.items() if k.startswith("roots/")]
    if roots:
        out.append("")
        out.append("| state (family, θ, N) | T of the top cell | T_h of the state | roots of the top "
                   "condition in T_h, cells fixed | admissible T_h ≥ |")
        out.append("|---|---|---|---|---|")
        for k, v in roots:
            _, fam, th, n = k.split("/")
            out.append(f"| {fam}, {th}°, {n} | {v['T_top_cell']:.4g} | {v['T_h']:.4g} | "
                       + ", ".join(f"{r:.4g}" for r in v["roots"]) + f" | {v['T_h_min']:.4f} |")
    iso = sorted(((k, v) for k, v in data.items() if k.startswith("isobar/")),
                 key=lambda kv: (float(kv[0].split("/")[1]), int(kv[0].split("/")[2])))
    if iso:
        out.append("")
        out.append("| hot state θ, N | κ_p along the isobar (min–max) | height to conduct Q_h | "
                   "mass of that layer | mass of the top cell |")
        out.append("|---|---|---|---|---|")
        for k, v in iso:
            _, th, n = k.split("/")
            out.append(f"| {th}°, {n} | {v['kappa_p_min']:.3g}–{v['kappa_p_max']:.3g} | "
                       f"{v['height']:.3g} | {v['mass']:.3g} | {v['top_cell_mass']:.2e} |")
    return "\n".join(out)


# ------------------------------------------------------------------ figures
def figures(data: dict, args, docs: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    # 1. the top of the column at every N: T and nu against the distance below h
    fig, axes = plt.subplots(2, 2, figsize=(10, 7.5), sharex="col")
    cmap = plt.get_cmap("viridis")
    panels = (("hot", args.profile_thetas[0]), ("dense", args.profile_thetas[1]))
    for col, (fam, th) in enumerate(panels):
        for k, n in enumerate(args.cells):
            prof = profile_of(fam, th, n)
            if prof.regime == "rest":
                continue
            depth = prof.h - prof.z
            c = cmap(k / max(1, len(args.cells) - 1))
            sel = depth <= 3.0
            axes[0, col].semilogy(-depth[sel], prof.T[sel], "-", color=c, marker=".",
                                  ms=3, label=f"N = {n}")
            axes[0, col].semilogy([0.0], [prof.T[-1]], "o", color=c, mfc="none", ms=8)
            axes[1, col].plot(-depth[sel], prof.nu[sel], "-", color=c, marker=".", ms=3)
            axes[1, col].plot([0.0], [prof.nu[-1]], "o", color=c, mfc="none", ms=8)
        axes[0, col].set_title(f"{fam} family, θ = {th:g}°"
                               + (" (ekt run --protocol dem)" if fam == "hot" else " (ekt steady)"))
        axes[0, col].set_ylabel("T  (g d)")
        axes[1, col].set_ylabel("ν")
        axes[1, col].set_xlabel("z − h  (d)")
        axes[0, col].legend(fontsize=8, title="cells; ○ = top point (T_h, ν_h)",
                            title_fontsize=8)
    fig.suptitle("Top of the column, (M, W) = (25, 30): cell centres and the top point")
    fig.tight_layout()
    fig.savefig(docs / "low_slopes_top.png", dpi=120)
    plt.close(fig)

    # 2. grid study: T jump, flux and the two parts of the top-face flux against N
    fig, axes = plt.subplots(1, 3, figsize=(14, 4.3))
    for fam in ("dense", "hot"):
        for th in args.grid_thetas:
            rows = [data.get(f"{fam}/{th:g}/{n}") for n in args.cells]
            rows = [r for r in rows if r and r.get("regime") not in ("rest", "failed")]
            if not rows or (fam == "hot" and rows[0]["T_jump"] < 10):
                continue      # no state, or the DEM run ended on the dense family
            steady = all(r["residual"] < NOT_STEADY for r in rows)
            n = [r["N"] for r in rows]
            lab = f"{fam}, θ = {th:g}°" + ("" if steady else " (not steady at t = 3000)")
            ls = ("-" if fam == "dense" else "--") if steady else ":"
            axes[0].loglog(n, [r["T_jump"] for r in rows], ls, marker="o", label=lab)
            axes[1].loglog(n, [r["flux"] for r in rows], ls, marker="o", label=lab)
    for fam, th, c in (("hot", 20, "C3"), ("dense", 22, "C0")):
        rows = [data.get(f"{fam}/{th:g}/{n}") for n in args.cells]
        rows = [r for r in rows if r and r.get("regime") not in ("rest", "failed")]
        n = [r["N"] for r in rows]
        axes[2].loglog(n, [abs(r["q_T"]) for r in rows], "-", color=c, marker="o",
                       label=f"|−κ_h T′|, {fam} {th}°")
        axes[2].loglog(n, [abs(r["q_nu"]) for r in rows], "--", color=c, marker="s", mfc="none",
                       label=f"|−K_h (ln G)′|, {fam} {th}°")
        axes[2].loglog(n, [r["top_supply"] for r in rows], ":", color=c, marker="^",
                       label=f"|Q_h| (their sum), {fam} {th}°")
    axes[0].set_title("T_h / T(top cell): the jump across the top half cell")
    axes[1].set_title("mass flux")
    axes[2].set_title("the parts of Q at the top face (one-sided)")
    for ax in axes:
        ax.set_xlabel("N (cells)")
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(docs / "low_slopes_grid.png", dpi=120)
    plt.close(fig)

    # 3. energy budgets against theta (N = 200)
    def family_rows(fam):
        """(theta, record) of the family's own states at N = 200: the DEM end states only
        where they are hot (from 23 deg on the DEM run ends on the dense family)."""
        out = []
        for t in args.thetas:
            r = data.get(f"{fam}/{t:g}/200", {})
            if r.get("regime") in ("bed", "no bed") and (fam == "dense" or r["T_jump"] > 10):
                out.append((t, r))
        return out

    fig, axes = plt.subplots(1, 3, figsize=(15, 5.6))
    keys = (("production", "shear production"), ("top_supply", "top supply −Q_h (3.14)"),
            ("dissipation", "dissipation"), ("wall_work", "sidewall work"),
            ("top_work", "top traction work s_h u_h"),
            ("bed_shear_work", "shear work in the bed (not produced)"))
    titles = {"dense": "dense family: ekt steady (N = 200)",
              "hot": "hot family: ekt run --protocol dem, t = 3000 (N = 200)"}
    for ax, fam in zip(axes[:2], ("dense", "hot")):
        rows = family_rows(fam)
        th = [t for t, _ in rows]
        for i, (k, lab) in enumerate(keys):
            ax.semilogy(th, [r[k] for _, r in rows], marker="o", color=f"C{i}", label=lab)
        ax.semilogy(th, [r["gravity"] for _, r in rows], "k--", label="work of gravity")
        for t, r in rows:
            if r["residual"] > NOT_STEADY:
                ax.annotate("not steady (swelling)", (t, r["dissipation"]), fontsize=7,
                            xytext=(-95, -4), textcoords="offset points")
        ax.set_title(titles[fam], fontsize=10)
        ax.set_xlabel("θ (deg)")
        ax.set_ylabel("power per unit basal area")
        ax.legend(fontsize=7)
    for fam, mk in (("dense", "o"), ("hot", "s")):
        rows = family_rows(fam)
        th = [t for t, _ in rows]
        axes[2].semilogy(th, [r["load_ratio"] for _, r in rows], marker=mk, color="C0",
                         label=f"p_h / (M cos θ), {fam}")
        axes[2].semilogy(th, [r["supply_over_production"] for _, r in rows], marker=mk,
                         color="C1", ls="--", label=f"top supply / production, {fam}")
        axes[2].semilogy(th, [r["top_work"] / r["gravity"] for _, r in rows], marker=mk,
                         color="C4", ls="-.", label=f"top traction work / gravity work, {fam}")
        axes[2].semilogy(th, [r["T_jump"] for _, r in rows], marker=mk, color="C5", ls=":",
                         label=f"T_h / T(top cell), {fam}")
    axes[2].axhline(1.0, color="grey", lw=0.8)
    axes[2].set_xlabel("θ (deg)")
    axes[2].set_title("validity numbers (N = 200; ○ dense, □ hot)", fontsize=10)
    axes[2].legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=2)
    fig.tight_layout()
    fig.savefig(docs / "low_slopes_budget.png", dpi=120)
    plt.close(fig)


def figure_isobar(data: dict, docs: Path) -> None:
    """The continuum across the hot family's jump: nu and kappa_p along the isobar."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    iso = sorted(((k, v) for k, v in data.items() if k.startswith("isobar/")),
                 key=lambda kv: (float(kv[0].split("/")[1]), int(kv[0].split("/")[2])))
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for k, v in iso:
        _, th, n = k.split("/")
        if n != "400" and not (th == "20" and n in ("100", "1600")):
            continue
        lab = f"θ = {th}°, N = {n}"
        line = axes[0].loglog(v["T"], v["nu"], label=lab)[0]
        axes[1].loglog(v["T"], v["kappa_p"], color=line.get_color(), label=lab)
        if n == "400":
            # what the one-sided top face makes of it: (kappa_h dT + K_h d ln G) / dT
            r = data[f"hot/{th}/{n}"]
            eff = r["top_supply"] * r["d1"] / (r["T_h"] - r["T_top_cell"])
            axes[1].loglog([v["T"][0], v["T"][-1]], [eff, eff], ":", color=line.get_color(),
                           label=f"one-sided top face, θ = {th}°, N = {n}")
    axes[0].set_xlabel("T on the isobar p = p_h")
    axes[0].set_ylabel("ν")
    axes[0].set_title("isobar from the top cell (left) to the top point (right)", fontsize=10)
    axes[1].set_xlabel("T on the isobar p = p_h")
    axes[1].set_ylabel("κ_p = κ − (f5 w³/D) p_T / p_ν")
    axes[1].set_title("conductivity at fixed pressure: continuum vs the top face", fontsize=10)
    for ax in axes:
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(docs / "low_slopes_isobar.png", dpi=120)
    plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--thetas", type=float, nargs="+",
                    default=[10, 15, 18, 20, 21, 22, 23, 24, 26])
    ap.add_argument("--cells", type=int, nargs="+", default=[100, 200, 400, 800, 1600])
    ap.add_argument("--grid-thetas", type=float, nargs="+", default=[10, 18, 20, 22, 24])
    ap.add_argument("--profile-thetas", type=float, nargs=2, default=[20, 22],
                    help="hot and dense angles of the top-profile figure")
    ap.add_argument("--bvp", action="store_true", help="also try the two-region BVP")
    ap.add_argument("--roots", action="store_true",
                    help="also scan the roots of the top condition of a few states")
    ap.add_argument("--figures", action="store_true")
    ap.add_argument("--tables", action="store_true")
    ap.add_argument("--out", help="results folder (default studies/results)")
    ap.add_argument("--smoke", action="store_true", help="the smallest run, for CI: theta = 26,"
                    " N = 200, the tables, into a temporary folder unless --out is given")
    args = ap.parse_args(argv)
    if args.smoke:
        args.thetas, args.grid_thetas, args.cells, args.tables = [26.0], [26.0], [200], True
        args.bvp = args.roots = args.figures = False
        if args.out is None:
            with tempfile.TemporaryDirectory() as scratch:
                return run(args, Path(scratch))
    return run(args, Path(args.out or ROOT / "studies" / "results"))


def run(args, out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    path = out / "low_slopes.json"
    data = compute(args, path)
    if args.tables:
        print(tables(data, args.thetas, args.grid_thetas, args.cells))
    if args.figures:
        figures(data, args, ROOT / "docs")
        figure_isobar(data, ROOT / "docs")


if __name__ == "__main__":
    main()
