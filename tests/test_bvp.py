"""The paper's two-region BVP: its own conditions, and the pseudo-time steady limit
against it (the acceptance test of the BVP issue)."""
import math

import numpy as np
import pytest
from limits import LIMITS, differences

from ekt_transient import closures, paper_case, solve_steady

PAPER = [(25.0, 30.0, 30.0), (25.0, 25.0, 30.0), (37.0, 35.0, 20.0)]
EXTRA = [(30.0, 32.0, 40.0), (20.0, 28.0, 25.0)]
NU_C = 0.587


def sides(r):
    """Index of the last bed node and the first collisional node (the same z = delta)."""
    k = r.stats["nodes"] - 1
    return k, k + 1


@pytest.mark.parametrize("case3", PAPER)
def test_bvp_satisfies_its_own_conditions(case3, bvp_solution):
    M, theta, W = case3
    th = math.radians(theta)
    r = bvp_solution(case3)
    assert r.converged
    # hydrostatics and mass
    assert r.p[0] == pytest.approx(r.p_h + M * math.cos(th), rel=1e-6)
    assert r.m[-1] == pytest.approx(M, rel=1e-6)
    assert np.trapezoid(r.nu, r.z) == pytest.approx(M, rel=1e-4)
    # base
    assert abs(r.u[0]) < 1e-6 and abs(r.Q[0]) < 1e-6 * abs(r.Q).max() and abs(r.m[0]) < 1e-6
    # top: the default fixed load p(nu_h, T_h) = p_h, then (3.13)-(3.14)
    assert r.p_h == pytest.approx(paper_case(*case3).model.top_load, rel=1e-12)
    mat = paper_case(*case3).material
    p_top = closures.p_coll(r.nu[-1], r.T[-1], mat.restitution_normal, mat.stiffness, NU_C)
    assert p_top == pytest.approx(r.p_h, rel=1e-6)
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
def test_bvp_mesh_refinement_changes_nothing_beyond_its_tolerance(case3, bvp_solution):
    coarse, fine = bvp_solution(case3), bvp_solution(case3, tol=5e-7)
    assert fine.stats["nodes"] > coarse.stats["nodes"]
    for f in (lambda r: r.delta, lambda r: r.h, lambda r: r.s[0], lambda r: r.u[-1],
              lambda r: r.flux):
        assert f(coarse) == pytest.approx(f(fine), rel=2e-5)


def test_literal_volume_fraction_continuity_leaves_a_pressure_jump(bvp_solution):
    case3 = PAPER[0]
    M, theta, _ = case3
    lit = bvp_solution(case3, interface="volume_fraction", eps_i=1e-6)
    below, above = sides(lit)
    assert lit.nu[below] == pytest.approx(lit.nu[above], abs=1e-12)
    jump = lit.stats["pressure_jump"] / lit.p[above]
    assert jump > 0.016                      # docs/model.md: >= 1.6 %
    hydro = lit.p_h + M * math.cos(math.radians(theta))
    assert lit.p[0] / hydro - 1 > 0.016      # p(0) misses hydrostatics by about that
    consistent = bvp_solution(case3)
    assert abs(consistent.stats["pressure_jump"]) < 1e-6 * consistent.p[0]


@pytest.mark.parametrize("case3", PAPER + EXTRA)
def test_pseudo_time_steady_limit_matches_the_bvp(case3, steady_solution, bvp_solution):
    d = differences(steady_solution(*case3, 400), bvp_solution(case3))
    for key, limit in LIMITS.items():
        assert d[key] <= limit, (key, d[key], limit)


@pytest.mark.slow
@pytest.mark.parametrize("case3", PAPER)
def test_refinement_brings_the_pseudo_time_state_to_the_bvp(case3, steady_solution, bvp_solution):
    # against the BVP started nearest the singular point (1.2 g_s): the pseudo-time state caps its
    # nu'-flux at the singular point itself, so this is the limit it approaches
    b = bvp_solution(case3, eps_factor=1.2)
    Ns = [100, 200, 400, 800]
    rows = [differences(steady_solution(*case3, N), b) for N in Ns]
    orders = {}
    for key in ("s", "u", "h", "u_top", "flux", "s0"):
        d = np.array([r[key] for r in rows])
        assert d[-1] < d[0], (key, d)
        orders[key] = -np.polyfit(np.log2(Ns), np.log2(d), 1)[0]
    print(f"\norders against the BVP {case3}: " + ", ".join(f"{k} {v:.2f}" for k, v in orders.items()))
    assert min(orders.values()) > 0.7


@pytest.mark.slow
def test_stepping_in_theta_where_the_pseudo_time_guess_alone_fails(monkeypatch):
    """The BVP's own stepping in theta, for when no pseudo-time guess is to be had at
    the target slope (ekt steady now finds (30, 24 deg, 30) itself: the guess is refused
    there on purpose) -- and it ends at the state the pseudo-time relaxation gives."""
    from ekt_transient import bvp
    from ekt_transient.pseudotime import ConvergenceError
    case = paper_case(30.0, 24.0, 30.0)
    direct = solve_steady(case, cells=400)

    def steady_except_at_24(c, **kw):
        if c.theta_deg == 24.0:
            raise ConvergenceError("no guess at 24 deg (test)")
        return solve_steady(c, **kw)

    monkeypatch.setattr(bvp, "solve_steady", steady_except_at_24)
    r = bvp.solve_bvp_stepped(case)             # stepping from a steeper slope
    assert r.stats["stepped_from_deg"] > 24.0
    assert r.converged and r.theta_deg == 24.0
    assert r.p[0] == pytest.approx(r.p_h + 30.0 * math.cos(math.radians(24.0)), rel=1e-6)
    assert r.m[-1] == pytest.approx(30.0, rel=1e-6) and 0 < r.delta < r.h
    d = differences(direct, r)
    for key, limit in LIMITS.items():
        assert d[key] <= limit, (key, d[key], limit)


@pytest.mark.slow
def test_bvp_cli_says_when_there_is_no_bed(tmp_path, ekt):
    proc = ekt("bvp", "--M", 15, "--theta", 45, "--W", 15, "--cells", 100, "-o", tmp_path / "b.npz")
    assert proc.returncode == 1
    assert "no erodible bed" in proc.stderr and "Traceback" not in proc.stderr
    assert not (tmp_path / "b.npz").exists()
