"""``ekt fit``: weighted least squares of material/model parameters against measured
profiles, with steady-state sensitivities.  The fit recovers a parameter from synthetic
data within its standard errors, its Jacobian is the derivative of re-solved steady states,
and bad input is refused in one line with exit 2."""
import json

import numpy as np
import pytest

from ekt_transient import paper_case, solve_steady
from ekt_transient.fit import FitError, bounds_of, fit, prepare, sample, sensitivities
from ekt_transient.io import MeasuredProfile, read_measured, write_measured

CASES = [(25, 30, 30), (37, 35, 20)]


def synthetic(C=0.25, noise=0.01, seed=1, heights=40, cells=200, fields=("u", "nu", "T")):
    """Profiles of ekt steady at wall_friction_constant = C at 40 heights, with relative
    Gaussian noise and its standard deviation."""
    rng = np.random.default_rng(seed)
    out = []
    for M, theta, W in CASES:
        truth = solve_steady(paper_case(M, theta, W, cells=cells).with_overrides(
            **{"material.wall_friction_constant": C}))
        out.append(sample(truth, np.linspace(0.5, 0.95 * truth.h, heights), fields, noise, rng,
                          label=f"M{M} theta{theta} W{W}"))
    return out


@pytest.fixture(scope="module")
def data():
    return synthetic()


def test_the_fit_recovers_C_within_two_standard_errors(data):
    r = fit(paper_case(25, 30, 30), data, ["wall_friction_constant"], ["u", "nu", "T"])
    assert r.start[0] == 0.14
    assert abs(r.values[0] - 0.25) < 2 * r.errors[0], (r.values, r.errors)
    assert 0 < r.errors[0] < 0.01
    assert r.sigma == "measured"
    assert 0.5 < r.chi2 / r.dof < 1.5          # 1 % noise, 1 % standard deviations
    assert set(r.residuals) == {d.label for d in data}
    assert r.steady_solves >= r.evaluations // 2 > 0


def test_two_parameters_report_their_correlation(data):
    r = fit(paper_case(25, 30, 30), data, ["wall_friction_constant", "effective_restitution"],
            ["u", "nu", "T"])
    assert r.correlation.shape == (2, 2)
    assert r.correlation[0, 1] == pytest.approx(r.correlation[1, 0])
    assert 0.0 < abs(r.correlation[0, 1]) < 1.0
    assert np.all(np.abs(r.values - [0.25, 0.645]) < 3 * r.errors)
    assert "correlation(wall_friction_constant, effective_restitution)" in r.summary()


@pytest.mark.parametrize("name,value", [("wall_friction_constant", 0.2), ("critical_volume_fraction", 0.59),
                                        ("elastic_coefficient", 0.0008), ("restitution_normal", 0.9),
                                        ("effective_restitution", 0.65)])
def test_the_jacobian_is_the_derivative_of_resolved_steady_states(data, name, value):
    """d(residuals)/dp from the sensitivities (dx/dp = -J^-1 dR/dp, and the profiles'
    own dependence on p at fixed state) equals a central difference of the residuals of
    steady states solved at p +- h, for parameters that enter only the residual (C, eps)
    and ones that also set nu, z and the stresses of a given state (nu_c, a_el, e_n)."""
    from ekt_transient.fit import with_parameters
    from ekt_transient.steady import SteadyProblem

    case = paper_case(25, 30, 30)
    runs, _ = prepare(case, data[:1], ["u", "nu", "T"])
    run = runs[0]

    def solved(v):
        return solve_steady(with_parameters(run.case, [name], [v]))

    base = solved(value)
    run.problem = SteadyProblem.for_case(with_parameters(run.case, [name], [value]),
                                         run.case.numerics.cells)
    run.x = SteadyProblem.state_from_profile(base)
    lo, hi = bounds_of([name], case)
    exact = sensitivities(run, [name], np.array([value]), lo, hi)[:, 0]
    h = 1e-4 * value
    fd = (run.observe(solved(value + h)) - run.observe(solved(value - h))) / (2 * h)
    assert np.max(np.abs(exact - fd)) < 2e-3 * np.max(np.abs(fd)), (name, np.max(np.abs(exact - fd)))


def test_a_parameter_at_its_bound_is_differentiated_inside_its_range(data):
    """e_t = 1 (its upper bound): a one-sided difference into [-1, 1], not a refusal."""
    case = paper_case(25, 30, 30).with_model(wall_friction="jenkins1992")
    runs, _ = prepare(case, data[:1], ["u"])
    run = runs[0]
    from ekt_transient.steady import SteadyProblem
    run.problem = SteadyProblem.for_case(run.case, run.case.numerics.cells)
    run.x = SteadyProblem.state_from_profile(solve_steady(run.case))
    lo, hi = bounds_of(["restitution_tangential"], case)
    column = sensitivities(run, ["restitution_tangential"], np.array([1.0]), lo, hi)[:, 0]
    assert np.all(np.isfinite(column)) and np.any(column != 0.0)


def test_a_parameter_that_does_not_enter_is_refused(data):
    """Under Louge's law e_t enters nothing (it enters eps only through the user's
    choice of eps, and Jenkins' (A 1)): its column of the Jacobian is zero."""
    with pytest.raises(FitError, match="restitution_tangential does not enter"):
        fit(paper_case(25, 30, 30), data, ["restitution_tangential"], ["u"])
    with pytest.raises(FitError, match="applies only to model.base = 'bumpy'"):
        fit(paper_case(25, 30, 30), data, ["base_bumpiness"], ["u"])


def test_measured_and_rms_weights_do_not_mix(data):
    mixed = [data[0], MeasuredProfile({k: v for k, v in data[1].columns.items() if k != "u_sd"},
                                      "no u_sd", meta=dict(data[1].meta))]
    with pytest.raises(FitError, match="for every fitted field of every file, or for none"):
        fit(paper_case(25, 30, 30), mixed, ["wall_friction_constant"], ["u", "nu"])


def test_measured_files_round_trip(tmp_path, data):
    path = tmp_path / "run.csv"
    write_measured(path, data[0])
    back = read_measured(path)
    assert back.control() == {"case.mass_holdup": 25.0, "case.inclination_deg": 30.0,
                              "case.wall_spacing": 30.0}
    for k, v in data[0].columns.items():
        assert np.array_equal(back.columns[k], v)


def test_ekt_fit_writes_the_fit_and_its_figure(tmp_path, ekt, data):
    files = []
    for k, d in enumerate(data):
        files += ["--data", write_measured(tmp_path / f"run{k}.csv", d)]
    material = tmp_path / "material.toml"      # no [case]: each data file names its run
    material.write_text("[material]\nwall_friction_constant = 0.14\n")
    proc = ekt("fit", material, *files, "--params",
               "wall_friction_constant", "--fields", "u,nu,T", "-o", tmp_path / "fit.json",
               "--figure", tmp_path / "fit.png", "--quiet")
    assert proc.returncode == 0, proc.stderr
    out = json.loads((tmp_path / "fit.json").read_text())
    assert out["params"] == ["wall_friction_constant"]
    assert abs(out["values"][0] - 0.25) < 2 * out["errors"][0]
    assert (tmp_path / "fit.png").stat().st_size > 10_000
    assert "wall_friction_constant = 0.25" in proc.stdout


@pytest.mark.parametrize("args,fragment", [
    (["--params", "stickiness"], "'stickiness' is not a fittable parameter; fittable: restitution_normal"),
    (["--params", "wall_friction_constant", "--fields", "u,q"], "--fields: 'q' is not a field"),
    (["--params", "wall_friction_constant", "--fields", "u,p"], "has no p column"),
    (["--params", "wall_friction_constant", "--max-evaluations", "1"], "did not converge in 1 evaluations"),
    (["--params", "wall_friction_constant", "-o", "fit.txt"], "must end in .json"),
])
def test_bad_fits_are_refused_in_one_line(tmp_path, ekt, data, args, fragment):
    d = tmp_path / "run.csv"
    write_measured(d, data[0])
    proc = ekt("fit", "--M", 25, "--theta", 30, "--W", 30, "--data", d, *args, "--quiet",
               cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and fragment in lines[0], proc.stderr
    assert not (tmp_path / "fit.json").exists()


def test_data_outside_the_column_or_without_its_run_is_refused(tmp_path, data):
    high = MeasuredProfile(dict(data[0].columns), "high", meta=dict(data[0].meta))
    high.columns["z"] = high.columns["z"] * 3.0
    with pytest.raises(FitError, match="lies above the column"):
        fit(paper_case(25, 30, 30), [high], ["wall_friction_constant"], ["u"])
    low = MeasuredProfile(dict(data[0].columns), "low", path="low.csv", meta=dict(data[0].meta))
    low.columns["z"] = low.columns["z"] - 1.0
    with pytest.raises(FitError, match="is below the base"):
        fit(paper_case(25, 30, 30), [low], ["wall_friction_constant"], ["u"])
    bare = MeasuredProfile(dict(data[0].columns), "bare", path="bare.csv", meta={"M": 25})
    with pytest.raises(FitError, match="no theta, W in its header"):
        fit(paper_case(25, 30, 30), [bare], ["wall_friction_constant"], ["u"])


def test_sample_then_fit_recovers_the_parameter_it_was_made_with(tmp_path, ekt):
    """``ekt fit CASE --sample -o data.csv`` (the case at C = 0.2), then ``ekt fit --data
    data.csv`` from the paper's C = 0.14: within two standard errors of 0.2."""
    case = tmp_path / "c02.toml"
    case.write_text("[case]\nmass_holdup = 25.0\ninclination_deg = 30.0\nwall_spacing = 30.0\n"
                    "[material]\nwall_friction_constant = 0.2\n")
    proc = ekt("fit", case, "--sample", "-o", tmp_path / "data.csv", "--quiet")
    assert proc.returncode == 0, proc.stderr
    assert "20 heights of u, nu, T" in proc.stdout and "seed 1" in proc.stdout
    proc = ekt("fit", "--data", tmp_path / "data.csv", "--params", "wall_friction_constant",
               "-o", tmp_path / "fit.json")
    assert proc.returncode == 0, proc.stderr
    assert "M, theta, W from its metadata" in proc.stderr
    out = json.loads((tmp_path / "fit.json").read_text())
    assert out["start"] == [0.14]
    assert abs(out["values"][0] - 0.2) < 2 * out["errors"][0], out


@pytest.mark.parametrize("suffix", [".csv", ".npz"])
def test_a_result_of_ekt_steady_is_fit_data(tmp_path, ekt, suffix):
    """What ``ekt steady -o`` writes is accepted by ``ekt fit --data``: its z, nu, u, T, p, s
    with its M, theta, W; Q and m are left out and the note says so."""
    result = tmp_path / f"run1{suffix}"
    proc = ekt("steady", "--M", 25, "--theta", 30, "--W", 30, "--cells", 50, "-o", result,
               "--quiet")
    assert proc.returncode == 0, proc.stderr
    proc = ekt("fit", "--data", result, "--params", "wall_friction_constant", "--cells", 50,
               "-o", tmp_path / "fit.json")
    assert proc.returncode == 0, proc.stderr
    note = (f"data file {result}: a result of ekt steady (M = 25, theta = 30, W = 30), columns"
            " z, nu, u, T, p, s; ignored Q, m")
    assert note in proc.stderr.splitlines()
    assert "Warning" not in proc.stderr          # chi2 = 0 leaves the correlations defined
    out = json.loads((tmp_path / "fit.json").read_text())
    assert abs(out["values"][0] - 0.14) < 1e-3
