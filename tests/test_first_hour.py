"""The first hour of a new user (issue 24): inputs that deserve a word, names of cases given
by flags, sweep housekeeping, extending finished runs and starting from other results."""
import csv
import io

import numpy as np
import pytest

from ekt_transient.case import case_from_overrides, paper_case

GOOD = "[case]\nmass_holdup = 25.0\ninclination_deg = 30.0\nwall_spacing = 30.0\n"


def refused(proc, *fragments):
    """Exit 2, one line naming the problem, no traceback."""
    assert proc.returncode == 2, (proc.returncode, proc.stderr)
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), proc.stderr
    assert "Traceback" not in proc.stderr
    for fragment in fragments:
        assert fragment in lines[0], lines[0]


# ------------------------------------------------------------------ inputs
@pytest.mark.parametrize("flags,fragments", [
    (["--M", "0.5", "--theta", "30", "--W", "30"],
     ("case.mass_holdup = 0.5 is outside [1, inf)", "less than one layer of grains")),
    (["--M", "25", "--theta", "30", "--W", "0.5"],
     ("case.wall_spacing = 0.5 is outside [2, inf)", "narrower than two grains")),
    (["--M", "25", "--theta", "30", "--W", "1.99"], ("case.wall_spacing = 1.99",)),
])
def test_less_than_a_grain_is_refused_before_any_work(tmp_path, ekt, flags, fragments):
    out = tmp_path / "s.npz"
    proc = ekt("steady", *flags, "-o", out, "--quiet")
    refused(proc, *fragments)
    assert not out.exists() and list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("key", ["friction", "wall_friction_constant"])
def test_no_wall_friction_is_refused_with_the_reason(tmp_path, ekt, key):
    path = tmp_path / "mu0.toml"
    path.write_text(GOOD + f"[material]\n{key} = 0\n")
    out = tmp_path / "r.npz"
    for command in ("steady", "run"):
        extra = ("--t-end", "10") if command == "run" else ()
        refused(ekt(command, path, *extra, "-o", out, "--quiet"), f"material.{key} = 0 is outside"
                " (0, inf)", "no steady flow")
        assert not out.exists()


def test_the_smallest_admissible_column_is_accepted():
    case = case_from_overrides({"case.mass_holdup": 1.0, "case.inclination_deg": 30.0,
                                "case.wall_spacing": 2.0})
    assert (case.M, case.W) == (1.0, 2.0)


def test_an_angle_below_one_degree_is_warned_about(ekt):
    proc = ekt("check", "--M", "25", "--theta", "0.5236", "--W", "30")
    assert proc.returncode == 0, proc.stderr
    warning = [line for line in proc.stderr.splitlines() if line.startswith("warning:")]
    assert len(warning) == 1 and "degrees" in warning[0] and "30 deg" in warning[0]
    assert "inclination_deg = 0.5236" in proc.stdout
    assert "warning" not in ekt("check", "--M", "25", "--theta", "1", "--W", "30").stderr


def test_help_says_what_each_value_is(ekt):
    text = ekt("run", "--help").stdout
    for flag, metavar in (("--M", "M"), ("--theta", "DEG"), ("--W", "W"), ("--cells", "N"),
                          ("--t-end", "T")):
        assert f"{flag} {metavar}" in text, flag
    assert " X" not in text.replace("\n", " ")
    assert "--theta-from DEG" in ekt("branch", "--help").stdout
    anim = " ".join(ekt("animate", "--help").stdout.split())
    assert ".npz" in anim and ".nc" in anim


def test_bvp_takes_quiet(ekt, tmp_path):
    # parsed (a bad M is then what is refused, not the flag)
    refused(ekt("bvp", "--M", "0.5", "--theta", "30", "--W", "30", "--quiet", "-o",
                tmp_path / "b.npz"), "case.mass_holdup")


def test_animate_reads_the_netcdf_history(tmp_path, ekt):
    h = tmp_path / "h.npz"
    proc = ekt("run", "--M", "25", "--theta", "30", "--W", "30", "--cells", "30", "--t-end", "1",
               "--snapshots", "3", "-o", h, "--netcdf", tmp_path / "h.nc", "--quiet")
    assert proc.returncode == 0, proc.stderr
    from ekt_transient.history import read_history
    a, b = read_history(h), read_history(tmp_path / "h.nc")
    for key in ("t", "z", "nu", "u", "T", "flux", "theta_deg"):
        np.testing.assert_array_equal(a[key], b[key])
    assert float(b["M"]) == 25.0 and str(b["case_toml"]) == str(a["case_toml"])
    proc = ekt("animate", tmp_path / "h.nc", "-o", tmp_path / "a.gif")
    assert proc.returncode == 0 and "3 frames" in proc.stdout, proc.stderr
    steady = tmp_path / "s.nc"
    assert ekt("steady", "--M", "25", "--theta", "30", "--W", "30", "--cells", "30", "-o", steady,
               "--quiet").returncode == 0
    refused(ekt("animate", steady, "-o", tmp_path / "b.gif"), "not a history")


# ------------------------------------------------------------------ names
def test_a_case_from_flags_is_named_from_its_numbers(ekt):
    case = case_from_overrides({"case.mass_holdup": 25.0, "case.inclination_deg": 20.0,
                                "case.wall_spacing": 30.0})
    assert case.name == "M25_theta20_W30" == paper_case(25, 20, 30).name
    assert "# resolved case M25_theta20_W30" in ekt("check", "--M", "25", "--theta", "20",
                                                     "--W", "30").stdout


# ------------------------------------------------------------------ sweeps
SWEEP = ("--M", "15", "--theta", "28,30", "--W", "20", "--cells", "30", "--quiet")


def rows(path):
    return list(csv.DictReader(io.StringIO(path.read_text())))


def test_sweep_parts_go_after_success_and_a_new_grid_can_follow(tmp_path, ekt):
    out = tmp_path / "sweep.csv"
    parts = tmp_path / "sweep.csv.parts"
    proc = ekt("sweep", *SWEEP, "-o", out)
    assert proc.returncode == 0, proc.stderr
    assert out.exists() and not parts.exists() and len(rows(out)) == 2
    # another grid to the same name
    proc = ekt("sweep", "--M", "15,20", "--theta", "30", "--W", "20", "--cells", "30", "--quiet",
               "-o", out)
    assert proc.returncode == 0, proc.stderr
    assert not parts.exists() and {r["M"] for r in rows(out)} == {"15.0", "20.0"}
    # --keep-parts keeps them; a different grid is then refused, or replaces them with
    # --overwrite
    assert ekt("sweep", *SWEEP, "-o", out, "--keep-parts").returncode == 0
    assert (parts / "manifest.json").exists() and len(list(parts.glob("M*.json"))) == 1
    before = out.read_text()
    proc = ekt("sweep", "--M", "15", "--theta", "30", "--W", "20", "--cells", "30", "-o", out)
    refused(proc, "holds the parts of another sweep", "--overwrite")
    assert out.read_text() == before
    proc = ekt("sweep", "--M", "15", "--theta", "30", "--W", "20", "--cells", "30", "--quiet",
               "-o", out, "--overwrite")
    assert proc.returncode == 0, proc.stderr
    assert len(rows(out)) == 1 and not parts.exists()


def test_plot_sweep_reads_the_csv_table(tmp_path, ekt):
    out = tmp_path / "sweep.csv"
    assert ekt("sweep", *SWEEP, "-o", out).returncode == 0
    fig = tmp_path / "s.png"
    proc = ekt("plot-sweep", out, "-o", fig, "--kind", "flux")
    assert proc.returncode == 0, proc.stderr
    assert fig.stat().st_size > 1000
    from ekt_transient.plotting import sweep_data_from_records
    from ekt_transient.sweep import read_sweep_csv
    sw = sweep_data_from_records(read_sweep_csv(out))
    assert list(sw.theta) == [28.0, 30.0] and sw.regime.shape == (1, 2, 1)
    table = {float(r["theta_deg"]): float(r["flux"]) for r in rows(out)}
    assert sw.values["flux"][0, :, 0] == pytest.approx([table[28.0], table[30.0]])
    bad = tmp_path / "x.csv"
    bad.write_text("a,b\n1,2\n")
    refused(ekt("plot-sweep", bad, "-o", tmp_path / "b.png"), "not a sweep table")
    refused(ekt("plot-sweep", tmp_path / "s.npz", "-o", tmp_path / "b.png"), ".csv or .nc")
    assert not (tmp_path / "b.png").exists()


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


# ------------------------------------------------------------------ labels in figures
def _profile(solver="steady", theta=30.0, rest=False, name="M25_theta30_W30"):
    from test_io_plot import synthetic_result
    r = synthetic_result(theta_deg=theta)
    r.solver = solver
    r.case_toml = f"# resolved case {name}\n\n[case]\nmass_holdup = 25.0\n"
    if rest:
        r.regime = "rest"
        r.delta = r.h
        r.T = np.zeros_like(r.T)
        r.u = np.zeros_like(r.u)
        r.s = np.full_like(r.s, np.nan)
    return r


def _texts(fig):
    return [t.get_text() for t in fig.texts] + [t.get_text() for lg in fig.legends
                                                 for t in lg.get_texts()]


def test_titles_list_the_cases_one_per_line_with_the_right_count():
    import matplotlib.pyplot as plt

    from ekt_transient.plotting import figure_title, profile_figure
    one = _profile()
    assert figure_title([one]) == f"M = {one.M:g}, θ = 30°, W = 30"      # no "case", no repeat
    named = _profile(name="paper_M25_theta30_W30")
    assert figure_title([named]).startswith("paper_M25_theta30_W30: M = ")
    three = [_profile("steady"), _profile("bvp"), _profile("steady", theta=20.0)]
    title = figure_title(three)
    lines = title.split("\n")
    assert lines[0] == "2 cases, 3 results" and len(lines) == 3
    assert lines[1].endswith("θ = 30°, W = 30") and lines[2].endswith("θ = 20°, W = 30")
    many = [_profile(theta=t) for t in (20, 22, 24, 26, 28)]
    assert figure_title(many) == "5 cases (see the legend)"
    fig = profile_figure(three)
    assert fig._suptitle.get_text() == title                 # lines kept, not re-wrapped
    plt.close(fig)


def test_methods_have_their_own_colours_and_a_pile_is_drawn_as_one():
    import matplotlib.pyplot as plt
    from matplotlib.colors import to_hex

    from ekt_transient.plotting import profile_figure, result_label
    steady, bvp, rest = _profile("steady"), _profile("bvp"), _profile("steady", 20.0, rest=True)
    assert result_label(rest).endswith("(at rest)") and result_label(steady).endswith("(pseudo-time)")
    fig = profile_figure([steady, bvp, rest])
    ax = {a.get_label(): a for a in fig.axes if a.get_label()}
    legend = fig.legends[0]
    colours = [to_hex(h.get_color()) for h in legend.legend_handles]
    assert len(set(colours)) == 3                            # pseudo-time, BVP, pile
    interfaces = [line for line in ax["p"].get_lines() if line.get_gid() == "interface"]
    assert sorted(to_hex(line.get_color()) for line in interfaces) == sorted(colours[:2])
    assert all(line.get_ydata()[0] == steady.delta for line in interfaces)   # none at h
    for key in ("T", "u", "s"):
        notes = [t.get_text() for t in ax[key].texts if t.get_gid() == "rest_note"]
        assert len(notes) == 1 and "at rest" in notes[0] and "θ = 20°" in notes[0]
    assert any("interface δ (in the colour of its result)" in t for t in _texts(fig))
    plt.close(fig)
    # a pile alone: no interface, and no legend entry for one
    fig = profile_figure([rest])
    assert not [line for line in fig.axes[0].get_lines() if line.get_gid() == "interface"]
    assert not any("interface" in t for t in _texts(fig))
    plt.close(fig)


def _branch(parameter, stable):
    from ekt_transient.branch import COLUMNS, BranchResult
    key = {"theta": "theta_deg", "M": "M", "W": "W"}[parameter]
    points = []
    for k, flag in enumerate(stable):
        rec = {c: 1.0 for c in COLUMNS}
        rec.update(theta_deg=30.0 - k, M=25.0, W=30.0, regime="bed", stable=flag)
        rec[key] = rec[key] + k if parameter != "theta" else rec[key]
        rec["flux"], rec["delta"] = 10.0 - k, 15.0 + k
        points.append(rec)
    return BranchResult(parameter, points=points,
                        stopped="arclength step below 0.0001 at lam = 21.9822")


def test_branch_figures_use_symbols_and_show_only_what_is_drawn():
    import matplotlib.pyplot as plt

    from ekt_transient.plotting import branch_figure
    fig = branch_figure(_branch("theta", [np.nan] * 4))          # --no-stability
    texts = _texts(fig)
    assert not any("stable" in t.replace("stability not computed", "") for t in texts), texts
    footer = [t for t in texts if t.startswith("end of the trace")][0]
    assert "θ = 21.9822°" in footer and "lam" not in footer
    assert "θ" in fig._suptitle.get_text() and "theta" not in fig._suptitle.get_text()
    plt.close(fig)
    fig = branch_figure(_branch("M", [1.0, 1.0, 0.0, 0.0]))
    texts = _texts(fig)
    assert "stable" in texts and "unstable (rightmost eigenvalue > 0)" in texts
    assert "stability not known" not in texts
    assert fig.axes[0].get_xlabel() == r"hold-up $M/(\rho_p d)$"
    plt.close(fig)


def test_a_sweep_from_flags_is_not_titled_case_case(tmp_path, ekt):
    from ekt_transient.plotting import sweep_data_from_records, sweep_title
    from ekt_transient.sweep import read_sweep_csv
    xr = pytest.importorskip("xarray")
    out = tmp_path / "s.nc"
    assert ekt("sweep", *SWEEP, "-o", out).returncode == 0
    ds = xr.load_dataset(out)
    assert ds.attrs["case"] == "M15_theta28-30_W20"
    from ekt_transient.plotting import sweep_data
    title = sweep_title(sweep_data(ds))
    assert title.startswith("ekt_transient sweep\n") and "case" not in title.split("\n")[0]
    csv_out = tmp_path / "s.csv"
    assert ekt("sweep", *SWEEP, "-o", csv_out).returncode == 0
    assert sweep_title(sweep_data_from_records(read_sweep_csv(csv_out),
                                               {"title": "t"})).startswith("t\n")


def test_plot_sweep_of_a_nc_without_xarray_says_what_it_needs(tmp_path, monkeypatch, capsys):
    import sys

    from ekt_transient.cli import main
    nc = tmp_path / "s.nc"
    nc.write_bytes(b"CDF\x01")          # what it holds does not matter: xarray is missing
    monkeypatch.setitem(sys.modules, "xarray", None)
    assert main(["plot-sweep", str(nc), "-o", str(tmp_path / "m.png")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "needs xarray" in err and ".csv" in err
    assert not (tmp_path / "m.png").exists()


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


def test_history_figures_have_no_interface_entry_without_a_bed(tmp_path, ekt):
    import matplotlib.pyplot as plt

    from ekt_transient.history import read_history
    from ekt_transient.plotting import frame_drawer, spacetime_figure
    h = tmp_path / "h.npz"      # t = 1 from the loose packing: no bed yet
    assert ekt("run", "--M", "25", "--theta", "30", "--W", "30", "--cells", "30", "--t-end", "1",
               "--snapshots", "3", "-o", h, "--quiet").returncode == 0
    history = read_history(h)
    assert not np.isfinite(history["delta"]).any()
    fig, _ = frame_drawer(history)
    assert not any("interface" in t for t in _texts(fig))
    assert fig.texts[0].get_text() == "" or "case" not in fig.texts[0].get_text()
    plt.close(fig)
    fig = spacetime_figure(history)
    legend = fig.axes[0].get_legend()
    assert [t.get_text() for t in legend.get_texts()] == ["top of the flow h(t)"]
    assert fig._suptitle.get_text() == "M = 25, W = 30, θ = 30°"      # no "case: " before it
    plt.close(fig)
