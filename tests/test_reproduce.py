"""``redpar reproduce`` (reduced run, same code path): the acceptance physics of the reproduction, the
friction bands, the β sweep and its stability limit, the JSON contract and the CLI."""

from __future__ import annotations

import dataclasses
import json

import jax.numpy as jnp
import numpy as np
import pytest

from redpar import model_jax as mj
from redpar import reproduce as rp
from redpar.cli import main
from redpar.params import PlantParams, RobotParams, SMCGains
from redpar.spec import controller_model
from tests.figure_checks import assert_figures_checked

SETTINGS = rp.ReproSettings.quick()


@pytest.fixture(scope="module")
def result(tmp_path_factory):
    out = tmp_path_factory.mktemp("reproduce")
    code = main(["reproduce", "--quick", "--out", str(out)])
    assert code == 0
    js = json.loads((out / "reproduce.json").read_text())
    return out, js


def test_acceptance_physics(result):
    _, js = result
    pd, smc = js["pd"]["steady_state_error_m"], js["smc"]["steady_state_error_m"]
    assert js["beta"] <= min(js["beta_limit"]["beta_bound_s_per_m"]) and js["beta_limit"]["beta_inside_bound"]
    assert pd >= 1e-3  # PD cannot remove the friction offset
    assert smc <= 0.1 * pd  # SMC inside the β limit: a band ≈ K_p/(KβΛ) = 1/22 of PD's
    assert js["acceptance"] == {"pd_error_at_least_1mm": True, "smc_at_most_tenth_of_pd": True}
    assert len(js["start_poses_m"]["pd"]) >= 8 and len(js["start_poses_m"]["smc"]) >= 8
    assert js["diverged"] == 0
    for key in ("rms_torque_Nm", "chattering"):
        assert np.isfinite(js["pd"][key]) and np.isfinite(js["smc"][key])
    assert js["friction"]["coulomb"] == [0.05, 0.05, 0.05]


def test_stop_points_lie_in_the_friction_bands(result):
    _, js = result
    for law, tol in (("pd", 1.02), ("smc", 1.5)):
        err = np.asarray(js[law]["steady_state_error_per_pose_m"])
        # PD stops wherever its velocity first vanishes inside the band (not only at the edge);
        # SMC sticks near the edge of its narrow band (quantisation ≈ 36 µm blurs it: tol)
        assert np.all(err <= tol * js[law]["band_radius_m"]), (law, err, js[law]["band_radius_m"])
    pd_err = np.asarray(js["pd"]["steady_state_error_per_pose_m"])
    assert pd_err.std() > 0.1 * pd_err.mean()  # the stop points scatter through the band
    ratio = js["pd"]["band_radius_m"] / js["smc"]["band_radius_m"]
    # ≈ KβΛ/K_p = 21.8 (the two targets' Jacobians differ a little: 15 %)
    assert ratio == pytest.approx(8 * 40 * 7.5 / 110, rel=0.15)


def test_friction_sweep_and_band_scaling(result):
    _, js = result
    fs = js["friction_sweep"]
    scales = np.asarray(fs["scale"])
    pd_r = np.asarray(fs["pd_band_radius_m"])
    np.testing.assert_allclose(pd_r, scales * js["pd"]["band_radius_m"], rtol=1e-12)
    pd_e = np.asarray(fs["pd_steady_state_error_m"])
    smc_e = np.asarray(fs["smc_steady_state_error_m"])
    assert pd_e[0] < 1e-4 < pd_e[-1]  # without friction PD reaches the target (to quantisation)
    assert np.all(np.asarray(fs["pd_max_steady_state_error_m"]) <= 1.02 * pd_r + 1e-4)
    assert np.all(smc_e < pd_e[scales > 0].min())


def test_beta_sweep_regimes(result):
    _, js = result
    bs = js["beta_sweep"]
    beta = np.asarray(bs["beta"])
    tv = np.asarray(bs["chattering"])
    err = np.asarray(bs["steady_state_error_m"])
    lim = js["beta_sweep_linear_settings"]["limit_at_target_s_per_m"]  # the sweep's target
    inside, beyond = beta < 0.6 * lim, beta > 1.2 * lim
    assert inside.any() and beyond.any()
    assert np.all(tv[inside] == 0.0)  # stuck: the torque is constant
    assert np.all(tv[beyond] > 100.0)  # 500 Hz alternation dithers the friction away
    assert err[beyond].max() < err[inside].min()


def test_figures_written(result):
    out, js = result
    names = set(js["figures"])
    for n in ("fig05_pd_path.png", "fig06_pd_x.png", "fig07_pd_y.png", "fig08_smc_x.png", "fig08_smc_y.png",
              "fig09_smc_phase_x.png", "fig10_smc_phase_y.png", "band.png", "beta_sweep.png",
              "friction_sweep.png"):
        assert n in names and (out / n).stat().st_size > 5000
    assert_figures_checked(out, names)


def test_first_chattering_beta_of_the_closed_loop_is_the_linear_limit():
    """The closed loop of redpar.sim with the β limit's own settings (no friction, no quantisation, the plant
    the controller's model, no delay, the 100 Hz estimator) at β around the limit at the SMC target: below it
    the Nyquist oscillation of s decays, above it it is sustained (tanh bounds it: a limit cycle), and the
    first chattering β lies within +1 % of the linear limit (the grid's 0.5 % step and the zero growth rate
    right at the limit, which a 0.25 s window cannot resolve, make up the gap; measured 1.005)."""
    robot, plant = RobotParams.paper(), PlantParams.default()
    model = controller_model(robot, plant.drive)
    settings = dataclasses.replace(SETTINGS, limit_sweep=(0.97, 0.99, 0.995, 1.005, 1.01, 1.02, 1.05))
    ls = rp.limit_sweep(model, robot, plant, SMCGains.paper(), settings)
    chat, ratio = np.asarray(ls["chattering"]), np.asarray(ls["beta_over_limit"])
    assert not chat[ratio < 1].any() and chat[ratio > 1.005].all()
    assert 1.0 < ls["first_over_limit"] <= 1.01
    amp = np.asarray(ls["nyquist_rms_m_s"])
    assert amp[ratio < 1].max() < 1e-3 * amp[ratio > 1.01].min() or amp[0] < 1e-6  # decayed vs sustained
    # the closed form of docs/model.md §6 is the right order: 2 m̂ / (K T) with the model's m̂
    m_hat = np.linalg.eigvalsh(np.asarray(mj.mass_matrix_task(model, jnp.asarray(rp.SMC_TARGET))))[0]
    assert ls["limit_at_target_s_per_m"] == pytest.approx(2 * m_hat / (8.0 * 1e-3), rel=0.1)


def test_chattering_is_a_sustained_nyquist_oscillation():
    """The definition on synthetic signals: a decaying 500 Hz alternation does not chatter, a sustained one
    does, a smooth ramp (no Nyquist content) and pure rounding do not."""
    k = np.arange(1000)
    alt = (-1.0) ** k
    s = np.zeros((4, 1000, 2))
    s[0, :, 0] = 1e-3 * alt * 0.999**k  # decays by e^-0.25 per window
    s[1, :, 0] = 1e-3 * alt  # sustained
    s[2, :, 1] = 1e-3 * k  # a ramp: Δ² = 0
    s[3, :, 0] = 1e-15 * alt  # rounding
    assert rp.chattering(s, 250).tolist() == [False, True, False, False]
    np.testing.assert_allclose(rp.nyquist_rms(s[1:2], 250), [1e-3], rtol=1e-12)


def test_band_radius_and_bad_input():
    jac = mj.jacobian_active(RobotParams.paper(), jnp.asarray(rp.SMC_TARGET))
    g = SMCGains.paper(beta=40.0)
    r1 = rp.band_radius(jac, [0.05] * 3, "smc", g)
    r2 = rp.band_radius(jac, [0.1] * 3, "smc", g)
    # ∝ τ_c in the linear part of tanh; atanh's convexity makes it slightly more (0.4 % here)
    assert 2 * r1 < r2 < 1.01 * 2 * r1
    assert rp.band_radius(jac, [5.0] * 3, "smc", g) == float("inf")  # K cannot beat friction
    with pytest.raises(rp.InvalidInputError):
        rp.band_radius(jac, [0.05] * 3, "pid", g)
    assert main(["reproduce", "--quick", "--beta", "0", "--out", "/nonexistent/x"]) == 3
