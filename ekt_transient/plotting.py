"""Figures in the layout of the paper's figures 2-5: p, s, T (log), u (log) and nu
against height z, several results overlaid, the bed-flow interface of each marked."""
from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .io import SteadyResult, atomic_write_bytes  # noqa: E402

PANELS = (("p", "pressure $p$", False), ("s", "shear stress $s$", False),
          ("T", "temperature $T$", True), ("u", "velocity $u$", True),
          ("nu", r"volume fraction $\nu$", False))


def result_label(result: SteadyResult) -> str:
    base = result.label or "result"
    return (f"{base}: M={result.M:g}, θ={result.theta_deg:g}°, W={result.W:g}")


def profile_figure(results: list[SteadyResult], markers: list[bool] | None = None):
    """Draw the five panels; ``markers[i]`` draws result i as (about 60) markers instead
    of a line, in the colour of the line drawn before it (e.g. transient, then BVP)."""
    markers = markers or [False] * len(results)
    fig, axes = plt.subplots(1, len(PANELS), figsize=(16, 5.2), sharey=True)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    index = -1
    for result, as_markers in zip(results, markers):
        if not as_markers or index < 0:
            index += 1
        colour = colours[index % len(colours)]
        style = dict(ls="none", marker="o", ms=3, mfc="none") if as_markers else dict(lw=1.6)
        every = max(1, len(result.z) // 60) if as_markers else 1
        for ax, (key, title, log) in zip(axes, PANELS):
            values = np.asarray(getattr(result, key), dtype=float)[::every]
            z = np.asarray(result.z, dtype=float)[::every]
            if log:
                keep = values > 0
                ax.semilogx(values[keep], z[keep], color=colour, **style,
                            label=result_label(result) if key == "p" else None)
            else:
                ax.plot(values, z, color=colour, **style,
                        label=result_label(result) if key == "p" else None)
            if result.delta is not None and math.isfinite(result.delta):
                ax.axhline(result.delta, color=colour, ls="--", lw=0.8)
    for ax, (key, title, log) in zip(axes, PANELS):
        ax.set_xlabel(title)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("height $z$ (diameters)")
    axes[0].set_ylim(bottom=0.0)
    fig.legend(loc="upper center", ncol=min(len(results), 3), fontsize=9, frameon=False)
    fig.text(0.995, 0.01, "dashed: bed-flow interface δ", ha="right", fontsize=8)
    fig.tight_layout(rect=(0, 0.02, 1, 0.9))
    return fig


def save_figure(fig, path) -> Path:
    """Save atomically; the format follows the suffix (png, pdf, svg)."""
    import io as _io

    path = Path(path)
    buffer = _io.BytesIO()
    fig.savefig(buffer, format=path.suffix.lstrip(".").lower() or "png", dpi=130)
    plt.close(fig)
    atomic_write_bytes(path, buffer.getvalue())
    return path


def plot_results(results, path, markers=None) -> Path:
    return save_figure(profile_figure(list(results), markers), path)


# ------------------------------------------------------------------- histories
class PlotError(ValueError):
    """A figure that cannot be made (e.g. MP4 without ffmpeg)."""


def _history_limits(history):
    z_max = float(np.nanmax(history["h"])) * 1.02
    u = history["u"][history["u"] > 0]
    T = history["T"][history["T"] > 0]
    return z_max, (max(u.min(), u.max() * 1e-9), u.max() * 2), (T.min() / 2, T.max() * 2)


def animate_history(history, path, fps=12):
    """nu, u (log), T (log) against z, side by side, with the interface delta(t) as a line
    and time and theta in the title; axes fixed across frames.  GIF via Pillow; MP4 via
    ffmpeg (imageio-ffmpeg's binary if installed).  Returns the number of frames."""
    import os
    import tempfile
    from pathlib import Path

    from matplotlib import animation

    path = Path(path)
    t = history["t"]
    z_max, u_lim, T_lim = _history_limits(history)
    fig, axes = plt.subplots(1, 3, figsize=(12, 5), sharey=True)
    lines = []
    for ax, key, label, log, lim in ((axes[0], "nu", r"volume fraction $\nu$", False, (0, 0.65)),
                                     (axes[1], "u", "velocity $u$", True, u_lim),
                                     (axes[2], "T", "temperature $T$", True, T_lim)):
        (line,) = ax.plot([], [], lw=1.6)
        ax.set_xscale("log" if log else "linear")
        ax.set_xlim(*lim)
        ax.set_xlabel(label)
        ax.grid(alpha=0.3)
        lines.append((line, key, ax.axhline(np.nan, color="k", ls="--", lw=0.9)))
    axes[0].axvline(0.587, color="0.6", lw=0.8, ls=":")
    axes[0].set_ylim(0, z_max)
    axes[0].set_ylabel("height $z$")
    title = fig.suptitle("")

    def draw(k):
        for line, key, iface in lines:
            line.set_data(history[key][k], history["z"][k])
            d = history["delta"][k]
            iface.set_ydata([d, d] if np.isfinite(d) else [np.nan, np.nan])
        d = history["delta"][k]
        bed = f"δ = {d:.2f}" if np.isfinite(d) else "no bed"
        title.set_text(f"t = {t[k]:.2f}   θ = {history['theta_deg'][k]:.1f}°   {bed}")
        return [l for l, _, _ in lines]

    suffix = path.suffix.lower()
    if suffix == ".mp4":
        ffmpeg = None
        try:
            import imageio_ffmpeg

            ffmpeg = imageio_ffmpeg.get_ffmpeg_exe()
        except Exception:
            import shutil

            ffmpeg = shutil.which("ffmpeg")
        if ffmpeg is None:
            plt.close(fig)
            raise PlotError("MP4 needs ffmpeg: pip install imageio-ffmpeg (or install ffmpeg),"
                            " or write a .gif")
        matplotlib.rcParams["animation.ffmpeg_path"] = ffmpeg
        writer = animation.FFMpegWriter(fps=fps)
    else:
        writer = animation.PillowWriter(fps=fps)
    anim = animation.FuncAnimation(fig, draw, frames=len(t), blit=False)
    fd, tmp = tempfile.mkstemp(suffix=suffix, dir=path.parent if str(path.parent) else ".")
    os.close(fd)
    try:
        anim.save(tmp, writer=writer)
        with open(tmp, "rb") as fh:
            atomic_write_bytes(path, fh.read())
    finally:
        os.unlink(tmp)
        plt.close(fig)
    return len(t)


def spacetime_figure(history, path):
    """nu(z, t) as a colour map with delta(t) and h(t) drawn over it, and panels of the
    mass flux and the slope against time."""
    t = history["t"]
    fig = plt.figure(figsize=(10, 7.5))
    grid = fig.add_gridspec(3, 2, height_ratios=[3, 1, 1], width_ratios=[40, 1], hspace=0.35)
    ax = fig.add_subplot(grid[0, 0])
    T2 = np.repeat(t[:, None], history["z"].shape[1], axis=1)
    mesh = ax.pcolormesh(T2, history["z"], history["nu"], shading="gouraud", cmap="viridis",
                         vmin=0.0, vmax=0.6)
    ax.plot(t, history["delta"], "w--", lw=1.4, label="bed surface δ")
    ax.plot(t, history["h"], "w-", lw=1.2, label="top h")
    ax.set_ylabel("height z")
    ax.legend(loc="upper right", fontsize=8, facecolor="0.3", labelcolor="w")
    fig.colorbar(mesh, cax=fig.add_subplot(grid[0, 1]), label=r"$\nu$")
    ax_f = fig.add_subplot(grid[1, 0], sharex=ax)
    ax_f.plot(t, history["flux"], "k-")
    ax_f.set_ylabel(r"flux $\int\nu u\,dz$")
    ax_t = fig.add_subplot(grid[2, 0], sharex=ax)
    ax_t.plot(t, history["theta_deg"], "k-")
    ax_t.set_ylabel("θ (deg)")
    ax_t.set_xlabel("time t")
    for a in (ax, ax_f, ax_t):
        a.grid(alpha=0.3)
    return save_figure(fig, path)
