"""The bifurcation diagram of a steady branch (:class:`~ekt_transient.branch.BranchResult`)."""
from __future__ import annotations

import re
from typing import TYPE_CHECKING

import numpy as np

from ..io import past_top_bounds
from .common import _plt

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from ..branch import BranchResult

BRANCH_SYMBOLS = {"theta": "θ", "M": "M", "W": "W"}


def stop_text(stopped, parameter) -> str:
    """Why a trace ended, with the parameter as its symbol: ``... at θ = 21.98°`` for the
    arclength continuation's ``... at lam = 21.9822`` (or ``at theta = ...``)."""
    symbol = BRANCH_SYMBOLS.get(parameter, parameter)
    unit = "°" if parameter == "theta" else ""

    def value(match):
        return f"{symbol} = {float(match.group(1)):.6g}{unit}"

    text = re.sub(r"\b(?:lam|theta|M|W) = ([-+.\deE]+)", value, str(stopped))
    # the range the trace may not leave, with its 1e-9 margins dropped
    return re.sub(r"\(([-+.\deE]+), ([-+.\deE]+)\)",
                  lambda m: f"[{float(m.group(1)):.6g}{unit}, {float(m.group(2)):.6g}{unit}]", text)


def branch_figure(result: BranchResult, *, title: str | None = None) -> Figure:
    """Bifurcation diagram of a :class:`~ekt_transient.branch.BranchResult`: the mass flux
    and the bed thickness delta against the parameter, unstable parts dashed, folds marked
    (a line, and the turning point with its value and flux);
    the stability entries of the legend only where eigenvalues were computed.  Returns the
    Figure."""
    from ..case import CONTROLS

    plt = _plt()

    key = CONTROLS[result.parameter][1]
    x = result.column(key)
    stable = result.column("stable")
    known = np.isfinite(stable)
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.2), sharex=True)
    labels = {"theta_deg": "inclination θ (°)", "M": r"hold-up $M/(\rho_p d)$",
              "W": r"wall spacing $W/d$"}
    drawn = set()
    for ax, name, ylabel in ((axes[0], "flux", r"mass flux $\int\nu u\,dz\,/\,\rho_p d(gd)^{1/2}$"),
                             (axes[1], "delta", "bed thickness δ/d")):
        y = result.column(name)
        # draw segment by segment: solid where stable, dashed where not (or unknown: dotted)
        for i in range(len(x) - 1):
            pair = (stable[i], stable[i + 1])
            if not known.any():
                ls = "-"                     # not computed (--no-stability): the branch
            elif 0.0 in pair:
                ls = "--"                    # unstable at either end
            elif pair == (1.0, 1.0):
                ls = "-"
            else:
                ls = ":"                     # stability not known at an end
            drawn.add(ls)
            ax.plot(x[i:i + 2], y[i:i + 2], color="C0", ls=ls, lw=1.6)
        ax.plot(x, y, "o", color="C0", ms=2.5)
        outside = np.array([bool(past_top_bounds(p)) for p in result.points])
        if outside.any():
            ax.plot(x[outside], y[outside], "x", color="C1", ms=5)
            drawn.add("x")
        for fold in result.folds:
            ax.axvline(fold, color="C3", lw=0.9, ls="-.")
        for k, fold in enumerate(result.fold_details):
            at = min(max(int(fold.get("index", 0)), 0), len(x) - 1)
            ax.plot([fold["value"]], [y[at]], "D", color="C3", ms=5, mfc="none")
            if name == "flux":
                ax.annotate(f"{fold['kind']} {k + 1}: {fold['value']:.4g}, flux {fold['flux']:.3g}",
                            (fold["value"], y[at]), textcoords="offset points",
                            xytext=(6, 6 + 10 * k), fontsize=7, color="C3")
        ax.plot(x[-1:], y[-1:], "s", color="C3", ms=6, mfc="none")
        ax.set_xlabel(labels[key])
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
    # legend entries for what is drawn only (no stability entries without eigenvalues)
    styles = ([("-", "steady branch (stability not computed)")] if not known.any() else
              [("-", "stable"), ("--", "unstable (rightmost eigenvalue > 0)"),
               (":", "stability not known")])
    handles = [plt.Line2D([], [], color="C0", ls=ls, label=text) for ls, text in styles
               if ls in drawn]
    if "x" in drawn:
        handles.append(plt.Line2D([], [], color="C1", ls="none", marker="x",
                                  label="outside the top condition's range"))
    handles.append(plt.Line2D([], [], color="C3", ls="none", marker="s", mfc="none",
                              label="end of the trace"))
    if result.folds:
        handles.append(plt.Line2D([], [], color="C3", ls="-.", label="fold"))
    first = result.points[0]
    fixed = {"theta_deg": f"M = {first['M']:g}, W = {first['W']:g}",
             "M": f"θ = {first['theta_deg']:g}°, W = {first['W']:g}",
             "W": f"M = {first['M']:g}, θ = {first['theta_deg']:g}°"}[key]
    symbol = BRANCH_SYMBOLS.get(result.parameter, result.parameter)
    fig.suptitle(title or f"Steady branch in {symbol} ({fixed})", y=0.985)
    fig.legend(handles=handles, loc="upper center", ncol=len(handles), frameon=False,
               bbox_to_anchor=(0.5, 0.93), fontsize=9)
    # why stability is not known, by kind (the notes' numbers left out), with a count
    kinds: dict = {}
    for p in result.points:
        note = re.sub(r"\s*\(.*\)$", "", str(p.get("stability_note", "")))
        if note and note != "not computed (--no-stability)":
            kinds[note] = kinds.get(note, 0) + 1
    unknown = ("; stability not known: " + "; ".join(f"{k} ({n} points)" for k, n in kinds.items())
               if kinds else "")
    fig.text(0.5, 0.01, f"end of the trace: {stop_text(result.stopped, result.parameter)}"
             + unknown, ha="center", fontsize=8, wrap=True)
    fig.tight_layout(rect=(0, 0.04, 1, 0.86))
    return fig
