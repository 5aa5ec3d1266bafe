"""The branch's stability labels against what physical time does: the linearisation is
that of the system ``ekt run`` integrates, so a state labelled stable attracts a perturbed
start and a state labelled unstable repels it.

The mean-free-path branch of (25, theta, 30) on 60 cells, traced from 26 deg down past its
fold near 22 deg, where the states turn unstable (rightmost eigenvalues of 0.03-7).  (The
default top's branch, with its creeping arm past a fold at a kink, is checked the same way
in tests/test_continuation_defects.py.)"""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from ekt_transient import paper_case
from ekt_transient.branch import TraceOptions, trace
from ekt_transient.controller import RunFailed, run_history

N = 60
CASE = paper_case(25, 26, 30).with_model(top="mean_free_path")


@pytest.fixture(scope="module")
def branch():
    return trace(CASE.with_control(theta=26.0), "theta", 26.0, 21.9, cells=N,
                 options=TraceOptions(profiles=True))


def distance_after(profile, t_end: float) -> float:
    """Relative distance in u of physical time from ``profile`` perturbed by 1e-6 (u scaled
    by 1 + 1e-6, the state otherwise the steady one) after ``t_end``: at the last state
    reached, if the run ends early."""
    start = replace(profile, u=profile.u * (1.0 + 1e-6))
    case = CASE.with_control(theta=float(profile.theta_deg))
    try:
        final = run_history(case, t_end, snapshots=3, cells=N, start=start).final
    except RunFailed as exc:
        final = exc.history.final
    return float(np.max(np.abs(final.u - profile.u)) / np.max(np.abs(profile.u)))


@pytest.mark.slow
def test_unstable_states_move_away_and_stable_ones_stay(branch):
    lam = branch.column("rightmost_eigenvalue")
    unstable = [i for i in range(len(lam)) if lam[i] > 0.1]
    stable = [i for i in range(len(lam)) if lam[i] < -0.05]
    assert unstable and stable, lam
    k = max(unstable, key=lambda i: lam[i])
    moved = distance_after(branch.profiles[k], 12.0 / lam[k])
    j = stable[0]
    stayed = distance_after(branch.profiles[j], 12.0 / abs(lam[j]))
    # (the start is the steady solver's state, within its tolerance of the physical-time
    # equilibrium: a stable state relaxes by that much, an unstable one leaves)
    assert moved > 1e-2 and stayed < 1e-3 and moved > 100.0 * stayed, (
        branch.points[k]["theta_deg"], lam[k], moved, branch.points[j]["theta_deg"], lam[j],
        stayed)
