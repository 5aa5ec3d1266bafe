"""Fit material or model parameters to measured profiles (``ekt fit``).

One parameter set is fitted to every data file together, as the paper fitted one wall
friction constant C to DEM runs of several widths and angles: each file is a run with its
own M, theta and W (in its header), and holds some of u, nu, T, p, s against z, with
optional standard deviations.  The fit is weighted least squares
(``scipy.optimize.least_squares``, trust-region reflective within the parameters' ranges):

    minimise  sum over files, fields, points of  r^2,   r = (model(z) - data(z)) / sigma,

with T compared in ln T (it spans decades through a bed).  The Jacobian of the residuals
comes from the sensitivities of the steady states, not from re-solving: for each file,
dx/dp = -J^-1 dR/dp with J the exact banded Jacobian at the steady state x and dR/dp a
central difference of the residual at fixed x (cheap: no solve); the profiles at the data
heights depend on p along dx/dp and also directly (nu, heights and stresses follow from
the state through the material), and both are taken in one difference.  Each file's
steady state is carried from one evaluation to the next (a relaxation from a close state
takes a few pseudo-steps).

Standard errors: with a standard deviation for every fitted field, the covariance is
(J^T J)^-1 ("measured" sigma); otherwise each field of each file is weighted by its own
r.m.s. (sigma = rms of the data, ln T: 1) and the covariance is scaled by the reduced
chi^2 ("scaled" sigma), as ``scipy.optimize.curve_fit`` does by default.
"""
from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, fields

import numpy as np
from scipy.linalg import solve_banded
from scipy.optimize import least_squares

from .case import Case, CaseError, Material, Model
from .io import CONTROL_META, DATA_FIELDS, MeasuredProfile, Profile
from .pseudotime import ConvergenceError, PseudoTimeOptions, PseudoTimeStats
from .routes import relax_from, solve_steady
from .steady import SteadyProblem

_SPECS = {f.name: (section, f.metadata) for section, cls in (("material", Material), ("model", Model))
          for f in fields(cls) if f.metadata.get("kind") == "float"}
#: the parameters a fit may take: every number of [material] and [model]
FITTABLE = tuple(_SPECS)
FIELDS = DATA_FIELDS
RELATIVE_STEP = 1e-6     # of a parameter, for dR/dp at fixed state (central)
STATE_STEP = 1e-7        # largest change of a state entry along dx/dp, for d(profile)/dp


class FitError(ValueError):
    """A fit that cannot be made as asked, or that did not converge (one line)."""


@dataclass
class FitResult:
    """The best parameters and what stands behind them.

    Attributes
    ----------
    params : list of str
        The fitted parameters (``[material]`` / ``[model]`` names).
    values, errors, start : numpy.ndarray
        Best values, their standard errors, the starting values.
    correlation : numpy.ndarray
        Correlation matrix of the estimates.
    sigma : str
        "measured" (every fitted field had standard deviations: errors from (J^T J)^-1)
        or "scaled" (errors scaled by the reduced chi^2).
    chi2, dof : float, int
        Sum of squared weighted residuals at the best values, and n - p.
    residuals : dict
        ``{file label: {field: rms weighted residual}}`` at the best values.
    evaluations, jacobians, steady_solves, wall_time : int, int, int, float
        Residual and Jacobian evaluations of the optimiser, steady solves (relaxations),
        seconds.
    message : str
        The optimiser's word on convergence.
    fitted, started : list of Profile
        Each file's steady state at the best and at the starting values.
    data : list of MeasuredProfile
    """
    params: list
    values: np.ndarray
    errors: np.ndarray
    start: np.ndarray
    correlation: np.ndarray
    sigma: str
    chi2: float
    dof: int
    residuals: dict
    evaluations: int
    jacobians: int
    steady_solves: int
    wall_time: float
    message: str
    fitted: list = field(default_factory=list)
    started: list = field(default_factory=list)
    data: list = field(default_factory=list)
    fields: list = field(default_factory=list)

    def to_dict(self) -> dict:
        """JSON-ready record (what ``ekt fit -o fit.json`` writes)."""
        return dict(
            params=list(self.params), values=self.values.tolist(), errors=self.errors.tolist(),
            start=self.start.tolist(), correlation=self.correlation.tolist(), sigma=self.sigma,
            chi2=self.chi2, dof=self.dof, residuals=self.residuals, fields=list(self.fields),
            evaluations=self.evaluations, jacobians=self.jacobians,
            steady_solves=self.steady_solves, wall_time=self.wall_time, message=self.message,
            data=[d.path or d.label for d in self.data],
            case_toml=self.fitted[0].case_toml if self.fitted else "")

    def summary(self) -> str:
        """Lines: each parameter with its error and start, the correlations, the residual
        per file and field, the cost."""
        lines = [f"{p} = {v:.6g} +- {e:.2g}  (from {s:.6g})"
                 for p, v, e, s in zip(self.params, self.values, self.errors, self.start)]
        n = len(self.params)
        for i in range(n):
            for j in range(i + 1, n):
                lines.append(f"correlation({self.params[i]}, {self.params[j]}) ="
                             f" {self.correlation[i, j]:+.3f}")
        for label, per_field in self.residuals.items():
            lines.append(f"{label}: rms weighted residual "
                         + ", ".join(f"{k} {v:.3g}" for k, v in per_field.items()))
        lines.append(f"chi2 = {self.chi2:.4g} for {self.dof} degrees of freedom ({self.sigma} sigma);"
                     f" {self.evaluations} evaluations, {self.jacobians} Jacobians,"
                     f" {self.steady_solves} steady solves, {self.wall_time:.1f} s; {self.message}")
        return "\n".join(lines)


# ------------------------------------------------------------------ the pieces
def parameter_spec(name: str):
    """(section, metadata) of a fittable parameter; FitError names the allowed ones."""
    if name not in _SPECS:
        raise FitError(f"--params: {name!r} is not a fittable parameter; fittable: "
                       + ", ".join(FITTABLE))
    return _SPECS[name]


def bounds_of(names, case: Case | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The parameters' ranges (case.py), open ends moved inside by a relative 1e-9; nu_c
    also above the case's initial packing (``case_from_dict`` requires it)."""
    lo, hi = [], []
    for name in names:
        meta = parameter_spec(name)[1]
        a = -np.inf if meta["lo"] is None else float(meta["lo"])
        b = np.inf if meta["hi"] is None else float(meta["hi"])
        if name == "critical_volume_fraction" and case is not None:
            a = max(a, case.initial.volume_fraction)
        if not meta["lo_closed"] and math.isfinite(a):
            a += 1e-9 * max(1.0, abs(a))
        if not meta["hi_closed"] and math.isfinite(b):
            b -= 1e-9 * max(1.0, abs(b))
        lo.append(a)
        hi.append(b)
    return np.array(lo), np.array(hi)


def with_parameters(case: Case, names, values) -> Case:
    """The case with the parameters set (validated)."""
    return case.with_overrides(**{f"{parameter_spec(n)[0]}.{n}": float(v)
                                  for n, v in zip(names, values)})


def compared(profile: Profile, z, key: str) -> np.ndarray:
    """A profile's ``key`` at heights ``z`` as the fit compares it: linear interpolation,
    T in ln T (it spans decades through a bed)."""
    if key == "T":
        return np.interp(z, profile.z, np.log(profile.T))
    return np.interp(z, profile.z, getattr(profile, key))


def sample(result: Profile, z, fields_=("u", "nu", "T"), noise: float = 0.0, rng=None,
           label: str = "") -> MeasuredProfile:
    """A result sampled at heights ``z`` (T interpolated in ln T), each value times
    (1 + noise N(0, 1)), with ``noise |value|`` as its standard deviation, and the run's
    M, theta, W in the header: synthetic data, e.g. to check that a fit recovers what
    made it."""
    rng = np.random.default_rng() if rng is None else rng
    z = np.asarray(z, dtype=float)
    columns = {"z": z}
    for key in fields_:
        v = np.exp(compared(result, z, key)) if key == "T" else compared(result, z, key)
        columns[key] = v * (1.0 + noise * rng.standard_normal(z.size))
        if noise > 0.0:
            columns[f"{key}_sd"] = noise * np.abs(v)
    meta = dict(M=f"{result.M:g}", theta=f"{result.theta_deg:g}", W=f"{result.W:g}")
    return MeasuredProfile(columns, label or result.label or "sample", meta=meta)


@dataclass
class FitTarget:
    """One data file: its case, the data to compare, the current steady state."""
    data: MeasuredProfile
    case: Case
    weights: dict            # field -> (z, observed (ln T for T), sigma) of finite points
    problem: SteadyProblem | None = None
    x: np.ndarray | None = None
    profile: Profile | None = None

    def observe_fields(self, profile: Profile) -> dict:
        """The weighted residuals of this file for a profile, per field."""
        out = {}
        for key, (z, obs, sigma) in self.weights.items():
            out[key] = (compared(profile, z, key) - obs) / sigma
        return out

    def observe(self, profile: Profile) -> np.ndarray:
        """The weighted residuals of this file for a profile, in one vector."""
        return np.concatenate(list(self.observe_fields(profile).values()))


def prepare(case: Case, data: list[MeasuredProfile], fields_: list[str]) -> tuple[list[FitTarget], str]:
    """A FitTarget per file: its control parameters from the header, the fields' finite points
    and their sigmas; the sigma mode ("measured" when every fitted field has an _sd)."""
    for key in fields_:
        if key not in FIELDS:
            raise FitError(f"--fields: {key!r} is not a field; fields are " + ", ".join(FIELDS))
    if not fields_:
        raise FitError("--fields: give at least one of " + ", ".join(FIELDS))
    runs, with_sd = [], set()
    for d in data:
        control = d.control()
        missing = [names[0] for key, names in CONTROL_META.items() if key not in control]
        if missing:
            raise FitError(f"data file {d.path}: no {', '.join(missing)} in its header"
                           f" (e.g. '# M = 25', '# theta = 30', '# W = 30')")
        try:
            run_case = case.with_overrides(**control)
        except CaseError as exc:
            raise FitError(f"data file {d.path}: {exc}") from None
        z = d.columns["z"]
        if np.any(z < 0.0):
            raise FitError(f"data file {d.path}: z = {float(np.min(z)):g} is below the base"
                           " (z >= 0 in the column)")
        weights = {}
        for key in fields_:
            if key not in d.columns:
                raise FitError(f"data file {d.path} has no {key} column (its columns:"
                               f" {', '.join(d.columns)}); fit --fields it has")
            values = d.columns[key]
            sd = d.columns.get(f"{key}_sd")
            ok = np.isfinite(values) & (values > 0 if key == "T" else True)
            with_sd.add(sd is not None)
            if sd is not None:
                ok &= np.isfinite(sd) & (sd > 0)
            if not np.any(ok):
                raise FitError(f"data file {d.path}: no usable {key} values")
            obs = np.log(values[ok]) if key == "T" else values[ok]
            if sd is not None:
                sigma = sd[ok] / values[ok] if key == "T" else sd[ok]
            else:
                rms = 1.0 if key == "T" else float(np.sqrt(np.mean(obs ** 2)))
                sigma = np.full(obs.size, rms if rms > 0 else 1.0)
            weights[key] = (z[ok], obs, sigma)
        runs.append(FitTarget(d, run_case, weights))
    if len(with_sd) > 1:
        raise FitError("--fields: give standard deviations (u_sd, ...) for every fitted field of"
                       " every file, or for none (measured and r.m.s. weights do not mix)")
    return runs, ("measured" if True in with_sd else "scaled")


# ------------------------------------------------------------------ the fit
def _values(params, p) -> str:
    return ", ".join(f"{n} = {v:.6g}" for n, v in zip(params, p))


class _Fit:
    """The state of one fit: the runs with their current steady states, the point p they
    are at, and the counts.  ``ensure(p)`` moves every run to p, each from its previous
    state, and commits only if all converge."""

    def __init__(self, runs, params, cells, options):
        self.runs, self.params, self.cells, self.options = runs, params, cells, options
        self.p = None
        self.counts = dict(solves=0, evaluations=0, jacobians=0)

    def ensure(self, p) -> None:
        if self.p is not None and np.array_equal(p, self.p):
            return
        moved = []
        for run in self.runs:
            try:
                run_case = with_parameters(run.case, self.params, p)
            except CaseError as exc:
                raise FitError(f"{_values(self.params, p)}: {exc}") from None
            if run.problem is None:
                profile = solve_steady(run_case, cells=self.cells)
                problem = SteadyProblem.for_case(run_case, self.cells)
                x = problem.state_from_profile(profile)
            else:
                problem = SteadyProblem(run_case, run.problem.column, run.problem.temperature_lag)
                x = relax_from(problem, run.x, self.options)
                profile = problem.to_result(x, True, PseudoTimeStats())
            self.counts["solves"] += 1
            if profile.regime == "rest":
                raise ConvergenceError(f"{run.data.label} is at rest: no flowing profile to fit")
            moved.append((problem, x, profile))
        for run, (problem, x, profile) in zip(self.runs, moved):
            run.problem, run.x, run.profile = problem, x, profile
        self.p = np.array(p, dtype=float)

    def residuals(self) -> np.ndarray:
        return np.concatenate([run.observe(run.profile) for run in self.runs])


def fit(case: Case, data: list[MeasuredProfile], params: list[str], fields_: list[str],
        cells: int | None = None, max_evaluations: int = 60,
        progress: Callable[[str], object] | None = None) -> FitResult:
    """Fit ``params`` of ``case`` to measured profiles.

    Parameters
    ----------
    case : Case
        Material, model and numerics; each data file's header sets M, theta and W.
    data : list of io.MeasuredProfile
        The measured runs (``io.read_measured``).
    params : list of str
        Names of [material] or [model] numbers (:data:`FITTABLE`), started from the case's.
    fields_ : list of str
        The fields compared: any of u, nu, T, p, s.
    cells : int, optional
        Mass cells of the steady states (default: the case's).
    max_evaluations : int
        Residual evaluations allowed to the optimiser.
    progress : callable, optional
        Called with a one-line message after each evaluation.

    Returns
    -------
    FitResult

    Raises
    ------
    FitError
        Unknown parameters or fields, a parameter that does not enter the model as
        configured, fields missing from a file, data outside the column, a steady solve
        that fails at the start, or a fit that does not converge.
    """
    clock = time.perf_counter()
    if not params:
        raise FitError("--params: give at least one of " + ", ".join(FITTABLE))
    for name in params:
        parameter_spec(name)
    if len(set(params)) != len(params):
        raise FitError("--params: a parameter is named twice")
    if max_evaluations < 1:
        raise FitError(f"--max-evaluations = {max_evaluations} must be at least 1")
    runs, sigma_mode = prepare(case, data, fields_)
    p0 = np.array([float(getattr(getattr(case, parameter_spec(n)[0]), n)) for n in params])
    lo, hi = bounds_of(params, case)
    state = _Fit(runs, params, cells or case.numerics.cells,
                 PseudoTimeOptions(tolerance=case.numerics.tolerance,
                                   max_steps=case.numerics.max_steps))
    try:
        state.ensure(p0)
    except ConvergenceError as exc:
        raise FitError(f"at the starting values {_values(params, p0)}: {exc}") from None
    check_inside(runs, "at the starting parameters")
    started = [run.profile for run in runs]
    J0 = np.vstack([sensitivities(run, params, p0, lo, hi) for run in runs])
    for k, name in enumerate(params):
        if not np.any(J0[:, k]):
            raise FitError(f"--params: {name} does not enter the profiles of this model"
                           f" ({case.model.describe() or 'the paper model'}); fit another")

    def residuals(p):
        try:
            state.ensure(p)
        except ConvergenceError:
            return np.full(J0.shape[0], np.nan)   # trf shrinks its step; the states stay
        state.counts["evaluations"] += 1
        r = state.residuals()
        if progress is not None:
            progress(f"{_values(params, p)}: chi2 = {float(r @ r):.6g}")
        return r

    def jacobian(p):
        state.ensure(p)
        state.counts["jacobians"] += 1
        return np.vstack([sensitivities(run, params, p, lo, hi) for run in runs])

    x_scale = np.where(p0 != 0.0, np.abs(p0), 1.0)
    sol = least_squares(residuals, p0, jac=jacobian, bounds=(lo, hi), x_scale=x_scale,
                        method="trf", max_nfev=max_evaluations)
    if sol.status <= 0:
        raise FitError(f"the fit did not converge in {max_evaluations} evaluations"
                       f" ({sol.message}); last values {_values(params, sol.x)}")
    state.ensure(sol.x)
    check_inside(runs, f"at the fitted values {_values(params, sol.x)}")
    r = state.residuals()
    J = jacobian(sol.x)
    chi2 = float(r @ r)
    dof = max(r.size - len(params), 1)
    # the covariance (J^T J)^-1 through the SVD of J, singular values below the noise
    # of a double dropped (as scipy.optimize.curve_fit)
    _, sv, VT = np.linalg.svd(J, full_matrices=False)
    keep = sv > np.finfo(float).eps * max(J.shape) * sv[0]
    if not np.all(keep):
        raise FitError("the parameters are not determined separately by these data (J is"
                       " rank-deficient): fit fewer parameters or add fields")
    cov = (VT.T / sv ** 2) @ VT
    if sigma_mode == "scaled":
        cov = cov * chi2 / dof
    errors = np.sqrt(np.diag(cov))
    # the correlations of the covariance (J^T J)^-1 itself: the scaling by chi2 cancels,
    # and data the model fits exactly (chi2 = 0, zero scaled errors: a result of ekt steady
    # fitted at its own parameters) leave them defined
    unscaled = (VT.T / sv ** 2) @ VT
    spread = np.sqrt(np.diag(unscaled))
    correlation = unscaled / np.outer(spread, spread)
    per_file = {}
    for k, run in enumerate(runs):
        assert run.profile is not None          # every run was solved by the fit
        label = run.data.label if run.data.label not in per_file else f"{run.data.label} ({k + 1})"
        per_file[label] = {key: float(np.sqrt(np.mean(v ** 2)))
                           for key, v in run.observe_fields(run.profile).items()}
    return FitResult(params=list(params), values=sol.x.copy(), errors=errors, start=p0,
                     correlation=correlation, sigma=sigma_mode, chi2=chi2, dof=dof,
                     residuals=per_file, evaluations=state.counts["evaluations"],
                     jacobians=state.counts["jacobians"], steady_solves=state.counts["solves"],
                     wall_time=time.perf_counter() - clock, message=str(sol.message),
                     fitted=[run.profile for run in runs], started=started,
                     data=[run.data for run in runs], fields=list(fields_))


def check_inside(runs, when: str) -> None:
    """FitError for data above the column's top h (the profiles end there)."""
    for run in runs:
        h = run.profile.h
        for key, (z, _, _) in run.weights.items():
            if np.max(z) > h:
                raise FitError(f"data file {run.data.path or run.data.label}: {key} at z ="
                               f" {float(np.max(z)):g} lies above the column (h = {h:.4g} {when})")


def sensitivities(run: FitTarget, params, p, lo, hi) -> np.ndarray:
    """d(weighted residuals of ``run``)/dp at its steady state x.  The state moves by
    dx/dp = -J^-1 dR/dp (the banded Jacobian, and a difference of R in p at fixed x), and
    the profiles depend on p also directly (nu from the equation of state, heights,
    stresses): the total derivative is one difference of the observed profiles of the
    problems at p +- h at the states x +- h dx/dp.  Central, or one-sided within the
    parameter's range at a bound."""
    problem, x = run.problem, run.x
    assert problem is not None and x is not None, "the run is solved first"
    _, _, ab = problem.residual_and_jacobian(x)
    l, u = problem.bands
    stats = PseudoTimeStats()
    columns = []
    for k in range(len(params)):
        h = RELATIVE_STEP * max(abs(p[k]), 1e-3)
        up, down = min(h, hi[k] - p[k]), min(h, p[k] - lo[k])
        steps = (up, -down) if up > 0.5 * h and down > 0.5 * h else ((h, 0.0) if up > down else (0.0, -h))
        shifted = []
        for step in steps:
            q = np.array(p, dtype=float)
            q[k] += step
            shifted.append(SteadyProblem(with_parameters(run.case, params, q), problem.column,
                                         problem.temperature_lag) if step else problem)
        width = steps[0] - steps[1]
        dR = (shifted[0].residual(x)[0] - shifted[1].residual(x)[0]) / width
        dx = -solve_banded((l, u), ab, dR)
        obs = [run.observe(prob.to_result(x + step * dx, True, stats))
               for prob, step in zip(shifted, steps)]
        columns.append((obs[0] - obs[1]) / width)
    return np.column_stack(columns)
