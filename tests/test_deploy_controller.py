"""The per-tick NumPy/scalar controller against the JAX model and SMC law."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import redpar  # noqa: F401  (x64)
from redpar import control, sim
from redpar import model_jax as mj
from redpar.deploy import (
    DacCodec,
    EncoderDecoder,
    ScalarModel,
    TickController,
    VelocityFilter,
    build_artifact,
    unwrap_delta,
)
from redpar.deploy.model_np import SMCTorque, TickGains, TickTarget
from redpar.deploy.safety import CLOSURE, SATURATED, TRIP_MASK, VELOCITY, WORKSPACE
from redpar.params import DriveParams, RobotParams, SMCGains
from tests.deploy_helpers import CENTROID, TEST_DISC

PAPER = RobotParams.paper()
#: A variant exercising every term: unequal links, end-effector mass, in-plane gravity, rotor inertia, mode.
VARIANT = RobotParams.paper(working_mode=(1, -1, 1)).replace(
    distal_length=0.21, end_effector_mass=0.05, gravity=(0.3, -9.81), actuator_inertia=(2.5e-3, 1e-3, 0.0))


def _smc_tau_jax(p: RobotParams, gains: SMCGains, q, qd, q_des):
    dyn = mj.task_dynamics(p, q, qd)
    force = control.smc_force(p, gains, q, qd, q_des, dyn=dyn)
    return mj.min_norm_distribution(dyn.jacobian, force), force


_SMC_JAX = jax.jit(_smc_tau_jax)


@jax.jit
def _LAW(robot, gains, q, qd, q_des):  # noqa: N802  (a module-level jitted function, like the others)
    """The SMC's component law (control.ComponentLaw.fn) at one pose: scalar components, gains (2,)."""
    return control.smc_controller(robot, gains).law.fn(robot, gains, (q[0], q[1]), (qd[0], qd[1]),
                                                      (q_des[0], q_des[1]), False, True)

_MARGINS = jax.jit(mj.singularity_margins)
_FK = jax.jit(mj.forward_kinematics)
_RES = jax.jit(mj.closure_residuals)
_IK = jax.jit(mj.inverse_kinematics)
_MODELS = {id(PAPER): ScalarModel(PAPER), id(VARIANT): ScalarModel(VARIANT)}


def _good_pose(p: RobotParams, r: float, ang: float) -> tuple[float, float] | None:
    """A pose at (r, ang) from the centroid with margins |sin α| ≥ 0.15 and σ_min(U) ≥ 0.15, else None."""
    q = (CENTROID[0] + r * math.cos(ang), CENTROID[1] + r * math.sin(ang))
    m = _MARGINS(p, jnp.asarray(q))
    if not bool(mj.reachable(p, jnp.asarray(q), 1e-3)):
        return None
    if float(jnp.min(m.sin_alpha)) < 0.15 or float(m.sigma_min_u) < 0.15:
        return None
    return q


robots = st.sampled_from([PAPER, VARIANT])
radii = st.floats(0.0, 0.16)
angles = st.floats(0.0, 2 * math.pi)
vel = st.floats(-1.0, 1.0)
gain = st.floats(0.5, 30.0)
betas = st.floats(1.0, 300.0)


@given(robots, radii, angles, vel, vel, radii, angles, gain, gain, gain, gain, betas, betas)
def test_smc_torque_matches_jax_law(p, r, a, vx, vy, rt, at, l1, l2, k1, k2, b1, b2):
    """τ (and F = Jᵀτ) of the scalar mirror equals smc_force + min_norm_distribution to 1e-9."""
    q = _good_pose(p, r, a)
    qt = (CENTROID[0] + rt * math.cos(at), CENTROID[1] + rt * math.sin(at))
    if q is None:
        q = CENTROID
    gains = SMCGains(lam=(l1, l2), k=(k1, k2), beta=(b1, b2))
    tau_j, f_j = _SMC_JAX(p, gains, jnp.asarray(q), jnp.asarray((vx, vy)), jnp.asarray(qt))
    out = _MODELS[id(p)].smc_torque(q[0], q[1], vx, vy, TickGains.from_gains(gains), TickTarget(*qt))
    assert isinstance(out, SMCTorque)
    tau_j = np.asarray(tau_j)
    f_j = np.asarray(f_j)
    np.testing.assert_allclose([out.tau1, out.tau2, out.tau3], tau_j, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose([out.fx, out.fy], f_j, rtol=1e-9, atol=1e-9)
    # the same torque from the closed loop's form of the one law (the controller's component law)
    qj, vj, tj = jnp.asarray(q), jnp.asarray((vx, vy)), jnp.asarray(qt)
    np.testing.assert_allclose([out.tau1, out.tau2, out.tau3], np.asarray(_LAW(p, gains, qj, vj, tj)),
                               rtol=1e-9, atol=1e-9)
    s_ref = np.asarray(control.sliding_variable(gains, qj, vj, tj))
    np.testing.assert_allclose([out.s1, out.s2], s_ref, rtol=1e-12, atol=1e-12)
    m = _MARGINS(p, jnp.asarray(q))
    assert out.min_sin == pytest.approx(float(jnp.min(m.sin_alpha)), abs=1e-12)


@given(robots, radii, angles, st.floats(-2e-3, 2e-3), st.floats(-2e-3, 2e-3), st.floats(-2e-3, 2e-3))
def test_fk_ik_and_closure_match_jax(p, r, a, d1, d2, d3):
    """IK, FK (circumcentre) and the closure residual against model_jax, also off a consistent reading."""
    q = _good_pose(p, r, a) or CENTROID
    sm = _MODELS[id(p)]
    th_j = np.asarray(_IK(p, jnp.asarray(q))[0])
    th = np.array(sm.inverse_kinematics(*q))
    np.testing.assert_allclose(th, th_j, atol=1e-12)
    theta = th + np.array([d1, d2, d3])
    x, y, den, rmax = sm.forward_kinematics(*theta.tolist())
    np.testing.assert_allclose([x, y], np.asarray(_FK(p, jnp.asarray(theta))), atol=1e-12)
    assert rmax == pytest.approx(float(np.max(np.abs(np.asarray(_RES(p, jnp.asarray(theta)))))), abs=1e-12)
    assert den != 0.0


def test_smc_law_is_eq26_not_printed_eq28():
    """The mirror implements (26): it differs from the erratum (28) wherever Ĉ ≠ 0 (moving, off target)."""
    g = SMCGains.paper()
    q, qd, qt = jnp.array([0.26, 0.14]), jnp.array([0.4, -0.3]), jnp.array([0.3, 0.1])
    f28 = np.asarray(control.smc_force_printed_eq28(PAPER, g, q, qd, qt))
    out = ScalarModel(PAPER).smc_torque(0.26, 0.14, 0.4, -0.3, TickGains(7.5, 7.5, 8.0, 8.0, 40.0, 40.0),
                                        TickTarget(0.3, 0.1))
    assert np.max(np.abs(np.array([out.fx, out.fy]) - f28)) > 1e-3


def test_unwrap_and_decoder_across_the_24_bit_wrap():
    top = (1 << 24) - 1
    assert unwrap_delta(3, top) == 4
    assert unwrap_delta(top, 2) == -3
    assert unwrap_delta(1 << 23, 0) == -(1 << 23)  # the ambiguous half-turn reads as negative
    drive = DriveParams(home_offset=(0.1, -0.2, 1.0), encoder_sign=(1, -1, 1))
    dec = EncoderDecoder(drive, preload=(top - 5, 10, 0))
    dec.reset()
    # walk counter 1 up across the wrap and counter 2 down across zero, 3 counts per tick
    for i in range(1, 8):
        th = dec.update((top - 5 + 3 * i) & top, (10 - 3 * i) & top, 0)
    dpc = float(drive.rad_per_count)
    assert th[0] == pytest.approx(0.1 + 21 * dpc, abs=1e-15)
    assert th[1] == pytest.approx(-0.2 - (-21) * dpc, abs=1e-15)  # sign −1: counts down, θ up
    assert th[2] == pytest.approx(1.0, abs=0)


@given(st.lists(st.floats(-3.0, 3.0), min_size=3, max_size=3))
def test_decoder_inverts_the_sims_encoder_model(theta):
    """counts_for_angles ∘ update = the sim's angles_from_counts ∘ encoder_counts (mid-count convention)."""
    drive = DriveParams(home_offset=(0.3, -0.1, 2.0), encoder_sign=(1, -1, -1))
    dec = EncoderDecoder(drive)
    raw = dec.counts_for_angles(theta)
    dec.reset()
    got = np.array(dec.update(*raw))
    ref = np.asarray(sim.angles_from_counts(drive, sim.encoder_counts(drive, jnp.asarray(theta))))
    np.testing.assert_allclose(got, ref, atol=1e-12)
    assert np.max(np.abs(got - np.asarray(theta))) <= 0.5 * float(drive.rad_per_count) + 1e-12


def test_velocity_filter_is_the_sims_estimator():
    rng = np.random.default_rng(3)
    qs = np.cumsum(rng.normal(0, 1e-4, size=(200, 2)), axis=0) + 0.2
    f = VelocityFilter(100.0)
    est = sim.estimator_init(jnp.asarray(qs[0]))
    f.update(qs[0, 0], qs[0, 1], 1e-3)
    for q in qs[1:]:
        v_ref, est = sim.estimator_update(est, jnp.asarray(q), 100.0, 1e-3)
        v = f.update(q[0], q[1], 1e-3)
        np.testing.assert_allclose(v, np.asarray(v_ref), rtol=1e-12, atol=1e-12)


def test_dac_codec_s626_convention():
    dac = DacCodec((0.2, 0.2, 0.4), 10.0, 14)
    assert dac.zero_code == 8192 and dac.max_code == 16383
    assert dac.code(0, 0.0) == 8192
    assert dac.code(0, 2.0) == 16383  # +10 V is one code beyond the top: clipped
    assert dac.code(0, -2.0) == 0
    assert dac.code(2, 1.0) == 8192 + round(2.5 / 10 * 8192)
    assert dac.volts(dac.code(1, 1.0)) == pytest.approx(5.0, abs=10 / 8192)
    assert dac.torque(0, dac.code(0, 0.7)) == pytest.approx(0.7, abs=0.5 * 2.0 / 8192 + 1e-15)


@pytest.fixture(scope="module")
def art():
    region = TEST_DISC
    return build_artifact(region=region, created_utc="2026-01-01T00:00:00Z")


def test_full_tick_matches_the_jax_pipeline(art):
    """counts → angles → FK → velocity → SMC → limits → DAC codes, against the sim/model_jax pieces."""
    ctrl = TickController(art)
    drive = art.drive
    path = [(0.25 + 2e-4 * k, 0.12 - 1.5e-4 * k) for k in range(8)]
    raws = [ctrl.decoder.counts_for_angles(ctrl.model.inverse_kinematics(*q)) for q in path]
    ctrl.reset()
    est = None
    for raw in raws:
        flags = ctrl.step(*raw, 1e-3)
        signed = [c - (1 << 24) if c >= (1 << 23) else c for c in raw]  # the 24-bit readings, unwrapped
        theta = sim.angles_from_counts(drive, jnp.asarray(signed, dtype=jnp.float64))
        q = np.asarray(mj.forward_kinematics(art.robot, theta))
        if est is None:
            est = sim.estimator_init(jnp.asarray(q))
            v = np.zeros(2)
        else:
            v, est = sim.estimator_update(est, jnp.asarray(q), art.velocity_cutoff_hz, 1e-3)
            v = np.asarray(v)
        np.testing.assert_allclose([ctrl.x, ctrl.y], q, atol=1e-12)
        np.testing.assert_allclose([ctrl.vx, ctrl.vy], v, atol=1e-9)
        tau, _ = _SMC_JAX(art.model, art.gains, jnp.asarray(q), jnp.asarray(v), jnp.asarray(art.target))
        tau = np.clip(np.asarray(tau), -2.0, 2.0)
        codes = np.clip(8192 + np.round(tau / 0.2 / 10.0 * 8192), 0, 16383).astype(int)
        assert ctrl.codes == codes.tolist()
        assert bool(flags & SATURATED) == bool(np.any(np.abs(np.asarray(_SMC_JAX(
            art.model, art.gains, jnp.asarray(q), jnp.asarray(v), jnp.asarray(art.target))[0])) > 2.0))
        assert not flags & TRIP_MASK


def test_guards_zero_the_codes(art):
    ctrl = TickController(art)
    q = (0.25, 0.12)
    raw = list(ctrl.decoder.counts_for_angles(ctrl.model.inverse_kinematics(*q)))
    ctrl.reset()
    ctrl.step(*raw, 1e-3)
    glitch = [(raw[0] + 3000) & 0xFFFFFF, raw[1], raw[2]]
    flags = ctrl.step(*glitch, 1e-3)
    assert flags & CLOSURE and ctrl.codes == [8192] * 3 and (ctrl.tau1, ctrl.tau2, ctrl.tau3) == (0, 0, 0)
    # outside the region (a consistent reading far from the centroid)
    ctrl.reset()
    far = ctrl.decoder.counts_for_angles(ctrl.model.inverse_kinematics(CENTROID[0], CENTROID[1] + 0.17))
    ctrl.decoder.reset()
    assert ctrl.step(*far, 1e-3) & WORKSPACE and ctrl.codes == [8192] * 3
    # a velocity spike: two consistent readings 5 mm apart within 1 ms (5 m/s raw, ≈ 2.3 m/s filtered)
    ctrl.reset()
    a = ctrl.decoder.counts_for_angles(ctrl.model.inverse_kinematics(0.25, 0.12))
    b = ctrl.decoder.counts_for_angles(ctrl.model.inverse_kinematics(0.255, 0.12))
    ctrl.decoder.reset()
    ctrl.step(*a, 1e-3)
    assert ctrl.step(*b, 1e-3) & VELOCITY and ctrl.codes == [8192] * 3
