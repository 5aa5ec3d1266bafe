"""Every script of examples/ runs at its smallest size (``--fast``, as the documentation's
gallery runs it) in a temporary folder, and a number it computes is checked against an
expectation found another way: the steady solver's value for the same case, a physical
ordering or bound.  The tutorial runs in full in tests/test_tutorial.py.

The scripts run as a user runs them (``python examples/X.py``), with this checkout's package
(conftest.run_script).  Those that take ~10 s or more are marked slow.
"""
import json
import re

import numpy as np
import pytest
from conftest import ROOT, run_script

from ekt_transient import paper_case, solve_steady

EXAMPLES = ROOT / "examples"
FLOAT = r"[-+]?\d+\.?\d*(?:[eE][-+]?\d+)?"


def run_example(name, out, *extra):
    done = run_script(EXAMPLES / f"{name}.py", "--fast", "--out", out, *extra, cwd=out)
    assert done.returncode == 0, done.stderr[-3000:]
    return done.stdout


def history(path):
    """The arrays of a history file (the npz written by History.write)."""
    with np.load(path, allow_pickle=False) as f:
        return {k: f[k] for k in ("t", "delta", "h", "flux", "theta_deg")}


def theta_stop_of(result):
    stop = getattr(result, "theta_stop", None)
    return result.stats["theta_stop"] if stop is None else stop


def test_every_example_is_tested():
    tested = {"bed_formation", "cross_section", "eps_sensitivity", "paper_figures",
              "regime_map", "stopping_angle", "tilt", "wall_friction_laws"}
    assert {p.stem for p in EXAMPLES.glob("*.py")} == tested | {"tutorial"}


def test_bed_formation(tmp_path):
    """The DEM preparation: no bed while the slope is steep (70 deg to t = 10, lowered to
    30 deg by t = 20); then a bed appears and grows towards, without passing, the steady
    state's."""
    out = run_example("bed_formation", tmp_path)
    first = float(re.search(rf"bed first seen at t = ({FLOAT})", out).group(1))
    assert 20.0 < first < 60.0, first
    a = history(tmp_path / "history.npz")
    assert a["t"][-1] == pytest.approx(100.0)
    bed = np.isfinite(a["delta"])
    assert not bed[a["t"] <= 20.0].any()
    assert bed[np.argmax(bed):].all()             # once formed, the bed stays
    grown = a["delta"][bed]
    assert np.all(np.diff(grown) > -0.1), np.diff(grown).min()   # grows, to within a cell's noise
    steady = solve_steady(paper_case(25, 30, 30), cells=100)
    assert 0.5 * steady.delta < grown[-1] < steady.delta + 0.2, (grown[-1], steady.delta)
    assert np.all(a["delta"][bed] < a["h"][bed])
    assert (tmp_path / "bed.gif").stat().st_size > 0
    assert (tmp_path / "spacetime.png").stat().st_size > 0


def test_tilt(tmp_path):
    """Raised to 33 deg the bed erodes and the flux grows; lowered to 27 deg the bed grows:
    in each phase of the schedule the history moves towards the steady state of that slope
    (solved here), and those steady states are ordered with the slope."""
    out = run_example("tilt", tmp_path)
    a = history(tmp_path / "history.npz")
    steady = {th: solve_steady(paper_case(25, th, 30), cells=100) for th in (27, 30, 33)}
    assert steady[33].delta < steady[30].delta < steady[27].delta
    assert steady[33].flux > steady[30].flux > steady[27].flux

    def at(t):
        return int(np.argmin(np.abs(a["t"] - t)))

    # it starts from the steady state at 30 deg (printed and in the file)
    first = re.search(rf"t =\s+0\s+theta = 30.0\s+delta =\s+({FLOAT})\s+flux =\s+({FLOAT})", out)
    assert float(first.group(1)) == pytest.approx(steady[30].delta, abs=0.05)
    assert float(first.group(2)) == pytest.approx(steady[30].flux, rel=1e-3)
    # phases (start, end, slope): the tilt takes 10 time units, the slope then holds
    for start, end, theta in ((10, 150, 33), (160, 300, 30), (310, 450, 27)):
        i, j = at(start), at(end)
        assert a["theta_deg"][j] == pytest.approx(theta)
        for key in ("delta", "flux"):
            target = getattr(steady[theta], key)
            assert abs(a[key][j] - target) < abs(a[key][i] - target), (theta, key)
    assert (tmp_path / "spacetime.png").stat().st_size > 0


@pytest.mark.slow
def test_paper_figures(tmp_path):
    """The pseudo-time steady states and the BVP seeded by them agree (delta to within
    about a cell, h to 1 %); the gentler slope (25 deg) has the deeper bed."""
    out = run_example("paper_figures", tmp_path)
    rows = dict((m.group(1), tuple(map(float, m.groups()[1:]))) for m in re.finditer(
        rf"(\w+): pseudo-time delta ({FLOAT}) h ({FLOAT}) \| BVP delta ({FLOAT}) h ({FLOAT})", out))
    assert set(rows) == {"paper_M25_theta30_W30", "paper_M25_theta25_W30", "paper_M37_theta35_W20"}
    for name, (d_tr, h_tr, d_bvp, h_bvp) in rows.items():
        assert abs(d_tr - d_bvp) < 0.5, name
        assert h_bvp == pytest.approx(h_tr, rel=0.01), name
        assert 0 < d_tr < h_tr, name
    assert rows["paper_M25_theta25_W30"][0] > rows["paper_M25_theta30_W30"][0]
    for name in ("fig2_pressure_shear", "fig3_temperature", "fig4_velocity",
                 "fig5_volume_fraction", "overview"):
        assert (tmp_path / f"{name}.png").stat().st_size > 0, name


@pytest.mark.slow
def test_wall_friction_laws(tmp_path):
    """More wall friction, less flux: the constant mu_w = mu is at least the Jenkins law,
    which is at least Louge's law with C = 0.14, at every slip; the bumpy base slips and
    warms the base; the fit recovers the C the data were made with."""
    from ekt_transient import closures

    out = run_example("wall_friction_laws", tmp_path)
    flux = {}
    for m in re.finditer(rf"(\(\d+, \d+, \d+\))\s+(\w+)\s+({FLOAT})\s", out):
        flux[m.group(1), m.group(2)] = float(m.group(3))
    cases = {c for c, _ in flux}
    assert len(cases) == 3 and len(flux) == 9
    # Jenkins' min(k x, mu) >= mu (1 - exp(-0.14 x)) for all x >= 0 when k >= 0.14 mu
    assert closures.jenkins_wall_slope(0.88, 1.0) >= 0.14 * 0.5
    for c in cases:
        assert flux[c, "constant"] <= flux[c, "jenkins1992"] < flux[c, "louge"], c
    base = re.findall(rf"\(.*?\): ({FLOAT}) -> ({FLOAT}) \(.*?\), u\(0\) = ({FLOAT})", out)
    assert len(base) == 3
    for flat, bumpy, slip in base:
        assert float(bumpy) > float(flat) and float(slip) > 0
    fit = re.search(rf"recovered C = ({FLOAT}) \+- ({FLOAT})", out)
    value, error = map(float, fit.groups())
    assert 0 < error < 0.01 and abs(value - 0.25) < 4 * error, (value, error)
    for name in ("wall_friction_laws", "bumpy_base", "fit_C"):
        assert (tmp_path / f"{name}.png").stat().st_size > 0, name


@pytest.mark.slow
def test_eps_sensitivity(tmp_path):
    """The BVP with p continuous at the interface: the base carries the column's weight,
    no pressure jump, the flux of the pseudo-time steady state at N = 800 to 0.2 %, and the interface
    higher the later the collisional region is stopped; the paper's literal nu-continuity
    leaves a pressure jump."""
    out = run_example("eps_sensitivity", tmp_path)
    assert (tmp_path / "eps_sensitivity.png").stat().st_size > 10_000   # the gallery's thumbnail
    rows = {}
    for line in out.splitlines():
        m = re.match(rf"(.+?)\s+eps_i\s+(\S+)\s+delta\s+({FLOAT}).*flux\s+({FLOAT})"
                     rf"\s+p\(0\)/\(p_h\+M cos\) - 1 ({FLOAT})\s+jump ({FLOAT})", line)
        if m:
            rows[m.group(1)] = tuple(map(float, m.groups()[1:]))
    (fine,) = [v for k, v in rows.items() if k.startswith("pseudo-time")]
    p_cont = sorted(v for k, v in rows.items() if k.startswith("p-continuous"))
    nu_cont = [v for k, v in rows.items() if k.startswith("nu-continuous")]
    assert len(p_cont) >= 4 and nu_cont
    for _, _, flux, weight, jump in p_cont:
        assert flux == pytest.approx(fine[2], rel=2e-3)
        assert abs(weight) < 1e-6 and abs(jump) < 1e-9
    deltas = [v[1] for v in p_cont]                 # sorted by eps_i
    assert deltas == sorted(deltas)
    assert all(abs(jump) > 1e-3 for *_, jump in nu_cont)


@pytest.mark.slow
def test_stopping_angle(tmp_path):
    """theta_stop by its definitions: the end of each top's steady branch (arclength) is
    where the steady solver finds the flow stops (rest 0.5 deg below, its own branch end
    within 0.1 deg); the fixed-load flow lowered by the tilting table comes to rest below
    that branch end but within a degree (the flow lags the slope); a released packing
    starts flowing above it (hysteresis); the narrower channel stops at the steeper slope."""
    run_example("stopping_angle", tmp_path)
    rows = {r["W"]: r for r in json.loads((tmp_path / "stopping_angle.json").read_text())}
    assert set(rows) == {10.0, 30.0}
    for W, r in rows.items():
        for key, model in (("stop_branch_mfp", {"top": "mean_free_path"}),
                           ("stop_branch_fixed", {})):
            below = solve_steady(paper_case(37, r[key] - 0.5, W).with_model(**model), cells=50)
            # below the branch end: at rest with the fixed load, no state with the other
            assert below.regime == ("no state" if model else "rest"), (W, key, below.regime)
            assert theta_stop_of(below) == pytest.approx(r[key], abs=0.1), (W, key)
        assert r["stop_branch_fixed"] - 1.0 < r["stop_ramp_fixed"] < r["stop_branch_fixed"], r
        assert r["stop_branch_fixed"] < r["theta_start"] < 30.0, r
    assert rows[10.0]["stop_branch_mfp"] > rows[30.0]["stop_branch_mfp"]
    assert rows[10.0]["stop_ramp_fixed"] > rows[30.0]["stop_ramp_fixed"]
    assert (tmp_path / "stopping_angle.png").stat().st_size > 0


@pytest.mark.slow
def test_regime_map(tmp_path):
    """Along every line of theta the regimes come in the physical order, rest, then a bed,
    then no bed, with the flux growing with the slope; theta_stop falls between the last
    slope at rest and the first flowing one; the points of a line are what the steady solver
    gives for each case alone."""
    xr = pytest.importorskip("xarray")
    out = run_example("regime_map", tmp_path)
    counts = re.search(r"(\d+) cases in .*: (\{.*\})", out)
    ds = xr.open_dataset(tmp_path / "regime_map.nc").load()
    assert int(counts.group(1)) == ds.regime.size == 3 * 8 * 2
    assert "'': 0" in counts.group(2)              # no case failed
    order = {"rest": 0, "bed": 1, "no bed": 2}
    theta = ds.theta_deg.values
    for M in ds.M.values:
        for W in ds.W.values:
            line = ds.sel(M=M, W=W)
            rank = [order[str(r)] for r in line.regime.values]
            assert rank == sorted(rank), (M, W, rank)
            flowing = np.array(rank) > 0
            assert np.all(np.diff(line.flux.values[flowing]) > 0), (M, W)
            if not flowing.all():
                stop = float(np.nanmax(line.theta_stop.values))
                assert theta[~flowing].max() < stop < theta[flowing].min(), (M, W, stop)
    # Each flowing point of the line (M, W) = (25, 20) against solve_steady for that case
    # alone.  The sweep reaches a point by continuation from its steeper neighbour and may
    # end in the other of the two discrete steady states one cell apart (docs/model.md,
    # "Two discrete steady states"): the bed surface then agrees to a cell and the flux to
    # the discretisation error (5e-4 at 32 deg); otherwise it is the same state.
    line = ds.sel(M=25.0, W=20.0)
    same = 0
    for theta_deg in theta[line.regime.values.astype(str) != "rest"]:
        point = line.sel(theta_deg=theta_deg)
        alone = solve_steady(paper_case(25, theta_deg, 20), cells=100)
        assert str(point.regime.values) == alone.regime, theta_deg
        gap = abs(float(point.flux) / alone.flux - 1)
        if gap < 1e-6:
            same += 1
            continue
        cell = np.diff(alone.z)[np.searchsorted(alone.z, alone.delta)]
        assert abs(float(point.delta) - alone.delta) < cell, theta_deg
        assert gap < 2e-3, (theta_deg, gap)
    assert same >= 4, same
    for kind in ("all", "map", "flux", "scaling"):
        assert (tmp_path / f"regime_{kind}.png").stat().st_size > 0, kind


@pytest.mark.slow
def test_cross_section(tmp_path):
    """The cross-section at (25, 30 deg, 30) (--fast: N = 40, 3 columns across the half
    span) writes its figures and result, and its numbers are the solver's: the flux of
    the table equals that of the result file, the walls slow the flow (surface velocity
    at the wall below the centre's), and the fitted C lies where its own wall points put
    it (between the rolling slope's and zero)."""
    from ekt_transient.xsection.solve import CrossSectionResult

    out = run_example("cross_section", tmp_path)
    for name in ("fields.png", "span_averages.png", "wall_friction.png"):
        assert (tmp_path / name).stat().st_size > 10_000
    res = CrossSectionResult.read(tmp_path / "xsection_M25_theta30_W30.npz")
    row = re.search(rf"\(25, 30°, 30\)\s+({FLOAT})\s+({FLOAT})", out)
    assert float(row.group(2)) == pytest.approx(res.flux, abs=1e-4)
    assert res.u_h[-1] < res.u_h[0]
    C = float(re.search(rf"span-averaged u/T\^1/2\) = ({FLOAT})", out).group(1))
    assert 0.0 < C < 5.0
