"""The sweep figure (`plotting.sweep_figure`): regime maps per W with the stopping and
minimum-hold-up lines, flux against theta, the sidewall scaling; inspected on a synthetic
sweep Dataset with a known theta_stop, minimum hold-up and flowing-layer depth."""
import math

import numpy as np
import pytest

xr = pytest.importorskip("xarray")

from ekt_transient.plotting import PlotError, save_figure, sweep_figure  # noqa: E402

M_VALUES = (10.0, 25.0, 60.0)
THETAS = tuple(float(t) for t in range(20, 52, 2))
W_VALUES = (10.0, 30.0)
FAILED = ((1, 40.0, 30.0),)      # (M index, theta, W) of a case that failed
CASE_TOML = "# resolved case demo_sweep\n\n[case]\nmass_holdup = 25.0\n\n[material]\n" \
            "friction = 0.3\ncritical_volume_fraction = 0.587\n"


def theta_stop_of(M, W):
    """Where the synthetic flowing branch of (M, W) ends: 22-23.5 deg, later in narrow
    channels and for thin layers."""
    return 22.0 + 1.2 * (30.0 - W) / 20.0 + 0.3 * math.exp(-M / 15.0)


def min_holdup_of(theta, W):
    """The synthetic minimum hold-up for a bed: grows with theta."""
    return 1.5 * (theta - 28.0) * (W / 30.0) ** 0.3


def depth_of(theta, W, collapse=True):
    """The flowing-layer depth h - delta above a bed: proportional to W when ``collapse``
    (tan theta a function of (h - delta)/W alone), independent of W otherwise."""
    x = 0.5 + 1.5 * (math.tan(math.radians(theta)) - 0.4) / 0.8
    return x * (W if collapse else 20.0)


def synthetic_sweep(collapse=True, failed=FAILED):
    """A sweep Dataset as `ekt sweep` writes it, on M x theta x W = 3 x 16 x 2."""
    shape = (len(M_VALUES), len(THETAS), len(W_VALUES))
    f = {name: np.full(shape, np.nan) for name in
         ("delta", "h", "flux", "u_top", "s0", "p0", "nu_h", "p_h", "T_base", "theta_stop")}
    regime = np.full(shape, "", dtype=object)
    route = np.full(shape, "relaxation", dtype=object)
    error = np.full(shape, "", dtype=object)
    dense = np.zeros(shape, dtype=np.int8)
    converged = np.ones(shape, dtype=np.int8)
    wall = np.full(shape, 1.5)
    for i, M in enumerate(M_VALUES):
        for j, theta in enumerate(THETAS):
            for k, W in enumerate(W_VALUES):
                stop = theta_stop_of(M, W)
                tan = math.tan(math.radians(theta))
                f["p0"][i, j, k] = M * math.cos(math.radians(theta))
                if theta < stop:
                    regime[i, j, k] = "rest"
                    f["theta_stop"][i, j, k] = stop
                    f["h"][i, j, k] = f["delta"][i, j, k] = M / 0.6
                    f["flux"][i, j, k] = f["u_top"][i, j, k] = 0.0
                    route[i, j, k] = "stepping in theta"
                    continue
                # the flowing layer above a bed does not depend on M (to 1e-4 here)
                bed_flux = 40.0 * (tan - 0.40) / 0.18 * (W / 30.0) ** 0.5 * (1 + 1e-4 * i)
                nu_h = 0.04 + 0.5 * math.exp(-(theta - stop) / 3.0)
                f["nu_h"][i, j, k] = nu_h
                f["p_h"][i, j, k] = 0.04 * math.exp((nu_h - 0.04) * 8)
                dense[i, j, k] = nu_h > 0.3
                f["u_top"][i, j, k] = 3.0 * tan * W ** 0.5
                if M > min_holdup_of(theta, W):
                    regime[i, j, k] = "bed"
                    depth = depth_of(theta, W, collapse)
                    f["delta"][i, j, k] = (M - min_holdup_of(theta, W)) / 0.6
                    f["h"][i, j, k] = f["delta"][i, j, k] + depth
                    f["flux"][i, j, k] = bed_flux
                    f["T_base"][i, j, k] = 10.0 ** (-M / 3.0)
                else:
                    regime[i, j, k] = "no bed"
                    f["h"][i, j, k] = M / 0.3
                    f["flux"][i, j, k] = bed_flux * (M / min_holdup_of(theta, W)) ** 1.5
                    f["T_base"][i, j, k] = 0.1
    for i, theta, W in failed:
        j, k = THETAS.index(theta), W_VALUES.index(W)
        for v in f.values():
            v[i, j, k] = np.nan
        regime[i, j, k], route[i, j, k] = "", ""
        error[i, j, k] = "every route tried: relaxation stalled at step 300"
        converged[i, j, k], dense[i, j, k] = 0, 0
    dims = ("M", "theta_deg", "W")
    data = {name: (dims, v) for name, v in f.items()}
    data.update(regime=(dims, regime), route=(dims, route), error=(dims, error),
                dense_top=(dims, dense), converged=(dims, converged), wall_time=(dims, wall))
    return xr.Dataset(data, coords=dict(M=list(M_VALUES), theta_deg=list(THETAS), W=list(W_VALUES)),
                      attrs=dict(title="demo sweep", case_toml=CASE_TOML, cells=100, version="0.0"))


def axes_by_label(fig):
    return {ax.get_label(): ax for ax in fig.axes if ax.get_label()}


def by_gid(ax, gid):
    return [a for a in ax.get_children() if a.get_gid() == gid]


def note(ax):
    """The finding written on a panel: its legend's title (gid ``note``), "" without one."""
    legend = ax.get_legend()
    title = legend.get_title() if legend else None
    text = title.get_text() if title is not None and title.get_gid() == "note" else ""
    return " ".join(text.split())        # wrapped to fit beside the panel


def legend_texts(ax):
    legend = ax.get_legend()
    return [t.get_text() for t in legend.get_texts()] if legend else []


@pytest.fixture(autouse=True)
def close_figures():
    import matplotlib.pyplot as plt

    yield
    plt.close("all")


@pytest.fixture(scope="module")
def sweep():
    return synthetic_sweep()


@pytest.fixture(scope="module")
def figure(sweep):
    return sweep_figure(sweep)


def test_one_map_panel_per_W(figure):
    labels = axes_by_label(figure)
    assert sorted(k for k in labels if k.startswith("map:")) == ["map:W=10", "map:W=30"]
    assert {"flux", "scaling"} <= set(labels)
    assert "demo sweep" in figure.get_suptitle()
    assert "μ = 0.3" in figure.get_suptitle()       # the material differs from the paper's


def test_map_legend_names_the_three_regimes_and_the_lines(figure):
    maps = [ax for label, ax in axes_by_label(figure).items() if label.startswith("map:")]
    texts = [t for ax in maps for t in legend_texts(ax)]
    for entry in ("no bed", "bed", "at rest", "failed", "dense top"):
        assert any(t.startswith(entry) for t in texts), (entry, texts)


def test_map_cells_coloured_by_regime(figure, sweep):
    ax = axes_by_label(figure)["map:W=30"]
    (mesh,) = by_gid(ax, "regimes")
    codes = np.asarray(mesh.get_array()).reshape(len(M_VALUES), len(THETAS))
    regime = sweep["regime"].sel(W=30.0).values
    for value in ("no bed", "bed", "rest"):
        assert len(set(codes[regime == value].tolist())) == 1
    assert len({codes[regime == v][0] for v in ("no bed", "bed", "rest")}) == 3


def test_theta_stop_line_follows_the_rest_cases(figure):
    for W in W_VALUES:
        ax = axes_by_label(figure)[f"map:W={W:g}"]
        (line,) = by_gid(ax, "theta_stop")
        np.testing.assert_allclose(line.get_ydata(), M_VALUES)
        np.testing.assert_allclose(line.get_xdata(), [theta_stop_of(M, W) for M in M_VALUES])


def test_theta_stop_falls_back_to_the_lowest_flowing_angle():
    ds = synthetic_sweep()
    ds["theta_stop"][:] = np.nan
    fig = sweep_figure(ds, kind="map")
    (line,) = by_gid(axes_by_label(fig)["map:W=10"], "theta_stop")
    # W = 10: rest up to 23.2-23.5 deg, so 24 deg is the lowest flowing angle for every M
    np.testing.assert_allclose(line.get_xdata(), 24.0)


def test_minimum_holdup_line_lies_between_no_bed_and_bed(figure, sweep):
    ax = axes_by_label(figure)["map:W=30"]
    (line,) = by_gid(ax, "min_holdup")
    theta, m = np.asarray(line.get_xdata()), np.asarray(line.get_ydata())
    shown = np.isfinite(m)
    assert shown.sum() >= 5
    for t, value in zip(theta[shown], m[shown]):
        M_min = min_holdup_of(t, 30.0)
        below = max(M for M in M_VALUES if M < M_min)
        above = min(M for M in M_VALUES if M > M_min)
        assert below < value < above
    # where every M has a bed (theta < 34 deg for W = 30), no boundary is drawn
    assert not np.isfinite(m[theta < 34]).any()
    # nor where the failed case (M = 25 at 40 deg) leaves it open between M = 10 and 60
    assert not np.isfinite(m[theta == 40.0]).any()


def test_failed_and_dense_cases_are_marked(figure, sweep):
    ax = axes_by_label(figure)["map:W=30"]
    (failed,) = by_gid(ax, "failed")
    np.testing.assert_allclose(failed.get_offsets(), [[40.0, 25.0]])
    assert not by_gid(axes_by_label(figure)["map:W=10"], "failed")
    (dense,) = by_gid(ax, "dense_top")
    n_dense = int(((sweep["dense_top"] == 1) & (sweep["regime"] != "rest")).sel(W=30.0).sum())
    assert len(dense.get_paths()) == n_dense > 0


def test_flux_panel_one_line_per_M_and_W(figure):
    ax = axes_by_label(figure)["flux"]
    lines = [a for a in ax.get_lines() if str(a.get_gid()).startswith("flux:")]
    assert len(lines) == len(M_VALUES) * len(W_VALUES)
    assert "does not depend on M" in note(ax)
    assert ax.get_xlabel() == "θ (°)"
    assert "flux" in ax.get_ylabel() and r"\rho_p d\,(g d)^{1/2}" in ax.get_ylabel()


def test_scaling_panel_one_series_per_W(figure):
    ax = axes_by_label(figure)["scaling"]
    bed = sorted(a.get_gid() for a in ax.get_children() if str(a.get_gid()).startswith("scaling:bed:"))
    assert bed == ["scaling:bed:W=10", "scaling:bed:W=30"]
    (line,) = by_gid(ax, "scaling:bed:W=30")
    x = np.asarray(line.get_xdata())
    thetas = np.degrees(np.arctan(np.asarray(line.get_ydata())))
    np.testing.assert_allclose(x, [depth_of(t, 30.0) / 30.0 for t in thetas], rtol=1e-9)
    assert by_gid(ax, "scaling:no bed:W=30")
    assert ax.get_xlabel() == r"$(h-\delta)/W$" and ax.get_ylabel() == r"$\tan\theta$"


def test_scaling_note_only_when_the_widths_collapse(figure):
    assert "collapse on (h−δ)/W" in note(axes_by_label(figure)["scaling"])
    fig = sweep_figure(synthetic_sweep(collapse=False), kind="scaling")
    assert note(axes_by_label(fig)["scaling"]) == ""


@pytest.mark.parametrize("kind, labels", [("map", ["map:W=10", "map:W=30"]), ("flux", ["flux"]),
                                          ("scaling", ["scaling"])])
def test_kinds(sweep, kind, labels):
    fig = sweep_figure(sweep, kind=kind)
    assert sorted(axes_by_label(fig)) == labels


def test_bad_kind_names_the_allowed_values(sweep):
    with pytest.raises(ValueError, match="all, map, flux, scaling"):
        sweep_figure(sweep, kind="maps")


def test_missing_variable_is_a_plot_error(sweep):
    with pytest.raises(PlotError, match="regime"):
        sweep_figure(sweep.drop_vars("regime"))


def test_saved_atomically_from_a_dataset_or_a_file(sweep, tmp_path):
    path = save_figure(sweep_figure(sweep), tmp_path / "sweep.png")
    assert path.read_bytes()[:4] == b"\x89PNG"
    assert not [p for p in tmp_path.iterdir() if p.name != "sweep.png"]
    nc = tmp_path / "sweep.nc"
    try:
        sweep.to_netcdf(nc)
    except (ImportError, ValueError) as exc:       # no netCDF backend installed
        pytest.skip(f"cannot write netCDF here: {exc}")
    pdf = save_figure(sweep_figure(nc, kind="map"), tmp_path / "map.pdf")
    assert pdf.read_bytes()[:4] == b"%PDF"
