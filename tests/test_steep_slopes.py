"""Steep slopes: where no steady state exists, every mode says so with the same regime
(docs/steady.md, "Steep slopes").  At 70 deg the column's top rises ever faster in physical
time (M/h below 1e-3 and dh/dt growing): ``ekt steady`` and ``ekt run`` both answer
"expanding", exit 0, with the evidence on the summary line; below, at 40 deg, the same
criterion never fires and physical time settles on the steady state."""
import math

import numpy as np
import pytest

from ekt_transient import paper_case
from ekt_transient.controller import ExpansionCriterion, RunOptions, run_history
from ekt_transient.history import read_history
from ekt_transient.io import EXPANDING_DENSITY, read_result


@pytest.mark.slow
def test_steady_and_run_answer_expanding_at_70_degrees(tmp_path, ekt):
    steady = ekt("steady", "--M", 25, "--theta", 70, "--W", 30, "-o", tmp_path / "s.npz", "--quiet")
    assert steady.returncode == 0, steady.stderr
    assert "expanding: no steady state for M = 25, theta = 70 deg, W = 30" in steady.stdout
    result = read_result(tmp_path / "s.npz")
    assert result.regime == "expanding" and result.M / result.h < EXPANDING_DENSITY
    run = ekt("run", "--M", 25, "--theta", 70, "--W", 30, "--cells", 50, "--t-end", 3000,
              "--every", 20, "-o", tmp_path / "h.npz", "--quiet")
    assert run.returncode == 0, run.stderr
    assert "final state: expanding: no steady state" in run.stdout
    history = read_history(tmp_path / "h.npz")
    t_exp = float(history["t_expanding"])
    assert math.isfinite(t_exp) and t_exp == history["t"][-1] < 3000
    h, t = history["h"], history["t"]
    rise = np.diff(h[-3:]) / np.diff(t[-3:])
    assert rise[1] > rise[0] > 0                  # the top rises ever faster
    # over the second half the column's height grows far more than its kinetic energy
    # (the mean velocity levels off: docs/steady.md, "Steep slopes")
    kinetic = history["kinetic"]
    assert kinetic[-1] / kinetic[len(t) // 2] < 2 and h[-1] / h[len(t) // 2] > 3


def test_the_criterion_does_not_fire_on_a_settling_run():
    case = paper_case(25, 40, 30)
    history = run_history(case, 300.0, cells=30, options=RunOptions(every=20.0))
    assert not math.isfinite(history.t_expanding)
    assert history.final.regime in ("bed", "no bed")
    assert not ExpansionCriterion().expanding(history)
