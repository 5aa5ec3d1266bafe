"""The result types of the package, on the bottom floor (they import nothing above
:mod:`ekt_transient.case`): :class:`~ekt_transient.results.Profile` (a column state:
profiles, scalars, headline numbers, provenance, solver statistics), the headline fields,
the regimes and their codes, the one units table :data:`~ekt_transient.results.UNITS`,
and the validity bounds of the top condition (:data:`~ekt_transient.results.TOP_BOUNDS`,
:func:`~ekt_transient.results.past_top_bounds`).  Reading and writing them is the file
layer's (:mod:`ekt_transient.io`).

A result (:class:`Profile`) holds 1-D profiles from base to top::

    z, nu, u, T, p, s, Q, m

its scalars ``delta`` (bed-flow interface; NaN when there is no bed), ``h`` (top), ``p_h``
(top load), ``M``, ``theta_deg``, ``W``, ``converged``; the headline numbers ``flux``
(int nu u dz, trapezoid rule on the profile), ``u_top``, ``s0``, ``p0``, ``nu_h``,
``T_base``; its provenance (``case_toml``: the fully resolved case, loadable again;
``version``; ``solver``; ``route``) and solver statistics (``stats``: ``cells``,
``steps``, ``residual``, ``wall_time`` ...).
"""
from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    import xarray as xr
from ._version import __version__
from .case import Material, Model, upgrade_written
from .files import ResultFileError

if TYPE_CHECKING:
    from .fileio import Dataset

PROFILE_FIELDS = ("z", "nu", "u", "T", "p", "s", "Q", "m")
SCALAR_FIELDS = ("delta", "h", "p_h", "M", "theta_deg", "W", "converged")
#: the numbers computed from the profiles (files carry them; reading recomputes them)
DERIVED_FIELDS = ("flux", "u_top", "s0", "p0", "nu_h", "T_base", "dense_top", "top_load",
                  "top_supply", "top_jump", "outside_top_range")
#: the headline record of a state (:meth:`Profile.headline`): a sweep's or a branch's row
HEADLINE_FIELDS = (("M", "theta_deg", "W", "delta", "h", "p_h") + DERIVED_FIELDS
                   + ("theta_stop", "regime", "route", "converged"))
PROVENANCE_FIELDS = ("case_toml", "version", "solver", "route", "regime")
#: the kinds of the headline fields (a table's columns are derived from them): the
#: control parameters, the text and the flags; every other headline field is a number
CONTROL_FIELDS = ("M", "theta_deg", "W")
HEADLINE_TEXT = ("regime", "route")
HEADLINE_FLAGS = ("dense_top", "outside_top_range", "converged")
HEADLINE_NUMBERS = tuple(k for k in HEADLINE_FIELDS
                         if k not in CONTROL_FIELDS + HEADLINE_TEXT + HEADLINE_FLAGS)
#: the regimes of a state, each an answer (docs/steady.md), and their codes in files (a
#: branch's NetCDF, a history's snapshots); the one list of them.  "expanding": no steady
#: state, the column's top rising ever faster (steep slopes); "no state": the
#: mean-free-path top below its branch end, no steady state and no state of rest
#: (docs/model.md 10.3)
REGIME_CODES = {"no bed": 0.0, "bed": 1.0, "rest": 2.0, "expanding": 3.0, "no state": 4.0}
REGIMES = ("bed", "no bed", "rest", "expanding", "no state")
#: the mean volume fraction M/h below which a column whose top rises ever faster is
#: called expanding without bound (controller.ExpansionCriterion; docs/steady.md)
EXPANDING_DENSITY = 1e-3
#: units of every named number of the package's results (profiles, scalars, headline
#: numbers, history diagnostics, sweep and branch columns): the one table they all use
UNITS = dict(
    z="d", nu="1", u="(g d)^1/2", T="g d", p="rho_p g d", s="rho_p g d", Q="rho_p (g d)^3/2",
    m="rho_p d", delta="d", h="d", p_h="rho_p g d", M="rho_p d", theta_deg="degree", W="d",
    flux="rho_p d (g d)^1/2", u_top="(g d)^1/2", s0="rho_p g d", p0="rho_p g d", nu_h="1",
    T_base="g d", dense_top="1 (nu_h > 0.3)", converged="1", theta_stop="degree",
    top_load="1 (p_h / (M cos theta))", top_supply="1 (-Q_h / shear production)",
    top_jump="1 (T_h / T_N)", outside_top_range="1 (a validity number past its bound)",
    wall_time="s", residual="1",
    # histories (history.py)
    t="(d/g)^1/2", mass="rho_p d", kinetic="rho_p g d^2", fluctuation="rho_p g d^2",
    production="rho_p (g d)^3/2", dissipation="rho_p (g d)^3/2",
    wall_work="rho_p (g d)^3/2", top_energy_flux="rho_p (g d)^3/2",
    top_work="rho_p (g d)^3/2", base_energy_flux="rho_p (g d)^3/2", steady_residual="1",
    regime="bed | no bed | rest | expanding | no state (a history's snapshots: 1, 0, 2, 3, 4)",
    t_stop="(d/g)^1/2", t_expanding="(d/g)^1/2", t_no_state="(d/g)^1/2",
    stability_note="why stable is NaN",
    # branches (branch.py)
    stable="1 (stable) / 0 (unstable)", rightmost_eigenvalue="(g/d)^1/2",
)
#: nu_c - nu_h below which a mean-free-path state is said to lie near that top's end
NEAR_END_GAP = 0.01
DENSE_TOP = 0.3   # nu_h above this: outside the dilute-top assumption of (3.12)-(3.14)
#: bounds of the validity numbers (docs/model.md section 8, "Validity"): beyond them a
#: state lies outside the range in which the top condition was derived
TOP_BOUNDS = dict(
    top_load=0.1,     # p_h / (M cos theta): the ballistic layer (3.15) neglects would be
                      # over a tenth of the column's weight
    top_supply=1.0,   # -Q_h / shear production: the top feeds more energy than the shear
    top_jump=2.0,     # T_h / T_N: a jump of T across the top half cell
)


def past_top_bounds(record) -> list[str]:
    """The validity numbers of a record (a headline record, a branch or sweep row) that
    pass their bounds ``TOP_BOUNDS``; a number the record lacks, or NaN, passes none."""
    return [k for k, bound in TOP_BOUNDS.items() if float(record.get(k, math.nan)) > bound]


@dataclass
class Profile:
    """A column state as profiles from base (index 0) to top, its scalars, headline
    numbers and provenance: what ``ekt steady``, ``ekt bvp`` and the end of ``ekt run``
    return.

    Attributes
    ----------
    z, nu, u, T, p, s, Q, m : numpy.ndarray
        Height, volume fraction, velocity, temperature, pressure, shear stress, energy
        flux and partial hold-up from the base (z = 0) to the top (z = h); units in
        ``UNITS``.
    delta, h, p_h : float
        Bed surface (NaN without a bed), top of the flow and top load.
    M, theta_deg, W : float
        The control parameters.
    converged : bool
        Whether the solver met its tolerance.
    stats : dict
        Solver statistics (``cells``, ``steps``, ``residual``, ``wall_time`` ...).
    label : str
        Name used in figures.
    case_toml, solver, route, version : str
        Provenance: the resolved case, the solver (``steady``, ``bvp``, ``physical``), the
        route it took, the package version.
    regime : str
        ``"bed"``, ``"no bed"``, ``"rest"`` or ``"expanding"`` (no steady state: the
        column's top rises without bound, docs/steady.md "Steep slopes").

    Every named number is an attribute: the headline numbers (``flux``, ``u_top``,
    ``s0``, ``p0``, ``nu_h``, ``T_base``, ``dense_top``) are computed from the profiles,
    and the statistics users read are typed properties of ``stats`` (``theta_stop``,
    ``steps``, ``wall_time``, ``residual``, ``cells``, ``nodes``); every other entry is
    read as ``r.stats[key]``.
    """
    z: np.ndarray
    nu: np.ndarray
    u: np.ndarray
    T: np.ndarray
    p: np.ndarray
    s: np.ndarray
    Q: np.ndarray
    m: np.ndarray
    delta: float
    h: float
    p_h: float
    M: float
    theta_deg: float
    W: float
    converged: bool
    stats: dict = field(default_factory=dict)
    label: str = ""
    case_toml: str = ""
    solver: str = ""
    route: str = ""
    version: str = __version__
    regime: str = ""

    def __post_init__(self):
        if not self.regime:
            self.regime = "bed" if math.isfinite(self.delta) else "no bed"

    # ------------------------------------------------------ solver statistics
    @property
    def wall_time(self) -> float:
        """Seconds the solve took (``stats["wall_time"]``; NaN if not recorded)."""
        return float(self.stats.get("wall_time", math.nan))

    @property
    def residual(self) -> float:
        """The solver's last scaled residual (``stats["residual"]``; NaN if not recorded)."""
        return float(self.stats.get("residual", math.nan))

    @property
    def cells(self) -> int | None:
        """Mass cells N of the column solved (``stats["cells"]``); None for the BVP."""
        cells = self.stats.get("cells")
        return None if cells is None else int(cells)

    @property
    def nodes(self) -> int | None:
        """Mesh nodes of the BVP (``stats["nodes"]``); None for the finite-volume solvers."""
        nodes = self.stats.get("nodes")
        return None if nodes is None else int(nodes)

    # ---------------------------------------------------------- headline numbers
    @property
    def theta_stop(self) -> float:
        """For a column at rest (or "no state"): the angle (degrees) where the flowing
        branch of this (M, W) ends on lowering theta; for a flowing state on the fast arm
        near that end (``stats["arm"]``), the same angle.  NaN for a flowing state of the
        direct route, and where the branch end was not found above the slope."""
        return float(self.stats.get("theta_stop", math.nan))

    @property
    def steps(self) -> int | None:
        """Pseudo-time (steady) or physical-time steps taken; None for the BVP."""
        steps = self.stats.get("steps")
        return None if steps is None else int(steps)

    @property
    def flux(self) -> float:
        """Mass flux int nu u dz (trapezoid rule on the profile), units rho_p d (g d)^1/2."""
        nu, u, z = (np.asarray(a, dtype=float) for a in (self.nu, self.u, self.z))
        return float(np.sum(0.5 * (nu[1:] * u[1:] + nu[:-1] * u[:-1]) * np.diff(z)))

    @property
    def u_top(self) -> float:
        return float(self.u[-1])

    @property
    def s0(self) -> float:
        """Shear stress at the base."""
        return float(self.s[0])

    @property
    def p0(self) -> float:
        """Pressure at the base."""
        return float(self.p[0])

    @property
    def nu_h(self) -> float:
        """Volume fraction at the top of the collisional flow."""
        return float(self.nu[-1])

    @property
    def T_base(self) -> float:
        return float(self.T[0])

    @property
    def dense_top(self) -> bool:
        """nu_h > 0.3: outside the dilute ballistic top that (3.12)-(3.14) assume (never
        for a column at rest)."""
        return self.regime != "rest" and self.nu_h > DENSE_TOP

    # ------------------------------------------------ validity of the top condition
    @property
    def top_load(self) -> float:
        """p_h / (M cos theta): the top load against the column's weight."""
        return float(self.p_h / (self.M * math.cos(math.radians(self.theta_deg))))

    @property
    def top_supply(self) -> float:
        """-Q_h over the shear production int s du/dz dz: the energy the top feeds in
        against what the shear produces (NaN without shear)."""
        s, u = np.asarray(self.s, dtype=float), np.asarray(self.u, dtype=float)
        with np.errstate(invalid="ignore"):
            production = float(np.nansum(0.5 * (s[1:] + s[:-1]) * np.diff(u)))
        supply = -float(self.Q[-1])
        return supply / production if production > 0.0 else math.nan

    @property
    def top_jump(self) -> float:
        """T_h / T_N: the top point's temperature over the top cell's (NaN at rest)."""
        T = np.asarray(self.T, dtype=float)
        return float(T[-1] / T[-2]) if T[-2] > 0.0 else math.nan

    def top_range_violations(self) -> list[str]:
        """What puts the state outside the range of its top condition, with the numbers
        (bounds ``TOP_BOUNDS``); [] inside it, and for a column at rest."""
        if self.regime in ("rest", "no state"):
            return []
        texts = dict(top_load=f"p_h = {self.top_load:.2g} x the weight",
                     top_supply=f"the top feeds {self.top_supply:.2g} x the shear work",
                     top_jump=f"T jumps {self.top_jump:.3g} x across the top half cell")
        return [texts[k] for k in past_top_bounds({k: getattr(self, k) for k in TOP_BOUNDS})]

    @property
    def outside_top_range(self) -> bool:
        """Whether any validity number passes its bound (:meth:`top_range_violations`)."""
        return bool(self.top_range_violations())

    @property
    def model_options(self) -> str:
        """The options of the case's ``[model]`` table that differ from the paper's
        (``case.Model.describe``), read from ``case_toml``; "" for the paper's model."""
        if not self.case_toml:
            return ""
        try:
            table = upgrade_written(tomllib.loads(self.case_toml)).get("model", {})
            return Model(**table).describe()
        except (tomllib.TOMLDecodeError, TypeError):
            return ""

    @property
    def has_bed(self) -> bool:
        return bool(math.isfinite(self.delta))

    # ------------------------------------------------------------------- views
    def profiles(self) -> dict:
        return {k: np.asarray(getattr(self, k), dtype=float) for k in PROFILE_FIELDS}

    def headline(self) -> dict[str, bool | float | str]:
        """The headline record (keys ``HEADLINE_FIELDS``): control parameters, bed and
        top, the numbers computed from the profiles, ``theta_stop``, regime, route and
        convergence, as plain Python numbers, booleans and strings.  A sweep's and a
        branch's rows are made of it."""
        out: dict[str, bool | float | str] = {}
        for k in HEADLINE_FIELDS:
            value = getattr(self, k)
            if isinstance(value, (bool, np.bool_)):
                out[k] = bool(value)
            elif isinstance(value, str):
                out[k] = value
            else:
                out[k] = float(value)
        return out

    def scalars(self) -> dict:
        """Every scalar the files carry: contract, headline, provenance, statistics."""
        out = {k: getattr(self, k) for k in SCALAR_FIELDS}
        out.update({k: getattr(self, k) for k in DERIVED_FIELDS})
        out.update({k: getattr(self, k) for k in PROVENANCE_FIELDS})
        out.update(self.stats)
        return out

    def summary(self) -> str:
        """One line with the regime and the headline numbers (the CLI's summary)."""
        options = self.model_options
        model = f"; model: {options}" if options else ""
        if self.regime == "expanding":
            st = self.stats
            return (f"expanding: no steady state for M = {self.M:g}, theta = {self.theta_deg:g}"
                    f" deg, W = {self.W:g}: in physical time the column's top rises ever"
                    f" faster, h = {st.get('expanding_h0', math.nan):.4g} at t ="
                    f" {st.get('expanding_t0', math.nan):.4g} and {self.h:.4g} at t ="
                    f" {st.get('t_expanding', math.nan):.4g} (mean volume fraction M/h ="
                    f" {self.M / self.h:.1e} < {EXPANDING_DENSITY:g}), mean velocity"
                    f" {st.get('mean_velocity', math.nan):.4g}{model}")
        if self.regime == "rest":
            t_stop = self.stats.get("t_stop", math.nan)
            if math.isfinite(t_stop):
                t_end = float(self.stats.get("t", t_stop))
                if t_end > t_stop * (1 + 1e-12):
                    theta_stop = self.stats.get("theta_stop", self.theta_deg)
                    return (f"at rest: the column came to rest at t_stop = {t_stop:.6g} (theta ="
                            f" {theta_stop:g} deg) and stays at rest to t = {t_end:.6g} (theta ="
                            f" {self.theta_deg:g} deg): a pile at rest is rigid in this model (no"
                            f" fluctuation energy is produced at T = 0); h = {self.h:.3f}, p(0) ="
                            f" {self.p0:.4f}{model}")
                return (f"at rest: the column came to rest at t_stop = {t_stop:.6g} (theta ="
                        f" {self.theta_deg:g} deg); h = {self.h:.3f}, p(0) = {self.p0:.4f}{model}")
            stop = self.stats.get("theta_stop", math.nan)
            where = (f"ends at theta = {stop:.2f} deg" if math.isfinite(stop)
                     else "was not found above this slope")
            return (f"at rest: the flowing branch for M = {self.M:g}, W = {self.W:g} {where}"
                    f" (theta = {self.theta_deg:g} deg); h = {self.h:.3f}, p(0) = {self.p0:.4f}{model}")
        if self.regime == "no state":
            return self._no_state_summary(model)
        bed = f"delta = {self.delta:.3f}" if self.has_bed else "no bed"
        dense = f", dense top (nu_h = {self.nu_h:.2f})" if self.dense_top else ""
        violations = self.top_range_violations()
        if violations:
            which = ("(3.12)-(3.14)" if "top = mean_free_path" in options
                     else "(the fixed load)")
            dense += f"; outside the range of the top condition {which}: {', '.join(violations)}"
        if "top = mean_free_path" in options and self._nu_c() - self.nu_h < NEAR_END_GAP:
            dense += ("; within 0.01 of the end of the mean-free-path top's range (nu_h -> nu_c):"
                      " a flow slowing from a steeper slope can reach that end before this state"
                      " (ekt run then ends with no state)")
        return (f"{bed}, h = {self.h:.3f}, flux = {self.flux:.4f}, u_top = {self.u_top:.4f}, "
                f"s(0) = {self.s0:.4f}, p(0) = {self.p0:.4f}{dense}{model}")

    def _nu_c(self) -> float:
        """nu_c of the case (``case_toml``), else the paper's."""
        try:
            return float(tomllib.loads(self.case_toml)["material"]["critical_volume_fraction"])
        except (tomllib.TOMLDecodeError, KeyError, TypeError, ValueError):
            return Material().critical_volume_fraction

    def _no_state_summary(self, model: str) -> str:
        """The summary of the mean-free-path top below its branch end (regime "no state"),
        from ``ekt steady`` (no profiles) or the end of ``ekt run`` (its last state)."""
        stop = self.stats.get("theta_stop", math.nan)
        end = (f"the flowing branch for M = {self.M:g}, W = {self.W:g} ends at theta ="
               f" {stop:.2f} deg" if math.isfinite(stop) else "")
        t = self.stats.get("t_no_state", math.nan)
        if math.isfinite(t):
            text = (f"no state: at t = {t:.6g} the top reached the end of the range of the"
                    f" mean-free-path top (nu_h = {self.nu_h:.5f} -> nu_c, p_h = {self.p_h:.4g} ="
                    f" {self.top_load:.2g} x the weight) while the flow still moves (flux"
                    f" {self.flux:.4g}, theta = {self.theta_deg:g} deg)")
            flux = self.stats.get("steady_flux", math.nan)
            if math.isfinite(flux):
                text += (f"; ekt steady finds a steady flow at this slope (flux {flux:.4g}) that"
                         " this run did not reach")
            elif end:
                text += f"; {end}, and below it this top has no steady state"
        else:
            text = (f"no state: {end or 'the flowing branch ends above this slope'}, and below"
                    " it the mean-free-path top has no steady state and no state of rest"
                    f" (theta = {self.theta_deg:g} deg; it needs T_h = 2^1/2/(36 nu_h) > 0)")
        return (text + "; the default top = fixed_load brings a slowing flow to rest"
                " (docs/model.md 10.3)" + model)

    def __repr__(self) -> str:
        return (f"Profile({self.label or 'result'}: M={self.M:g}, theta={self.theta_deg:g} deg, "
                f"W={self.W:g}, {self.solver or 'solver?'}, {len(self.z)} points, "
                f"{self.summary()}, converged={self.converged})")

    def to_dataset(self) -> Dataset:
        """The profile as the file layer's :class:`~ekt_transient.fileio.Dataset` (kind
        ``"result"``): the profiles along ``point``, ``z`` their coordinate, the label and
        :meth:`scalars` as attributes."""
        from .fileio import Dataset

        ds = Dataset("result", attrs={"label": self.label, **self.scalars()})
        for k, v in self.profiles().items():
            ds.add(k, ("point",), v, UNITS[k], **({} if k == "z" else {"coordinates": "z"}))
        return ds

    @classmethod
    def from_dataset(cls, ds: Dataset, path="", label: str = "") -> Profile:
        """The profile a :class:`~ekt_transient.fileio.Dataset` holds (read from
        ``path``); ResultFileError if it lacks profiles or scalars.  The derived numbers
        are recomputed from the profiles; what is not a field goes to ``stats``."""
        missing = [k for k in PROFILE_FIELDS if k not in ds]
        scalars = dict(ds.attrs)
        missing += [k for k in SCALAR_FIELDS if k not in scalars]
        if missing:
            raise ResultFileError(f"result file {path} lacks {', '.join(missing)}")
        profiles: dict[str, Any] = {k: np.asarray(ds[k], dtype=float) for k in PROFILE_FIELDS}
        if len({v.shape for v in profiles.values()}) != 1 or profiles["z"].ndim != 1:
            raise ResultFileError(f"result file {path}: profiles must be 1-D arrays of one length")
        label = str(scalars.pop("label", "") or label)
        core = {k: scalars.pop(k) for k in SCALAR_FIELDS}
        core["converged"] = bool(core["converged"])
        # Any: a keyword dict's values are checked against every parameter of Profile
        provenance: dict[str, Any] = {k: str(scalars.pop(k)) for k in PROVENANCE_FIELDS
                                      if k in scalars}
        for k in DERIVED_FIELDS + ("title",):
            scalars.pop(k, None)   # derived from the profiles on reading
        return cls(**profiles, **core, **provenance, stats=scalars, label=label)

    def to_xarray(self) -> xr.Dataset:
        """The profile as an ``xarray.Dataset``: the profiles along the dimension
        ``point`` (base to top) with the height ``z`` as their coordinate, the scalars as
        attributes.  Needs xarray (``pip install xarray``).

        ``z`` is a coordinate but not the dimension because it need not be unique (the
        BVP keeps both sides of the interface, two points at z = delta);
        ``ds.swap_dims(point="z")`` indexes by height where it is.
        """
        try:
            import xarray as xr
        except ImportError:
            raise ImportError("to_xarray needs xarray: pip install xarray") from None
        profiles = self.profiles()
        z = profiles.pop("z")
        data = {k: ("point", v, {"units": UNITS[k]}) for k, v in profiles.items()}
        return xr.Dataset(data, coords={"z": ("point", z, {"units": UNITS["z"]})},
                          attrs=attributes(self))


def attributes(result: Profile) -> dict:
    """Scalars as NetCDF/xarray attributes: numbers as float64 or int, booleans as 0/1."""
    attrs: dict[str, Any] = {"title": "ekt_transient result", "label": result.label}
    for key, value in result.scalars().items():
        if isinstance(value, (bool, np.bool_)):
            attrs[key] = np.int32(bool(value))
        elif isinstance(value, (int, np.integer)):
            attrs[key] = np.int32(value)
        elif isinstance(value, (float, np.floating)):
            attrs[key] = np.float64(value)
        else:
            attrs[key] = str(value)
    return attrs
