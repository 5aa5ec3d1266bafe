"""Branches of steady states: pseudo-arclength continuation in theta, M or W from a
converged state (``ekt branch``), with the stability of each point, its folds (the
stopping angle theta_stop, hysteresis) and where the bed appears or vanishes.

case -> routes.SteadySolve (start) -> continuation.trace_branch on the steady residual
and its parameter derivative (SteadyProblem.parameter_derivative) ->
per point: headline numbers, regime, the rightmost eigenvalue of the physical-time
Jacobian (dynamics.PhysicalTimeProblem) -> BranchResult (CSV / NetCDF / figure).
"""
from __future__ import annotations

import math
import re
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import fileio, kernels
from ._typing import StrPath
from .case import CONTROLS, Case, CaseError
from .column import STEADY
from .continuation import (
    ArclengthSteps,
    ArclengthSystem,
    Branch,
    BranchHooks,
    BranchPoint,
    trace_branch,
)
from .dynamics import PhysicalTimeProblem
from .fileio import read_rows
from .io import (
    REGIME_CODES,
    UNITS,
    Profile,
    ResultFileError,
    read_table,
)
from .pseudotime import ConvergenceError, PseudoTimeStats
from .results import HEADLINE_NUMBERS
from .routes import SteadySolve, default_options, relax, trial_options
from .steady import SteadyProblem

#: the control parameters (one table: case.CONTROLS), by the name the branch files use
PARAMETERS = CONTROLS
#: a branch's columns: the headline record's numbers (the stopping angle aside: a branch
#: point flows), its regime, and the stability of the point
COLUMNS = (("theta_deg", "M", "W") + tuple(k for k in HEADLINE_NUMBERS if k != "theta_stop")
           + ("regime", "stable", "rightmost_eigenvalue", "stability_note"))
TEXT_COLUMNS = ("regime", "stability_note")
#: a step across a kink that changes the top velocity by more than this factor has left
#: the arm (the relaxation found another steady state)
ARM_JUMP = 1.5
#: columns a table written by an earlier version may lack (read as NaN or "")
LATER_COLUMNS = ("top_load", "top_supply", "top_jump", "stability_note")


@dataclass
class BranchResult:
    """The traced branch: one dict per point (keys ``COLUMNS``), the folds (values of
    the parameter where it turns), the bed events, why the trace ended; with
    ``trace(..., profiles=True)`` also each point's steady :class:`~ekt_transient.results.Profile`
    (its labels and ``case_toml`` at the point's parameter)."""
    parameter: str
    points: list = field(default_factory=list)
    profiles: list = field(default_factory=list)
    folds: list = field(default_factory=list)
    #: one dict per fold: value, kind ("fold" or "branch point"), flux there, and the arms
    #: on either side (flux and stability of the neighbouring points: fold_text)
    fold_details: list = field(default_factory=list)
    bed_events: list = field(default_factory=list)     # (value, "appears" | "vanishes")
    stopped: str = ""
    case_name: str = ""
    wall_time: float = 0.0

    @property
    def values(self) -> np.ndarray:
        key = CONTROLS[self.parameter][1]
        return np.array([p[key] for p in self.points])

    def column(self, key: str) -> np.ndarray:
        return np.array([p[key] for p in self.points])

    def summary(self) -> str:
        name = CONTROLS[self.parameter][1]
        v = self.values
        parts = [f"{len(self.points)} points, {name} {v.min():.4g} .. {v.max():.4g}"]
        if self.fold_details:
            parts += [fold_text(f, name) for f in self.fold_details]
        elif self.folds:
            parts.append("folds at " + ", ".join(f"{name} = {f:.6g}" for f in self.folds))
        else:
            parts.append("no fold")
        parts += [f"bed {kind} near {name} = {value:.4g}" for value, kind in self.bed_events]
        parts.append(f"ended: {self.stopped}")
        return "; ".join(parts)

    def metadata(self) -> dict:
        """What the table's rows do not say: the parameter, the case, the folds, the bed
        events, why the trace ended, its wall time."""
        return {"kind": "branch", "parameter": self.parameter, "case": self.case_name,
                "folds": [float(f) for f in self.folds],
                "fold_details": self.fold_details,
                "bed_events": [[float(v), kind] for v, kind in self.bed_events],
                "stopped": self.stopped, "wall_time": float(self.wall_time)}

    def write(self, path: StrPath) -> None:
        """Write the branch through the file layer (:func:`ekt_transient.fileio.write`):
        CSV (one row per point, keys ``COLUMNS``; the rest in the sidecar ``path.json``)
        or NetCDF (dimension ``point``, the regime as its code ``REGIME_CODES``)."""
        suffix = Path(path).suffix.lower()
        if suffix not in (".csv", ".nc"):
            raise ResultFileError(f"branch output {path} must end in .csv or .nc")
        fileio.write(self.to_dataset(netcdf=suffix == ".nc"), path)

    def to_dataset(self, netcdf: bool = False) -> fileio.Dataset:
        """The branch as the file layer's Dataset along ``point``: a CSV's columns and
        metadata, or (``netcdf``) numbers only, the regime as its code."""
        if not netcdf:
            meta = {k: v for k, v in self.metadata().items() if k != "kind"}
            ds = fileio.Dataset("branch", attrs=meta)
            for k in COLUMNS:
                values = [p[k] for p in self.points]
                ds.add(k, ("point",), np.array(values, dtype=str if k in TEXT_COLUMNS else float),
                       UNITS.get(k, ""))
            return ds
        ds = fileio.Dataset("branch", attrs={
            "parameter": self.parameter, "case": self.case_name, "stopped": self.stopped,
            "folds": " ".join(repr(float(f)) for f in self.folds)})
        for k in COLUMNS:
            if k not in TEXT_COLUMNS:
                ds.add(k, ("point",), self.column(k).astype(float), UNITS[k])
        ds.add("regime", ("point",), np.array([REGIME_CODES.get(r, np.nan)
                                               for r in self.column("regime")]),
               ", ".join(f"{c:g} {r}" for r, c in REGIME_CODES.items()))
        return ds


def _stable_word(value) -> str:
    return {1.0: "stable", 0.0: "unstable"}.get(value, "stability not known")


def fold_text(fold: dict, name: str = "theta_deg") -> str:
    """A fold for the summary line: where, the flux there, and which arm is stable, e.g.
    ``fold at theta_deg = 23.04 (flux 0.2404): arm of flux 0.4861 stable, arm of flux
    0.114 unstable``."""
    arms = sorted(fold.get("arms", []), key=lambda a: -a["flux"])
    sides = ", ".join(f"arm of flux {a['flux']:.4g} {_stable_word(a['stable'])}" for a in arms)
    return (f"{fold['kind']} at {name} = {fold['value']:.6g} (flux {fold['flux']:.4g})"
            + (f": {sides}" if sides else ""))


def fold_details(points: list, turns: list, refined: list, singular: list,
                 key: str) -> list[dict]:
    """The folds of a traced branch: every point where the parameter turns (``turns``,
    indices into ``points``), its value the located fold (``refined``, regula falsi on
    dlam/ds) where one lies within the turn's bracket, else the turning point's own; and
    every branch point (``singular``: where the bordered matrix was singular).  Each with
    the flux there and, per arm (the neighbouring points before and after), its flux and
    stability label."""
    out = []
    for k in turns:
        a, b, c = points[k - 1], points[k], points[k + 1]
        lo, hi = sorted((a[key], c[key]))
        lo, hi = min(lo, b[key]), max(hi, b[key])
        near = [f for f in refined if lo - 1e-9 <= f <= hi + 1e-9]
        value = min(near, key=lambda f: abs(f - b[key])) if near else b[key]
        out.append({"value": float(value), "kind": "fold", "flux": float(b["flux"]),
                    "index": int(k),
                    "arms": [{"flux": float(p["flux"]), "stable": _as_label(p["stable"])}
                             for p in (a, c)]})
    for value in singular:
        k = int(np.argmin([abs(p[key] - value) for p in points]))
        out.append({"value": float(value), "kind": "branch point",
                    "flux": float(points[k]["flux"]), "index": k, "arms": []})
    return sorted(out, key=lambda f: f["index"])


def _as_label(stable) -> float | None:
    return None if stable is None or not math.isfinite(stable) else float(stable)


def at_parameter(problem: SteadyProblem, parameter: str, value: float) -> SteadyProblem:
    """The problem at ``parameter = value``, its case saying so: theta and W change in
    place (``ColumnProblem.set_parameter``); M changes the mass grid (a new problem with
    the same number of cells, ``SteadyProblem.with_mass``).  Raises CaseError outside the
    field's range."""
    if parameter == "M":
        return problem if value == problem.M else problem.with_mass(value)
    problem.set_parameter(parameter, value)
    return problem


def read_branch(path: StrPath) -> BranchResult:
    """A branch written by ``ekt branch -o branch.csv`` (:meth:`BranchResult.write`); a
    table written before sidecars gives the parameter, case, folds and end from its
    ``#`` lines.

    Raises
    ------
    ResultFileError
        Missing file, or not a branch table.
    """
    header, rows, meta = read_table(path, "branch file")
    missing = [k for k in COLUMNS if k not in header and k not in LATER_COLUMNS]
    if missing or meta.get("parameter") not in PARAMETERS:
        raise ResultFileError(f"{path} is not a branch table written by ekt branch (no"
                              f" {', '.join(missing) or 'parameter'})")
    points = read_rows(path, header, rows, "branch file", text=TEXT_COLUMNS)
    for point in points:
        for k in LATER_COLUMNS:                      # written before these existed
            point.setdefault(k, "" if k in TEXT_COLUMNS else math.nan)
    folds = meta.get("folds", [])
    if isinstance(folds, str):    # a "# folds = a b" line
        folds = [float(f) for f in folds.split()]
    elif not isinstance(folds, list):
        folds = [float(folds)]
    return BranchResult(str(meta["parameter"]), points=points, folds=[float(f) for f in folds],
                        fold_details=list(meta.get("fold_details", [])),
                        bed_events=[(float(v), str(k)) for v, k in meta.get("bed_events", [])],
                        stopped=str(meta.get("stopped", "")), case_name=str(meta.get("case", "")),
                        wall_time=float(meta.get("wall_time", 0.0)))




def stability(case: Case, problem: SteadyProblem, x,
              profile: Profile | None = None) -> tuple[float, str]:
    """(rightmost eigenvalue, note): the largest real part of the eigenvalues of the
    physical-time problem linearised at the steady state x (> 0: unstable;
    ``PhysicalTimeProblem.linearisation``, the system ``ekt run`` integrates), or NaN and
    why it could not be computed.  ``profile``: x as a profile, where the caller has it."""
    tp = PhysicalTimeProblem(case, problem.column)
    tp.prm[:] = problem.prm
    tp.prm[kernels.ETA_N_MAX] = case.numerics.normal_viscosity_max
    if profile is None:
        profile = problem.to_result(x, True, PseudoTimeStats())
    y = tp.from_profile(profile)
    f = tp.rhs(y)
    if not np.all(np.isfinite(f)):
        return math.nan, "the physical-time problem is not defined at this state"
    # the steady tolerance is relative: so is the test (the top load can be 100 x the
    # column's weight low on the paper's branch)
    if np.max(np.abs(f)) > 1e-5 * max(1.0, float(np.max(profile.p))):
        return math.nan, (f"not an equilibrium of the physical-time problem"
                          f" (max |f| = {np.max(np.abs(f)):.1e})")
    J = tp.linearisation(y)
    if not np.all(np.isfinite(J)):
        return math.nan, "the linearisation is not finite at this state"
    return float(np.max(np.linalg.eigvals(J).real)), ""


def rightmost_eigenvalue(case: Case, problem: SteadyProblem, x) -> float:
    """The rightmost eigenvalue of :func:`stability` (NaN: unknown)."""
    return stability(case, problem, x)[0]


def point_record(problem: SteadyProblem, x, profile: Profile, with_stability: bool) -> dict:
    """One row of the branch: the state's headline record (``profile.headline()``, the
    profile of x) in the columns ``COLUMNS``, with its stability (and why it is unknown,
    where it is)."""
    headline = profile.headline()
    rec = {k: headline[k] for k in COLUMNS if k in headline}
    # the parameters as the problem holds them (its case follows them: set_parameter)
    rec.update(theta_deg=problem.parameter("theta"), M=problem.parameter("M"),
               W=problem.parameter("W"))
    if with_stability:
        lam, note = stability(problem.case, problem, x, profile)
        rec.update(stable=float(lam < 0.0) if math.isfinite(lam) else math.nan,
                   rightmost_eigenvalue=lam, stability_note=note)
    else:
        rec.update(stable=math.nan, rightmost_eigenvalue=math.nan,
                   stability_note="not computed (--no-stability)")
    return rec


class ControlProblem:
    """The steady problem as a function of one control parameter, in pacopy's style: the
    :class:`~ekt_transient.continuation.ContinuationProblem` that
    :class:`~ekt_transient.continuation.ArclengthSystem` follows.  ``problem`` is the
    steady problem at the last parameter asked for (:meth:`at`: theta and W change in
    place, M makes a new grid).  A corrector iterate outside the parameter's range is not
    on the branch: a NaN residual (Jacobian, derivative) makes the corrector fail there,
    and the step shrink."""

    def __init__(self, problem: SteadyProblem, parameter: str):
        self.problem = problem
        self.parameter = parameter
        self.bands = problem.bands

    def at(self, lam: float) -> SteadyProblem:
        """The steady problem at ``parameter = lam`` (:func:`at_parameter`)."""
        self.problem = at_parameter(self.problem, self.parameter, lam)
        return self.problem

    def residual(self, x: np.ndarray, lam: float) -> tuple[np.ndarray, np.ndarray]:
        try:
            return self.at(lam).residual(x)
        except CaseError:
            return np.full(x.size, math.nan), np.ones(x.size)

    def jacobian(self, x: np.ndarray, lam: float, R: np.ndarray) -> np.ndarray:
        try:
            return self.at(lam).jacobian(x, R)
        except CaseError:
            l, u = self.problem.bands
            return np.full((l + u + 1, x.size), math.nan)

    def df_dlambda(self, x: np.ndarray, lam: float) -> np.ndarray:
        """dR/dlam (``SteadyProblem.parameter_derivative``)."""
        try:
            return self.at(lam).parameter_derivative(x, self.parameter)
        except CaseError:
            return np.full(x.size, math.nan)

    def admissible(self, x: np.ndarray, lam: float) -> bool:
        return self.at(lam).admissible(x)


@dataclass(frozen=True)
class TraceOptions:
    """The options of :func:`trace` beside the range: the first and largest arclength
    step (in the parameter's units, roughly), the most points, whether to keep each
    point's profile (``BranchResult.profiles``), ``progress(record)`` after each point,
    ``stop(records)`` (the points so far) to end the trace when true, and the steady state
    at the start (default: solved by the direct route)."""
    ds: float = 0.5
    ds_max: float = 2.0
    max_points: int = 200
    profiles: bool = False
    progress: Callable[[dict], object] | None = None
    stop: Callable[[list], bool] | None = None
    start_profile: Profile | None = None


class BranchRecorder(BranchHooks):
    """The hooks of one trace (:class:`~ekt_transient.continuation.BranchHooks`): each
    point made a profile once and recorded (:func:`point_record`), the caller's progress
    and stop, and the step across a kink (:meth:`fallback`)."""

    def __init__(self, control: ControlProblem, result: BranchResult, with_stability: bool,
                 options: TraceOptions, span: tuple[float, float]):
        self.control, self.result, self.options = control, result, options
        self.with_stability = with_stability
        self.lo, self.hi = sorted(span)
        self.span = abs(span[1] - span[0])
        self.pseudo_time = default_options(control.problem.case)
        self.jumped: list[tuple[float, float]] = []

    def on_point(self, point: BranchPoint) -> None:
        problem = self.control.at(point.lam)
        profile = problem.to_result(point.x, True, PseudoTimeStats(), label=problem.case.name,
                                    route=f"branch in {self.control.parameter}")
        rec = point_record(problem, point.x, profile, self.with_stability)
        self.result.points.append(rec)
        if self.options.profiles:
            self.result.profiles.append(profile)
        if self.options.progress is not None:
            self.options.progress(rec)

    def stop(self, point: BranchPoint) -> bool:
        return self.options.stop is not None and bool(self.options.stop(self.result.points))

    def fallback(self, x: np.ndarray, lam: float,
                 direction: float) -> tuple[np.ndarray, float] | None:
        """Across a kink: a natural-parameter step relaxed in pseudo-time (with the
        regime trials of routes.relax), from the current state.  A relaxation that lands
        on another arm (the top velocity changed by more than ARM_JUMP for a step of a
        fraction of a degree) is not the branch going on: the trace ends there."""
        u_here = self.control.at(lam).diagnostics(x).top_u_h
        for fraction in (0.002, 0.01):
            target = min(self.hi, max(self.lo, lam + direction * fraction * self.span))
            if abs(target - lam) < 1e-12 * max(1.0, self.span):
                return None
            problem = self.control.at(target)
            try:
                x_new = relax(problem, x, trial_options(self.pseudo_time, dtau0=1.0),
                              PseudoTimeStats())
            except ConvergenceError:
                continue
            if problem.admissible(x_new):
                u_new = problem.diagnostics(x_new).top_u_h
                if max(u_new, u_here) > ARM_JUMP * max(min(u_new, u_here), 1e-300):
                    self.jumped.append((lam, target))
                    return None
                return x_new, target
        return None


def trace(case: Case, parameter: str, start: float, end: float, cells: int | None = None,
          stability: bool = True, *, options: TraceOptions | None = None) -> BranchResult:
    """Trace the steady branch of ``case`` in ``parameter`` ("theta" in degrees, "M" or
    "W") from ``start`` towards ``end`` (the trace may pass folds and turn back; it stops
    when it leaves the range on either side), on N = ``cells`` (default the case's), with
    the rightmost eigenvalue of the physical-time Jacobian at every point if
    ``stability``; ``options`` (:class:`TraceOptions`) the steps, profiles, progress, stop
    and start state."""
    if parameter not in CONTROLS:
        raise ValueError(f"parameter = {parameter!r}; allowed: {', '.join(CONTROLS)}")
    t0 = time.perf_counter()
    options = options or TraceOptions()
    at_start = case.with_control(**{parameter: float(start)})
    N = cells or case.numerics.cells
    profile = options.start_profile or SteadySolve(at_start, N, arms=False).solve()
    if profile.regime == "rest":
        raise ValueError(f"no flowing steady state at {parameter} = {start:g} to start from"
                         f" ({profile.summary()})")
    control = ControlProblem(SteadyProblem.for_case(at_start, N), parameter)
    x0 = control.problem.state_from_profile(profile)
    x_scale = np.ones_like(x0)
    STEADY.view(x_scale, "u")[:] = max(1.0, float(np.max(np.abs(STEADY.view(x0, "u")))))
    result = BranchResult(parameter, case_name=case.name)
    recorder = BranchRecorder(control, result, stability, options, (start, end))
    steps = ArclengthSteps(ds=options.ds, ds_max=options.ds_max, max_points=options.max_points,
                           lam_bounds=(recorder.lo - 1e-9, recorder.hi + 1e-9))
    branch = trace_branch(ArclengthSystem(control, x_scale), x0, float(start), float(end),
                          steps, recorder)
    finish(result, branch, recorder.jumped)
    result.wall_time = time.perf_counter() - t0
    return result


def finish(result: BranchResult, branch: Branch, jumped: list) -> None:
    """The traced branch's folds, why it ended, and where the bed appears or vanishes."""
    parameter = result.parameter
    key = CONTROLS[parameter][1]
    result.fold_details = fold_details(result.points, branch.turns, branch.folds,
                                       branch.singular, key)
    result.folds = [f["value"] for f in result.fold_details]
    # the continuation's parameter is "lam": say which it is
    result.stopped = re.sub(r"\blam\b", parameter, branch.stopped)
    if jumped:
        result.stopped += (f" (the arm ends there: relaxed at {parameter} ="
                           f" {jumped[-1][1]:.6g} it goes to another steady state)")
    for a, b in zip(result.points[:-1], result.points[1:]):
        if (a["regime"] == "bed") != (b["regime"] == "bed"):
            result.bed_events.append((0.5 * (a[key] + b[key]),
                                      "appears" if b["regime"] == "bed" else "vanishes"))
