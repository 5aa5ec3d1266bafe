"""The exact Jacobians of ``ekt_transient.jacobian`` against finite differences, in every
regime of the column, and the residuals of the fused calls against the kernels.

The oracle.  The coloured forward differences of ``kernels.steady_jacobian_fd`` /
``physical_jacobian_fd`` (steps 1e-7, 1e-9 for ln nu) are accurate only to ~1e-4 of a row's
largest entry: truncation where the closures are strongly curved (cells within ~1e-4 of
nu_c, G ~ 1/(nu_c - nu)) and roundoff in the cold-bed rows, whose terms are large against
their derivatives.  They are checked at that level.  The strict check uses central
differences of every unknown, Richardson-extrapolated (error O(h^4)), with h = 1e-3, 1e-4
and 1e-5 for logarithms and h (|u| + 1e-6) for velocities; for ln nu of the physical-time
state the step is also at most 1e-2 of the distance of nu to nu_c and to the cap nu_s(T),
so that no difference straddles a kink of the cell's own closures.  Of the three estimates
the closest is taken per entry: the larger steps lose to truncation near nu_c and at a
dense top, and straddle a kink of the closures that lies within ~1e-4 of the state (the
fixed-load state at (25, 25 deg, 30), N = 60: one-sided slopes of row 157 in column 161
differ by 20 % at 1e-4 and agree to 1e-4 at 1e-5, e.g. L = max(1, ...) of (2.8)), the
smallest to roundoff far from equilibrium; a wrong exact entry differs from all three.

The criterion.  An entry J_ij is compared relative to its row's scale,
|J_ij - J_fd,ij| <= 1e-6 max_j |J_fd,ij|: entries below 1e-6 of the row's largest are
negligible to Newton and are held to that absolute level.  The dense differences also
check the band structure (nothing outside the band).
"""
import math

import numpy as np
import pytest

from ekt_transient import closures as cl
from ekt_transient import jacobian, kernels
from ekt_transient.column import PHYSICAL, STEADY, Column
from ekt_transient.dynamics import PhysicalTimeProblem
from ekt_transient.pseudotime import ConvergenceError, PseudoTimeOptions, pseudo_time
from ekt_transient.steady import SteadyProblem

N = 60
TOL = 1e-6          # exact vs central differences, relative to the row scale
TOL_FORWARD = 1e-3  # exact vs the kernels' forward differences (their own accuracy)
REGIMES = ("collisional", "singular zone", "interface (0 < phi < 1)", "bed", "dilute top",
           "dense top")
WORST = {}          # steady/physical -> regime -> worst deviation (printed at the end)


# ------------------------------------------------------------------------- states
def steady_problem(case):
    return SteadyProblem(case, Column.graded(case.M, N, case.numerics.grading,
                                             math.cos(case.theta)), temperature_lag=100.0)


def steady_state(r):
    extra = {"ln_T_h": math.log(r.T[-1])} if "ln_T_h" in STEADY.extras else {}
    return STEADY.pack(N, ln_p=np.log(r.p[1:-1]), ln_T=np.log(r.T[1:-1]), u=r.u[1:-1], **extra)


def lifted_top_bed_cell(problem, x):
    """The top bed cell moved to p = 0.99 p_sat(T) at fixed p (the deposition trial of
    steady.py): nu inside the near-singular zone nu_s(T) < nu < nu_c, and 0 < phi < 1."""
    nu = problem.diagnostics(x)[2][:, kernels.NUCELL]
    k = int(np.nonzero(nu >= problem.prm[kernels.NUC])[0][-1])
    p_sat_1 = kernels.cell_pressure(problem.prm[kernels.NUC], 1.0, problem.prm)
    x = x.copy()
    STEADY.view(x, "ln_T")[k] = 2.0 * math.log(math.exp(STEADY.view(x, "ln_p")[k]) / (0.99 * p_sat_1))
    return x


@pytest.fixture(scope="module")
def steady_states(steady_solution):
    from ekt_transient import paper_case

    out = {}
    rng = np.random.default_rng(3)
    for c3 in [(25, 30, 30), (25, 25, 30), (37, 35, 20)]:
        case = paper_case(*c3)
        prob = steady_problem(case)
        x = steady_state(steady_solution(*c3, N))
        out[f"steady state {c3}"] = (prob, x)
        if c3 != (25, 30, 30):
            continue
        out["top bed cell in the singular zone"] = (prob, lifted_top_bed_cell(prob, x))
        xp = x.copy()
        for name, size in (("ln_p", 1e-3), ("ln_T", 0.05)):
            STEADY.view(xp, name)[:] += size * rng.standard_normal(N)
        STEADY.view(xp, "u")[:] *= 1.0 + 0.01 * rng.standard_normal(N)
        out["perturbed steady state"] = (prob, xp)
        out["loose packing"] = (prob, prob.loose_packing())
        try:
            pseudo_time(prob, prob.loose_packing(), PseudoTimeOptions(max_steps=25))
        except ConvergenceError as exc:
            out["after 25 pseudo-steps"] = (prob, exc.report["state"])
    return out


def as_physical(prob, x, v):
    """The physical-time state of a steady state vector (nu from its equation of state),
    with vertical velocities v."""
    nu = prob.diagnostics(x)[2][:, kernels.NUCELL]
    return PHYSICAL.pack(N, ln_nu=np.log(nu), ln_T=STEADY.view(x, "ln_T"),
                         u=STEADY.view(x, "u"), v=v, ln_T_h=STEADY.view(x, "ln_T_h"))


@pytest.fixture(scope="module")
def physical_states(steady_states):
    from ekt_transient import paper_case

    out = {}
    rng = np.random.default_rng(5)
    for c3 in [(25, 30, 30), (25, 25, 30)]:
        case = paper_case(*c3)
        tp = PhysicalTimeProblem.for_case(case, N)
        prob, x = steady_states[f"steady state {c3}"]
        out[f"steady state {c3} + random v"] = (tp, as_physical(prob, x,
                                                                1e-3 * rng.standard_normal(N)))
        if c3 != (25, 30, 30):
            continue
        out["loose packing"] = (tp, tp.loose_packing())
        y = tp.loose_packing()
        PHYSICAL.view(y, "v")[:] = 1e-2 * rng.standard_normal(N)
        out["loose packing + random v"] = (tp, y)
        lifted = steady_states["top bed cell in the singular zone"][1]
        out["top bed cell in the singular zone + random v"] = (
            tp, as_physical(prob, lifted, 1e-4 * rng.standard_normal(N)))
    return out


# ------------------------------------------------------------------------- tools
def dense(ab, lu, n):
    l, u = lu
    J = np.zeros((n, n))
    for j in range(n):
        for i in range(max(0, j - u), min(n, j + l + 1)):
            J[i, j] = ab[u + i - j, j]
    return J


def central(fun, x, steps):
    """Dense Richardson-extrapolated central differences (every unknown on its own)."""
    def quotient(j, h):
        xp, xm = x.copy(), x.copy()
        xp[j] += h
        xm[j] -= h
        return (fun(xp) - fun(xm)) / (2.0 * h)

    J = np.empty((x.size, x.size))
    for j in range(x.size):
        J[:, j] = (4.0 * quotient(j, 0.5 * steps[j]) - quotient(j, steps[j])) / 3.0
    return J


def regimes(nu, T, phi, prm, nu_h):
    """The regime of each cell (the two top cells: the top's, by nu_h)."""
    out = []
    for i in range(nu.size):
        nus = cl.singular_volume_fraction(T[i], prm[kernels.KN], prm[kernels.NUC], prm[kernels.CS])
        if i >= nu.size - 2:
            out.append("dense top" if nu_h > 0.3 else "dilute top")
        elif 0.0 < phi[i] < 1.0:
            out.append("interface (0 < phi < 1)")
        elif nu[i] >= prm[kernels.NUC]:
            out.append("bed")
        elif nu[i] > nus:
            out.append("singular zone")
        else:
            out.append("collisional")
    # a cell inside the singular zone counts there even when it also straddles (phi)
    for i in range(nu.size - 2):
        nus = cl.singular_volume_fraction(T[i], prm[kernels.KN], prm[kernels.NUC], prm[kernels.CS])
        if nus < nu[i] < prm[kernels.NUC]:
            out[i] = "singular zone"
    return out


def top_nu(problem, top):
    """nu_h of the top condition (the kernels leave it NaN for the fixed load)."""
    return problem.top_point(float(top[kernels.TOP_TH]))[0]


def deviation(Je, Jo):
    return np.abs(Je - Jo) / np.maximum(np.max(np.abs(Jo), axis=1), 1e-300)[:, None]


def check(kind, label, Je, oracles, lu, nvar, cells, J_forward):
    n = Je.shape[0]
    inside = dense(np.ones((sum(lu) + 1, n)), lu, n) > 0
    dev = np.min([deviation(Je, Jo) for Jo in oracles], axis=0)
    for Jo in oracles:   # the band holds everything
        assert np.all(Jo[~inside] == 0.0), f"{label}: entries outside the band"
    worst = WORST.setdefault(kind, {})
    for i in range(n):
        cell = min(i // nvar, len(cells) - 1)
        worst[cells[cell]] = max(worst.get(cells[cell], 0.0), float(dev[i].max()))
    i, j = np.unravel_index(np.argmax(dev), dev.shape)
    assert dev[i, j] <= TOL, (f"{label}: row {i} col {j}: exact {Je[i, j]:.9e}, central "
                              f"{[float(Jo[i, j]) for Jo in oracles]}, deviation {dev[i, j]:.2e}")
    fwd = deviation(Je, J_forward).max()
    assert fwd <= TOL_FORWARD, (label, fwd)


# ------------------------------------------------------------------------- tests
STEADY_LABELS = ["steady state (25, 30, 30)", "steady state (25, 25, 30)",
                 "steady state (37, 35, 20)", "top bed cell in the singular zone",
                 "perturbed steady state", "loose packing", "after 25 pseudo-steps"]
PHYSICAL_LABELS = ["steady state (25, 30, 30) + random v", "steady state (25, 25, 30) + random v",
                   "loose packing", "loose packing + random v",
                   "top bed cell in the singular zone + random v"]


def fused_steady(prob, x):
    n = x.size
    R, scale = np.empty(n), np.empty(n)
    cell = np.empty((N, kernels.NDIAG_CELL))
    face = np.empty((N + 1, kernels.NDIAG_FACE))
    top = np.empty(kernels.NTOP)
    ab = np.empty((sum(STEADY.bands) + 1, n))
    ok = jacobian.steady_residual_jacobian(x, prob.dm, prob.mc, prob.M, prob.prm, R, scale,
                                           cell, face, top, ab)
    return ok, R, scale, cell, face, top, ab


def check_steady(kind, label, prob, x):
    """The fused steady call at x: its residual is kernels.evaluate's bit for bit, and its
    Jacobian is the central differences' (and the kernels' forward differences')."""
    ok, R, scale, cell, face, top, ab = fused_steady(prob, x)
    assert ok
    # the residual, its scale and the diagnostics are those of kernels.evaluate, bit for bit
    R0, scale0, cell0, face0, top0 = prob.diagnostics(x)
    for a, b in ((R, R0), (scale, scale0), (cell, cell0), (face, face0), (top, top0)):
        assert np.array_equal(a, b, equal_nan=True)   # (the fixed load reports no nu_h)

    def residual(xx):
        out = np.empty(xx.size)
        kernels.steady_residual(xx, prob.dm, prob.mc, prob.M, prob.prm, out)
        return out

    is_u = np.zeros(x.size, bool)
    STEADY.view(is_u, "u")[:] = True
    oracles = [central(residual, x, np.where(is_u, h * (np.abs(x) + 1e-6), h))
               for h in (1e-3, 1e-4, 1e-5)]
    ab_fd = np.empty_like(ab)
    kernels.steady_jacobian_fd(x, prob.dm, prob.mc, prob.M, prob.prm, R, ab_fd)
    cells = regimes(cell[:, kernels.NUCELL], np.exp(STEADY.view(x, "ln_T")),
                    cell[:, kernels.PHI], prob.prm, top_nu(prob, top))
    check(kind, label, dense(ab, STEADY.bands, x.size), oracles, STEADY.bands, STEADY.n,
          cells, dense(ab_fd, STEADY.bands, x.size))


def check_physical(kind, label, tp, y):
    """The fused physical-time call at y, as :func:`check_steady`."""
    f = np.empty(y.size)
    ab = np.empty((sum(PHYSICAL.bands) + 1, y.size))
    assert jacobian.physical_rhs_jacobian(y, tp.dm, tp.mc, tp.M, tp.prm, f, ab)
    assert np.array_equal(f, tp.rhs(y))            # bit for bit kernels.physical_rhs
    nu, T, u, _ = tp.cell_states(y)
    cell, _, top = tp.state_terms(y)
    prm = tp.prm
    oracles = []
    for h in (1e-3, 1e-4, 1e-5):
        steps = np.empty(y.size)
        for name in PHYSICAL.fields + PHYSICAL.extras:
            PHYSICAL.view(steps, name)[:] = (h if name.startswith("ln_") else
                                             h * (np.abs(PHYSICAL.view(y, name)) + 1e-6))
        nus = np.array([cl.singular_volume_fraction(t, prm[kernels.KN], prm[kernels.NUC],
                                                    prm[kernels.CS]) for t in T])
        gap = np.minimum(np.abs(nu - prm[kernels.NUC]), np.abs(nu - nus))
        PHYSICAL.view(steps, "ln_nu")[:] = np.minimum(h, 1e-2 * gap / nu)
        oracles.append(central(tp.rhs, y, steps))
    cells = regimes(nu, T, cell[:, kernels.PHI], prm, top_nu(tp, top))
    ab_fd = np.empty_like(ab)
    kernels.physical_jacobian_fd(y, tp.dm, tp.mc, tp.M, prm, f, ab_fd)
    check(kind, label, dense(ab, PHYSICAL.bands, y.size), oracles, PHYSICAL.bands,
          PHYSICAL.n, cells, dense(ab_fd, PHYSICAL.bands, y.size))
    assert np.array_equal(tp.rhs_and_jacobian(y)[1], ab)


@pytest.mark.parametrize("label", STEADY_LABELS)
def test_steady_jacobian_matches_finite_differences(label, steady_states):
    check_steady("steady", label, *steady_states[label])


@pytest.mark.parametrize("label", PHYSICAL_LABELS)
def test_physical_time_jacobian_matches_finite_differences(label, physical_states):
    check_physical("physical time", label, *physical_states[label])


def test_every_regime_is_checked(steady_states, physical_states):
    """The states the Jacobian tests check meet every regime of the column, in both
    problems (computed here from the fixtures, so this test stands alone)."""
    met = {"steady": set(), "physical time": set()}
    for label in STEADY_LABELS:
        prob, x = steady_states[label]
        _, _, _, cell, _, top, _ = fused_steady(prob, x)
        met["steady"] |= set(regimes(cell[:, kernels.NUCELL], np.exp(STEADY.view(x, "ln_T")),
                                     cell[:, kernels.PHI], prob.prm, top_nu(prob, top)))
    for label in PHYSICAL_LABELS:
        tp, y = physical_states[label]
        nu, T, _, _ = tp.cell_states(y)
        cell, _, top = tp.state_terms(y)
        met["physical time"] |= set(regimes(nu, T, cell[:, kernels.PHI], tp.prm,
                                            top_nu(tp, top)))
    for kind, found in met.items():
        assert not set(REGIMES) - found, (kind, set(REGIMES) - found)
    print()
    for kind, worst in WORST.items():     # what the other tests of this run measured
        print(kind, {k: f"{v:.1e}" for k, v in sorted(worst.items())})


def test_outside_the_domain_the_fused_calls_say_so(steady_states):
    prob, x = steady_states["steady state (25, 30, 30)"]
    bad = x.copy()
    STEADY.view(bad, "ln_T")[3] = 800.0
    ok, R, *_, ab = fused_steady(prob, bad)
    assert not ok and np.all(np.isnan(R)) and not np.any(ab)
    tp = PhysicalTimeProblem.for_case(prob.case, N)
    y = tp.loose_packing()
    PHYSICAL.view(y, "u")[2] = np.nan
    f = np.empty(y.size)
    ab = np.empty((sum(PHYSICAL.bands) + 1, y.size))
    assert not jacobian.physical_rhs_jacobian(y, tp.dm, tp.mc, tp.M, tp.prm, f, ab)
    assert np.all(np.isnan(f)) and not np.any(ab)


# ------------------------------------------------------------------ model options
# every option of the [model] table, in both problems: its own steady state, that state
# perturbed, and (physical time) with random vertical velocities
OPTIONS = {"wall_friction = jenkins1992": {"model.wall_friction": "jenkins1992"},
           "wall_friction = constant": {"model.wall_friction": "constant"},
           "base = bumpy": {"model.base": "bumpy"},
           "base = bumpy, the bumpiest": {"model.base": "bumpy", "model.base_bumpiness": 1.0,
                                          "model.base_restitution": 0.6},
           "base = bumpy, no bed": {"model.base": "bumpy"},
           "top = fixed_load": {"model.top": "fixed_load"},
           "top = fixed_load, low slope": {"model.top": "fixed_load", "model.top_load": 0.03}}
# the cases: (25, 30 deg, 30) over a bed; a shallow steep flow that reaches the base; a
# dense top at a low slope
OPTION_CASES = {"base = bumpy, no bed": (10, 40, 30), "top = fixed_load, low slope": (25, 24, 30)}


@pytest.fixture(scope="module")
def option_states():
    from ekt_transient import paper_case, solve_steady

    out = {}
    rng = np.random.default_rng(11)
    for label, overrides in OPTIONS.items():
        case = paper_case(*OPTION_CASES.get(label, (25, 30, 30))).with_overrides(**overrides)
        prob = steady_problem(case)
        x = steady_state(solve_steady(case, cells=N))
        xp = x.copy()
        for name, size in (("ln_p", 1e-3), ("ln_T", 0.05)):
            STEADY.view(xp, name)[:] += size * rng.standard_normal(N)
        STEADY.view(xp, "u")[:] *= 1.0 + 0.01 * rng.standard_normal(N)
        tp = PhysicalTimeProblem.for_case(case, N)
        out[label] = (prob, x, xp, tp, as_physical(prob, xp, 1e-3 * rng.standard_normal(N)))
    return out


@pytest.mark.parametrize("label", list(OPTIONS))
def test_every_model_option_has_the_exact_jacobian(label, option_states):
    prob, x, xp, tp, y = option_states[label]
    assert prob.prm[kernels.WLAW] != 0 or prob.prm[kernels.BASE] != 0 or prob.prm[kernels.TOPC] != 0  # on
    nu = prob.diagnostics(x)[2][:, kernels.NUCELL]
    assert (nu[0] < prob.prm[kernels.NUC]) == label.endswith("no bed")    # the base's regime
    for state in (x, xp):
        check_steady(f"steady, {label}", label, prob, state)
    check_physical(f"physical time, {label}", label, tp, y)
