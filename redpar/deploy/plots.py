"""Plots of a deploy (or excite) log, PNG: timing and tracking (and several runs of one task compared).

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

__all__ = ["plot_task_comparison", "plot_timing", "plot_tracking"]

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
                  robot: RobotParams | None = None, tracking: Mapping[str, Any] | None = None) -> Path:
    """The run against its reference, from the log's columns: x(t), y(t) over the reference x_d(t), y_d(t)
    (a set point: the target); the path followed over the reference in the plane (with the mechanism at the
    end of the run, from the measured joint angles, when ``robot`` is given, and the task's stops); the
    tracking error ‖q̂ − q_d‖ along the run (with the task's path tolerance and its segments when
    ``tracking`` — :func:`redpar.deploy.tracking.log_tracking` of the log — is given); and the joint torques
    written."""
    m = _ticks(log)
    t = np.asarray(log["t_s"])[m]
    x, y = np.asarray(log["x"])[m], np.asarray(log["y"])[m]
    xd, yd = np.asarray(log["x_d"])[m], np.asarray(log["y_d"])[m]
    moving = bool(xd.size > 1 and (np.any(xd != xd[0]) or np.any(yd != yd[0])))
    err_mm = 1e3 * np.hypot(x - xd, y - yd)
    fig, ax = subplots(2, 2, figsize=(13, 9.6))
    a = ax[0, 0]
    a.plot(t, x, color="C0", label="x (estimate)")
    a.plot(t, y, color="C1", label="y (estimate)")
    if moving:
        a.plot(t, xd, color="k", ls="--", lw=0.8, zorder=3, label="x_d, y_d (reference)")
        a.plot(t, yd, color="k", ls="--", lw=0.8, zorder=3)
    else:
        a.axhline(target[0], color="C0", ls="--", lw=0.8, label=f"target x = {target[0]:.3g} m")
        a.axhline(target[1], color="C1", ls="--", lw=0.8, label=f"target y = {target[1]:.3g} m")
    a.set_xlabel("t [s]")
    a.set_ylabel("end point [m]")
    a.set_title("end point against time", fontsize=10)
    legend_outside(a, "below", ncols=2)
    a = ax[0, 1]
    a.plot(x, y, color="C2", lw=1.6, label="path followed (estimate)")
    if moving:
        a.plot(xd, yd, color="k", ls="--", lw=0.8, zorder=3, label="reference")
    if not moving:
        a.plot([target[0]], [target[1]], "k*", ms=10, label="target")
    stops = [st["target_m"] for st in (tracking or {}).get("stops", []) if st.get("target_m") is not None]
    if stops:
        sx, sy = np.asarray(stops, float).T
        a.plot(sx, sy, "ks", mfc="none", ms=7, label="stops")
    if robot is not None and x.size:
        theta = [float(np.asarray(log[f"theta{i}"])[m][-1]) for i in (1, 2, 3)]
        draw_mechanism(a, robot, (float(x[-1]), float(y[-1])), theta=theta,
                       label="mechanism at the end (measured θ)")
    if moving:  # the task's extent, not the whole mechanism: the path is what the panel shows
        lo = np.minimum(np.min(xd), np.min(x)), np.minimum(np.min(yd), np.min(y))
        hi = np.maximum(np.max(xd), np.max(x)), np.maximum(np.max(yd), np.max(y))
        pad = 0.15 * max(hi[0] - lo[0], hi[1] - lo[1], 0.01)
        a.set_xlim(lo[0] - pad, hi[0] + pad)
        a.set_ylim(lo[1] - pad, hi[1] + pad)
        a.set_aspect("equal", adjustable="box")
    else:
        a.set_aspect("equal", adjustable="datalim")
    a.set_xlabel("x [m]")
    a.set_ylabel("y [m]")
    a.set_title("path in the plane" + (" over the reference" if moving else ""), fontsize=10)
    legend_outside(a, "below", ncols=2)
    a = ax[1, 0]
    a.plot(t, err_mm, color="C3", lw=0.9, label="‖q̂ − q_d‖")
    tr = (tracking or {}).get("tracking")
    if tr:
        a.axhline(1e3 * tr["path_tolerance_m"], color="k", ls="--", lw=0.8,
                  label=f"path tolerance {1e3 * tr['path_tolerance_m']:g} mm")
        for i, seg in enumerate(tr["segments"]):
            if i % 2:
                a.axvspan(seg["start_s"], seg["end_s"], color="0.92", zorder=0)
        a.set_title(f"tracking error: rms {_mm(tr['rms_m'])}, max {_mm(tr['max_m'])} over "
                    f"{len(tr['segments'])} segments (shaded: every other one)", fontsize=10)
    else:
        a.set_title("tracking error", fontsize=10)
    if err_mm.size and np.all(np.isfinite(err_mm)) and np.max(err_mm) > 0:
        a.set_yscale("log")
    a.set_xlabel("t [s]")
    a.set_ylabel("‖q̂ − q_d‖ [mm]")
    legend_outside(a, "below", ncols=2)
    a = ax[1, 1]
    for i in (1, 2, 3):
        a.plot(t, np.asarray(log[f"tau{i}"])[m], lw=0.8, label=f"τ{i}")
    a.set_xlabel("t [s]")
    a.set_ylabel("torque written [N·m]")
    a.set_title("joint torques written", fontsize=10)
    legend_outside(a, "below", ncols=3)
    fig.suptitle("deploy run: tracking of the reference" if moving
                 else f"deploy run: tracking of the target {point_text(target)} m")
    return save_figure(fig, path)


def _mm(v: float | None) -> str:
    return "n/a" if v is None else f"{v * 1e3:.3g} mm"


def plot_task_comparison(runs: Mapping[str, Mapping[str, Any]], path: str | Path, title: str = "") -> Path:
    """Runs of one task side by side, from their logs (``runs``: label → :func:`redpar.deploy.log.read_log`
    of each run, e.g. the paper's gains and tuned ones): the paths followed over the reference (the first
    run's ``x_d, y_d``) in the plane, and each run's tracking error ‖q̂ − q_d‖ [mm] against time."""
    fig, ax = subplots(1, 2, figsize=(13, 5.4))
    a, b = ax[0], ax[1]
    first = True
    for i, (label, log) in enumerate(runs.items()):
        m = _ticks(log)
        t = np.asarray(log["t_s"])[m]
        x, y = np.asarray(log["x"])[m], np.asarray(log["y"])[m]
        xd, yd = np.asarray(log["x_d"])[m], np.asarray(log["y_d"])[m]
        if first:
            a.plot(xd, yd, color="k", ls="--", lw=0.9, zorder=3, label="reference")
            first = False
        a.plot(x, y, color=f"C{i}", lw=1.4, label=f"{label} (estimate)")
        err = 1e3 * np.hypot(x - xd, y - yd)
        rms = float(np.sqrt(np.mean(err * err))) if err.size else float("nan")
        peak = float(np.max(err, initial=0.0))
        b.plot(t, err, color=f"C{i}", lw=0.9, label=f"{label}: rms {rms:.3g} mm, max {peak:.3g} mm")
    a.set_aspect("equal", adjustable="datalim")
    a.set_xlabel("x [m]")
    a.set_ylabel("y [m]")
    a.set_title("paths followed over the reference", fontsize=10)
    legend_outside(a, "below", ncols=2)
    b.set_yscale("log")
    b.set_xlabel("t [s]")
    b.set_ylabel("‖q̂ − q_d‖ [mm]")
    b.set_title("tracking error along the task", fontsize=10)
    legend_outside(b, "below", ncols=1)
    fig.suptitle(title or "one task, several controllers")
    return save_figure(fig, path)
