"""Figures of the package's results, one module per kind of result.

One rule: every ``*_figure(data, ...)`` draws a ``matplotlib.figure.Figure`` and
returns it, saving nothing (inspect it, change it, show it); :func:`save_figure` writes a
figure to a file atomically and closes it::

    from ekt_transient.plotting import profile_figure, save_figure
    save_figure(profile_figure([result]), "profiles.png")

matplotlib is imported when a figure is drawn, not with this package, and no backend is
chosen here: a script without a display gets matplotlib's own fallback (Agg).

The modules, by the kind of result they draw:

- ``profiles``: :func:`profile_figure`, steady profiles with measured data overlaid;
- ``histories``: :func:`spacetime_figure` of a physical-time history, and its animation
  (:func:`frame_drawer`, :func:`animation_frames`, :func:`save_animation`);
- ``branches``: :func:`branch_figure`, the bifurcation diagram of a steady branch;
- ``sweeps``: :func:`sweep_figure`, regime maps, flux and sidewall scaling of a sweep,
  drawn from the arrays of ``sweep_data`` (:class:`SweepData`);
- ``fits``: :func:`fit_figure`, a fit to measured profiles;
- ``common``: :func:`save_figure`, :class:`PlotError`, the shared styles and texts.
"""
from .branches import branch_figure, stop_text
from .common import (
    NU_C,
    PlotError,
    case_name,
    case_text,
    critical_fraction,
    save_figure,
    shown_name,
)
from .fits import fit_figure
from .histories import (
    animation_frames,
    frame_drawer,
    save_animation,
    spacetime_colormap,
    spacetime_figure,
)
from .profiles import (
    default_style,
    figure_title,
    mark_base,
    profile_figure,
    result_label,
    solver_of,
    u_axis_floor,
)
from .sweep_data import (
    SweepData,
    min_holdup_line,
    stop_line,
    sweep_data,
    sweep_data_from_records,
    sweep_title,
)
from .sweeps import SWEEP_KINDS, sweep_figure

__all__ = [
    # the figures
    "profile_figure", "spacetime_figure", "branch_figure", "sweep_figure", "fit_figure",
    # saving
    "save_figure", "save_animation", "animation_frames", "frame_drawer", "PlotError",
    # what the figures are drawn from
    "SweepData", "sweep_data", "sweep_data_from_records",
    # their parts
    "figure_title", "result_label", "default_style", "solver_of", "u_axis_floor", "mark_base",
    "spacetime_colormap", "stop_text", "sweep_title", "stop_line", "min_holdup_line",
    "case_name", "case_text", "critical_fraction", "shown_name", "NU_C", "SWEEP_KINDS",
]
