"""The task drawn over the region it must stay in (``redpar task check --plot FILE``).

One figure: the region's cells (or its disc, box or polygon) shaded, the reference path coloured by its
speed, the start (circle), the stops (crosses), and the first offending sample of each failed check (red
marker) when there is one.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.collections import LineCollection, PatchCollection  # noqa: E402
from matplotlib.patches import Circle, Polygon, Rectangle  # noqa: E402

from .reference import Reference  # noqa: E402

if TYPE_CHECKING:
    from ..deploy.region import Region
    from .check import TaskViolation

__all__ = ["plot_task"]


def _draw_region(ax: object, region: Region, colour: str, label: str) -> None:
    if region.shape == "cells":
        cells = np.asarray(region.params["cells_m"], dtype=np.float64)
        patches = [Rectangle((c[0], c[1]), c[2] - c[0], c[3] - c[1]) for c in cells]
        coll = PatchCollection(patches, facecolor=colour, edgecolor="none", alpha=0.35, label=label)
    elif region.shape == "disc":
        c, r = region.params["centre_m"], float(region.params["radius_m"])
        coll = PatchCollection([Circle((float(c[0]), float(c[1])), r)], facecolor="none", edgecolor=colour,
                               linewidth=1.5, label=label)
    elif region.shape == "box":
        lo, hi = region.params["lo_m"], region.params["hi_m"]
        coll = PatchCollection([Rectangle((lo[0], lo[1]), hi[0] - lo[0], hi[1] - lo[1])], facecolor="none",
                               edgecolor=colour, linewidth=1.5, label=label)
    else:
        coll = PatchCollection([Polygon(np.asarray(region.params["vertices_m"], dtype=np.float64))],
                               facecolor="none", edgecolor=colour, linewidth=1.5, label=label)
    ax.add_collection(coll)  # type: ignore[attr-defined]


def plot_task(path: Path, reference: Reference, regions: Sequence[Region], labels: Sequence[str],
              title: str, violations: Sequence[TaskViolation] = ()) -> Path:
    """Write the figure (module docstring) to ``path`` (PNG); ``labels`` name ``regions``."""
    fig, ax = plt.subplots(figsize=(7.0, 6.0))
    for reg, label, colour in zip(regions, labels, ("tab:green", "tab:purple", "tab:orange"), strict=False):
        _draw_region(ax, reg, colour, label)
    q = reference.q
    speed = np.hypot(*reference.qd.T)
    seg = np.stack([q[:-1], q[1:]], axis=1)
    lc = LineCollection(seg, cmap="viridis", linewidth=2.0)
    lc.set_array(0.5 * (speed[:-1] + speed[1:]))
    ax.add_collection(lc)
    fig.colorbar(lc, ax=ax, label="reference speed [m/s]")
    ax.plot(*reference.start, "o", color="black", markersize=8, label="start")
    stops = [s.target_m for s in reference.stops if s.target_m is not None]
    if stops:
        ax.plot(*np.asarray(stops).T, "x", color="tab:red", markersize=10, mew=2, label="stops")
    for v in violations:
        ax.plot(*q[v.index], "s", color="red", markersize=9, mfc="none", mew=2,
                label=f"{v.check}: sample {v.index}")
    x0, y0 = np.min([np.asarray(r.bounds()[:2]) for r in regions] + [q.min(axis=0)], axis=0)
    x1, y1 = np.max([np.asarray(r.bounds()[2:]) for r in regions] + [q.max(axis=0)], axis=0)
    pad = 0.02
    ax.set_xlim(x0 - pad, x1 + pad)
    ax.set_ylim(y0 - pad, y1 + pad)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(title, fontsize=10)
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.1), ncol=2, fontsize=8)
    ax.grid(True, alpha=0.3)
    path.parent.mkdir(parents=True, exist_ok=True)
    from .._plotting import save_figure  # checked: titles, labels, legends (docs/cli.md, Figures)

    try:
        save_figure(fig, path, dpi=110, bbox_inches="tight")
    finally:
        plt.close(fig)
    return path
