"""Steady cross-sections: the start from a column result, the relaxation, and the result
(fields per cell, the free surface h(y), the bed surface delta(y), the walls' traction,
slip and energy flux, span averages) with its npz file."""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from .. import kernels as K
from .._version import __version__
from ..case import Case, dump_toml
from ..column import STEADY
from ..files import atomic_write_bytes, npz_bytes
from ..io import Profile
from ..pseudotime import ConvergenceError, PseudoTimeOptions, PseudoTimeStats, StallError, pseudo_time
from ..routes import NEAR_STEADY, _accumulate, _stalling, _with_cell_on_side, solve_steady, trial_options
from ..steady import SteadyProblem, prolong_profile
from . import kernels as XK
from .problem import CrossSection


def column_start(problem: CrossSection, profile: Profile | None = None) -> np.ndarray:
    """The cross-section state of a column result (``profile``; default: the column's
    steady state of the same case, with its span-averaged wall friction law), extruded
    across the span."""
    if profile is None:
        profile = solve_steady(problem.case, cells=problem.N)
    grid = SteadyProblem.for_case(problem.case, problem.N)
    return problem.extrude(prolong_profile(profile, grid))


@dataclass
class CrossSectionResult:
    """A steady cross-section.  Cell fields are (Ny, N) (span column j, mass cell i);
    the per-column numbers (Ny,); the wall arrays (N,) belong to the right-hand wall
    y = +W/2 (the left one mirrors it in a symmetric state)."""
    y: np.ndarray
    m: np.ndarray
    z: np.ndarray
    nu: np.ndarray
    T: np.ndarray
    u: np.ndarray
    p: np.ndarray
    h: np.ndarray
    delta: np.ndarray
    u_h: np.ndarray
    column_flux: np.ndarray          # int nu u dz of each column
    wall_z: np.ndarray
    wall_shear: np.ndarray
    wall_pressure: np.ndarray
    wall_slip: np.ndarray
    wall_T: np.ndarray
    wall_energy_flux: np.ndarray
    wall_u: np.ndarray               # u of the wall cell (half a cell from the wall)
    W: float
    half: bool
    walls: str
    converged: bool
    residual: float
    stats: dict = field(default_factory=dict)
    case_toml: str = ""
    version: str = __version__

    # ---- headline numbers
    @property
    def flux(self) -> float:
        """Span-averaged mass flux per unit width, (1/W) int int nu u dz dy."""
        return float(np.mean(self.column_flux))

    @property
    def mean_h(self) -> float:
        return float(np.mean(self.h))

    @property
    def mean_delta(self) -> float:
        return float(np.nanmean(self.delta)) if np.any(np.isfinite(self.delta)) else math.nan

    @property
    def mean_u_top(self) -> float:
        return float(np.mean(self.u_h))

    @property
    def wall_mu(self) -> np.ndarray:
        """The effective wall friction the walls produce: shear traction / pressure."""
        with np.errstate(divide="ignore", invalid="ignore"):
            return self.wall_shear / self.wall_pressure

    @property
    def wall_ratio(self) -> np.ndarray:
        """u_s / T^1/2 at the wall (slip over the wall cell's thermal speed)."""
        return self.wall_slip / np.sqrt(self.wall_T)

    def span_average(self, z_grid: np.ndarray) -> dict:
        """Span averages at fixed heights: nu (0 above h(y)), and u, T, p where every
        column's cells reach z (NaN above the lowest column's top cell)."""
        out = {}
        for name in ("nu", "u", "T", "p"):
            f = getattr(self, name)
            vals = np.full((len(self.y), len(z_grid)), np.nan)
            for j in range(len(self.y)):
                inside = z_grid <= self.z[j, -1]
                vals[j, inside] = np.interp(z_grid[inside], self.z[j], f[j])
            if name == "nu":
                out[name] = np.mean(np.where(np.isnan(vals), 0.0, vals), axis=0)
            else:
                out[name] = np.mean(vals, axis=0)     # NaN above the lowest column top
        return out

    def summary(self) -> str:
        return (f"cross-section W = {self.W:g} ({len(self.y)} columns{' , half span' if self.half else ''},"
                f" walls {self.walls}): flux = {self.flux:.4f}, h = {self.mean_h:.3f},"
                f" delta = {self.mean_delta:.3f}, u_top = {self.mean_u_top:.4f}"
                f" (centre {self.u_h[np.argmin(np.abs(self.y))]:.4f}, wall {self.u_h[-1]:.4f}),"
                f" residual {self.residual:.1e}")

    def to_arrays(self) -> dict:
        out = {k: np.asarray(getattr(self, k)) for k in (
            "y", "m", "z", "nu", "T", "u", "p", "h", "delta", "u_h", "column_flux", "wall_z",
            "wall_shear", "wall_pressure", "wall_slip", "wall_T", "wall_energy_flux", "wall_u",
            "W", "half", "walls", "converged", "residual", "case_toml", "version")}
        out["kind"] = np.asarray("cross_section")
        for k, v in self.stats.items():
            out[f"stats_{k}"] = np.asarray(v)
        return out

    def write(self, path) -> None:
        atomic_write_bytes(path, npz_bytes(self.to_arrays()))

    @classmethod
    def read(cls, path) -> CrossSectionResult:
        with np.load(path, allow_pickle=False) as data:
            d = {k: data[k] for k in data.files}
        if str(d.pop("kind", "")) != "cross_section":
            raise ValueError(f"{path}: not a cross-section result")
        stats = {k[6:]: d.pop(k).item() for k in list(d) if k.startswith("stats_")}
        scalars = {"W": float, "half": bool, "walls": str, "converged": bool,
                   "residual": float, "case_toml": str, "version": str}
        for k, conv in scalars.items():
            d[k] = conv(d[k].item() if d[k].shape == () else d[k])
        return cls(**d, stats=stats)


def make_result(problem: CrossSection, x: np.ndarray, converged: bool, stats=None) -> CrossSectionResult:
    """The result of a cross-section state."""
    col = problem.col
    Ny, N = problem.Ny, problem.N
    X = problem.columns(x)
    z = np.empty((Ny, N))
    nu, T, u, p = (np.empty((Ny, N)) for _ in range(4))
    h, delta, u_h, flux = (np.empty(Ny) for _ in range(4))
    for j in range(Ny):
        xj = np.ascontiguousarray(X[j])
        d = col.diagnostics(xj)
        cell = d.cell
        dz = cell[:, K.DZ]
        z[j] = np.cumsum(dz) - 0.5 * dz
        nu[j] = cell[:, K.NUCELL]
        T[j] = np.exp(STEADY.view(xj, "ln_T"))
        u[j] = STEADY.view(xj, "u")
        p[j] = cell[:, K.PCELL]
        # the column's own result of this column: h, delta, u_h and the flux by the
        # column's conventions (the profile with its base and top points, Profile.flux)
        prof = col.to_result(xj, True, PseudoTimeStats())
        h[j], delta[j], u_h[j], flux[j] = prof.h, prof.delta, prof.u_top, prof.flux
    lnp, lnT, uu = problem.cell_fields(x)
    *_, diag = problem.lateral(lnp, lnT, uu)
    jw = Ny - 1
    st = {}
    if stats is not None:
        st = dict(steps=stats.steps, newton_iterations=stats.newton_iterations,
                  rejected_steps=stats.rejected, wall_time=stats.wall_time,
                  regime_trials=stats.regime_trials)
    R, scale = problem.residual(x)
    return CrossSectionResult(
        y=problem.y, m=col.mc, z=z, nu=nu, T=T, u=u, p=p, h=h, delta=delta, u_h=u_h,
        column_flux=flux, wall_z=z[jw], wall_shear=diag[jw, :, XK.LSW],
        wall_pressure=diag[jw, :, XK.LPW], wall_slip=diag[jw, :, XK.LUS], wall_T=T[jw],
        wall_energy_flux=diag[jw, :, XK.LQW], wall_u=u[jw], W=problem.W, half=problem.half,
        walls=problem.walls, converged=converged,
        residual=float(np.max(np.abs(R) / np.maximum(scale, 1e-300))), stats=st,
        case_toml=dump_toml(problem.case))


def relax(problem: CrossSection, x0: np.ndarray, options: PseudoTimeOptions,
          total: PseudoTimeStats, progress=None, depth: int = 0, max_depth: int = 6) -> np.ndarray:
    """Pseudo-time relaxation with the column's regime trials (``routes.relax``): a
    relaxation that stalls close to steady has a cell caught at the kink of the regime
    switch; the cells of its span column nearest nu_c (and the worst cell) are moved to
    the bed side, then to the collisional side, and relaxed again (recursively, up to
    ``max_depth`` cells: several columns may each hold one)."""
    try:
        x, st = pseudo_time(problem, x0, _stalling(options), progress=progress)
        _accumulate(total, st)
        return x
    except StallError as exc:
        stalled = exc
    if stalled.report.get("residual", 1.0) > NEAR_STEADY or depth >= max_depth:
        raise stalled
    x_stalled = stalled.report["state"]
    j = int(stalled.report["row"]) // problem.nc
    X = problem.columns(x_stalled)
    nu = problem.col.diagnostics(np.ascontiguousarray(X[j])).nu
    gap = np.abs(nu - problem.col.prm[K.NUC])
    near = [int(k) for k in np.argsort(gap)[:3]] + [int(stalled.report["cell"])]
    for k in dict.fromkeys(near):
        for ratio in (1.01, 0.99):
            trial = x_stalled.copy()
            problem.columns(trial)[j] = _with_cell_on_side(problem.col, np.ascontiguousarray(X[j]),
                                                           k, ratio)
            try:
                x = relax(problem, trial, trial_options(options), total, progress, depth + 1,
                          max_depth)
            except ConvergenceError:
                continue
            total.regime_trials += 1
            return x
    raise stalled


def prolong_span(coarse: CrossSection, x: np.ndarray, fine: CrossSection) -> np.ndarray:
    """A state of ``fine`` (more columns, the same mass grid) from one of ``coarse``:
    every unknown interpolated linearly in y between the coarse columns' centres
    (constant beyond the outer ones)."""
    Xc = coarse.columns(x)
    Xf = np.empty((fine.Ny, fine.nc))
    for k in range(fine.nc):
        Xf[:, k] = np.interp(fine.y, coarse.y, Xc[:, k])
    return Xf.ravel()


def solve_cross_section(case: Case, span_cells: int = 16, cells: int = 100, half: bool = False,
                        walls: str = "jenkins", start: np.ndarray | Profile | None = None,
                        options: PseudoTimeOptions | None = None, progress=None,
                        sequencing: bool = False,
                        **wall) -> tuple[CrossSectionResult, CrossSection, np.ndarray]:
    """Relax the cross-section of ``case`` to its steady state from a column start
    (``start``: a column Profile, a cross-section state, or None: the case's column
    steady state).  From a column start the span is sequenced (``sequencing``): the
    coarsest level is the column state extruded, each finer level starts from the
    coarser steady state.  Returns (result, problem, x)."""
    options = options or PseudoTimeOptions(tolerance=case.numerics.tolerance, dtau0=0.1,
                                           max_steps=case.numerics.max_steps)
    t0 = time.perf_counter()
    stats = PseudoTimeStats()
    if isinstance(start, np.ndarray):
        problem = CrossSection(case, span_cells, cells, half=half, walls=walls, **wall)
        x = relax(problem, start, options, stats, progress)
    else:
        # sequencing across the span: relax on span_cells / 2, / 4, ... (>= 2 columns,
        # or 1 column of a half span) first, each start the coarser state interpolated
        levels = [int(span_cells)]
        while levels[-1] % 2 == 0 and levels[-1] // 2 >= (1 if half else 2) and sequencing:
            levels.append(levels[-1] // 2)
        levels = levels[::-1]
        coarse = None
        x = np.empty(0)
        for ny in levels:
            problem = CrossSection(case, ny, cells, half=half, walls=walls, **wall)
            x0 = column_start(problem, start) if coarse is None else prolong_span(coarse, x, problem)
            x = relax(problem, x0, options if coarse is None else trial_options(options, 1.0),
                      stats, progress)
            coarse = problem
    stats.wall_time = time.perf_counter() - t0
    return make_result(problem, x, True, stats), problem, x
