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
# # 03 — Tuning the sliding-mode controller by gradients through the closed loop
#
# The SMC (26) with tanh(β·) has six gains per design (Λ_x, Λ_y, K_x, K_y, β_x, β_y) and the
# deployed loop a seventh parameter, the velocity estimator's bandwidth f_c.  `redpar.tuning`
# differentiates the whole 1 kHz closed loop of `redpar.sim` (the encoder's smooth model — the
# angle plus uniform noise of one count, fixed per scenario —, one sample of delay, saturation,
# RK4 plant with smooth friction) with respect to their logarithms, and optimises a
# scenario-batch objective with Adam.  The held-out evaluation runs the exact loop: the rounding
# encoder at a random phase, stick–slip friction.
#
# This notebook runs a **small** problem (few scenarios, short horizons, a handful of steps) so
# that it executes in about a minute; `redpar tune` runs the full-size default.  Set
# `REDPAR_TUNING_BUDGET` to change the number of gradient steps.

# %%
import dataclasses
import os

import matplotlib.pyplot as plt
import numpy as np

import redpar  # noqa: I001

redpar.configure_xla()  # the closed loop's XLA:CPU options, before JAX starts (README)
from redpar import sim
from redpar.params import SMCGains
from redpar.tuning import (
    LossWeights,
    ScenarioSpec,
    TuneConfig,
    evaluate,
    make_objective,
    make_problem,
    pack,
    tune,
)
from redpar.tuning.baselines import beta_grid
from redpar.tuning.tuner import DEFAULT_TRAIN_CONFIG

BUDGET = int(os.environ.get("REDPAR_TUNING_BUDGET", "6"))
train_cfg = dataclasses.replace(DEFAULT_TRAIN_CONFIG, duration=0.3)  # the training model, shorter
eval_cfg = sim.SimConfig(duration=1.0, substeps=4, friction="stick_slip")
# a 0.1 s steady-state window: the last third of the short training horizon
problem = make_problem(ScenarioSpec(n_train=4, n_heldout=6, seed=0), space="full",
                       weights=LossWeights(sse_window_s=0.1), train_config=train_cfg, eval_config=eval_cfg)
d = problem.scenarios.draws
print("training targets [m]:\n", np.round(d["target"][:4], 4))
print("friction scale", np.round(d["friction_scale"], 2), "\nend-effector mass [kg]",
      np.round(d["end_effector_mass"], 3))

# %% [markdown]
# ## The objective and its gradient at the paper's gains
# Λ = 7.5, K = 8, β = 40 (`SMCGains.PAPER_BETA`), f_c = 100 Hz.  The loss terms are the batch
# means; the gradient is with respect to log(Λ_x, Λ_y, K_x, K_y, β_x, β_y, f_c).

# %%
value, value_and_grad = make_objective(problem)
theta0 = np.asarray(pack(problem.space, problem.reference, problem.reference_cutoff_hz))
loss0, grad0, info0 = value_and_grad(theta0)
print(f"loss {loss0:.4f}")
for k, v in info0["components"].items():
    print(f"  {k:<7} {v:.4g}")
for name, g in zip(problem.space.names, grad0, strict=True):
    print(f"  d loss / d {name:<14} {g:+.4f}")

# %% [markdown]
# The training loss is smooth in the gains: along −∇L its own slope, by central differences at
# steps 1e-3 and 1e-2 in θ, is the gradient's (a ratio of 1).

# %%
d_unit = -grad0 / np.linalg.norm(grad0)
for h in (1e-3, 1e-2):
    slope = (value(theta0 + h * d_unit)[0] - value(theta0 - h * d_unit)[0]) / (2 * h)
    print(f"step {h:g}: slope / (∇L·d) = {slope / (grad0 @ d_unit):.4f}")

# %% [markdown]
# ## Gradient descent (Adam, step rejection, early stopping)

# %%
result = tune(problem, TuneConfig(budget=BUDGET, progress=False))
hist = result.run.history
plt.figure(figsize=(5, 3))
plt.plot([h["step"] for h in hist], [h["loss"] for h in hist], "o-")
plt.xlabel("step")
plt.ylabel("training loss")
plt.yscale("log")
plt.grid(True, which="both", alpha=0.3)
plt.title("gradient tuning")
plt.show()
g = result.gains
print("tuned Λ", np.round(g.lam, 3), "K", np.round(g.k, 3), "β", np.round(g.beta, 2),
      f"f_c {result.cutoff_hz:.1f} Hz; rejected steps: {len(result.run.events)}")

# %% [markdown]
# ## Held-out scenarios on the stick–slip plant
# The same loss formula, evaluated on scenarios the tuner never saw, with the faithful
# stick–slip friction instead of the smooth one used for gradients.

# %%
paper = evaluate(problem, problem.reference, problem.reference_cutoff_hz)
tuned = evaluate(problem, result.gains, result.cutoff_hz)
for key in ("loss", "steady_state_error_m", "friction_band_m", "torque_variation_nm_per_s", "max_torque_ratio",
            "chattering_margin_min", "chattering_ok"):
    print(f"{key:<28} paper {paper.summary[key]!s:<24.10} tuned {tuned.summary[key]!s:.10}")

i = int(np.argmax(paper.sse_m))
fig, ax = plt.subplots(figsize=(6, 3))
for name, ev in (("paper", paper), ("tuned", tuned)):
    tr = ev.trajectory
    err = np.linalg.norm(np.asarray(tr.q[i]) - ev.targets[i], axis=-1)
    t = np.arange(err.shape[0]) * eval_cfg.dt
    ax.semilogy(t, np.maximum(err, 1e-7) * 1e3, label=name)
ax.set_xlabel("t [s]")
ax.set_ylabel("‖q − q_d‖ [mm]")
ax.legend()
ax.grid(True, which="both", alpha=0.3)
plt.show()

# %% [markdown]
# ## A grid over β (the black-box way of choosing the slope)
# Paper Λ and K, one shared β; the same training objective.  Past the sampled-loop limit
# (the envelope's exact β_max over the penalty points, `redpar.envelope.beta_limit`) the β penalty
# and the chattering term rise.

# %%
grid = beta_grid(problem, betas=np.geomspace(8.0, 80.0, 5))
plt.figure(figsize=(5, 3))
plt.semilogx(grid.betas, grid.losses, "o-")
from redpar import envelope

beta_lim = envelope.beta_limit(problem.model, SMCGains.paper(), problem.penalty_points, sample_period=1e-3,
                               velocity_cutoff_hz=problem.reference_cutoff_hz).beta_max[0]
plt.axvline(beta_lim, color="k", ls="--", label="β_max (the envelope's limit)")
plt.xlabel("β [s/m]")
plt.ylabel("training loss")
plt.legend()
plt.grid(True, which="both", alpha=0.3)
plt.show()
print(f"best β on the grid {grid.best_beta:.1f} s/m, loss {grid.best_loss:.4f}; paper β = {SMCGains.PAPER_BETA}")
