"""The [model] options (docs/model.md, "Model options"): the defaults are the paper's bit for
bit, every mode honours an option and agrees with the others, and each option does what its
physics says (friction laws ordered pointwise order the fluxes; the bumpy base slips and
feeds the bed, and tends to the adiabatic, no-slip base in its limit)."""
import math

import numpy as np
import pytest
from limits import LIMITS, differences

from ekt_transient import closures, kernels, paper_case, solve_steady
from ekt_transient.column import pack
from ekt_transient.io import Profile
from ekt_transient.steady import SteadyProblem

LAWS = ("louge", "jenkins1992", "constant")


def arrays(r: Profile):
    return {k: np.asarray(getattr(r, k)) for k in ("z", "nu", "u", "T", "p", "s", "Q")}


def test_the_default_table_is_the_paper_bit_for_bit():
    case = paper_case(25, 30, 30, cells=100)
    a = solve_steady(case)
    b = solve_steady(case.with_model(wall_friction="louge", base="adiabatic"))
    for key, value in arrays(a).items():
        assert np.array_equal(value, arrays(b)[key]), key
    assert a.model_options == "" and b.model_options == ""
    assert "model:" not in a.summary()


def test_a_non_default_option_is_recorded_and_shown():
    r = solve_steady(paper_case(25, 30, 30, cells=100).with_model(wall_friction="jenkins1992"))
    assert r.model_options == "wall_friction = jenkins1992"
    assert r.summary().endswith("; model: wall_friction = jenkins1992")
    assert 'wall_friction = \'jenkins1992\'' in r.case_toml


def test_jenkins_slope_is_the_papers_a1():
    """(A 1): mu_w = min(3^1/2 (1 + e_t) / (7 (1 + e_n)) u / T^1/2, mu)."""
    k = closures.jenkins_wall_slope(0.88, 1.0)
    assert k == pytest.approx(math.sqrt(3) / 7 * 2 / 1.88, rel=1e-15)
    mu = 0.5
    for x, expected in ((1.0, k), (mu / k * 1.01, mu), (-1.0, -k)):
        assert closures.wall_friction_law(x, 1.0, closures.WALL_JENKINS, mu, 0.14, k, 0.5)[0] == \
            pytest.approx(expected, rel=1e-14)


def test_friction_laws_ordered_pointwise_order_the_fluxes():
    """Louge (C = 0.14) <= Jenkins (A 1) <= constant mu_w = mu at every u / T^1/2 (the
    constant law up to its stick width), so the flux falls in that order (at a fixed
    hold-up, more wall friction, slower flow)."""
    mu, C = 0.5, 0.14
    k = closures.jenkins_wall_slope(0.88, 1.0)
    law = closures.wall_friction_law
    for x in np.linspace(0.0, 20.0, 2001):
        louge = law(x, 1.0, closures.WALL_LOUGE, mu, C, k, mu)[0]
        jenkins = law(x, 1.0, closures.WALL_JENKINS, mu, C, k, mu)[0]
        constant = law(x, 1.0, closures.WALL_CONSTANT, mu, C, k, mu)[0]
        coulomb = mu if x > 0 else 0.0        # the constant law without its stick width
        assert louge <= jenkins + 1e-15 and jenkins <= coulomb, x
        if x >= 10 * closures.WALL_STICK_WIDTH:
            assert abs(constant - coulomb) <= mu * (closures.WALL_STICK_WIDTH / x) ** 2, x
    case = paper_case(25, 30, 30, cells=200)
    flux = [solve_steady(case.with_model(wall_friction=law)).flux for law in LAWS]
    assert flux[0] > flux[1] > flux[2] > 0.0


def test_the_constant_law_takes_its_coefficient():
    case = paper_case(25, 30, 30, cells=100)
    low = solve_steady(case.with_model(wall_friction="constant", wall_friction_coefficient=0.3))
    high = solve_steady(case.with_model(wall_friction="constant", wall_friction_coefficient=0.5))
    assert low.flux > 1.5 * high.flux


def test_the_bumpy_base_slips_and_feeds_the_bed():
    """A Richman-type base: slip u(0) > 0, the energy flux Q(0) = S u_s - D into the column
    (here a source: the base heats the bed, as the DEM of the paper's section 4 shows), and
    the steady energy budget closes: production - dissipation + Q(0) - Q(h) = 0."""
    case = paper_case(25, 30, 30, cells=200)
    flat = solve_steady(case)
    bumpy = solve_steady(case.with_model(base="bumpy"))
    assert flat.u[0] == 0.0 and flat.Q[0] == 0.0
    assert bumpy.u[0] > 0.0 and bumpy.Q[0] > 0.0
    assert bumpy.T[0] > 100.0 * flat.T[0]
    # the flowing layer hardly moves: the base acts on the bed
    assert abs(bumpy.u_top / flat.u_top - 1) < 1e-3
    prob = SteadyProblem.for_case(case.with_model(base="bumpy"), 200)
    x = pack(bumpy.p[1:-1], bumpy.T[1:-1], bumpy.u[1:-1], bumpy.T[-1])
    _, _, cell, face, _ = prob.diagnostics(x)
    production, dissipation = np.sum(cell[:, kernels.PROD]), np.sum(cell[:, kernels.GAMMA])
    fed = face[0, kernels.QFACE] - face[-1, kernels.QFACE]
    assert face[0, kernels.QFACE] == pytest.approx(bumpy.Q[0], rel=1e-6)
    assert abs(production - dissipation + fed) < 1e-7 * (production + dissipation + abs(fed))


def test_the_bumpy_base_tends_to_the_adiabatic_no_slip_base(monkeypatch):
    """S = a N u_s / w, D = b N w: a -> infinity (no slip) and b = 0 (elastic base, e_w = 1)
    is the paper's base.  Richman's geometry has no such limit (a <= 1.06 at theta_w = 90
    deg), so the coefficients are set directly: the state is the default's within 1e-8."""
    case = paper_case(25, 30, 30, cells=200)
    flat = solve_steady(case)
    monkeypatch.setattr(closures, "bumpy_base_coefficients", lambda *args: (1e14, 0.0))
    limit = solve_steady(case.with_model(base="bumpy"))
    for key in ("nu", "p", "s"):
        assert np.max(np.abs(getattr(limit, key) - getattr(flat, key))
                      / np.max(np.abs(getattr(flat, key)))) < 1e-8, key
    assert np.max(np.abs(np.log(limit.T / flat.T))) < 1e-8
    assert np.max(np.abs(limit.u - flat.u)) < 1e-8 * flat.u_top
    assert abs(limit.flux / flat.flux - 1) < 1e-8


@pytest.mark.slow
@pytest.mark.parametrize("model", [dict(wall_friction="jenkins1992"), dict(wall_friction="constant"),
                                   dict(base="bumpy"), dict(top="mean_free_path")],
                         ids=lambda m: ", ".join(m.values()))
def test_physical_time_ends_at_the_steady_state_of_each_option(model):
    """The DEM protocol (t = 3000) and the steady solver give the same state for each
    option at (25, 30 deg, 30), N = 200: every mode honours the option."""
    from ekt_transient.controller import run_history

    case = paper_case(25, 30, 30, cells=200).with_model(**model)
    steady = solve_steady(case)
    final = run_history(case, 3000.0, snapshots=5, protocol="dem").final
    assert final.model_options == steady.model_options != ""
    d = differences(final, steady)
    for key in ("p", "nu", "T_flow", "u", "delta", "h", "u_top", "flux"):
        assert d[key] <= 0.1 * LIMITS[key], (key, d[key])


@pytest.mark.slow
@pytest.mark.parametrize("model", [dict(wall_friction="jenkins1992"), dict(base="bumpy"),
                                   dict(top="mean_free_path")],
                         ids=lambda m: ", ".join(m.values()))
def test_the_bvp_honours_each_option(model):
    """The paper's two-region BVP with the option's closures and base conditions against
    the column at N = 400, within the steady-vs-BVP limits (tests/limits.py).  (The
    constant law holds the lower bed by the walls, s(0) -> 0: the limits, relative to
    s(0), do not apply there; docs/model.md.)"""
    from ekt_transient.bvp import solve_bvp_case

    case = paper_case(25, 30, 30, cells=400).with_model(**model)
    steady = solve_steady(case)
    bvp = solve_bvp_case(case, guess=steady)
    assert bvp.model_options == steady.model_options
    if "base" in model:
        assert bvp.u[0] == pytest.approx(steady.u[0], rel=0.02)
        assert bvp.T[0] == pytest.approx(steady.T[0], rel=LIMITS["T_bed"])
    d = differences(steady, bvp)
    for key, limit in LIMITS.items():
        assert d[key] <= limit, (key, d[key], limit)


def test_histories_and_checkpoints_from_before_the_options_still_load(tmp_path):
    """Files written before the base had options lack base_energy_flux: it was zero."""
    from ekt_transient.controller import run_history
    from ekt_transient.history import read_history
    from ekt_transient.io import load_npz, npz_bytes

    path = tmp_path / "h.npz"
    run_history(paper_case(25, 30, 30, cells=30), 1.0, snapshots=3).write(path)
    data = load_npz(path, "history")
    del data["base_energy_flux"]
    old = tmp_path / "old.npz"
    old.write_bytes(npz_bytes(data))
    h = read_history(old)
    assert np.array_equal(h["base_energy_flux"], np.zeros(3))
