"""The file layer (``ekt_transient.fileio``) and the readers built on it: files written by
earlier versions still read (``tests/data/a32edc1``: a result, a history, a sweep, a
branch and measured data written by main a32edc1 in every format it had), a result goes
through every format unchanged, the CSV row reader's messages."""
import math
from pathlib import Path

import numpy as np
import pytest
from test_io_plot import synthetic_result

from ekt_transient import fileio
from ekt_transient.branch import read_branch
from ekt_transient.files import ResultFileError, read_table
from ekt_transient.history import read_history
from ekt_transient.io import PROFILE_FIELDS, read_measured, read_result, write_result
from ekt_transient.sweep import read_sweep_table

OLD = Path(__file__).parent / "data" / "a32edc1"
FLUX, H, SNAPSHOTS, CASES = (float(v) for v in (OLD / "expected.txt").read_text().split())


@pytest.mark.parametrize("suffix", [".npz", ".csv", ".nc"])
def test_old_results_read(suffix):
    r = read_result(OLD / f"result{suffix}")
    assert r.flux == FLUX and r.h == H
    assert r.solver == "steady" and r.regime in ("bed", "no bed") and r.case_toml
    assert r.stats["cells"] == 40 and "kind" not in r.stats and "dimension" not in r.stats


@pytest.mark.parametrize("suffix", [".npz", ".nc"])
def test_old_histories_read(suffix):
    h = read_history(OLD / f"history{suffix}")
    assert len(h.t) == SNAPSHOTS and np.all(np.isfinite(h.diagnostics["h"]))


def test_old_sweep_branch_and_measured_tables_read():
    records, meta = read_sweep_table(OLD / "sweep.csv")
    assert len(records) == CASES and records[0]["flux"] == FLUX and meta["cells"] == 40
    branch = read_branch(OLD / "branch.csv")
    assert branch.parameter == "theta" and len(branch.points) >= 2
    assert branch.points[0]["theta_deg"] == 30.0
    data = read_measured(OLD / "measured.csv")
    assert data.label == "sampled" and set(data.columns) >= {"z", "u", "nu", "T"}


def test_old_netcdf_files_open_in_the_file_layer():
    for name in ("result.nc", "history.nc", "sweep.nc", "branch.nc"):
        ds = fileio.read(OLD / name)
        assert ds.variables and ds.dims, name


@pytest.mark.parametrize("suffix", [".npz", ".csv", ".nc"])
def test_a_result_goes_through_every_format_unchanged(tmp_path, suffix):
    old = read_result(OLD / "result.npz")
    back = read_result(fileio.write(old, tmp_path / f"r{suffix}"))
    for k, v in old.profiles().items():
        np.testing.assert_array_equal(getattr(back, k), v)
    assert back.headline() == old.headline() or all(
        a == b or (isinstance(a, float) and math.isnan(a) and math.isnan(b))
        for a, b in zip(back.headline().values(), old.headline().values()))
    assert back.stats == old.stats and back.case_toml == old.case_toml


@pytest.mark.parametrize("text, message", [
    ("z,nu\n1,abc\n", "line 2: '1,abc' is not numbers"),
    ("z,nu\n1,0.5,3\n", "line 2: 3 values for 2 columns"),
])
def test_the_row_reader_says_file_and_line(tmp_path, text, message):
    path = tmp_path / "t.csv"
    path.write_text(text)
    header, rows, _ = read_table(path, "table")
    with pytest.raises(ResultFileError, match=message):
        fileio.read_rows(path, header, rows, "table")
    assert fileio.read_rows(path, ["z"], [(2, ["" ])], "table")[0]["z"] != 0.0


def test_unknown_suffix_is_named(tmp_path):
    old = read_result(OLD / "result.npz")
    with pytest.raises(ResultFileError, match="unknown format '.txt'"):
        fileio.write(old, tmp_path / "r.txt")


# ---------------------------------------------- the result contract (from test_io_plot)
@pytest.mark.parametrize("suffix", [".npz", ".csv"])
def test_round_trip(tmp_path, suffix):
    result = synthetic_result()
    path = write_result(tmp_path / f"r{suffix}", result)
    back = read_result(path)
    for key in PROFILE_FIELDS:
        np.testing.assert_array_equal(getattr(back, key), getattr(result, key))
    for key in ("delta", "h", "p_h", "M", "theta_deg", "W", "converged"):
        assert getattr(back, key) == getattr(result, key)
    assert back.stats["steps"] == 17 and back.stats["wall_time"] == 0.25
    assert back.label == "synthetic"
    # nothing but the file (and a CSV's metadata sidecar) is left behind: no temporaries
    sidecar = [f"r{suffix}.json"] if suffix == ".csv" else []
    assert sorted(p.name for p in tmp_path.iterdir()) == [f"r{suffix}"] + sidecar


def test_npz_holds_the_contract_keys(tmp_path):
    path = write_result(tmp_path / "r.npz", synthetic_result())
    with np.load(path) as data:
        for key in PROFILE_FIELDS:
            assert data[key].ndim == 1
        for key in ("delta", "h", "p_h", "M", "theta_deg", "W", "converged"):
            assert data[key].ndim == 0


def test_bad_result_files_are_refused(tmp_path):
    with pytest.raises(ResultFileError, match="does not exist"):
        read_result(tmp_path / "none.npz")
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"not a zip")
    with pytest.raises(ResultFileError, match=r"junk.npz is not an .npz result file \(a text file\)"):
        read_result(junk)
    partial = tmp_path / "partial.npz"
    np.savez(partial, z=np.zeros(3))
    with pytest.raises(ResultFileError, match="lacks"):
        read_result(partial)
    with pytest.raises(ResultFileError, match="unknown format"):
        write_result(tmp_path / "r.txt", synthetic_result())


def test_failed_write_leaves_nothing(tmp_path, monkeypatch):
    import ekt_transient.files as eio  # where io's atomic writer lives

    def boom(*a, **k):
        raise RuntimeError("disk full")
    monkeypatch.setattr(eio.os, "fsync", boom)
    with pytest.raises(RuntimeError):
        write_result(tmp_path / "r.npz", synthetic_result())
    assert list(tmp_path.iterdir()) == []
