"""A parameter sweep as plain arrays (:class:`SweepData`), read from the Dataset, netCDF
file or CSV records ``ekt sweep`` writes, and what its figure derives from them: the
title, the end of the flowing branch theta_stop and the minimum hold-up for a bed."""
from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from .common import PlotError, case_name

if TYPE_CHECKING:
    from collections.abc import Mapping, Sequence

    from xarray import Dataset

    from .._typing import StrPath

SWEEP_DIMS = ("M", "theta_deg", "W")
SWEEP_REQUIRED = ("regime", "h", "delta", "flux")
#: (regime value, legend entry, colour) of the regime maps, in the order of their codes 0, 1,
#: 2, 3, 4; the next code is a failed case
SWEEP_REGIMES = (("no bed", "no bed", "#f9c98f"), ("bed", "bed", "#a6cee3"),
                 ("rest", "at rest", "#d4d4d4"), ("expanding", "expanding (no steady state)",
                                                  "#e7a3c9"),
                 ("no state", "no state (mean-free-path top)", "#8c6bb1"))
#: the material's fields as symbols, for the title of a sweep with a non-default material
MATERIAL_SYMBOLS = dict(restitution_normal="e_n", restitution_tangential="e_t", friction="μ",
                        effective_restitution="ε", stiffness="k_n", critical_volume_fraction="ν_c",
                        wall_friction_constant="C", elastic_coefficient="a_el")


@dataclass
class SweepData:
    """A sweep Dataset as plain arrays on (M, theta_deg, W), sorted ascending; ``regime`` is
    ``"bed"``, ``"no bed"``, ``"rest"`` or ``""``; ``failed`` marks the failed cases (no
    regime, or an error); ``values`` the float variables (NaN where absent)."""
    M: np.ndarray
    theta: np.ndarray
    W: np.ndarray
    regime: np.ndarray
    failed: np.ndarray
    dense: np.ndarray
    converged: np.ndarray
    values: dict
    attrs: dict
    outside: np.ndarray | None = None   # outside the top condition's range (io.TOP_BOUNDS)

    @property
    def flowing(self):
        return (self.regime == "bed") | (self.regime == "no bed")


def _sweep_strings(values) -> np.ndarray:
    out = np.empty(np.shape(values), dtype=object)
    for idx, v in np.ndenumerate(np.asarray(values, dtype=object)):
        if isinstance(v, bytes):
            v = v.decode("utf-8", "replace")
        out[idx] = v.strip() if isinstance(v, str) else ""
    return out.astype(str)


def _sweep_flags(values) -> np.ndarray:
    v = np.asarray(values, dtype=float)
    return np.isfinite(v) & (v > 0.5)


def sweep_data(ds: Dataset | StrPath) -> SweepData:
    """The arrays of a sweep ``ds`` (an ``xarray.Dataset`` or the path of its netCDF file);
    :class:`PlotError` when it is not a sweep."""
    if isinstance(ds, (str, os.PathLike)):
        import xarray as xr

        try:
            with xr.open_dataset(ds) as opened:
                ds = opened.load()
        except (OSError, ValueError) as exc:
            raise PlotError(f"{ds}: cannot read the sweep ({exc})") from None
    missing = [d for d in SWEEP_DIMS if d not in ds.coords]
    missing += [v for v in SWEEP_REQUIRED if v not in ds.data_vars]
    if missing:
        raise PlotError("not a sweep Dataset: it has no " + ", ".join(missing) + " (it needs the"
                        " coordinates M, theta_deg, W and the variables " + ", ".join(SWEEP_REQUIRED)
                        + ")")
    ds = ds.sortby(list(SWEEP_DIMS))
    coords = {d: np.asarray(ds[d].values, dtype=float) for d in SWEEP_DIMS}
    shape = tuple(c.size for c in coords.values())

    def get(name, default=np.nan):
        if name not in ds.data_vars:
            return np.full(shape, default)
        return np.asarray(ds[name].transpose(*SWEEP_DIMS).values)

    return _sweep_arrays(coords, get, dict(ds.attrs))


def sweep_data_from_records(records: Sequence[Mapping[str, Any]],
                            attrs: Mapping[str, Any] | None = None) -> SweepData:
    """The arrays of a sweep given as its records (one dict per case, as the rows of the
    CSV table ``ekt sweep -o sweep.csv`` writes: ``sweep.read_sweep_csv``)."""
    if not records:
        raise PlotError("a sweep with no cases")
    coords = {d: np.asarray(sorted({float(r[d]) for r in records}), dtype=float)
              for d in SWEEP_DIMS}
    shape = tuple(c.size for c in coords.values())
    index = {d: {v: i for i, v in enumerate(coords[d])} for d in SWEEP_DIMS}

    def get(name, default=np.nan):
        strings = isinstance(default, str)
        out = np.full(shape, default, dtype=object if strings else float)
        for r in records:
            if name in r:
                at = tuple(index[d][float(r[d])] for d in SWEEP_DIMS)
                out[at] = r[name] if strings else float(r[name])
        return out

    return _sweep_arrays(coords, get, dict(attrs or {}))


def _sweep_arrays(coords, get, attrs) -> SweepData:
    regime = _sweep_strings(get("regime", ""))
    error = _sweep_strings(get("error", ""))
    known = np.isin(regime, [r for r, *_ in SWEEP_REGIMES])
    failed = ~known | (error != "")
    regime = np.where(failed, "", regime)
    values = {name: np.asarray(get(name), dtype=float)
              for name in ("delta", "h", "flux", "u_top", "s0", "p0", "nu_h", "p_h", "T_base",
                           "theta_stop", "top_load", "top_supply", "top_jump", "wall_time")}
    converged = get("converged", 1.0)
    return SweepData(M=coords["M"], theta=coords["theta_deg"], W=coords["W"], regime=regime,
                     failed=failed, dense=_sweep_flags(get("dense_top", 0.0)),
                     converged=_sweep_flags(converged) | ~np.isfinite(np.asarray(converged, float)),
                     values=values, attrs=attrs,
                     outside=_sweep_flags(get("outside_top_range", 0.0)))


def _material_text(case_toml) -> str:
    """``paper material`` or the fields that differ from it, e.g. ``material: μ = 0.3``."""
    import tomllib
    from dataclasses import asdict

    from ..case import Material

    try:
        material = tomllib.loads(str(case_toml or "")).get("material", {})
    except tomllib.TOMLDecodeError:
        return ""
    changed = []
    for name, default in asdict(Material()).items():
        value = material.get(name, default)
        if isinstance(value, (int, float)) and not math.isclose(float(value), default, rel_tol=1e-12):
            changed.append(f"{MATERIAL_SYMBOLS.get(name, name)} = {float(value):g}")
    return "material: " + ", ".join(changed) if changed else "paper material"


def span_text(values, unit="") -> str:
    return f"{values[0]:g}{unit}" if values.size == 1 else f"{values[0]:g}–{values[-1]:g}{unit}"


def sweep_title(sw: SweepData, width=110) -> str:
    """The title of a sweep figure: its title or case name, then the material, the ranges
    swept, the resolution and the version of the package that ran it (lines of at most
    about ``width`` characters)."""
    attrs = sw.attrs
    toml = str(attrs.get("case_toml", "") or "")
    title = str(attrs.get("title", "") or "").strip()
    name = case_name(toml)
    head = title or (f"sweep of {name}" if name else "parameter sweep")
    # a case named from its numbers (flags alone) says no more than the ranges below
    numbers = re.fullmatch(r"M[-+.\deE]+_theta[-+.\deE]+_W[-+.\deE]+", name or "")
    if name and title and name not in title and not numbers:
        head += f" (case {name})"
    details = [rf"$M/(\rho_p d)$ = {span_text(sw.M)}, θ = {span_text(sw.theta, '°')},"
               f" W/d = {span_text(sw.W)}"]
    if toml:
        details.append(_material_text(toml))
    if attrs.get("cells", "") not in ("", None):
        details.append(f"{attrs['cells']} cells")
    if attrs.get("version", ""):
        details.append(f"ekt_transient {attrs['version']}")
    lines, details = [head], [d for d in details if d]
    for d in details:
        if len(lines) > 1 and len(lines[-1]) + len(d) + 2 <= width:
            lines[-1] += "; " + d
        else:
            lines.append(d)
    return "\n".join(lines)


def stop_line(sw: SweepData, k, spread=False):
    """theta_stop per M at the k-th W: the rest cases' recorded ``theta_stop`` (their
    median), else the lowest flowing angle above the rest cases (``exact`` False); NaN for
    an M without rest cases. With ``spread``, also the (lowest, highest) recorded value per M,
    which should agree: all rest cases of one (M, W) lie below the same branch end."""
    out, exact = np.full(sw.M.size, np.nan), np.zeros(sw.M.size, bool)
    lo, hi = np.full(sw.M.size, np.nan), np.full(sw.M.size, np.nan)
    for i in range(sw.M.size):
        rest = np.isin(sw.regime[i, :, k], ("rest", "no state"))   # both below the branch end
        if not rest.any():
            continue
        recorded = sw.values["theta_stop"][i, rest, k]
        recorded = recorded[np.isfinite(recorded)]
        if recorded.size:
            out[i], exact[i] = np.median(recorded), True
            lo[i], hi[i] = recorded.min(), recorded.max()
            continue
        above = sw.flowing[i, :, k] & (sw.theta > sw.theta[rest].max())
        if above.any():
            out[i] = sw.theta[above].min()
    return (out, exact, lo, hi) if spread else (out, exact)


def min_holdup_line(sw: SweepData, k, log=False):
    """The minimum hold-up for a bed per theta at the k-th W: between the largest M without
    a bed and the next larger M with one (their midpoint, geometric when ``log``); NaN where
    the sweep has not both, or where a failed case between them leaves it open."""
    out = np.full(sw.theta.size, np.nan)
    for j in range(sw.theta.size):
        regime = sw.regime[:, j, k]
        no_bed, bed = sw.M[regime == "no bed"], sw.M[regime == "bed"]
        if not (no_bed.size and bed.size):
            continue
        lo = no_bed.max()
        hi = bed[bed > lo]
        if not hi.size:
            continue
        hi = hi.min()
        failed = sw.M[sw.failed[:, j, k]]
        if ((failed > lo) & (failed < hi)).any():
            continue
        out[j] = math.sqrt(lo * hi) if log else 0.5 * (lo + hi)
    return out
