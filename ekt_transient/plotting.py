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
