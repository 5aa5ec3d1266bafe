"""The figures a new user draws first: animations of a history, profile titles and
colours, branch and history figures (the first hour of a new user, issue 24)."""

import numpy as np
from conftest import refused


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
