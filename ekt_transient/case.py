"""Cases: the control parameters (M, theta, W), the material, the initial packing and the
numerics, loaded from TOML and/or command-line overrides and validated before any work.

A case file has four tables; only ``[case]`` is required::

    [case]
    mass_holdup = 25.0        # M, particle mass per unit basal area (units rho_p d)
    inclination_deg = 30.0    # theta, degrees
    wall_spacing = 30.0       # W, sidewall separation (diameters)

    [material]   # defaults: the paper (docs/model.md)
    [initial]    # loose packing: volume_fraction, temperature
    [numerics]   # cells, grading, tolerance, ...
    [model]      # the paper's open questions: wall_friction, base (docs/model.md)

Every bad value raises :class:`CaseError` with a one-line message that names the field and
the allowed range, e.g. ``case.inclination_deg = 95 is outside (0, 90)``.
"""
from __future__ import annotations

import math
import tomllib
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path

from ._typing import StrPath
from .filekinds import describe_file, not_a


class CaseError(ValueError):
    """A case that cannot be run: bad value, wrong type, unknown key or unreadable file."""


# Each field: (default, kind, lower, upper, lower_closed, upper_closed).  ``None`` bounds are
# open ended.  kind is "float" or "int".
# ``why`` is said after the range when a value is refused for a physical reason.
def _spec(default, lo=None, hi=None, lo_closed=False, hi_closed=False, kind="float", doc="",
          why=""):
    return field(default=default, metadata=dict(lo=lo, hi=hi, lo_closed=lo_closed,
                                                hi_closed=hi_closed, kind=kind, doc=doc,
                                                why=why))


def _choice(default, allowed, doc=""):
    """A field that takes one of the names in ``allowed``."""
    return field(default=default, metadata=dict(kind="choice", allowed=tuple(allowed), doc=doc))


@dataclass(frozen=True)
class Control:
    """The control parameters of a flow: mass hold-up, inclination and sidewall spacing.

    ``inclination_deg`` is a number or a schedule ``[[t0, theta0], [t1, theta1], ...]``
    (piecewise linear in time, constant outside); steady solvers use its final angle."""
    mass_holdup: float = _spec(None, 1.0, None, lo_closed=True, doc="M, mass per unit basal area",
                               why="less than one layer of grains")
    inclination_deg: float = _spec(None, 0.0, 90.0, kind="angle", doc="theta, degrees")
    wall_spacing: float = _spec(None, 2.0, None, lo_closed=True, doc="W, sidewall separation",
                                why="narrower than two grains")
    schedule: tuple | None = None

    @property
    def theta(self) -> float:
        return math.radians(self.inclination_deg)

    def inclination_at(self, t: float) -> float:
        """theta(t) in degrees."""
        if self.schedule is None:
            return self.inclination_deg
        times = [p[0] for p in self.schedule]
        angles = [p[1] for p in self.schedule]
        return float(_interp(t, times, angles))


def _interp(t, xs, ys):
    if t <= xs[0]:
        return ys[0]
    for k in range(1, len(xs)):
        if t <= xs[k]:
            return ys[k - 1] + (ys[k] - ys[k - 1]) * (t - xs[k - 1]) / (xs[k] - xs[k - 1])
    return ys[-1]


@dataclass(frozen=True)
class Material:
    """Grain and wall properties (docs/model.md table; the paper's DEM values by default)."""
    restitution_normal: float = _spec(0.88, 0.0, 1.0, hi_closed=True, doc="e_n")
    restitution_tangential: float = _spec(1.0, -1.0, 1.0, True, True, doc="e_t")
    friction: float = _spec(0.5, 0.0, None, doc="mu (particle and wall)",
                            why="without sidewall friction this model has no steady flow")
    effective_restitution: float = _spec(0.645, 0.0, 1.0, doc="eps")
    stiffness: float = _spec(2.94e6, 0.0, None, doc="k_n")
    critical_volume_fraction: float = _spec(0.587, 0.49, 0.64, doc="nu_c")
    wall_friction_constant: float = _spec(0.14, 0.0, None, doc="C",
                                          why="C = 0 takes the sidewall friction away, and"
                                              " without it this model has no steady flow")
    elastic_coefficient: float = _spec(0.0006, 0.0, None, doc="a_el")


@dataclass(frozen=True)
class Initial:
    """The loose packing both modes start from: uniform nu0 and T0, at rest."""
    volume_fraction: float = _spec(0.5, 0.0, None, doc="nu0, below nu_c")
    temperature: float = _spec(1.0 / 3.0, 0.0, None, doc="T0")


@dataclass(frozen=True)
class Numerics:
    cells: int = _spec(200, 10, None, lo_closed=True, kind="int", doc="number of mass cells")
    grading: float = _spec(0.5, 0.0, 1.0, lo_closed=True, hi_closed=True,
                           doc="share of cells spaced in ln p to resolve the dilute top"
                               " (0 = uniform in mass)")
    tolerance: float = _spec(1e-8, 0.0, 1e-2, doc="scaled steady residual per equation")
    max_steps: int = _spec(5000, 1, None, lo_closed=True, kind="int", doc="pseudo-time steps")
    normal_viscosity_max: float = _spec(1000.0, 0.0, None,
                                        doc="bound on the viscosity of the viscous normal stress"
                                            " (physical time only)")


#: the wall-friction laws of Appendix A and the base conditions (docs/model.md, "Model options")
WALL_FRICTION_LAWS = ("louge", "jenkins1992", "constant")
BASE_CONDITIONS = ("adiabatic", "bumpy")
#: the two readings of the paper's lost equation (3.12) (docs/model.md 10.3): the top carries
#: the load of a dilute ballistic layer (the default), or the top sits where twice the
#: ballistic height is the mean free path, 3 T_h = 2^1/2 / (12 nu_h), with p_h from (2.1)
TOP_CONDITIONS = ("fixed_load", "mean_free_path")
#: choices of earlier versions, refused with a pointer to what they became (in a file the
#: package wrote they are read as what they meant: :func:`upgrade_written`)
RENAMED_CHOICES = {("model", "top"): {"paper": "mean_free_path"}}
#: the load of a dilute ballistic layer, the limit of (3.12) with p = nu T: 2^1/2 / 36
DILUTE_TOP_LOAD = math.sqrt(2.0) / 36.0


@dataclass(frozen=True)
class Model:
    """The model's options; the defaults are the paper's.

    ``wall_friction``: "louge" (A 2) with ``material.wall_friction_constant`` C,
    "jenkins1992" (A 1) from e_n, e_t and mu, or "constant" (``wall_friction_coefficient``).
    ``base``: "adiabatic" (no slip, no energy flux) or "bumpy" (Richman 1988: slip and an
    energy flux set by ``base_bumpiness`` and ``base_restitution``)."""
    wall_friction: str = _choice("louge", WALL_FRICTION_LAWS, doc="sidewall friction law")
    wall_friction_coefficient: float = _spec(0.5, 0.0, None, doc="mu_w of the constant law",
                                             why="without sidewall friction this model has"
                                                 " no steady flow")
    top: str = _choice("fixed_load", TOP_CONDITIONS, doc="top condition")
    top_load: float = _spec(DILUTE_TOP_LOAD, 0.0, None,
                            doc="p_h of the fixed-load top, units rho_p g d",
                            why="a top without load has nu_h = 0, where the closures end")
    base: str = _choice("adiabatic", BASE_CONDITIONS, doc="base condition")
    base_bumpiness: float = _spec(0.5, 0.0, 1.0, hi_closed=True,
                                  doc="sin(theta_w) = (d_w + s) / (d_w + d) of the bumpy base")
    base_restitution: float = _spec(0.88, 0.0, 1.0, hi_closed=True,
                                    doc="e_w, grain-base restitution of the bumpy base")

    #: the options (the other fields are parameters of their choices)
    OPTIONS = ("wall_friction", "top", "base")
    #: the parameters of each option's choices: (option, choice) -> parameter names
    PARAMETERS = {("wall_friction", "constant"): ("wall_friction_coefficient",),
                  ("top", "fixed_load"): ("top_load",),
                  ("base", "bumpy"): ("base_bumpiness", "base_restitution")}

    def table(self) -> dict:
        """The options and the parameters of the choices made (what ``case_toml`` holds)."""
        out = {}
        for option in self.OPTIONS:
            choice = getattr(self, option)
            out[option] = choice
            for name in self.PARAMETERS.get((option, choice), ()):
                out[name] = getattr(self, name)
        return out

    def check_table(self, table: dict) -> None:
        """CaseError for a parameter given in ``table`` whose option is not chosen (it
        would be silently ignored)."""
        for (option, choice), names in self.PARAMETERS.items():
            for name in names:
                if name in table and getattr(self, option) != choice:
                    raise CaseError(f"model.{name} applies only to model.{option} = {choice!r}"
                                    f" (here {getattr(self, option)!r})")

    def non_default(self) -> dict:
        """The options (and their parameters) that differ from the paper's."""
        table = self.table()
        chosen = {name: option for (option, choice), names in self.PARAMETERS.items()
                  for name in names if table.get(option) == choice}
        # a parameter of a default choice is shown only where it is not its default
        return {k: v for k, v in table.items()
                if v != getattr(Model, k) or (k in chosen and table[chosen[k]] != getattr(Model, chosen[k]))}

    def describe(self) -> str:
        """``wall_friction = jenkins1992, base = bumpy (...)``, or "" for the paper's."""
        return ", ".join(f"{k} = {v if isinstance(v, str) else f'{v:g}'}"
                         for k, v in self.non_default().items())


#: the control parameters by name: the field of ``[case]``, the results' key, the units
#: (``Case.with_control``, the problem's ``parameter``/``set_parameter``, ``ekt branch``)
CONTROLS = {"theta": ("inclination_deg", "theta_deg", "degree"),
            "M": ("mass_holdup", "M", "rho_p d"),
            "W": ("wall_spacing", "W", "d")}

SECTIONS = {"case": Control, "material": Material, "initial": Initial, "numerics": Numerics,
            "model": Model}


@dataclass(frozen=True)
class Case:
    """A case to solve: the control parameters (M, theta, W, or a slope schedule), the
    material, the loose packing and the numerics; from :func:`load_case` or
    :func:`paper_case`, validated before any work."""

    control: Control
    material: Material = Material()
    initial: Initial = Initial()
    numerics: Numerics = Numerics()
    model: Model = Model()
    name: str = "case"

    # short aliases used throughout the solvers
    @property
    def M(self) -> float:
        return self.control.mass_holdup

    @property
    def theta(self) -> float:
        return self.control.theta

    @property
    def theta_deg(self) -> float:
        return self.control.inclination_deg

    @property
    def W(self) -> float:
        return self.control.wall_spacing

    def with_overrides(self, **overrides: object) -> Case:
        """Return a validated copy with ``section.key`` style overrides applied."""
        data = self.to_dict()
        for dotted, value in overrides.items():
            section, key = dotted.split(".")
            if section == "model" and key in Model.OPTIONS and value != data["model"].get(key):
                # a new choice: the parameters of the one it replaces go with it
                for name in Model.PARAMETERS.get((key, data["model"].get(key)), ()):
                    if f"model.{name}" not in overrides:
                        data["model"].pop(name, None)
            data[section][key] = value
        return case_from_dict(data, name=self.name)

    def with_control(self, **values: float) -> Case:
        """A validated copy with control parameters set by name (:data:`CONTROLS`), e.g.
        ``with_control(theta=25.0)``, ``with_control(M=20.0, W=30.0)``."""
        unknown = [name for name in values if name not in CONTROLS]
        if unknown:
            raise ValueError(f"control parameter {unknown[0]!r}; allowed: {', '.join(CONTROLS)}")
        return self.with_overrides(**{f"case.{CONTROLS[name][0]}": value
                                      for name, value in values.items()})

    def with_model(self, **options: object) -> Case:
        """A validated copy with ``[model]`` options, e.g. ``with_model(base="bumpy")``."""
        return self.with_overrides(**{f"model.{k}": v for k, v in options.items()})

    def to_dict(self) -> dict:
        control = asdict(self.control)
        schedule = control.pop("schedule")
        if schedule is not None:
            control["inclination_deg"] = [list(p) for p in schedule]
        return {"case": control, "material": asdict(self.material),
                "initial": asdict(self.initial), "numerics": asdict(self.numerics),
                "model": self.model.table()}

    def with_schedule(self, schedule: Iterable[Sequence[float]]) -> Case:
        """The same case under a slope schedule [[t, theta], ...] (validated)."""
        data = self.to_dict()
        data["case"]["inclination_deg"] = [list(map(float, p)) for p in schedule]
        return case_from_dict(data, name=self.name)


def _fmt(x) -> str:
    if isinstance(x, float) and x.is_integer() and abs(x) < 1e15:
        return str(int(x))
    return repr(x) if not isinstance(x, str) else repr(x)


def _range_text(meta) -> str:
    lo, hi = meta["lo"], meta["hi"]
    left = ("[" if meta["lo_closed"] else "(") + (_fmt(lo) if lo is not None else "-inf")
    right = (_fmt(hi) if hi is not None else "inf") + ("]" if meta["hi_closed"] else ")")
    return f"{left}, {right}"


def _check_schedule(name, value, meta):
    """[[t, theta], ...]: times >= 0 strictly increasing, every angle in range."""
    if len(value) == 0:
        raise CaseError(f"{name} = [] must be an angle or a schedule [[t, theta], ...]")
    pairs = []
    for k, pair in enumerate(value):
        if not isinstance(pair, list) or len(pair) != 2:
            raise CaseError(f"{name}[{k}] = {pair!r} must be a pair [t, theta]")
        t = _check_value(f"{name}[{k}]", "t", pair[0], dict(meta, lo=0.0, hi=None, lo_closed=True,
                                                               kind="float"), dotted=False)
        th = _check_value(f"{name}[{k}]", "theta", pair[1], dict(meta, kind="float"), dotted=False)
        if pairs and t <= pairs[-1][0]:
            raise CaseError(f"{name}[{k}] time {_fmt(t)} must be after {_fmt(pairs[-1][0])}")
        pairs.append((t, th))
    return tuple(pairs)


def _check_value(section: str, key: str, value, meta, dotted=True):
    name = f"{section}.{key}" if dotted else f"{section} {key}"
    kind = meta["kind"]
    if kind == "choice":
        renamed = RENAMED_CHOICES.get((section, key), {})
        if isinstance(value, str) and value in renamed:
            raise CaseError(f"{name} = {value!r} is no longer a choice: the lost equation (3.12)"
                            f" has two readings, " + " and ".join(repr(c) for c in meta["allowed"])
                            + f" (the default {meta['allowed'][0]!r}; {value!r} was"
                            f" {renamed[value]!r}), docs/model.md 10.3")
        if value not in meta["allowed"]:
            raise CaseError(f"{name} = {value!r} is not one of: " + ", ".join(meta["allowed"]))
        return value
    if kind == "angle":
        if isinstance(value, list):
            return _check_schedule(name, value, meta)
        kind = "float"
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise CaseError(f"{name} = {value!r} must be a{'n integer' if kind == 'int' else ' number'}"
                        f" in {_range_text(meta)}")
    if kind == "int":
        if isinstance(value, float):
            if not value.is_integer():
                raise CaseError(f"{name} = {value!r} must be an integer in {_range_text(meta)}")
            value = int(value)
    else:
        value = float(value)
        if not math.isfinite(value):
            raise CaseError(f"{name} = {_fmt(value)} must be a finite number in {_range_text(meta)}")
    lo, hi = meta["lo"], meta["hi"]
    bad = ((lo is not None and (value < lo or (value == lo and not meta["lo_closed"])))
           or (hi is not None and (value > hi or (value == hi and not meta["hi_closed"]))))
    if bad:
        why = f": {meta['why']}" if meta.get("why") else ""
        raise CaseError(f"{name} = {_fmt(value)} is outside {_range_text(meta)}{why}")
    return value


def upgrade_written(data: dict) -> dict:
    """A case table written by an earlier version (a result's or checkpoint's
    ``case_toml``) with its renamed choices replaced by what they meant; a case file a user
    gives goes through :func:`case_from_dict` alone, where they are refused."""
    out = {k: dict(v) if isinstance(v, dict) else v for k, v in data.items()}
    for (section, key), renamed in RENAMED_CHOICES.items():
        table = out.get(section)
        if isinstance(table, dict) and table.get(key) in renamed:
            table[key] = renamed[table[key]]
    return out


def case_from_dict(data: dict, name: str = "case") -> Case:
    """Build and validate a :class:`Case` from a nested dict (the parsed TOML)."""
    if not isinstance(data, dict):
        raise CaseError("case data must be a table")
    # a [sweep] table (the grid of `ekt sweep`) is read by that command alone, and a
    # [geometry] table by xsection.case (the cross-section, issue 31)
    data = {k: v for k, v in data.items() if k not in ("sweep", "geometry")}
    for section in data:
        if section not in SECTIONS:
            raise CaseError(f"unknown table [{section}]; allowed: " + ", ".join(SECTIONS))
    if "case" not in data:
        raise CaseError("missing table [case] with mass_holdup, inclination_deg, wall_spacing")
    parts = {}
    for section, cls in SECTIONS.items():
        table = data.get(section, {})
        if not isinstance(table, dict):
            raise CaseError(f"{section} must be a table, got {table!r}")
        known = {f.name: f for f in fields(cls)}
        allowed = [k for k, f in known.items() if f.metadata]
        for key in table:
            if key not in allowed:
                raise CaseError(f"unknown key {section}.{key}; allowed: " + ", ".join(allowed))
        values = {}
        for key, f in known.items():
            if not f.metadata:
                continue  # derived fields (the schedule)
            if key in table:
                values[key] = _check_value(section, key, table[key], f.metadata)
            elif f.default is None:
                raise CaseError(f"missing key {section}.{key} ({f.metadata['doc']}),"
                                f" allowed range {_range_text(f.metadata)}")
        if section == "case" and isinstance(values.get("inclination_deg"), tuple):
            sched = values["inclination_deg"]
            values["schedule"] = sched
            values["inclination_deg"] = sched[-1][1]
        parts[section] = cls(**values)
        if section == "model":
            parts[section].check_table(table)
    case = Case(control=parts["case"], material=parts["material"], initial=parts["initial"],
                numerics=parts["numerics"], model=parts["model"], name=name)
    nu_c = case.material.critical_volume_fraction
    if not case.initial.volume_fraction < nu_c:
        raise CaseError(f"initial.volume_fraction = {_fmt(case.initial.volume_fraction)} is outside"
                        f" (0, {_fmt(nu_c)}) (below material.critical_volume_fraction)")
    return case


def load_case(path: StrPath, overrides: dict | None = None) -> Case:
    """Read a TOML case file, apply overrides, validate.

    Parameters
    ----------
    path : str or pathlib.Path
        Case file with a ``[case]`` table (``[material]``, ``[initial]``, ``[numerics]``
        optional).
    overrides : dict, optional
        ``{"section.key": value}``, e.g. ``{"numerics.cells": 400}``.

    Returns
    -------
    Case

    Raises
    ------
    CaseError
        One line naming the field and the allowed range.
    """
    path = Path(path)
    try:
        text = path.read_bytes().decode("utf-8")
    except FileNotFoundError:
        raise CaseError(f"case file {path} does not exist") from None
    except IsADirectoryError:
        raise CaseError(f"case file {path} is a folder") from None
    except OSError as exc:
        raise CaseError(f"case file {path} cannot be read: {exc.strerror}") from None
    except UnicodeDecodeError:   # a binary file: say which, and what takes it
        raise CaseError(not_a(path, "a case file")) from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        kind = describe_file(path)[0]
        if kind not in ("a case file", "a text file"):
            raise CaseError(not_a(path, "a case file")) from None
        raise CaseError(f"case file {path} is not valid TOML: {exc}") from None
    for dotted, value in (overrides or {}).items():
        section, key = dotted.split(".")
        table = data.setdefault(section, {})
        if not isinstance(table, dict):
            raise CaseError(f"{section} must be a table, got {table!r}")
        table[key] = value
    return case_from_dict(data, name=path.stem)


def numbers_name(M: float, theta_deg: float, W: float) -> str:
    """The name of a case given by its numbers, ``M25_theta20_W30``."""
    return f"M{float(M):g}_theta{float(theta_deg):g}_W{float(W):g}"


def case_from_overrides(overrides: dict, name: str | None = None) -> Case:
    """A case from command-line flags alone (``--M --theta --W``), named from its numbers
    (:func:`numbers_name`) unless ``name`` is given."""
    data: dict = {}
    for dotted, value in overrides.items():
        section, key = dotted.split(".")
        data.setdefault(section, {})[key] = value
    data.setdefault("case", {})
    case = case_from_dict(data, name=name or "case")
    if name is None:
        case = replace(case, name=numbers_name(case.M, case.theta_deg, case.W))
    return case


def paper_case(M: float, theta_deg: float, W: float, **numerics: object) -> Case:
    """A case with the paper's material (all defaults) for given control parameters.

    Parameters
    ----------
    M : float
        Mass hold-up (units rho_p d).
    theta_deg : float
        Inclination in degrees, 0 < theta < 90.
    W : float
        Sidewall spacing (diameters).
    **numerics
        Fields of the ``[numerics]`` table, e.g. ``cells=400``.

    Returns
    -------
    Case
        Validated; named ``M{M}_theta{theta}_W{W}``.

    Examples
    --------
    >>> case = paper_case(25, 30, 30, cells=400)
    >>> case.M, case.theta_deg, case.numerics.cells
    (25.0, 30.0, 400)
    """
    data: dict[str, dict[str, object]] = {
        "case": {"mass_holdup": M, "inclination_deg": theta_deg, "wall_spacing": W}}
    if numerics:
        data["numerics"] = numerics
    return case_from_dict(data, name=numbers_name(M, theta_deg, W))


def dump_toml(case: Case) -> str:
    """The fully resolved case as TOML text (what `ekt check` prints)."""
    lines = [f"# resolved case {case.name}"]
    for section, values in case.to_dict().items():
        lines.append(f"\n[{section}]")
        for key, value in values.items():
            lines.append(f"{key} = {value!r}")
    return "\n".join(lines) + "\n"
