"""The result contract as a user meets it: headline numbers and provenance in every file
format (read back by the package and by hand), quiet progress on a pipe, one-line errors,
help text for every option, and the Python views (repr, xarray, run_history)."""
import argparse
import json
import math
import re

import numpy as np
import pytest
from conftest import RUNS, run_ekt

from ekt_transient import Profile, load_case, paper_case, read_result
from ekt_transient.cli import build_parser

CASE = RUNS / "paper_M25_theta30_W30.toml"
HEADLINE = ("flux", "u_top", "s0", "p0", "nu_h")


def trapezoid_flux(z, nu, u):
    z, q = np.asarray(z, float), np.asarray(nu, float) * np.asarray(u, float)
    return float(np.sum(0.5 * (q[1:] + q[:-1]) * np.diff(z)))


def expected_headline(z, nu, u, s, p):
    return dict(flux=trapezoid_flux(z, nu, u), u_top=float(u[-1]), s0=float(s[0]),
                p0=float(p[0]), nu_h=float(nu[-1]))


def raw_npz(path):
    with np.load(path, allow_pickle=False) as data:
        arrays = {k: data[k] for k in data.files}
    scalars = {k: v.item() for k, v in arrays.items() if v.ndim == 0}
    return arrays, scalars


def raw_csv(path):
    """The profiles from the CSV and the scalars from its JSON sidecar, read by hand."""
    lines = [line for line in path.read_text().splitlines() if line.strip()]
    header = lines[0].split(",")
    table = np.array([[float(x) for x in r.split(",")] for r in lines[1:]])
    arrays = {k: table[:, i] for i, k in enumerate(header)}
    scalars = json.loads(path.with_name(path.name + ".json").read_text())
    assert scalars["columns"] == header
    return arrays, scalars


def raw_nc(path):
    from scipy.io import netcdf_file

    with netcdf_file(path, "r", mmap=False) as nc:
        arrays = {k: np.array(v[:]) for k, v in nc.variables.items()}
        attrs = dict(nc._attributes)
    scalars = {}
    for k, v in attrs.items():
        if isinstance(v, bytes):
            scalars[k] = v.decode()
        else:
            v = np.asarray(v)
            scalars[k] = v.reshape(()).item() if v.size == 1 else v
            scalars[f"_dtype_{k}"] = v.dtype
    return arrays, scalars


RAW = {".npz": raw_npz, ".csv": raw_csv, ".nc": raw_nc}


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    """``ekt steady`` of the reference case at N = 80 in all three formats."""
    folder = tmp_path_factory.mktemp("formats")
    paths = {}
    for suffix in RAW:
        out = folder / f"s{suffix}"
        done = run_ekt("steady", CASE, "--cells", 80, "-o", out)
        assert done.returncode == 0, done.stderr
        assert out.exists()
        paths[suffix] = out
    return paths


@pytest.mark.parametrize("suffix", list(RAW))
def test_headline_numbers_match_the_stored_profiles(written, suffix):
    path = written[suffix]
    result = read_result(path)
    assert isinstance(result, Profile)
    arrays, scalars = RAW[suffix](path)
    for source in (result.profiles(), arrays):   # the package's reading and our own
        want = expected_headline(*(source[k] for k in ("z", "nu", "u", "s", "p")))
        for key in HEADLINE:
            got_package = getattr(result, key)
            got_file = float(scalars[key])
            assert got_package == pytest.approx(want[key], rel=1e-12, abs=0), key
            assert got_file == pytest.approx(want[key], rel=1e-12, abs=0), (suffix, key)
    # the profiles read by hand are the profiles read by the package
    for key in ("z", "nu", "u", "T", "p", "s", "Q", "m"):
        np.testing.assert_array_equal(np.asarray(arrays[key], float), getattr(result, key))
    # provenance
    assert result.solver == "steady" and scalars["solver"] == "steady"
    assert result.route and scalars["route"] == result.route
    assert result.version and str(scalars["version"]) == result.version
    assert result.regime == "bed" and result.has_bed
    if suffix == ".nc":   # numbers are stored as float64, not float32
        for key in HEADLINE + ("delta", "h", "p_h", "M", "theta_deg", "W"):
            assert scalars[f"_dtype_{key}"] == np.float64, key
        for key in ("z", "nu", "u", "T", "p", "s", "Q", "m"):
            assert arrays[key].dtype.itemsize == 8, key


@pytest.mark.parametrize("suffix", list(RAW))
def test_stored_case_loads_again_and_equals_the_original(written, suffix, tmp_path):
    result = read_result(written[suffix])
    _arrays, scalars = RAW[suffix](written[suffix])
    assert str(scalars["case_toml"]).strip() == result.case_toml.strip()
    stored = tmp_path / "again.toml"
    stored.write_text(result.case_toml)
    again, original = load_case(stored), load_case(CASE, {"numerics.cells": 80})
    assert (again.M, again.theta_deg, again.W) == (original.M, original.theta_deg, original.W)
    assert again.material == original.material
    assert again.initial == original.initial
    assert again.numerics == original.numerics


@pytest.mark.slow
def test_stored_case_runs_again(written, tmp_path, ekt):
    stored = tmp_path / "from_csv.toml"
    stored.write_text(read_result(written[".csv"]).case_toml)
    out = tmp_path / "again.npz"
    done = ekt("steady", stored, "--cells", 40, "-o", out)
    assert done.returncode == 0, done.stderr
    assert read_result(out).converged


def _significant_digits(number: str) -> int:
    mantissa = re.split("[eE]", number)[0].replace("-", "").replace(".", "").lstrip("0")
    return len(mantissa)


@pytest.fixture(scope="module")
def redirected_run(tmp_path_factory):
    """``ekt run`` with stderr captured (a pipe, as when redirected to a file)."""
    out = tmp_path_factory.mktemp("history") / "h.npz"
    done = run_ekt("run", CASE, "--cells", 100, "--t-end", 50, "-o", out)
    return done, out


@pytest.mark.slow
def test_redirected_run_progress_is_short_and_rounded(redirected_run):
    done, out = redirected_run
    assert done.returncode == 0, done.stderr
    assert out.exists()
    err = done.stderr
    assert len(err.encode()) < 5000, err[:2000]
    progress = [line for line in err.splitlines() if "t = " in line]
    assert progress, err
    assert "\r" not in err and "|" not in err      # lines, not a bar
    long = [x for x in re.findall(r"\d+\.\d+(?:[eE][-+]?\d+)?", err) if _significant_digits(x) > 6]
    assert not long, f"numbers with more than 6 significant digits in {err!r}"


# ------------------------------------------------------------------ error gaps
def _one_line_error(done, text):
    assert done.returncode == 2, (done.stdout, done.stderr)
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1, done.stderr
    assert "Traceback" not in done.stderr
    assert lines[0].startswith("error: ") and text in lines[0], lines[0]


@pytest.mark.parametrize("args", [
    ("plot", "{steady}", "-o", "nodir/p.png"),
    ("run", CASE, "--cells", 40, "--t-end", 1, "-o", "h.npz", "--netcdf", "nodir/h.nc"),
    ("run", CASE, "--cells", 40, "--t-end", 1, "-o", "h.npz", "--final", "nodir/f.npz"),
    ("steady", CASE, "--cells", 40, "-o", "nodir/s.nc"),
], ids=["plot", "run-netcdf", "run-final", "steady"])
def test_missing_output_folder_is_one_line(args, written, tmp_path, ekt):
    args = [str(a).replace("{steady}", str(written[".npz"])) for a in args]
    done = ekt(*args, cwd=tmp_path)
    _one_line_error(done, "output folder nodir does not exist")
    assert sorted(p.name for p in tmp_path.iterdir()) == []   # nothing written, not even h.npz


def test_unknown_case_key_lists_only_allowed_keys(tmp_path, ekt):
    bad = tmp_path / "bad.toml"
    bad.write_text("[case]\nmass_holdup = 25\ninclination_deg = 30\nwall_spacing = 30\n"
                   "schedule = 3\n")
    done = ekt("check", bad)
    _one_line_error(done, "unknown key case.schedule")
    allowed = done.stderr.split("allowed", 1)[1]
    assert "schedule" not in allowed and "mass_holdup" in allowed


def test_bare_check_asks_for_a_case(ekt):
    done = ekt("check")
    _one_line_error(done, "case file")
    assert "--M" in done.stderr and "--theta" in done.stderr and "--W" in done.stderr


def test_steady_result_is_not_a_history(written, tmp_path, ekt):
    done = ekt("animate", written[".npz"], "-o", tmp_path / "a.gif")
    _one_line_error(done, "is a steady result, not a history")
    assert not (tmp_path / "a.gif").exists()


def test_history_is_not_a_steady_result(redirected_run, tmp_path, ekt):
    done = ekt("plot", redirected_run[1], "-o", tmp_path / "p.png")
    _one_line_error(done, "is a history")
    assert not (tmp_path / "p.png").exists()


def test_version(ekt):
    from ekt_transient import __version__

    done = ekt("--version")
    assert done.returncode == 0
    assert __version__ in done.stdout


def _subcommands():
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return parser, sub


def test_every_option_of_every_command_has_help():
    parser, sub = _subcommands()
    helps = {c.dest: c.help for c in sub._choices_actions}
    missing = [name for name in sub.choices if not helps.get(name)]
    for name, command in sub.choices.items():
        missing += [f"{name} {'/'.join(a.option_strings)}" for a in command._actions
                    if a.option_strings and not (a.help or "").strip()]
    missing += ["/".join(a.option_strings) for a in parser._actions
                if a.option_strings and not (a.help or "").strip()]
    assert not missing, f"options without help: {missing}"


def test_every_positional_argument_has_help():
    _parser, sub = _subcommands()
    missing = [f"{name} {a.dest}" for name, command in sub.choices.items()
               for a in command._actions if not a.option_strings and not (a.help or "").strip()]
    assert not missing, f"positional arguments without help: {missing}"


# ------------------------------------------------------------------ Python views
def test_repr_is_one_short_line(written):
    text = repr(read_result(written[".npz"]))
    assert "\n" not in text and len(text) < 300, text


def test_profile_to_xarray(written):
    pytest.importorskip("xarray")
    result = read_result(written[".nc"])
    ds = result.to_xarray()
    for key in ("z", "nu", "u", "T", "p", "s", "Q", "m"):
        np.testing.assert_array_equal(ds[key].values, getattr(result, key))
    assert "z" in ds.coords and ds["nu"].dims == ("point",) and ds["z"].attrs["units"] == "d"
    # the NetCDF file names z as the profiles' coordinate as well
    xr = pytest.importorskip("xarray")
    with xr.open_dataset(written[".nc"]) as opened:
        assert "z" in opened["nu"].coords
    for key in ("delta", "h", "p_h", "M", "theta_deg", "W", "flux", "u_top", "s0", "p0", "nu_h"):
        assert ds.attrs[key] == pytest.approx(getattr(result, key), rel=1e-15), key
    for key in ("solver", "route", "version", "regime", "case_toml"):
        assert ds.attrs[key] == getattr(result, key)


def test_run_history_returns_a_final_profile_and_a_dataset():
    from ekt_transient.controller import run_history

    history = run_history(paper_case(25, 30, 30), t_end=2.0, snapshots=5, cells=40)
    assert isinstance(history.final, Profile)
    assert history.final.solver == "physical" and len(history.t) == 5
    assert math.isfinite(history.final.flux) and history.final.h > 0
    xr = pytest.importorskip("xarray")
    ds = history.to_xarray()
    assert isinstance(ds, xr.Dataset)
    assert ds["nu"].dims == ("t", "cell") and ds.sizes["t"] == 5 and ds.sizes["cell"] == 40
    assert ds["flux"].dims == ("t",)
    # t indexes its dimension; z (moving with the column) is the profiles' coordinate
    assert "t" in ds.indexes and ds["z"].dims == ("t", "cell") and "z" in ds.coords
    np.testing.assert_array_equal(ds["t"].values, history["t"])
    np.testing.assert_array_equal(ds.sel(t=history.t[-1])["nu"].values, history["nu"][-1])
