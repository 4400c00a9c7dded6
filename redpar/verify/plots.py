"""Figures of ``redpar verify`` (PNG): workspace maps, each with the mechanism drawn at the bases' centroid.

Every figure is made with :func:`redpar._plotting.subplots` and written with
:func:`redpar._plotting.save_figure` (titles, axis labels with units and legends checked).  The workspace
panels share one look (:func:`_workspace`): equal aspect, x and y in metres, the base triangle A1A2A3 and the
mechanism at the reference pose of :func:`reference_pose`.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from .._plotting import draw_mechanism, save_figure, subplots
from ..params import RobotParams
from .singularity import CertifiedRegion, GridMargins

__all__ = ["force_map_note", "grid_image", "plot_beta_map", "plot_certified_region", "plot_force_map",
           "plot_margin_maps", "plot_redundancy", "reference_pose", "write_figures"]


def reference_pose(robot: RobotParams) -> np.ndarray:
    """The pose the workspace figures draw the mechanism at: the centroid of the bases (2,) [m] (inside the
    certified region of the paper's robot in every working mode)."""
    return np.asarray(robot.base_positions, dtype=float).mean(axis=0)


def _workspace(ax: Any, robot: RobotParams, title: str, *, pose: np.ndarray | None = None) -> None:
    """The base triangle, the mechanism at ``pose`` (default :func:`reference_pose`), the axes in metres."""
    base = np.asarray(robot.base_positions, dtype=float)
    tri = np.vstack([base, base[:1]])
    ax.plot(tri[:, 0], tri[:, 1], "k--s", lw=0.8, ms=4, label="bases A1, A2, A3")
    draw_mechanism(ax, robot, reference_pose(robot) if pose is None else pose)
    ax.margins(0.03)  # the view takes in the map, the cells and the mechanism's elbows
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(title, fontsize=10)


def _figure_legend(fig: Any, ax: Any, extra: list[Any] | None = None) -> None:
    """One legend for the whole figure, from ``ax``'s labelled artists (and ``extra`` proxies)."""
    handles, labels = ax.get_legend_handles_labels()
    for h in extra or []:
        handles.append(h)
        labels.append(h.get_label())
    fig.legend(handles, labels, loc="outside lower center", ncols=len(handles), fontsize=9, frameon=False)


def grid_image(points: np.ndarray, values: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Values given at the points (n, 2) [m] of a regular grid as an image: (xs, ys, Z (len(ys), len(xs)))
    with NaN where the grid has no point (outside the region)."""
    pts = np.asarray(points, dtype=float)
    v = np.asarray(values, dtype=float)
    axes = []
    idx = []
    for j in range(2):
        u = np.unique(pts[:, j])
        step = float(np.min(np.diff(u))) if u.size > 1 else 1.0
        k = np.rint((pts[:, j] - u[0]) / step).astype(int)
        axes.append(u[0] + step * np.arange(k.max() + 1))
        idx.append(k)
    z = np.full((axes[1].size, axes[0].size), np.nan)
    z[idx[1], idx[0]] = v
    return axes[0], axes[1], z


def plot_margin_maps(maps: dict[tuple[int, int, int], GridMargins], robot: RobotParams, path: Path) -> Path:
    """min(|sin α_i|, σ_min(U)) over the workspace for each working mode (8 panels), each with the
    mechanism in that mode at the reference pose."""
    fig, axes = subplots(2, 4, figsize=(16, 8.6), sharex=True, sharey=True)
    im = None
    for ax, (mode, g) in zip(axes.ravel(), maps.items(), strict=False):
        val = np.minimum(g.sin_alpha.min(axis=-1), g.sigma_min_u)
        val = np.where(g.reachable, val, np.nan)
        im = ax.pcolormesh(g.x, g.y, val, shading="nearest", vmin=0, vmax=1, cmap="viridis")
        _workspace(ax, robot.replace(working_mode=mode), f"working mode {tuple(int(s) for s in mode)}")
    if im is not None:
        fig.colorbar(im, ax=axes, label="min(|sin α_i|, σ_min(U)) [dimensionless]", shrink=0.8)
    fig.suptitle("Singularity margins per working mode (0: singular; the certificate needs ε₁ on |sin α_i| "
                 "and ε₂ on σ_min(U))")
    _figure_legend(fig, axes.ravel()[0])
    return save_figure(fig, path, dpi=80)


def _cells(ax: Any, region: CertifiedRegion, color: str) -> None:
    from matplotlib.collections import PolyCollection

    c = np.asarray(region.cells, dtype=float)  # (n, 4): x0, y0, x1, y1 [m]
    verts = np.stack([c[:, [0, 1]], c[:, [2, 1]], c[:, [2, 3]], c[:, [0, 3]]], axis=1)
    ax.add_collection(PolyCollection(verts, facecolor=color, edgecolor="none", alpha=0.6))


def _cells_proxy(color: str, label: str) -> Any:
    from matplotlib.patches import Patch

    return Patch(facecolor=color, alpha=0.6, label=label)


def plot_certified_region(region: CertifiedRegion, grid: GridMargins, robot: RobotParams, path: Path,
                          targets: Mapping[str, tuple[float, float]] | None = None) -> Path:
    """The certified cells over the σ_min(U) map, with the bases, the mechanism and the paper's targets."""
    fig, ax = subplots(figsize=(7, 7.2))
    val = np.where(grid.reachable, grid.sigma_min_u, np.nan)
    im = ax.pcolormesh(grid.x, grid.y, val, shading="nearest", cmap="Greys", vmin=0, vmax=1.3)
    fig.colorbar(im, ax=ax, label="σ_min(U) [dimensionless]", shrink=0.8)
    _cells(ax, region, "tab:green")
    _workspace(ax, robot, f"Certified region (green): area {region.area_m2:.4f} m², ε₁ = {region.eps_sin:g}, "
               f"ε₂ = {region.eps_u:g}")
    for k, (name, xy) in enumerate((targets or {}).items()):
        ax.plot(*xy, "*", color=f"C{3 + k}", ms=11, label=f"{name.upper()} target {tuple(xy)} m")
    ax.legend(handles=[*ax.get_legend_handles_labels()[0], _cells_proxy("tab:green", "certified cells")],
              loc="upper right", fontsize=8)
    return save_figure(fig, path, dpi=90)


def plot_redundancy(regions: dict[str, CertifiedRegion], rows: list[dict[str, Any]], robot: RobotParams,
                    path: Path) -> Path:
    """The certified cells of each arm set, and the singularity-free fractions as bars."""
    fig, axes = subplots(1, 5, figsize=(21, 5.4))
    for ax, (name, reg) in zip(axes[:4], regions.items(), strict=True):
        color = "tab:blue" if len(reg.arms) == 3 else "tab:orange"
        _cells(ax, reg, color)
        _workspace(ax, robot, f"arms {name} actuated: certified {reg.area_m2:.4f} m²")
    names = [r["arms"] for r in rows]
    x = np.arange(len(names))
    bars = axes[4]
    bars.bar(x - 0.2, [r["certified_fraction"] for r in rows], 0.4, label="certified (interval bounds)")
    bars.bar(x + 0.2, [r["sampled_fraction"] for r in rows], 0.4, label="sampled (grid points)")
    bars.set_xticks(x, names)
    bars.set_ylim(0, 1.05)
    bars.set_xlabel("actuated arms")
    bars.set_ylabel("singularity-free fraction [dimensionless]")
    bars.set_title("singularity-free fraction\nof the reachable workspace", fontsize=10)
    bars.legend(loc="lower right", fontsize=8)
    first = next(iter(regions.values()))
    fig.suptitle(f"Certified singularity-free regions with all three and with two of the arms actuated "
                 f"(ε₁ = {first.eps_sin:g}, ε₂ = {first.eps_u:g})")
    _figure_legend(fig, axes[0], [_cells_proxy("tab:blue", "certified cells, 3 arms"),
                                  _cells_proxy("tab:orange", "certified cells, 2 arms")])
    return save_figure(fig, path, dpi=80)


def force_map_note(grid_m: float, points: int, table_grid_m: float, table_points: int) -> str:
    """The sentence the force map and report.md both give on what each of their minima is."""
    return (f"the force map's minima are over its {grid_m * 1e3:g} mm grid ({points} points), those of "
            f"report.md's table over the {table_grid_m * 1e3:g} mm grid of the cvxpy LP check "
            f"({table_points} points): both are minima over samples of the certified region, not bounds "
            "over it")


def _map_panels(points: np.ndarray, values: dict[str, np.ndarray], robot: RobotParams, label: str,
                unit: str, title: str, panel_title: str, path: Path, *, vmin: float = 0.0,
                figwidth: float = 5.2) -> Path:
    """One map panel per entry of ``values`` (at ``points`` (n, 2) [m]), the minimum of each marked."""
    n = len(values)
    fig, axes = subplots(1, n, figsize=(figwidth * n + 1.2, 6.0), squeeze=False)
    vmax = max(float(np.nanmax(v)) for v in values.values())
    im = None
    for ax, (name, v) in zip(axes[0], values.items(), strict=True):
        xs, ys, z = grid_image(points, v)
        im = ax.pcolormesh(xs, ys, z, shading="nearest", vmin=vmin, vmax=vmax, cmap="plasma")
        _workspace(ax, robot, panel_title.format(name=name, min=float(np.min(v)), unit=unit))
        k = int(np.argmin(v))
        ax.plot(*points[k], "X", color="tab:cyan", mec="k", ms=9, zorder=5, label="minimum of the map")
    if im is not None:
        fig.colorbar(im, ax=axes[0].tolist(), label=label, shrink=0.8)
    fig.suptitle(title, fontsize=10)
    _figure_legend(fig, axes[0][0])
    return save_figure(fig, path, dpi=80)


def plot_force_map(points: np.ndarray, force: Mapping[str, np.ndarray], robot: RobotParams, path: Path,
                   grid_m: float, table_grid_m: float, table_points: int) -> Path:
    """The largest task force available in every direction [N] over the certified region, per arm set
    (closed-form zonotope inradius at the points (n, 2) of a ``grid_m`` grid); the title says how its
    minima relate to report.md's table (over the ``table_points`` of the ``table_grid_m`` LP grid)."""
    return _map_panels(points, {f"arms {k}": np.asarray(v) for k, v in force.items()}, robot,
                       "largest force available in every direction [N]", "N",
                       "Torque-feasible workspace over the certified region (closed-form zonotope inradius)\n"
                       + force_map_note(grid_m, len(points), table_grid_m, table_points),
                       "{name}: min {min:.3g} {unit}", path)


def plot_beta_map(points: np.ndarray, beta_max: np.ndarray, robot: RobotParams, path: Path,
                  grid_m: float) -> Path:
    """β_max [s/m], the chattering limit of the sampled SMC loop, at the points (n, 2) of a ``grid_m`` grid
    of the certified region."""
    return _map_panels(points, {"β_max": np.asarray(beta_max)}, robot, "β_max [s/m]", "s/m",
                       f"Chattering limit of the sampled SMC loop over the certified region "
                       f"({grid_m * 1e3:g} mm grid)", "{name}: min {min:.3g} {unit}", path, figwidth=6.0)


def write_figures(figs: dict[str, Any], result: dict[str, Any], out: Path,
                  targets: Mapping[str, tuple[float, float]]) -> list[Path]:
    """All PNGs of the report into ``out``; ``targets`` ({name: (x, y)} [m]) are marked on the region."""
    robot = RobotParams.from_dict(result["robot"]["params"])
    mode = tuple(result["robot"]["working_mode"])
    grid = figs["maps"][mode]
    settings = result["settings"]
    tf = result["torque_feasible"]
    force_grid = tf.get("map", {}).get("grid_m", 2 * settings["map_grid_m"])
    return [plot_margin_maps(figs["maps"], robot, out / "margins_modes.png"),
            plot_certified_region(figs["regions"]["1-2-3"], grid, robot, out / "certified_region.png",
                                  targets),
            plot_redundancy(figs["regions"], figs["rows"], robot, out / "redundancy.png"),
            plot_force_map(figs["force_points"], figs["force"], robot, out / "force_map.png", force_grid,
                           tf["grid_m"], tf["points"]),
            plot_beta_map(figs["beta_points"], figs["beta_map"], robot, out / "beta_max.png",
                          settings["beta_grid_m"])]
