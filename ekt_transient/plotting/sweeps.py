"""The figure of a parameter sweep: regime maps in the (theta, M) plane, one per wall
spacing, with theta_stop and the minimum hold-up for a bed; the mass flux against theta;
tan theta against the flowing-layer depth over the wall spacing (the sidewall scaling)."""
from __future__ import annotations

import textwrap
from typing import TYPE_CHECKING

import numpy as np

from .common import PlotError, _plt
from .sweep_data import (
    SWEEP_REGIMES,
    SweepData,
    min_holdup_line,
    span_text,
    stop_line,
    sweep_data,
    sweep_title,
)

if TYPE_CHECKING:
    from matplotlib.figure import Figure
    from xarray import Dataset

    from .._typing import StrPath

SWEEP_KINDS = ("all", "map", "flux", "scaling")
#: one colour per wall spacing W in the flux and scaling panels
W_COLOURS = ("#1b9e77", "#d95f02", "#7570b3", "#e7298a", "#66a61e", "#a6761d", "#e6ab02", "#666666")
#: and one marker (over a bed; open triangles are the cases without a bed)
W_MARKERS = ("o", "s", "D", "p", "h", "v", "P", "X")
SWEEP_LABELS = dict(theta="θ (°)", M=r"$M/(\rho_p d)$", flux=r"mass flux $/\,\rho_p d\,(g d)^{1/2}$",
                    depth=r"$(h-\delta)/W$", tan=r"$\tan\theta$")
#: the widths collapse when tan theta against (h - delta)/W differs between widths by less
#: than this share of the tan theta range, and by less than COLLAPSE_GAIN times the
#: difference against (h - delta)/d
COLLAPSE_SCATTER = 0.03
COLLAPSE_GAIN = 0.3
#: the lines of the flux over a bed "coincide" when they differ between M by less than this
FLUX_SPREAD = 0.02
#: recorded theta_stop of one (M, W) differing by more than this (degrees) are shown as a range
STOP_SPREAD = 0.1
SWEEP_FAILED_COLOUR = "#ffffff"


def _edges(values, log):
    """Cell edges around ``values``: midpoints (geometric on a log axis), the outer cells as
    wide as their neighbours."""
    v = np.log(values) if log else np.asarray(values, float)
    if v.size == 1:
        mid, half = v, np.array([0.2 if log else 1.0])
        e = np.concatenate([mid - half, mid + half])
    else:
        inner = 0.5 * (v[1:] + v[:-1])
        e = np.concatenate([[v[0] - (inner[0] - v[0])], inner, [v[-1] + (v[-1] - inner[-1])]])
    return np.exp(e) if log else e


def _log_M(sw) -> bool:
    return bool(sw.M.size > 1 and sw.M[0] > 0 and sw.M[-1] / sw.M[0] >= 4)

def _map_panel(ax, sw, k, log, legend):
    """The regimes in the (theta, M) plane at the k-th W (axes label ``map:W=..``)."""
    from matplotlib import patheffects
    from matplotlib.colors import ListedColormap
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch, Rectangle
    from matplotlib.ticker import FormatStrFormatter, LogLocator, NullLocator

    W = sw.W[k]
    ax.set_label(f"map:W={W:g}")
    failed_code = float(len(SWEEP_REGIMES))      # the code after the regimes
    codes = np.full((sw.M.size, sw.theta.size), failed_code)
    for c, (value, _, _) in enumerate(SWEEP_REGIMES):
        codes[sw.regime[:, :, k] == value] = c
    te, Me = _edges(sw.theta, False), _edges(sw.M, log)
    cmap = ListedColormap([c for *_, c in SWEEP_REGIMES] + [SWEEP_FAILED_COLOUR])
    ax.pcolormesh(te, Me, codes, cmap=cmap, vmin=-0.5, vmax=failed_code + 0.5, edgecolors="white",
                  linewidth=0.4, gid="regimes", zorder=1)
    handles = [Patch(facecolor=colour, edgecolor="0.6", lw=0.5, label=text)
               for value, text, colour in SWEEP_REGIMES if (sw.regime == value).any()]
    dense = sw.dense[:, :, k] & sw.flowing[:, :, k]
    if dense.any():
        from matplotlib.collections import PatchCollection

        rects = [Rectangle((te[j], Me[i]), te[j + 1] - te[j], Me[i + 1] - Me[i])
                 for i, j in zip(*np.nonzero(dense))]
        ax.add_collection(PatchCollection(rects, facecolor="none", edgecolor="0.35", hatch="////",
                                          linewidth=0, gid="dense_top", zorder=2))
    if (sw.dense & sw.flowing).any():
        handles.append(Patch(facecolor="white", edgecolor="0.35", hatch="////",
                                                lw=0.5, label=r"dense top ($\nu_h > 0.3$)"))
    if sw.outside is not None:
        outside = np.broadcast_to(sw.outside, sw.regime.shape)[:, :, k] & sw.flowing[:, :, k]
        if outside.any():
            i, j = np.nonzero(outside)
            ax.scatter(sw.theta[j], sw.M[i], marker="o", s=14, c="C1", lw=0, gid="outside_top",
                       zorder=3)
        if (np.broadcast_to(sw.outside, sw.regime.shape) & sw.flowing).any():
            handles.append(Line2D([], [], ls="none", marker="o", ms=4, color="C1",
                                  label="outside the top condition's range"))
    failed = sw.failed[:, :, k]
    if failed.any():
        i, j = np.nonzero(failed)
        ax.scatter(sw.theta[j], sw.M[i], marker="x", s=36, c="k", lw=1.3, gid="failed", zorder=4)
    if sw.failed.any():
        handles.append(Line2D([], [], ls="none", marker="x", ms=6, mew=1.3, color="k",
                              label="failed (no answer)"))
    unconverged = sw.flowing[:, :, k] & ~sw.converged[:, :, k]
    if unconverged.any():
        i, j = np.nonzero(unconverged)
        ax.scatter(sw.theta[j], sw.M[i], marker="o", s=22, facecolors="none", edgecolors="k",
                   lw=0.9, gid="unconverged", zorder=4)
    if (sw.flowing & ~sw.converged).any():
        handles.append(Line2D([], [], ls="none", marker="o", ms=5, mfc="none", color="k",
                              label="not converged"))
    stop, exact, lo, hi = stop_line(sw, k, spread=True)
    halo = [patheffects.withStroke(linewidth=3.2, foreground="white")]
    for i in np.nonzero(hi - lo > STOP_SPREAD)[0]:
        ax.plot([lo[i], hi[i]], [sw.M[i]] * 2, color="k", lw=1.0, marker="|", ms=8, mew=1.2,
                gid="theta_stop_range", zorder=3.5)
    if np.isfinite(stop).any():
        ax.plot(stop, sw.M, color="k", lw=1.5, gid="theta_stop", zorder=5, path_effects=halo)
        ax.plot(stop[exact], sw.M[exact], ls="none", marker="o", ms=4, color="k", zorder=6)
        ax.plot(stop[~exact], sw.M[~exact], ls="none", marker="o", ms=4.5, mfc="white", color="k",
                zorder=6, gid="theta_stop_bound")
    M_min = min_holdup_line(sw, k, log)
    if np.isfinite(M_min).any():
        ax.plot(sw.theta, M_min, color="#8c2d04", lw=1.5, ls=(0, (4, 1.5)), marker="D", ms=3,
                gid="min_holdup", zorder=5, path_effects=halo)
    if legend:
        stops = [stop_line(sw, q, spread=True) for q in range(sw.W.size)]
        if any(np.isfinite(q_stop).any() for q_stop, *_ in stops):
            handles.append(Line2D([], [], color="k", lw=1.5, marker="o", ms=4,
                                  label="$\\theta_\\mathrm{stop}$: end of the\nflowing branch"))
        if any((~q_exact & np.isfinite(q_stop)).any() for q_stop, q_exact, *_ in stops):
            handles.append(Line2D([], [], color="k", lw=0, marker="o", ms=4.5, mfc="white",
                                  label="lowest flowing θ\n($\\theta_\\mathrm{stop}$ not recorded)"))
        if any((q_hi - q_lo > STOP_SPREAD).any() for *_, q_lo, q_hi in stops):
            handles.append(Line2D([], [], color="k", lw=1.0, marker="|", ms=8, mew=1.2,
                                  label="range of the recorded\n$\\theta_\\mathrm{stop}$"))
        if any(np.isfinite(min_holdup_line(sw, q, log)).any() for q in range(sw.W.size)):
            handles.append(Line2D([], [], color="#8c2d04", lw=1.5, ls=(0, (4, 1.5)), marker="D",
                                  ms=3, label="minimum hold-up\nfor a bed"))
        ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.03, 1.0), frameon=False,
                  fontsize=8.5, handlelength=2.2, borderaxespad=0.0)
    ax.set_xlim(te[0], te[-1])
    ax.set_ylim(Me[0], Me[-1])
    if log:
        ax.set_yscale("log")
    if sw.M.size <= 8:
        ax.set_yticks(sw.M)
    elif log:
        ax.yaxis.set_major_locator(LogLocator(subs=(1.0, 2.0, 5.0)))
    ax.yaxis.set_major_formatter(FormatStrFormatter("%g"))
    ax.yaxis.set_minor_locator(NullLocator())
    ax.set_xlabel(SWEEP_LABELS["theta"])


def _shade(colour, i, n):
    """The i-th of n shades of ``colour``: light (mixed with white) to full."""
    from matplotlib.colors import to_rgb

    rgb = np.array(to_rgb(colour))
    share = 1.0 if n == 1 else 0.35 + 0.65 * i / (n - 1)
    return tuple(1.0 - share * (1.0 - rgb))


def _flux_spread(sw):
    """The largest relative difference of the flux between hold-ups with a bed at the same
    (theta, W), and how many such (theta, W) there are."""
    worst, count = 0.0, 0
    for j in range(sw.theta.size):
        for k in range(sw.W.size):
            f = sw.values["flux"][sw.regime[:, j, k] == "bed", j, k]
            f = f[np.isfinite(f)]
            if f.size >= 2 and np.median(np.abs(f)) > 0:
                worst = max(worst, float((f.max() - f.min()) / np.median(np.abs(f))))
                count += 1
    return worst, count


def _flux_panel(ax, sw):
    """Flux against theta: one colour per W, one shade per M (light and wide for small M,
    dark and thin for large, so lines that coincide show as a dark core in a light halo);
    solid over a bed, dashed without one."""
    from matplotlib.legend_handler import HandlerTuple
    from matplotlib.lines import Line2D
    from matplotlib.ticker import FormatStrFormatter

    ax.set_label("flux")
    flux = sw.values["flux"]
    n = sw.M.size
    for k, W in enumerate(sw.W):
        colour = W_COLOURS[k % len(W_COLOURS)]
        for i, M in enumerate(sw.M):
            shade, lw = _shade(colour, i, n), 1.3 + 3.2 * (n - 1 - i) / max(n - 1, 1)
            regime = sw.regime[i, :, k]
            bed, no_bed = regime == "bed", regime == "no bed"
            # the dashed no-bed part starts from the neighbouring bed point
            near = no_bed | (bed & (np.roll(no_bed, 1) | np.roll(no_bed, -1)))
            near[[0, -1]] |= no_bed[[0, -1]]
            ax.plot(sw.theta, np.where(bed, flux[i, :, k], np.nan), color=shade, lw=lw,
                    solid_capstyle="round", gid=f"flux:M={M:g}:W={W:g}", zorder=2 + i,
                    marker="o" if sw.theta.size < 3 else "", ms=lw + 2)
            if no_bed.any():
                ax.plot(sw.theta, np.where(near, flux[i, :, k], np.nan), color=shade, lw=1.3,
                        ls=(0, (3, 1.5)), gid=f"flux no bed:M={M:g}:W={W:g}", zorder=2 + n + i)
                if sw.theta.size <= 20:     # the sampled angles, where they are few
                    ax.plot(sw.theta[no_bed], flux[i, no_bed, k], ls="none", marker="o", ms=3.2,
                            mfc="white", mec=shade, mew=1.0, zorder=2 + 2 * n + i)
    if not (sw.flowing & np.isfinite(flux)).any():
        _nothing(ax, "no flowing case in the sweep")
    positive = flux[sw.flowing & np.isfinite(flux) & (flux > 0)]
    if positive.size and positive.max() / positive.min() > 50:
        ax.set_yscale("log")
        ax.yaxis.set_major_formatter(FormatStrFormatter("%g"))
    handles = [Line2D([], [], color=W_COLOURS[k % len(W_COLOURS)], lw=2.2, label=f"W/d = {W:g}")
               for k, W in enumerate(sw.W)]
    labels = [h.get_label() for h in handles]
    if n > 1:
        handles.append(tuple(Line2D([], [], color=_shade("0.1", i, n), lw=2.2) for i in range(n)))
        labels.append(rf"$M/(\rho_p d)$ = {sw.M[0]:g} … {sw.M[-1]:g}" + "\n(light → dark)")
    handles.append(Line2D([], [], color="0.3", lw=1.8))
    labels.append("over a bed")
    if (sw.regime == "no bed").any():
        handles.append(Line2D([], [], color="0.3", lw=1.3, ls=(0, (3, 1.5)),
                              marker="o" if sw.theta.size <= 20 else "", ms=3.2, mfc="white"))
        labels.append("no bed")
    worst, count = _flux_spread(sw)
    text = ""
    if count:
        text = ("over a bed the flux does not depend on M: the lines for all M coincide"
                f" (to {100 * worst:.2g} %)" if worst < FLUX_SPREAD else
                f"over a bed the flux varies with M by up to {100 * worst:.2g} %")
    _legend_with_note(ax, handles, labels, text, handlelength=3.0,
                      handler_map={tuple: HandlerTuple(ndivide=None, pad=0.0)})
    ax.set_xlabel(SWEEP_LABELS["theta"])
    ax.set_ylabel(SWEEP_LABELS["flux"])
    ax.grid(alpha=0.25)


def _percent(share) -> str:
    return "< 0.1 %" if share < 1e-3 else f"{100 * share:.2g} %"


def _nothing(ax, text):
    ax.text(0.5, 0.5, text, transform=ax.transAxes, ha="center", va="center", color="0.4",
            gid="empty")


def _legend_with_note(ax, handles, labels, note="", gap=8, **kw):
    """The legend, outside on the right (``gap`` points from the axes) so that it hides no
    data, with a short finding as its title (the artist with gid ``note``); each line of
    ``note`` is a paragraph, wrapped."""
    from matplotlib import transforms

    note = "\n".join(textwrap.fill(par, 32) for par in note.split("\n")) if note else None
    anchor = transforms.offset_copy(ax.transAxes, ax.figure, x=gap, units="points")
    legend = ax.legend(handles, labels, loc="upper left", bbox_to_anchor=(1.0, 1.0),
                       bbox_transform=anchor, borderaxespad=0.0, fontsize=8.5, frameon=False,
                       title=note, title_fontsize=8.5, alignment="left", **kw)
    if note:
        legend.get_title().set_gid("note")
        legend.get_title().set_multialignment("left")
    return legend


def _collapse_scatter(curves):
    """The largest RMS difference in y between any two curves (x, y) where their x ranges
    overlap; None without an overlap."""
    worst = None
    for a in range(len(curves)):
        for b in range(a + 1, len(curves)):
            (xa, ya), (xb, yb) = curves[a], curves[b]
            lo, hi = max(xa.min(), xb.min()), min(xa.max(), xb.max())
            if not hi > lo:
                continue
            grid = np.linspace(lo, hi, 25)
            diff = np.interp(grid, xa, ya) - np.interp(grid, xb, yb)
            rms = float(np.sqrt(np.mean(diff ** 2)))
            worst = rms if worst is None else max(worst, rms)
    return worst


def _scaling_panel(ax, sw):
    """tan theta against the flowing-layer depth over the wall spacing, (h - delta)/W over a
    bed (filled, one series per W), h/W without one (open)."""
    from matplotlib.lines import Line2D

    ax.set_label("scaling")
    h, delta = sw.values["h"], sw.values["delta"]
    tan = np.tan(np.radians(sw.theta))
    scaled, unscaled, points = [], [], []
    nW = sw.W.size
    for k, W in enumerate(sw.W):
        colour = W_COLOURS[k % len(W_COLOURS)]
        bed = (sw.regime[:, :, k] == "bed") & np.isfinite(h[:, :, k] - delta[:, :, k])
        depth = np.where(bed, h[:, :, k] - delta[:, :, k], np.nan)
        ok = bed.any(axis=0)
        if ok.any():
            # the flowing layer over a bed does not depend on M: one depth per theta
            d = np.nanmedian(depth[:, ok], axis=0)
            # the first widths drawn larger, so that series which coincide stay visible
            ax.plot(d / W, tan[ok], color=colour, lw=1.3, marker=W_MARKERS[k % len(W_MARKERS)],
                    ms=5.0 if nW == 1 else 8.5 - 4.0 * k / (nW - 1), mec=colour, mew=0.8,
                    gid=f"scaling:bed:W={W:g}", zorder=3 + k)
            order = np.argsort(d)
            scaled.append((d[order] / W, tan[ok][order]))
            unscaled.append((d[order], tan[ok][order]))
            points.append(np.column_stack([d / W, tan[ok]]))
        no_bed = (sw.regime[:, :, k] == "no bed") & np.isfinite(h[:, :, k])
        if no_bed.any():
            i, j = np.nonzero(no_bed)
            ax.plot(h[i, j, k] / W, tan[j], ls="none", marker="^", ms=5, mfc="white", mec=colour,
                    mew=1.1, gid=f"scaling:no bed:W={W:g}", zorder=2)
    handles = [Line2D([], [], color=W_COLOURS[k % len(W_COLOURS)], lw=1.3,
                      marker=W_MARKERS[k % len(W_MARKERS)], ms=5.5,
                      label=f"W/d = {W:g}") for k, W in enumerate(sw.W)]
    if (sw.regime == "bed").any():
        handles.append(Line2D([], [], color="0.3", lw=1.3, marker="o", ms=5.5,
                              label="over a bed: (h−δ)/W"))
    if (sw.regime == "no bed").any():
        handles.append(Line2D([], [], color="0.3", ls="none", marker="^", ms=5, mfc="white",
                              label="no bed: h/W"))
    if not scaled and not ((sw.regime == "no bed") & np.isfinite(h)).any():
        _nothing(ax, "no flowing case in the sweep")
    text = ""
    span = np.ptp(np.concatenate([y for _, y in scaled])) if scaled else 0.0
    across = _collapse_scatter(scaled) if len(scaled) > 1 and span > 0 else None
    if across is not None and across < COLLAPSE_SCATTER * span:
        against_d = _collapse_scatter(unscaled)
        if against_d is None or across < COLLAPSE_GAIN * against_d:
            xy = np.concatenate(points)
            slope, intercept = np.polyfit(xy[:, 0], xy[:, 1], 1)
            residual = xy[:, 1] - (intercept + slope * xy[:, 0])
            widths = (" and ".join(f"{W:g}" for W in sw.W) if sw.W.size <= 3 else span_text(sw.W))
            text = (f"the widths W/d = {widths} collapse on (h−δ)/W: tan θ differs by"
                    f" {_percent(across / span)} of its range"
                    + ("" if against_d is None else f" ({_percent(against_d / span)} against (h−δ)/d)"))
            if np.sqrt(np.mean(residual ** 2)) < COLLAPSE_SCATTER * span:
                x = np.linspace(xy[:, 0].min(), xy[:, 0].max(), 50)
                ax.plot(x, intercept + slope * x, color="k", lw=0.9, ls=":", zorder=4, gid="fit")
                text += f"\ntan θ ≈ {intercept:.3g} + {slope:.3g} (h−δ)/W (dotted)"
    # beyond the theta axis on the right
    _legend_with_note(ax, handles, [h.get_label() for h in handles], text, gap=46)
    second = ax.secondary_yaxis("right", functions=(lambda t: np.degrees(np.arctan(t)),
                                                    lambda deg: np.tan(np.radians(deg))))
    second.set_ylabel(SWEEP_LABELS["theta"])
    ax.set_xlabel(SWEEP_LABELS["depth"])
    ax.set_ylabel(SWEEP_LABELS["tan"])
    ax.grid(alpha=0.25)


def _sweep_width(kind, nW) -> float:
    """The width (inches) of a sweep figure of ``kind`` with ``nW`` wall spacings."""
    return {"all": max(12.5, 3.4 * nW + 2.6), "map": 3.4 * nW + 2.6}.get(kind, 7.6)


def sweep_figure(ds: SweepData | Dataset | StrPath, *, kind: str = "all") -> Figure:
    """The figure of a parameter sweep (an ``xarray.Dataset`` on (M, theta_deg, W) as
    ``ekt sweep`` writes it, the path of its netCDF file, or a :class:`SweepData`).

    ``kind``: ``"map"`` — the regimes in the (theta, M) plane, one panel per W (axes
    labelled ``map:W=..``), with theta_stop and the minimum hold-up for a bed; ``"flux"`` —
    the mass flux against theta (``flux``); ``"scaling"`` — tan theta against the
    flowing-layer depth over the wall spacing (``scaling``); ``"all"`` — the maps above the
    other two. Returns the matplotlib Figure."""
    if kind not in SWEEP_KINDS:
        raise PlotError(f"kind = {kind!r} is not one of {', '.join(SWEEP_KINDS)}")
    sw = ds if isinstance(ds, SweepData) else sweep_data(ds)
    plt = _plt()
    log, nW = _log_M(sw), sw.W.size
    title = sweep_title(sw, width=int(11 * _sweep_width(kind, nW)))
    if kind == "all":
        fig = plt.figure(figsize=(_sweep_width(kind, nW), 8.6), layout="constrained")
        top, bottom = fig.subfigures(2, 1, height_ratios=(1.0, 1.12))
        maps = np.atleast_1d(top.subplots(1, nW, sharex=True, sharey=True))
        flux_ax, scaling_ax = bottom.subplots(1, 2)
    elif kind == "map":
        fig = plt.figure(figsize=(_sweep_width(kind, nW), 4.3), layout="constrained")
        maps = np.atleast_1d(fig.subplots(1, nW, sharex=True, sharey=True))
    else:
        fig = plt.figure(figsize=(_sweep_width(kind, nW), 5.0), layout="constrained")
        ax = fig.subplots()
    letters = iter("abcdefghijklmnopqrstuvwxyz")
    if kind in ("all", "map"):
        for k, ax in enumerate(maps):
            _map_panel(ax, sw, k, log, legend=k == nW - 1)
            ax.set_title(f"({next(letters)}) regimes, W/d = {sw.W[k]:g}", loc="left", fontsize=10.5)
        maps[0].set_ylabel(SWEEP_LABELS["M"])
    if kind == "all":
        _flux_panel(flux_ax, sw)
        flux_ax.set_title(f"({next(letters)}) mass flux", loc="left", fontsize=10.5)
        _scaling_panel(scaling_ax, sw)
        scaling_ax.set_title(f"({next(letters)}) sidewall scaling", loc="left", fontsize=10.5)
    elif kind == "flux":
        _flux_panel(ax, sw)
    elif kind == "scaling":
        _scaling_panel(ax, sw)
    fig.suptitle(title, fontsize=11)
    return fig
