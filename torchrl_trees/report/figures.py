"""Figure 2 of the paper from a sweep: return vs depth per env, one line per method."""

from __future__ import annotations

import math

from torchrl_trees.report.grid import Grid
from torchrl_trees.report.summaries import method_name

__all__ = ["figure2"]


def _plain(name: str) -> str:
    """A name as matplotlib text, never mathtext (a ``$`` pair in a name would be parsed as TeX)."""
    return name.replace("$", r"\$")


def figure2(grid: Grid, value: str = "test"):
    """One subplot per env: mean ± std over seeds of the ``value`` return vs depth, per method.

    The env's solved threshold (green, dash-dotted) and the oracle's return (orange, dashed) are
    reference lines. A missing cell is a gap in its line; a cell with fewer seeds than the env's
    grid has an open marker.

    Returns:
        a matplotlib ``Figure`` (Agg canvas; nothing is shown).
    """
    from matplotlib.figure import Figure  # Figure() uses no pyplot state and no display backend

    n = len(grid.envs)
    cols = min(n, 4) or 1
    rows = max(math.ceil(n / cols), 1)
    fig = Figure(figsize=(4.2 * cols, 3.4 * rows + 0.8), layout="constrained")
    axes = fig.subplots(rows, cols, squeeze=False).ravel()
    colours = {m: f"C{i}" for i, m in enumerate(grid.methods)}
    incomplete = False
    for ax, env in zip(axes, grid.envs, strict=False):
        depths = grid.depths[env]
        for method in grid.methods:
            if not grid.has(env, method):
                continue
            cells = [grid.cell(env, method, d, value) for d in depths]
            mean = [math.nan if c is None else c.mean for c in cells]
            std = [0.0 if c is None or c.std is None else c.std for c in cells]
            colour = colours[method]
            ax.plot(depths, mean, "-", color=colour, label=_plain(method_name(*method)))
            ax.fill_between(depths, [m - s for m, s in zip(mean, std, strict=True)],
                            [m + s for m, s in zip(mean, std, strict=True)], color=colour, alpha=0.15)
            for d, c in zip(depths, cells, strict=True):
                if c is not None:
                    incomplete |= not c.complete
                    ax.plot(d, c.mean, "o", color=colour, markersize=5,
                            markerfacecolor=colour if c.complete else "white")
        ax.axhline(grid.threshold[env], color="green", linestyle="-.", linewidth=1.2,
                   label="solved threshold")
        if grid.oracle_return[env] is not None:
            ax.axhline(grid.oracle_return[env], color="orange", linestyle="--", linewidth=1.2,
                       label="oracle")
        ax.set_title(_plain(env))
        ax.set_xlabel("depth")
        ax.set_ylabel(f"{value} return")
        ax.set_xticks(depths)
        ax.grid(alpha=0.3)
    for ax in axes[n:]:
        ax.set_visible(False)
    handles = {}  # label -> the first artist with it, over all subplots
    for ax in axes[:n]:
        for h, label in zip(*ax.get_legend_handles_labels(), strict=True):
            handles.setdefault(label, h)
    if incomplete:
        from matplotlib.lines import Line2D

        handles["fewer seeds than the grid"] = Line2D([], [], marker="o", color="grey",
                                                      markerfacecolor="white", linestyle="none")
    fig.legend(list(handles.values()), list(handles), loc="outside lower center",
               ncols=min(len(handles), 8) or 1)
    fig.suptitle(f"{value.capitalize()} return vs tree depth (mean ± std over seeds)")
    return fig
