"""Physical-time mode: time-accurate BDF2, exact mass conservation, and relaxation from a
flowing start to the steady state of the steady mode."""
import math

import numba
import numpy as np
import pytest

from ekt_transient import paper_case, solve_steady
from ekt_transient.banded import BandedLinearAlgebra
from ekt_transient.bdf2 import BDF2, BDF2State, TimeOptions
from ekt_transient.dynamics import PhysicalTimeProblem
from ekt_transient.pseudotime import ConvergenceError


def run_physical(case, t_end, cells=None, start=None, options=None):
    """BDF2 (the stepper alone, no output cadence) from the loose packing or ``start`` to
    ``t_end``: (final Profile, problem, final state)."""
    problem = PhysicalTimeProblem.for_case(case, cells)
    y0 = problem.loose_packing() if start is None else problem.from_profile(start)
    state = BDF2.start(problem, y0, 0.0, options).advance_to(t_end)
    return problem.to_result(state.y, state.t, state.stats, label=case.name), problem, state.y


class StiffLinear(BandedLinearAlgebra):
    """y' = A (y - g(t)) with t carried as a variable: stiff, known solution."""
    bands = (1, 1)
    mass = np.ones(2)

    def __init__(self, lam=-50.0):
        self.lam = lam

    def rhs(self, y):
        # y = [t, x]: t' = 1, x' = lam (x - cos t) - sin t  =>  x = cos t is a solution
        t, x = y
        return np.array([1.0, self.lam * (x - math.cos(t)) - math.sin(t)])

    def rhs_and_jacobian(self, y):
        t, x = y
        ab = np.zeros((3, 2))
        ab[1, 0] = 0.0                                 # d t'/dt
        ab[1, 1] = self.lam                            # d x'/dx
        ab[2, 0] = self.lam * math.sin(t) - math.cos(t)  # d x'/dt (lower band)
        return self.rhs(y), ab

    def set_time(self, t):
        pass

    def error_weights(self, y, rtol):
        return 1.0 / (1e-12 + rtol * np.abs(y))

    def admissible(self, y):
        return True

    def describe(self, row):
        return ("t", "x")[row], 0


class StiffLinearDAE(StiffLinear):
    """The same with the forcing as an algebraic unknown: y = [t, x, g], t' = 1,
    x' = lam (x - g) - sin t, 0 = g - cos t (a DAE of index 1, solution x = g = cos t)."""
    bands = (2, 1)
    mass = np.array([1.0, 1.0, 0.0])

    def rhs(self, y):
        t, x, g = y
        return np.array([1.0, self.lam * (x - g) - math.sin(t), g - math.cos(t)])

    def rhs_and_jacobian(self, y):
        t, x, g = y
        J = np.array([[0.0, 0.0, 0.0], [-math.cos(t), self.lam, -self.lam],
                      [math.sin(t), 0.0, 1.0]])
        ab = np.zeros((4, 3))
        for j in range(3):
            for i in range(max(0, j - 1), min(3, j + 3)):
                ab[1 + i - j, j] = J[i, j]
        return self.rhs(y), ab

    def describe(self, row):
        return ("t", "x", "g")[row], 0


def test_bdf2_solves_an_index_1_dae_at_second_order():
    """Rows of zero mass are algebraic: the algebraic unknown follows its constraint to
    the Newton tolerance and the differential one converges at second order."""
    out = []
    for rtol in (1e-3, 1e-4, 1e-5, 1e-6):
        y0 = np.array([0.0, 1.0, 1.0])
        end = BDF2.start(StiffLinearDAE(-1.0), y0, 0.0, TimeOptions(
            rtol=rtol, atol=1e-12, dt0=1e-3, newton_tol=1e-8)).advance_to(3.0)
        y, t, st = end.y, end.t, end.stats
        assert t == pytest.approx(3.0)
        assert abs(y[2] - math.cos(3.0)) < 1e-7      # newton_tol 1e-8, relative
        out.append((abs(y[1] - math.cos(3.0)), st.steps))
    errors, steps = np.array(out).T
    assert np.all(np.diff(errors) < 0)
    slope = np.polyfit(np.log(steps), np.log(errors), 1)[0]
    assert -2.6 < slope < -1.6, (slope, steps, errors)


def run_linear(lam, rtol):
    end = BDF2.start(StiffLinear(lam), np.array([0.0, 1.0]), 0.0,
                     TimeOptions(rtol=rtol, atol=1e-12, dt0=1e-3)).advance_to(3.0)
    assert end.t == pytest.approx(3.0)
    return abs(end.y[1] - math.cos(3.0)), end.stats.steps


def test_bdf2_is_second_order_under_error_control():
    runs = [run_linear(-1.0, rtol) for rtol in (1e-3, 1e-4, 1e-5, 1e-6)]
    errors, steps = np.array(runs).T
    assert np.all(np.diff(errors) < 0)
    slope = np.polyfit(np.log(steps), np.log(errors), 1)[0]
    assert -2.6 < slope < -1.6, (slope, steps, errors)


def test_a_stepper_resumed_from_its_written_state_takes_the_same_steps():
    """advance_to stops on the time asked for; a stepper built on the state written out
    there (BDF2State.to_arrays / from_arrays, what a checkpoint holds) takes the steps of
    the uninterrupted stepper, bit for bit, and carries its counters on."""
    options = TimeOptions(rtol=1e-5, atol=1e-12, dt0=1e-3)
    problem = StiffLinearDAE(-1.0)
    y0 = np.array([0.0, 1.0, 1.0])
    whole = BDF2.start(problem, y0, 0.0, options)
    stops = (0.7, 1.9, 3.0)
    for stop in stops:
        assert whole.advance_to(stop).t == pytest.approx(stop, rel=1e-13, abs=0)
    first = BDF2.start(problem, y0, 0.0, options)
    first.advance_to(0.7)
    written = first.state.to_arrays()
    assert set(written) >= {"t", "dt", "y", "y_prev", "dt_prev", "ydot", "err_prev"}
    resumed = BDF2(problem, BDF2State.from_arrays(written), options)
    assert resumed.stats.steps == first.stats.steps > 0
    for stop in stops[1:]:
        resumed.advance_to(stop)
    np.testing.assert_array_equal(resumed.y, whole.y)
    assert resumed.state.dt == whole.state.dt and resumed.state.err_prev == whole.state.err_prev
    for name in ("steps", "rejected", "newton_iterations", "jacobians", "factorizations"):
        assert getattr(resumed.stats, name) == getattr(whole.stats, name), name
    # a fresh state written out (no previous step yet) reads back as one
    fresh = BDF2State.from_arrays(BDF2.start(problem, y0).state.to_arrays())
    assert fresh.y_prev is None and fresh.dt_prev is None and fresh.err_prev is None


def test_bdf2_takes_stiffness_in_its_stride():
    # lambda = -1e4: an explicit method would need dt < 2e-4, i.e. > 15000 steps
    for rtol in (1e-3, 1e-5):
        error, steps = run_linear(-1e4, rtol)
        assert error < rtol and steps < 300


@pytest.mark.slow
def test_flowing_start_relaxes_to_the_steady_state():
    N = 200
    case = paper_case(25.0, 30.0, 30.0)
    target = solve_steady(case, cells=N)
    start = solve_steady(paper_case(25.0, 32.0, 30.0), cells=N)   # a faster flow
    result, problem, _ = run_physical(case, 5000.0, cells=N, start=start)
    assert result.stats["mass"] == pytest.approx(case.M, rel=1e-12)
    for key in ("h",):
        assert getattr(result, key) == pytest.approx(getattr(target, key), rel=1e-3)
    assert result.u[-1] == pytest.approx(target.u[-1], rel=1e-3)
    assert result.s[0] == pytest.approx(target.s[0], rel=1e-2)
    flux = lambda r: np.trapezoid(r.nu * r.u, r.z)
    assert flux(result) == pytest.approx(flux(target), rel=2e-3)
    # the interface may settle one cell away (docs/model.md): within about 1 diameter
    assert abs(result.delta - target.delta) < 1.0
    z = np.linspace(0, min(result.h, target.h), 500)
    for key in ("p", "s"):
        a, b = np.interp(z, result.z, getattr(result, key)), np.interp(z, target.z, getattr(target, key))
        assert np.max(np.abs(a - b)) < 5e-3 * getattr(target, key)[0]
    # and the start really was different
    assert abs(start.u[-1] - target.u[-1]) > 0.05 * target.u[-1]


@pytest.mark.parametrize("M,theta,W", [(25.0, 30.0, 30.0), (25.0, 25.0, 30.0), (37.0, 35.0, 20.0)])
def test_steady_state_is_a_fixed_point_of_the_unsteady_balances(M, theta, W):
    case = paper_case(M, theta, W)
    target = solve_steady(case, cells=100)
    result, _, _ = run_physical(case, 100.0, cells=100, start=target)
    assert result.u[-1] == pytest.approx(target.u[-1], rel=1e-6)
    assert np.max(np.abs(result.u - target.u)) < 1e-6 * target.u[-1]
    # T is integrated to 1e-3 relative per step (ln T error control)
    assert np.max(np.abs(np.log(result.T[1:-1] / target.T[1:-1]))) < 1e-2
    assert result.delta == pytest.approx(target.delta, abs=1e-6)
    assert result.h == pytest.approx(target.h, rel=1e-8)


@pytest.mark.slow
def test_mass_is_conserved_to_round_off_in_physical_time(tmp_path, ekt):
    from conftest import RUNS
    out = tmp_path / "h.npz"
    proc = ekt("run", RUNS / "paper_M25_theta30_W30.toml", "--cells", 60, "--t-end", 2,
               "--snapshots", 6, "-o", out, "--quiet")
    assert proc.returncode == 0, proc.stderr
    with np.load(out) as h:
        assert h["t"].shape == (6,) and h["nu"].shape == (6, 60)
        assert np.max(np.abs(h["mass"] - 25.0)) / 25.0 < 1e-12
        assert np.all(np.isfinite(h["z"])) and np.all(h["T"] > 0)
        # the loose packing was released at rest and started to move
        assert h["flux"][0] == 0.0 and h["flux"][-1] > 1.0


def test_step_failure_reports_time_and_cell():
    case = paper_case(25.0, 30.0, 30.0)
    with pytest.raises(ConvergenceError, match=r"at t = .*worst .* at cell \d+"):
        run_physical(case, 1.0, cells=20, options=TimeOptions(dt0=1.0, max_cuts=1, max_newton=1))


def test_a_far_newton_iterate_gives_numbers_not_an_exception():
    """Two adjacent cells at T ~ 1e-167 (a Newton iterate of a DEM run at (37, 28, 20) went
    there): T[a] * T[b] underflowed to 0 in the face temperature and the kernel raised
    ZeroDivisionError out of the corrector.  Now f and J are finite there, and a division
    by zero in a kernel gives inf as in numpy (the step is then cut), never an exception."""
    from ekt_transient import closures
    from ekt_transient.column import PHYSICAL
    from ekt_transient.dynamics import PhysicalTimeProblem

    problem = PhysicalTimeProblem.for_case(paper_case(37.0, 28.0, 20.0), 40)
    y = problem.loose_packing()
    PHYSICAL.view(y, "ln_T")[10:20] = -384.0
    f = problem.rhs(y)
    f2, ab = problem.rhs_and_jacobian(y)
    assert np.all(np.isfinite(f)) and np.array_equal(f, f2)
    assert np.all(np.isfinite(ab))
    # the closures' own compiled code divides as numpy does, whatever the caller's options
    compiled = numba.njit(lambda T: closures.singular_G(T, 1e5, 1.0))
    assert compiled(0.0) == math.inf


@pytest.mark.slow
def test_dem_protocol_at_a_low_slope_and_wide_walls_does_not_stall():
    """(50, 24 deg, 50) with the Newton tolerance at 1e-8 took 52 000 steps, a fifth of
    them rejected: at that tolerance the chord iteration's contraction could not reach it
    in max_newton iterations, Newton failed and dt was cut by 4, over and over.  At the
    default (0.1 of the error tolerance, CVODE's) it takes ~7 600 steps; the end state is
    the steady state of the steady solver."""
    from ekt_transient.controller import dem_protocol

    case = paper_case(50.0, 24.0, 50.0)
    result, _, _ = run_physical(dem_protocol(case), 3000.0, cells=200)
    st = result.stats
    assert st["t"] == pytest.approx(3000.0)
    assert st["steps"] < 15000 and st["rejected_steps"] < 0.15 * st["steps"], st
    steady = solve_steady(case, cells=200)
    assert result.delta == pytest.approx(steady.delta, abs=0.01)
    assert result.flux == pytest.approx(steady.flux, rel=1e-4)
