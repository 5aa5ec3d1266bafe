"""What the figures share: lazy matplotlib, :func:`save_figure`, the line styles, and the
names and numbers of a case as the titles and legends show them."""
from __future__ import annotations

import math
import re
import textwrap
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from .._typing import StrPath

from ..io import atomic_write_bytes

NU_C = 0.587   # the default critical volume fraction (Chialvo et al. 2012)
INTERFACE_LS = (0, (5, 3))
NU_C_LS = ":"


class PlotError(ValueError):
    """A figure that cannot be made (e.g. MP4 without ffmpeg)."""


def _plt():
    """matplotlib.pyplot, imported when a figure is drawn rather than with the package:
    ``import ekt_transient`` stays free of matplotlib, and the backend is whatever the
    caller chose (or matplotlib's own choice, Agg on a machine without a display)."""
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig: Figure, path: StrPath, dpi: float = 150) -> Path:
    """Save ``fig`` to ``path`` atomically (a reader never sees a half-written file) and
    close it.

    Parameters
    ----------
    fig : matplotlib.figure.Figure
        What one of the ``*_figure`` functions returned.
    path : str or Path
        The format follows the suffix (``.png``, ``.pdf``, ``.svg``).
    dpi : float, optional
        Resolution of a raster image.

    Returns
    -------
    Path
        ``path``.
    """
    import io

    path = Path(path)
    buffer = io.BytesIO()
    try:
        fig.savefig(buffer, format=path.suffix.lstrip(".").lower() or "png", dpi=dpi)
    finally:
        _plt().close(fig)
    atomic_write_bytes(path, buffer.getvalue())
    return path


# ------------------------------------------------------------------ provenance
def critical_fraction(case_toml) -> float:
    """nu_c from a resolved case's ``[material] critical_volume_fraction``; the default
    0.587 when the case is missing or does not say."""
    import tomllib

    try:
        material = tomllib.loads(str(case_toml or "")).get("material", {})
        value = float(material.get("critical_volume_fraction", NU_C))
    except (tomllib.TOMLDecodeError, TypeError, ValueError, AttributeError):
        return NU_C
    return value if 0.0 < value < 1.0 else NU_C


def case_name(case_toml="", label="") -> str:
    """The case's name: the ``# resolved case NAME`` line of ``case_toml``, else ``label``
    without a trailing ``(BVP)``-like note."""
    for line in str(case_toml or "").splitlines()[:3]:
        if line.startswith("# resolved case "):
            return line[len("# resolved case "):].strip()
    label = str(label or "").strip()
    if label.endswith(")") and " (" in label:
        label = label[:label.rindex(" (")]
    return label


def shown_name(name) -> str:
    """A case name worth showing beside its numbers: not the generic ``case``/``result``,
    nor a name made of the numbers themselves (``M25_theta20_W30``)."""
    name = str(name or "").strip()
    if name in ("case", "result") or re.fullmatch(
            r"M[-+.\deE]+_theta[-+.\deE]+_W[-+.\deE]+", name):
        return ""
    return name


def case_text(M, theta_deg, W) -> str:
    """``M = 25, θ = 30°, W = 30``."""
    return f"M = {float(M):g}, θ = {float(theta_deg):g}°, W = {float(W):g}"


# ------------------------------------------------------------------ axes and text
def decade_limits(ax):
    """Widen a log x-axis to whole decades (at least two labelled ticks) and drop the minor
    tick labels, which collide on short ranges."""
    from matplotlib.ticker import NullFormatter

    lo, hi = ax.get_xlim()
    if lo > 0 and hi > lo:
        ax.set_xlim(10.0 ** math.floor(math.log10(lo) + 1e-9),
                    10.0 ** math.ceil(math.log10(hi) - 1e-9))
    ax.xaxis.set_minor_formatter(NullFormatter())


def wrap_lines(text, width=110):
    """Each line of ``text`` wrapped at ``width``."""
    return "\n".join(w for line in str(text or "").split("\n")
                     for w in (textwrap.wrap(line, width) or [""])) if text else ""

