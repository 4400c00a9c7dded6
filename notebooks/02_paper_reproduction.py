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
# The SMC loop linearised in its boundary layer at (0.3, 0.1), sampled at 1 kHz with the velocity
# estimator, loses stability at β_lim (no computation delay: the reproduction's setting; with one
# sample of delay the limit halves).  β = 40 keeps a gain margin of about 2.

# %%
robot = RobotParams.paper()
for delay in (0, 1):
    print(f"delay {delay}: β_lim = {rp.beta_stability_limit(robot, SMCGains.paper(), delay_steps=delay):.1f} s/m")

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
print("β limit:", round(js["beta_limit"]["sampled_loop_with_estimator"], 1), "s/m;",
      "friction sweep PD errors [mm]:", np.round(np.asarray(js["friction_sweep"]["pd_steady_state_error_m"]) * 1e3, 3))
