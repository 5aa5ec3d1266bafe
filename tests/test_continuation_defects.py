"""Defects of the continuation and the BVP's error path: a singular bordered system, a
fold at a kink of the discrete equations, an overflowing BVP seed."""
from __future__ import annotations

from ekt_transient import paper_case
from ekt_transient.branch import trace


def test_a_badly_scaled_bordered_system_does_not_end_the_trace():
    """The deep cold bed of (60, 30 deg, 30) with the mean-free-path top: the bordered
    matrix's entries span 1e-30 (scipy's LU called it "exactly singular" at the fifth
    point, and the trace oscillated between 30 and 29.96 deg before that).  Equilibrated,
    the trace goes down the branch."""
    case = paper_case(60, 30, 30).with_model(top="mean_free_path")
    branch = trace(case, "theta", 30.0, 10.0, cells=200, stability=False, max_points=8)
    thetas = branch.values
    assert len(thetas) == 8 and thetas[-1] < 28.0, thetas
    assert all(b < a for a, b in zip(thetas[:-1], thetas[1:])), thetas
