"""Drawing the report's PNGs: matplotlib's object API on the Agg canvas (no pyplot, no global backend), so a
report can be written on a machine with no display, from any thread.

Each figure is saved into the report folder at ``DPI`` and returned as a :class:`dock.report.document.Figure`.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from dock.report.document import Figure

DPI = 100
#: integer values spanning at most this many units are counts (time steps) drawn one bar per value
DISCRETE_SPAN = 64


class FiguresUnavailable(RuntimeError):
    """matplotlib is not installed."""


def new_figure(nrows: int = 1, ncols: int = 1, width: float = 6.4, height: float = 3.6) -> tuple[Any, list[Any]]:
    """A figure of ``nrows × ncols`` axes (``width``/``height`` per axes, inches) and its axes, row-major."""
    try:  # lazy: matplotlib is an optional extra ('plots'); without it the report says so
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure as MplFigure
    except ImportError:
        raise FiguresUnavailable("matplotlib is not installed: pip install 'neurehab[plots]' to draw the report") from None
    fig = MplFigure(figsize=(width * ncols, height * nrows), layout="constrained")
    FigureCanvasAgg(fig)
    axes = [fig.add_subplot(nrows, ncols, i + 1) for i in range(nrows * ncols)]
    return fig, axes


def save(fig: Any, out_dir: Path, name: str, title: str, caption: str = "") -> Figure:
    """Write ``fig`` as ``out_dir/name.png``."""
    path = Path(out_dir) / f"{name}.png"
    fig.savefig(path, dpi=DPI)
    return Figure(path, title, caption)


def distribution(ax: Any, values: Sequence[float], label: str, limits: dict[str, float] | None = None,
                 colour: str = "tab:blue", bins: int = 40, refs: dict[str, float] | None = None) -> None:
    """A histogram of ``values`` with its mean (solid), any budget limits (red: dashed mean, dotted max) and any
    other reference lines ``refs`` (label → value, red solid: a deadline).

    The axis spans the data, not the references: a reference far beyond the data (a 3000 µs deadline over
    responses near 160 µs) would squeeze the histogram into a hairline, so one outside the data's span is not
    drawn but named in the legend as off the axis, with its value. A few integer values (time steps) get one
    bar each (within :data:`DISCRETE_SPAN` of each other), 0.8 wide and centred on its value, whatever the gaps
    between the values; integers spread wider (response times in µs) are a histogram like any measurement."""
    v = np.asarray(values, float)
    uniq, counts = np.unique(v, return_counts=True)
    integers = (len(uniq) <= 20 and bool(np.all(uniq == np.round(uniq)))
                and float(uniq[-1] - uniq[0]) <= DISCRETE_SPAN)
    if integers:  # one bar per value, centred on it; the ticks are the values themselves
        ax.bar(uniq, counts, width=0.8, color=colour, alpha=0.75)
        ax.set_xticks(uniq)
        lo, hi = float(uniq[0]) - 1.0, float(uniq[-1]) + 1.0
    else:
        ax.hist(v, bins=bins, color=colour, alpha=0.75)
        span = float(v.max() - v.min()) or max(abs(float(v.max())), 1.0)
        lo, hi = float(v.min()) - 0.05 * span, float(v.max()) + 0.05 * span
    ax.set_xlim(lo, hi)
    ax.axvline(float(v.mean()), color="k", lw=1, label=f"mean {v.mean():.4g}")
    lines = [(f"budget {stat}", limits[stat], "--" if stat == "mean" else ":", 1.5)
             for stat in ("mean", "max") if limits and stat in limits]
    lines += [(name, x, "-", 1.5) for name, x in (refs or {}).items()]
    for name, x, ls, lw in lines:
        if lo <= x <= hi:
            ax.axvline(x, color="tab:red", ls=ls, lw=lw, label=f"{name} = {x:.4g}")
        else:  # an empty handle, so the legend still names it
            side = "right" if x > hi else "left"
            ax.plot([], [], color="tab:red", ls=ls, lw=lw, label=f"{name} = {x:.4g}: off the axis to the {side}")
    ax.set_xlabel(label)
    ax.set_ylabel("RL steps")
    ax.legend(fontsize=7)
