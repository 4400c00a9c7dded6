"""Plots of a deploy (or excite) log, PNG: timing and tracking.

Both take the log as :func:`redpar.deploy.log.read_log` returns it (only its columns are read), so they draw
a finished run's figures from its folder alone; both write with :func:`redpar._plotting.save_figure`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .._plotting import draw_mechanism, legend_outside, point_text, save_figure, subplots
from .safety import SHUTDOWN

if TYPE_CHECKING:  # pragma: no cover - annotations only: a log's figures need no JAX to be imported
    from ..params import RobotParams

__all__ = ["plot_timing", "plot_tracking"]

#: The timing panels: (column, what it measures).
_TIMING = (("lateness_us", "lateness (wake − deadline)"),
           ("compute_us", "controller tick (counts → DAC codes)"))
#: Percentile lines of the histograms: (percentile, line style).
_PERCENTILES = ((50.0, "-"), (99.0, "--"), (99.9, ":"))


def _ticks(log: Mapping[str, Any]) -> np.ndarray:
    return (np.asarray(log["flags"]).astype(np.int64) & SHUTDOWN) == 0


def plot_timing(log: Mapping[str, Any], path: str | Path) -> Path:
    """Lateness and compute time per tick [µs] (left) and their histograms with p50, p99, p99.9 (right)."""
    m = _ticks(log)
    t = np.asarray(log["t_s"])[m]
    fig, ax = subplots(2, 2, figsize=(12, 6.4))
    for j, (name, label) in enumerate(_TIMING):
        v = np.asarray(log[name])[m]
        ax[j, 0].plot(t, v, ".", ms=1.5, label=f"{label}, per tick")
        ax[j, 0].set_xlabel("t [s]")
        ax[j, 0].set_ylabel(f"{name.removesuffix('_us')} [µs]")
        ax[j, 0].set_title(f"{label}: {v.size} ticks", fontsize=10)
        ax[j, 1].set_xlabel(f"{name.removesuffix('_us')} [µs]")
        ax[j, 1].set_ylabel("ticks [count, log scale]")
        if v.size:
            p = np.percentile(v, [q for q, _ in _PERCENTILES])
            ax[j, 1].hist(v, bins=200, log=True, color="0.5", label="ticks")
            for (q, ls), x in zip(_PERCENTILES, p, strict=True):
                ax[j, 1].axvline(x, color="k", ls=ls, lw=0.8, label=f"p{q:g} = {x:.1f} µs")
            ax[j, 1].legend(fontsize=8)
            ax[j, 1].set_title(f"distribution (max {v.max():.1f} µs)", fontsize=10)
        else:
            ax[j, 1].set_title("distribution: no ticks", fontsize=10)
    fig.suptitle("deploy loop timing (1 kHz)")
    return save_figure(fig, path)


def plot_tracking(log: Mapping[str, Any], target: Sequence[float], path: str | Path,
                  robot: RobotParams | None = None) -> Path:
    """End point x(t), y(t) against the target, the path in the plane (with the mechanism at the end of the
    run, from the measured joint angles, when ``robot`` is given), and the joint torques written."""
    m = _ticks(log)
    t = np.asarray(log["t_s"])[m]
    x = np.asarray(log["x"])[m]
    y = np.asarray(log["y"])[m]
    fig, ax = subplots(1, 3, figsize=(15, 5.4))
    ax[0].plot(t, x, color="C0", label="x")
    ax[0].plot(t, y, color="C1", label="y")
    ax[0].axhline(target[0], color="C0", ls="--", lw=0.8, label=f"target x = {target[0]:.3g} m")
    ax[0].axhline(target[1], color="C1", ls="--", lw=0.8, label=f"target y = {target[1]:.3g} m")
    ax[0].set_xlabel("t [s]")
    ax[0].set_ylabel("end point [m]")
    ax[0].set_title("end point against time", fontsize=10)
    legend_outside(ax[0], "below", ncols=2)
    ax[1].plot(x, y, color="C2", label="end-point path")
    ax[1].plot([target[0]], [target[1]], "k*", ms=10, label="target")
    if robot is not None and x.size:
        theta = [float(np.asarray(log[f"theta{i}"])[m][-1]) for i in (1, 2, 3)]
        draw_mechanism(ax[1], robot, (float(x[-1]), float(y[-1])), theta=theta,
                       label="mechanism at the end (measured θ)")
    ax[1].set_aspect("equal", adjustable="datalim")
    ax[1].set_xlabel("x [m]")
    ax[1].set_ylabel("y [m]")
    ax[1].set_title("path in the plane", fontsize=10)
    legend_outside(ax[1], "below", ncols=2)
    for i in (1, 2, 3):
        ax[2].plot(t, np.asarray(log[f"tau{i}"])[m], lw=0.8, label=f"τ{i}")
    ax[2].set_xlabel("t [s]")
    ax[2].set_ylabel("torque written [N·m]")
    ax[2].set_title("joint torques written", fontsize=10)
    legend_outside(ax[2], "below", ncols=3)
    fig.suptitle(f"deploy run: tracking of the target {point_text(target)} m")
    return save_figure(fig, path)
