"""Every case solved or classified: stepping in theta along the DEM path, the three regimes as
answers, branches with their folds and stability."""
import math

import numpy as np
import pytest
from limits import LIMITS, differences

from ekt_transient import paper_case, read_result, solve_steady
from ekt_transient.continuation import ArclengthSteps, ArclengthSystem, trace_branch
from ekt_transient.routes import SteadySolve, deposition_branch
from ekt_transient.steady import SteadyProblem


def test_pseudo_arclength_passes_a_fold_and_locates_it():
    """x^2 + lam - 1 = 0 (a fold at lam = 1, x = 0) with a second, slaved unknown: the
    trace starts on the lower half, turns at the fold and comes back on the upper half."""
    class Fold:
        """The problem as ArclengthSystem takes it (no df_dlambda: a forward difference)."""
        bands = (1, 1)

        def residual(self, x, lam):
            R = np.array([x[0] ** 2 + lam - 1.0, x[1] - 2.0 * lam])
            return R, np.abs(R) + 1.0

        def jacobian(self, x, lam, R):
            ab = np.zeros((3, 2))
            ab[1, 0], ab[1, 1] = 2.0 * x[0], 1.0
            return ab

    system = ArclengthSystem(Fold(), np.ones(2), lam_step=1e-7)
    branch = trace_branch(system, np.array([-math.sqrt(0.75), 0.5]), 0.25, 3.0,
                          ArclengthSteps(ds=0.3, ds_max=0.3, lam_bounds=(-1.0, 3.0)))
    assert len(branch.folds) == 1
    assert branch.folds[0] == pytest.approx(1.0, abs=1e-6)
    x_last = branch.points[-1].x
    assert x_last[0] > 0.5                      # came back on the other half of the branch
    assert all(abs(p.x[0] ** 2 + p.lam - 1) < 1e-8 for p in branch.points)


def test_stepped_state_equals_the_direct_relaxation():
    """Where both converge, stepping in theta from a steeper slope and the direct
    relaxation from the loose packing give the same discrete steady state."""
    case = paper_case(25.0, 27.0, 30.0)
    direct = solve_steady(case, cells=100)
    assert direct.route == "relaxation"
    problem = SteadyProblem(case, direct_column(case, 100), temperature_lag=100.0)
    from ekt_transient.pseudotime import PseudoTimeOptions, PseudoTimeStats
    solve = SteadySolve(case, 100, options=PseudoTimeOptions(tolerance=1e-8))
    x, start = solve.step_in_theta(problem)
    assert start > 27.0
    assert problem.theta_deg == 27.0 and problem.case.theta_deg == 27.0
    x = deposition_branch(problem, x, solve.options, PseudoTimeStats())
    stepped = problem.to_result(x, True, PseudoTimeStats())
    for key in ("delta", "h", "flux", "u_top", "s0", "p0"):
        assert getattr(stepped, key) == pytest.approx(getattr(direct, key), rel=1e-6), key


def direct_column(case, N):
    from ekt_transient.column import Column
    return Column.graded(case.M, N, case.numerics.grading, math.cos(case.theta))


@pytest.mark.parametrize("top", ["fixed_load", "mean_free_path"])
@pytest.mark.parametrize("case3", [(25.0, 24.0, 30.0), (37.0, 28.0, 20.0)])
def test_low_slopes_are_reached_and_match_the_bvp(case3, top, steady_solution):
    """Two of the paper's DEM angles with dense tops, where the relaxation used to jam or
    stall: the flowing state on the DEM path (found directly or by stepping in theta) is the
    BVP's, within the steady-vs-BVP tolerances at the N of that test (400), with either
    reading of (3.12).  The mean-free-path top is dense there (nu_h > 0.4); the fixed load
    keeps it looser (nu_h 0.47 and 0.25)."""
    from ekt_transient import solve_steady
    from ekt_transient.bvp import solve_bvp_case
    case = paper_case(*case3).with_model(top=top)
    r = steady_solution(*case3, 400) if top == "fixed_load" else solve_steady(case, cells=400)
    assert r.regime == "bed" and r.u_top > 0.5
    if top == "mean_free_path":
        assert r.dense_top and r.nu_h > 0.4 and r.u_top > 1.0
    b = solve_bvp_case(case, guess=r)
    d = differences(r, b)
    for key, limit in LIMITS.items():
        assert d[key] <= limit, (key, d[key], limit)


def test_at_rest_below_the_end_of_the_flowing_branch(tmp_path, ekt):
    out = tmp_path / "rest.npz"
    proc = ekt("steady", "--M", 25, "--theta", 20, "--W", 30, "--cells", 100, "-o", out,
               "--quiet")
    assert proc.returncode == 0, proc.stderr
    assert "at rest: the flowing branch for M = 25, W = 30 ends at theta = " in proc.stdout
    r = read_result(out)
    assert r.regime == "rest" and not r.dense_top
    # the fixed-load branch ends at 23.06 deg here (docs/stopping.md: 22.4-25.3 deg over W)
    assert 22.5 < r.theta_stop < 24.0 and r.theta_stop == r.stats["theta_stop"]
    # the static pile: no motion, no agitation, hydrostatic, nu from the elastic law
    assert np.all(r.u == 0.0) and np.all(r.T == 0.0)
    th = math.radians(20.0)
    np.testing.assert_allclose(r.p, math.cos(th) * (25.0 - r.m), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(r.nu, 0.587 + r.p / (0.0006 * 2.94e6), rtol=1e-12)
    assert np.trapezoid(r.nu, r.z) == pytest.approx(25.0, rel=1e-6)
    # ... and just above theta_stop the flow is there
    flowing = solve_steady(paper_case(25.0, r.theta_stop + 0.5, 30.0), cells=100)
    # (the fixed load there: u_top 0.57, flux 1.44 at N = 100; the mean-free-path top, whose
    # branch ends at 22.0 deg, flowed faster just above its end)
    assert flowing.regime == "bed" and flowing.u_top > 0.3 and flowing.flux > 1.0
    # a flowing state by the direct route has no stopping angle; on the fast arm near its
    # end it carries that arm's, the same number as the pile's (one per (M, W, grid))
    assert math.isnan(flowing.theta_stop) or flowing.theta_stop == r.theta_stop


@pytest.mark.slow
def test_flowing_layer_above_a_bed_does_not_depend_on_M(steady_solution):
    shallow, deep = steady_solution(25.0, 30.0, 30.0, 400), steady_solution(60.0, 30.0, 30.0, 400)
    assert deep.delta > shallow.delta + 50
    for f in (lambda r: r.flux, lambda r: r.u_top, lambda r: r.h - r.delta):
        assert f(deep) == pytest.approx(f(shallow), rel=5e-3)


def test_branch_in_M_adds_bed_and_keeps_the_flowing_layer():
    """Arclength continuation in M at fixed (theta, W): the extra hold-up goes into the bed (delta
    grows by about dM / nu_bed) and the flowing layer stays the same (the flux)."""
    from ekt_transient.branch import trace
    result = trace(paper_case(25.0, 30.0, 30.0), "M", 25.0, 35.0, cells=60, stability=False)
    assert "reached the end" in result.stopped
    M, delta, flux = result.column("M"), result.column("delta"), result.column("flux")
    assert M[-1] == pytest.approx(35.0)
    assert np.all(np.isfinite(delta))
    assert (delta[-1] - delta[0]) == pytest.approx(10.0 / 0.6, rel=0.15)
    assert np.max(np.abs(flux / flux[0] - 1)) < 0.02


def test_stability_is_computed_about_the_steady_state_itself():
    """The physical-time linearisation behind `stable` is taken about the steady state
    (T_h is an unknown of both problems: the steady one is carried over): there the
    physical-time right-hand side vanishes, and the dilute-top flow at 30 deg is stable."""
    from ekt_transient.branch import rightmost_eigenvalue
    from ekt_transient.dynamics import PhysicalTimeProblem
    from ekt_transient.steady import SteadyProblem
    for theta in (30.0, 24.0):          # 24: a dense top, above the branch end (23.06)
        case = paper_case(25.0, theta, 30.0)
        r = solve_steady(case, cells=60)
        problem = SteadyProblem(case, direct_column(case, 60), temperature_lag=100.0)
        x = SteadyProblem.state_from_profile(r)
        tp = PhysicalTimeProblem(case, problem.column)
        f = tp.rhs(tp.from_profile(r))     # T_h is the steady state's (an unknown of both)
        assert np.max(np.abs(f)) < 1e-5, theta            # an equilibrium of physical time
        lam = rightmost_eigenvalue(case, problem, x)
        assert math.isfinite(lam)
        if theta == 30.0:
            assert lam < 0.0
