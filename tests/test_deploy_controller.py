"""The per-tick scalar model and controller against the JAX model and the SMC law (set points, references)."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import assume, given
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
from redpar.deploy.reference import ReferenceTable
from redpar.deploy.safety import CLOSURE, SATURATED, TRIP_MASK, VELOCITY, WORKSPACE
from redpar.params import DriveParams, RobotParams, SMCGains
from tests.deploy_helpers import CENTROID, TEST_DISC

PAPER = RobotParams.paper()
#: A variant exercising every term: unequal links, end-effector mass, in-plane gravity, rotor inertia, mode.
VARIANT = RobotParams.paper(working_mode=(1, -1, 1)).replace(
    distal_length=0.21, end_effector_mass=0.05, gravity=(0.3, -9.81), actuator_inertia=(2.5e-3, 1e-3, 0.0))


def _smc_jax(p: RobotParams, gains: SMCGains, q, qd, q_des, qd_des, qdd_des):
    """τ, F of the JAX law (smc_force + min_norm_distribution) and the scales of the 1e-12 comparison:
    S_F = ‖M̂‖_F ‖q̈_r‖ + ‖Ĉ‖_F ‖q̇_r‖ + ‖N̂‖ + ‖K‖ bounds every term summed into F (|tanh| ≤ 1), and
    S_τ = ‖J(JᵀJ)⁻¹‖_F S_F every term of τ: rounding in either implementation is a few ulp of those."""
    dyn = mj.task_dynamics(p, q, qd)
    force = control.smc_force(p, gains, q, qd, q_des, qd_des, qdd_des, dyn=dyn)
    tau = mj.min_norm_distribution(dyn.jacobian, force)
    lam = jnp.asarray(gains.lam)
    rv = qd_des - lam * (q - q_des)
    ra = qdd_des - lam * (qd - qd_des)
    norm = jnp.linalg.norm
    s_f = (norm(dyn.mass) * norm(ra) + norm(dyn.coriolis) * norm(rv) + norm(dyn.gravity)
           + norm(jnp.asarray(gains.k)))
    jac = dyn.jacobian
    g = jac @ jnp.linalg.inv(jac.T @ jac)
    return tau, force, s_f, jnp.linalg.norm(g) * s_f


_SMC_JAX = jax.jit(_smc_jax)
_ZERO2 = jnp.zeros(2)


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


def _model(p: RobotParams) -> ScalarModel:
    return _MODELS[id(p)] if id(p) in _MODELS else ScalarModel(p)
#: The agreement of the scalar law with the JAX law, relative to the scales of _smc_jax.  Measured: the worst
#: ratio over the profile's examples is a few 1e-16 (a handful of ulp): 1e-12 leaves four orders of margin
#: for other libms and orders of summation, and still catches any wrong term (a term's error is O(1)).
LAW_RTOL = 1e-12


def _good_pose(p: RobotParams, r: float, ang: float) -> tuple[float, float] | None:
    """A pose at (r, ang) from the centroid with margins |sin α| ≥ 0.15 and σ_min(U) ≥ 0.15, else None."""
    q = (CENTROID[0] + r * math.cos(ang), CENTROID[1] + r * math.sin(ang))
    m = _MARGINS(p, jnp.asarray(q))
    if not bool(mj.reachable(p, jnp.asarray(q), 1e-3)):
        return None
    if float(jnp.min(m.sin_alpha)) < 0.15 or float(m.sigma_min_u) < 0.15:
        return None
    return q


@st.composite
def robot_models(draw) -> RobotParams:
    """The paper's robot with what the controller's model may carry: the reflected rotor inertia N²J_m
    (per arm, up to twice the default drive's 2.5e-3 kg·m²), an end-effector mass, in-plane gravity (on or
    off), another working mode and unequal links."""
    mode = draw(st.sampled_from([(1, 1, 1), (1, -1, 1), (-1, -1, -1)]))
    inertia = draw(st.tuples(*(st.floats(0.0, 5e-3),) * 3))
    gravity = draw(st.sampled_from([(0.0, 0.0), (0.3, -9.81), (-2.0, 1.5)]))
    return RobotParams.paper(working_mode=mode).replace(
        distal_length=draw(st.sampled_from([0.2, 0.19, 0.21])), actuator_inertia=inertia,
        end_effector_mass=draw(st.sampled_from([0.0, 0.05, 0.3])), gravity=gravity)


robots = st.one_of(st.sampled_from([PAPER, VARIANT]), robot_models())
radii = st.floats(0.0, 0.16)
angles = st.floats(0.0, 2 * math.pi)
vel = st.floats(-1.0, 1.0)
acc = st.one_of(st.just(0.0), st.floats(-20.0, 20.0))
ref_vel = st.one_of(st.just(0.0), vel)
gain = st.floats(0.5, 30.0)
betas = st.floats(1.0, 300.0)


def _check_law(out: SMCTorque, jax_out, tol_ratio: float = LAW_RTOL) -> None:
    tau_j, f_j, s_f, s_tau = (np.asarray(v) for v in jax_out)
    assert np.max(np.abs(np.array([out.fx, out.fy]) - f_j)) <= tol_ratio * float(s_f)
    assert np.max(np.abs(np.array([out.tau1, out.tau2, out.tau3]) - tau_j)) <= tol_ratio * float(s_tau)


@given(robots, radii, angles, vel, vel, radii, angles, ref_vel, ref_vel, acc, acc,
       gain, gain, gain, gain, betas, betas)
def test_smc_torque_matches_jax_law(p, r, a, vx, vy, rt, at, vxd, vyd, axd, ayd, l1, l2, k1, k2, b1, b2):
    """τ and F = Jᵀτ of the scalar law (26) with a moving reference equal smc_force(..., q̇_d, q̈_d) +
    min_norm_distribution to 1e-12 of the terms' scale (_smc_jax), for robots with rotor inertia,
    end-effector mass and gravity; s and the singularity margin to 1e-12 absolute."""
    q = _good_pose(p, r, a)
    assume(q is not None)
    qt = (CENTROID[0] + rt * math.cos(at), CENTROID[1] + rt * math.sin(at))
    gains = SMCGains(lam=(l1, l2), k=(k1, k2), beta=(b1, b2))
    qj, vj, tj = jnp.asarray(q), jnp.asarray((vx, vy)), jnp.asarray(qt)
    vdj, adj = jnp.asarray((vxd, vyd)), jnp.asarray((axd, ayd))
    model = _model(p)
    ref = TickTarget(*qt, vxd, vyd, axd, ayd)
    out = model.smc_torque(q[0], q[1], vx, vy, TickGains.from_gains(gains), ref)
    assert isinstance(out, SMCTorque)
    _check_law(out, _SMC_JAX(p, gains, qj, vj, tj, vdj, adj))
    s_ref = np.asarray(control.sliding_variable(gains, qj, vj, tj, vdj))
    np.testing.assert_allclose([out.s1, out.s2], s_ref, rtol=1e-12, atol=1e-12)
    m = _MARGINS(p, qj)
    assert out.min_sin == pytest.approx(float(jnp.min(m.sin_alpha)), abs=1e-12)


@given(robots, radii, angles, vel, vel, radii, angles, gain, gain, gain, gain, betas, betas)
def test_set_point_is_the_reference_at_rest(p, r, a, vx, vy, rt, at, l1, l2, k1, k2, b1, b2):
    """A set point, TickTarget(x, y), is the reference at rest: bit for bit the law with q̇_d = q̈_d = 0
    given explicitly, and (to 1e-12 of the scale) the JAX law of a fixed target — both its vector form
    without q̇_d, q̈_d and the closed loop's component form (the controller's ComponentLaw)."""
    q = _good_pose(p, r, a)
    assume(q is not None)
    qt = (CENTROID[0] + rt * math.cos(at), CENTROID[1] + rt * math.sin(at))
    gains = SMCGains(lam=(l1, l2), k=(k1, k2), beta=(b1, b2))
    model = _model(p)
    tg = TickGains.from_gains(gains)
    out = model.smc_torque(q[0], q[1], vx, vy, tg, TickTarget(*qt))
    assert out == model.smc_torque(q[0], q[1], vx, vy, tg, TickTarget(qt[0], qt[1], 0.0, 0.0, 0.0, 0.0))
    qj, vj, tj = jnp.asarray(q), jnp.asarray((vx, vy)), jnp.asarray(qt)
    jax_out = _SMC_JAX(p, gains, qj, vj, tj, _ZERO2, _ZERO2)
    _check_law(out, jax_out)
    tau_law = np.asarray(_LAW(p, gains, qj, vj, tj))
    assert np.max(np.abs(np.array([out.tau1, out.tau2, out.tau3]) - tau_law)) <= LAW_RTOL * float(jax_out[3])


@given(robots, radii, angles, st.floats(-2e-3, 2e-3), st.floats(-2e-3, 2e-3), st.floats(-2e-3, 2e-3))
def test_fk_ik_and_closure_match_jax(p, r, a, d1, d2, d3):
    """IK, FK (circumcentre) and the closure residual against model_jax, also off a consistent reading."""
    q = _good_pose(p, r, a)
    assume(q is not None)
    sm = _model(p)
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


def _arc_reference(period: float, n_moving: int) -> ReferenceTable:
    """An arc of a 1 cm circle about (0.26, 0.12) m at 2 rad/s for ``n_moving`` rows, then a row at rest."""
    t = np.arange(n_moving) * period
    w, r = 2.0, 0.01
    c, s_ = np.cos(w * t), np.sin(w * t)
    q = np.column_stack([0.26 + r * c, 0.12 + r * s_])
    qd = np.column_stack([-r * w * s_, r * w * c])
    qdd = np.column_stack([-r * w * w * c, -r * w * w * s_])
    q = np.vstack([q, q[-1:]])
    qd = np.vstack([qd, np.zeros((1, 2))])
    qdd = np.vstack([qdd, np.zeros((1, 2))])
    return ReferenceTable.from_samples(q, qd, qdd, period, t=np.arange(n_moving + 1) * period)


def test_full_tick_matches_the_jax_pipeline(art):
    """counts → angles → FK → velocity → SMC following a reference → limits → DAC codes, against the
    sim/model_jax pieces, tick by tick: tick k uses row min(k, N − 1) of the table (the law with that row's
    q_d, q̇_d, q̈_d), and after the last row the tick holds it."""
    ref = _arc_reference(art.sample_period, 6)
    ctrl = TickController(art, reference=ref)
    drive = art.drive
    path = [(0.25 + 2e-4 * k, 0.12 - 1.5e-4 * k) for k in range(9)]
    raws = [ctrl.decoder.counts_for_angles(ctrl.model.inverse_kinematics(*q)) for q in path]
    ctrl.reset()
    est = None
    for k, raw in enumerate(raws):
        flags = ctrl.step(*raw, 1e-3)
        i = min(k, len(ref) - 1)
        assert (ctrl.tick_index, ctrl.ref_index) == (k, i)
        row = tuple(float(getattr(ref, c)[i]) for c in ("x", "y", "vx", "vy", "ax", "ay"))
        assert (ctrl.xd, ctrl.yd, ctrl.vxd, ctrl.vyd, ctrl.axd, ctrl.ayd) == row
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
        tau_j, _, _, s_tau = _SMC_JAX(art.model, art.gains, jnp.asarray(q), jnp.asarray(v),
                                      jnp.asarray(row[:2]), jnp.asarray(row[2:4]), jnp.asarray(row[4:]))
        tau_j = np.asarray(tau_j)
        # the estimate agrees to 1e-9 m/s (the filter's difference quotient of 1e-12 m positions), so the
        # torque to 1e-9 of its scale; the codes are then equal unless a torque sits on a rounding edge
        # (none does on this path: checked by the exact equality)
        tau_cmd = np.array([ctrl.tau_cmd1, ctrl.tau_cmd2, ctrl.tau_cmd3])
        assert np.max(np.abs(tau_cmd - tau_j)) <= 1e-9 * float(s_tau)
        tau = np.clip(tau_j, -2.0, 2.0)
        codes = np.clip(8192 + np.round(tau / 0.2 / 10.0 * 8192), 0, 16383).astype(int)
        assert ctrl.codes == codes.tolist()
        assert bool(flags & SATURATED) == bool(np.any(np.abs(tau_j) > 2.0))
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
    assert ctrl.step(*far, 1e-3) & WORKSPACE and ctrl.codes == [8192] * 3
    # a velocity spike: two consistent readings 5 mm apart within 1 ms (5 m/s raw, ≈ 2.3 m/s filtered)
    ctrl.reset()
    a = ctrl.decoder.counts_for_angles(ctrl.model.inverse_kinematics(0.25, 0.12))
    b = ctrl.decoder.counts_for_angles(ctrl.model.inverse_kinematics(0.255, 0.12))
    ctrl.step(*a, 1e-3)
    assert ctrl.step(*b, 1e-3) & VELOCITY and ctrl.codes == [8192] * 3
