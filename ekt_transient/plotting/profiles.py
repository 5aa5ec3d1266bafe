"""Steady profiles in the layout of the paper's figures 2-5: several results and measured
profiles overlaid.

Everything is dimensionless with rho_p, d and g, and the axes say so.  The volume fraction
is drawn twice, in full and zoomed on the bed (nu_c <= nu <~ 0.6), with nu_c dotted; the
bed-flow interface delta of each result is dashed.  On the log axes the base is honest:
T(0) is part of every profile and is drawn; u(0) = 0 (no slip) cannot be, so the u axis
starts at a grid-independent velocity (the power of ten below u at z = d/2) and the
base is marked by a symbol on the left edge at z = 0.
"""
from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from ..io import Profile
from .common import (
    INTERFACE_LS,
    NU_C,
    NU_C_LS,
    _plt,
    case_name,
    case_text,
    critical_fraction,
    decade_limits,
    shown_name,
    wrap_lines,
)

if TYPE_CHECKING:
    from collections.abc import Iterable, Sequence

    from matplotlib.figure import Figure

    from ..io import MeasuredProfile

#: (key, axis label, log axis) of the profile panels, in drawing order; ``nu_bed`` is the
#: volume fraction zoomed on the bed
PANELS = (("p", r"$p/(\rho_p g d)$", False), ("s", r"$s/(\rho_p g d)$", False),
          ("T", r"$T/(g d)$", True), ("u", r"$u/(g d)^{1/2}$", True),
          ("nu", r"$\nu$", False), ("nu_bed", r"$\nu$ (bed, zoomed)", False))
PANEL_TITLES = dict(p="pressure", s="shear stress", T="granular temperature",
                    u="velocity", nu="volume fraction", nu_bed="volume fraction in the bed")
STYLES = ("line", "markers")
SOLVER_NAMES = {"steady": "pseudo-time", "physical": "physical time", "bvp": "BVP"}
LINESTYLES = ("-", (0, (6, 1.5, 1.5, 1.5)), (0, (1, 1)), (0, (4, 1.5, 1, 1.5, 1, 1.5)))
MARKERS = ("o", "^", "s", "D", "v")
DATA_MARKERS = ("s", "D", "^", "v", "P", "X")
DATA_COLOURS = ("k", "0.45", "#7f2704", "#3f007d")
#: about this many markers per result drawn as markers
MARKER_COUNT = 60
#: the u axis starts at the power of ten below the smallest u at this height (diameters)
U_REFERENCE_HEIGHT = 0.5


def solver_of(result: Profile) -> str:
    """``steady``, ``bvp`` or ``physical``; files without the provenance field are BVP
    results when their statistics have ``nodes``, steady relaxations otherwise."""
    if result.solver:
        return str(result.solver)
    return "bvp" if "nodes" in result.stats else "steady"


def result_label(result: Profile) -> str:
    """The default legend entry: the control parameters and the method, e.g.
    ``M = 25, θ = 30°, W = 30 (pseudo-time)``."""
    solver = solver_of(result)
    method = "at rest" if result.regime == "rest" else SOLVER_NAMES.get(solver, solver)
    mark = "; outside the top condition's range" if result.outside_top_range else ""
    return f"{case_text(result.M, result.theta_deg, result.W)} ({method}{mark})"


def default_style(result: Profile) -> str:
    """``markers`` for a BVP result (the paper's convention), ``line`` otherwise."""
    return "markers" if solver_of(result) == "bvp" else "line"


def _case_key(result) -> tuple:
    return (round(float(result.M), 9), round(float(result.theta_deg), 9), round(float(result.W), 9))


#: at most this many cases are listed in a title, one per line (more: the legend lists them)
TITLE_CASES = 4


def figure_title(results) -> str:
    """The case(s) of ``results``: ``name: M = .., θ = .., W = ..`` for one case; for
    several, their count (and the count of results when that differs) over one line per
    case, or only the counts past ``TITLE_CASES`` (the legend names every result)."""
    results = list(results)
    seen: dict[tuple, str] = {}
    for r in results:
        seen.setdefault(_case_key(r), shown_name(case_name(r.case_toml, r.label)))
    lines = [f"{name}: {case_text(*key)}" if name else case_text(*key)
             for key, name in seen.items()]
    if len(lines) == 1:
        return lines[0]
    head = f"{len(lines)} cases"
    if len(results) != len(lines):
        head += f", {len(results)} results"
    if len(lines) > TITLE_CASES:
        return head + " (see the legend)"
    return "\n".join([head] + lines)


# ------------------------------------------------------------ profile figure
def _check_count(name, values, n):
    if values is not None and len(values) != n:
        raise ValueError(f"{name}: {len(values)} given for {n} result{'s' * (n != 1)};"
                         " give one per result or none")


def u_axis_floor(results, data=()) -> float | None:
    """The power of ten at or below the smallest velocity at z = U_REFERENCE_HEIGHT
    (interpolated, the no-slip base included): the left end of the u axis, independent of
    the grid."""
    refs = []
    for r in results:
        z, u = np.asarray(r.z, dtype=float), np.asarray(r.u, dtype=float)
        if z.size > 1 and z[-1] > U_REFERENCE_HEIGHT:
            refs.append(float(np.interp(U_REFERENCE_HEIGHT, z, u)))
    for d in data:
        if "u" in d.columns:
            u = d.columns["u"]
            refs.extend(u[np.isfinite(u) & (u > 0)].tolist())
    refs = [v for v in refs if v > 0 and math.isfinite(v)]
    if not refs:
        return None
    return 10.0 ** math.floor(math.log10(min(refs)))


def _bed_range(results, data, nu_cs):
    """x-range of the zoomed volume-fraction panel: from a little below nu_c to just
    above the densest bed."""
    top = max(nu_cs)
    for r in results:
        top = max(top, float(np.nanmax(r.nu)))
    for d in data:
        if "nu" in d.columns and np.any(np.isfinite(d.columns["nu"])):
            top = max(top, float(np.nanmax(d.columns["nu"])))
    above = max(top - max(nu_cs), 0.004) + 0.002
    return min(nu_cs) - 0.7 * above, max(nu_cs) + above


def profile_figure(results: Iterable[Profile], *, styles: Sequence[str] | None = None,
                   labels: Sequence[str] | None = None,
                   data: Iterable[MeasuredProfile] | None = None,
                   title: str | None = None) -> Figure:
    """The profile figure: p, s, T (log), u (log), nu and nu zoomed on the bed against z.

    Parameters
    ----------
    results : list of Profile
    styles : list of ``"line"`` / ``"markers"``, one per result, optional
        Default :func:`default_style` (a BVP as ~60 open markers, the rest as lines).
        Every result has its own colour (its interface line delta is drawn in it); lines
        of a case cycle through line styles, markers through marker shapes.  A column at
        rest is drawn as a pile: no interface line at its top, a note in the T, u and s
        panels (gid ``rest_note``).
    labels : list of str, one per result, optional
        Legend entries (default :func:`result_label`).
    data : list of MeasuredProfile, optional
        Measured profiles, drawn as filled symbols.
    title : str, optional
        Figure title (default :func:`figure_title`).

    Returns
    -------
    matplotlib.figure.Figure
        Each panel's Axes carries its key (``p, s, T, u, nu, nu_bed``) as its label, the
        nu_c lines the gid ``nu_c``, the base symbol the gid ``base``.
    """
    results = list(results)
    data = list(data or [])
    if not results and not data:
        raise ValueError("nothing to plot: give at least one result")
    _check_count("styles", styles, len(results))
    _check_count("labels", labels, len(results))
    styles = list(styles) if styles is not None else [default_style(r) for r in results]
    bad = [s for s in styles if s not in STYLES]
    if bad:
        raise ValueError(f"style {bad[0]!r} is not one of {', '.join(STYLES)}")
    labels = list(labels) if labels is not None else [result_label(r) for r in results]

    plt = _plt()
    from matplotlib.lines import Line2D
    from matplotlib.ticker import MaxNLocator

    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    per_case: dict[tuple, dict[str, int]] = {}
    with plt.rc_context({"font.size": 11, "axes.labelsize": 12, "legend.fontsize": 10}):
        height = 9.4
        fig, grid = plt.subplots(2, 3, figsize=(12.5, height), sharey=True)
        axes = dict(zip([key for key, _, _ in PANELS], grid.ravel()))
        for key, ax in axes.items():
            ax.set_label(key)
        for key, xlabel, log in PANELS:
            ax = axes[key]
            if log:
                ax.set_xscale("log")
            ax.set_xlabel(xlabel)
            ax.set_title(PANEL_TITLES[key], fontsize=11)
            ax.grid(alpha=0.3)
        handles, at_rest, interfaces = [], [], 0
        for n, (result, style, label) in enumerate(zip(results, styles, labels)):
            case = _case_key(result)
            # every result its own colour: the interface lines, drawn in it, tell apart
            # the methods of one case (which keep their line styles and markers)
            colour = colours[n % len(colours)]
            count = per_case.setdefault(case, {"line": 0, "markers": 0})
            k = count[style]
            count[style] += 1
            z = np.asarray(result.z, dtype=float)
            if style == "markers":
                kw = dict(ls="none", marker=MARKERS[k % len(MARKERS)], ms=4.5, mfc="none",
                          mew=1.0, color=colour)
            else:
                kw = dict(ls=LINESTYLES[k % len(LINESTYLES)], lw=1.7, color=colour)
            for key, _xl, log in PANELS:
                values = np.asarray(getattr(result, "nu" if key == "nu_bed" else key), dtype=float)
                zz = z
                if style == "markers" and len(z) > 1.5 * MARKER_COUNT:   # ~60, even in z
                    pick = _thin(z, MARKER_COUNT)
                    values, zz = values[pick], z[pick]
                keep = np.isfinite(values) & ((values > 0) if log else True)
                (line,) = axes[key].plot(values[keep], zz[keep], **kw)
                line.set_gid("result")
            handles.append(Line2D([], [], **kw, label=label))
            if result.regime == "rest":
                at_rest.append((result, colour))   # a pile: its top is no interface
            elif result.has_bed:
                interfaces += 1
                for ax in axes.values():
                    ax.axhline(result.delta, color=colour, ls=INTERFACE_LS, lw=0.9, alpha=0.8,
                               gid="interface")
        for k, (result, colour) in enumerate(at_rest):
            # T = u = 0 cannot be drawn on log axes, and s of a static pile is not
            # determined in this model: say so where the curve would be
            # (in the corner the profiles leave free: T and u grow upwards, s falls to 0)
            who = case_text(result.M, result.theta_deg, result.W) + ":\n" if len(results) > 1 else ""
            alone = len(at_rest) == len(results)     # nothing else in these panels
            for key, what, x, ha in (("T", "T = 0", 0.03, "left"), ("u", "u = 0", 0.03, "left"),
                                     ("s", "s not determined", 0.97, "right")):
                place = ((0.5, 0.5 + 0.15 * (len(at_rest) / 2 - 0.5 - k), "center", "center")
                         if alone else (x, 0.97 - 0.13 * k, ha, "top"))
                axes[key].text(place[0], place[1], f"{who}at rest, {what}", ha=place[2],
                               va=place[3], transform=axes[key].transAxes,
                               fontsize=11 if alone else 9, color=colour, gid="rest_note",
                               bbox=dict(facecolor="white", edgecolor="none", alpha=0.8, pad=1.5))
                if alone:      # an empty axis: no scale to read
                    axes[key].set_xticks([])
                    axes[key].set_xticks([], minor=True)
        for j, d in enumerate(data):
            kw = dict(ls="none", marker=DATA_MARKERS[j % len(DATA_MARKERS)], ms=5.5,
                      color=DATA_COLOURS[j % len(DATA_COLOURS)], mec="white", mew=0.5, zorder=4)
            z = d.columns["z"]
            drawn = False
            for key, _xl, log in PANELS:
                column = "nu" if key == "nu_bed" else key
                if column not in d.columns:
                    continue
                values = d.columns[column]
                keep = np.isfinite(values) & ((values > 0) if log else True)
                (line,) = axes[key].plot(values[keep], z[keep], **kw)
                line.set_gid("data")
                drawn = True
            if drawn:
                handles.append(Line2D([], [], **kw, label=d.label))

        nu_cs = sorted({critical_fraction(r.case_toml) for r in results} or {NU_C})
        for key in ("nu", "nu_bed"):
            for nu_c in nu_cs:
                axes[key].axvline(nu_c, color="k", ls=NU_C_LS, lw=1.3, gid="nu_c")
            axes[key].axvspan(max(nu_cs), 1.0, color="0.5", alpha=0.08, lw=0)
        lo, hi = _bed_range(results, data, nu_cs)
        axes["nu_bed"].set_xlim(lo, hi)
        axes["nu_bed"].xaxis.set_major_locator(MaxNLocator(5))
        axes["nu"].set_xlim(0.0, max(0.65, hi))
        axes["nu_bed"].text(0.97, 0.97, "bed: ν > ν$_c$\n(shaded)", transform=axes["nu_bed"].transAxes,
                            ha="right", va="top", fontsize=10)

        floor = u_axis_floor(results, data)
        ax_u = axes["u"]
        if floor is not None:
            ax_u.set_xlim(left=floor)
        mark_base(ax_u)
        for key, _xl, log in PANELS:
            if log:
                decade_limits(axes[key])
        for ax in grid[:, 0]:
            ax.set_ylabel(r"$z/d$")
        grid[0, 0].set_ylim(bottom=0.0)

        # matplotlib fills legend columns first: results given case by case (pseudo-time,
        # BVP, ...) come out as one column per case
        ncol = len(handles) if len(handles) <= 3 else 2 if len(handles) == 4 else 3
        rows = -(-len(handles) // ncol)
        title = wrap_lines(title if title is not None else figure_title(results) if results
                      else ", ".join(d.label for d in data))
        title_h = 0.12 + 0.3 * (title.count("\n") + 1)
        top = 1.0 - (title_h + 0.1 + 0.27 * rows) / height
        bottom = 0.5 / height
        fig.tight_layout(rect=(0.0, bottom, 1.0, top), h_pad=1.2, w_pad=0.6)
        fig.suptitle(title, fontsize=13, y=1.0 - 0.1 / height, va="top")
        legend = fig.legend(handles=handles, loc="upper center", ncol=ncol, frameon=False,
                            bbox_to_anchor=(0.5, 1.0 - (title_h + 0.02) / height))
        # long labels (a flag per result) must not run off the figure's edges
        renderer = fig.canvas.get_renderer()
        over = legend.get_window_extent(renderer).width / (0.98 * fig.bbox.width)
        if over > 1.0:
            for text in legend.get_texts():
                text.set_fontsize(text.get_fontsize() / over)
        legend_key = [Line2D([], [], color="0.3", ls=INTERFACE_LS, lw=0.9,
                             label="bed–flow interface δ (in the colour of its result)")][:interfaces]
        legend_key += [Line2D([], [], color="k", ls=NU_C_LS, lw=1.3,
                              label="ν$_c$ = " + ", ".join(f"{v:g}" for v in nu_cs)),
                       Line2D([], [], ls="none", marker="<", ms=8, color="k",
                              label="base z = 0, where u = 0 (off the log axis; it starts at the"
                                    f" power of ten below u at z = {U_REFERENCE_HEIGHT:g} d)")]
        fig.legend(handles=legend_key, loc="lower center", ncol=len(legend_key), frameon=False,
                   fontsize=9.5, bbox_to_anchor=(0.5, 0.0))
    return fig


def mark_base(ax, ms=8):
    """Mark the base z = 0 on the left edge of a log velocity axis, where u = 0 cannot be
    drawn: a black triangle pointing at the axis (gid ``base``)."""
    from matplotlib import transforms

    inside = transforms.offset_copy(ax.get_yaxis_transform(), ax.figure, x=ms / 2, units="points")
    (marker,) = ax.plot([0.0], [0.0], ls="none", marker="<", ms=ms, color="k", clip_on=False,
                        transform=inside, zorder=5, gid="base")
    return marker


def _thin(z, count):
    """Indices of about ``count`` points evenly spaced in z (first and last kept)."""
    targets = np.linspace(z[0], z[-1], count)
    idx = np.unique(np.clip(np.searchsorted(z, targets), 0, len(z) - 1))
    return idx
