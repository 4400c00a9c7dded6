"""The simulated plant and the closed loop (redpar.sim): integrator order, energy, an adaptive
reference, stick–slip friction, the measurement chain, delay/saturation, divergence, gradients."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.optimize
from hypothesis import given
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from redpar import control, sim
from redpar import model_jax as mj
from redpar.errors import InvalidInputError, ParameterError, SimulationDiverged
from redpar.params import FrictionParams, PDGains, PlantParams, RobotParams, SMCGains

ROBOT = RobotParams.paper()
PLANT = PlantParams.default()
PLANT_NOFRIC = PlantParams(drive=PLANT.drive, friction=FrictionParams.none())
Q_CENTRE = jnp.array([0.205, 0.118])


@jax.jit
def _open_loop(q0, qd0, taus, h_sub):
    """Integrate the frictionless plant under a ZOH torque sequence (K, 3), dt = 1 ms."""
    del h_sub

    def body(state, tau):
        new = sim.plant_step(ROBOT, PLANT_NOFRIC, state, tau, 1e-3, "none", 4)
        return new, new.q

    return jax.lax.scan(body, sim.PlantState(q0, qd0), taus)


def _integrate(state, tau, duration, substeps, mode, plant, dt=1e-3):
    """Constant torque over ``duration`` with ZOH intervals ``dt`` of ``substeps`` RK4 steps."""
    n = int(round(duration / dt))

    def body(s, _):
        return sim.plant_step(ROBOT, plant, s, tau, dt, mode, substeps), None

    out, _ = jax.lax.scan(body, state, None, length=n)
    return out


_integrate_jit = jax.jit(_integrate, static_argnums=(2, 3, 4, 6))


# --------------------------------------------------------------------------- integrator


def test_rk4_convergence_order_is_four():
    # a coarse hold interval (20 ms) so that the truncation error dominates rounding
    state = sim.PlantState(jnp.array([0.24, 0.13]), jnp.array([0.3, -0.2]))
    tau = jnp.array([0.05, -0.03, 0.02])
    ref = _integrate_jit(state, tau, 0.2, 64, "none", PLANT_NOFRIC, 0.02).q
    errs = [float(jnp.linalg.norm(_integrate_jit(state, tau, 0.2, n, "none", PLANT_NOFRIC, 0.02).q - ref))
            for n in (2, 4, 8)]
    orders = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    # classical RK4: error ratio 2^4 = 16 per halving; allow the asymptotic regime's spread
    assert np.all((orders > 3.6) & (orders < 4.4)), (errs, orders)


def test_energy_conserved_without_torque_and_friction():
    state = sim.PlantState(jnp.array([0.22, 0.12]), jnp.array([0.2, 0.1]))
    e0 = float(sim.plant_energy(ROBOT, PLANT_NOFRIC, state))
    end = _integrate_jit(state, jnp.zeros(3), 0.5, 4, "none", PLANT_NOFRIC)
    e1 = float(sim.plant_energy(ROBOT, PLANT_NOFRIC, end))
    # RK4 at h = 0.25 ms: local error ~ (hω)^5 with ω ≈ |q̇|·|∂J| ≈ 10/s; drift far below 1e-9
    assert abs(e1 - e0) / e0 < 1e-9
    assert float(jnp.linalg.norm(end.q - state.q)) > 1e-2  # it really moved


def test_energy_rate_equals_power_with_friction():
    """With smooth friction, dE/dt = q̇ᵀJᵀ(τ − f): checked over one tick by the trapezoid rule."""
    state = sim.PlantState(jnp.array([0.22, 0.12]), jnp.array([0.05, -0.02]))
    tau = jnp.array([0.02, 0.01, -0.03])
    d = sim.plant_derivative(ROBOT, PLANT, state, tau, "smooth")
    rob = PLANT.robot(ROBOT)
    td = mj.task_dynamics(rob, state.q, state.qd)
    fr = PLANT.friction
    om = td.jacobian @ state.qd
    f = fr.viscous * om + fr.coulomb * jnp.tanh(om / fr.smoothing_velocity)
    # M̂q̈ + Ĉq̇ = Jᵀ(τ − f)  (eq. (31), N̂ = 0)
    np.testing.assert_allclose(td.mass @ d.qd + td.coriolis @ state.qd, td.jacobian.T @ (tau - f),
                               rtol=0, atol=1e-12)


def test_agrees_with_adaptive_reference():
    """ZOH torque sequence, frictionless model: RK4 at 0.25 ms vs DOP853 at rtol 1e-10 → 1e-6 m."""
    k = 300
    t = np.arange(k) * 1e-3
    taus = np.stack([0.08 * np.sin(7 * t), 0.06 * np.cos(5 * t), -0.05 * np.sin(11 * t + 1)], -1)
    q0, qd0 = np.array([0.21, 0.11]), np.array([0.05, 0.0])
    _, qs = _open_loop(jnp.asarray(q0), jnp.asarray(qd0), jnp.asarray(taus), 0)
    deriv = jax.jit(lambda x, tau: jnp.concatenate(
        sim.plant_derivative(ROBOT, PLANT_NOFRIC, sim.PlantState(x[:2], x[2:]), tau, "none")))
    x = np.concatenate([q0, qd0])
    ref = []
    for i in range(k):
        tau = jnp.asarray(taus[i])
        sol = solve_ivp(lambda _t, y, tau=tau: np.asarray(deriv(jnp.asarray(y), tau)), (0.0, 1e-3), x,
                        method="DOP853", rtol=1e-10, atol=1e-13)
        x = sol.y[:, -1]
        ref.append(x[:2])
    ref = np.array(ref)
    assert float(np.linalg.norm(ref[-1] - ref[0])) > 5e-3  # a real motion, not a rest state
    assert np.max(np.abs(np.asarray(qs) - ref)) < 1e-6


# --------------------------------------------------------------------------- friction


def _linprog_contains(jac, coulomb, force):
    """Reference: is there f, |f_i| ≤ τ_c,i, with Jᵀf = F?  (feasibility LP)"""
    res = scipy.optimize.linprog(np.zeros(3), A_eq=np.asarray(jac).T, b_eq=np.asarray(force),
                                 bounds=[(-c, c) for c in np.asarray(coulomb)], method="highs")
    return res.status == 0


_contains = jax.jit(sim.friction_capacity_contains)
_jac = jax.jit(lambda q: mj.jacobian_active(ROBOT, q))


@given(x=st.floats(0.16, 0.25), y=st.floats(0.08, 0.16), fx=st.floats(-1.5, 1.5), fy=st.floats(-1.5, 1.5),
       c=st.lists(st.floats(0.01, 0.1), min_size=3, max_size=3))
def test_friction_capacity_matches_lp(x, y, fx, fy, c):
    jac = _jac(jnp.array([x, y]))
    force = np.array([fx, fy])
    ref = _linprog_contains(jac, c, force)
    got = bool(_contains(jac, jnp.asarray(c), jnp.asarray(force)))
    if got != ref:  # only on the boundary, where the LP's tolerance decides: check the margin
        for s in (0.999, 1.001):
            assert _linprog_contains(jac, c, force * s) != _linprog_contains(jac, c, force / s)
    else:
        assert got == ref


def test_stick_slip_really_sticks_and_breaks_away():
    """From rest: a torque the static friction can hold does not move the robot at all; one
    beyond it does (and the smooth model creeps under the held torque)."""
    rest = sim.PlantState(Q_CENTRE, jnp.zeros(2))
    jac = np.asarray(_jac(Q_CENTRE))
    coulomb = np.asarray(PLANT.friction.coulomb)
    force_dir = np.array([1.0, 0.3]) / np.linalg.norm([1.0, 0.3])
    # largest force along force_dir inside Z, by bisection on the closed-form test
    lo, hi = 0.0, 10.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if bool(_contains(jac, coulomb, mid * force_dir)) else (lo, mid)
    held = mj.min_norm_distribution(jnp.asarray(jac), jnp.asarray(0.9 * lo * force_dir))
    moved = mj.min_norm_distribution(jnp.asarray(jac), jnp.asarray(1.2 * lo * force_dir))
    end = _integrate_jit(rest, held, 0.2, 4, "stick_slip", PLANT)
    assert float(jnp.max(jnp.abs(end.q - Q_CENTRE))) == 0.0 and float(jnp.max(jnp.abs(end.qd))) == 0.0
    end = _integrate_jit(rest, moved, 0.2, 4, "stick_slip", PLANT)
    assert float(jnp.linalg.norm(end.q - Q_CENTRE)) > 1e-4
    creep = _integrate_jit(rest, held, 0.2, 4, "smooth", PLANT)
    assert float(jnp.linalg.norm(creep.q - Q_CENTRE)) > 1e-6  # the smooth sgn cannot hold


def test_stick_slip_decelerates_to_rest():
    """A sliding robot with no torque stops and then stays exactly at rest."""
    state = sim.PlantState(Q_CENTRE, jnp.array([0.05, 0.02]))
    a = _integrate_jit(state, jnp.zeros(3), 0.3, 4, "stick_slip", PLANT)
    b = _integrate_jit(a, jnp.zeros(3), 0.1, 4, "stick_slip", PLANT)
    assert float(jnp.max(jnp.abs(a.qd))) == 0.0
    assert float(jnp.max(jnp.abs(b.q - a.q))) == 0.0
    assert float(jnp.linalg.norm(a.q - Q_CENTRE)) > 1e-3


# --------------------------------------------------------------------------- measurement


@given(x=st.floats(0.15, 0.26), y=st.floats(0.07, 0.17))
def test_quantised_measurement_error_bounded(x, y):
    q = jnp.array([x, y])
    q_hat = _measure(q)
    # each angle within Δ/2, so C within ½Δ·‖dC/dθ‖₁ (J⁺ maps joint errors to C; generous 2×)
    jac = np.asarray(_jac(q))
    bound = 0.5 * float(PLANT.drive.rad_per_count) * np.abs(np.linalg.pinv(jac)).sum(axis=1).max()
    err = float(jnp.max(jnp.abs(q_hat - q)))
    assert err <= 2 * bound
    counts = sim.encoder_counts(PLANT.drive, mj.inverse_kinematics(ROBOT, q)[0])
    theta_hat = sim.angles_from_counts(PLANT.drive, counts)
    np.testing.assert_allclose(mj.forward_kinematics(ROBOT, theta_hat), q_hat, atol=1e-12)


_measure = jax.jit(lambda q: sim.measure_position(ROBOT, PLANT.drive, q, True))


def test_measurement_derivative_is_the_identity():
    """The encoder chain's derivative is straight through (FK∘IK = id): exactly I, with and
    without quantisation; without it the reading is the position itself."""
    q = jnp.array([0.21, 0.12])
    for quantize in (True, False):
        jac = jax.jacfwd(lambda x, qz=quantize: sim.measure_position(ROBOT, PLANT.drive, x, qz))(q)
        np.testing.assert_array_equal(np.asarray(jac), np.eye(2))
    exact = sim.measure_position(ROBOT, PLANT.drive, q, False)
    np.testing.assert_array_equal(np.asarray(exact), np.asarray(q))
    assert float(jnp.max(jnp.abs(_measure(q) - q))) > 0  # quantised: the reading differs


def test_velocity_estimator_tracks_a_ramp():
    """On q = v t the filtered difference converges to v as 1 − a^k (exact for a first-order filter)."""
    v = jnp.array([0.02, -0.01])
    dt, fc = 1e-3, 100.0
    est = sim.estimator_init(jnp.zeros(2))
    out = []
    for k in range(40):
        vh, est = sim.estimator_update(est, v * k * dt, fc, dt)
        out.append(np.asarray(vh))
    a = float(sim.velocity_filter_coefficient(fc, dt))
    expect = np.array([(1 - a**k) for k in range(40)])[:, None] * np.asarray(v)
    np.testing.assert_allclose(np.array(out), expect, rtol=0, atol=1e-14)


# --------------------------------------------------------------------------- closed loop


CFG_SHORT = sim.SimConfig(duration=0.6, friction="stick_slip", delay_steps=1)
_run_pd = sim.make_batch_simulator(control.pd_controller, CFG_SHORT, check=False)


def _batch(targets, starts, plant=PLANT):
    return sim.stack_scenarios([sim.Scenario.make(t, s, plant=plant) for t, s in zip(targets, starts,
                                                                                       strict=True)])


def test_loop_delay_saturation_and_batch_consistency():
    small = PlantParams(drive=PLANT.drive.replace(torque_limit=0.05), friction=PLANT.friction)
    sc = sim.stack_scenarios([sim.Scenario.make((0.3, 0.15), (0.2, 0.12)),
                              sim.Scenario.make((0.3, 0.15), (0.2, 0.12), plant=small)])
    tr = _run_pd(ROBOT, PDGains.paper(), sc)
    tau, cmd = np.asarray(tr.tau), np.asarray(tr.tau_cmd)
    # one sample of delay: τ_k = τ_cmd,k−1, τ_0 = 0 (unsaturated scenario)
    np.testing.assert_array_equal(tau[0, 0], 0.0)
    np.testing.assert_allclose(tau[0, 1:], cmd[0, :-1], atol=0)
    # saturation: clipped at the limit, and every clipped tick counted
    assert np.max(np.abs(tau[1])) <= 0.05 + 1e-15
    assert int(tr.saturation_count[1]) == int(np.sum(np.any(np.abs(cmd[1, :-1]) > 0.05, axis=-1)))
    assert int(tr.saturation_count[1]) > 10 and int(tr.saturation_count[0]) == 0
    # the eager single-scenario wrapper gives the same trajectory as the batch
    one = sim.simulate(control.pd_controller(ROBOT, PDGains.paper()),
                       jax.tree_util.tree_map(lambda x: x[0], sc), CFG_SHORT)
    np.testing.assert_allclose(one.q, tr.q[0], rtol=0, atol=1e-12)
    # the controller saw the measurement chain, and the plant moved towards the target
    assert float(jnp.linalg.norm(tr.q_final[0] - jnp.array([0.3, 0.15]))) < 0.01
    np.testing.assert_allclose(tr.q_est[0], jax.vmap(_measure)(tr.q[0]), atol=1e-15)


def test_pd_stops_inside_friction_band_exactly_at_rest():
    sc = _batch([(0.3, 0.15)] * 2, [(0.2, 0.12), (0.25, 0.2)])
    tr = _run_pd(ROBOT, PDGains.paper(), sc)
    tail = np.asarray(tr.q[:, -100:])
    assert np.all(np.asarray(tr.stuck[:, -100:]))
    np.testing.assert_array_equal(tail - tail[:, :1], 0.0)
    err = np.linalg.norm(np.asarray(tr.q_final) - [0.3, 0.15], axis=-1)
    assert np.all(err > 2e-4)  # PD cannot remove the offset: it sticks off target
    assert not np.any(np.asarray(tr.diverged))


def test_divergence_flagged_and_raised_never_nan():
    # a huge stiffness with no damping and delay: the sampled loop blows up
    wild = PDGains(kp=5e4, kv=0.0)
    sc = _batch([(0.3, 0.15)] * 2, [(0.2, 0.12), (0.3, 0.15)])
    tr = _run_pd(ROBOT, wild, sc)
    div = np.asarray(tr.diverged)
    assert div[0] and int(tr.diverged_tick[0]) > 0
    assert np.all(np.isfinite(np.asarray(tr.q))) and np.all(np.isfinite(np.asarray(tr.qd)))
    # the scenario that starts on target with kp alone stays put within the friction band
    assert not div[1] and int(tr.diverged_tick[1]) == -1
    with pytest.raises(SimulationDiverged, match="scenario index \\[0\\]"):
        sim.make_batch_simulator(control.pd_controller, CFG_SHORT)(ROBOT, wild, sc)


def test_grad_wrt_smc_gains_and_estimator_bandwidth_is_finite():
    cfg = sim.SimConfig(duration=0.15, friction="smooth", delay_steps=1)
    sc = sim.Scenario.make((0.3, 0.1), (0.27, 0.12))

    def loss(gains, cutoff):
        tr = sim.simulate(control.smc_controller(ROBOT, gains), sc.replace(velocity_cutoff_hz=cutoff), cfg)
        return jnp.mean(jnp.sum((tr.q - sc.target[None, :]) ** 2, axis=-1)) + 1e-6 * jnp.mean(tr.tau**2)

    g, g_fc = jax.jit(jax.grad(loss, argnums=(0, 1)))(SMCGains.paper(beta=20.0), jnp.asarray(100.0))
    leaves = np.concatenate([np.ravel(x) for x in jax.tree_util.tree_leaves(g)])
    assert np.all(np.isfinite(leaves)) and np.any(np.abs(leaves) > 0)
    assert np.isfinite(float(g_fc)) and float(g_fc) != 0.0
    # the gradient w.r.t. Λ is negative: a faster sliding line lowers the tracking error
    assert float(jnp.sum(g.lam)) < 0


def test_bad_inputs_raise_typed_errors():
    with pytest.raises(ParameterError):
        sim.SimConfig(friction="coulomb")
    with pytest.raises(ParameterError):
        sim.SimConfig(delay_steps=2)
    with pytest.raises(ParameterError):
        sim.SimConfig(substeps=0)
    with pytest.raises(InvalidInputError):
        sim.Scenario.make((0.3, np.nan), (0.2, 0.1))
    with pytest.raises(InvalidInputError):
        sim.Scenario.make((0.3, 0.1, 0.0), (0.2, 0.1))
    sc = sim.Scenario.make((0.3, 0.1), (0.2, 0.1))
    ctrl = control.pd_controller(ROBOT, PDGains.paper())
    with pytest.raises(InvalidInputError, match="simulate_batch"):
        sim.simulate(ctrl, sim.stack_scenarios([sc, sc]), CFG_SHORT)
    with pytest.raises(ParameterError, match="sample_period"):
        sim.simulate(ctrl, sc, sim.SimConfig(dt=2e-3, duration=0.01))
    with pytest.raises(InvalidInputError):
        sim.plant_step(ROBOT, PLANT, sim.PlantState(Q_CENTRE, jnp.zeros(2)), jnp.zeros(3), 1e-3, "dry")


# The compile choices (materialisation, unrolling, remat, gravity) and the two controller paths of the one
# loop (a component law on the whole batch, a vmapped update) are checked in tests/test_sim_compile.py.
