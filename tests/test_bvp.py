"""The paper's two-region BVP: its own conditions, and the transient's steady limit
against it (the acceptance test of the BVP issue)."""
import math

import numpy as np
import pytest

from ekt_transient import paper_case
from ekt_transient.bvp import solve_bvp_case
from ekt_transient.steady import solve_steady

PAPER = [(25.0, 30.0, 30.0), (25.0, 25.0, 30.0), (37.0, 35.0, 20.0)]
EXTRA = [(30.0, 32.0, 40.0), (20.0, 28.0, 25.0)]
NU_C = 0.587
_steady, _bvp = {}, {}


def steady(case3, N=400):
    key = (case3, N)
    if key not in _steady:
        _steady[key] = solve_steady(paper_case(*case3), cells=N)
    return _steady[key]


def bvp(case3, **kw):
    key = (case3, tuple(sorted(kw.items())))
    if key not in _bvp:
        _bvp[key] = solve_bvp_case(paper_case(*case3), guess=steady(case3), **kw)
    return _bvp[key]


def sides(r):
    """Index of the last bed node and the first collisional node (the same z = delta)."""
    k = r.stats["nodes"] - 1
    return k, k + 1


@pytest.mark.parametrize("case3", PAPER)
def test_bvp_satisfies_its_own_conditions(case3):
    M, theta, W = case3
    th = math.radians(theta)
    r = bvp(case3)
    assert r.converged
    # hydrostatics and mass
    assert r.p[0] == pytest.approx(r.p_h + M * math.cos(th), rel=1e-6)
    assert r.m[-1] == pytest.approx(M, rel=1e-6)
    assert np.trapezoid(r.nu, r.z) == pytest.approx(M, rel=1e-4)
    # base
    assert abs(r.u[0]) < 1e-6 and abs(r.Q[0]) < 1e-6 * abs(r.Q).max() and abs(r.m[0]) < 1e-6
    # top (3.12)-(3.14)
    assert 3 * r.T[-1] == pytest.approx(math.sqrt(2) / (12 * r.nu[-1]), rel=1e-6)
    assert r.s[-1] == pytest.approx(r.p_h * math.tan(th), rel=1e-6)
    assert r.Q[-1] == pytest.approx(-r.p_h * math.sqrt(r.T[-1]) * math.tan(th) ** 2, rel=1e-6)
    # continuity at delta, pressure included
    below, above = sides(r)
    assert r.z[below] == r.z[above] == pytest.approx(r.delta)
    for key in ("p", "s", "u", "Q", "T", "m"):
        a, b = getattr(r, key)[below], getattr(r, key)[above]
        assert abs(a - b) <= 1e-6 * max(abs(a), abs(b), 1e-12), key
    # the collisional region starts just outside the near-singular layer
    assert 0 < NU_C - r.nu[above] < 1e-5
    # nu > nu_c only below delta, and the bed starts slightly below nu_c (p continuous)
    assert np.all(r.nu[above:] < NU_C)
    assert np.any(r.nu[:below] > NU_C)
    assert -1e-3 < r.nu[below] - NU_C < 0


@pytest.mark.parametrize("case3", PAPER[:1] + PAPER[2:])
def test_bvp_mesh_refinement_changes_nothing_beyond_its_tolerance(case3):
    coarse, fine = bvp(case3), bvp(case3, tol=5e-7)
    assert fine.stats["nodes"] > coarse.stats["nodes"]
    for f in (lambda r: r.delta, lambda r: r.h, lambda r: r.s[0], lambda r: r.u[-1],
              lambda r: np.trapezoid(r.nu * r.u, r.z)):
        assert f(coarse) == pytest.approx(f(fine), rel=2e-5)


def test_literal_volume_fraction_continuity_leaves_a_pressure_jump():
    case3 = PAPER[0]
    M, theta, _ = case3
    lit = bvp(case3, interface="volume_fraction", eps_i=1e-6)
    below, above = sides(lit)
    assert lit.nu[below] == pytest.approx(lit.nu[above], abs=1e-12)
    jump = lit.stats["pressure_jump"] / lit.p[above]
    assert jump > 0.016                      # MODEL.md: >= 1.6 %
    hydro = lit.p_h + M * math.cos(math.radians(theta))
    assert lit.p[0] / hydro - 1 > 0.016      # p(0) misses hydrostatics by about that
    assert abs(bvp(case3).stats["pressure_jump"]) < 1e-6 * bvp(case3).p[0]


def differences(g, b):
    z = np.linspace(0.0, min(g.h, b.h), 4000)
    at = lambda r, key: np.interp(z, r.z, getattr(r, key))
    logT = lambda r: np.exp(np.interp(z, r.z, np.log(r.T)))
    Tg, Tb = logT(g), logT(b)
    ug, ub = at(g, "u"), at(b, "u")
    moving = ub > 1e-3 * b.u[-1]
    flux = lambda r: np.trapezoid(r.nu * r.u, r.z)
    return dict(
        p=np.max(np.abs(at(g, "p") - at(b, "p"))) / b.p[0],
        s=np.max(np.abs(at(g, "s") - at(b, "s"))) / b.s[0],
        nu=np.max(np.abs(at(g, "nu") - at(b, "nu"))),
        T_flow=np.max(np.abs(Tg / Tb - 1)[z > b.delta + 2]),
        T_bed=np.max(np.abs(Tg / Tb - 1)[z < b.delta]),
        u=np.max(np.abs(ug[moving] / ub[moving] - 1)),
        delta=abs(g.delta - b.delta),
        h=abs(g.h / b.h - 1), s0=abs(g.s[0] / b.s[0] - 1), u_top=abs(g.u[-1] / b.u[-1] - 1),
        flux=abs(flux(g) / flux(b) - 1),
    )


LIMITS = dict(p=5e-3, s=5e-3, nu=5e-3, T_flow=0.05, T_bed=0.15, u=0.02, delta=1.0,
              h=0.01, s0=0.01, u_top=0.01, flux=0.01)


@pytest.mark.parametrize("case3", PAPER + EXTRA)
def test_transient_steady_limit_matches_the_bvp(case3):
    d = differences(steady(case3, 400), bvp(case3))
    for key, limit in LIMITS.items():
        assert d[key] <= limit, (key, d[key], limit)


@pytest.mark.slow
@pytest.mark.parametrize("case3", PAPER)
def test_refinement_brings_the_transient_to_the_bvp(case3):
    # against the BVP started nearest the singular point (1.2 g_s): the transient caps its
    # nu'-flux at the singular point itself, so this is the limit it approaches
    b = bvp(case3, eps_factor=1.2)
    Ns = [100, 200, 400, 800]
    rows = [differences(steady(case3, N), b) for N in Ns]
    orders = {}
    for key in ("s", "u", "h", "u_top", "flux", "s0"):
        d = np.array([r[key] for r in rows])
        assert d[-1] < d[0], (key, d)
        orders[key] = -np.polyfit(np.log2(Ns), np.log2(d), 1)[0]
    print(f"\norders against the BVP {case3}: " + ", ".join(f"{k} {v:.2f}" for k, v in orders.items()))
    assert min(orders.values()) > 0.7


@pytest.mark.slow
def test_continuation_in_theta_where_the_transient_alone_fails():
    from ekt_transient.bvp import solve_bvp_continued
    from ekt_transient.stepper import ConvergenceError
    case = paper_case(30.0, 24.0, 30.0)
    with pytest.raises(ConvergenceError):
        solve_steady(case, cells=400)          # the direct route fails here ...
    r = solve_bvp_continued(case)              # ... continuation from a steeper slope works
    assert r.stats["continued_from_deg"] > 24.0
    assert r.converged and r.theta_deg == 24.0
    assert r.p[0] == pytest.approx(r.p_h + 30.0 * math.cos(math.radians(24.0)), rel=1e-6)
    assert r.m[-1] == pytest.approx(30.0, rel=1e-6) and 0 < r.delta < r.h


def test_bvp_cli_says_when_there_is_no_bed(tmp_path, ekt):
    proc = ekt("bvp", "--M", 15, "--theta", 45, "--W", 15, "--cells", 100, "-o", tmp_path / "b.npz")
    assert proc.returncode == 1
    assert "no erodible bed" in proc.stderr and "Traceback" not in proc.stderr
    assert not (tmp_path / "b.npz").exists()
