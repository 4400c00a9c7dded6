"""``redpar reproduce`` (reduced run, same code path): the acceptance physics of the reproduction, the
friction bands, the β sweep and its stability limit, the JSON contract and the CLI."""

from __future__ import annotations

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from redpar import control, sim
from redpar import model_jax as mj
from redpar import reproduce as rp
from redpar.cli import main
from redpar.params import PlantParams, RobotParams, SMCGains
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
    assert js["beta"] < js["beta_limit"]["sampled_loop_with_estimator"]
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
    lim = js["beta_limit"]["sampled_loop_with_estimator"]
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


def test_beta_limit_matches_the_simulated_loop():
    """The linearised limit against the simulator itself (frictionless, unquantised, 0.6 s):
    a small offset decays at 0.9 β_lim and grows into a sustained 500 Hz alternation at 1.1 β_lim."""
    robot = RobotParams.paper()
    lim = rp.beta_stability_limit(robot, SMCGains.paper(), delay_steps=SETTINGS.delay_steps)
    cfg = dataclasses.replace(SETTINGS.sim_config(), duration=0.6, friction="none", quantize=False)
    plant0 = PlantParams(drive=PlantParams.default().drive, friction=PlantParams.default().friction.scaled(0))
    q0 = np.asarray(rp.SMC_TARGET) + [4e-4, -3e-4]
    sc = sim.stack_scenarios([sim.Scenario.make(rp.SMC_TARGET, q0, plant=plant0)] * 2)
    gains = jax.tree_util.tree_map(lambda *x: jnp.stack(x), SMCGains.paper(beta=0.9 * lim),
                                   SMCGains.paper(beta=1.1 * lim))
    run = sim.make_batch_simulator(control.smc_controller, cfg, check=False, gains_batched=True)
    tr = run(robot, gains, sc)
    jumps = np.abs(np.diff(np.asarray(tr.tau), axis=1)).max(axis=2)  # (2, T-1)
    early, late = jumps[:, 50:100].max(axis=1), jumps[:, -50:].max(axis=1)
    assert late[0] < 1e-2 * early[0]  # stable: the oscillation dies out
    # unstable: it grows until tanh saturates and then alternates by ≈ 2K·|J⁺| per tick for good
    assert late[1] > 0.5 and late[1] > 1e3 * late[0]
    # and the closed form of docs/model.md §6 is the right order: 2 m̂ / (K T) with the plant's m̂
    m_hat = np.linalg.eigvalsh(np.asarray(mj.mass_matrix_task(PlantParams.default().robot(robot),
                                                                jnp.asarray(rp.SMC_TARGET))))[0]
    assert lim == pytest.approx(2 * m_hat / (8.0 * 1e-3), rel=0.1)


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
