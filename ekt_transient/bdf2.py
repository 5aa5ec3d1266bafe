"""Variable-step BDF2 in physical time with chord-Newton solves, as a stepper that
owns its state (:class:`~ekt_transient.bdf2.BDF2`,
:class:`~ekt_transient.bdf2.BDF2State`; scipy's ``integrate/_ivp/bdf.py`` is the
model), generic over a problem: :class:`~ekt_transient.bdf2.TimeProblem` is the
contract (``typing.Protocol``) it relies on, the linear algebra included (the problem's
``factor`` hook, :mod:`ekt_transient.linalg`).
"""
from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field
from typing import Any, Protocol

import numpy as np

from ._numba import jit
from .linalg import Factors
from .pseudotime import ConvergenceError


class TimeProblem(Protocol):
    """What :class:`BDF2` needs of a physical-time problem  mass * dy/dt = f(y)."""

    mass: np.ndarray     # 1 for a differential row, 0 for an algebraic one (a DAE of index 1)

    def set_time(self, t: float) -> None:
        """Make time-dependent data (a slope schedule) current for time t."""

    def rhs(self, y: np.ndarray) -> np.ndarray:
        """f(y); NaN for a state outside the problem's domain."""

    def rhs_and_jacobian(self, y: np.ndarray) -> tuple[np.ndarray, Any]:
        """(f, df/dy): f as :meth:`rhs` gives it and df/dy in the format the problem's
        :meth:`factor` takes (the column: LAPACK band storage), from one call."""

    def factor(self, J: Any, c: float, d: np.ndarray, w: np.ndarray | None = None,
               reuse: Any = None) -> Factors:
        """Factors (``linalg.Factors``) of diag(w) (diag(d) + c J), w = 1 when None;
        ``reuse``, factors an earlier call returned, may lend its storage (the BDF
        Newton matrix passes its last ones)."""

    def error_weights(self, y: np.ndarray, rtol: float) -> np.ndarray:
        """Inverse error tolerance per unknown."""

    def admissible(self, y: np.ndarray) -> bool:
        """Whether a converged step may be accepted."""

    def describe(self, row: int) -> tuple[str, int]:
        """(equation name, cell index) of a row."""


# floor of the chord iteration's contraction rate carried to the next step: a smaller
# measured rate is the round-off of an iteration that had converged (1e-13 on a linear
# problem), not the contraction, and carried it passed a first update 50x too large
RATE_FLOOR = 0.05


@dataclass
class TimeOptions:
    rtol: float = 1e-4               # local error per step, relative
    atol: np.ndarray | float = 1e-6  # absolute floor per unknown
    dt0: float = 1e-4
    dt_max: float = math.inf
    newton_tol: float = 1e-5         # on the Newton update, relative: the corrector stops at
                                     # newton_tol / rtol = 0.1 in the error norm (CVODE's
                                     # test: a tighter one costs iterations, not accuracy)
    max_newton: int = 12
    max_steps: int = 200000
    max_cuts: int = 20
    jacobian_age: int = 2            # steps a Jacobian is kept while Newton converges with it
    refactor: float = 0.3            # refactor the Newton matrix when beta dt changes by this
    newton_restart: bool = True      # on a failed chord iteration, one restart with J there
    pi_control: bool = True          # PI step-size control (else the elementary controller)
    pi_gains: tuple[float, float] = (1.0, 0.7)   # (a, b): dt *= 0.9 err^(-a/3) err_prev^(b/3)
    error_filter: bool = True        # the error estimate through (mass - gamma J)^-1 mass


@dataclass
class TimeStats:
    steps: int = 0
    rejected: int = 0
    newton_iterations: int = 0
    jacobians: int = 0               # Jacobian evaluations
    factorizations: int = 0          # LU factorizations of the Newton matrix
    newton_failures: int = 0         # rejected steps whose corrector failed (the rest
                                     # failed the error test)
    jump_steps: int = 0              # steps accepted over a jump (BDF2.step)
    wall_time: float = 0.0           # seconds spent in BDF2.advance_to


@dataclass
class BDF2State:
    """Where a :class:`BDF2` run stands: everything its next step depends on, so that a
    stepper built on it goes on as the run that reached it would.  A checkpoint is this
    state written out (:meth:`to_arrays`) and read back (:meth:`from_arrays`).

    The Newton matrix is not part of it: a stepper drops its Newton matrix at every
    stopping point (the end of :meth:`BDF2.advance_to`), so the next step evaluates its
    own there, as a stepper resumed from the state does.
    """

    t: float
    y: np.ndarray
    dt: float                           # the next step, before it is cut to a stopping point
    y_prev: np.ndarray | None = None    # None: the next step is the first (backward Euler)
    dt_prev: float | None = None
    ydot: np.ndarray | None = None      # slope of the BDF interpolant at t; None: f(y)
    err_prev: float | None = None       # the last accepted error estimate (PI control);
                                        # None: the elementary controller for one step
    stats: TimeStats = field(default_factory=TimeStats)   # counters of the whole run

    def to_arrays(self) -> dict[str, np.ndarray]:
        """The state as named arrays, None as an empty array or NaN (the integrator's
        part of a checkpoint; the counters as ``stats_<name>``)."""
        out = dict(t=np.asarray(self.t), dt=np.asarray(self.dt), y=self.y,
                   y_prev=self.y_prev if self.y_prev is not None else np.zeros(0),
                   dt_prev=np.asarray(self.dt_prev if self.dt_prev is not None else math.nan),
                   ydot=self.ydot if self.ydot is not None else np.zeros(0),
                   err_prev=np.asarray(self.err_prev if self.err_prev is not None else math.nan))
        for name, value in asdict(self.stats).items():
            out[f"stats_{name}"] = np.asarray(value)
        return out

    @classmethod
    def from_arrays(cls, data) -> BDF2State:
        """The state :meth:`to_arrays` wrote.  Checkpoints of earlier versions lack
        ``err_prev`` (the first step then takes the elementary controller) and the
        counters (they start from zero)."""
        def optional(key):
            value = float(data[key]) if key in data else math.nan
            return None if math.isnan(value) else value

        counts = {name: type(default)(data[f"stats_{name}"])
                  for name, default in asdict(TimeStats()).items() if f"stats_{name}" in data}
        return cls(t=float(data["t"]), y=np.array(data["y"], dtype=float), dt=float(data["dt"]),
                   y_prev=np.array(data["y_prev"], dtype=float) if data["y_prev"].size else None,
                   dt_prev=optional("dt_prev"),
                   ydot=np.array(data["ydot"], dtype=float) if data["ydot"].size else None,
                   err_prev=optional("err_prev"), stats=TimeStats(**counts))


class NewtonMatrix:
    """The Newton matrix  mass - gamma J  (gamma = beta dt) of the BDF corrector, factored,
    with the Jacobian J reused across iterations and steps while Newton converges with it
    (the modified Newton of CVODE and scipy's BDF): J is evaluated again when Newton fails
    with an old one or after ``jacobian_age`` steps, the matrix refactored when gamma moves
    by more than ``refactor``."""

    def __init__(self, problem: TimeProblem, options: TimeOptions, stats: TimeStats):
        self.problem, self.options, self.stats = problem, options, stats
        self.J: Any = None
        self.fresh = False       # J evaluated at this step's start
        self.age = 0             # accepted steps since J was evaluated
        self.lu: Factors | None = None    # passed to every factorisation for reuse
        self.factored = False    # lu holds the factors of this J
        self.gamma = math.nan
        self.rate: float | None = None    # contraction rate of the chord iteration with these factors

    def update_jacobian(self, y) -> None:
        """Evaluate J at y (its f(y) is not needed: the corrector starts from the
        predictor)."""
        self.J = self.problem.rhs_and_jacobian(y)[1]
        self.stats.jacobians += 1
        self.fresh, self.age, self.factored = True, 0, False

    def factor(self, gamma: float) -> bool:
        """Factor mass - gamma J unless the factors of a close enough gamma exist."""
        assert self.J is not None, "update_jacobian comes first"
        if self.factored and abs(gamma / self.gamma - 1.0) <= self.options.refactor:
            assert self.lu is not None
            return self.lu.ok
        self.lu = self.problem.factor(self.J, -gamma, self.problem.mass, None, self.lu)
        self.factored, self.gamma, self.rate = True, gamma, None
        self.stats.factorizations += 1
        return self.lu.ok

    def accepted(self) -> None:
        self.fresh = False
        self.age += 1

    def forget(self) -> None:
        """Drop J, its factors and the carried rate (the state of a fresh start)."""
        self.J, self.factored, self.rate = None, False, None


@jit
def bdf2_history_and_predictor(y, y_prev, ydot, dt, dt_prev, a1, a2, first):
    """The history  -a1 y - a2 y_prev  of a BDF2 step and its predictor, the quadratic
    through y_prev and y with slope ydot at y (first step: backward Euler's history y and
    the explicit Euler predictor; y_prev is not read), in one pass."""
    n = y.shape[0]
    history = np.empty(n)
    predictor = np.empty(n)
    for k in range(n):
        if first:
            history[k] = y[k]
            predictor[k] = y[k] + dt * ydot[k]
        else:
            history[k] = -a1 * y[k] - a2 * y_prev[k]
            c2 = (y_prev[k] - y[k] + ydot[k] * dt_prev) / dt_prev ** 2
            predictor[k] = y[k] + ydot[k] * dt + c2 * dt ** 2
    return history, predictor


def jump(trials) -> bool:
    """Whether the error estimates of a step's failed trials (dt, err) show a jump, not a
    truncation error: since a trial with an eightfold or longer dt, the estimate has not
    halved (BDF2's would have fallen ~500-fold), and it stays below 10.  A component in
    quasi-equilibrium whose equilibrium moves discontinuously (v where a cell crosses the
    regime kink of a slowly migrating bed surface) changes by the same amount at any dt;
    cutting dt further only ends the run (in a slow tilt the estimate stays at 1.2-1.4
    over a 400-fold cut).  Such a step is accepted: its error is that of the jump, at the
    tolerance's order."""
    dt1, e1 = trials[-1]
    if e1 >= 10.0:
        return False
    for dt0, e0 in reversed(trials[:-1]):
        if dt0 >= 8.0 * dt1:
            return e1 > 0.5 * e0
    return False


def bdf2_coefficients(dt: float, dt_prev: float | None,
                      first: bool) -> tuple[float, float, float]:
    """(a1, a2, beta) of  y + a1 y_n + a2 y_{n-1} = beta dt f(y)  for a step dt after one
    of dt_prev: backward Euler on the first step, variable-step BDF2 after it."""
    if first:
        # backward Euler: y - y_n = dt f(y)
        return -1.0, 0.0, 1.0
    assert dt_prev is not None      # set with y_prev
    omega = dt / dt_prev
    a1 = -(1.0 + omega) ** 2 / (1.0 + 2.0 * omega)
    a2 = omega ** 2 / (1.0 + 2.0 * omega)
    beta = (1.0 + omega) / (1.0 + 2.0 * omega)
    return a1, a2, beta


@dataclass
class Trial:
    """One try at a step (``_attempt``): its dt and beta, the BDF history, the
    corrector z and f there (None: Newton failed), the error weights, the error estimate
    (inf when Newton failed) and whether it is the first (backward-Euler) step."""
    dt: float
    beta: float
    history: np.ndarray
    z: np.ndarray | None
    f: np.ndarray | None
    w: np.ndarray
    err: float
    first: bool


class BDF2:
    """Variable-step BDF2 on  mass * dy/dt = f(y)  (rows of zero mass are algebraic: a DAE
    of index 1), its state on itself, as scipy's ``integrate._ivp.BDF`` keeps t, y, the
    step and the Newton matrix.

    The first step is backward Euler.  Each step is solved by modified Newton with the
    problem's Jacobian and its factors (:class:`NewtonMatrix`, the problem's ``factor``);
    the local error is estimated from the difference between the corrector and a
    quadratic extrapolation (Milne's device), filtered by the Newton matrix
    (``TimeOptions.error_filter``), over the differential rows; step sizes follow a PI
    controller (``TimeOptions.pi_control``) on the error estimates of this
    step and the last accepted one.

    The predictor's slope at t_n is the derivative of the BDF interpolant,
    (y_n - history) / (beta dt), not f(y_n): in the stiffest rows (the creep of a cold bed,
    rates ~1e8) f(y_n) carries the Newton error times the rate, and a predictor built on it
    fails the error test on noise.

    Parameters
    ----------
    problem : TimeProblem
        The system (:class:`TimeProblem`).
    state : BDF2State
        Where to go on from: :meth:`start` makes a fresh one, ``BDF2State.from_arrays``
        reads a checkpoint's.
    options : TimeOptions, optional

    Attributes
    ----------
    state : BDF2State
        The current state, advanced in place by :meth:`step` (its arrays are replaced,
        never written into, so a reference to an earlier ``state.y`` stays valid).
    newton : NewtonMatrix
        The Newton matrix, its Jacobian and factors.
    """

    def __init__(self, problem: TimeProblem, state: BDF2State, options: TimeOptions | None = None):
        self.problem = problem
        self.options = options or TimeOptions()
        self.state = state
        self.newton = NewtonMatrix(problem, self.options, state.stats)
        self._algebraic = problem.mass == 0.0
        # (f, w) of the last accepted step, for :attr:`rate`
        self._last: tuple[np.ndarray, np.ndarray] | None = None

    @classmethod
    def start(cls, problem: TimeProblem, y0, t0: float = 0.0,
              options: TimeOptions | None = None) -> BDF2:
        """A stepper at y0, t0 whose first step is ``options.dt0``."""
        options = options or TimeOptions()
        return cls(problem, BDF2State(t=t0, y=y0.copy(), dt=options.dt0), options)

    @property
    def t(self) -> float:
        return self.state.t

    @property
    def y(self) -> np.ndarray:
        return self.state.y

    @property
    def stats(self) -> TimeStats:
        return self.state.stats

    @property
    def rate(self) -> float:
        """RMS of f(y) times the error weights at the last accepted step (the ``rate`` of
        the progress lines); NaN before the first step."""
        if self._last is None:
            return math.nan
        f, w = self._last
        return float(np.sqrt(np.mean((f * w) ** 2)))

    def advance_to(self, t: float, progress=None, until=None) -> BDF2State:
        """Step until time ``t``, the last step cut to land on it: a stopping point (output,
        checkpoint), where the Newton matrix is dropped, so that a stepper resumed from
        the returned state takes the steps this one takes.

        ``progress(steps, t, dt, t_end, rate)`` is called after every accepted step, with
        ``t_end`` = ``t``; ``until(state)`` too, and a true value ends the advance there
        (an event: the run's end, not a stopping point to resume from).  Raises
        ConvergenceError with time, residual and the worst row when steps keep failing.
        """
        start = time.perf_counter()
        state = self.state
        try:
            while state.t < t * (1 - 1e-14):
                self.step(t)
                if progress is not None:
                    progress(state.stats.steps, state.t, state.dt, t, self.rate)
                if until is not None and until(state):
                    break
        finally:
            state.stats.wall_time += time.perf_counter() - start
        return state

    def step(self, t_bound: float) -> None:
        """One accepted step, not past ``t_bound``: a failed step (Newton or the error
        test) is retried with a shorter one.  Landing on ``t_bound`` makes it a stopping
        point (see :meth:`advance_to`).  The work is handed out as scipy's ``BDF`` does
        it: ``_attempt`` (coefficients, predictor, ``_correct``, ``_error``),
        then ``_accept`` (the new state and the next step)."""
        s, options, stats = self.state, self.options, self.state.stats
        dt = s.dt
        cuts = 0
        trials: list[tuple[float, float]] = []   # (dt, err) of trials failing the error test
        while True:
            if stats.steps >= options.max_steps:
                raise ConvergenceError(f"physical-time run stopped after {stats.steps} steps"
                                       f" at t = {s.t:.6g}")
            dt = min(dt, options.dt_max, t_bound - s.t)
            trial = self._attempt(dt)
            err = trial.err
            if trial.z is None:
                stats.newton_failures += 1
                ok = False
            else:
                ok = err <= 1.0
                if not ok:
                    trials.append((dt, err))
                    ok = jump(trials)
                    stats.jump_steps += int(ok)
            if ok:
                break
            stats.rejected += 1
            cuts += 1
            dt *= 0.25 if not np.isfinite(err) else max(0.2, 0.9 * err ** (-1.0 / 3.0))
            if cuts > options.max_cuts:
                raise self._failure(cuts, dt, trial.w)
        self._accept(trial, t_bound)

    def _attempt(self, dt: float) -> Trial:
        """One try at a step of ``dt``: the coefficients (:func:`bdf2_coefficients`), the
        predictor, the corrector (``_correct``) and the error estimate
        (``_error``); ``Trial.z`` is None (``err`` inf) when no corrector converged
        to an admissible state."""
        s, problem, options, newton = self.state, self.problem, self.options, self.newton
        t, y = s.t, s.y
        first = s.y_prev is None
        a1, a2, beta = bdf2_coefficients(dt, s.dt_prev, first)
        problem.set_time(t)  # J and ydot below are at t_n; the corrector at t_n + dt
        if newton.J is None or newton.age >= options.jacobian_age:
            newton.update_jacobian(y)
        if s.ydot is None:
            # the first step (or a resumed one without it): f(y), the algebraic rows held
            ydot = problem.rhs(y)
            ydot[self._algebraic] = 0.0
            s.ydot = ydot
        # predictor: the quadratic through y_{n-1}, y_n with slope ydot at t_n (third
        # order), or the explicit Euler step on the first step
        history, y_pred = bdf2_history_and_predictor(
            y, y if first else s.y_prev, s.ydot, dt, 1.0 if first else s.dt_prev, a1, a2,
            first)
        problem.set_time(t + dt)
        w = problem.error_weights(y, options.rtol)
        z, f = self._correct(y_pred, history, dt, beta * dt, w)
        err = math.inf if z is None else self._error(z, y_pred, w, first)
        return Trial(dt, beta, history, z, f, w, err, first)

    def _correct(self, y_pred: np.ndarray, history: np.ndarray, dt: float, gamma: float,
                 w: np.ndarray) -> tuple[np.ndarray | None, np.ndarray | None]:
        """The corrector attempts of a step (scipy's ``solve_bdf_system`` and its retry
        with a fresh Jacobian): with the Newton matrix as it is; failing that with an old
        Jacobian, with one at y_n; failing that (``newton_restart``), from where it
        stopped with the Jacobian there.  (z, f) of a converged, admissible corrector,
        else (None, None)."""
        s, problem, options, newton = self.state, self.problem, self.options, self.newton
        ok, z, f = self._chord(y_pred, history, gamma, w)
        if not ok and not newton.fresh:
            # Newton failed with an old Jacobian: evaluate it at y_n and retry the step
            problem.set_time(s.t)
            newton.update_jacobian(s.y)
            problem.set_time(s.t + dt)
            ok, z, f = self._chord(y_pred, history, gamma, w)
        if not ok and options.newton_restart and z is not None and problem.admissible(z):
            # the chord iteration stalled with the Jacobian of y_n (a cell whose rates
            # change fast along the step, e.g. across the regime switch): Newton again
            # from where it stopped, with the Jacobian there, before cutting dt
            newton.update_jacobian(z)
            newton.fresh = False        # not y_n's: the next step evaluates its own
            ok, z, f = self._chord(z, history, gamma, w)
        if ok and problem.admissible(z):
            return z, f
        return None, None

    def _chord(self, z: np.ndarray, history: np.ndarray, gamma: float,
               w: np.ndarray) -> tuple[bool, np.ndarray, np.ndarray | None]:
        """One corrector: modified Newton on  mass (z - history) - gamma f(z) = 0  from the predictor z.
        Returns (converged, z, f at the last iterate but one): f(z) itself is not evaluated
        once the update shows convergence.  Gives up when an iteration does not contract
        (rate >= 0.9) or when the rate shows the tolerance will not be met in the iterations
        left; z is then the last finite iterate."""
        problem, newton, options, stats = self.problem, self.newton, self.options, self.state.stats
        tol = options.newton_tol / options.rtol
        mass = problem.mass
        if not newton.factor(gamma):
            return False, z, None
        previous = math.inf
        rate = None
        for it in range(options.max_newton):
            f = problem.rhs(z)
            assert newton.lu is not None              # factored above
            z_new, size = newton.lu.chord_update(mass, z, history, gamma, f, w)
            if not math.isfinite(size):
                return False, z, None
            if it > 0:
                rate = size / previous
                if rate >= 0.9 or rate ** (options.max_newton - it) / (1.0 - rate) * size > 1e3 * tol:
                    return False, z, None
                carried = rate if newton.rate is None else max(0.3 * newton.rate, rate)
                newton.rate = max(RATE_FLOOR, carried)
            elif newton.rate is not None:
                # the rate seen with these factors on earlier steps (CVODE's crate, damped as
                # there): a first update that small has converged
                rate = newton.rate
            z = z_new
            stats.newton_iterations += 1
            previous = size
            if size < tol or (rate is not None and rate / (1.0 - rate) * size < tol):
                return True, z, f
        return False, z, None

    def _error(self, z: np.ndarray, y_pred: np.ndarray, w: np.ndarray, first: bool) -> float:
        """The local error estimate of a converged step, in the error norm (scipy's
        error of ``_step_impl``).

        BE: error ~ (1/2) dt^2 y'' ~ (1/2)(z - explicit Euler); BDF2: error ~ (2/9) dt^3
        y^(3) and corrector - predictor ~ (5/9) dt^3 y^(3).  Filtered (Shampine, Hairer &
        Wanner IV.8, as RADAU5), a component that relaxes within the step
        (gamma |lambda| >> 1) has its estimate divided by gamma |lambda|: unfiltered, one
        that jumps to a new quasi-equilibrium (v near a cell crossing a regime kink) does
        so at any dt, and its estimate does not fall as dt is cut."""
        lu = self.newton.lu
        assert lu is not None             # factored by the corrector
        gap = lu.error_norm(self.problem.mass, z, y_pred, w, self.options.error_filter)
        return 0.5 * gap if first else 0.4 * gap

    def _failure(self, cuts: int, dt: float, w: np.ndarray) -> ConvergenceError:
        """The error of a step cut ``cuts`` times: time, step and the worst row of f(y_n)."""
        t, y, problem = self.state.t, self.state.y, self.problem
        problem.set_time(t)
        fz = problem.rhs(y)
        row = int(np.nanargmax(np.abs(fz * w)))
        equation, cell = problem.describe(row)
        return ConvergenceError(
            f"time step failed {cuts} times at t = {t:.6g} (dt = {dt:.3g}): worst "
            f"{equation} at cell {cell}", dict(t=t, dt=dt, equation=equation, cell=cell,
                                               state=y.copy()))

    def _accept(self, trial: Trial, t_bound: float) -> None:
        """Take an accepted trial: the new state, its slope, and the next step from the
        step-size controller (PI on this error and the last accepted one)."""
        s, options, newton = self.state, self.options, self.newton
        assert trial.z is not None and trial.f is not None, "an accepted trial converged"
        dt, t, y = trial.dt, s.t, s.y
        s.ydot = (trial.z - trial.history) / (trial.beta * dt)
        s.y_prev, s.dt_prev = y, dt
        s.y = trial.z
        s.t = t + dt
        s.stats.steps += 1
        newton.accepted()
        k = 2.0 if trial.first else 3.0
        e = max(trial.err, 1e-10)
        if options.pi_control and not trial.first and s.err_prev is not None:
            # PI control (Gustafsson): the last error damps the growth, so that the step
            # does not run into the next regime kink at full size and fail there
            a, b = options.pi_gains
            factor = 0.9 * e ** (-a / k) * max(s.err_prev, 1e-4) ** (b / k)
        else:
            factor = 0.9 * e ** (-1.0 / k)
        s.err_prev = e
        s.dt = dt * min(2.0, max(0.3, factor))
        self._last = (trial.f, trial.w)
        if s.t >= t_bound * (1 - 1e-14):
            # a stopping point: the next step starts as a run resumed here does, with a
            # Jacobian of its own and no carried Newton rate
            newton.forget()
