"""Extending finished runs and starting from other results (the first hour of a new user,
issue 24)."""

import numpy as np
import pytest
from conftest import GOOD, refused

from ekt_transient.case import paper_case

# ------------------------------------------------------------------ runs
RUN = ("--M", "25", "--theta", "25", "--W", "30", "--cells", "40", "--quiet")


def assert_same_history(a, b):
    from ekt_transient.history import DIAGNOSTICS, SNAPSHOT_FIELDS
    np.testing.assert_array_equal(a["t"], b["t"])
    for key in SNAPSHOT_FIELDS + DIAGNOSTICS:
        if key == "steady_residual":     # a relative measure: compare it relatively
            np.testing.assert_allclose(a[key], b[key], rtol=1e-10, atol=0, err_msg=key)
        else:
            np.testing.assert_allclose(a[key], b[key], rtol=0, atol=1e-10, err_msg=key)


def test_a_finished_run_is_extended_exactly(tmp_path, ekt):
    from ekt_transient.history import read_history
    first, ckpt = tmp_path / "first.npz", tmp_path / "first.ckpt.npz"
    cadence = ("--every", "5", "--checkpoint-every", "7")    # 7 does not divide 20
    proc = ekt("run", *RUN, "--t-end", "20", *cadence, "-o", first)
    assert proc.returncode == 0, proc.stderr
    proc = ekt("run", "--restart", ckpt, "--t-end", "40", "-o", tmp_path / "extended.npz",
               "--quiet")
    assert proc.returncode == 0, proc.stderr
    proc = ekt("run", *RUN, "--t-end", "40", *cadence, "-o", tmp_path / "full.npz")
    assert proc.returncode == 0, proc.stderr
    extended, full = read_history(tmp_path / "extended.npz"), read_history(tmp_path / "full.npz")
    assert list(extended["t"]) == [0, 5, 10, 15, 20, 25, 30, 35, 40]
    assert_same_history(extended, full)
    # the first part of the history is the first run's
    np.testing.assert_array_equal(extended["u"][:5], read_history(first)["u"])
    # the extension checkpointed beside the first run's checkpoint, which is kept as it was
    with np.load(ckpt) as data:
        assert float(data["t"]) == float(data["t_end"]) == 20.0
    later = tmp_path / "first.ckpt.t40.npz"
    with np.load(later) as data:
        assert float(data["t"]) == 40.0 and float(data["checkpoint_every"]) == 7.0
    # an earlier end than the restarted checkpoint's is refused; --every needs an extension
    refused(ekt("run", "--restart", later, "--t-end", "30", "-o", tmp_path / "x.npz"),
            "--t-end = 30 is not after the end of the checkpointed run, t = 40")
    refused(ekt("run", "--restart", later, "--every", "2", "-o", tmp_path / "x.npz"),
            "--every sets the snapshots of an extension")
    refused(ekt("run", "--restart", later, "--t-end", "50", "--checkpoint", later, "-o",
                tmp_path / "x.npz"), "is the checkpoint being restarted")
    assert not (tmp_path / "x.npz").exists()


def test_extension_keeps_the_snapshot_spacing(tmp_path):
    """A run of K snapshots goes on at t_end / (K - 1): the extended run is the run with
    those output times, step for step."""
    from ekt_transient.controller import Run, RunSettings, extended_times
    from ekt_transient.history import output_times
    case = paper_case(25, 25, 30)
    times = output_times(6.0, 4)
    later = extended_times(times, 6.0, 13.0)
    assert list(later) == [0.0, 2.0, 4.0, 6.0, 8.0, 10.0, 12.0, 13.0]
    ckpt = tmp_path / "c.ckpt.npz"
    Run(case, RunSettings(6.0, times, checkpoint=str(ckpt)), cells=30).run()
    extended = Run.restart(ckpt, t_end=13.0)
    extended.run()
    full = Run(case, RunSettings(13.0, later), cells=30)
    full.run()
    assert_same_history(extended.history.arrays(), full.history.arrays())
    assert extended.final[1] == full.final[1] == 13.0


def test_start_must_be_of_the_same_mass_material_and_flowing(tmp_path, ekt):
    steady = tmp_path / "s.npz"
    assert ekt("steady", *RUN, "-o", steady).returncode == 0
    out = tmp_path / "h.npz"
    refused(ekt("run", "--M", "30", "--theta", "25", "--W", "30", "--cells", "40", "--start", steady,
                "--t-end", "30", "-o", out), "has M = 25, the case M = 30")
    soft = tmp_path / "soft.toml"
    soft.write_text(GOOD + "[material]\nfriction = 0.4\n")
    refused(ekt("run", soft, "--start", steady, "--t-end", "30", "-o", out),
            "material.friction = 0.5, the case 0.4")
    rest = tmp_path / "rest.npz"
    assert ekt("steady", "--M", "25", "--theta", "18", "--W", "30", "--cells", "40", "-o", rest,
               "--quiet").returncode == 0
    refused(ekt("run", "--M", "25", "--theta", "25", "--W", "30", "--start", rest, "--t-end", "3",
                "-o", out), "a column at rest")
    assert not out.exists()
    # another theta and W are starts, not mistakes
    proc = ekt("run", "--M", "25", "--theta", "26", "--W", "31", "--cells", "40", "--start", steady,
               "--t-end", "1", "-o", out, "--quiet")
    assert proc.returncode == 0, proc.stderr


def test_a_start_on_another_grid_is_carried_over(tmp_path, ekt):
    """N = 100 -> 200 (and 100 -> 50) for a dense-top case near the end of its branch,
    where the interpolated profile is out of balance at the top and the run failed."""
    from ekt_transient.history import read_history
    from ekt_transient.io import read_result
    # the mean-free-path top (dense, p_h 3 x the weight), where this run failed
    case = ("--M", "25", "--theta", "23", "--W", "30", "--model", "top=mean_free_path")
    steady = tmp_path / "s100.npz"
    assert ekt("steady", *case, "--cells", "100", "-o", steady, "--quiet").returncode == 0
    start = read_result(steady)
    for cells in ("200", "50"):
        out = tmp_path / f"h{cells}.npz"
        proc = ekt("run", *case, "--cells", cells, "--start", steady, "--t-end", "2",
                   "--snapshots", "3", "-o", out, "--quiet")
        assert proc.returncode == 0, proc.stderr
        h = read_history(out)
        assert h["nu"].shape == (3, int(cells))
        np.testing.assert_allclose(h["mass"], 25.0, rtol=1e-12)
        # it starts from the same flow, and stays there (a steady state at the new N)
        assert h["flux"][0] == pytest.approx(start.flux, rel=1e-2)
        assert h["flux"][-1] == pytest.approx(h["flux"][0], rel=1e-3)
        assert h["steady_residual"][0] < 1e-6


def test_start_checks_every_model_table_of_the_resolved_case():
    """Tables beyond [material] (a [model] table, issue 22) must match as well."""
    from test_io_plot import synthetic_result

    from ekt_transient.case import dump_toml
    from ekt_transient.controller import StartError, check_start
    case = paper_case(25, 30, 30)
    r = synthetic_result()
    r.M = 25.0
    r.case_toml = dump_toml(case)
    check_start(case, r)                                     # the same: accepted
    r.case_toml = dump_toml(case.with_overrides(**{"model.base": "bumpy"}))
    with pytest.raises(StartError, match=r"model.base = 'bumpy', the case 'adiabatic'"):
        check_start(case, r)
