# ---
# jupyter:
#   jupytext:
#     formats: ipynb,py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # 05 — Identification: excite, log, identify
#
# The friction, rotor inertia and payload of `redpar/params.py` are assumptions; `redpar.identify` measures them
# from the robot's own data.  This notebook runs the loop on the **simulated** board, whose true plant differs
# from the nominal one (per-joint friction, rotor inertia 1.3× nominal, a 0.2 kg payload), on a short record:
# one period (5 s) of an optimised excitation to identify from and another (seed 1) to validate on.  The command
# line does the same with `redpar excite` and `redpar identify` (docs/identification.md); the acceptance figures
# of the 20 s excitation are `python -m benchmarks identify`.

# %%
import os
import tempfile
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

import redpar
from redpar.deploy import VirtualClock, read_log
from redpar.identify import regressor as reg
from redpar.identify.excitation import Excitation, ExcitationSpec
from redpar.identify.pipeline import Prior, excite, identify

base = os.environ.get("REDPAR_NOTEBOOK_OUT")
out = Path(base) if base else Path(tempfile.mkdtemp(prefix="redpar-nb05-"))
prior = Prior(redpar.RobotParams.paper(), redpar.DriveParams(), redpar.FrictionParams())
truth = Prior(redpar.RobotParams.paper().replace(end_effector_mass=0.2), redpar.DriveParams(rotor_inertia=1.3e-6),
              redpar.FrictionParams(viscous=(0.006, 0.012, 0.009), coulomb=(0.03, 0.05, 0.08)))

# %% [markdown]
# ## The excitation
# A periodic Fourier series in task space about the base centroid, at rest at both ends, designed for the
# smallest condition number of the regressor of the estimated parameters within the region, speed and torque
# limits.  It runs through the deploy runner (the loop, its guards, the log) with a PD + feedforward tracker,
# on a virtual clock so that 5 s of robot time take less.

# %%
runs = {}
for name, seed in (("fit", 0), ("val", 1)):
    summary = excite(prior, out / name, ExcitationSpec(duration_s=5.0, seed=seed), clock=VirtualClock(),
                     plots=False, truth=truth)
    runs[name] = out / name
    m = summary["excitation"]["excitation"]["metrics"]
    print(f"{name}: {summary['ticks']} ticks, stop {summary['stop_reason']}; condition number "
          f"{m['condition_number']:.3g}, max speed {m['max_speed_m_s']:.3f} m/s, max tracking error "
          f"{summary['excitation']['max_tracking_error_m'] * 1e3:.2f} mm")
exc = Excitation.from_dict(summary["excitation"]["excitation"])

log = read_log(runs["fit"])
fig, ax = plt.subplots(1, 2, figsize=(10, 4))
ax[0].plot(log["x"], log["y"], lw=0.8)
ax[0].plot(*exc.centre, "k+", ms=12)
ax[0].set_aspect("equal")
ax[0].set_xlabel("x [m]")
ax[0].set_ylabel("y [m]")
ax[0].set_title("measured end point (fit run)")
for i in (1, 2, 3):
    ax[1].plot(log["t_s"], log[f"tau{i}"], lw=0.6, label=f"τ{i}")
ax[1].set_xlabel("t [s]")
ax[1].set_ylabel("written torque [N·m]")
ax[1].legend()
fig.tight_layout()

# %% [markdown]
# ## Identification
# Zero-phase Butterworth at 8 Hz, central differences, the Coulomb columns filtered like the torques, samples
# near a slow joint left out (the stiction rule), weighted least squares and the constrained (cvxpy) problem.
# On this short record the estimates are rougher than on the 20 s acceptance run.

# %%
res = identify([runs["fit"]], prior, validate=[runs["val"]])
tpi = truth.pi
print(f"fitted {res.samples.fit.sum()} of {res.samples.t.size} samples; condition number "
      f"{res.wls.condition_number:.3g}; {res.timings_s['total']:.2f} s")
for name, v, s in zip(res.chosen.names, res.chosen.values, res.chosen.sigma, strict=True):
    t = tpi[reg.param_index(name)]
    print(f"  {name:<24} {v:.5g} ± {s:.2g}   truth {t:.5g}   ({100 * (v / t - 1):+.1f} %)")
print("base parameters:", res.base.rank, "of", reg.N_PARAMS, "; no effect:", ", ".join(res.base.unidentifiable))

# %%
v = res.validation
fig, ax = plt.subplots(2, 1, figsize=(10, 5), sharex=True)
t_val = res.validation_samples.t[res.validation_samples.fit]
for a in range(2):
    ax[a].plot(t_val, v["measured"][:, a], ".", ms=1.5, color="0.4", label="measured Jᵀτ")
    ax[a].plot(t_val, v["predicted"][:, a], ".", ms=1.0, color="C3", label="identified model")
    ax[a].set_ylabel(f"F{'xy'[a]} [N]")
ax[0].set_title(f"validation (seed 1): R² = {v['r2']:.4f}, prior model R² = {v['prior_r2']:.4f}")
ax[0].legend(markerscale=6)
ax[1].set_xlabel("t [s]")
fig.tight_layout()
assert np.isfinite(v["r2"])
