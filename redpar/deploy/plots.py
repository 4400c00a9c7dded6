"""Plots of a deploy log (PNG, matplotlib Agg): timing and tracking."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .safety import SHUTDOWN  # noqa: E402

__all__ = ["plot_timing", "plot_tracking"]


def _ticks(log: Mapping[str, Any]) -> np.ndarray:
    return (np.asarray(log["flags"]).astype(np.int64) & SHUTDOWN) == 0


def plot_timing(log: Mapping[str, Any], path: str | Path) -> Path:
    """Lateness and compute time per tick, and their histograms (µs)."""
    m = _ticks(log)
    t = np.asarray(log["t_s"])[m]
    fig, ax = plt.subplots(2, 2, figsize=(11, 6))
    for j, (name, label) in enumerate(
        (
            ("lateness_us", "lateness (wake − deadline)"),
            ("compute_us", "controller tick (counts → DAC codes)"),
        )
    ):
        v = np.asarray(log[name])[m]
        ax[j, 0].plot(t, v, ".", ms=1.5)
        ax[j, 0].set_xlabel("t [s]")
        ax[j, 0].set_ylabel(f"{label} [µs]", fontsize=8)
        if v.size:
            p = np.percentile(v, [50, 99, 99.9])
            ax[j, 1].hist(v, bins=200, log=True)
            for q, ls in zip(p, ("-", "--", ":"), strict=True):
                ax[j, 1].axvline(q, color="k", ls=ls, lw=0.8)
            ax[j, 1].set_title(
                f"p50 {p[0]:.1f}, p99 {p[1]:.1f}, p99.9 {p[2]:.1f}, max {v.max():.1f} µs", fontsize=9
            )
        ax[j, 1].set_xlabel(f"{name}")
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_tracking(log: Mapping[str, Any], target: Sequence[float], path: str | Path) -> Path:
    """End point x(t), y(t) against the target, the path in the plane, and the joint torques."""
    m = _ticks(log)
    t = np.asarray(log["t_s"])[m]
    x = np.asarray(log["x"])[m]
    y = np.asarray(log["y"])[m]
    fig, ax = plt.subplots(1, 3, figsize=(13, 4))
    ax[0].plot(t, x, label="x")
    ax[0].plot(t, y, label="y")
    ax[0].axhline(target[0], color="C0", ls="--", lw=0.8)
    ax[0].axhline(target[1], color="C1", ls="--", lw=0.8)
    ax[0].set_xlabel("t [s]")
    ax[0].set_ylabel("end point [m]")
    ax[0].legend()
    ax[1].plot(x, y)
    ax[1].plot([target[0]], [target[1]], "k*", ms=10)
    ax[1].set_aspect("equal", adjustable="datalim")
    ax[1].set_xlabel("x [m]")
    ax[1].set_ylabel("y [m]")
    for i in (1, 2, 3):
        ax[2].plot(t, np.asarray(log[f"tau{i}"])[m], lw=0.8, label=f"τ{i}")
    ax[2].set_xlabel("t [s]")
    ax[2].set_ylabel("torque written [N·m]")
    ax[2].legend()
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
