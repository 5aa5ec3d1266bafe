"""Steady mode: the loose packing relaxes to the flowing state with an erodible bed, for
the paper's three cases and N = 50 ... 1600; balances hold; refinement converges."""
import math

import numpy as np
import pytest

from ekt_transient import closures as cl
from ekt_transient import paper_case, solve_steady

PAPER = [(25.0, 30.0, 30.0), (25.0, 25.0, 30.0), (37.0, 35.0, 20.0)]
NU_C = 0.587


def top_bed_index(r):
    """Index (among the cells) of the highest cell with nu >= nu_c."""
    return int(np.nonzero(r.nu[1:-1] >= NU_C)[0][-1])


def wall_friction_integral(r):
    mu_w = np.array([cl.wall_friction(u, math.sqrt(T), 0.5, 0.14) for u, T in zip(r.u, r.T)])
    return np.trapezoid(mu_w * r.p, r.z)


@pytest.mark.parametrize("N", [50, 100, 200, 400, 800, 1600])
@pytest.mark.parametrize("M,theta,W", PAPER, ids=["M25-30deg-W30", "M25-25deg-W30", "M37-35deg-W20"])
def test_loose_packing_relaxes_to_flowing_state_with_bed(M, theta, W, N, steady_solution):
    r = steady_solution(M, theta, W, N)
    assert r.converged and r.stats["residual"] < 1e-8
    # a bed, and nu > nu_c only below it
    assert r.delta > 1.0
    assert np.all(r.nu[r.z > r.delta] < NU_C)
    assert np.any(r.nu[r.z < r.delta] > NU_C)
    # the bed carries its load elastically: nu exceeds nu_c by 1-3 %, no more
    assert 1.005 * NU_C < r.nu.max() < 1.03 * NU_C
    # flowing, not the jammed pile: fast at the top, creeping in the bed
    assert r.u[-1] > 1.0 and r.T[-1] > 1e-2
    assert r.u[1] < 1e-3 * r.u[-1]
    # T smallest at the base, decaying into the bed
    assert np.argmin(r.T) <= 2 and r.T[0] < 1e-4 * r.T[-1]


def extrapolated_to_top(r, key):
    """Value at z = h of the straight line through the two top cell centres."""
    z1, z2 = r.z[-2], r.z[-3]
    f1, f2 = getattr(r, key)[-2], getattr(r, key)[-3]
    return f1 + (f1 - f2) * (r.h - z1) / (z1 - z2)


@pytest.mark.parametrize("M,theta,W", PAPER)
def test_mass_and_momentum_balances(M, theta, W, steady_solution):
    r = steady_solution(M, theta, W, 400)
    th = math.radians(theta)
    # mass: the z-integral of the profile's nu gives the hold-up back
    mass = np.trapezoid(r.nu, r.z)
    assert abs(mass - M) / M < 2e-3
    # hydrostatics, from the profile alone: p(0) - p(h) = cos(theta) int nu dz
    assert r.p[0] - r.p[-1] == pytest.approx(math.cos(th) * mass, rel=2e-3)
    # the cell pressures from the equation of state are hydrostatic to the tolerance
    p_cells = r.p[1:-1]
    assert np.allclose(p_cells, r.p_h + math.cos(th) * (M - r.m[1:-1]), rtol=1e-7)
    # x-momentum: s(0) = s_h + M sin(theta) - (2/W) int mu_w p dz
    s_h = r.p_h * math.tan(th)
    expected = s_h + M * math.sin(th) - 2.0 / W * wall_friction_integral(r)
    assert r.s[0] == pytest.approx(expected, rel=5e-3)
    # the top conditions (3.12)-(3.14) hold for the flow below the top, not only at the
    # top point: the interior shear stress and energy flux, extrapolated from the two top
    # cells, meet s_h = p_h tan(theta) and Q_h = -p_h w_h tan^2(theta), and the interior
    # temperature meets the T_h that the flux condition gave
    assert extrapolated_to_top(r, "s") == pytest.approx(s_h, rel=2e-2)
    Q_h = -r.p_h * math.sqrt(r.T[-1]) * math.tan(th) ** 2
    assert extrapolated_to_top(r, "Q") == pytest.approx(Q_h, rel=5e-2)
    assert extrapolated_to_top(r, "T") == pytest.approx(r.T[-1], rel=2e-2)
    # no slip and no energy flux at the base are felt by the interior: the creep and the
    # flux in the lowest cell are far below their values in the flow
    assert abs(r.u[1]) < 1e-6 * r.u[-1]
    assert abs(r.Q[1]) < 1e-3 * np.max(np.abs(r.Q))


def test_dense_top_at_25_degrees_as_in_model_notes(steady_solution):
    # docs/model.md 10.3: the top densifies below ~30 deg for (M, W) = (25, 30); the fixed
    # load keeps its load (nu_h 0.40 against the BVP's 0.40), the mean-free-path reading
    # loads it with p_h ~ 2.4 (nu_h ~ 0.54)
    r = steady_solution(25.0, 25.0, 30.0, 400)
    assert r.nu[-1] == pytest.approx(0.40, abs=0.02)
    assert r.p_h == pytest.approx(math.sqrt(2) / 36, rel=1e-12)
    mfp = solve_steady(paper_case(25.0, 25.0, 30.0).with_model(top="mean_free_path"), cells=400)
    assert mfp.nu[-1] == pytest.approx(0.54, abs=0.02)
    assert mfp.p_h == pytest.approx(2.4, rel=0.1)
    dilute = steady_solution(25.0, 30.0, 30.0, 400)
    assert dilute.nu[-1] < 0.06 and dilute.p_h == pytest.approx(math.sqrt(2) / 36, rel=1e-12)


def fitted_order(differences):
    n = np.arange(len(differences))
    slope = np.polyfit(n, np.log2(differences), 1)[0]
    return -slope


def profile_difference(a, b, key, log=False):
    z = np.linspace(0.0, min(a.h, b.h), 2001)
    fa, fb = np.interp(z, a.z, getattr(a, key)), np.interp(z, b.z, getattr(b, key))
    if log:
        fa, fb = np.log(fa), np.log(fb)
    return float(np.sqrt(np.mean((fa - fb) ** 2)))


@pytest.mark.slow
@pytest.mark.parametrize("M,theta,W", PAPER)
def test_self_convergence_under_refinement(M, theta, W, steady_solution):
    """Differences between N and 2N fall with N; orders are fitted over N = 100..1600.

    The interface is defined to within about a cell (docs/model.md), so delta and the fields
    it drives converge at first order; velocity, stresses and the integrated flux at
    about second order.  Where the discrete equations have two steady states one cell
    apart, the self-convergence is measured on the upper one (the state the relaxation
    from the loose packing reaches without the deposition step) -- one branch throughout,
    so the fold's intermittency (present at some N, absent at others) does not enter --
    and the default (deposition) state is checked to lie within a cell below it.
    Measured orders are printed for the record."""
    Ns = [100, 200, 400, 800, 1600]
    runs = [steady_solution(M, theta, W, N, deposition=False) for N in Ns]
    orders = {}
    for key, log in [("u", False), ("s", False), ("p", False), ("T", True), ("nu", False)]:
        d = [profile_difference(runs[i], runs[i + 1], key, log) for i in range(len(Ns) - 1)]
        orders[key] = fitted_order(d)
        assert d[-1] < d[0] / 4, (key, d)
    flux = [r.flux for r in runs]
    orders["flux"] = fitted_order(np.abs(np.diff(flux)))
    print(f"\nobserved orders {M, theta, W}: " + ", ".join(f"{k} {v:.2f}" for k, v in orders.items()))
    # every field converges; the integrated mass flux at about second order
    assert orders["flux"] > 1.8
    assert min(orders.values()) > 0.7
    # the deposition state is the same or the one a cell below, so it converges with it
    for N, upper in zip(Ns, runs):
        lower = steady_solution(M, theta, W, N)
        k = top_bed_index(upper)
        dz = upper.z[k + 2] - upper.z[k + 1]
        assert 0.0 <= upper.delta - lower.delta < dz, (N, upper.delta, lower.delta, dz)
        assert abs(lower.flux / flux[Ns.index(N)] - 1) < 2e-3


def test_two_steady_states_one_cell_apart_and_the_deposition_one_is_returned():
    """docs/model.md: the interface of a discrete solution is defined to within a cell.  For
    (37, 35 deg, 20) at N = 200 the bed surface falls high in a cell and both regimes of
    that cell give a steady state; `ekt steady` returns the lower (deposition) one."""
    case = paper_case(37.0, 35.0, 20.0)
    lower = solve_steady(case, cells=200)
    upper = solve_steady(case, cells=200, deposition=False)
    assert lower.converged and upper.converged
    assert top_bed_index(upper) == top_bed_index(lower) + 1     # one cell apart
    assert 0.05 < upper.delta - lower.delta < 0.5        # less than a cell (dz ~ 0.46)
    for r in (lower, upper):                             # both are the flowing state
        assert r.p[1:-1] == pytest.approx(r.p_h + math.cos(math.radians(35.0)) * (37.0 - r.m[1:-1]), rel=1e-7)
    # integrated quantities agree far better than the profiles near the interface
    assert lower.u[-1] == pytest.approx(upper.u[-1], rel=1e-3)
    assert lower.h == pytest.approx(upper.h, rel=1e-3)
