"""The routes to a steady state: one solve of a case as an object, :class:`~ekt_transient.routes.SteadySolve`.

A steady state is reached from the loose packing by pseudo-time relaxation (the direct
route), carried up through finer columns (grid sequencing).  Where the direct relaxation
stalls or jams, the other routes are tried: a deep bed from the state of a shallower one
(:meth:`SteadySolve.deep_bed`), stepping in theta from a steeper slope
(:meth:`SteadySolve.step_in_theta`, the steady analogue of the DEM preparation), and,
where that flowing branch ends above the target slope, the column at rest
(:meth:`SteadySolve.at_rest`).  Where a case may have more than one steady state (a dense
top near the end of the flowing branch, or no direct relaxation), the answer is the state
on the fast arm (:meth:`SteadySolve.on_fast_arm`: the branch followed down in theta from a
steep flow by continuation, :func:`fast_arm`, once per process), and theta_stop that
branch's first fold.  :func:`~ekt_transient.routes.solve_steady` is
``SteadySolve(case, ...).solve()``.

Public API (what ``sweep``, ``branch``, ``controller`` and ``fit`` use):

* :class:`SteadySolve` and its route methods, with :meth:`SteadySolve.from_neighbour` for
  a study that carries one state to the next;
* :func:`relax` (one relaxation with its regime trials), :func:`relax_from` (the same and
  the deposition rule), :func:`trial_options` (the step control of a start close to its
  solution), :func:`deposition_branch`, :func:`jammed` and :func:`rest_result`;
* :class:`RoutesExhausted`, :class:`BranchEnd`;
* :func:`fast_arm` (:class:`FastArm`) and ``ARM_NU``, the top density above which a case
  may have more than one steady state.

SteadyProblem (steady.py) -> SteadySolve -> Profile.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace

import numpy as np

from . import kernels
from ._typing import Progress
from .bdf2 import TimeStats
from .case import Case
from .column import STEADY, Column, pack, unpack
from .errors import BranchEnd, ConvergenceError, RoutesExhausted, StallError  # noqa: F401  (re-exported)
from .problem import ColumnProblem
from .pseudotime import PseudoTimeOptions, PseudoTimeStats, pseudo_time
from .results import Profile
from .steady import SteadyProblem, coarse_levels, prolong, prolong_profile

__all__ = ["SteadySolve", "relax", "relax_from", "trial_options", "deposition_branch", "jammed",
           "rest_result", "no_state_result", "default_options", "RoutesExhausted", "BranchEnd",
           "FastArm", "fast_arm", "ARM_NU", "solve_steady"]

SHALLOW_HOLDUP = 30.0    # deep beds start from this hold-up's state, its bed extended
PHYSICAL_TIME = 3000.0   # the last route: physical time from the loose packing to this
PHYSICAL_EVERY = 20.0    # ... with snapshots this far apart (the expansion test's cadence)
PHYSICAL_CELLS = 50      # ... on at most this many cells
LN_T_FLOOR = -600.0      # ln T below which the kernels' T (and its powers) leave doubles
BASE_LAYER_MASS = 4.0    # the part of a bed next to the base that the base bends
FIT_MASS = 4.0           # ... and the part above it the extrapolation is fitted over
STALL_STEPS = 300        # pseudo-steps without halving the residual: stalled (see relax)
NEAR_STEADY = 0.1        # a stall below this residual is a cell caught at a regime kink
THETA_START_STEP = 3.0   # degrees between the steeper slopes tried as starts
THETA_START_MAX = 60.0   # steepest start tried
THETA_STEP_MIN = 0.05    # theta steps below this: the flowing branch has ended
DENSE_END = 0.5          # nu_h of a credible end of the flowing branch (it ends at nu_c)
NEAR_STEPS = 80          # pseudo-steps allowed to a theta step (from a close state)
TRIAL_STEPS = 200        # ... and to a regime trial (relax)
TRIAL_STALL = 50
FINE_STALL = 100         # stall window on the finer grid levels (they start close)
FINE_TRUST = 1e3         # ... and the pseudo-step up to which a rising residual is taken
FINE_GROWTH = 2.0        # ... and the growth of the pseudo-step while the residual holds
NEAR_STALL = 40
ARM_NU = 0.45            # nu_h above which a case may have more than one steady state
ARM_REFERENCE = tuple(30.0 + 3.0 * k for k in range(11))   # slopes the fast arm starts from
ARM_DILUTE = 0.3         # ... with a top this dilute (a single steady state there)
ARM_EXTRA = 12           # points traced past the fast arm's first fold (the other arm)
ARM_JUMP = 1.5           # a relaxed state whose top velocity is off the arm's by more


# ------------------------------------------------------------------ one relaxation
def default_options(case: Case) -> PseudoTimeOptions:
    """The pseudo-time step control of ``case``: its tolerance and max_steps."""
    return PseudoTimeOptions(tolerance=case.numerics.tolerance,
                             max_steps=case.numerics.max_steps)


def trial_options(options: PseudoTimeOptions, dtau0: float | None = None) -> PseudoTimeOptions:
    """A start next to a steady state (a cell moved across the regime switch, a
    neighbouring parameter's state): a long first pseudo-step (``dtau0``, default
    ``options.dtau_refined``) and a short budget, so that a wrong start fails fast."""
    return replace(options, dtau0=options.dtau_refined if dtau0 is None else dtau0,
                   max_steps=min(options.max_steps, TRIAL_STEPS), stall_steps=TRIAL_STALL)


def _stalling(options: PseudoTimeOptions) -> PseudoTimeOptions:
    """The options with stall detection on (a stall is reported early, with its state)."""
    return replace(options, stall_steps=options.stall_steps or STALL_STEPS)


def _accumulate(total: PseudoTimeStats, stats: PseudoTimeStats) -> None:
    """Add a later relaxation's statistics to the run's."""
    total.steps += stats.steps
    total.rejected += stats.rejected
    total.newton_iterations += stats.newton_iterations
    total.residual = stats.residual
    total.history.extend(stats.history)
    total.regime_trials += stats.regime_trials


def _saturated_pressure_per_root_T(problem: SteadyProblem) -> float:
    """p_sat(T) / T^1/2 = P(nu_c, 1): the saturated pressure is proportional to T^1/2."""
    return kernels.cell_pressure(problem.prm[kernels.NUC], 1.0, problem.prm)


def _with_cell_on_side(problem: SteadyProblem, x, k: int, ratio: float):
    """The state with cell k moved across the regime switch at fixed p: its T set so that
    p = ratio p_sat(T) (ratio < 1: collisional side, > 1: bed side)."""
    p, T, u, T_h = unpack(x)
    T = T.copy()
    T[k] = (p[k] / (ratio * _saturated_pressure_per_root_T(problem))) ** 2
    return pack(p, T, u, T_h)


def _top_bed_cell(problem: SteadyProblem, x) -> int | None:
    """Index of the highest cell on the bed side (nu >= nu_c), None without a bed."""
    bed = np.nonzero(problem.diagnostics(x).nu >= problem.prm[kernels.NUC])[0]
    return int(bed[-1]) if bed.size else None


def relax(problem: SteadyProblem, x0, options: PseudoTimeOptions, total: PseudoTimeStats,
          progress=None):
    """Pseudo-time relaxation from ``x0`` with stall detection; returns the steady state.

    A relaxation that stalls close to steady (residual < NEAR_STEADY) has a cell caught at
    the kink of the regime switch (nu within ~1e-5 of nu_c, neither regime's steady state
    reached): that cell, and its neighbours, are moved to the bed side and then to the
    collisional side (T changed at fixed p) and relaxed again; the first that converges is
    kept.  ``total`` accumulates the statistics of every relaxation.  Raises
    ConvergenceError (a StallError far from steady) when nothing converges."""
    options = _stalling(options)
    try:
        x, st = pseudo_time(problem, x0, options, progress=progress)
        _accumulate(total, st)
        return x
    except StallError as exc:
        stalled = exc
    if stalled.report.get("residual", 1.0) > NEAR_STEADY:
        raise stalled
    x_stalled = stalled.report["state"]
    nu = problem.diagnostics(x_stalled).nu
    worst = int(stalled.report["cell"])
    gap = np.abs(nu - problem.prm[kernels.NUC])
    near = [k for k in np.argsort(gap)[:3]] + [worst]
    options_near = trial_options(options)
    for k in dict.fromkeys(int(k) for k in near):
        for ratio in (1.01, 0.99):
            try:
                x, st = pseudo_time(problem, _with_cell_on_side(problem, x_stalled, k, ratio),
                                    options_near, progress=progress)
            except ConvergenceError:
                continue
            _accumulate(total, st)
            total.regime_trials += 1
            return x
    raise stalled


def deposition_branch(problem: SteadyProblem, x, options: PseudoTimeOptions,
                      stats: PseudoTimeStats, max_moves: int = 3):
    """Of the discrete steady states that differ by the regime of the top bed cell, the
    lower one.

    Where the bed surface falls in the upper part of a cell, the discrete equations have
    two steady states one cell apart (docs/model.md, near-singular layer): that cell in the
    bed, or on the collisional side just above it.  A bed built by deposition (the DEM
    preparation, `ekt run --protocol dem`) settles into the lower one, erosion into the
    upper.  So the top bed cell is tried on the collisional side (its T raised until
    p = 0.99 p_sat): if the relaxation stays there, the lower state is kept; otherwise it
    returns to the same state and nothing changes.  ``stats`` accumulates the trials."""
    for _ in range(max_moves):
        k = _top_bed_cell(problem, x)
        if k is None or k == problem.N - 1:
            return x
        try:
            x_new, st = pseudo_time(problem, _with_cell_on_side(problem, x, k, 0.99),
                                    trial_options(options))
        except ConvergenceError:
            return x
        residual = stats.residual
        _accumulate(stats, st)    # the trial's work counts either way
        if _top_bed_cell(problem, x_new) != k - 1:
            stats.residual = residual
            return x     # back to the same state (or somewhere else): no fold here
        x = x_new
    return x


def relax_from(problem: SteadyProblem, x0, options: PseudoTimeOptions | None = None,
               stats: PseudoTimeStats | None = None):
    """The steady state of ``problem`` relaxed from a close state ``x0`` (a neighbouring
    parameter's steady state), with the regime trials of :func:`relax` and the deposition
    rule (:func:`deposition_branch`).  What a study that carries one state vector to the
    next needs (``fit``).  Raises ConvergenceError."""
    options = options or default_options(problem.case)
    stats = stats if stats is not None else PseudoTimeStats()
    x = relax(problem, x0, options, stats)
    return deposition_branch(problem, x, options, stats)


def jammed(problem: SteadyProblem, x) -> bool:
    """The all-bed, nearly static pile (docs/model.md, more than one steady state): every
    cell in the bed and the top barely moving."""
    d = problem.diagnostics(x)
    return bool(np.all(d.nu >= problem.prm[kernels.NUC]) and d.top_u_h < 1e-3)


def rest_result(case: Case, cells: int, theta_stop: float | None,
                stats: PseudoTimeStats | TimeStats, route: str) -> Profile:
    """The column at rest: u = 0, T = 0, p hydrostatic with no top load, nu from the bed's
    elastic law p = a_el (nu - nu_c) k_n, every cell in the bed; s is left NaN (a static
    pile held by the sidewalls is statically indeterminate in this model).
    ``stats["theta_stop"]`` is ``theta_stop`` (NaN for None)."""
    column = Column.graded(case.M, cells, case.numerics.grading, math.cos(case.theta))
    mat = case.material
    cos_t = math.cos(case.theta)
    m = np.concatenate([[0.0], column.centres, [case.M]])
    p = cos_t * (case.M - m)
    stiffness = mat.elastic_coefficient * mat.stiffness
    nu = mat.critical_volume_fraction + p / stiffness
    # z = int dm / nu with nu linear in m: exact
    slope = cos_t / stiffness                       # -dnu/dm
    z = np.log(nu[0] / nu) / slope
    zero = np.zeros_like(z)
    problem = ColumnProblem(case, column)
    st = dict(cells=cells, steps=stats.steps, newton_iterations=stats.newton_iterations,
              rejected_steps=stats.rejected, wall_time=stats.wall_time, residual=0.0,
              theta_stop=float(theta_stop) if theta_stop is not None else math.nan)
    result = problem.make_profile(dict(z=z, nu=nu, u=zero, T=zero.copy(), p=p,
                                       s=np.full_like(z, math.nan), Q=zero.copy(), m=m),
                                  h=float(z[-1]), delta=float(z[-1]), p_h=0.0, converged=True,
                                  stats=st, solver="steady", route=route, label=case.name)
    result.regime = "rest"
    return result


def no_state_result(case: Case, cells: int, theta_stop: float | None,
                    stats: PseudoTimeStats, route: str) -> Profile:
    """The mean-free-path top below the end of its flowing branch (docs/model.md 10.3):
    no steady state and no state of rest (that top needs T_h = 2^1/2/(36 nu_h) > 0), so
    the result has no profiles (NaN) but the hold-up coordinate m and the hydrostatic p;
    regime "no state", ``stats["theta_stop"]`` the branch end."""
    result = rest_result(case, cells, theta_stop, stats, route)
    for key in ("z", "nu", "u", "T", "s", "Q"):
        setattr(result, key, np.full_like(np.asarray(result.m), math.nan))
    result.h = result.delta = result.p_h = math.nan
    result.regime = "no state"
    return result


def _extended_bed(shallow: Profile, problem: SteadyProblem):
    """A start for a deeper column: the shallow state as a function of the mass above a
    point (the flowing layer and the top of the bed), and below it the bed extended with
    ln T and ln u linear in that mass (fitted over the shallow bed away from the base,
    where the no-flux condition bends the profiles); p hydrostatic."""
    depth_s = shallow.M - np.asarray(shallow.m)          # mass above, from 0 (top) to M_s
    depth = problem.M - problem.mc
    keep = depth_s <= shallow.M - BASE_LAYER_MASS
    fit = (depth_s > shallow.M - BASE_LAYER_MASS - FIT_MASS) & keep
    lnT_s, lnu_s = np.log(shallow.T), np.log(np.maximum(shallow.u, 1e-300))
    slope_T = np.polyfit(depth_s[fit], lnT_s[fit], 1)[0]
    slope_u = np.polyfit(depth_s[fit], lnu_s[fit], 1)[0]
    edge = shallow.M - BASE_LAYER_MASS
    order = np.argsort(depth_s[keep])
    d_k, T_k, u_k = depth_s[keep][order], lnT_s[keep][order], lnu_s[keep][order]
    lnT = np.where(depth <= edge, np.interp(depth, d_k, T_k),
                   np.interp(edge, d_k, T_k) + slope_T * (depth - edge))
    lnu = np.where(depth <= edge, np.interp(depth, d_k, u_k),
                   np.interp(edge, d_k, u_k) + slope_u * (depth - edge))
    p = shallow.p_h + problem.prm[kernels.COS] * depth
    # ln T as it is: exp of a deep bed's ln T underflows to 0 (the state holds ln T)
    return STEADY.pack(problem.N, ln_p=np.log(p), ln_T=lnT, u=np.exp(lnu),
                       ln_T_h=math.log(float(shallow.T[-1])))


# ------------------------------------------------------------------ the fast arm
@dataclass
class FastArm:
    """The steady branch of one (M, W, model, grid) followed down in theta from a steep
    flow by continuation (:func:`fast_arm`): the DEM preparation's arm.

    ``thetas`` and ``states`` are its points from ``start`` down to its first fold,
    ``theta_stop`` (None when the trace reached its end without one); ``others`` the
    (theta, flux) of the points traced past that fold (the other arm, a creeping flow);
    ``stopped`` why the trace ended."""
    start: float
    theta_stop: float | None
    thetas: np.ndarray
    states: list
    fluxes: np.ndarray
    others: list
    stopped: str

    def other_flux(self, theta: float) -> float:
        """The flux of the other arm at ``theta`` (linear between its points; NaN where
        it does not reach)."""
        for (t0, f0), (t1, f1) in zip(self.others[:-1], self.others[1:]):
            if min(t0, t1) <= theta <= max(t0, t1):
                w = 0.0 if t1 == t0 else (theta - t0) / (t1 - t0)
                return f0 + w * (f1 - f0)
        return math.nan


_ARMS: dict = {}


def _arm_key(case: Case, cells: int) -> str:
    from .case import dump_toml
    return dump_toml(case.with_control(theta=45.0)) + f"\ncells={cells}"


FOLD_BISECTIONS = 8      # halvings of the bracket of a fold at a kink


def _bisect_fold(case: Case, cells: int, x: np.ndarray, theta: float, above: float) -> float:
    """The lowest slope, within (theta - (above - theta), theta], at which the state ``x``
    of the turning point ``theta`` (its neighbours on the branch at ``above`` and higher)
    still relaxes to a steady state next to it (top velocity within ARM_JUMP):
    FOLD_BISECTIONS halvings of that bracket, each a relaxation from ``x``."""
    problem = SteadySolve(case, cells, arms=False).problem(cells)
    u_ref = problem.diagnostics(x).top_u_h
    options = trial_options(default_options(case))

    def flows(t):
        problem.set_parameter("theta", t)
        try:
            x_t = relax(problem, x, options, PseudoTimeStats())
        except ConvergenceError:
            return False
        u = problem.diagnostics(x_t).top_u_h
        return problem.admissible(x_t) and max(u, u_ref) <= ARM_JUMP * max(min(u, u_ref), 1e-300)

    hi, lo = theta, theta - max(above - theta, 1e-6)
    if flows(lo):
        return lo
    for _ in range(FOLD_BISECTIONS):
        mid = 0.5 * (lo + hi)
        if flows(mid):
            hi = mid
        else:
            lo = mid
    return hi


def fast_arm(case: Case, cells: int) -> FastArm | None:
    """The fast arm of ``case``'s (M, W, model) on ``cells`` cells, computed once per
    process (cached): the first of ARM_REFERENCE (30, 33, ... deg) at which the direct
    relaxation gives a flow with a dilute top, then pseudo-arclength continuation in theta
    (``branch.trace``, no stability) down to its first fold and ARM_EXTRA points past it;
    a fold at a kink (the branch's turning point) is then located by bisection
    (``_bisect_fold``).  None when no reference slope flows so, or the trace fails."""
    key = _arm_key(case, cells)
    if key in _ARMS:
        return _ARMS[key]
    from .branch import TraceOptions, trace
    arm = None
    for theta in ARM_REFERENCE:
        start_case = case.with_control(theta=theta)
        try:
            start = SteadySolve(start_case, cells, arms=False).solve()
        except ConvergenceError:
            continue
        if start.regime == "rest" or not start.nu_h < ARM_DILUTE:
            continue

        def past_fold(records):
            thetas = [r["theta_deg"] for r in records]
            turns = [k for k in range(1, len(thetas) - 1)
                     if (thetas[k] - thetas[k - 1]) * (thetas[k + 1] - thetas[k]) < 0]
            return bool(turns) and len(thetas) - turns[0] > ARM_EXTRA
        try:
            branch = trace(start_case, "theta", theta, 0.5, cells=cells, stability=False,
                           options=TraceOptions(profiles=True, max_points=400, stop=past_fold,
                                                start_profile=start))
        except (ConvergenceError, ValueError):
            break
        folds = [f for f in branch.fold_details if f["kind"] == "fold"]
        end = folds[0]["index"] if folds else len(branch.points) - 1
        thetas = branch.values
        theta_stop = None
        if folds:
            theta_stop = folds[0]["value"]
            if theta_stop == thetas[end]:        # a fold at a kink: its turning point
                x_end = SteadyProblem.state_from_profile(branch.profiles[end])
                theta_stop = _bisect_fold(start_case, cells, x_end, float(thetas[end]),
                                          float(min(thetas[end - 1], thetas[end + 1])))
        arm = FastArm(start=theta, theta_stop=theta_stop,
                      thetas=thetas[:end + 1],
                      states=[SteadyProblem.state_from_profile(p)
                              for p in branch.profiles[:end + 1]],
                      fluxes=branch.column("flux")[:end + 1],
                      others=[(float(t), float(f)) for t, f in
                              zip(thetas[end:], branch.column("flux")[end:])],
                      stopped=branch.stopped)
        break
    _ARMS[key] = arm
    return arm


# ------------------------------------------------------------------ the solve
class SteadySolve:
    """One steady solve of ``case``: its grid levels, step options, statistics, clock,
    progress and flags, with one method per route.

    Parameters are those of :func:`~ekt_transient.routes.solve_steady`.

    Attributes
    ----------
    case : Case
    cells : int
        N of the result (the finest level).
    levels : list of int
        The grid sequence ending at ``cells`` (``[cells]`` without sequencing).
    options : pseudotime.PseudoTimeOptions
        The step control of every relaxation (the case's by default).
    stats : pseudotime.PseudoTimeStats
        The work of every relaxation of this solve (the result's ``stats``).
    started : float
        ``time.perf_counter()`` at construction (the result's ``wall_time`` counts from it).
    progress : callable or None
        Called after every pseudo-step.
    temperature_lag : float
    sequencing, deposition, routes : bool
    arms : bool
        Where more than one steady state may exist (a dense top, or no direct
        relaxation), give the one on the fast arm (:meth:`on_fast_arm`).
    """

    def __init__(self, case: Case, cells: int | None = None, progress: Progress | None = None,
                 options: PseudoTimeOptions | None = None, temperature_lag: float = 100.0,
                 sequencing: bool = True, deposition: bool = True, routes: bool = True,
                 arms: bool = True) -> None:
        self.case = case
        self.cells = cells or case.numerics.cells
        self.levels = coarse_levels(self.cells) if sequencing else [self.cells]
        self.options = options or default_options(case)
        self.stats = PseudoTimeStats()
        self.started = time.perf_counter()
        self.progress = progress
        self.temperature_lag = temperature_lag
        self.sequencing, self.deposition, self.routes = sequencing, deposition, routes
        self.arms = arms and routes
        self._deep_failed = False      # the deep-bed route is tried once per solve

    # -------------------------------------------------------------- helpers
    def problem(self, cells: int) -> SteadyProblem:
        """The steady problem of the case on its graded column of ``cells`` cells."""
        return SteadyProblem.for_case(self.case, cells, self.temperature_lag)

    def relax(self, problem: SteadyProblem, x0: np.ndarray,
              options: PseudoTimeOptions | None = None) -> np.ndarray:
        """:func:`relax` with this solve's options (or ``options``), statistics and
        progress."""
        return relax(problem, x0, options or self.options, self.stats, self.progress)

    def _clock(self) -> None:
        self.stats.wall_time = time.perf_counter() - self.started

    # -------------------------------------------------------------- the routes
    def solve(self) -> Profile:
        """The steady state of the case (see :func:`~ekt_transient.routes.solve_steady`):
        the direct route on the coarsest level and grid sequencing, with the other routes
        where the direct relaxation fails.  Raises ConvergenceError (RoutesExhausted when
        every route was tried)."""
        try:
            result = self.direct()
        except ConvergenceError as first:
            if not self.routes or self.case.M <= SHALLOW_HOLDUP or isinstance(first, RoutesExhausted):
                raise
            # the direct route failed on the finer levels: a deep bed from a shallow one
            deep = self.deep_bed()
            if deep is None:
                raise first from None
            result = deep
        if (self.arms and result.regime != "rest" and result.nu_h > ARM_NU
                and "fast arm" not in result.route):
            # near the end of the flowing branch: the one on the fast arm
            chosen = self.on_fast_arm()
            if chosen is not None:
                return chosen
        return result

    def direct(self) -> Profile:
        """Direct relaxation of the loose packing on the coarsest level (else, for a deep
        bed, :meth:`deep_bed`; else :meth:`step_in_theta`, or :meth:`at_rest` where
        the flowing branch ends above the slope), then :meth:`sequence`."""
        problem = self.problem(self.levels[0])
        route = "relaxation"
        try:
            x = self.relax(problem, problem.loose_packing())
            if jammed(problem, x):
                raise ConvergenceError("the relaxation jammed (the column came to rest)")
        except ConvergenceError as direct:
            if not self.routes:
                raise
            if self.case.M > SHALLOW_HOLDUP:
                result = self.deep_bed()
                if result is not None:
                    return result
            chosen = self.on_fast_arm() if self.arms else None
            if chosen is not None:
                return chosen
            try:
                x, theta_start = self.step_in_theta(problem)
            except BranchEnd as end:
                return self.at_rest(end.theta_stop, route="stepping in theta: branch"
                                    f" ends at {end.theta_stop:.2f} deg")
            except ConvergenceError as exc:
                if self.case.theta_deg + THETA_START_STEP <= THETA_START_MAX:
                    raise RoutesExhausted(f"{direct}; stepping in theta: {exc}",
                                          exc.report or direct.report) from None
                # steep: no steeper start to step down from.  The last route, physical time
                # from the loose packing, says whether there is a steady state to reach
                # (relaxed from where it got) or none (the column expanding without bound)
                answer, why = self.physical_time()
                if answer is not None:
                    return answer
                raise RoutesExhausted(f"{direct}; stepping in theta: {exc}; {why}",
                                      exc.report or direct.report) from None
            route = f"stepping in theta from {theta_start:g} deg"
        return self.sequence(problem, x, self.levels, route)

    def sequence(self, problem: SteadyProblem, x: np.ndarray, levels: list[int], route: str) -> Profile:
        """Grid sequencing: carry the converged state ``x`` of ``problem`` (on
        ``levels[0]``) up through the finer ``levels``, apply the deposition rule, and
        make the result."""
        for n in levels[1:]:
            fine = self.problem(n)
            # already close: start with a long pseudo-step, and let the residual rise on the
            # way up to a longer one (FINE_TRUST) while the bed surface moves to its cell on
            # this column (the only far part of the prolonged state)
            opts = self.options
            x = self.relax(fine, prolong(problem, x, fine),
                           replace(opts, dtau0=opts.dtau_refined, stall_steps=FINE_STALL,
                                   dtau_trust=max(opts.dtau_trust, FINE_TRUST),
                                   min_growth=max(opts.min_growth, FINE_GROWTH)))
            problem = fine
        if self.deposition:
            x = deposition_branch(problem, x, self.options, self.stats)
        self._clock()
        result = problem.to_result(x, True, self.stats, label=self.case.name, route=route)
        result.stats["levels"] = len(levels)
        result.stats["regime_trials"] = self.stats.regime_trials
        result.stats["route"] = route
        return result

    def step_in_theta(self, problem: SteadyProblem, start_step: float = THETA_START_STEP,
                      steepest: float = THETA_START_MAX) -> tuple[np.ndarray, float]:
        """The flowing state of ``problem`` at the case's slope on the branch the DEM
        preparation follows: relax the loose packing at a steeper slope (target + 3, + 6,
        ... deg), then lower the slope step by step, each state relaxed from the last
        (steps grow by 1.5 on success and halve on failure).  Returns (x, start angle);
        ``problem`` is left at the case's slope.  Raises BranchEnd when the steps fall
        below THETA_STEP_MIN above the target (the branch ends there: the flow stops), or
        ConvergenceError when no steeper start converges."""
        target_deg = self.case.theta_deg
        start = None
        theta = target_deg + start_step
        last_error = None
        while theta <= max(steepest, target_deg + start_step) + 1e-9 and start is None:
            problem.set_parameter("theta", min(theta, 89.0))
            try:
                x = self.relax(problem, problem.loose_packing())
                start = problem.theta_deg
            except ConvergenceError as exc:
                last_error = exc
                theta += start_step
        if start is None:
            problem.set_parameter("theta", target_deg)
            raise ConvergenceError(f"no steeper start converged up to {steepest:g} deg"
                                   f" ({last_error})", getattr(last_error, "report", {}))
        theta_ok, step = start, min(2.0, start - target_deg)
        # each step starts close to its solution: a short budget, so that a step beyond the
        # end of the branch fails fast
        opts = self.options
        near = replace(opts, dtau0=opts.dtau_refined, max_steps=min(opts.max_steps, NEAR_STEPS),
                       stall_steps=NEAR_STALL)
        while theta_ok > target_deg:
            trial = max(target_deg, theta_ok - step)
            problem.set_parameter("theta", trial)
            try:
                x_new = self.relax(problem, x, near)
            except ConvergenceError:
                step *= 0.5
                if step < THETA_STEP_MIN:
                    problem.set_parameter("theta", theta_ok)
                    nu_h = problem.top_point(problem.diagnostics(x).top_T_h)[0]
                    problem.set_parameter("theta", target_deg)
                    if nu_h < DENSE_END:
                        # the flowing branch ends where the top densifies towards nu_c; with a
                        # dilute top this is the stepping failing, not the branch ending
                        raise ConvergenceError(
                            f"stepping in theta from {start:g} deg stopped at"
                            f" {theta_ok:.2f} deg with a dilute top (nu_h = {nu_h:.3f})") from None
                    raise BranchEnd(f"the flowing branch ends near theta = {theta_ok:.2f} deg"
                                    f" (stepping from {start:g} deg could not go lower)",
                                    theta_ok, x) from None
                continue
            x, theta_ok = x_new, trial
            step *= 1.5
        return x, start

    def on_fast_arm(self) -> Profile | None:
        """The steady state on the fast arm (:func:`fast_arm`): the branch followed down in
        theta from a steep flow, at its first passage through the case's slope (the DEM
        preparation's state: pour steep, lower the slope); below its first fold
        (``theta_stop``) the column at rest.  The state is relaxed at the slope from the
        arm's nearest point (no deposition rule: the arm's own discrete state).  Its
        ``stats``: ``arm`` ("fast"), ``theta_stop``, ``other_flux`` (the flux of the other
        arm at this slope, NaN where it has none), also said in the route.  None when the
        arm is not known or does not reach this slope."""
        arm = fast_arm(self.case, self.cells)
        theta = self.case.theta_deg
        if arm is None or theta > arm.start:
            return None
        stop = arm.theta_stop
        if stop is not None and theta < stop:
            result = self.at_rest(stop, route=f"below the fold of the flowing branch followed"
                                  f" down from {arm.start:g} deg (theta_stop ="
                                  f" {stop:.4f} deg)")
            result.stats["arm"] = result.regime       # rest, or no state (mean free path)
            return result
        below = np.nonzero(arm.thetas <= theta)[0]
        if not below.size and stop is None:
            return None          # the trace ended above this slope without a fold
        # between the fold and the arm's lowest point: from that point
        k = int(below[0]) if below.size else len(arm.thetas) - 1
        i = k if k == 0 or theta - arm.thetas[k] < arm.thetas[k - 1] - theta else k - 1
        problem = self.problem(self.cells)
        try:
            x = self.relax(problem, arm.states[i], trial_options(self.options))
        except ConvergenceError:
            return None
        self._clock()
        other = arm.other_flux(theta)
        route = f"fast arm of the branch followed down from {arm.start:g} deg"
        if stop is not None:
            route += f" (theta_stop = {stop:.4f} deg)"
        if math.isfinite(other):
            route += f"; another steady state here: flux {other:.4g} (the arm past the fold)"
        result = problem.to_result(x, True, self.stats, label=self.case.name, route=route)
        flux_lo, flux_hi = sorted((float(arm.fluxes[k]), float(arm.fluxes[max(k - 1, 0)])))
        if not flux_lo / ARM_JUMP <= result.flux <= flux_hi * ARM_JUMP + 1e-12:
            return None          # relaxed off the arm
        result.stats.update(route=route, arm="fast", other_flux=other,
                            theta_stop=stop if stop is not None else math.nan,
                            levels=1, regime_trials=self.stats.regime_trials)
        return result

    def physical_time(self) -> tuple[Profile | None, str]:
        """Physical time from the loose packing (on at most PHYSICAL_CELLS cells, to
        PHYSICAL_TIME), where no steady route converged: a column found expanding
        without bound (controller.ExpansionCriterion) is the answer, regime "expanding"
        (no steady state); one that settles starts a relaxation on this solve's column.
        Returns (result or None, what happened)."""
        from .controller import RunFailed, RunOptions, run_history  # controller imports this module

        cells = min(self.cells, PHYSICAL_CELLS)
        # at the slope the steady state is sought at (a schedule's final angle)
        case = self.case.with_control(theta=self.case.theta_deg)
        try:
            history = run_history(case, PHYSICAL_TIME, cells=cells,
                                  options=RunOptions(every=PHYSICAL_EVERY))
        except RunFailed as exc:
            h = exc.history.diagnostics["h"]
            return None, (f"physical time (N = {cells}) from the loose packing failed at t ="
                          f" {exc.history.t[-1]:.4g} with h = {h[-1]:.4g} ({exc})")
        final = history.final
        assert final is not None, "run_history sets the final state"
        if final.regime == "expanding":
            final.route = f"physical time, N = {cells}: expanding"
            final.solver = "steady"
            final.stats["route"] = final.route
            self._clock()
            final.stats["wall_time"] = self.stats.wall_time
            return final, ""
        if final.regime == "rest":
            return None, f"physical time came to rest at t = {final.stats['t_stop']:.4g}"
        problem = self.problem(self.cells)
        try:
            x = self.relax(problem, prolong_profile(final, problem),
                           trial_options(self.options, dtau0=self.options.dtau_refined))
        except ConvergenceError as exc:
            return None, (f"physical time (N = {cells}) reached t = {PHYSICAL_TIME:g} with"
                          f" steady residual {final.stats['steady_residual']:.2e}, and the"
                          f" relaxation from there failed ({exc})")
        route = f"physical time to t = {PHYSICAL_TIME:g} (N = {cells}), then relaxation"
        return self.sequence(problem, x, self.levels[-1:], route), ""

    def deep_bed(self) -> Profile | None:
        """A deep, cold bed from the M = SHALLOW_HOLDUP state: the flowing layer does not
        depend on M (docs/model.md), so that state with its bed extended downwards starts
        next to the solution; where the shallow column is at rest, so is this one (same
        theta_stop).  None when this route does not work (it is tried once per solve)."""
        if self._deep_failed:
            return None
        shallow_case = self.case.with_control(M=SHALLOW_HOLDUP)
        try:
            shallow = SteadySolve(shallow_case, self.cells, self.progress, self.options,
                                  self.temperature_lag, self.sequencing, deposition=False).solve()
        except ConvergenceError:
            self._deep_failed = True
            return None
        if shallow.regime in ("rest", "no state"):
            return self.at_rest(shallow.stats["theta_stop"],
                                route=f"as for M = {SHALLOW_HOLDUP:g}: {shallow.route}")
        # on the finest level directly: the extension is close everywhere but at the base
        problem = self.problem(self.cells)
        x0 = _extended_bed(shallow, problem)
        ln_T_base = float(np.min(STEADY.view(x0, "ln_T")))
        if ln_T_base < LN_T_FLOOR:
            # T falls off exponentially with depth in the bed: past the floor the kernels
            # see T = 0, and no route can represent the state
            raise RoutesExhausted(
                f"a bed this deep (M = {self.case.M:g}) is beyond double precision: its"
                f" temperature falls off exponentially with depth, to T ~ e^{ln_T_base:.0f} at"
                f" the base (below e^{LN_T_FLOOR:.0f}); the flow above the bed does not depend"
                f" on M (docs/model.md): solve a shallower column (M = {SHALLOW_HOLDUP:g}"
                " to a few hundred)")
        try:
            x = self.relax(problem, x0,
                           replace(self.options, dtau0=self.options.dtau_refined))
        except ConvergenceError:
            self._deep_failed = True
            return None
        return self.sequence(problem, x, self.levels[-1:],
                             f"bed extended from M = {SHALLOW_HOLDUP:g}")

    def at_rest(self, theta_stop: float | None, route: str) -> Profile:
        """Below the end of the flowing branch (``theta_stop``): the column at rest
        (:func:`rest_result`) with this solve's statistics, or, with the mean-free-path
        top, which has no state of rest, no state (:func:`no_state_result`)."""
        self._clock()
        if self.case.model.top == "mean_free_path":
            return no_state_result(self.case, self.cells, theta_stop, self.stats, route=route)
        return rest_result(self.case, self.cells, theta_stop, self.stats, route=route)

    def from_neighbour(self, neighbour: Profile, dtau0: float) -> Profile | None:
        """The steady state relaxed from a neighbouring steady profile (another theta, W,
        M or N: :func:`~ekt_transient.steady.prolong_profile`), from a first pseudo-step
        ``dtau0``, with the deposition rule if the solve has it.  None when that
        relaxation fails or jams: the cold solve (:meth:`solve`) then decides."""
        problem = self.problem(self.cells)
        try:
            x = self.relax(problem, prolong_profile(neighbour, problem),
                           trial_options(self.options, dtau0=dtau0))
        except ConvergenceError:
            return None
        if jammed(problem, x):
            return None
        if self.deposition:
            x = deposition_branch(problem, x, self.options, self.stats)
        self._clock()
        return problem.to_result(x, True, self.stats, label=self.case.name,
                                 route=f"relaxed from theta = {neighbour.theta_deg:g} deg")


def solve_steady(case: Case, cells: int | None = None, progress: Progress | None = None,
                 options: PseudoTimeOptions | None = None,
                 temperature_lag: float = 100.0, sequencing: bool = True,
                 deposition: bool = True, routes: bool = True) -> Profile:
    """Relax the loose packing of ``case`` to its flowing steady state: the routes of
    :class:`SteadySolve`, ``SteadySolve(case, ...).solve()``.

    Parameters
    ----------
    case : Case
        The case (a slope schedule: its final angle).
    cells : int, optional
        Number of mass cells N (default ``case.numerics.cells``).
    progress : callable, optional
        Called after every pseudo-step, e.g. ``progress.Progress(...).pseudo``.
    options : pseudotime.PseudoTimeOptions, optional
        Step control (default: the case's tolerance and max_steps).
    temperature_lag : float
        Pseudo-time mass of the energy equation relative to the momentum equations: T is
        relaxed this much more slowly, so shear builds up before the column cools (the
        steady state does not depend on it).
    sequencing : bool
        Relax on a coarse column (<= 100 cells) first and carry the state up through
        columns of doubling N, each relaxed again: the same equations, a close start.
    deposition : bool
        Where the discrete equations have two steady states one cell apart, return the
        lower one (:func:`deposition_branch`): the one the DEM
        protocol of ``ekt run`` ends at.
    routes : bool
        When the relaxation from the loose packing stalls or jams, step in theta from
        a steeper slope (:meth:`SteadySolve.step_in_theta`, the
        steady analogue of the DEM preparation); where that branch ends above theta,
        return the column at rest (``regime = "rest"``, ``stats["theta_stop"]``).  False:
        the direct relaxation only.

    Returns
    -------
    Profile
        Converged profiles, headline numbers and statistics (``solver = "steady"``;
        ``route`` says how it was reached; ``regime`` is "bed", "no bed" or "rest").

    Raises
    ------
    pseudotime.ConvergenceError
        The relaxation did not converge; the message says where and why.
    """
    return SteadySolve(case, cells, progress=progress, options=options,
                       temperature_lag=temperature_lag, sequencing=sequencing,
                       deposition=deposition, routes=routes).solve()

