"""The EKT closures: limits, continuity across nu_c, derivatives, the singular layer."""
import math

import numpy as np
import pytest

from ekt_transient import closures as c

E, EPS, KN, NUC, AEL = 0.88, 0.645, 2.94e6, 0.587, 0.0006


def rel(a, b):
    return abs(a - b) / max(abs(a), abs(b))


@pytest.mark.parametrize("e", [0.6, 0.88, 0.95, 1.0])
def test_J_and_M_tend_to_their_dense_limits(e):
    for G, tol in [(1e4, 1e-3), (1e8, 1e-7), (1e12, 1e-11)]:
        assert rel(c.J_of(G, e), c.J_inf(e)) < tol
        assert rel(c.Mcond_of(G, e), c.Mcond_inf(e)) < tol
    # and they are genuinely different at moderate G (the test could fail)
    assert rel(c.J_of(2.0, e), c.J_inf(e)) > 1e-2


@pytest.mark.parametrize("T", [1e-6, 1e-3, 1.0])
def test_collisional_laws_meet_bed_laws_at_nu_c(T):
    nu = NUC - 1e-14  # G ~ 1e14: collisional limit
    du = 0.37
    checks = [
        (c.p_coll(nu, T, E, KN, NUC), c.p_bed(NUC, T, E, KN, NUC, AEL)),
        (c.s_coll(nu, T, du, E, KN, NUC), c.s_bed(NUC, T, du, E, KN, NUC, AEL)),
        (c.gamma_coll(nu, T, c.L_c(NUC, EPS), E, EPS, KN, NUC), c.gamma_bed(NUC, T, EPS, KN, NUC)),
        (c.conductivity_coll(nu, T, E, KN, NUC), c.conductivity_bed(NUC, E, KN)),
    ]
    for coll, bed in checks:
        assert rel(coll, bed) < 1e-6
    # a little further from nu_c they differ: the check has teeth
    assert rel(c.p_coll(NUC - 1e-4, T, E, KN, NUC), c.p_bed(NUC, T, E, KN, NUC, AEL)) > 1e-3


def central(f, x, h):
    return (f(x + h) - f(x - h)) / (2 * h)


@pytest.mark.parametrize("nu", [0.05, 0.2, 0.39, 0.41, 0.5, 0.58])
def test_analytic_derivatives_match_central_differences(nu):
    h = 1e-6 * min(nu, NUC - nu)
    assert rel(c.chi0_nu(nu, NUC), central(lambda x: c.chi0(x, NUC), nu, h)) < 1e-7
    assert rel(c.G_nu(nu, NUC), central(lambda x: c.G_of(x, NUC), nu, h)) < 1e-7
    G, Gn = c.G_of(nu, NUC), c.G_nu(nu, NUC)
    assert rel(c.f1_nu(nu, G, Gn, E),
               central(lambda x: c.f1_of(x, c.G_of(x, NUC), E), nu, h)) < 1e-7
    for T in (1e-4, 0.5):
        assert rel(c.dp_dnu_coll(nu, T, E, KN, NUC),
                   central(lambda x, T=T: c.p_coll(x, T, E, KN, NUC), nu, h)) < 1e-6
        assert rel(c.dp_dT_coll(nu, T, E, KN, NUC),
                   central(lambda x: c.p_coll(nu, x, E, KN, NUC), T, 1e-6 * T)) < 1e-6
        assert rel(c.dp_dT_bed(NUC + 0.01, T, E, KN),
                   central(lambda x: c.p_bed(NUC + 0.01, x, E, KN, NUC, AEL), T, 1e-6 * T)) < 1e-6


def test_chi0_is_C1_at_the_blend_point():
    below, above = 0.4 - 1e-12, 0.4 + 1e-12
    assert rel(c.chi0(below, NUC), c.chi0(above, NUC)) < 1e-10
    assert rel(c.chi0_nu(below, NUC), c.chi0_nu(above, NUC)) < 1e-9
    # the second derivative does jump (the blend is C1, not C2): the test resolves the kink
    d2 = lambda x: central(lambda y: c.chi0_nu(y, NUC), x, 1e-7)
    assert rel(d2(0.4 - 1e-5), d2(0.4 + 1e-5)) > 1e-3


def test_dilute_limit_is_ideal_gas():
    for nu in (1e-6, 1e-4):
        for T in (0.01, 1.0):
            assert rel(c.p_coll(nu, T, E, KN, NUC), nu * T) < 10 * nu
            assert c.chi0(nu, NUC) == pytest.approx(1.0, rel=3 * nu)


def test_wall_friction_is_odd_and_saturates():
    assert c.wall_friction(2.0, 0.5, 0.5, 0.14) == -c.wall_friction(-2.0, 0.5, 0.5, 0.14)
    assert c.wall_friction(1e6, 1.0, 0.5, 0.14) == pytest.approx(0.5)
    assert c.wall_friction(0.0, 1.0, 0.5, 0.14) == 0.0


def test_L_c_and_decay_length():
    assert c.L_c(NUC, EPS) == pytest.approx(2.126, abs=1e-3)
    kappa = c.conductivity_bed(0.6, E, KN)
    gamma = c.gamma_bed(0.6, 1.0, EPS, KN, NUC)
    assert math.sqrt(kappa / gamma) == pytest.approx(1.4, abs=0.05)


def singular_gap(T):
    """Bisect for the gap nu_c - nu where the (3.4) denominator changes sign."""
    lo, hi = 1e-12, 1e-3  # denominator < 0 at lo, > 0 at hi
    assert c.nu_slope_denominator(NUC - lo, T, E, KN, NUC) < 0
    assert c.nu_slope_denominator(NUC - hi, T, E, KN, NUC) > 0
    for _ in range(200):
        mid = math.sqrt(lo * hi)
        if c.nu_slope_denominator(NUC - mid, T, E, KN, NUC) > 0:
            hi = mid
        else:
            lo = mid
    return math.sqrt(lo * hi)


@pytest.mark.parametrize("T", [1e-6, 1e-4, 1e-2, 1.0])
def test_denominator_of_nu_slope_changes_sign_just_below_nu_c(T):
    gap = singular_gap(T)
    # where docs/model.md says: within ~1e-6 of nu_c at bed-surface temperatures (T ~ 1e-3);
    # the gap grows like T^1/2 (next test), so hot states reach ~3e-5
    assert 1e-9 < gap < 5e-5
    if T <= 1e-2:
        assert gap < 5e-6
    # ... at a pressure 0.984 of the saturated bed pressure, whatever T
    ratio = c.p_coll(NUC - gap, T, E, KN, NUC) / c.p_saturated(T, E, KN, NUC)
    assert ratio == pytest.approx(0.984, abs=1e-3)


def test_singular_gap_scales_like_sqrt_T():
    # G w is fixed at the singular point and G ~ 2 nu_c / gap, so gap ∝ w = T^1/2
    g1, g2 = singular_gap(1e-6), singular_gap(1e-2)
    assert g2 / g1 == pytest.approx(100.0, rel=0.02)


def test_pressure_is_continuous_and_increasing_through_nu_c():
    T = 1e-4
    nus = np.linspace(0.3, NUC + 0.01, 4001)
    p = np.array([c.pressure(nu, T, E, KN, NUC, AEL) for nu in nus])
    assert np.all(np.diff(p) > 0)
    below = c.pressure(NUC - 1e-13, T, E, KN, NUC, AEL)
    at = c.pressure(NUC, T, E, KN, NUC, AEL)
    assert rel(below, at) < 1e-6


def test_the_compiled_closures_are_the_python_ones():
    """The closures run as plain Python when called from Python (``_numba.subroutine``) and
    compiled inside the kernels: the two must be the same arithmetic, bit for bit, in both
    regimes, at the cap, in a cold bed and at 300 random states (a Python-only construct,
    e.g. an integer division, would differ here; so did x ** 3, which Python rounds once
    and Numba as two products).  The start of ln T_h (``kernels.top_temperature``, plain
    Python) relies on it."""
    import numba

    c_s = c.singular_constant(E, KN, NUC)

    def all_of(nu, T, du):
        return (c.transport_derivatives(nu, T, E, KN, NUC, AEL)
                + c.nu_flux_coefficient_derivatives(min(nu, 0.586), T, E, KN, NUC)
                + c.gamma_coll_derivatives(min(nu, 0.586), T, du, E, EPS, KN, NUC)
                + (c.volume_fraction_of_pressure(c.pressure(nu, T, E, KN, NUC, AEL), T, E, KN,
                                                 NUC, AEL),
                   c.capped_volume_fraction(nu, T, KN, NUC, c_s),
                   c.singular_volume_fraction(T, KN, NUC, c_s),
                   c.shear_viscosity(nu, T, E, KN, NUC, AEL), c.conductivity(nu, T, E, KN, NUC),
                   c.nu_slope_denominator(min(nu, 0.586), T, E, KN, NUC),
                   c.wall_friction(du, math.sqrt(T), 0.5, 0.14)))

    compiled = numba.njit(all_of)
    rng = np.random.default_rng(0)
    states = [(0.05, 2.0, 0.3), (0.45, 0.1, 0.7), (0.5869, 1e-4, 0.01), (NUC, 1e-9, 0.0),
              (0.5875, 1e-21, 1e-8)]
    states += [(rng.uniform(0.001, 0.6), math.exp(rng.uniform(-50.0, 3.0)), rng.uniform(0.0, 3.0))
               for _ in range(300)]
    for nu, T, du in states:
        py, jit = all_of(nu, T, du), compiled(nu, T, du)
        assert len(py) == len(jit) == 23
        for k, (a, b) in enumerate(zip(py, jit)):
            assert a == b, (k, nu, T, du, a, b)
