"""Figures: what `ekt plot`, `ekt spacetime` and `ekt animate` draw (inspected on the
matplotlib Figure), measured-data overlays, and the one-line errors of the three commands."""
import matplotlib.pyplot as plt
import numpy as np
import pytest
from conftest import RUNS
from test_io_plot import synthetic_result

from ekt_transient.cli import main
from ekt_transient.history import read_history
from ekt_transient.io import ResultFileError, read_measured, write_result
from ekt_transient.plotting import (
    frame_drawer,
    profile_figure,
    save_figure,
    spacetime_figure,
)

CASE_TOML = "# resolved case paper_demo\n\n[case]\nmass_holdup = 25.0\n\n[material]\n" \
            "critical_volume_fraction = {nu_c}\n"


def result(solver="steady", n=120, nu_c=None, **kw):
    r = synthetic_result(n=n, **kw)
    r.solver = solver
    if nu_c is not None:
        r.case_toml = CASE_TOML.format(nu_c=nu_c)
    return r


def panels(fig):
    return {ax.get_label(): ax for ax in fig.axes if ax.get_label()}


def legend_entries(fig):
    """{text: handle} of the figure legend listing the results."""
    legend = fig.legends[0]
    return {t.get_text(): h for t, h in zip(legend.get_texts(), legend.legend_handles)}


@pytest.fixture(autouse=True)
def close_figures():
    yield
    plt.close("all")


def test_importing_the_package_does_not_import_matplotlib():
    """matplotlib (a second of imports, and a backend choice) comes with the first figure
    drawn, not with the package, its figures module or the command line's parser."""
    import subprocess
    import sys

    code = ("import sys, ekt_transient, ekt_transient.plotting, ekt_transient.cli;"
            " print(sorted(m for m in sys.modules if m.split('.')[0] == 'matplotlib'))")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "[]"


def test_figures_are_returned_and_save_figure_writes_and_closes_them(tmp_path):
    fig = profile_figure([result()])
    assert isinstance(fig, plt.Figure) and plt.fignum_exists(fig.number)
    assert list(tmp_path.iterdir()) == []                       # drawing saves nothing
    path = save_figure(fig, tmp_path / "p.svg")
    assert path == tmp_path / "p.svg" and path.read_text().lstrip().startswith("<?xml")
    assert not plt.fignum_exists(fig.number)                    # closed
    assert [p.name for p in tmp_path.iterdir()] == ["p.svg"]    # no temporary file left
    fig = profile_figure([result()])
    with pytest.raises(FileNotFoundError):
        save_figure(fig, tmp_path / "missing" / "p.png")
    assert not plt.fignum_exists(fig.number)
    assert [p.name for p in tmp_path.iterdir()] == ["p.svg"]


def test_nu_panels_have_the_critical_line_and_a_bed_zoom():
    fig = profile_figure([result(nu_c=0.59)])
    ax = panels(fig)
    for key in ("nu", "nu_bed"):
        lines = [l for l in ax[key].get_lines() if l.get_gid() == "nu_c"]
        assert len(lines) == 1 and lines[0].get_linestyle() == ":"
        assert np.allclose(lines[0].get_xdata(), 0.59)          # from the case's material
    lo, hi = ax["nu_bed"].get_xlim()
    assert 0.57 < lo < 0.59 < hi < 0.62                         # the bed's range is resolved
    assert ax["nu"].get_xlim()[0] == 0.0
    # without a case the default nu_c
    fig = profile_figure([result()])
    line = [l for l in panels(fig)["nu"].get_lines() if l.get_gid() == "nu_c"][0]
    assert np.allclose(line.get_xdata(), 0.587)


def test_default_styles_labels_and_title():
    steady, bvp = result("steady", nu_c=0.587), result("bvp", n=1000, nu_c=0.587)
    steady.label = bvp.label = "file_stem_not_wanted"
    fig = profile_figure([steady, bvp])
    entries = legend_entries(fig)
    assert list(entries) == [f"M = {steady.M:g}, θ = 30°, W = 30 (pseudo-time)",
                             f"M = {bvp.M:g}, θ = 30°, W = 30 (BVP)"]
    line, markers = entries.values()
    assert line.get_linestyle() == "-" and line.get_marker() in ("None", "", None)
    assert markers.get_linestyle() == "None" and markers.get_marker() == "o"
    assert markers.get_markerfacecolor() == "none"                    # open circles
    drawn = [l for l in panels(fig)["p"].get_lines() if l.get_gid() == "result"]
    assert len(drawn[0].get_xdata()) == 120
    assert 40 <= len(drawn[1].get_xdata()) <= 70                      # ~60 thinned markers
    assert "paper_demo" in fig._suptitle.get_text()
    assert "file_stem_not_wanted" not in " ".join(entries)


def test_given_styles_and_labels_override_the_defaults():
    fig = profile_figure([result("bvp"), result("steady")], styles=["line", "markers"],
                         labels=["BVP as a line", "pseudo-time as markers"])
    entries = legend_entries(fig)
    assert list(entries) == ["BVP as a line", "pseudo-time as markers"]
    assert entries["BVP as a line"].get_linestyle() == "-"
    assert entries["pseudo-time as markers"].get_marker() == "o"
    with pytest.raises(ValueError, match="labels: 1 given for 2 results"):
        profile_figure([result(), result()], labels=["one"])
    with pytest.raises(ValueError, match="style 'dots'"):
        profile_figure([result()], styles=["dots"])


def test_old_files_without_solver_are_told_apart_by_their_statistics():
    old_bvp = result("")
    old_bvp.stats = {"nodes": 900}
    fig = profile_figure([result(""), old_bvp])
    first, second = legend_entries(fig)
    assert first.endswith("(pseudo-time)") and second.endswith("(BVP)")


def test_velocity_axis_marks_the_base_and_does_not_depend_on_the_grid():
    lefts = []
    for n in (40, 2000):
        r = result(n=n)
        r.u = r.u * r.z / (r.z + 0.5)           # no slip: u = 0 at z = 0, u ~ z near it
        fig = profile_figure([r])
        ax = panels(fig)["u"]
        assert ax.get_xscale() == "log"
        assert [l for l in ax.get_lines() if l.get_gid() == "base"]
        lefts.append(ax.get_xlim()[0])
    assert lefts[0] == lefts[1]
    t_lines = [l for l in panels(fig)["T"].get_lines() if l.get_gid() == "result"]
    assert t_lines[0].get_ydata()[0] == 0.0                           # T drawn down to z = 0


def test_measured_data_are_overlaid_as_symbols(tmp_path):
    path = tmp_path / "dem.csv"
    path.write_text("# DEM of the paper case\n# label = DEM, Richard et al.\nz, nu,u\n"
                    "1.0,0.595,1e-5\n10,0.59,\n30,0.45,2.0\n")
    data = read_measured(path)
    assert data.label == "DEM, Richard et al." and np.isnan(data.columns["u"][1])
    fig = profile_figure([result()], data=[data])
    assert "DEM, Richard et al." in legend_entries(fig)
    ax = panels(fig)
    for key, count in (("nu", 3), ("nu_bed", 3), ("u", 2)):
        (line,) = [l for l in ax[key].get_lines() if l.get_gid() == "data"]
        assert line.get_linestyle() == "None" and len(line.get_xdata()) == count
    assert not [l for l in ax["p"].get_lines() if l.get_gid() == "data"]


@pytest.mark.parametrize("text, message", [
    ("nu,u\n0.5,2\n", "no z column"),
    ("z,nu\n1,abc\n", "line 2: '1,abc' is not numbers"),
    ("z,nu\n1,0.5,3\n", "line 2: 3 values for 2 columns"),
    ("# only a comment\n", "no header"),
    ("z\n1\n", "no column of nu, u, T, p, s beside z"),
    ("z,velocity\n1,2\n", "no column of nu, u, T, p, s beside z .its columns: z, velocity"),
])
def test_bad_data_files_are_refused(tmp_path, text, message):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(ResultFileError, match=message):
        read_measured(path)


def test_extra_columns_of_a_data_file_are_left_out_and_named(tmp_path):
    path = tmp_path / "d.csv"
    path.write_text("z,nu,velocity\n1,0.5,2\n")
    data = read_measured(path)
    assert list(data.columns) == ["z", "nu"] and data.ignored == ["velocity"]
    assert data.note() == f"data file {path}: measured profiles, columns z, nu; ignored velocity"


def one_line_error(capsys, argv):
    code = main([str(a) for a in argv])
    err = capsys.readouterr().err
    assert code == 2, err
    assert err.startswith("error: ") and err.count("\n") == 1, err
    return err


def test_ekt_plot_options(tmp_path, capsys):
    a = write_result(tmp_path / "a.npz", result())
    b = write_result(tmp_path / "b.npz", result("bvp"))
    dem = tmp_path / "dem.csv"
    dem.write_text("z,nu\n1,0.59\n")
    out = tmp_path / "fig.png"
    assert main(["plot", str(a), str(b), "--style", "markers", "--style", "line", "--label", "A",
                 "--label", "B", "--data", str(dem), "--title", "T", "-o", str(out)]) == 0
    assert out.read_bytes()[:4] == b"\x89PNG"
    out.unlink()
    err = one_line_error(capsys, ["plot", a, b, "--label", "x", "--label", "y", "--label", "z",
                                  "-o", out])
    assert "--label given 3 times for 2 result files" in err
    err = one_line_error(capsys, ["plot", a, b, "--style", "line", "-o", out])
    assert "--style given 1 time for 2 result files" in err
    err = one_line_error(capsys, ["plot", a, "--style", "dots", "-o", out])
    assert "invalid choice" in err
    dem.write_text("z,speed\n1,2\n")
    err = one_line_error(capsys, ["plot", a, "--data", dem, "-o", out])
    assert "no column of nu, u, T, p, s beside z (its columns: z, speed)" in err
    dem.write_text("nu\n0.5\n")
    assert "no z column" in one_line_error(capsys, ["plot", a, "--data", dem, "-o", out])
    err = one_line_error(capsys, ["plot", a, "-o", tmp_path / "none" / "fig.png"])
    assert "output folder" in err and "does not exist" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.npz", "b.npz", "dem.csv"]


@pytest.fixture(scope="module")
def tiny_history(tmp_path_factory):
    path = tmp_path_factory.mktemp("history") / "h.npz"
    assert main(["run", str(RUNS / "paper_M25_theta30_W30.toml"), "--cells", "20", "--t-end",
                 "0.5", "--snapshots", "3", "-o", str(path), "--quiet"]) == 0
    return path


def with_a_bed(history):
    h = dict(history)
    h["delta"] = np.array([np.nan, 3.0, 5.0])
    h["nu"] = h["nu"].copy()
    h["nu"][1:, :4] = 0.595
    return h


def test_spacetime_separates_bed_and_flow(tiny_history):
    fig = spacetime_figure(with_a_bed(read_history(tiny_history)))
    ax = panels(fig)
    title = fig._suptitle.get_text()
    assert "paper_M25_theta30_W30" in title and "M = 25" in title and "W = 30" in title
    (mesh,) = ax["map"].collections
    below, above = mesh.to_rgba(np.array([0.58, 0.594]))
    assert np.abs(below[:3] - above[:3]).sum() > 0.5                  # two colour scales
    assert abs(mesh.norm(0.587) - 0.5) < 1e-12                        # break at nu_c
    lines = {l.get_gid(): l for l in ax["map"].get_lines()}
    for gid in ("h", "delta"):                                        # dark, with a halo
        assert lines[gid].get_color() == "k" and lines[gid].get_path_effects()
    assert np.isfinite(lines["delta"].get_ydata()).sum() == 2
    fig.canvas.draw()
    gap = ax["colorbar"].get_position().x0 - ax["map"].get_position().x1
    assert 0 < gap < 0.05                                             # right beside the map
    assert "t/(d/g)" in fig.axes[-1].get_xlabel() and "z/d" in ax["map"].get_ylabel()


def test_every_animation_frame_names_the_case(tiny_history):
    history = with_a_bed(read_history(tiny_history))
    fig, draw = frame_drawer(history)
    texts = [t.get_text() for t in fig.legends[0].get_texts()]
    assert any("interface δ" in t for t in texts) and any("ν$_c$ = 0.587" in t for t in texts)
    for k in range(3):
        draw(k)
        title = "\n".join(t.get_text() for t in fig.texts)
        assert "paper_M25_theta30_W30" in title and "M = 25, θ = 30°, W = 30" in title
        assert f"t = {history['t'][k]:.2f}" in title


def test_blitted_animation_frames_are_the_full_drawings(tiny_history):
    """animation_frames draws the static parts once and blits the profiles and the title:
    each frame must look like the figure drawn in full at that frame (antialiasing where a
    moving line crosses a spine aside)."""
    from ekt_transient.plotting import animation_frames
    history = with_a_bed(read_history(tiny_history))
    frames = animation_frames(history)
    for k in range(len(history["t"])):
        fig, draw = frame_drawer(history)
        fig.set_dpi(100)
        draw(k)
        fig.canvas.draw()
        full = np.asarray(fig.canvas.buffer_rgba())[..., :3]
        plt.close(fig)
        blitted = np.asarray(frames[k])
        assert blitted.shape == full.shape
        assert np.mean(np.any(blitted != full, axis=2)) < 1e-3
    # consecutive frames differ (the profiles and the title move)
    assert np.any(np.asarray(frames[0]) != np.asarray(frames[-1]))


@pytest.mark.parametrize("command, output", [("plot", "f.png"), ("spacetime", "st.png"),
                                             ("animate", "a.gif")])
def test_missing_output_folder_is_one_line(tmp_path, capsys, tiny_history, command, output):
    source = tiny_history if command != "plot" else write_result(tmp_path / "r.npz", result())
    err = one_line_error(capsys, [command, source, "-o", tmp_path / "missing" / output])
    assert f"output folder {tmp_path / 'missing'} does not exist" in err


def test_ekt_spacetime_and_animate_write_their_files(tmp_path, tiny_history):
    assert main(["spacetime", str(tiny_history), "-o", str(tmp_path / "st.png")]) == 0
    assert main(["animate", str(tiny_history), "-o", str(tmp_path / "a.gif"), "--fps", "5"]) == 0
    from PIL import Image
    with Image.open(tmp_path / "a.gif") as im:
        assert im.n_frames == 3
