"""The steady routes' public API, one owner per control parameter (the problem's
set_parameter, its case and kernels together) and the parameter derivative of the
steady residual that the arclength continuation uses."""
import math
import re
from pathlib import Path

import numpy as np
import pytest

from ekt_transient import kernels, paper_case, read_result, solve_steady, write_result
from ekt_transient.case import CaseError, dump_toml, load_case
from ekt_transient.column import STEADY
from ekt_transient.pseudotime import PseudoTimeStats
from ekt_transient.steady import SteadyProblem

PACKAGE = Path(__file__).resolve().parent.parent / "ekt_transient"


@pytest.fixture(scope="module")
def steady_state():
    case = paper_case(25.0, 30.0, 30.0)
    r = solve_steady(case, cells=60)
    problem = SteadyProblem.for_case(case, 60)
    return problem, SteadyProblem.state_from_profile(r)


def rows(problem, R, name):
    """The rows of equation ``name`` (the steady layout: one per cell, as the unknowns)."""
    return STEADY.view(R, name)


def test_theta_derivative_is_exact_where_theta_enters_linearly(steady_state):
    """dR/dtheta (per degree): the z-momentum rows are -sin(theta) dm' and the x-momentum
    and energy rows below the top cell cos(theta) dm and 0 (theta enters them only
    through sin and cos); the top rows (tan theta in the top stress and flux) agree
    with a finite difference of the residual taken through set_parameter."""
    problem, x = steady_state
    dR = problem.parameter_derivative(x, "theta")
    th, per_deg = math.radians(30.0), math.pi / 180.0
    mc = problem.mc
    z_exact = -math.sin(th) * per_deg * np.append(mc[1:] - mc[:-1], -(problem.M - mc[-1]))
    np.testing.assert_allclose(rows(problem, dR, "ln_p"), z_exact, rtol=1e-7, atol=1e-12)
    np.testing.assert_allclose(rows(problem, dR, "u")[:-1], math.cos(th) * per_deg * problem.dm[:-1],
                               rtol=1e-7)
    np.testing.assert_allclose(rows(problem, dR, "ln_T")[:-1], 0.0, atol=1e-9)
    assert problem.theta_deg == 30.0 and problem.case.theta_deg == 30.0     # untouched
    h = 1e-5
    R0 = problem.residual(x)[0]
    problem.set_parameter("theta", 30.0 + h)
    fd = (problem.residual(x)[0] - R0) / h
    problem.set_parameter("theta", 30.0)
    top = [STEADY.n * problem.N - 2, STEADY.n * problem.N - 1, STEADY.n * problem.N]
    np.testing.assert_allclose(dR[top], fd[top], rtol=1e-4, atol=1e-9)
    assert np.any(np.abs(dR[top]) > 1e-6)       # the top rows do depend on theta


def test_W_derivative_is_the_wall_force_over_W(steady_state):
    """W enters only the wall friction 2 mu_w p dz / W of the x-momentum rows: dR/dW is
    wall_force / W there and 0 elsewhere."""
    problem, x = steady_state
    dR = problem.parameter_derivative(x, "W")
    wall = problem.diagnostics(x).cell[:, kernels.WALLF]
    np.testing.assert_allclose(rows(problem, dR, "u"), wall / 30.0, rtol=1e-8)
    assert np.all(rows(problem, dR, "ln_p") == 0.0) and np.all(rows(problem, dR, "ln_T") == 0.0)


def test_M_derivative_matches_a_finite_difference(steady_state):
    """dR/dM on the regraded column against a forward difference through with_mass."""
    problem, x = steady_state
    dR = problem.parameter_derivative(x, "M")
    h = 1e-6
    fd = (problem.with_mass(25.0 + h).residual(x)[0] - problem.residual(x)[0]) / h
    np.testing.assert_allclose(dR, fd, rtol=1e-3, atol=1e-6 * np.max(np.abs(dR)))


def test_set_parameter_moves_the_case_with_the_kernels(steady_state):
    problem, x = steady_state
    problem = SteadyProblem.for_case(problem.case, problem.N)
    problem.set_parameter("W", 40.0)
    assert problem.prm[kernels.WALL] == 40.0 and problem.case.W == 40.0
    problem.set_parameter("theta", 28.5)
    assert problem.theta_deg == 28.5 and problem.case.theta_deg == 28.5
    assert problem.prm[kernels.SIN] == math.sin(math.radians(28.5))
    profile = problem.to_result(x, True, PseudoTimeStats())
    assert profile.W == 40.0 and profile.theta_deg == 28.5
    assert dump_toml(problem.case) == profile.case_toml
    assert "wall_spacing = 40" in profile.case_toml and "inclination_deg = 28.5" in profile.case_toml
    with pytest.raises(CaseError, match="wall_spacing"):
        problem.set_parameter("W", 1.0)
    assert problem.prm[kernels.WALL] == 40.0 and problem.case.W == 40.0     # nothing changed
    with pytest.raises(ValueError, match="M sets the mass grid"):
        problem.set_parameter("M", 30.0)


def test_a_branch_in_W_labels_every_profile_with_its_W(tmp_path):
    """A branch in W: each point's profile, written and read back, says the W of the point
    (its W and its case_toml), and so does the point's record."""
    from ekt_transient.branch import TraceOptions, trace
    result = trace(paper_case(25.0, 30.0, 30.0), "W", 30.0, 36.0, cells=40, stability=False,
                   options=TraceOptions(ds=1.0, max_points=6, profiles=True))
    assert len(result.profiles) == len(result.points) >= 3
    Ws = result.column("W")
    assert Ws.max() > 31.0                  # the trace moved
    for k, (rec, profile) in enumerate(zip(result.points, result.profiles)):
        path = tmp_path / f"point{k}.npz"
        write_result(path, profile)
        back = read_result(path)
        assert back.W == rec["W"]
        toml = tmp_path / f"point{k}.toml"
        toml.write_text(back.case_toml)
        assert load_case(toml).W == rec["W"]
        assert load_case(toml).theta_deg == 30.0 and load_case(toml).M == 25.0


def test_no_module_imports_private_helpers_of_the_routes():
    """The routes' helpers with a leading underscore stay in routes.py, and the names the
    other modules take from ``routes`` are its stated public API (``__all__``)."""
    from ekt_transient import routes
    for path in PACKAGE.glob("*.py"):
        if path.name == "routes.py":
            continue
        for names in re.findall(r"from \.routes import \(?([^)\n]+)", path.read_text()):
            for name in (n.split("#")[0].strip() for n in names.split(",")):
                assert name in routes.__all__, (path.name, name)
    for path in PACKAGE.glob("*.py"):
        text = path.read_text()
        assert not re.search(r"from \.steady import[^\n]*\b(deposition_branch|rest_result|"
                             r"step_in_theta|relax_and_sequence|deep_route)\b", text), path


def test_diagnostics_have_names(steady_state):
    problem, x = steady_state
    d = problem.diagnostics(x)
    R, scale, cell, face, top = d                       # still a 5-tuple
    # (the fixed load's nu_h is NaN in the kernels: ColumnProblem.top_point computes it)
    assert np.array_equal(d.top_nu_h, top[kernels.TOP_NUH], equal_nan=True)
    assert d.top_u_h == top[kernels.TOP_UH]
    assert d.top_p_h == top[kernels.TOP_PH] and d.top_T_h == top[kernels.TOP_TH]
    np.testing.assert_array_equal(d.nu, cell[:, kernels.NUCELL])
    np.testing.assert_array_equal(R, problem.residual(x)[0])
