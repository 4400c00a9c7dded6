"""The paper's controllers (redpar.control): PD (16)–(18), SMC (26) and its Lyapunov identity
(27), the erratum (28) caught, sign conventions, distributions inside the factories, gradients."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from redpar import control
from redpar import model_jax as mj
from redpar.errors import InvalidInputError
from redpar.params import PDGains, RobotParams, SMCGains

ROBOT = RobotParams.paper()
PD = PDGains.paper()
SMC = SMCGains.paper(beta=40.0)
TARGET = jnp.array([0.3, 0.1])


def _vdot(law):
    """V̇ − (−sᵀK tanh(βs)) along the frictionless model's closed loop under ``law``."""

    def resid(q, qd):
        tau = mj.min_norm_distribution(mj.jacobian_active(ROBOT, q), law(q, qd))
        qdd = mj.forward_dynamics(ROBOT, q, qd, tau)
        s = control.sliding_variable(SMC, q, qd, TARGET)
        sdot = SMC.lam * qd + qdd
        m, mdot = jax.jvp(lambda x: mj.mass_matrix_task(ROBOT, x), (q,), (qd,))
        vdot = s @ m @ sdot + 0.5 * s @ mdot @ s
        return vdot + s @ (SMC.k * jnp.tanh(SMC.beta * s))

    return jax.jit(jax.vmap(resid))


_resid_26 = _vdot(lambda q, qd: control.smc_force(ROBOT, SMC, q, qd, TARGET))
_resid_28 = _vdot(lambda q, qd: control.smc_force_printed_eq28(ROBOT, SMC, q, qd, TARGET))


def _states(n=64, seed=0):
    rng = np.random.default_rng(seed)
    q = np.array([0.3, 0.1]) + rng.uniform(-0.04, 0.04, (n, 2))
    qd = rng.uniform(-0.3, 0.3, (n, 2))
    return jnp.asarray(q), jnp.asarray(qd)


def test_smc_26_satisfies_lyapunov_identity_27():
    q, qd = _states()
    r = np.asarray(_resid_26(q, qd))
    # V̇ ≈ 0.1 W here; the identity holds to rounding
    assert np.max(np.abs(r)) < 1e-10


def test_printed_eq28_is_caught():
    q, qd = _states()
    r = np.asarray(_resid_28(q, qd))
    # the wrong-signed Ĉ term leaves 2Λ sᵀĈe, of order 1e-3 W at these states
    assert np.max(np.abs(r)) > 1e-5
    assert np.median(np.abs(r)) > 1e-7


def test_smc_force_is_eq26_at_a_fixed_target():
    q, qd = jnp.array([0.27, 0.12]), jnp.array([0.05, -0.02])
    dyn = mj.task_dynamics(ROBOT, q, qd)
    e = q - TARGET  # SMC: state minus target
    s = SMC.lam * e + qd
    expect = -dyn.mass @ (SMC.lam * qd) - dyn.coriolis @ (SMC.lam * e) - SMC.k * jnp.tanh(SMC.beta * s)
    np.testing.assert_allclose(control.smc_force(ROBOT, SMC, q, qd, TARGET), expect, rtol=0, atol=1e-14)


@given(x=st.floats(0.17, 0.26), y=st.floats(0.08, 0.16), vx=st.floats(-0.2, 0.2), vy=st.floats(-0.2, 0.2))
def test_pd_law_and_distribution(x, y, vx, vy):
    q, qd = jnp.array([x, y]), jnp.array([vx, vy])
    tgt = jnp.array([0.3, 0.15])
    ctrl = _pd_update
    tau, state = ctrl(q, qd, tgt)
    force = PD.kp * (tgt - q) - PD.kv * qd  # PD: target minus state
    jac = mj.jacobian_active(ROBOT, q)
    np.testing.assert_allclose(jac.T @ tau, force, rtol=0, atol=1e-10)
    # minimum norm: no component along the null space of Jᵀ
    assert abs(float(tau @ mj.null_space_vector(jac))) < 1e-12
    assert int(state.tick) == 1 and int(state.saturations) == 0


_pd = control.pd_controller(ROBOT, PD)
_pd_update = jax.jit(lambda q, qd, t: _pd.update(_pd.init(), q, qd, t))


def test_factories_with_limits_count_saturation_and_keep_direction():
    q, qd = jnp.array([0.22, 0.1]), jnp.zeros(2)
    far = jnp.array([0.3, 0.15])
    for fac, gains in ((control.pd_controller, PD), (control.smc_controller, SMC)):
        free = fac(ROBOT, gains)
        lim = fac(ROBOT, gains, distribution="minimax", torque_limit=0.05)
        tau_f, _ = free.update(free.init(), q, qd, far)
        tau_l, st_l = lim.update(lim.init(), q, qd, far)
        jac = mj.jacobian_active(ROBOT, q)
        f_free, f_lim = np.asarray(jac.T @ tau_f), np.asarray(jac.T @ tau_l)
        assert np.max(np.abs(np.asarray(tau_l))) <= 0.05 + 1e-12
        assert int(st_l.saturations) == 1
        cos = f_free @ f_lim / (np.linalg.norm(f_free) * np.linalg.norm(f_lim))
        assert cos == pytest.approx(1.0, abs=1e-12)
        assert np.linalg.norm(f_lim) < np.linalg.norm(f_free)
    pre = control.pd_controller(ROBOT, PD, distribution="preload", preload=0.02)
    tau_p, _ = pre.update(pre.init(), q, qd, jnp.array([0.221, 0.1]))
    n = mj.null_space_vector(mj.jacobian_active(ROBOT, q))
    assert np.all(np.asarray(jnp.sign(n) * tau_p) >= 0.02 - 1e-12)
    with pytest.raises(InvalidInputError):
        control.pd_controller(ROBOT, PD, distribution="pseudo")


def test_erratum_controller_differs_and_gains_differentiate():
    q, qd = jnp.array([0.27, 0.12]), jnp.array([0.1, -0.05])
    good = control.smc_controller(ROBOT, SMC)
    bad = control.smc_printed_eq28_controller(ROBOT, SMC)
    tg, _ = good.update(good.init(), q, qd, TARGET)
    tb, _ = bad.update(bad.init(), q, qd, TARGET)
    assert float(jnp.linalg.norm(tg - tb)) > 1e-5

    def loss(g):
        c = control.smc_controller(ROBOT, g)
        return jnp.sum(c.update(c.init(), q, qd, TARGET)[0] ** 2)

    grads = jax.grad(loss)(SMC)
    leaves = np.concatenate([np.ravel(x) for x in jax.tree_util.tree_leaves(grads)])
    assert np.all(np.isfinite(leaves)) and np.all(np.abs(leaves) > 0)


# --------------------------------------------------------------------------- one law, two forms

#: A model exercising every term of the SMC's model part: in-plane gravity, an end-effector mass, rotor
#: inertia and unequal links.
TILTED = RobotParams.paper().replace(distal_length=0.21, end_effector_mass=0.05, gravity=(0.3, -9.81),
                                     actuator_inertia=(2.5e-3, 1e-3, 0.0))


def _law_vs_update(factory, p, gains, materialise):
    """τ of the controller's component law on a batch of states (batch-last: components (B,), the robot's
    and gains' leaves with a trailing axis of 1) and of its vector update vmapped over the same states."""
    ctrl = factory(p, gains)

    def both(q, qd):
        last = jax.tree_util.tree_map(lambda x: jnp.asarray(x)[..., None], (ctrl.law.robot, ctrl.law.gains))
        tgt = (jnp.full(q.shape[:1], TARGET[0]), jnp.full(q.shape[:1], TARGET[1]))
        with jax.numpy_rank_promotion("allow"):
            law = ctrl.law.fn(*last, (q[:, 0], q[:, 1]), (qd[:, 0], qd[:, 1]), tgt, materialise, True)
        upd = jax.vmap(lambda a, b: ctrl.update(ctrl.init(), a, b, TARGET)[0])(q, qd)
        return law.T, upd

    return jax.jit(both)


@pytest.mark.parametrize("materialise", [False, True])
@pytest.mark.parametrize("name", ["pd", "smc"])
def test_component_law_is_the_update_torque(name, materialise):
    """The closed loop's form of each built-in law (ComponentLaw) gives the update's torque at every state,
    for the paper's robot and one with gravity (the SMC's N̂ term), to 1e-12 N·m: the same law, with M̂ and
    Ĉq̇_r + N̂ from the matrix-free model instead of the matrices (rounding only; the torques are O(1))."""
    factory, gains = (control.pd_controller, PD) if name == "pd" else (control.smc_controller, SMC)
    q, qd = _states(32, seed=3)
    for p in (ROBOT, TILTED):
        law, upd = _law_vs_update(factory, p, gains, materialise)(q, qd)
        assert float(jnp.max(jnp.abs(upd))) > 0.05
        np.testing.assert_allclose(np.asarray(law), np.asarray(upd), rtol=0, atol=1e-12)


def test_only_the_default_distribution_carries_a_law():
    """A limit, another distribution, or a hand-built Controller: no component law (the loop vmaps update)."""
    assert isinstance(control.smc_controller(ROBOT, SMC).law, control.ComponentLaw)
    assert isinstance(control.pd_controller(ROBOT, PD).law, control.ComponentLaw)
    assert control.smc_controller(ROBOT, SMC, torque_limit=1.0).law is None
    assert control.pd_controller(ROBOT, PD, distribution="minimax").law is None
    c = control.smc_controller(ROBOT, SMC)
    assert control.Controller(c.init, c.update).law is None
    assert control.smc_printed_eq28_controller(ROBOT, SMC).law is None


def test_vector_laws_on_batches_and_the_sliding_variable():
    """pd_force and sliding_variable take (..., 2) states (one law in components); values by hand."""
    q, qd = _states(5, seed=4)
    kp, kv, lam, tgt = PD.kp[None], PD.kv[None], SMC.lam[None], TARGET[None]
    f = control.pd_force(PD, q, qd, TARGET)
    np.testing.assert_allclose(np.asarray(f), np.asarray(kp * (tgt - q) - kv * qd), rtol=0, atol=1e-15)
    s = control.sliding_variable(SMC, q, qd, TARGET)
    np.testing.assert_allclose(np.asarray(s), np.asarray(lam * (q - tgt) + qd), rtol=0, atol=1e-15)


def test_min_norm_with_a_torque_limit_is_limited():
    """``distribution="min_norm"`` with a torque limit is the limited solve (every |τ_i| within its limit,
    saturation counted), not the plain minimum-norm τ — which the same force would push past the limit."""
    jac = mj.jacobian_active(ROBOT, jnp.array([0.25, 0.12]))
    force = jnp.array([40.0, -25.0])  # N: far beyond what 0.05 N·m per joint can give
    free = np.asarray(mj.min_norm_distribution(jac, force))
    limit = jnp.full(3, 0.05)
    tau, sat = control._distributor("min_norm", limit, 0.0)(jac, force)
    assert np.max(np.abs(free)) > 0.05
    assert np.all(np.abs(np.asarray(tau)) <= 0.05 + 1e-12) and int(sat) == 1
    tau0, sat0 = control._distributor("min_norm", None, 0.0)(jac, force)
    np.testing.assert_allclose(np.asarray(tau0), free, rtol=1e-12)
    assert int(sat0) == 0
