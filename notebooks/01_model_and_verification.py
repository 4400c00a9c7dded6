# ---
# jupyter:
#   jupytext:
#     text_representation:
#       extension: .py
#       format_name: percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # 01 — The model and its verification
#
# The 3-RR redundantly actuated planar robot of the paper (docs/model.md), its singularity margins, the
# **certified** singularity-free region, what the third arm buys (redundancy vs two-arm subsets),
# the property checks (skew-symmetry, Lyapunov (27), the erratum (28)), and the chattering limit
# β_max of the 1 kHz SMC loop.  Everything here is computed by `redpar.verify`, the same functions
# `redpar verify` runs.

# %%
import tempfile
from pathlib import Path

import numpy as np
from IPython.display import Image, display

from redpar import model_jax as mj
from redpar.params import RobotParams, SMCGains
from redpar.verify import linear, plots, properties, singularity

robot = RobotParams.paper()
centroid = np.asarray(robot.base_positions).mean(axis=0)
print("centroid", centroid, "eig M̂ [kg]", np.linalg.eigvalsh(np.asarray(mj.mass_matrix_task(robot, centroid))))

# %% [markdown]
# ## Margins over the workspace, per working mode
# min(|sin α_i|, σ_min(U)) on a 4 mm grid for all eight working modes.

# %%
lo, hi = singularity.workspace_box(robot)
xs, ys = np.arange(lo[0], hi[0], 0.004), np.arange(lo[1], hi[1], 0.004)
maps = {m: singularity.margins_grid(robot.replace(working_mode=m), xs, ys) for m in singularity.WORKING_MODES}
out = Path(tempfile.mkdtemp())
display(Image(filename=str(plots.plot_margin_maps(maps, robot, out / "maps.png"))))

# %% [markdown]
# ## The certified region
# Cells on which |sin α_i| ≥ ε₁ and σ_min(U) ≥ ε₂ hold at *every* point: exact interval bounds of
# |sin α_i| from each cell's distance range, and a Lipschitz bound of σ_min(U)² through bounds on the
# distal angles (see `redpar.verify.singularity`).

# %%
rows, regions = singularity.redundancy_comparison(robot)
region = regions["1-2-3"]
print(region.description)
print(f"area {region.area_m2:.5f} m² of {rows[0]['reachable_area_m2']:.5f} m² reachable")
display(Image(filename=str(plots.plot_certified_region(region, maps[(1, 1, 1)], robot, out / "region.png",
                                                       {"pd": (0.3, 0.15), "smc": (0.3, 0.1)}))))

# %%
# Dense sampling inside the region never violates the margins
rng = np.random.default_rng(0)
cells = region.cells[rng.integers(0, len(region.cells), 5000)]
u = rng.uniform(size=(5000, 2))
pts = np.column_stack([cells[:, 0] + u[:, 0] * (cells[:, 2] - cells[:, 0]),
                       cells[:, 1] + u[:, 1] * (cells[:, 3] - cells[:, 1])])
m = singularity.margins_at(robot, pts)
print("all reachable:", bool(m.reachable.all()), " min |sin α| sampled:", m.sin_alpha.min(),
      " min σ_min(U) sampled:", m.sigma_min_u.min())

# %% [markdown]
# ## Redundancy removes the parallel singularities
# Singularity-free fraction of the three-arm reachable workspace at the same (ε₁, ε₂).

# %%
print(f"{'arms':<8}{'certified':>11}{'sampled':>10}")
for r in rows:
    print(f"{r['arms']:<8}{r['certified_fraction']:>11.3f}{r['sampled_fraction']:>10.3f}")
display(Image(filename=str(plots.plot_redundancy(regions, rows, robot, out / "red.png"))))

# %% [markdown]
# ## Property checks and the erratum (28)

# %%
q = np.array([[0.25, 0.12], [0.18, 0.2], [0.3, 0.1]])
qd = np.array([[0.2, -0.1], [-0.3, 0.05], [0.1, 0.1]])
q_des = np.array([[0.3, 0.1]] * 3)
gains = SMCGains.paper()
print(properties.check_skew_symmetry(robot, q, qd))
print(properties.check_lyapunov(robot, gains, q, qd, q_des, "eq26"))
printed = properties.check_lyapunov(robot, gains, q, qd, q_des, "eq28_printed")
print(printed)
print("erratum (28) detected:", not printed.passed)

# %% [markdown]
# ## The chattering limit β_max of the 1 kHz SMC loop
# The β limit every command reports (`redpar.envelope.beta_limit`): the boundary-layer linearisation,
# zero-order hold, no computation delay, the law on the tick's filtered velocity (100 Hz), the
# controller's model (the robot with N²J_m) as the plant, least over the default export region.  The
# engine, `redpar.verify.linear`, also answers other questions: one sample of delay, the true velocity.

# %%
from redpar import envelope
from redpar.params import DriveParams
from redpar.spec import controller_model

model = controller_model(robot, DriveParams())
lim = envelope.beta_limit(model, gains, envelope.beta_points(envelope.default_region(robot), (0.3, 0.1)),
                          sample_period=1e-3, velocity_cutoff_hz=100.0)
print(lim.line())
b1 = linear.beta_max(model, gains, (0.3, 0.1), plant=model, velocity_cutoff_hz=100.0, delay_samples=1)
b0 = linear.beta_max(model, gains, (0.3, 0.1), plant=model, velocity_cutoff_hz=100.0)
print(f"at (0.3, 0.1): {b0:.2f} s/m without delay, {b1:.2f} s/m with one sample of delay (an analysis option)")
