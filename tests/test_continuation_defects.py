"""Defects of the continuation and the BVP's error path: a singular bordered system, a
fold at a kink of the discrete equations, an overflowing BVP seed."""
from __future__ import annotations

import math

import pytest

from ekt_transient import paper_case
from ekt_transient.branch import TraceOptions, trace


def test_a_badly_scaled_bordered_system_does_not_end_the_trace():
    """The deep cold bed of (60, 30 deg, 30) with the mean-free-path top: the bordered
    matrix's entries span 1e-30 (scipy's LU called it "exactly singular" at the fifth
    point, and the trace oscillated between 30 and 29.96 deg before that).  Equilibrated,
    the trace goes down the branch."""
    case = paper_case(60, 30, 30).with_model(top="mean_free_path")
    branch = trace(case, "theta", 30.0, 10.0, cells=200, stability=False,
                   options=TraceOptions(max_points=8))
    thetas = branch.values
    assert len(thetas) == 8 and thetas[-1] < 28.0, thetas
    assert all(b < a for a, b in zip(thetas[:-1], thetas[1:])), thetas


def test_every_turn_in_theta_is_a_fold():
    """(25, theta, 30) with the default top on 100 cells: the fast branch turns at 23.04
    deg onto a creeping arm at a kink of the discrete equations (the tangent jumps, dtheta/ds
    never passes 0): the trace said "no fold".  The turn is a fold, with the flux there and
    both arms."""
    branch = trace(paper_case(25, 26, 30), "theta", 26.0, 18.0, cells=100, stability=False,
                   options=TraceOptions(max_points=40))
    assert branch.folds, branch.summary()
    first = branch.fold_details[0]
    assert first["kind"] == "fold" and abs(first["value"] - 23.04) < 0.05, first
    assert first["value"] == min(branch.values)
    assert first["flux"] < 0.5 and len(first["arms"]) == 2
    assert "fold at theta_deg = 23.0" in branch.summary()
    assert branch.metadata()["folds"] == branch.folds


def mean_free_path(theta):
    return paper_case(25, theta, 30).with_model(top="mean_free_path")


@pytest.mark.slow
def test_steady_and_sweep_give_the_same_state_near_the_end_of_the_branch():
    """(25, 22 deg, 30), mean-free-path top, N = 200: two stable discrete steady states
    (flux 2.44 and 2.19).  The sweep (relaxed from 23 deg) gave 2.444 and ekt steady (from
    the loose packing) 2.1988.  Both now give the state on the fast arm, and say the other
    exists."""
    from ekt_transient import solve_steady
    from ekt_transient.case import dump_toml
    from ekt_transient.sweep import Line, solve_line
    steady = solve_steady(mean_free_path(22.0), cells=200)
    rows = solve_line(dump_toml(mean_free_path(22.0)), Line(25.0, 30.0, (23.0, 22.0)), 200)
    swept = next(r for r in rows if r["theta_deg"] == 22.0)
    assert swept["flux"] == pytest.approx(steady.flux, rel=1e-6), (swept["flux"], steady.flux)
    assert steady.stats["arm"] == "fast" and "fast arm" in steady.route
    assert math.isfinite(steady.stats["other_flux"])
    assert abs(steady.stats["other_flux"] - steady.flux) > 0.1
    assert "another steady state here: flux" in swept["route"]


@pytest.mark.slow
def test_theta_stop_is_one_number_whatever_the_slope():
    """theta_stop of (25, theta, 30), mean-free-path top, N = 200, asked at 21, 20 and 1
    deg: 22.00, 22.01 and 21.97 when it came from stepping down from theta + 3 on the
    coarsest grid; now the first fold of the fast arm on the grid asked for, one number."""
    from ekt_transient import solve_steady
    stops = [solve_steady(mean_free_path(theta), cells=200).stats["theta_stop"]
             for theta in (21.0, 20.0, 1.0)]
    assert stops[0] == stops[1] == stops[2], stops
    assert 21.9 < stops[0] < 22.0, stops


@pytest.mark.slow
def test_the_creeping_arm_is_stable_in_physical_time():
    """The creeping arm past the fold of (25, theta, 30) (default top, 100 cells) is
    labelled stable (rightmost eigenvalue ~ -0.3).  Integrated in physical time, its state
    perturbed by +-5 % in u returns to it; halved it comes to rest, tripled it flows on the
    fast arm: at these slopes three stable states (the fast flow, the creeping flow, the
    pile at rest), and the label is right."""
    from dataclasses import replace

    import numpy as np

    from ekt_transient.branch import rightmost_eigenvalue
    from ekt_transient.controller import run_history
    from ekt_transient.steady import SteadyProblem

    branch = trace(paper_case(25, 26, 30), "theta", 26.0, 18.0, cells=100, stability=False,
                   options=TraceOptions(max_points=40, profiles=True))
    fold = branch.fold_details[0]["index"]
    k = fold + 2                                     # on the creeping arm
    profile = branch.profiles[k]
    theta = float(profile.theta_deg)
    case = paper_case(25, theta, 30)
    assert profile.flux < 0.2 and theta > branch.folds[0]
    problem = SteadyProblem.for_case(paper_case(25, 26, 30), 100)   # the branch's column
    problem.set_parameter("theta", theta)
    assert rightmost_eigenvalue(case, problem, SteadyProblem.state_from_profile(profile)) < -0.01

    def final_flux(factor):
        start = replace(profile, u=profile.u * factor)
        history = run_history(case, 100.0, snapshots=3, cells=100, start=start)
        return history.final

    here = final_flux(1.0 + 1e-6)
    assert here.regime == "bed" and abs(here.flux - profile.flux) < 0.05 * profile.flux
    for factor in (1.05, 0.95):
        assert final_flux(factor).flux == pytest.approx(here.flux, rel=1e-3), factor
    assert final_flux(0.5).regime == "rest"
    fast = final_flux(3.0)
    assert fast.flux > 5.0 * profile.flux
    assert np.max(fast.u) > 5.0 * np.max(profile.u)


def test_an_overflowing_bvp_seed_ends_in_one_clear_error():
    """(25, 22 deg, 30) with the mean-free-path top seeded from the steady state of
    another case, (37, 40 deg, 50): the collocation's iterates overflow (math range error),
    which escaped solve_bvp_case as an OverflowError."""
    from ekt_transient import solve_steady
    from ekt_transient.bvp import BVPError, solve_bvp_case
    seed = solve_steady(paper_case(37, 40, 50), cells=100)
    with pytest.raises(BVPError, match="overflowed"):
        solve_bvp_case(mean_free_path(22.0), guess=seed, max_nodes=5000)
