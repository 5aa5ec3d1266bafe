"""Sweep housekeeping through the CLI: the parts, a new grid, the sweep tables read back and
their figures (the first hour of a new user, issue 24)."""
import csv
import io

import pytest
from conftest import refused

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
