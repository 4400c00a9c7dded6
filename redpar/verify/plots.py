"""Figures of ``redpar verify`` (matplotlib, Agg backend, PNG)."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.collections import PatchCollection  # noqa: E402
from matplotlib.patches import Rectangle  # noqa: E402

from .singularity import CertifiedRegion, GridMargins  # noqa: E402

__all__ = ["plot_certified_region", "plot_margin_maps", "plot_redundancy", "write_figures"]


def _bases(ax: Any, base: np.ndarray) -> None:
    ax.plot(*np.vstack([base, base[:1]]).T, "k--", lw=0.8)
    ax.plot(base[:, 0], base[:, 1], "ks", ms=4)


def plot_margin_maps(maps: dict[tuple[int, int, int], GridMargins], base: np.ndarray, path: Path) -> Path:
    """min(|sin α_i|, σ_min(U)) over the workspace for each working mode (8 panels)."""
    fig, axes = plt.subplots(2, 4, figsize=(16, 7.5), constrained_layout=True)
    im = None
    for ax, (mode, g) in zip(axes.ravel(), maps.items(), strict=False):
        val = np.minimum(g.sin_alpha.min(axis=-1), g.sigma_min_u)
        val = np.where(g.reachable, val, np.nan)
        im = ax.pcolormesh(g.x, g.y, val, shading="nearest", vmin=0, vmax=1, cmap="viridis")
        _bases(ax, base)
        ax.set_title(f"mode {mode}")
        ax.set_aspect("equal")
    if im is not None:
        fig.colorbar(im, ax=axes, label="min(|sin α_i|, σ_min(U))")
    fig.suptitle("Singularity margins per working mode")
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path


def _cells(ax: Any, region: CertifiedRegion, color: str) -> None:
    c = region.cells
    rects = [Rectangle((x0, y0), x1 - x0, y1 - y0) for x0, y0, x1, y1 in c]
    ax.add_collection(PatchCollection(rects, facecolor=color, edgecolor="none", alpha=0.6))


def plot_certified_region(region: CertifiedRegion, grid: GridMargins, base: np.ndarray, path: Path,
                          targets: dict[str, tuple[float, float]] | None = None) -> Path:
    """The certified cells over the σ_min(U) map, with the bases and the paper's targets."""
    fig, ax = plt.subplots(figsize=(7, 6.5), constrained_layout=True)
    val = np.where(grid.reachable, grid.sigma_min_u, np.nan)
    im = ax.pcolormesh(grid.x, grid.y, val, shading="nearest", cmap="Greys", vmin=0, vmax=1.3)
    fig.colorbar(im, ax=ax, label="σ_min(U)")
    _cells(ax, region, "tab:green")
    _bases(ax, base)
    for name, xy in (targets or {}).items():
        ax.plot(*xy, "r*", ms=10)
        ax.annotate(name, xy, textcoords="offset points", xytext=(5, 5), color="r")
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(f"Certified region (green): area {region.area_m2:.4f} m², ε₁ = {region.eps_sin:g}, "
                 f"ε₂ = {region.eps_u:g}")
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def plot_redundancy(regions: dict[str, CertifiedRegion], rows: list[dict[str, Any]], base: np.ndarray,
                    path: Path) -> Path:
    """The certified cells of each arm set, and the singularity-free fractions as bars."""
    fig, axes = plt.subplots(1, 5, figsize=(20, 4.5), constrained_layout=True)
    for ax, (name, reg) in zip(axes[:4], regions.items(), strict=True):
        _cells(ax, reg, "tab:blue" if len(reg.arms) == 3 else "tab:orange")
        _bases(ax, base)
        ax.set_xlim(base[:, 0].min() - 0.02, base[:, 0].max() + 0.02)
        ax.set_ylim(base[:, 1].min() - 0.06, base[:, 1].max() + 0.05)
        ax.set_aspect("equal")
        ax.set_title(f"arms {name}: {reg.area_m2:.4f} m²")
    names = [r["arms"] for r in rows]
    x = np.arange(len(names))
    axes[4].bar(x - 0.2, [r["certified_fraction"] for r in rows], 0.4, label="certified")
    axes[4].bar(x + 0.2, [r["sampled_fraction"] for r in rows], 0.4, label="sampled")
    axes[4].set_xticks(x, names)
    axes[4].set_ylim(0, 1.05)
    axes[4].set_ylabel("singularity-free fraction of the reachable workspace")
    axes[4].legend(loc="lower right")
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path


def _scatter_map(points: np.ndarray, values: dict[str, np.ndarray], base: np.ndarray, label: str,
                 path: Path, title: str) -> Path:
    n = len(values)
    fig, axes = plt.subplots(1, n, figsize=(5 * n, 4.5), constrained_layout=True, squeeze=False)
    vmax = max(float(np.max(v)) for v in values.values())
    sc = None
    for ax, (name, v) in zip(axes[0], values.items(), strict=True):
        sc = ax.scatter(points[:, 0], points[:, 1], c=v, s=6, marker="s", vmin=0, vmax=vmax, cmap="plasma")
        _bases(ax, base)
        ax.set_aspect("equal")
        ax.set_title(f"{name}: min {np.min(v):.3g}")
    if sc is not None:
        fig.colorbar(sc, ax=axes[0].tolist(), label=label)
    fig.suptitle(title)
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path


def write_figures(figs: dict[str, Any], result: dict[str, Any], out: Path,
                  targets: Mapping[str, tuple[float, float]]) -> list[Path]:
    """All PNGs of the report into ``out``; ``targets`` ({name: (x, y)} [m]) are marked on the region."""
    base = np.asarray(result["robot"]["params"]["base_positions"])
    mode = tuple(result["robot"]["working_mode"])
    grid = figs["maps"][mode]
    paths = [plot_margin_maps(figs["maps"], base, out / "margins_modes.png"),
             plot_certified_region(figs["regions"]["1-2-3"], grid, base, out / "certified_region.png",
                                   targets),
             plot_redundancy(figs["regions"], figs["rows"], base, out / "redundancy.png"),
             _scatter_map(figs["force_points"], {f"arms {k}": v for k, v in figs["force"].items()}, base,
                          "largest force in every direction [N]", out / "force_map.png",
                          "Torque-feasible workspace (closed-form zonotope inradius)"),
             _scatter_map(figs["beta_points"], {"β_max": figs["beta_map"]}, base, "β_max [s/m]",
                          out / "beta_max.png", "Chattering limit of the sampled SMC loop")]
    return paths
