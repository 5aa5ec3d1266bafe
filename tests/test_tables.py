"""One result vocabulary: one units table, the headline record, every named number an
attribute, histories read back as a History (mapping access, xarray with t as its index),
and CSV files that generic readers take as they are, their metadata in a JSON sidecar."""
import importlib
import json
import math
import os
import pickle

import numpy as np
import pytest
from test_io_plot import synthetic_result

from ekt_transient import branch, history, io, paper_case, sweep
from ekt_transient.branch import BranchResult, read_branch
from ekt_transient.history import History, read_history
from ekt_transient.io import (
    HEADLINE_FIELDS,
    MeasuredProfile,
    ResultFileError,
    read_measured,
    read_result,
    write_measured,
    write_result,
)


def optional(name):
    """The module, or skip without it, except in CI (CI=true), which has every extra."""
    if os.environ.get("CI") == "true":
        return importlib.import_module(name)
    return pytest.importorskip(name)


@pytest.fixture(scope="module")
def solved():
    from ekt_transient import solve_steady

    return solve_steady(paper_case(25, 30, 30), cells=40)


def at_rest(theta_stop):
    rest = synthetic_result(theta_deg=20.0, label="rest")
    rest.regime = "rest"
    rest.stats.update(theta_stop=theta_stop)
    return rest


# ------------------------------------------------------------------ vocabulary
def test_one_units_table_names_every_column_of_every_table():
    assert history.UNITS is io.UNITS and branch.UNITS is io.UNITS and sweep.UNITS is io.UNITS
    named = (io.PROFILE_FIELDS + io.SCALAR_FIELDS + io.DERIVED_FIELDS + history.DIAGNOSTICS
             + ("t",) + branch.COLUMNS + tuple(k for k in sweep.COLUMNS if k not in sweep.STRINGS))
    missing = {k for k in named if k not in io.UNITS and k != "regime"}
    assert not missing, missing


def test_named_numbers_are_attributes(solved):
    assert solved.steps == solved.stats["steps"] > 0
    assert solved.wall_time == solved.stats["wall_time"] and solved.cells == 40
    assert solved.regime == "bed" and solved.route and math.isnan(solved.theta_stop)
    rest = at_rest(21.7)
    assert rest.theta_stop == 21.7 and rest.regime == "rest"
    assert math.isnan(at_rest(math.nan).theta_stop)       # branch end not found above
    with pytest.raises(AttributeError, match="no attribute 'fluxx'"):
        _ = solved.fluxx
    again = pickle.loads(pickle.dumps(solved))             # the workers' transport
    assert again.steps == solved.steps and again.flux == solved.flux


def test_headline_record_is_what_sweep_and_branch_rows_hold(solved):
    head = solved.headline()
    assert tuple(head) == HEADLINE_FIELDS
    assert head["flux"] == solved.flux and head["regime"] == "bed" and head["converged"] is True
    assert all(isinstance(v, (float, bool, str)) for v in head.values())
    row = sweep.record_of(solved, 0.5, 25.0, 30.0, 30.0)
    assert {k: row[k] for k in head} == pytest.approx(head, nan_ok=True)
    assert set(sweep.COLUMNS) <= set(row)
    assert at_rest(21.7).headline()["theta_stop"] == 21.7


# ------------------------------------------------------------------ CSV files
def package_csvs(folder, solved):
    """Every kind of CSV the package writes: (path, the package's reader)."""
    result = write_result(folder / "steady.csv", solved)
    rest = write_result(folder / "rest.csv", at_rest(21.7))
    case = paper_case(25, 30, 30)
    rows = [sweep.record_of(solved, 0.5, 25.0, 30.0, 30.0),
            sweep.failed_record(ValueError('no "bed", at #3, theta = 9'), 0.1, 25.0, 9.0, 30.0)]
    table = folder / "sweep.csv"
    sweep.write_sweep(table, rows, case, 40)
    points = []
    for k in range(3):
        rec = {c: solved.headline().get(c, math.nan) for c in branch.COLUMNS}
        rec.update(theta_deg=30.0 - k, stable=1.0 if k else math.nan, rightmost_eigenvalue=-0.1)
        points.append(rec)
    traced = BranchResult("theta", points=points, folds=[28.5], bed_events=[(29.5, "appears")],
                          stopped="left the range", case_name=case.name, wall_time=1.5)
    traced.write(folder / "branch.csv")
    data = MeasuredProfile({"z": np.array([1.0, 2.0, 3.0]), "u": np.array([0.1, np.nan, 0.3]),
                            "u_sd": np.array([0.01, 0.02, 0.03])}, "DEM, run 1",
                           meta={"M": 25.0, "theta": 30.0, "W": 30.0})
    measured = write_measured(folder / "measured.csv", data)
    return {"result": (result, read_result), "rest": (rest, read_result),
            "sweep": (table, sweep.read_sweep_table), "branch": (folder / "branch.csv", read_branch),
            "measured": (measured, read_measured)}


def test_every_csv_reads_with_genfromtxt_and_pandas_as_it_is(tmp_path, solved):
    pandas = optional("pandas")
    for kind, (path, _reader) in package_csvs(tmp_path, solved).items():
        text = path.read_text()
        header = text.splitlines()[0].split(",")
        assert not any(line.startswith("#") for line in text.splitlines()), kind
        side = json.loads(path.with_name(path.name + ".json").read_text())   # strict JSON
        assert side["columns"] == header and side["kind"] == kind.replace("rest", "result")
        table = np.genfromtxt(path, names=True, delimiter=",")
        assert table.dtype.names == tuple(header), kind
        frame = pandas.read_csv(path)
        assert list(frame.columns) == header and len(frame) == len(np.atleast_1d(table)), kind
        for name in header:
            if frame[name].dtype.kind == "f":     # numbers: both readers see the same
                np.testing.assert_array_equal(np.atleast_1d(table[name]), frame[name].to_numpy())
    # the text cells are whole for pandas (no delimiter or quote in them)
    frame = pandas.read_csv(tmp_path / "sweep.csv", keep_default_na=False)
    assert list(frame["regime"]) == ["bed", ""] and frame["error"][1].startswith("no 'bed'; at 3")


def test_package_readers_take_the_metadata_from_the_sidecar(tmp_path, solved):
    files = package_csvs(tmp_path, solved)
    back = read_result(files["result"][0])
    assert back.route == solved.route and back.case_toml == solved.case_toml
    assert back.steps == solved.steps and back.label == solved.label
    np.testing.assert_array_equal(back.nu, solved.nu)
    assert read_result(files["rest"][0]).theta_stop == 21.7
    records, meta = sweep.read_sweep_table(files["sweep"][0])
    assert meta["cells"] == 40 and meta["case"] == "M25_theta30_W30"
    assert records[0]["flux"] == solved.flux and records[0]["regime"] == "bed"
    assert math.isnan(records[1]["flux"]) and records[1]["converged"] is False
    traced = read_branch(files["branch"][0])
    assert traced.folds == [28.5] and traced.bed_events == [(29.5, "appears")]
    assert traced.stopped == "left the range" and traced.parameter == "theta"
    assert list(traced.values) == [30.0, 29.0, 28.0] and math.isnan(traced.column("stable")[0])
    data = read_measured(files["measured"][0])
    assert data.label == "DEM, run 1" and math.isnan(data.columns["u"][1])
    assert data.control() == {"case.mass_holdup": 25.0, "case.inclination_deg": 30.0,
                              "case.wall_spacing": 30.0}


def test_files_with_comment_headers_still_read(tmp_path):
    """Tables written before the sidecars carried their metadata in # lines."""
    result = synthetic_result()
    old = tmp_path / "old.csv"
    lines = [f"# {k} = {v}" for k, v in result.scalars().items() if k != "case_toml"]
    lines += ["# label = old one", "# case_toml | [case]", "# case_toml | mass_holdup = 25.0",
              ",".join(io.PROFILE_FIELDS)]
    rows = np.column_stack([result.profiles()[k] for k in io.PROFILE_FIELDS])
    lines += [",".join(repr(float(v)) for v in row) for row in rows]
    old.write_text("\n".join(lines) + "\n")
    back = read_result(old)
    assert back.label == "old one" and back.steps == 17 and back.delta == result.delta
    assert back.case_toml == "[case]\nmass_holdup = 25.0\n"
    np.testing.assert_array_equal(back.u, result.u)
    old_branch = tmp_path / "branch.csv"
    old_branch.write_text("# parameter = M\n# case = c\n# folds = 21.5 23.0\n# stopped = end\n"
                          # the columns of a table written before the validity numbers
                          + "theta_deg,M,W,delta,h,flux,u_top,s0,p0,nu_h,p_h,T_base,regime,"
                          "stable,rightmost_eigenvalue\n"
                          + "30.0,25.0,30.0,10.0,40.0,5.0,2.0,8.0,16.0,0.1,0.03,0.01,bed,1.0,-0.2\n")
    traced = read_branch(old_branch)
    assert traced.parameter == "M" and traced.folds == [21.5, 23.0] and traced.stopped == "end"
    assert traced.points[0]["regime"] == "bed" and traced.points[0]["flux"] == 5.0
    assert traced.points[0]["stability_note"] == ""     # written before the notes
    old_sweep = tmp_path / "sweep.csv"     # quoted text cells
    old_sweep.write_text(",".join(sweep.COLUMNS) + "\n" + ",".join(
        '"bed"' if k == "regime" else '""' if k in sweep.STRINGS else "1" if k in sweep.FLAGS
        else "2.5" for k in sweep.COLUMNS) + "\n")
    records, meta = sweep.read_sweep_table(old_sweep)
    assert records[0]["regime"] == "bed" and records[0]["converged"] is True and meta == {}


def test_a_sidecar_of_another_table_is_refused(tmp_path):
    path = write_result(tmp_path / "r.csv", synthetic_result())
    path.write_text("z,nu\n0,0.5\n")
    with pytest.raises(ResultFileError, match="not written together"):
        read_result(path)


# ------------------------------------------------------------------ histories
@pytest.fixture(scope="module")
def history_files(tmp_path_factory):
    from ekt_transient.controller import run_history

    folder = tmp_path_factory.mktemp("history")
    run = run_history(paper_case(25, 30, 30), t_end=1.0, snapshots=4, cells=20)
    run.write(folder / "h.npz")
    run.write(folder / "h.nc")
    return run, folder


def test_read_history_is_a_history_read_as_a_mapping(history_files):
    run, folder = history_files
    for name in ("h.npz", "h.nc"):
        h = read_history(folder / name)
        assert isinstance(h, History) and h.final is None
        assert {"t", "nu", "delta", "M", "case_toml"} <= set(h.keys()) and "nu" in h
        plain = dict(h)
        np.testing.assert_array_equal(plain["t"], run["t"])
        np.testing.assert_array_equal(h["nu"], run["nu"])
        assert float(h["M"]) == 25.0 and len(h.t) == 4
        assert "4 snapshots" in repr(h) and "M=25" in repr(h)
    # the recording run reads alike
    assert set(run.keys()) >= {"t", "nu", "flux", "W"} and run["nu"].shape == (4, 20)


def test_history_dataset_has_t_as_its_index_and_z_as_coordinate(history_files):
    xr = optional("xarray")
    run, folder = history_files
    ds = read_history(folder / "h.npz").to_xarray()
    assert ds["nu"].dims == ("t", "cell") and "t" in ds.indexes
    assert ds["z"].dims == ("t", "cell") and "z" in ds.coords
    assert float(ds["flux"].sel(t=1.0)) == run["flux"][-1]
    with xr.open_dataset(folder / "h.nc") as opened:   # the file holds the same layout
        assert "t" in opened.indexes and "z" in opened["nu"].coords


def test_netcdf_histories_with_a_time_dimension_still_read(tmp_path, history_files):
    from ekt_transient.io import write_netcdf

    run, _ = history_files
    arrays = run.arrays()
    variables = {"t": (("time",), arrays["t"], "(d/g)^1/2")}
    variables.update({k: (("time", "cell"), arrays[k], "1") for k in history.SNAPSHOT_FIELDS})
    variables.update({k: (("time",), arrays[k], "1") for k in history.DIAGNOSTICS})
    write_netcdf(tmp_path / "old.nc", {"time": 4, "cell": 20}, variables,
                 {"mass_holdup": 25.0, "wall_spacing": 30.0, "cells": 20})
    old = read_history(tmp_path / "old.nc")
    np.testing.assert_array_equal(old["u"], run["u"])
    assert float(old["W"]) == 30.0
