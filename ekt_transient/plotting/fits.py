"""The figure of a fit of model parameters to measured profiles
(:class:`~ekt_transient.fit.FitResult`)."""
from __future__ import annotations

from typing import TYPE_CHECKING

from .common import _plt

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from ..fit import FitResult

FIT_AXES = dict(u=(r"$u/(g d)^{1/2}$", False), nu=(r"$\nu$", False), T=(r"$T/(g d)$", True),
                p=(r"$p/(\rho_p g d)$", False), s=(r"$s/(\rho_p g d)$", False))


def fit_figure(result: FitResult) -> Figure:
    """The data of a :class:`~ekt_transient.fit.FitResult` (markers, with their standard deviations) and
    the profiles at the fitted (solid) and the starting (dashed) parameters: one row per
    data file, one column per fitted field, z upwards."""
    plt = _plt()
    files, keys = result.data, list(result.fields)
    fig, axes = plt.subplots(len(files), len(keys), figsize=(3.0 * len(keys) + 0.6, 3.2 * len(files)),
                             squeeze=False, layout="constrained")
    best = ", ".join(f"{p} = {v:.4g} ± {e:.1g}" for p, v, e in zip(result.params, result.values,
                                                                    result.errors))
    start = ", ".join(f"{p} = {v:.4g}" for p, v in zip(result.params, result.start))
    for row, (d, fitted, started) in enumerate(zip(files, result.fitted, result.started)):
        z = d.columns["z"]
        for col, key in enumerate(keys):
            ax = axes[row, col]
            label, log = FIT_AXES[key]
            sd = d.columns.get(f"{key}_sd")
            ax.errorbar(d.columns[key], z, xerr=sd, fmt="o", ms=3, color="k", ecolor="0.6",
                        elinewidth=0.8, label="data" + (" ± 1 standard deviation" if sd is not None else ""))
            ax.plot(getattr(fitted, key), fitted.z, "-", color="C0", label=f"fitted: {best}")
            ax.plot(getattr(started, key), started.z, "--", color="C1", lw=1.0,
                    label=f"start: {start}")
            if log:
                ax.set_xscale("log")
            ax.set_xlabel(label)
            if col == 0:
                ax.set_ylabel(r"$z/d$")
                ax.set_title(d.label, loc="left", fontsize=9)
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncol=3, fontsize=8, frameon=False)
    fig.suptitle(f"ekt fit: {len(files)} data file{'s' * (len(files) != 1)}, fields "
                 + ", ".join(keys), fontsize=10)
    return fig
