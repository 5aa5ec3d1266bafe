"""The cross-section (docs/cross_section.md): reduction to the column, decay of a lateral
perturbation, the Jacobian against finite differences, the lateral operator's order on a
manufactured solution, the x-momentum and energy budgets of a steady state, and the
half span against the full span."""
import math
import re

import numpy as np
import pytest

from ekt_transient import kernels as K
from ekt_transient import paper_case, solve_steady
from ekt_transient.column import STEADY, pack
from ekt_transient.pseudotime import PseudoTimeOptions, pseudo_time
from ekt_transient.xsection import kernels as XK
from ekt_transient.xsection.problem import CrossSection, column_case
from ekt_transient.xsection.solve import CrossSectionResult, make_result, solve_cross_section

CELLS = 40


def column_state(profile):
    return pack(profile.p[1:-1], profile.T[1:-1], profile.u[1:-1], profile.T[-1])


@pytest.fixture(scope="module")
def free_case():
    """(25, 25 deg, 30) with the fixed-load top: without wall friction the column still
    has a steady flowing state at 25 deg (it has none at 30)."""
    case = paper_case(25.0, 25.0, 30.0).with_model(top="fixed_load")
    profile = solve_steady(column_case(case), cells=CELLS)
    return case, profile


def perturbed(problem, x, amplitude=0.1):
    """x with a lateral perturbation of u (relative) and ln T."""
    x = x.copy()
    cols = problem.columns(x)
    shape = np.cos(math.pi * (problem.y + 0.5 * problem.W) / problem.W)
    cols[:, K.S_U:STEADY.n * problem.N:STEADY.n] *= (1.0 + amplitude * shape)[:, None]
    cols[:, K.S_LNT:STEADY.n * problem.N:STEADY.n] += amplitude * shape[:, None]
    return x


def test_frictionless_walls_reduce_to_the_column_and_a_perturbation_decays(free_case):
    """Frictionless, adiabatic walls: a lateral perturbation of the extruded column state
    relaxes back to the y-independent state, which is the column's with mu_w = 0 (the
    same discrete equations: to the solver tolerance, far inside tests/limits.py)."""
    case, profile = free_case
    problem = CrossSection(case, 5, CELLS, walls="free")
    x_col = column_state(profile)
    R, scale = problem.residual(problem.extrude(x_col))
    assert np.max(np.abs(R) / scale) < 1e-8          # the column state is steady here
    # and with the non-orthogonality corrections (the isobars do not tilt here)
    for tilt in (1, 2):
        R, scale = CrossSection(case, 5, CELLS, walls="free", tilt=tilt).residual(
            problem.extrude(x_col))
        assert np.max(np.abs(R) / scale) < 1e-8
    x0 = perturbed(problem, problem.extrude(x_col))
    R0, s0 = problem.residual(x0)
    assert np.max(np.abs(R0) / s0) > 1e-2            # the perturbation is not steady
    x, stats = pseudo_time(problem, x0, PseudoTimeOptions(tolerance=1e-10, dtau0=1.0))
    cols = problem.columns(x)
    spread = np.max(np.abs(cols - cols.mean(axis=0)), axis=0)
    assert np.max(spread) < 1e-6, np.max(spread)
    assert np.max(np.abs(cols - x_col[None, :])) < 1e-6
    res = make_result(problem, x, True)
    assert abs(res.flux - profile.flux) < 1e-6 * profile.flux


def test_jacobian_against_finite_differences(free_case):
    """The sparse Jacobian (column blocks exact, lateral blocks coloured) against full
    central differences of the residual, at a perturbed state with frictional walls."""
    case, profile = free_case
    N = 12
    problem = CrossSection(case.with_overrides(**{"case.inclination_deg": 30.0}), 4, N)
    from ekt_transient.steady import SteadyProblem, prolong_profile
    x = perturbed(problem, problem.extrude(prolong_profile(profile, SteadyProblem.for_case(
        problem.case, N))), 0.2)
    R, scale, J = problem.residual_and_jacobian(x)
    J = J.toarray()
    fd = np.empty_like(J)
    for k in range(x.size):
        h = 1e-6 * max(1.0, abs(x[k]))
        a, b = x.copy(), x.copy()
        a[k] += h
        b[k] -= h
        fd[:, k] = (problem.residual(a)[0] - problem.residual(b)[0]) / (2 * h)
    row_size = np.maximum(np.max(np.abs(fd), axis=1), 1e-300)[:, None]
    err = np.abs(J - fd) / row_size
    assert np.max(err) < 1e-6, np.max(err)
    # the lateral blocks are there (the walls and the lateral faces couple the columns)
    nc = problem.nc
    assert np.max(np.abs(J[:nc, nc:2 * nc])) > 0.0


def lateral_operator_error(ny):
    """Max error of the discrete lateral x-momentum term against the exact
    d/dy (eta du/dy) for u = cos(pi y / W) at a y-independent state (orthogonal grid):
    the row is per unit basal area, so it approximates dz d/dy (eta du/dy)."""
    case = paper_case(25.0, 30.0, 30.0)
    N = 10
    problem = CrossSection(case, ny, N, walls="free")
    p = 1.0 + np.linspace(5.0, 0.5, N)
    lnp = np.tile(np.log(p), (ny, 1))
    lnT = np.full((ny, N), math.log(0.5))
    y = problem.y[:, None]
    W = problem.W
    u = np.cos(math.pi * y / W) * np.ones((1, N))
    Re, Rx, *_ = problem.lateral(lnp, lnT, u)
    nu = np.array([K.nu_of_pressure(a, 0.5, problem.col.prm) for a in p])
    eta = np.array([K.viscosity(a, 0.5, problem.col.prm) for a in nu])
    dz = problem.col.dm / nu
    exact = -dz[None, :] * eta[None, :] * (math.pi / W) ** 2 * np.cos(math.pi * y / W)
    inner = slice(1, ny - 1)      # the free boundary rows are first order in a ghost-free scheme
    return float(np.max(np.abs(Rx[inner] - exact[inner]) / np.max(np.abs(exact))))


def test_lateral_operator_is_second_order():
    """Manufactured solution for the lateral operator: the measured order of the
    interior error between Ny = 16 and 32 is 2."""
    e1, e2 = lateral_operator_error(16), lateral_operator_error(32)
    order = math.log(e1 / e2) / math.log(2.0)
    assert 1.9 < order < 2.1, (e1, e2, order)


@pytest.fixture(scope="module")
def wall_state():
    case = paper_case(25.0, 30.0, 30.0).with_model(top="fixed_load")
    column = solve_steady(case, cells=CELLS)
    res, problem, x = solve_cross_section(case, 3, CELLS, half=True, start=column)
    return case, column, res, problem, x


@pytest.mark.parametrize("tilt", [0, 2])
def test_steady_x_momentum_balance_and_energy_budget(wall_state, tilt):
    """Gravity = base + walls (+ top traction) to the solver tolerance, and the energy
    budget (production - dissipation + boundary fluxes) closes likewise; also with the
    non-orthogonality correction (tilt = 2), whose tilted-face fluxes telescope."""
    case, column, res, problem, x = wall_state
    if tilt:
        from ekt_transient.pseudotime import PseudoTimeStats
        from ekt_transient.xsection.solve import relax

        problem = CrossSection(case, problem.Ny, problem.N, half=True, tilt=tilt)
        x = relax(problem, x, PseudoTimeOptions(tolerance=1e-9, dtau0=1.0, max_steps=3000),
                  PseudoTimeStats())
        res = make_result(problem, x, True)
    col = problem.col
    X = problem.columns(x)
    gravity = base = top = production = dissipation = q_top = q_base = 0.0
    for j in range(problem.Ny):
        d = col.diagnostics(np.ascontiguousarray(X[j]))
        gravity += problem.col.M * col.prm[K.SIN] * problem.dy
        base += d.face[0, K.SFACE] * problem.dy
        top += d.face[-1, K.SFACE] * problem.dy
        q_top += d.face[-1, K.QFACE] * problem.dy
        q_base += d.face[0, K.QFACE] * problem.dy
        production += np.sum(d.cell[:, K.PROD]) * problem.dy
        dissipation += np.sum(d.cell[:, K.GAMMA]) * problem.dy
    lnp, lnT, u = problem.cell_fields(x)
    Re, Rx, Se, Sx, diag = problem.lateral(lnp, lnT, u)
    dz = res.z * 0.0 + np.array([col.diagnostics(np.ascontiguousarray(X[j])).cell[:, K.DZ]
                                 for j in range(problem.Ny)])
    wall = np.sum(diag[-1, :, XK.LSW] * dz[-1])
    # the half span carries half of the gravity; the mirror plane carries nothing
    imbalance = gravity + top - base - wall
    assert abs(imbalance) < 1e-6 * gravity, (gravity, base, wall, imbalance)
    assert wall > 0.0 and base > 0.0
    # energy: sum of the energy rows = (production + lateral production) - dissipation
    # - (q_top - q_base) + wall flux; the rows sum to ~0
    lateral_total = np.sum(Re) * problem.dy
    budget = production - dissipation - (q_top - q_base) + lateral_total
    scale = production + dissipation + abs(q_top) + np.sum(Se) * problem.dy
    assert abs(budget) < 1e-6 * scale, (budget, scale)


def test_half_span_equals_full_span_and_the_result_file_round_trips(wall_state, tmp_path):
    """The symmetric option is not an assumption: the full span from the same start finds
    the same state (symmetric to the solver tolerance) as the half span."""
    case, column, res_half, _, _ = wall_state
    res_full, _, x_full = solve_cross_section(case, 6, CELLS, start=column)
    assert abs(res_full.flux - res_half.flux) < 1e-6 * res_half.flux
    np.testing.assert_allclose(res_full.u[3:], res_half.u, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(res_full.u[:3][::-1], res_half.u, rtol=1e-6, atol=1e-9)
    path = tmp_path / "xs.npz"
    res_half.write(path)
    back = CrossSectionResult.read(path)
    assert back.flux == res_half.flux and back.walls == "jenkins" and back.half
    np.testing.assert_array_equal(back.u, res_half.u)


# ---------------------------------------------------------------- physical time
def test_physical_time_reduces_to_the_column_and_conserves_mass():
    """BDF2 on the cross-section (the same stepper, SuperLU factors) from the loose
    packing extruded across the span: with frictionless, adiabatic walls every column
    follows the column's own run (mu_w = 0) to the time-integration tolerance and the
    columns stay identical; each column's mass int nu dz = M to round-off at the end (it
    is carried by the Lagrangian cells: no lateral mass flux in this model)."""
    from ekt_transient.bdf2 import BDF2, TimeOptions
    from ekt_transient.dynamics import PhysicalTimeProblem
    from ekt_transient.xsection.dynamics import CrossSectionTime

    case = paper_case(25.0, 30.0, 30.0).with_model(top="fixed_load")
    N, t_end = 12, 2.0
    column = PhysicalTimeProblem.for_case(column_case(case), N)
    y0 = column.loose_packing()
    options = TimeOptions(rtol=1e-5)
    ref = BDF2.start(column, y0, 0.0, options).advance_to(t_end)
    problem = CrossSectionTime(case, 3, N, walls="free")
    end = BDF2.start(problem, problem.extrude(y0), 0.0, options).advance_to(t_end)
    Y = problem.columns(end.y)
    assert np.max(np.abs(Y - Y[0][None, :])) < 1e-9
    u_ref = ref.y[K.T_U:4 * N:4]
    u = Y[1, K.T_U:4 * N:4]
    assert np.max(np.abs(u - u_ref)) < 1e-3 * np.max(np.abs(u_ref)), np.max(np.abs(u - u_ref))
    nu = np.exp(Y[:, K.T_LNNU:4 * N:4])
    mass = np.sum(nu * (problem.col.dm[None, :] / nu), axis=1)
    np.testing.assert_allclose(mass, case.M, rtol=1e-13)
    # with frictional walls the columns part: the walls slow the outer ones
    walls = CrossSectionTime(case, 3, N, half=True)
    end = BDF2.start(walls, walls.extrude(y0), 0.0, options).advance_to(0.5)
    Yw = walls.columns(end.y)
    assert Yw[-1, K.T_U + 4 * (N - 1)] < Yw[0, K.T_U + 4 * (N - 1)]


def test_physical_time_jacobian_against_finite_differences():
    """The physical-time sparse Jacobian against full central differences of f."""
    from ekt_transient.dynamics import PhysicalTimeProblem
    from ekt_transient.xsection.dynamics import CrossSectionTime

    case = paper_case(25.0, 30.0, 30.0).with_model(top="fixed_load")
    N = 10
    problem = CrossSectionTime(case, 3, N, half=True)
    y0 = PhysicalTimeProblem.for_case(column_case(case), N).loose_packing()
    y = problem.extrude(y0)
    cols = problem.columns(y)
    cols[:, K.T_U:4 * N:4] = np.linspace(0.5, 3.0, N)[None, :] * np.array([1.0, 0.9, 0.7])[:, None]
    cols[:, K.T_LNT:4 * N:4] += np.array([0.0, -0.2, 0.3])[:, None]
    f, J = problem.rhs_and_jacobian(y)
    J = J.toarray()
    fd = np.empty_like(J)
    for k in range(y.size):
        h = 1e-6 * max(1.0, abs(y[k]))
        a, b = y.copy(), y.copy()
        a[k] += h
        b[k] -= h
        fd[:, k] = (problem.rhs(a) - problem.rhs(b)) / (2 * h)
    err = np.abs(J - fd) / np.maximum(np.max(np.abs(fd), axis=1), 1e-300)[:, None]
    assert np.max(err) < 1e-6, np.max(err)


# ---------------------------------------------------------------- case files and CLI
CASE_FILE = """[case]
mass_holdup = 25.0
inclination_deg = 30.0
wall_spacing = 30.0
[model]
top = "fixed_load"
[numerics]
cells = 40
[geometry]
kind = "cross_section"
span_cells = 3
"""


@pytest.mark.parametrize("line, message", [
    ("span_cells = 0", "geometry.span_cells = 0 is outside [1, inf)"),
    ('walls = "sticky"', "geometry.walls = 'sticky' is not one of: jenkins, free"),
    ("wall_restitution = 1.5", "geometry.wall_restitution = 1.5 is outside (0, 1]"),
    ("colour = 1", "unknown key geometry.colour"),
])
def test_geometry_table_is_validated(tmp_path, line, message):
    from ekt_transient.case import CaseError
    from ekt_transient.xsection.case import load_cross_section_case

    path = tmp_path / "bad.toml"
    key = line.split(" = ")[0]
    text = "\n".join(ln for ln in CASE_FILE.splitlines() if not ln.startswith(key + " "))
    path.write_text(text + "\n" + line + "\n")
    with pytest.raises(CaseError, match=re.escape(message)):
        load_cross_section_case(path)


def test_ekt_steady_dispatches_on_the_geometry(tmp_path, ekt):
    """`ekt steady` of a case file with [geometry] kind = "cross_section" writes a
    cross-section result; a bad [geometry] is exit 2 with a one-line error."""
    from ekt_transient.xsection.solve import CrossSectionResult

    (tmp_path / "xs.toml").write_text(CASE_FILE)
    done = ekt("steady", "xs.toml", "-o", "xs.npz", cwd=tmp_path)
    assert done.returncode == 0, done.stderr[-2000:]
    res = CrossSectionResult.read(tmp_path / "xs.npz")
    assert res.half and len(res.y) == 3 and res.converged
    (tmp_path / "bad.toml").write_text(CASE_FILE.replace("span_cells = 3", "span_cells = 0"))
    done = ekt("steady", "bad.toml", "-o", "bad.npz", cwd=tmp_path)
    assert done.returncode == 2
    assert "geometry.span_cells = 0 is outside [1, inf)" in done.stderr
    assert not (tmp_path / "bad.npz").exists()


@pytest.mark.slow
def test_grid_convergence_across_the_span():
    """(25, 30 deg, 30), N = 40, 3, 6 and 12 columns across the half span: the
    span-averaged flux and the mean bed surface converge, the flux at an observed order
    between 1.5 and 2.5 (the lateral operator is second order, the wall's half cell in
    series with the wall law too)."""
    case = paper_case(25.0, 30.0, 30.0).with_model(top="fixed_load")
    column = solve_steady(case, cells=CELLS)
    flux, delta = [], []
    for ny in (3, 6, 12):
        res, _, _ = solve_cross_section(case, ny, CELLS, half=True, start=column)
        flux.append(res.flux)
        delta.append(res.mean_delta)
    d1, d2 = flux[0] - flux[1], flux[1] - flux[2]
    order = math.log(abs(d1 / d2)) / math.log(2.0)
    assert 1.5 < order < 2.5, (flux, order)
    assert abs(delta[2] - delta[1]) < abs(delta[1] - delta[0]), delta


@pytest.mark.slow
def test_the_steady_state_is_a_rest_point_of_physical_time_and_attracts(wall_state):
    """The pseudo-time steady cross-section, converted to the physical-time unknowns, is a
    rest point of the physical-time right-hand side (to the steady tolerance), and a 5 %
    perturbation of u decays under BDF2 (monotonically at t = 0, 50, 100)."""
    from ekt_transient.bdf2 import BDF2, TimeOptions
    from ekt_transient.column import PHYSICAL
    from ekt_transient.xsection.dynamics import CrossSectionTime, steady_state_of

    case, column, res, steady, x = wall_state
    N = steady.N
    tp = CrossSectionTime(case, steady.Ny, N, half=True)
    X = steady.columns(x)
    Y = np.empty((steady.Ny, tp.nc))
    for j in range(steady.Ny):
        xj = np.ascontiguousarray(X[j])
        nu = steady.col.diagnostics(xj).nu
        Y[j] = PHYSICAL.pack(N, ln_nu=np.log(nu), ln_T=STEADY.view(xj, "ln_T"),
                             u=STEADY.view(xj, "u"), v=0.0, ln_T_h=xj[-1])
    y0 = Y.ravel()
    R, scale = steady.residual(steady_state_of(tp, y0))
    assert np.max(np.abs(R) / scale) < 1e-8
    assert np.max(np.abs(tp.rhs(y0))) < 1e-6
    y = y0.copy()
    tp.columns(y)[:, K.T_U:4 * N:4] *= 1.05
    u0 = Y[:, K.T_U:4 * N:4]
    gaps = [float(np.max(np.abs(tp.columns(y)[:, K.T_U:4 * N:4] - u0)))]
    stepper = BDF2.start(tp, y, 0.0, TimeOptions())
    for t in (50.0, 100.0):
        stepper.advance_to(t)
        gaps.append(float(np.max(np.abs(tp.columns(stepper.y)[:, K.T_U:4 * N:4] - u0))))
    assert gaps[0] > gaps[1] > gaps[2] and gaps[2] < 0.3 * gaps[0], gaps


@pytest.mark.slow
def test_ekt_run_of_a_cross_section_case(tmp_path, ekt):
    """`ekt run` of a cross-section case marches it in physical time and writes the
    history and the final state; the column's history options are refused (exit 2)."""
    (tmp_path / "xs.toml").write_text(CASE_FILE.replace("cells = 40", "cells = 20"))
    done = ekt("run", "xs.toml", "--t-end", "1", "-o", "h.npz", cwd=tmp_path)
    assert done.returncode == 0, done.stderr[-2000:]
    with np.load(tmp_path / "h.npz") as f:
        assert str(f["kind"]) == "cross_section_history"
        assert f["t"][-1] == pytest.approx(1.0) and f["final_u"].shape == (3, 20)
        assert np.all(np.diff(f["t"]) > 0)
    done = ekt("run", "xs.toml", "--t-end", "1", "--snapshots", "5", "-o", "h2.npz",
               cwd=tmp_path)
    assert done.returncode == 2 and "--snapshots" in done.stderr
    assert not (tmp_path / "h2.npz").exists()
