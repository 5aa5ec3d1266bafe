"""Figures of a physical-time history (what ``read_history`` returns, or the arrays of
``History.arrays()``): the space-time diagram nu(z, t) and the animation of the profiles."""
from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeAlias

import numpy as np

from ..io import atomic_write_bytes
from .common import (
    INTERFACE_LS,
    NU_C_LS,
    PlotError,
    _plt,
    case_name,
    critical_fraction,
    decade_limits,
    shown_name,
    wrap_lines,
)

if TYPE_CHECKING:
    from matplotlib.artist import Artist
    from matplotlib.figure import Figure
    from PIL import Image

    from .._typing import StrPath
    from ..history import History

#: a history: what ``read_history`` returns, or the arrays of ``History.arrays()``
HistoryData: TypeAlias = "History | Mapping[str, Any]"


def _history_text(history):
    """(case name, nu_c, M, W) of a history; older files may lack the case."""
    toml = str(history["case_toml"]) if "case_toml" in history else ""
    label = str(history["label"]) if "label" in history else ""
    return (shown_name(case_name(toml, label)), critical_fraction(toml), float(history["M"]),
            float(history["W"]))


def _theta_text(theta):
    theta = np.asarray(theta, dtype=float)
    lo, hi = float(np.nanmin(theta)), float(np.nanmax(theta))
    if hi - lo < 1e-9:
        return f"θ = {lo:g}°"
    return f"θ(t) from {theta[0]:g}° to {theta[-1]:g}°" + (
        f" (range {lo:g}–{hi:g}°)" if min(theta[0], theta[-1]) > lo or max(theta[0], theta[-1]) < hi
        else "")


def _history_limits(history):
    z_max = float(np.nanmax(history["h"])) * 1.02
    u = history["u"][history["u"] > 0]
    T = history["T"][history["T"] > 0]
    u_lim = (max(u.min(), u.max() * 1e-9), u.max() * 2) if u.size else (1e-6, 1.0)
    T_lim = (T.min() / 2, T.max() * 2) if T.size else (1e-6, 1.0)
    return z_max, u_lim, T_lim


def frame_drawer(history: HistoryData, *,
                 title: str | None = None) -> tuple[Figure, Callable[[int], list[Artist]]]:
    """The animation's figure and its ``draw(k)``, which shows frame k and returns the
    artists it changed (as matplotlib's ``FuncAnimation`` takes them); every frame's title
    names the case, M, theta(t), W, the time and the interface.

    Returns
    -------
    (matplotlib.figure.Figure, callable)
    """
    plt = _plt()
    from matplotlib.lines import Line2D

    t = history["t"]
    name, nu_c, M, W = _history_text(history)
    name = title if title is not None else name
    head = f"{name}: " if name else ""
    z_max, u_lim, T_lim = _history_limits(history)
    with plt.rc_context({"font.size": 11, "axes.labelsize": 12}):
        fig, axes = plt.subplots(1, 3, figsize=(12, 5.6), sharey=True)
        fig.subplots_adjust(left=0.065, right=0.98, top=0.84, bottom=0.21, wspace=0.16)
        lines = []
        for ax, key, label, log, lim in (
                (axes[0], "nu", r"volume fraction $\nu$", False, (0, 0.65)),
                (axes[1], "u", r"velocity $u/(g d)^{1/2}$", True, u_lim),
                (axes[2], "T", r"temperature $T/(g d)$", True, T_lim)):
            (line,) = ax.plot([], [], lw=1.8, color="C0")
            ax.set_xscale("log" if log else "linear")
            ax.set_xlim(*lim)
            if log:
                decade_limits(ax)
            ax.set_xlabel(label)
            ax.grid(alpha=0.3)
            lines.append((line, key, ax.axhline(np.nan, color="k", ls=INTERFACE_LS, lw=1.1)))
        axes[0].axvline(nu_c, color="0.35", lw=1.3, ls=NU_C_LS, gid="nu_c")
        axes[0].set_ylim(0, z_max)
        axes[0].set_ylabel(r"height $z/d$")
        legend_key = [Line2D([], [], color="C0", lw=1.8, label="profile at time t"),
                      Line2D([], [], color="k", ls=INTERFACE_LS, lw=1.1,
                             label="bed–flow interface δ(t) (ν = ν$_c$ from the base)"),
                      Line2D([], [], color="0.35", ls=NU_C_LS, lw=1.3, label=f"ν$_c$ = {nu_c:g}")]
        if not np.isfinite(np.asarray(history["delta"], dtype=float)).any():
            del legend_key[1]       # a bed never forms: no interface is drawn
        fig.legend(handles=legend_key, loc="lower center", ncol=len(legend_key), frameon=False,
                   fontsize=10, bbox_to_anchor=(0.5, 0.0))
        # the title in two texts: the case line changes only while the slope does, and
        # animation_frames reuses its pixels (text is most of a blitted frame's cost)
        case_line = fig.text(0.5, 0.98, "", fontsize=12, ha="center", va="top",
                             gid="case_line")
        time_line = fig.text(0.5, 0.944, "", fontsize=12, ha="center", va="top",
                             gid="time_line")

    def draw(k):
        d = history["delta"][k]
        for line, key, iface in lines:
            line.set_data(history[key][k], history["z"][k])
            iface.set_ydata([d, d] if np.isfinite(d) else [np.nan, np.nan])
        bed = f"δ = {d:.2f}" if np.isfinite(d) else "no bed"
        theta = float(history["theta_deg"][k])
        case_line.set_text(f"{head}M = {M:g}, θ = {theta:.4g}°, W = {W:g}")
        time_line.set_text(f"t = {t[k]:.2f} √(d/g),   {bed},   h = {history['h'][k]:.2f}")
        return ([artist for line, _, iface in lines for artist in (line, iface)]
                + [case_line, time_line])

    return fig, draw


def animation_frames(history: HistoryData, *, title: str | None = None, dpi: float = 100,
                     palette: str | None = None) -> list[Image.Image]:
    """The frames of :func:`frame_drawer` as PIL images, blitted: the axes, ticks,
    grid and key are drawn once, and each frame restores that background and draws only
    what changes (profiles, interface lines, title; the case line of the title only when
    it changes, its pixels reused otherwise).  A full draw of this figure costs ~0.3 s (the
    log-scale ticks), the blit a tenth of that; the frames are the same pixels.
    ``palette`` "first": every frame quantised to the 128-colour palette of the first (for
    GIF: the frames differ only in where the lines are); None: RGB frames."""
    from matplotlib.text import Text
    from PIL import Image

    fig, draw = frame_drawer(history, title=title)
    try:
        fig.set_dpi(dpi)
        changing = draw(0)
        for artist in changing:
            artist.set_animated(True)
        # Any: blitting is the Agg canvas's (copy_from_bbox, restore_region, buffer_rgba),
        # not FigureCanvasBase's
        canvas: Any = fig.canvas
        if not hasattr(canvas, "copy_from_bbox"):     # a backend that cannot blit
            from matplotlib.backends.backend_agg import FigureCanvasAgg

            canvas = FigureCanvasAgg(fig)
        canvas.draw()
        background = canvas.copy_from_bbox(fig.bbox)
        case_line = next(a for a in changing if isinstance(a, Text) and a.get_gid() == "case_line")
        renderer = canvas.get_renderer()
        case_pixels: dict[str, Any] = {}   # case line text -> its pixels over the background
        frames, shared = [], None
        for k in range(len(history["t"])):
            draw(k)
            canvas.restore_region(background)
            key = case_line.get_text()
            if key in case_pixels:
                canvas.restore_region(case_pixels[key])
            else:
                fig.draw_artist(case_line)
                box = case_line.get_window_extent(renderer).expanded(1.0, 1.0).padded(3)
                case_pixels[key] = canvas.copy_from_bbox(box)
            for artist in changing:
                if artist is not case_line:
                    fig.draw_artist(artist)
            # convert copies the pixels out of the canvas, which the next frame overwrites
            rgb = Image.frombuffer("RGBA", canvas.get_width_height(), canvas.buffer_rgba(),
                                   "raw", "RGBA", 0, 1).convert("RGB")
            if palette == "first":
                shared = shared or rgb.quantize(colors=128)
                rgb = rgb.quantize(palette=shared, dither=Image.Dither.NONE)
            frames.append(rgb)
        return frames
    finally:
        _plt().close(fig)


def save_animation(history: HistoryData, path: StrPath, *, fps: int = 12,
                   title: str | None = None) -> int:
    """Write the animation of ``history`` to ``path`` (``.gif`` or ``.mp4``) atomically:
    nu, u (log), T (log) against z, side by side, with the interface delta(t) dashed
    and nu_c dotted (a key below), the case, M, theta(t), W, the time and delta in every
    frame's title; axes fixed across frames.  GIF via Pillow (blitted frames,
    :func:`animation_frames`); MP4 via ffmpeg (imageio-ffmpeg's binary if installed)
    through matplotlib's writer, which draws every frame in full.  Returns the number of
    frames."""
    import io
    import os
    import tempfile

    import matplotlib
    from matplotlib import animation

    path = Path(path)
    suffix = path.suffix.lower()
    if suffix != ".mp4":
        # one palette for all frames: no per-frame colour search, no flicker
        frames = animation_frames(history, title=title, palette="first")
        buffer = io.BytesIO()
        frames[0].save(buffer, format="GIF", save_all=True, append_images=frames[1:],
                       duration=int(1000 / fps), loop=0)
        atomic_write_bytes(path, buffer.getvalue())
        return len(frames)
    ffmpeg = None
    try:
        import imageio_ffmpeg

        ffmpeg = imageio_ffmpeg.get_ffmpeg_exe()
    except Exception:
        import shutil

        ffmpeg = shutil.which("ffmpeg")
    if ffmpeg is None:
        raise PlotError("MP4 needs ffmpeg: pip install imageio-ffmpeg (or install ffmpeg),"
                        " or write a .gif")
    matplotlib.rcParams["animation.ffmpeg_path"] = ffmpeg
    writer = animation.FFMpegWriter(fps=fps)
    fig, draw = frame_drawer(history, title=title)
    anim = animation.FuncAnimation(fig, draw, frames=len(history["t"]), blit=False)
    fd, tmp = tempfile.mkstemp(suffix=suffix, dir=path.parent if str(path.parent) else ".")
    os.close(fd)
    try:
        anim.save(tmp, writer=writer, dpi=100)
        with open(tmp, "rb") as fh:
            atomic_write_bytes(path, fh.read())
    finally:
        os.unlink(tmp)
        _plt().close(fig)
    return len(history["t"])


def spacetime_colormap(nu_c, vmax):
    """A two-part colour map and its norm: blues for the flow (0 <= nu < nu_c, light =
    dilute), oranges for the bed (nu_c <= nu <= vmax), breaking at nu_c."""
    from matplotlib.colors import ListedColormap, TwoSlopeNorm

    plt = _plt()
    flow = plt.get_cmap("Blues")(np.linspace(0.06, 1.0, 256))
    bed = plt.get_cmap("Oranges")(np.linspace(0.3, 0.95, 256))
    cmap = ListedColormap(np.vstack([flow, bed]), name="flow_bed")
    return cmap, TwoSlopeNorm(vmin=0.0, vcenter=nu_c, vmax=vmax)


def spacetime_figure(history: HistoryData, *, title: str | None = None) -> Figure:
    """nu(z, t) as a colour map in two parts (flow below nu_c, bed above it) with delta(t)
    and h(t) drawn over it, and panels of the mass flux and the slope against time.
    Returns the Figure (its map Axes labelled ``map``, the colourbar Axes ``colorbar``)."""
    plt = _plt()
    from matplotlib import patheffects

    t = np.asarray(history["t"], dtype=float)
    name, nu_c, M, W = _history_text(history)
    z, nu = np.asarray(history["z"], dtype=float), np.asarray(history["nu"], dtype=float)
    h, delta = np.asarray(history["h"], dtype=float), np.asarray(history["delta"], dtype=float)
    # the cell centres extended to the base and the top (nu of the end cells there), so that
    # the map fills 0 <= z <= h(t)
    Z = np.hstack([np.zeros((len(t), 1)), z, h[:, None]])
    NU = np.hstack([nu[:, :1], nu, nu[:, -1:]])
    TT = np.repeat(t[:, None], Z.shape[1], axis=1)
    vmax = max(float(np.nanmax(nu)), nu_c + 0.005)
    vmax = math.ceil(vmax / 0.0025) * 0.0025
    cmap, norm = spacetime_colormap(nu_c, vmax)
    head = title if title is not None else (
        (f"{name}: " if name else "") + f"M = {M:g}, W = {W:g}, {_theta_text(history['theta_deg'])}")
    with plt.rc_context({"font.size": 11, "axes.labelsize": 12, "legend.fontsize": 10}):
        fig = plt.figure(figsize=(10.5, 8.2), layout="constrained")
        grid = fig.add_gridspec(3, 2, height_ratios=[3.2, 1, 1], width_ratios=[45, 1.2])
        ax = fig.add_subplot(grid[0, 0])
        ax.set_label("map")
        ax.set_facecolor("0.82")
        mesh = ax.pcolormesh(TT, Z, NU, shading="gouraud", cmap=cmap, norm=norm, rasterized=True)
        halo = [patheffects.Stroke(linewidth=3.6, foreground="white"), patheffects.Normal()]
        ax.plot(t, h, "-", color="k", lw=1.6, path_effects=halo, label="top of the flow h(t)",
                gid="h")
        # (no legend entry for a bed that never forms)
        ax.plot(t, delta, ls=INTERFACE_LS, color="k", lw=1.6, path_effects=halo,
                label="bed surface δ(t) (ν = ν$_c$)" if np.isfinite(delta).any() else "_nolegend_",
                gid="delta")
        ax.set_ylim(0, float(np.nanmax(h)) * 1.04)
        ax.set_xlim(t[0], t[-1])
        ax.set_ylabel(r"height $z/d$")
        ax.legend(loc="lower left", bbox_to_anchor=(0.0, 1.0), ncol=3, frameon=False,
                  borderaxespad=0.2, handlelength=3)
        cax = fig.add_subplot(grid[0, 1])
        cax.set_label("colorbar")
        bar = fig.colorbar(mesh, cax=cax)
        flow_ticks = [v for v in np.arange(0.0, nu_c - 0.03, 0.1)]
        bed_ticks = [v for v in np.arange(0.59, vmax + 1e-9, 0.005) if v > nu_c + 0.002]
        bar.set_ticks(flow_ticks + [nu_c] + bed_ticks)
        bar.set_ticklabels([f"{v:.1f}" for v in flow_ticks] + [f"ν$_c$ = {nu_c:g}"]
                           + [f"{v:.3f}" for v in bed_ticks])
        bar.set_label(r"volume fraction $\nu$")
        cax.text(-0.6, 0.75, "bed", rotation=90, transform=cax.transAxes, ha="center",
                 va="center", fontsize=10)
        cax.text(-0.6, 0.25, "flow", rotation=90, transform=cax.transAxes, ha="center",
                 va="center", fontsize=10)
        ax_f = fig.add_subplot(grid[1, 0], sharex=ax)
        # on a log axis, so that a creeping or stopping flow stays visible
        flux = np.asarray(history["flux"], dtype=float)
        positive = flux > 0.0
        ax_f.semilogy(np.asarray(t)[positive], flux[positive], "k-", lw=1.4)
        ax_f.set_ylabel("flux\n" + r"$\int\nu u\,dz\,/\,d(gd)^{1/2}$")
        t_stop = float(history["t_stop"]) if "t_stop" in history else float("nan")
        if np.isfinite(t_stop):
            for a in (ax, ax_f):
                a.axvline(t_stop, color="C3", lw=1.0, ls="--")
            ax_f.text(t_stop, 0.95, "at rest  ", transform=ax_f.get_xaxis_transform(),
                      color="C3", fontsize=8, va="top", ha="right")
        ax_t = fig.add_subplot(grid[2, 0], sharex=ax)
        ax_t.plot(t, history["theta_deg"], "k-", lw=1.4)
        ax_t.set_ylabel("slope θ (°)")
        ax_t.set_xlabel(r"time $t/(d/g)^{1/2}$")
        for a in (ax, ax_f, ax_t):
            a.grid(alpha=0.3)
        for a in (ax, ax_f):
            a.tick_params(labelbottom=False)
        fig.suptitle(wrap_lines(head, 90), fontsize=13)
    return fig
