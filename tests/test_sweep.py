"""Parameter studies at scale: `ekt sweep` on a process pool or a Dask cluster, resumable,
each case the state `ekt steady` gives."""
import csv
import io
import os
import signal
import subprocess
import sys

import pytest

from ekt_transient import paper_case, solve_steady
from ekt_transient.sweep import KILL_AFTER_LINES, SweepError, parse_values, run_sweep

GRID = dict(M="15,25", theta="22:30:4", W="20,30")
CELLS = "60"
TIMING = ("wall_time",)


def table(path):
    """Rows of a sweep CSV keyed by (M, theta, W), without the timing column."""
    rows = list(csv.DictReader(io.StringIO(path.read_text())))
    keyed = {}
    for r in rows:
        key = (float(r["M"]), float(r["theta_deg"]), float(r["W"]))
        assert key not in keyed, f"duplicated case {key}"
        keyed[key] = {k: v for k, v in r.items() if k not in TIMING}
    return keyed


def sweep_cli(out, *extra, env=None):
    args = [sys.executable, "-m", "ekt_transient", "sweep", "--M", GRID["M"], "--theta",
            GRID["theta"], "--W", GRID["W"], "--cells", CELLS, "-o", str(out), "--quiet", *extra]
    return subprocess.run(args, capture_output=True, text=True, env=env)


def test_lists_are_parsed_with_the_stop_included():
    assert parse_values("10:60:5", "--M") == [10.0 + 5 * k for k in range(11)]
    assert parse_values("20:50:1", "--theta")[-1] == 50.0
    assert parse_values("30,10,20,10", "--W") == [10.0, 20.0, 30.0]
    for bad in ("a,b", "10:5:1", "1:2", "1:5:0", "nan"):
        with pytest.raises(SweepError):
            parse_values(bad, "--M")


@pytest.fixture(scope="module")
def serial(tmp_path_factory):
    out = tmp_path_factory.mktemp("serial") / "serial.csv"
    proc = sweep_cli(out)
    assert proc.returncode == 0, proc.stderr
    return out


@pytest.mark.slow
def test_pool_gives_the_table_of_a_serial_sweep(serial, tmp_path):
    rows = table(serial)
    assert len(rows) == 2 * 3 * 2
    assert {r["regime"] for r in rows.values()} <= {"bed", "no bed", "rest"}
    assert all(r["error"] == "" for r in rows.values())
    pooled = tmp_path / "pool.csv"
    proc = sweep_cli(pooled, "--workers", "2")
    assert proc.returncode == 0, proc.stderr
    assert table(pooled) == rows


@pytest.mark.slow
def test_dask_cluster_gives_the_same_table(serial, tmp_path):
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        out = tmp_path / "dask.csv"
        proc = sweep_cli(out, "--scheduler", cluster.scheduler_address)
        assert proc.returncode == 0, proc.stderr
    assert table(out) == table(serial)


@pytest.mark.slow
def test_killed_sweep_restarts_where_it_stopped(serial, tmp_path):
    out = tmp_path / "killed.csv"
    proc = sweep_cli(out, env=dict(os.environ, **{KILL_AFTER_LINES: "2"}))
    assert proc.returncode == -signal.SIGKILL
    assert not out.exists()
    parts = sorted(p.name for p in (tmp_path / "killed.csv.parts").iterdir())
    assert len(parts) == 3 and "manifest.json" in parts        # two lines and the manifest
    proc = sweep_cli(out, "--keep-parts")
    assert proc.returncode == 0, proc.stderr
    assert table(out) == table(serial)                         # nothing lost or duplicated
    # while the parts are kept, a different grid into the same output is refused (they
    # belong to this one)
    proc = subprocess.run([sys.executable, "-m", "ekt_transient", "sweep", "--M", "15",
                           "--theta", "30", "--W", "20", "--cells", CELLS, "-o", str(out)],
                          capture_output=True, text=True)
    assert proc.returncode == 2 and "holds the parts of another sweep" in proc.stderr


@pytest.mark.slow
def test_each_case_is_the_state_ekt_steady_gives():
    """The state relaxed from its neighbour along a theta line is the same state as a cold `ekt steady`:
    a sample with a dense top, a dilute top, no bed and a case at rest."""
    case = paper_case(15.0, 30.0, 20.0)
    records = run_sweep(case, [15.0], [20.0, 25.0, 30.0, 40.0], [20.0],
                        output=_scratch("sample"), cells=80)
    regimes, dense = set(), False
    for r in records:
        direct = solve_steady(paper_case(r["M"], r["theta_deg"], r["W"]), cells=80)
        assert r["regime"] == direct.regime
        regimes.add(r["regime"])
        dense = dense or bool(r["dense_top"])
        if direct.regime == "rest":
            assert r["theta_stop"] == pytest.approx(direct.stats["theta_stop"], abs=0.1)
            continue
        for key in ("h", "flux", "u_top", "s0"):
            assert r[key] == pytest.approx(getattr(direct, key), rel=1e-2), (r, key)
        if direct.has_bed:
            assert abs(r["delta"] - direct.delta) < 1.0
    assert {"rest", "no bed"} <= regimes and dense


def _scratch(name):
    import tempfile
    return os.path.join(tempfile.mkdtemp(), f"{name}.nc")


@pytest.mark.slow
def test_dataset_has_the_named_variables_and_dims(serial, tmp_path):
    xr = pytest.importorskip("xarray")
    out = tmp_path / "s.nc"
    proc = sweep_cli(out)
    assert proc.returncode == 0, proc.stderr
    ds = xr.load_dataset(out)
    assert ds.regime.dims == ("M", "theta_deg", "W")
    for name in ("delta", "h", "flux", "u_top", "s0", "p0", "nu_h", "p_h", "T_base", "regime",
                 "dense_top", "converged", "route", "wall_time"):
        assert name in ds, name
    assert ds.flux.attrs["units"] == "rho_p d (g d)^1/2"
    rows = table(serial)
    for (M, th, W), r in rows.items():
        assert str(ds.regime.sel(M=M, theta_deg=th, W=W).item()) == r["regime"]
        if r["regime"] != "rest":
            assert float(ds.flux.sel(M=M, theta_deg=th, W=W)) == pytest.approx(float(r["flux"]))


@pytest.mark.slow
def test_a_sweep_table_in_the_case_file(tmp_path, ekt):
    from conftest import RUNS
    case = tmp_path / "c.toml"
    case.write_text((RUNS / "paper_M25_theta30_W30.toml").read_text()
                    + '\n[sweep]\nM = [25]\ntheta = "28:30:2"\nW = [30]\n')
    out = tmp_path / "t.csv"
    proc = ekt("sweep", case, "--cells", 40, "-o", out, "--quiet")
    assert proc.returncode == 0, proc.stderr
    assert len(table(out)) == 2
    assert ekt("steady", case, "--cells", 40, "-o", tmp_path / "s.npz", "--quiet").returncode == 0
    proc = ekt("sweep", "--M", "a,b", "--theta", "30", "--W", "30", "-o", tmp_path / "x.csv")
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1 and "--M" in proc.stderr
