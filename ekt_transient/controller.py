"""The run loop of physical-time runs: output cadence, checkpoints and restarts.

case -> PhysicalTimeProblem -> BDF2 (stepper) -> History (snapshots) -> files.

:class:`Run` advances a :class:`~ekt_transient.bdf2.BDF2` stepper from one stopping
point (a snapshot or checkpoint time, the end) to the next, as PyClaw's controller calls
``solver.evolve_to_time``, and records what is due at each.  A checkpoint holds the case
(as TOML text), the run's settings, the integrator's state
(:class:`~ekt_transient.bdf2.BDF2State`, its counters included) and the history so
far; ``restart`` continues it and reproduces the uninterrupted run (the same steps:
checkpoint times are stopping points of the integrator in both).  A run that checkpoints
also writes one at its end, and ``restart(..., t_end=later)`` extends it: the snapshots go
on at the run's spacing, and the extended run is the uninterrupted run to the later end
whose stopping points (snapshots, checkpoints, the first end) are the same.
"""
from __future__ import annotations

import math
import os
import re
import signal
import tomllib
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np

from . import kernels
from ._typing import Progress, StrPath
from .bdf2 import BDF2, BDF2State, TimeOptions, TimeStats
from .case import Case, CaseError, case_from_dict, dump_toml, upgrade_written
from .column import PHYSICAL
from .dynamics import REST_KINETIC, PhysicalTimeProblem
from .history import History, output_times
from .io import (
    EXPANDING_DENSITY,
    REGIME_CODES,
    Profile,
    ResultFileError,
    atomic_write_bytes,
    interrupt_handled,
    load_npz,
    not_a,
    npz_bytes,
    shielded,
)
from .pseudotime import ConvergenceError
from .routes import SteadySolve, rest_result

# fault injection for the restart test: SIGKILL this process right after writing this many
# checkpoints (a known point of the run, whatever the machine's speed)
KILL_AFTER_CHECKPOINTS = "EKT_KILL_AFTER_CHECKPOINTS"

DEM_STEEP_DEG = 70.0
DEM_STEEP_TIME = 10.0   # at 70 deg the loose packing is bed-free and fully sheared by then
DEM_RAMP_TIME = 10.0
# the DEM protocol's default snapshot count: its bed forms within the first few hundred
# time units of a run of thousands, and 50 even snapshots drew h(t) and delta(t) jagged
DEM_SNAPSHOTS = 200
START_DTAU0 = 1e3   # first pseudo-step when a start is carried over to another grid


def dem_protocol(case: Case, steep_deg: float = DEM_STEEP_DEG, steep_time: float = DEM_STEEP_TIME,
                 ramp_time: float = DEM_RAMP_TIME) -> Case:
    """The DEM preparation of the paper: flow at a steep angle until the column is fully
    mobile, then lower the slope to the case's angle; the bed then forms from the base."""
    final = case.control.inclination_deg
    return case.with_schedule([[0.0, steep_deg], [steep_time, steep_deg],
                               [steep_time + ramp_time, final]])


@dataclass(frozen=True)
class RestCriterion:
    """When physical time calls the column at rest (docs/histories.md, "Coming to rest").

    After every accepted step: every cell in the bed (nu >= nu_c, no collisional layer
    left), the kinetic energy per unit hold-up K/M = sum dm (u^2 + v^2) / (2 M) below
    ``kinetic`` (1e-6: an r.m.s. speed of 1.4e-3 (g d)^1/2), and K falling over the last
    ``falling_steps`` steps.  The bed closures let a stopped column creep with T decaying
    exponentially for ever, so the stop needs a threshold; at t_stop the run ends and its
    final state is the static pile, as ``ekt steady`` gives it (regime "rest")."""
    kinetic: float = REST_KINETIC
    falling_steps: int = 5

    def watcher(self, problem: PhysicalTimeProblem) -> Callable[[BDF2State], bool]:
        """A callable ``until(state)`` for
        :meth:`~ekt_transient.bdf2.BDF2.advance_to`: True at rest."""
        recent: list[float] = []

        def until(state: BDF2State) -> bool:
            if not problem.in_bed(state.y):          # the common case, and cheap
                recent.clear()
                return False
            kinetic = problem.kinetic_energy(state.y) / problem.M
            recent.append(kinetic)
            del recent[:-(self.falling_steps + 1)]
            falling = (len(recent) > self.falling_steps
                       and all(b < a for a, b in zip(recent[:-1], recent[1:])))
            return kinetic < self.kinetic and falling

        return until


#: nu_c - nu_h at which the mean-free-path top has reached the end of its range
NO_STATE_GAP = 1e-4


@dataclass(frozen=True)
class NoStateCriterion:
    """When physical time reaches the end of the mean-free-path top's range (docs/model.md
    10.3): nu_h within ``gap`` of nu_c.  Along that top nu_h T_h = 2^1/2/36, so a flow that
    slows cools its top toward T_h = 2^1/2/(36 nu_c) and nu_h toward nu_c, where the
    condition has no state to go on to (and no state of rest: T_h > 0 at any nu_h).

    ``gap`` = 1e-4: the steady states of that top closer to nu_c lie within ~0.005 deg of
    its branch end (at (25, 22 deg, 30) the steady top is 8e-4 below nu_c), and a slowing
    flow passes 1e-4 a few hundred steps before its steps collapse (at (25, 21 deg, 30),
    N = 200: step 3395 of the run against the collapse after step 3404, when p_h has grown
    from 14 to 336, 15 x the weight)."""
    gap: float = NO_STATE_GAP

    def watcher(self, problem: PhysicalTimeProblem) -> Callable[[BDF2State], bool]:
        """``until(state)`` for :meth:`~ekt_transient.bdf2.BDF2.advance_to`: True
        at the end of the top condition's range."""
        nu_c = float(problem.prm[kernels.NUC])

        def until(state: BDF2State) -> bool:
            nu_h = problem.top_point(problem.top_temperature_of(state.y))[0]
            return nu_h > nu_c - self.gap

        return until


@dataclass(frozen=True)
class ExpansionCriterion:
    """When physical time calls the column expanding without bound: no steady state
    (docs/steady.md, "Steep slopes").

    At each snapshot: the mean volume fraction M/h below ``density`` (the column a gas a
    thousand times its packed height) and its top rising ever faster over the last three
    snapshots (dh/dt > 0 and growing).  On steep slopes the sheared column feeds its
    dilute top more fluctuation energy than it dissipates there, and the top rises as t^2
    while the mean velocity levels off: a steady state of finite height is never
    reached, and the integrator's steps end up collapsing at the top cell."""
    density: float = EXPANDING_DENSITY

    def expanding(self, history: History) -> bool:
        if len(history.t) < 3:
            return False
        t, h = history.t[-3:], history.diagnostics["h"][-3:]
        if not all(b > a for a, b in zip(t[:-1], t[1:])):
            return False
        rise = [(h[1] - h[0]) / (t[1] - t[0]), (h[2] - h[1]) / (t[2] - t[1])]
        M = history.problem.M if history.problem is not None else math.nan
        return M / h[2] < self.density and rise[1] > rise[0] > 0.0


class RunInterrupted(KeyboardInterrupt):
    """A run stopped by SIGINT/SIGTERM (a KeyboardInterrupt still): ``history`` holds it up
    to the last accepted step (its ``failure`` says so), ``checkpoint`` and
    ``checkpoint_t`` the last checkpoint written (None, NaN: none), for the caller to
    write and name."""

    def __init__(self, history: History, checkpoint: str | None, checkpoint_t: float):
        super().__init__(history.failure)
        self.history = history
        self.checkpoint = checkpoint
        self.checkpoint_t = checkpoint_t


class RunFailed(ConvergenceError):
    """Physical time failed; ``history`` holds the run up to the last accepted step (its
    ``failure`` says why), for the caller to write."""

    def __init__(self, message: str, history: History, report: dict | None = None):
        super().__init__(message, report)
        self.history = history


@dataclass
class RunSettings:
    t_end: float
    output_times: Sequence[float] | np.ndarray
    checkpoint: str | None = None
    checkpoint_every: float | None = None
    rest: RestCriterion | None = RestCriterion()
    no_state: NoStateCriterion | None = NoStateCriterion()   # the mean-free-path top only
    #: the snapshot interval an extension goes on at (None: read off the output times)
    spacing: float | None = None
    expansion: ExpansionCriterion | None = ExpansionCriterion()


class FinalState(NamedTuple):
    """The last state of a run: y, t and the integrator's counters."""
    y: np.ndarray
    t: float
    stats: TimeStats


class Run:
    """A physical-time run of ``case`` on ``cells`` mass cells with ``settings``: ``run()``
    integrates it (from the loose packing or a given state) and returns the
    :class:`~ekt_transient.history.History`; ``Run.restart(checkpoint)`` continues a
    checkpointed run.

    Attributes
    ----------
    state : BDF2State or None
        The integrator's state: a checkpoint's before :meth:`run` (None: a fresh start),
        the last one after it.
    stepper : BDF2 or None
        The stepper of the last :meth:`run`.
    final : FinalState or None
        (y, t, stats) of the last state, after :meth:`run`.
    """

    def __init__(self, case: Case, settings: RunSettings, cells: int | None = None):
        self.case = case
        self.settings = settings
        self.problem = PhysicalTimeProblem.for_case(case, cells)
        self.history = History(self.problem, settings.output_times)
        self.next_checkpoint = (settings.checkpoint_every if settings.checkpoint_every
                                else math.inf)
        self.state: BDF2State | None = None
        self.stepper: BDF2 | None = None
        self.options = TimeOptions()
        self.checkpoints_written = 0
        self.last_checkpoint: tuple[str, float] | None = None   # (path, t) of the last one
        self.final: FinalState | None = None

    def observe(self, state: BDF2State) -> float | None:
        """At a stopping point: record the snapshot and write the checkpoint that are due
        there; returns the next stopping point (None: only the end is left)."""
        t = state.t
        nxt = self.history.observe(t, state.y)
        due = t >= self.next_checkpoint * (1 - 1e-12)
        # the end: a checkpoint there lets the run be extended
        end = t >= self.settings.t_end * (1 - 1e-14) and t > 0.0
        if self.settings.checkpoint and (due or end):
            self.write_checkpoint(state)
        if self.settings.checkpoint and due:
            every = self.settings.checkpoint_every
            assert every, "a checkpoint is due only with checkpoint_every"
            while self.next_checkpoint <= t * (1 + 1e-12):
                self.next_checkpoint += every
        stops = [s for s in (nxt, self.next_checkpoint) if s is not None and math.isfinite(s)]
        return min(stops) if stops else None

    def run(self, y0: np.ndarray | None = None, progress: Progress | None = None) -> History:
        """Integrate to ``settings.t_end`` from ``y0`` (default the loose packing at t = 0)
        or, after :meth:`restart`, from the checkpointed state, stopping at every snapshot
        and checkpoint time.  ``progress(steps, t, dt, t_end, rate)`` after every step."""
        if self.state is None:
            y0 = self.problem.loose_packing() if y0 is None else y0
            self.stepper = BDF2.start(self.problem, y0, 0.0, self.options)
        else:
            self.stepper = BDF2(self.problem, self.state, self.options)
        stepper, end = self.stepper, self.settings.t_end
        self.state = stepper.state
        report = None
        if progress is not None:
            def report(steps, t, dt, _stop, rate):   # the run's end, not the next stop
                progress(steps, t, dt, end, rate)
        rest = self.settings.rest
        until = None if rest is None else rest.watcher(self.problem)
        no_state = None
        if self.settings.no_state is not None and self.case.model.top == "mean_free_path":
            no_state = self.settings.no_state.watcher(self.problem)
            at_rest = until

            def until(state):
                return no_state(state) or (at_rest is not None and at_rest(state))
        stop = self.observe(stepper.state)
        try:
            while stepper.t < end * (1 - 1e-14):
                target = end if stop is None else min(end, stop)
                stepper.advance_to(target, report, until=until)
                if stepper.t < target * (1 - 1e-14):       # a criterion was met
                    ended = no_state is not None and no_state(stepper.state)
                    if ended:
                        self.history.t_no_state = stepper.t
                    else:
                        self.history.t_stop = stepper.t
                        self.history.theta_stop = self.case.control.inclination_at(stepper.t)
                    self.history.record(stepper.t, stepper.y)
                    if ended:
                        self.history.diagnostics["regime"][-1] = REGIME_CODES["no state"]
                    elif self.slope_changes_after(stepper.t):
                        self.carry_rest(stepper.y)
                    break
                recorded = len(self.history.t)
                stop = self.observe(stepper.state)
                expansion = self.settings.expansion
                if (expansion is not None and len(self.history.t) > recorded
                        and expansion.expanding(self.history)):
                    self.history.t_expanding = stepper.t    # no steady state to go on to
                    break
        except ConvergenceError as exc:
            raise self.failed(exc) from None
        except KeyboardInterrupt:
            interrupt_handled()
            with shielded():
                interrupted = self.interrupted()
            raise interrupted from None
        t_final = self.history.t[-1] if math.isfinite(self.history.t_stop) else stepper.t
        self.final = FinalState(stepper.y, t_final, stepper.stats)
        return self.history

    def history_of(self, y0: np.ndarray | None = None,
                   progress: Progress | None = None) -> History:
        """:meth:`run`, and the history's ``final`` set: the last state as a
        :class:`~ekt_transient.results.Profile` (the static pile of a run come to rest, the
        "no state" or "expanding" end of one that has none)."""
        history = self.run(y0, progress=progress)
        if math.isfinite(history.t_stop):
            history.final = self.rest_result()
        elif math.isfinite(history.t_no_state):
            history.final = self.no_state_result()
        else:
            y, t, stats = self.last()
            history.final = self.problem.to_result(y, t, stats, label=self.case.name)
            if math.isfinite(history.t_expanding):
                mark_expanding(history.final, history)
        return history

    def last(self) -> FinalState:
        """``final``, after :meth:`run`."""
        assert self.final is not None, "a run's last state is set by run()"
        return self.final

    def slope_changes_after(self, t: float) -> bool:
        """Whether the case's slope schedule has a corner after t."""
        schedule = self.case.control.schedule
        return schedule is not None and any(
            abs(th - self.case.control.inclination_at(t)) > 1e-12 for tk, th in schedule if tk > t)

    def carry_rest(self, y: np.ndarray) -> None:
        """The pile at rest to the end of a run whose slope changes after t_stop: the
        snapshots still due record the state at t_stop at their own slope.  A column at
        rest is rigid in this model (docs/histories.md, "Coming to rest"): in the bed the
        shear produces no fluctuation energy (P_s = 0 for nu >= nu_c) and du/dz =
        s T^1/2 / (k p) vanishes at T = 0 at any shear stress, so nothing restarts it,
        whatever the slope does later; marching it would only follow T decaying through
        1e-25 (the steps fell to ~1e-14)."""
        t_stop = self.history.t_stop
        for t in self.history.times[self.history.times > t_stop * (1 + 1e-12)]:
            self.problem.set_time(float(t))
            self.history.observe(float(t), y)
        self.problem.set_time(self.settings.t_end)

    def _record_last(self, message: str) -> None:
        """The history closed at the stepper's last accepted state, ``message`` its
        ``failure``, and ``final`` set there (what an interrupted run keeps; ``failed``
        does the same with its own message)."""
        stepper = self.stepper
        assert stepper is not None, "a run that stopped early has a stepper"
        y, t = stepper.y, stepper.t
        if not self.history.t or self.history.t[-1] < t:
            self.history.record(t, y)
        self.history.failure = message
        self.final = FinalState(y, t, stepper.stats)
        self.history.final = self.problem.to_result(y, t, stepper.stats, label=self.case.name)

    def interrupted(self) -> RunInterrupted:
        """The interrupt with the history up to the last accepted step and the last
        checkpoint (which ``--restart`` continues)."""
        assert self.stepper is not None, "interrupted() reports an interrupt of run()"
        self._record_last(f"interrupted at t = {self.stepper.t:.6g}")
        path, t = self.last_checkpoint or (None, math.nan)
        return RunInterrupted(self.history, path, t)

    def failed(self, exc: ConvergenceError) -> RunFailed:
        """The failure with the history up to the last accepted step, and what the top
        condition says of it: with the paper's top (3.12) a flow that slows below
        theta_stop reaches nu_h -> nu_c while it still moves (docs/model.md 10.3)."""
        stepper = self.stepper
        assert stepper is not None, "failed() reports a failure of run()"
        y, t = stepper.y, stepper.t
        message = str(exc)
        problem = self.problem
        nu_h, p_h = problem.top_point(problem.top_temperature_of(y))
        weight = problem.M * problem.prm[kernels.COS]
        if self.case.model.top == "mean_free_path" and nu_h > problem.prm[kernels.NUC] - 0.01:
            message += (f"; at t = {t:.6g} the top condition (3.12)-(3.14) is at the end of"
                        f" its range (nu_h = {nu_h:.4f} -> nu_c, p_h = {p_h:.4g} ="
                        f" {p_h / weight:.2g} x the weight): with the mean-free-path top a slowing"
                        " flow has no state to go on to; the default top = \"fixed_load\""
                        " brings it to rest (docs/model.md 10.3)")
        if not self.history.t or self.history.t[-1] < t:
            self.history.record(t, y)
        self.history.failure = message
        self.final = FinalState(y, t, stepper.stats)
        self.history.final = problem.to_result(y, t, stepper.stats, label=self.case.name)
        return RunFailed(message, self.history, getattr(exc, "report", None))

    def no_state_result(self) -> Profile:
        """The last state of a run that reached the end of the mean-free-path top's range
        (:class:`NoStateCriterion`), labelled "no state", with what ``ekt steady`` says of
        the case at that slope: the end of its flowing branch (``theta_stop``), or the
        steady flow it finds there that this run did not reach (``steady_flux``)."""
        y, t, stats = self.last()
        result = self.problem.to_result(y, t, stats, label=self.case.name)
        result.regime = "no state"
        theta = self.case.control.inclination_at(t)
        case = self.case.with_control(theta=theta)
        result.stats.update(t_no_state=float(t), theta_stop=math.nan, steady_flux=math.nan)
        try:
            steady = SteadySolve(case, self.problem.N).solve()
        except ConvergenceError:
            return result
        if steady.regime == "no state":
            result.stats["theta_stop"] = steady.theta_stop
        else:
            result.stats["steady_flux"] = steady.flux
        return result

    def rest_result(self) -> Profile:
        """The static pile at the case's final slope, as ``ekt steady`` returns a column at
        rest, with the run's statistics and t_stop."""
        y, t, stats = self.last()
        theta = self.case.control.inclination_at(t)
        case = self.case.with_control(theta=theta)
        result = rest_result(case, self.problem.N, self.history.theta_stop, stats,
                             route=f"physical time: at rest at t = {self.history.t_stop:.6g}")
        result.solver = "physical"
        result.label = self.case.name
        result.stats.update(t=float(t), t_stop=float(self.history.t_stop), steps=stats.steps,
                            rejected_steps=stats.rejected, wall_time=stats.wall_time,
                            steady_residual=math.nan)
        return result

    # ------------------------------------------------------------ checkpoints
    def write_checkpoint(self, state: BDF2State) -> None:
        """Write the run at ``state`` to ``settings.checkpoint`` (atomically)."""
        h = self.history
        data = dict(
            kind=np.asarray("ekt_transient checkpoint"), case_toml=np.asarray(dump_toml(self.case)),
            case_name=np.asarray(self.case.name), cells=np.asarray(self.problem.N),
            t_end=np.asarray(self.settings.t_end), output_times=np.asarray(self.settings.output_times),
            checkpoint_every=np.asarray(self.settings.checkpoint_every or math.nan),
            next_checkpoint=np.asarray(self.next_checkpoint),
            snapshot_spacing=np.asarray(self.settings.spacing or math.nan),
            **h.to_checkpoint(), **state.to_arrays(),
        )
        atomic_write_bytes(self.settings.checkpoint, npz_bytes(data))
        self.checkpoints_written += 1
        self.last_checkpoint = (str(self.settings.checkpoint), float(state.t))
        if os.environ.get(KILL_AFTER_CHECKPOINTS) == str(self.checkpoints_written):
            os.kill(os.getpid(), signal.SIGKILL)

    @classmethod
    def restart(cls, path: StrPath, checkpoint: str | None = None,
                t_end: float | None = None, every: float | None = None,
                checkpoint_every: float | None = None) -> Run:
        """Continue the run checkpointed in ``path``; ``t_end`` later than the run's end
        extends it (:func:`extended_times`), its snapshots at the run's spacing (or
        ``every``).  The checkpoints go to ``checkpoint`` (default: beside ``path``,
        :func:`restart_checkpoint`; never ``path`` itself, which stays the state it was)
        at the run's interval (or ``checkpoint_every``)."""
        data = load_npz(path, "checkpoint")
        if str(data.get("kind", "")) != "ekt_transient checkpoint":
            raise ResultFileError(not_a(path, "an ekt_transient checkpoint"))
        try:
            case = case_from_dict(upgrade_written(tomllib.loads(str(data["case_toml"]))),
                                 name=str(data["case_name"]))
        except (tomllib.TOMLDecodeError, CaseError) as exc:
            raise ResultFileError(f"checkpoint {path} holds a bad case: {exc}") from None
        ckpt_every = float(data["checkpoint_every"])
        times, end = data["output_times"], float(data["t_end"])
        recorded = float(data.get("snapshot_spacing", math.nan))
        spacing = recorded if math.isfinite(recorded) else None
        if every is not None and not (t_end is not None and t_end > end):
            raise RestartError("--every sets the snapshots of an extension: give it with a"
                               f" --t-end after the checkpointed run's end, t = {end:g}")
        if t_end is not None and t_end != end:
            if not t_end > end:
                raise RestartError(f"--t-end = {t_end:g} is not after the end of the"
                                   f" checkpointed run, t = {end:g}; give a later end to"
                                   " extend it, or none to finish it")
            spacing = every or spacing
            times, end = extended_times(times, end, t_end, spacing), float(t_end)
        target = checkpoint or restart_checkpoint(path, end, float(data["t"]))
        if Path(target).resolve() == Path(path).resolve():
            raise RestartError(f"--checkpoint {target} is the checkpoint being restarted;"
                               " name another file (a restart never writes over its start)")
        if checkpoint_every is None:
            checkpoint_every = ckpt_every if math.isfinite(ckpt_every) else None
        settings = RunSettings(end, times, checkpoint=str(target),
                               checkpoint_every=checkpoint_every, spacing=spacing)
        run = cls(case, settings, cells=int(data["cells"]))
        if data["y"].size != PHYSICAL.size(run.problem.N) or "ydot" not in data:
            raise ResultFileError(f"checkpoint {path} was written by an older version"
                                  " (without the top temperature unknown); run again")
        run.state = BDF2State.from_arrays(data)
        run.next_checkpoint = float(data["next_checkpoint"])
        if checkpoint_every is not None and checkpoint_every != ckpt_every:
            # a new interval counts from the checkpoint's time
            run.next_checkpoint = float(run.state.t) + checkpoint_every
        run.last_checkpoint = (str(path), float(run.state.t))   # continues it until a newer one
        run.history = History.from_checkpoint(run.problem, settings.output_times, data)
        if run.problem.case.control.schedule is not None:
            run.problem.set_time(run.state.t)
        return run


def restart_checkpoint(path: StrPath, t_end: float, t: float) -> str:
    """Where a restart of the checkpoint ``path`` writes its own: beside it, named by the
    run's end (``int.ckpt.npz`` -> ``int.ckpt.t3000.npz``; a ``.tEND`` of ``path`` is
    replaced), and by the start time too where that name is ``path`` itself (a
    checkpoint from within a run finished by the restart)."""
    text = str(path)
    stem = text[:-4] if text.lower().endswith(".npz") else text
    stem = re.sub(r"\.t[0-9][0-9.e+-]*(\.from[0-9][0-9.e+-]*)?$", "", stem)
    target = f"{stem}.t{t_end:g}.npz"
    if Path(target).resolve() == Path(path).resolve():
        target = f"{stem}.t{t_end:g}.from{t:g}.npz"
    return target


def snapshot_spacing(times) -> float:
    """The snapshot interval of output times whose spacing was not recorded (checkpoints
    before ``snapshot_spacing``): the largest interval, as the corners of a slope schedule
    only shorten them (the first one is a corner under the DEM protocol)."""
    times = np.asarray(times, dtype=float)
    return float(np.max(np.diff(times))) if times.size > 1 else math.nan


def extended_times(times, t_end: float, later: float, spacing: float | None = None) -> np.ndarray:
    """The output times of a run to ``t_end`` extended to ``later``: its own, then on at
    its ``spacing`` (``--every`` or ``t_end / (snapshots - 1)``; default
    :func:`snapshot_spacing`) as :func:`~ekt_transient.history.output_times` lays them out
    to ``later``, which ends them."""
    times = np.asarray(times, dtype=float)
    if spacing is None or not math.isfinite(spacing):
        spacing = snapshot_spacing(times)
    if not math.isfinite(spacing):
        spacing = float(t_end)
    more = [t for t in output_times(later, every=spacing) if t > t_end * (1 + 1e-12)]
    return np.asarray(sorted(set(map(float, times)) | set(more)))


class RestartError(ValueError):
    """A restart that cannot be made as asked (one line)."""


class StartError(ValueError):
    """A start profile that does not fit the case (one line)."""


def check_start(case: Case, result, name: str = "start file") -> None:
    """StartError unless ``result`` can start a run of ``case``: the same hold-up M (a run
    keeps its mass), the same material and model (every table of the resolved case but
    the control parameters, the initial packing and the numerics), and a flowing column
    (a column at rest, T = 0, has no temperature to start from).  theta, W and N may
    differ (:func:`start_state` carries the profile over)."""
    if not math.isclose(float(result.M), case.M, rel_tol=1e-9):
        raise StartError(f"{name} has M = {result.M:g}, the case M = {case.M:g}: a run keeps"
                         f" its mass; start from a result of M = {case.M:g}")
    if result.regime == "rest" or not np.all(np.asarray(result.T) > 0.0):
        raise StartError(f"{name} is a column at rest (T = 0): a run cannot start from it;"
                         " start from a flowing state, or from the loose packing")
    if result.case_toml:
        try:
            theirs = upgrade_written(tomllib.loads(str(result.case_toml)))
        except tomllib.TOMLDecodeError:
            raise StartError(f"{name} holds an unreadable case (case_toml)") from None
        ours = case.to_dict()
        for table in sorted((set(theirs) | set(ours)) - {"case", "initial", "numerics", "sweep"}):
            a, b = theirs.get(table, {}), ours.get(table, {})
            for key in sorted(set(a) | set(b)):
                same = (isinstance(a.get(key), (int, float)) and isinstance(b.get(key), (int, float))
                        and math.isclose(float(a[key]), float(b[key]), rel_tol=1e-12))
                if not same and a.get(key) != b.get(key):
                    raise StartError(f"{name} has {table}.{key} = {a.get(key)!r}, the case"
                                     f" {b.get(key)!r}: start from a result of this {table}")


def start_state(problem: PhysicalTimeProblem, result):
    """The state vector a run of ``problem`` starts from, given a result.

    On a result with as many cells, and on any physical-time state, the profile is
    interpolated in the mass coordinate (``PhysicalTimeProblem.from_profile``).  A steady
    result on another grid (another N, a BVP) is first carried over as the steady
    solvers do it: its state prolonged onto a steady column of N cells at its own theta
    and W (``steady.prolong_profile``: T and u in the mass coordinate, p hydrostatic) and
    relaxed there (``routes.SteadySolve.from_neighbour``), so that the run starts from
    that steady state, not from an interpolated one that is out of balance near the dense
    top."""
    from .routes import SteadySolve

    same_grid = len(result.m) == problem.N + 2
    if same_grid or result.solver == "physical":
        return problem.from_profile(result)
    case = problem.case.with_control(theta=float(result.theta_deg), W=float(result.W))
    # a state near the solution: start near Newton (a long first pseudo-step); where that
    # fails or jams, the interpolated profile, as before
    relaxed = SteadySolve(case, problem.N, deposition=False).from_neighbour(result, START_DTAU0)
    return problem.from_profile(result if relaxed is None else relaxed)


@dataclass(frozen=True)
class RunOptions:
    """How a physical-time run writes and reports, beside what it computes: the options of
    :func:`run_history` and :func:`resume_history` other than the case, the end, the
    snapshot count, the grid, the start and the protocol.

    Attributes
    ----------
    every : float, optional
        Snapshot interval instead of a count.  With :func:`resume_history`: the snapshot
        interval of an extension.
    log_snapshots : bool
        Space the snapshots evenly in ln t (from t_end / 10^4), where a run that settles
        changes fastest (not with :func:`resume_history`).
    steep_deg : float
        The steep angle of ``protocol="dem"`` (default 70).
    checkpoint : path, optional
        Checkpoint file, written atomically every ``checkpoint_every`` and at the end.
        With :func:`resume_history`: default beside the restart file, named by the run's
        end (:func:`restart_checkpoint`); never the restart file itself.
    checkpoint_every : float, optional
        Checkpoint interval (needs ``checkpoint``, but not with :func:`resume_history`);
        None: only the end (:func:`resume_history`: the checkpoint's interval).
    progress : callable, optional
        ``progress.Progress.physical`` or any callable with that signature.
    on_start : callable, optional
        Called with the :class:`Run` once it is set up, before it integrates (``ekt run``
        labels its progress there).
    """
    every: float | None = None
    log_snapshots: bool = False
    steep_deg: float = DEM_STEEP_DEG
    checkpoint: StrPath | None = None
    checkpoint_every: float | None = None
    progress: Progress | None = None
    on_start: Callable[[Run], object] | None = None


def run_history(case: Case, t_end: float, snapshots: int | None = None,
                cells: int | None = None, start: Profile | None = None,
                protocol: str | None = None, *, options: RunOptions | None = None) -> History:
    """Run physical time and return its :class:`~ekt_transient.history.History`:
    snapshots (``.t``, ``.profiles``, ``.diagnostics``), ``.final`` (the last state as a
    :class:`~ekt_transient.results.Profile`), ``.write(path)``, ``.to_xarray()``.

    ``case`` (a slope schedule in it is followed) to ``t_end`` (units (d/g)^1/2), with
    ``snapshots`` from t = 0 to t_end (default 50; DEM_SNAPSHOTS = 200 with
    ``protocol="dem"``) unless ``options.every`` is given (every corner of the case's
    slope schedule is a snapshot too), on ``cells`` mass cells (default the case's), from
    the loose packing or from the steady profile ``start`` (of the same M and material,
    :func:`check_start`; any theta, W and N, :func:`start_state`).  ``protocol="dem"``:
    the DEM preparation (:func:`dem_protocol`) before the case's slope.  ``options``
    (:class:`RunOptions`): snapshot interval, log spacing, the DEM protocol's steep angle,
    checkpoints, progress and the start hook.
    """
    o = options or RunOptions()
    if o.checkpoint_every is not None and o.checkpoint is None:
        raise ValueError("checkpoint_every needs a checkpoint file (checkpoint=...)")
    if protocol == "dem":
        case = dem_protocol(case, steep_deg=o.steep_deg)
        if snapshots is None and o.every is None and not o.log_snapshots:
            snapshots = DEM_SNAPSHOTS
    elif protocol is not None:
        raise ValueError(f"protocol = {protocol!r}; allowed: 'dem' or None")
    if start is not None:
        check_start(case, start)
    corners = [tk for tk, _ in case.control.schedule or ()]
    spacing = None if o.log_snapshots else (o.every or t_end / ((snapshots or 50) - 1))
    times = output_times(t_end, snapshots, o.every, corners=corners, log=o.log_snapshots)
    settings = RunSettings(t_end, times, checkpoint=None if o.checkpoint is None else str(o.checkpoint),
                           checkpoint_every=o.checkpoint_every, spacing=spacing)
    run = Run(case, settings, cells=cells)
    if o.on_start is not None:
        o.on_start(run)
    return run.history_of(None if start is None else start_state(run.problem, start), o.progress)


def resume_history(checkpoint: StrPath, t_end: float | None = None, *,
                   options: RunOptions | None = None) -> History:
    """Continue the run checkpointed in ``checkpoint`` (:meth:`Run.restart`) and return its
    whole :class:`~ekt_transient.history.History`: the case, the grid, the protocol, the
    output times and the checkpoint interval are the checkpoint's.  ``t_end`` after the
    checkpointed run's end extends it (:func:`extended_times`); ``options.every`` sets
    the snapshot interval of an extension, ``options.checkpoint_every`` a new checkpoint
    interval, ``options.checkpoint`` where the checkpoints go."""
    o = options or RunOptions()
    if o.log_snapshots or o.steep_deg != DEM_STEEP_DEG:
        raise ValueError("resume_history takes the snapshot spacing and the protocol from the"
                         " checkpoint; give only t_end (to extend the run), checkpoint, and"
                         " every or checkpoint_every to change the cadence")
    run = Run.restart(checkpoint, checkpoint=None if o.checkpoint is None else str(o.checkpoint),
                      t_end=t_end, every=o.every, checkpoint_every=o.checkpoint_every)
    if o.on_start is not None:
        o.on_start(run)
    return run.history_of(None, o.progress)


def mark_expanding(result: Profile, history: History) -> None:
    """The final state of a run found expanding (:class:`ExpansionCriterion`): regime
    "expanding", with the evidence in its statistics (the top's height a quarter of the
    run earlier, the time, the mean velocity) for its summary line."""
    t = np.asarray(history.t, dtype=float)
    h = np.asarray(history.diagnostics["h"], dtype=float)
    k = int(np.searchsorted(t, 0.75 * t[-1]))
    problem = history.problem
    assert problem is not None, "a run's history has its problem"
    u = np.asarray(history.profiles["u"][-1], dtype=float)
    result.regime = "expanding"
    result.converged = False
    result.stats.update(t_expanding=float(history.t_expanding), expanding_t0=float(t[k]),
                        expanding_h0=float(h[k]),
                        mean_velocity=float(np.sum(problem.dm * u) / problem.M))
