"""The study's PNGs: a metric against one varied name (lines), against two (a heat map).

An axis may also be a metric (the periods in each run's data, `whole_cycles`): its values
are then the variants' own.

Only variants that are done are drawn. Lines: one per combination of the other varied
names' values (their values in the legend). A heat map: the metric's mean over the
other varied names in each cell (the title says over how many, if more than one), an
empty cell where no variant is done. A name whose values are not all numbers is drawn
at evenly spaced places labelled with its values.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from .spec import Plot


def _axis(values: list) -> tuple[list, dict]:
    """The distinct values in order, and each one's place on the axis."""
    distinct = list(dict.fromkeys(values))
    if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in distinct):
        distinct.sort()
        return distinct, {v: float(v) for v in distinct}
    return distinct, {v: float(j) for j, v in enumerate(distinct)}


def _number(v) -> float:
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) and v is not None else math.nan


def plot_study(rows: list[dict], names: list[str], plots: list[Plot], out: Path, title: str) -> list[Path]:
    from ..plots import plt, save_figure
    done = [r for r in rows if r.get("status") == "done"]
    written: list[Path] = []
    if not done:
        return written
    out.mkdir(parents=True, exist_ok=True)
    every = done
    for p in plots:
        done = [r for r in every if r.get(p.x) is not None and (p.y is None or r.get(p.y) is not None)]
        if not done:
            continue
        others = [n for n in names if n not in (p.x, p.y)]
        if p.x not in names or (p.y is not None and p.y not in names):
            others = []          # a metric axis: every variant is its own point
        fig, ax = plt.subplots(figsize=(8, 5))
        if p.y is None:
            xs, place = _axis([r[p.x] for r in done])
            groups: dict[tuple, list[dict]] = {}
            for r in done:
                groups.setdefault(tuple(r.get(n) for n in others), []).append(r)
            for key, rs in groups.items():
                rs = sorted(rs, key=lambda r: place[r[p.x]])
                label = ", ".join(f"{n} = {v}" for n, v in zip(others, key, strict=True)) or None
                ax.plot([place[r[p.x]] for r in rs], [_number(r.get(p.metric)) for r in rs], "o-", label=label)
            if not all(isinstance(v, (int, float)) for v in xs):
                ax.set_xticks([place[v] for v in xs], [str(v) for v in xs])
            ax.set_xlabel(p.x)
            ax.set_ylabel(p.metric)
            ax.ticklabel_format(axis="y", useOffset=False)
            ax.grid(alpha=0.3)
            if len(groups) > 1:
                ax.legend(fontsize=7)
            name = f"{p.metric}_vs_{p.x}.png"
        else:
            xs, _ = _axis([r[p.x] for r in done])
            ys, _ = _axis([r[p.y] for r in done])
            grid = np.full((len(ys), len(xs)), np.nan)
            most = 0
            for i, yv in enumerate(ys):
                for j, xv in enumerate(xs):
                    cell = [_number(r.get(p.metric)) for r in done if r[p.x] == xv and r[p.y] == yv]
                    cell = [c for c in cell if math.isfinite(c)]
                    most = max(most, len(cell))
                    if cell:
                        grid[i, j] = float(np.mean(cell))
            im = ax.imshow(grid, origin="lower", aspect="auto", cmap="viridis")
            ax.set_xticks(range(len(xs)), [f"{v:g}" if isinstance(v, float) else str(v) for v in xs])
            ax.set_yticks(range(len(ys)), [f"{v:g}" if isinstance(v, float) else str(v) for v in ys])
            lo, hi = np.nanmin(grid), np.nanmax(grid)
            for i in range(len(ys)):
                for j in range(len(xs)):
                    if math.isfinite(grid[i, j]):   # dark text on the light end of the colour map
                        light = hi > lo and (grid[i, j] - lo) / (hi - lo) > 0.6
                        ax.text(j, i, f"{grid[i, j]:.3g}", ha="center", va="center", fontsize=7,
                                color="k" if light else "w")
            fig.colorbar(im, ax=ax, label=p.metric)
            ax.set_xlabel(p.x)
            ax.set_ylabel(p.y)
            if most > 1:
                title = f"{title} (mean over {most} variants of {', '.join(others)})"
            name = f"{p.metric}_vs_{p.x}_and_{p.y}.png"
        ax.set_title(f"{title}: {p.metric}", fontsize=9)
        written.append(save_figure(fig, out / name.replace("/", "_")))
    return written
