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
# # 06 — Tasks and trajectories: define, sample, check, simulate
#
# A *task* says where and how the robot moves (docs/tasks.md): set points visited in order with minimum-jerk
# moves and dwells, a periodic path, or a sampled CSV trajectory, with the region it must stay in and its path
# and goal tolerances.  This notebook defines a small point-to-point task in code (the same table a task file
# holds), samples it at the loop's 1 kHz, checks it the way `redpar task check` and `redpar export` do, and
# simulates the SMC following it with the paper's gains and with a stiffer set — the law's q̇_d, q̈_d terms
# from the reference, on the default plant (stick–slip friction, quantised encoders and DAC).  The tracking
# figures per segment and per stop are computed by the function `redpar deploy` and `redpar log` use.
# Deterministic: no random draws, about 3 s of simulated time.

# %%
import matplotlib.pyplot as plt
import numpy as np

import redpar  # noqa: I001

redpar.configure_xla()  # the closed loop's XLA:CPU options, before JAX starts (README)
from redpar import control, sim
from redpar.deploy.tracking import task_tracking
from redpar.params import RobotParams, SMCGains
from redpar.task import check_task, parse_task, sample

robot = RobotParams.paper()
task = parse_task({"task": {
    "name": "three points",
    "goal_tolerance_m": 0.001,
    "targets": [
        {"at": [0.205, 0.118], "dwell_s": 0.2},
        {"at": [0.245, 0.118], "move_s": 0.8, "dwell_s": 0.6},
        {"at": [0.225, 0.150], "move_s": 0.8, "dwell_s": 0.6},
    ],
}}, "notebook")
ref = sample(task, 1e-3)
print(task.description)
print(f"{len(ref)} samples over {ref.duration_s:g} s; segments:",
      ", ".join(f"{s.kind} [{ref.t[s.start_index]:.2f}, {ref.t[s.stop_index - 1]:.2f}] s" for s in ref.segments))

# %% [markdown]
# ## The check
#
# Every sample inside the certified singularity-free region with the task's margin, the speed and
# acceleration within the task's limits, and the feed-forward torque (minimum-norm inverse dynamics of the
# model) within its fraction of the torque limit.  `check_task` refuses (an `InvalidInputError` naming the
# first offending sample) a task that fails; with `refuse=False` it lists the violations instead.

# %%
report = check_task(task, robot, reference=ref)
print(f"extent {np.round(report.extent_m, 4)} m; peak speed {report.speed.value:.3f} m/s at "
      f"t = {report.speed.time_s:.3f} s; peak accel {report.accel.value:.3f} m/s²")
print(f"peak feed-forward torque {np.round(report.torque_nm, 4)} N·m "
      f"({report.torque_fraction.value:.3f} of the limit); violations: {list(report.violations)}")

# %% [markdown]
# ## Following it in simulation: the paper's gains and a stiffer set
#
# `redpar.sim.simulate` with the task's reference (one row per tick: T = the reference's length); the scenario
# starts at rest at the task's start.

# %%
cfg = sim.SimConfig(duration=len(ref) * 1e-3, friction="stick_slip")
assert cfg.steps == len(ref)
scenario = sim.Scenario.make(ref.q[-1], ref.q[0])
gains = {"paper (Λ = 7.5, K = 8, β = 40)": SMCGains.paper(),
         "stiffer (Λ = 15, K = 10, β = 40)": SMCGains(lam=[15.0, 15.0], k=[10.0, 10.0], beta=[40.0, 40.0])}
runs = {}
for label, g in gains.items():
    traj = sim.simulate(control.smc_controller(robot, g), scenario, cfg, reference=sim.Reference.of(ref))
    q = np.asarray(traj.q)
    t = ref.t
    runs[label] = (q, task_tracking(t, q[:, 0], q[:, 1], ref.q[:, 0], ref.q[:, 1], np.arange(len(ref)),
                                    task, ref))
for label, (_, tr) in runs.items():
    s = tr["tracking"]
    print(f"{label}: rms {s['rms_m'] * 1e3:.3f} mm, max {s['max_m'] * 1e3:.3f} mm; per segment "
          + ", ".join(f"{g['kind']} {g['rms_m'] * 1e3:.3f}" for g in s["segments"]) + " mm rms")
    print("   stops: " + ", ".join(f"{st['target_m']} → {st['steady_state_error_m'] * 1e3:.3f} mm "
                                   f"({'within' if st['within_goal_tolerance'] else 'outside'} tolerance)"
                                   for st in tr["stops"]))

# %%
fig, ax = plt.subplots(1, 2, figsize=(12, 4.8))
ax[0].plot(ref.q[:, 0], ref.q[:, 1], "k--", lw=1, label="reference")
for i, (label, (q, _)) in enumerate(runs.items()):
    ax[0].plot(q[:, 0], q[:, 1], color=f"C{i}", lw=1.2, label=label)
    err = 1e3 * np.hypot(*(q - ref.q).T)
    ax[1].semilogy(ref.t, np.maximum(err, 1e-4), color=f"C{i}", lw=0.9, label=label)
stops = np.asarray([s.target_m for s in ref.stops])
ax[0].plot(stops[:, 0], stops[:, 1], "ks", mfc="none", label="stops")
ax[0].set(xlabel="x [m]", ylabel="y [m]", title="path followed over the reference")
ax[0].set_aspect("equal", adjustable="datalim")
ax[0].legend(fontsize=8)
ax[1].set(xlabel="t [s]", ylabel="‖q − q_d‖ [mm]", title="tracking error along the task")
ax[1].legend(fontsize=8)
fig.tight_layout()
plt.show()
