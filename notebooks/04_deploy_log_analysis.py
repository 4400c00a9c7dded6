# ---
# jupyter:
#   jupytext:
#     formats: ipynb,py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#       format_version: '1.3'
#       jupytext_version: 1.19.8
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # 04 — Deploy log analysis: timing and tracking
#
# Reads a log written by `redpar deploy` (a directory with `log.json`, `log.bin`, `summary.json`) and plots the
# loop's timing (lateness = wake − deadline, compute = the controller tick, counts → DAC codes) and the tracking
# (end point against the target, the sliding variable, the torques written).  Every gain comes from the artifact
# the log carries in its header (`redpar log DIR` prints the same summary on the command line).
#
# Set the environment variable `REDPAR_DEPLOY_LOG` to a run directory (for example one from the lab PC) to analyse
# it — for a log written before logs carried their artifact (log version 1), set `REDPAR_DEPLOY_ARTIFACT` to the
# artifact it ran; otherwise the notebook makes a short run of its own: the exported SMC (paper gains, β = 40) on
# the simulated board, **in real time** for 1.5 s, from the base centroid to the paper's target (0.3, 0.1) m.  On a
# shared machine the timing figures vary from run to run; the tracking does not depend on them much.

# %%
import json
import os
import tempfile
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

import redpar
from redpar.deploy import (
    FLAG_NAMES,
    SHUTDOWN,
    LoopConfig,
    SafetyLimits,
    SimBoard,
    build_artifact,
    conservative_disc,
    deploy,
    logview,
)

log_dir = os.environ.get("REDPAR_DEPLOY_LOG")
if log_dir is None:
    robot = redpar.RobotParams.paper()
    # timing limits relaxed for a shared notebook machine, to the edge of the artifact's safe envelope (the
    # lab PC keeps the defaults: 50 ms, 3 ms); the singularity guard at the region's certified margin
    limits = SafetyLimits(torque_nm=(2.0, 2.0, 2.0), watchdog_s=0.2, stale_after_s=0.2, max_stale_reads=50,
                          min_sin_alpha=0.3)
    art = build_artifact(robot, region=conservative_disc(robot, 0.3, 0.3, n_radii=60, n_angles=72),
                         limits=limits)
    base = os.environ.get("REDPAR_NOTEBOOK_OUT")
    log_dir = Path(base) / "deploy_run" if base else Path(tempfile.mkdtemp(prefix="redpar-nb04-"))
    deploy(art, SimBoard(), LoopConfig(duration_s=1.5, handle_signals=False), out_dir=log_dir, plots=False)
log_dir = Path(log_dir)
run = logview.load(log_dir, os.environ.get("REDPAR_DEPLOY_ARTIFACT"))
log = run.data
overview = logview.summarize(run)
gains = overview["gains"]
if gains is None:
    raise RuntimeError(f"{log_dir}: the log does not carry its artifact (a version-1 log); set "
                       "REDPAR_DEPLOY_ARTIFACT to the artifact it ran")
summary = json.loads((log_dir / "summary.json").read_text()) if (log_dir / "summary.json").exists() else {}
print(logview.format_summary(overview))
print("summary.json:", {k: summary.get(k) for k in ("ticks", "overruns", "missed_deadlines", "stop_reason",
                                                    "final_error_m")})

# %% [markdown]
# ## Timing
# Ticks only (the last record, flagged `SHUTDOWN`, is the zero-torque write at the end of the run).

# %%
ticks = (log["flags"].astype(np.int64) & SHUTDOWN) == 0
t = log["t_s"][ticks]
lat = log["lateness_us"][ticks]
comp = log["compute_us"][ticks]
cyc = log["cycle_us"][ticks]
for name, v in (("lateness", lat), ("compute", comp), ("cycle", cyc)):
    p = np.percentile(v, [50, 99, 99.9])
    print(f"{name:9s} p50 {p[0]:8.1f}  p99 {p[1]:8.1f}  p99.9 {p[2]:8.1f}  max {v.max():8.1f} µs")
dl = np.rint(log["deadline_s"][ticks] / log["meta"]["sample_period_s"]).astype(int)
print(f"deadline grid: {len(dl)} ticks over {dl[-1] + 1} periods, {np.sum(np.diff(dl) > 1)} gaps (overruns)")

fig, ax = plt.subplots(1, 3, figsize=(14, 3.5))
ax[0].plot(t, lat, ".", ms=1.5, label="lateness")
ax[0].plot(t, cyc, ".", ms=1.5, label="cycle (wake → write)")
ax[0].set_yscale("log")
ax[0].set_xlabel("t [s]")
ax[0].set_ylabel("µs")
ax[0].legend()
ax[1].hist(lat, bins=100, log=True)
ax[1].set_xlabel("lateness [µs]")
ax[2].hist(comp, bins=100, log=True)
ax[2].set_xlabel("controller tick (counts → DAC codes) [µs]")
fig.tight_layout()

# %% [markdown]
# ## Tracking
# The SMC's error e = q − q_d, the sliding variable s = Λe + ė (the phase portrait should run along ė = −Λe, with
# each axis's Λ from the log's artifact), and the torques written (quantised by the 14-bit DAC, clipped at the
# limits).

# %%
target = np.asarray(overview["target_m"])
x, y = log["x"][ticks], log["y"][ticks]
vx, vy = log["vx"][ticks], log["vy"][ticks]
err = np.hypot(x - target[0], y - target[1])
print(f"error: start {err[0] * 1e3:.1f} mm, end {err[-1] * 1e3:.3f} mm; "
      f"time to 1 mm: {t[np.argmax(err < 1e-3)] if np.any(err < 1e-3) else float('nan'):.3f} s")
fig, ax = plt.subplots(1, 4, figsize=(16, 3.5))
ax[0].plot(t, x - target[0], label="e_x")
ax[0].plot(t, y - target[1], label="e_y")
ax[0].set_xlabel("t [s]")
ax[0].set_ylabel("error [m]")
ax[0].legend()
ax[1].plot(x, y)
ax[1].plot(*target, "k*", ms=10)
ax[1].set_aspect("equal", adjustable="datalim")
ax[1].set_xlabel("x [m]")
ax[1].set_ylabel("y [m]")
lam_x, lam_y = gains["lam"]
print(f"gains of the log's artifact: Λ = {gains['lam']} 1/s, K = {gains['k']} N, β = {gains['beta']} s/m")
ax[2].plot(x - target[0], vx, label="x")
ax[2].plot(y - target[1], vy, label="y")
for lam, e, style, axis in ((lam_x, x - target[0], "C0--", "x"), (lam_y, y - target[1], "C1:", "y")):
    ee = np.linspace(min(e), max(e), 10)
    ax[2].plot(ee, -lam * ee, style, lw=0.9, label=f"ė_{axis} = −{lam:g} e_{axis}")
ax[2].set_xlabel("e [m]")
ax[2].set_ylabel("ė [m/s]")
ax[2].legend()
for i in (1, 2, 3):
    ax[3].plot(t, log[f"tau{i}"][ticks], lw=0.7, label=f"τ{i}")
ax[3].set_xlabel("t [s]")
ax[3].set_ylabel("torque written [N·m]")
ax[3].legend()
fig.tight_layout()

# %% [markdown]
# ## Safety flags
# How many ticks carried each flag (saturation is counted, not a trip), and the run's safety events.

# %%
flags = log["flags"].astype(np.int64)
for bit, name in FLAG_NAMES.items():
    n = int(np.sum((flags & bit) != 0))
    if n:
        print(f"{name:16s} {n:6d} ticks")
print("events:", summary.get("safety_events") or "none")
print("final record:", {k: float(log[k][-1]) for k in ("code1", "code2", "code3", "tau1", "tau2", "tau3")})
