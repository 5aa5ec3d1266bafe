"""Bed formation in time: slope protocols, histories, animation, space-time diagrams,
checkpoint/restart (including a run killed with SIGKILL) and atomic outputs."""
import os
import signal
import subprocess
import sys

import numpy as np
import pytest
from conftest import RUNS
from limits import LIMITS, differences

from ekt_transient import paper_case, solve_steady
from ekt_transient.case import load_case
from ekt_transient.controller import DEM_SNAPSHOTS, Run, RunSettings, dem_protocol
from ekt_transient.history import DIAGNOSTICS, output_times, read_history

CASE30 = RUNS / "paper_M25_theta30_W30.toml"


def tilt(theta_to, t_end=40.0, N=100):
    case = paper_case(25.0, 30.0, 30.0)
    start = solve_steady(case, cells=N)
    run = Run(case.with_schedule([[0.0, 30.0], [5.0, theta_to]]),
              RunSettings(t_end, output_times(t_end, 21)), cells=N)
    history = run.run(run.problem.from_profile(start))
    return np.array(history.t), np.array(history.diagnostics["delta"]), history


def test_bed_grows_when_the_slope_is_lowered_and_erodes_when_raised():
    t, d_low, h_low = tilt(27.0)
    _, d_high, _ = tilt(33.0)
    assert d_low[-1] > d_low[0] + 1.0           # deposition
    assert d_high[-1] < d_high[0] - 1.0         # erosion
    assert np.all(np.diff(d_low[t > 6]) > -0.05) and np.all(np.diff(d_high[t > 6]) < 0.05)
    assert h_low.diagnostics["theta_deg"][0] == pytest.approx(30.0)
    assert h_low.diagnostics["theta_deg"][-1] == pytest.approx(27.0)
    assert np.max(np.abs(np.array(h_low.diagnostics["mass"]) - 25.0)) < 1e-12 * 25


PAPER_FILES = sorted(RUNS.glob("paper_*.toml"))


@pytest.mark.slow
@pytest.mark.parametrize("path", PAPER_FILES, ids=lambda p: p.stem)
def test_dem_protocol_ends_at_the_flowing_steady_state(path):
    """The acceptance run of the histories issue, for each paper case file at its own N:
    the DEM protocol ends at `ekt steady` within the steady-vs-BVP tolerances (all of
    them, the temperatures included)."""
    case = load_case(path)
    target = solve_steady(case)
    t_end = 3000.0
    run = Run(dem_protocol(case), RunSettings(t_end, output_times(t_end, 31)))
    history = run.run()
    y, t, stats = run.final
    final = run.problem.to_result(y, t, stats)
    assert final.converged                              # steady residual below tolerance
    assert history.diagnostics["theta_deg"][-1] == pytest.approx(case.theta_deg)
    assert np.max(np.abs(np.array(history.diagnostics["mass"]) - case.M)) < 1e-12 * case.M
    d = differences(final, target)
    for key, limit in LIMITS.items():
        assert d[key] <= limit, (key, d[key])


@pytest.mark.slow
@pytest.mark.parametrize("path", PAPER_FILES, ids=lambda p: p.stem)
def test_loose_packing_released_at_rest_ends_at_the_flowing_steady_state(path):
    """docs/histories.md: released at rest without the DEM preparation, the column forms a
    bed thicker than the steady one and the flow erodes it back to the state of
    `ekt steady` (the flowing state, not a jammed pile)."""
    case = load_case(path)
    N, t_end = 100, 3000.0
    run = Run(case, RunSettings(t_end, output_times(t_end, 301)), cells=N)
    history = run.run()
    t, delta = np.array(history.t), np.array(history.diagnostics["delta"])
    y, t_final, stats = run.final
    final = run.problem.to_result(y, t_final, stats)
    target = solve_steady(case, cells=N)
    assert final.converged and target.regime == "bed"
    assert np.isfinite(delta[t <= 10.5]).any()             # a bed within the first 10 units
    assert np.nanmax(delta) > final.delta + 0.5             # thicker than in the end: eroded
    assert np.max(np.abs(np.array(history.diagnostics["mass"]) - case.M)) < 1e-12 * case.M
    # a bed reached by erosion may settle one cell above the deposition state `ekt steady`
    # returns (two steady states one cell apart, docs/solver.md), so the profiles near the
    # interface may differ by more than the LIMITS; the interface and the integrated
    # quantities may not
    d = differences(final, target)
    for key in ("delta", "h", "s0", "u_top", "flux"):
        assert d[key] <= LIMITS[key], (key, d[key])


def test_bounded_normal_viscosity_removes_the_slow_consolidation_of_cold_beds():
    """Slowest decay rate of the linearised physical-time system at a steady state: with the shear
    viscosity unbounded in the viscous normal stress a 36-diameter cold bed consolidates
    over ~1e5 time units; bounded (the default) the slowest mode is the flow's own, the
    same for bounds 1e2 and 1e3."""
    from ekt_transient import kernels
    from ekt_transient.dynamics import PhysicalTimeProblem
    case = paper_case(37.0, 35.0, 20.0)
    start = solve_steady(case, cells=60)

    def slowest_rate(bound):
        problem = PhysicalTimeProblem.for_case(case, 60)
        problem.prm[kernels.ETA_N_MAX] = bound
        y = problem.from_profile(start)
        return -np.max(np.linalg.eigvals(problem.linearisation(y)).real)

    assert case.numerics.normal_viscosity_max == 1000.0
    unbounded, default, lower = slowest_rate(1e300), slowest_rate(1e3), slowest_rate(1e2)
    assert unbounded < 1e-4
    assert default > 1e-3
    assert default == pytest.approx(lower, rel=0.05)


@pytest.mark.slow
def test_history_contract_animation_and_spacetime(tmp_path, ekt):
    out = tmp_path / "h.npz"
    proc = ekt("run", CASE30, "--cells", 50, "--protocol", "dem", "--t-end", 30,
               "--snapshots", 100, "-o", out, "--quiet")
    assert proc.returncode == 0, proc.stderr
    h = read_history(out)
    assert h["t"].shape == (100,) and h["z"].shape == (100, 50)
    for key in DIAGNOSTICS:
        assert h[key].shape == (100,), key
    assert np.isnan(h["delta"][5]) and np.isfinite(h["delta"][-1])   # bed-free at 70 deg, then a bed
    assert h["theta_deg"][0] == pytest.approx(70.0) and h["theta_deg"][-1] == pytest.approx(30.0)
    assert np.max(np.abs(h["mass"] - 25.0)) < 1e-12 * 25
    gif = tmp_path / "a.gif"
    proc = ekt("animate", out, "-o", gif)
    assert proc.returncode == 0, proc.stderr
    from PIL import Image
    with Image.open(gif) as im:
        assert im.n_frames >= 100
    png = tmp_path / "st.png"
    assert ekt("spacetime", out, "-o", png).returncode == 0
    assert png.read_bytes()[:4] == b"\x89PNG"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.gif", "h.npz", "st.png"]


@pytest.mark.slow
def test_mp4_without_ffmpeg_is_a_clear_message(tmp_path, ekt, monkeypatch):
    import shutil
    out = tmp_path / "h.npz"
    assert ekt("run", CASE30, "--cells", 20, "--t-end", 0.5, "--snapshots", 3, "-o", out,
               "--quiet").returncode == 0
    have_ffmpeg = shutil.which("ffmpeg") is not None
    try:
        import imageio_ffmpeg
        have_ffmpeg = imageio_ffmpeg is not None
    except ImportError:
        pass
    proc = ekt("animate", out, "-o", tmp_path / "a.mp4")
    if have_ffmpeg:
        assert proc.returncode == 0
    else:
        assert proc.returncode == 2 and "MP4 needs ffmpeg" in proc.stderr
        assert not (tmp_path / "a.mp4").exists()


def run_cli(args, env=None):
    return subprocess.run([sys.executable, "-m", "ekt_transient", *map(str, args)],
                          capture_output=True, text=True, env=env)


@pytest.mark.slow
def test_restart_after_sigkill_reproduces_the_uninterrupted_run(tmp_path):
    """The run kills itself (SIGKILL, no clean-up) right after its 5th checkpoint: a known
    point of the run whatever the machine's speed; the restart must reproduce the
    uninterrupted history."""
    from ekt_transient.controller import KILL_AFTER_CHECKPOINTS
    common = ["--cells", 40, "--t-end", 6, "--snapshots", 13, "--checkpoint-every", 0.5, "--quiet"]
    full = tmp_path / "full.npz"
    proc = run_cli(["run", CASE30, *common, "-o", full])
    assert proc.returncode == 0, proc.stderr
    killed = tmp_path / "killed.npz"
    ckpt = tmp_path / "killed.ckpt.npz"
    proc = run_cli(["run", CASE30, *common, "-o", killed],
                   env=dict(os.environ, **{KILL_AFTER_CHECKPOINTS: "5"}))
    assert proc.returncode == -signal.SIGKILL, (proc.returncode, proc.stderr)
    assert not killed.exists()                      # no half-written history
    with np.load(ckpt) as data:                     # the checkpoint is whole
        assert float(data["t"]) == pytest.approx(2.5)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["full.ckpt.npz", "full.npz", "killed.ckpt.npz"]
    restarted = tmp_path / "restarted.npz"
    proc = run_cli(["run", "--restart", ckpt, "-o", restarted, "--quiet"])
    assert proc.returncode == 0, proc.stderr
    a, b = read_history(full), read_history(restarted)
    assert a["t"].shape == b["t"].shape
    for key in ("t", "z", "nu", "u", "T", "p", "s", "delta", "h", "flux"):
        x, y = np.nan_to_num(a[key]), np.nan_to_num(b[key])
        assert np.max(np.abs(x - y)) <= 1e-10 * max(1.0, np.max(np.abs(x))), key


def test_a_restart_of_a_restart_keeps_every_checkpoint(tmp_path):
    """1500 -> 3000, then 2000 from the first checkpoint (here 15 -> 30 -> 20): each restart
    writes its own checkpoint beside the one it came from and keeps the run's cadence
    (the snapshot spacing t_end / 199 of the DEM protocol's 200 snapshots, not its first
    interval, a corner;
    the checkpoint interval), so the second restart from the first checkpoint works and is
    the first run extended to 20."""
    case = ["--M", "25", "--theta", "30", "--W", "30", "--cells", "20", "--protocol", "dem"]
    first, ckpt = tmp_path / "int.npz", tmp_path / "int.ckpt.npz"
    proc = run_cli(["run", *case, "--t-end", "15", "--checkpoint-every", "4", "-o", first,
                    "--quiet"])
    assert proc.returncode == 0, proc.stderr
    assert "checkpoint " + str(ckpt) in proc.stdout
    proc = run_cli(["run", "--restart", ckpt, "--t-end", "30", "-o", tmp_path / "ext.npz",
                    "--quiet"])
    assert proc.returncode == 0, proc.stderr
    assert str(tmp_path / "int.ckpt.t30.npz") in proc.stdout
    proc = run_cli(["run", "--restart", ckpt, "--t-end", "20", "-o", tmp_path / "t20.npz",
                    "--quiet"])
    assert proc.returncode == 0, proc.stderr
    for name, t in (("int.ckpt.npz", 15.0), ("int.ckpt.t30.npz", 30.0), ("int.ckpt.t20.npz", 20.0)):
        with np.load(tmp_path / name) as data:
            assert float(data["t"]) == float(data["t_end"]) == t, name
            assert float(data["checkpoint_every"]) == 4.0, name
    spacing = 15.0 / (DEM_SNAPSHOTS - 1)
    for name in ("ext.npz", "t20.npz"):
        t = read_history(tmp_path / name)["t"]
        beyond = np.diff(t[t >= 15.0])[:-1]           # the last interval ends at t_end
        np.testing.assert_allclose(beyond, spacing, rtol=1e-9, err_msg=name)
    a, b = read_history(tmp_path / "ext.npz"), read_history(tmp_path / "t20.npz")
    n = len(b["t"]) - 1                    # t = 20 itself is a stop of the second only
    np.testing.assert_array_equal(a["t"][:n], b["t"][:n])
    np.testing.assert_allclose(a["u"][:n], b["u"][:n], rtol=0, atol=1e-10)


def test_restart_refuses_bad_checkpoints(tmp_path, ekt):
    bad = tmp_path / "bad.npz"
    np.savez(bad, x=np.zeros(3))
    proc = ekt("run", "--restart", bad, "-o", tmp_path / "o.npz")
    assert proc.returncode == 2 and "is not an ekt_transient checkpoint" in proc.stderr
    proc = ekt("run", "--restart", tmp_path / "none.npz", "-o", tmp_path / "o.npz")
    assert proc.returncode == 2 and "does not exist" in proc.stderr
    proc = ekt("run", CASE30, "--restart", bad, "-o", tmp_path / "o.npz")
    assert proc.returncode == 2 and "--restart takes the case" in proc.stderr


def test_checkpoint_carries_the_step_control_and_older_ones_still_resume(tmp_path):
    """The PI step control's memory (the last accepted error estimate) is in the
    checkpoint and resumes with it: the resumed run is the uninterrupted one.  A
    checkpoint without it (written before PI control) resumes too, with the elementary
    controller for one step: the same history to the integrator's tolerance."""
    case = paper_case(25.0, 30.0, 30.0)
    times = np.asarray(output_times(3.0, 7))
    ckpt = tmp_path / "c.npz"
    full = Run(case, RunSettings(3.0, times), cells=30).run()
    first = Run(case, RunSettings(1.5, times[times <= 1.5], checkpoint=str(ckpt),
                                  checkpoint_every=1.5), cells=30)
    first.run()
    with np.load(ckpt) as data:
        arrays = dict(data)
    assert np.isfinite(arrays["err_prev"]) and arrays["err_prev"] > 0
    older = tmp_path / "older.npz"
    np.savez(older, **{k: v for k, v in arrays.items() if k != "err_prev"})
    for path, tol in ((ckpt, 1e-10), (older, 1e-3)):
        run = Run.restart(path)
        run.settings.t_end = 3.0
        run.settings.output_times = times
        run.history.times = times
        resumed = run.run()
        for key in ("nu", "u", "T"):
            a = np.asarray(full.profiles[key][-1])
            b = np.asarray(resumed.profiles[key][-1])
            assert np.max(np.abs(a - b)) <= tol * np.max(np.abs(a)), (path.name, key)


def test_run_history_checkpoints_and_restarts_to_the_uninterrupted_run(tmp_path):
    """The Python API of ``ekt run``: run_history(..., checkpoint=...) writes the end
    state, resume_history(checkpoint, t_end=later) extends it to the run to the later end,
    with its step counts, and refuses what the checkpoint already fixes."""
    from ekt_transient.controller import RunOptions, resume_history, run_history
    case = paper_case(25.0, 30.0, 30.0)
    ckpt = tmp_path / "c.ckpt.npz"
    run_history(case, 1.0, snapshots=3, cells=20, options=RunOptions(checkpoint=ckpt))
    extended = resume_history(ckpt, t_end=2.0)
    full = run_history(case, 2.0, snapshots=5, cells=20)
    a, b = extended.arrays(), full.arrays()
    for key in ("t", "nu", "u", "T", "delta", "mass"):
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    for key in ("steps", "rejected_steps", "newton_iterations", "jacobians"):
        assert extended.final.stats[key] == full.final.stats[key], key
    with pytest.raises(ValueError, match="takes the snapshot spacing and the protocol from"):
        resume_history(ckpt, options=RunOptions(log_snapshots=True))
    with pytest.raises(ValueError, match="checkpoint_every needs a checkpoint file"):
        run_history(case, 1.0, options=RunOptions(checkpoint_every=0.5))


def test_schedule_validation_through_the_cli(tmp_path, ekt):
    f = tmp_path / "s.toml"
    f.write_text(CASE30.read_text().replace("inclination_deg = 30.0", "inclination_deg = [[0, 30], [0, 25]]"))
    proc = ekt("check", f)
    assert proc.returncode == 2 and "case.inclination_deg[1] time 0 must be after 0" in proc.stderr
    f.write_text(CASE30.read_text().replace("inclination_deg = 30.0", "inclination_deg = [[0, 30], [5, 95]]"))
    proc = ekt("check", f)
    assert proc.returncode == 2 and "case.inclination_deg[1] theta = 95 is outside (0, 90)" in proc.stderr


@pytest.mark.slow
def test_netcdf_history_has_named_dimensions_and_units(tmp_path, ekt):
    from scipy.io import netcdf_file
    out, nc = tmp_path / "h.npz", tmp_path / "h.nc"
    proc = ekt("run", CASE30, "--cells", 20, "--t-end", 0.5, "--snapshots", 4, "-o", out,
               "--netcdf", nc, "--quiet")
    assert proc.returncode == 0, proc.stderr
    with netcdf_file(nc, "r", mmap=False) as f:
        assert f.dimensions == {"t": 4, "cell": 20}
        assert f.variables["nu"].dimensions == ("t", "cell")
        assert f.variables["t"].dimensions == ("t",)        # the coordinate of its dimension
        assert f.variables["T"].units == b"g d" and f.variables["t"].units == b"(d/g)^1/2"
        np.testing.assert_allclose(f.variables["nu"][:], read_history(out)["nu"])
    proc = ekt("run", CASE30, "--t-end", 1, "--netcdf", tmp_path / "x.cdf", "-o", tmp_path / "y.npz")
    assert proc.returncode == 2 and "must end in .nc" in proc.stderr


def test_a_checkpoint_written_before_run_options_still_resumes(tmp_path):
    """tests/data/checkpoint_a32edc1.npz was written by main a32edc1 (before RunOptions,
    resume_history and History.to_checkpoint): run_history(paper_case(25, 30, 30), 1.0,
    snapshots=3, cells=20, checkpoint=...).  Resumed to t = 2 it is the uninterrupted run
    of today's code, snapshot for snapshot and step for step."""
    import shutil
    from pathlib import Path

    from ekt_transient.controller import resume_history, run_history
    start = tmp_path / "old.ckpt.npz"
    shutil.copy(Path(__file__).parent / "data" / "checkpoint_a32edc1.npz", start)
    extended = resume_history(start, t_end=2.0)
    full = run_history(paper_case(25.0, 30.0, 30.0), 2.0, snapshots=5, cells=20)
    a, b = extended.arrays(), full.arrays()
    for key in ("t", "nu", "u", "T", "delta", "mass", "production", "top_work"):
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    for key in ("steps", "rejected_steps", "newton_iterations", "jacobians"):
        assert extended.final.stats[key] == full.final.stats[key], key
