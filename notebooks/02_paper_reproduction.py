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
# # 02 — The paper's experiments in the simulated plant
#
# PD (K_p = 110 I, K_v = 5 I) to (0.3, 0.15) and SMC (Λ = 7.5 I, K = 8 I, tanh(β·)) to (0.3, 0.1)
# at 1 kHz against a plant with what the paper leaves out: stick–slip Coulomb + viscous friction at
# the actuated joints, rotor inertia N²J_m, encoder quantisation, torque limits, a ZOH and a
# filtered-difference velocity estimate (`redpar.sim`).  This is the code path of
# `redpar reproduce`, on fewer start poses and sweep points so that the notebook runs quickly.

# %%
import tempfile
from pathlib import Path

import numpy as np
from IPython.display import Image, display

import redpar  # noqa: I001

redpar.configure_xla()  # the closed loop's XLA:CPU options, before JAX starts (README)
from redpar import reproduce as rp
from redpar.params import FrictionParams, RobotParams, SMCGains

settings = rp.ReproSettings(n_poses=4, duration=3.0, beta_sweep=(15.0, 40.0, 150.0),
                            friction_scales=(0.0, 1.0, 2.0))
print("friction (defaults):", FrictionParams().to_dict())

# %% [markdown]
# ## Choosing β by analysis
# The β limit every command reports (`redpar.envelope.beta_limit`: the SMC loop linearised in its
# boundary layer, sampled at 1 kHz with the velocity estimator and no computation delay, the
# controller's model as the plant), least over the default export region; β = 40 lies inside its
# bound with the 0.1 margin.

# %%
from redpar import envelope
from redpar.params import DriveParams
from redpar.spec import controller_model

robot = RobotParams.paper()
model = controller_model(robot, DriveParams())
lim = envelope.beta_limit(model, SMCGains.paper(), envelope.beta_points(envelope.default_region(robot), rp.SMC_TARGET),
                          sample_period=1e-3, velocity_cutoff_hz=100.0)
print(lim.line())

# %% [markdown]
# ## Run both experiments and the sweeps (two compiled batched simulations)

# %%
result = rp.run_reproduction(settings)
js = result["json"]
pd, smc = js["pd"], js["smc"]
print(f"PD : mean steady-state error {pd['steady_state_error_m'] * 1e3:.3f} mm "
      f"(band radius {pd['band_radius_m'] * 1e3:.3f} mm)")
print(f"SMC: mean steady-state error {smc['steady_state_error_m'] * 1e3:.4f} mm "
      f"(band radius {smc['band_radius_m'] * 1e3:.4f} mm), chattering {smc['chattering']:.3g} N·m/s")
print("ratio PD/SMC:", round(pd["steady_state_error_m"] / smc["steady_state_error_m"], 1))
assert pd["steady_state_error_m"] >= 1e-3 and smc["steady_state_error_m"] <= 0.1 * pd["steady_state_error_m"]

# %% [markdown]
# ## Figures equivalent to the paper's Figs. 5–10, the bands and the sweeps

# %%
out = Path(tempfile.mkdtemp())
paths = rp.write_figures(result, out)
for name in ("fig05_pd_path.png", "fig08_smc_x.png", "fig09_smc_phase_x.png", "band.png",
             "beta_sweep.png", "friction_sweep.png"):
    display(Image(filename=str(out / name)))

# %% [markdown]
# ## Reading the β sweep
# Inside the limit SMC sticks at the edge of its band (error ≈ friction/(KβΛ), no chattering);
# beyond it the loop alternates at 500 Hz and the dither removes most of the friction offset —
# the regime in which the paper's "error tends to zero" holds.

# %%
bs = js["beta_sweep"]
for b, e, tv in zip(bs["beta"], bs["steady_state_error_m"], bs["chattering"], strict=True):
    print(f"β = {b:6.1f}: error {e * 1e6:7.1f} µm, chattering {tv:8.1f} N·m/s")
ls = js["beta_sweep_linear_settings"]
print(f"β limit {js['beta_limit']['beta_max_s_per_m'][0]:.1f} s/m over the region, "
      f"{ls['limit_at_target_s_per_m']:.1f} at the target; the closed loop with the limit's settings first "
      f"chatters at {ls['first_over_limit']} × it;",
      "friction sweep PD errors [mm]:", np.round(np.asarray(js["friction_sweep"]["pd_steady_state_error_m"]) * 1e3, 3))
