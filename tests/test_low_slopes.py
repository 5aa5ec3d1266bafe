"""Low slopes (docs/low_slopes.md): the top condition has one root (T continuous at h),
every mode gives the same answer to "does it flow?", physical time brings a flow below
theta_stop to rest by a stated criterion (the fixed load, the default), or ends with "no
state" (the mean-free-path top, which has no state of rest).

Cases at (M, W) = (25, 30), where the mean-free-path branch ends near 22 deg and the
fixed-load top's near 23.1-23.8 deg (N = 100-200)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from ekt_transient import kernels, paper_case, solve_steady
from ekt_transient.branch import stability
from ekt_transient.controller import RestCriterion, run_history
from ekt_transient.io import REGIME_CODES
from ekt_transient.steady import SteadyProblem

N = 100


def top_jump(history) -> float:
    """T of the top cell over that of the cell below, in the last snapshot (the hot
    artefact had a jump of ~1860 between the top point and the top cell)."""
    T = np.asarray(history.profiles["T"][-1])
    return float(T[-1] / T[-2])


def test_the_top_temperature_is_the_extrapolation_of_the_cells():
    """The top condition (kernels.top_extrapolation): T_h from ln T of the two top cells,
    exact for ln T linear in z; it has one root, so no state with a jump at the top."""
    dm = np.full(8, 0.5)
    nu = np.full(8, 0.4)
    z = np.cumsum(dm / nu) - 0.5 * dm / nu
    h = float(np.sum(dm / nu))
    T = np.exp(0.3 - 0.2 * z)
    lnT1, lnT2, dz1, dz2 = kernels.top_cells(nu, T, dm)
    assert kernels.top_extrapolation(lnT1, lnT2, dz1, dz2) == pytest.approx(0.3 - 0.2 * h,
                                                                            rel=1e-12)


def test_below_theta_stop_the_mean_free_path_top_ends_with_no_state(tmp_path, ekt):
    """(25, 20 deg, 30) from the DEM preparation with the mean-free-path top: the flow slows
    until nu_h reaches nu_c, where (3.12)-(3.14) have no state to go on to.  Every mode says
    "no state" in the same words: ekt steady (with the branch end's theta) and ekt run,
    which stops there (controller.NoStateCriterion) within a few thousand steps, writes its
    history and last state, exits 0 like ekt steady, and keeps T continuous at the top
    (before the top condition had a second root, T_h ~ 1860 T_N, on which the flow crept
    for ever)."""
    from ekt_transient.controller import NO_STATE_GAP
    case = paper_case(25, 20, 30).with_model(top="mean_free_path")
    history = run_history(case, 3000.0, snapshots=10, cells=N, protocol="dem")
    final = history.final
    assert final.regime == "no state" and math.isfinite(history.t_no_state)
    assert final.nu_h > case.material.critical_volume_fraction - NO_STATE_GAP
    assert final.steps < 20000 and history.t[-1] < 3000.0
    assert top_jump(history) < 1.01
    assert final.summary().startswith("no state: at t = ")
    assert 21.5 < final.theta_stop < 22.5            # what ekt steady says of this case
    steady = ekt("steady", "--M", "25", "--theta", "20", "--W", "30", "--cells", "50",
                 "--model", "top=mean_free_path", "-o", tmp_path / "s.npz", "--quiet")
    proc = ekt("run", "--M", "25", "--theta", "20", "--W", "30", "--cells", "50",
               "--model", "top=mean_free_path", "--protocol", "dem", "--t-end", "3000",
               "-o", tmp_path / "h.npz", "--quiet")
    assert proc.returncode == steady.returncode == 0, proc.stderr
    assert "no state: " in proc.stdout and "no state: " in steady.stdout
    assert "fixed_load" in proc.stdout and "fixed_load" in steady.stdout
    data = np.load(tmp_path / "h.npz")
    assert data["regime"][-1] == REGIME_CODES["no state"] and math.isfinite(float(data["t_no_state"]))
    assert math.isnan(float(data["t_stop"])) and str(data["failure"]) == ""


@pytest.mark.slow
def test_a_fixed_load_flow_below_theta_stop_comes_to_rest():
    """(25, 22 deg, 30) with the fixed-load top: ekt steady says "rest", and physical time
    from the DEM preparation decelerates to the pile and stops by the rest criterion,
    with a kinetic energy that falls to the threshold; the final state is the rest state."""
    case = paper_case(25, 22, 30).with_model(top="fixed_load")
    steady = solve_steady(case, cells=N)
    assert steady.regime == "rest"
    history = run_history(case, 3000.0, snapshots=30, cells=N, protocol="dem")
    t_stop = history.t_stop
    assert 50.0 < t_stop < 3000.0
    final = history.final
    assert final.regime == "rest" and final.stats["t_stop"] == t_stop
    assert "came to rest at t_stop" in final.summary()
    kinetic = np.asarray(history.diagnostics["kinetic"]) / case.M
    assert kinetic[-1] < RestCriterion().kinetic
    late = kinetic[np.asarray(history.t) > 0.5 * t_stop]
    assert np.all(np.diff(late) < 0.0)
    nu = np.asarray(history.profiles["nu"][-1])
    assert np.all(nu[1:-1] >= case.material.critical_volume_fraction)


@pytest.mark.slow
@pytest.mark.parametrize("theta,top", [(23.0, "mean_free_path"), (24.0, "mean_free_path"),
                                       (24.0, "fixed_load"), (26.0, "fixed_load")])
def test_every_mode_gives_the_same_flowing_state_and_it_is_stable(theta, top):
    """Above theta_stop the DEM-protocol run ends at the steady state of ekt steady (flux
    within 1 %, delta within one grain), and the branch's linearisation of that state (the
    system ekt run integrates) calls it stable: an attractor is labelled stable."""
    case = paper_case(25, theta, 30).with_model(top=top)
    steady = solve_steady(case, cells=N)
    assert steady.regime == "bed"
    final = run_history(case, 3000.0, snapshots=5, cells=N, protocol="dem").final
    assert final.regime == "bed"
    assert abs(final.flux / steady.flux - 1.0) < 0.01
    assert abs(final.delta - steady.delta) < 1.0
    problem = SteadyProblem.for_case(case, N)
    lam, note = stability(case, problem, SteadyProblem.state_from_profile(steady))
    assert note == "" and lam < 0.0, (lam, note)


# ------------------------------------------------------------------ the tilting table
@pytest.mark.parametrize("flags,fragment", [
    (["--ramp", "30:18"], "must be FROM:TO:RATE"),
    (["--ramp", "30:18:0"], "--ramp rate = 0 is outside (0, inf)"),
    (["--ramp", "30:95:0.1"], "is outside (0, 90)"),
    (["--schedule", "0:30,10"], "must be t:theta"),
    (["--schedule", "0:30,0:20"], "must be after"),
    (["--ramp", "30:18:0.1", "--protocol", "dem"], "--protocol dem sets its own slope schedule"),
    (["--ramp", "30:18:0.1", "--theta", "25"], "--theta and --ramp/--schedule both set the slope"),
])
def test_bad_slope_schedules_are_refused(tmp_path, ekt, flags, fragment):
    proc = ekt("run", "--M", "25", "--W", "30", "--cells", "30", *flags, "-o", tmp_path / "h.npz")
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.count("\n") == 1 and fragment in proc.stderr, proc.stderr
    assert not (tmp_path / "h.npz").exists()


def test_output_times_follow_the_schedule():
    from ekt_transient.history import output_times

    times = output_times(1200.0, 5, corners=[0.0, 100.0, 1100.0])
    assert {0.0, 100.0, 1100.0, 1200.0} <= set(times) and len(times) == 7
    log = output_times(1000.0, 6, log=True)
    assert log[0] == 0.0 and log[1] == pytest.approx(0.1) and log[-1] == 1000.0
    assert np.allclose(np.diff(np.log(log[1:])), math.log(10.0))


@pytest.mark.slow
def test_a_slow_lowering_ramp_stops_near_the_end_of_the_steady_branch(tmp_path, ekt):
    """The tilting table: from the 30 deg steady state, lowered at 0.003 deg per time unit,
    the fixed-load flow comes to rest a little below theta_stop of the steady branch (the
    flow lags the slope), and the history says when and at what slope; every snapshot
    carries its regime, and the schedule's corner is one of them."""
    steady = tmp_path / "s30.npz"
    assert ekt("steady", "--M", "25", "--theta", "30", "--W", "30", "--cells", str(N),
               "--model", "top=fixed_load", "-o", steady).returncode == 0
    out = tmp_path / "ramp.npz"
    proc = ekt("run", "--M", "25", "--W", "30", "--cells", str(N), "--model", "top=fixed_load",
               "--start", steady, "--ramp", "30:18:0.003", "--snapshots", "20", "-o", out)
    assert proc.returncode == 0, proc.stderr
    assert "came to rest at t_stop" in proc.stdout
    data = np.load(out)
    t_stop, theta_stop = float(data["t_stop"]), float(data["theta_stop"])
    branch_end = solve_steady(paper_case(25, 21, 30, cells=N).with_model(top="fixed_load")
                              ).stats["theta_stop"]
    assert branch_end - 1.0 < theta_stop < branch_end
    assert theta_stop == pytest.approx(30.0 - 0.003 * t_stop, abs=1e-9)
    regime = data["regime"]
    assert regime[0] == 1.0 and regime[-1] == 2.0
    assert np.all(np.diff(data["theta_deg"]) <= 0.0)


# ------------------------------------------------------------------ validity numbers
def test_states_outside_the_range_of_the_top_condition_say_so():
    """The validity numbers (io.TOP_BOUNDS): the mean-free-path top at 23 deg carries
    several times the weight and says so on its summary line, in its headline record and
    in the tables; the fixed load (the default) at 24 and 30 deg does not."""
    from ekt_transient.io import TOP_BOUNDS

    dense = solve_steady(paper_case(25, 23, 30).with_model(top="mean_free_path"), cells=N)
    assert dense.top_load > TOP_BOUNDS["top_load"] and dense.outside_top_range
    assert "outside the range of the top condition (3.12)-(3.14): p_h = " in dense.summary()
    head = dense.headline()
    assert head["outside_top_range"] is True and head["top_load"] == dense.top_load
    assert abs(dense.top_jump - 1.0) < 0.05          # T continuous at h
    for case in (paper_case(25, 30, 30), paper_case(25, 24, 30)):
        r = solve_steady(case, cells=N)
        assert r.regime == "bed" and not r.outside_top_range, r.summary()
        assert r.top_load < TOP_BOUNDS["top_load"] and r.top_supply < 1.0


@pytest.mark.slow
def test_the_fixed_load_branch_ends_past_the_stop_where_docs_stopping_says():
    """docs/stopping.md, "Past the stop", quotes this run: at (M, W) = (25, 30) and N = 100
    the fixed-load branch traced down from 30 deg reaches 23.03 deg and ends, back up, at
    23.97 deg with h - delta = 3.8 (the command ``ekt branch --M 25 --W 30 --theta-from 30
    --theta-to 18 --cells 100 --model top=fixed_load --no-stability``)."""
    from ekt_transient.branch import trace
    branch = trace(paper_case(25.0, 30.0, 30.0).with_model(top="fixed_load"), "theta", 30.0,
                   18.0, cells=100, stability=False)
    theta = branch.column("theta_deg")
    last = branch.points[-1]
    assert round(float(theta.min()), 2) == 23.03
    assert round(float(last["theta_deg"]), 2) == 23.97
    assert round(float(last["h"] - last["delta"]), 1) == 3.8
