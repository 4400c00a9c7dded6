"""The JAX model: analytic cases, identities, autodiff vs closed form vs finite differences,
an independent energy-based derivation, jit/vmap, gradients in the parameters, bad inputs."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from redpar import (
    InvalidInputError,
    RobotParams,
    SingularPoseError,
    UnreachablePoseError,
)
from redpar import kernels as kn
from redpar import model_jax as mj
from tests import reference_model as ref
from tests.strategies_model import MODES, PAPER, poses, velocities

P = RobotParams.paper()
CENTROID = np.asarray(P.base_positions).mean(axis=0)

# Shared compiled functions (compile once per session).
ik = jax.jit(mj.inverse_kinematics)
fk = jax.jit(mj.forward_kinematics)
closure = jax.jit(mj.closure_residuals)
jac_j = jax.jit(mj.jacobian_active)
jac_w = jax.jit(mj.jacobian_all)
jac_wd = jax.jit(mj.jacobian_all_dot)
mass = jax.jit(mj.mass_matrix_task)
cor = jax.jit(mj.coriolis_task)
grav = jax.jit(mj.gravity_task)
fdyn = jax.jit(mj.forward_dynamics)
idyn = jax.jit(mj.inverse_dynamics)
ik_ad = jax.jit(jax.jacfwd(lambda p, q: jnp.concatenate(mj.inverse_kinematics(p, q)), argnums=1))
ref_mass = jax.jit(ref.mass_matrix_energy)
ref_vel = jax.jit(ref.velocity_terms_lagrange)
ref_ik = jax.jit(ref.ik_spec)
ref_grav = jax.jit(jax.grad(ref.potential_energy_direct, argnums=1))
tdyn = jax.jit(mj.task_dynamics)
action = jax.jit(kn.dynamics_action)


def wrap(a):
    """Angles to (−π, π]."""
    return np.angle(np.exp(1j * np.asarray(a)))


# ----------------------------------------------------------------- analytic cases


def test_centroid_is_isotropic_in_default_mode():
    sv = np.linalg.svd(np.asarray(mj.jacobian_active(P, CENTROID)), compute_uv=False)
    ev = np.linalg.eigvalsh(np.asarray(mj.mass_matrix_task(P, CENTROID)))
    assert sv[0] == pytest.approx(sv[1], rel=1e-12)
    assert ev[0] == pytest.approx(ev[1], rel=1e-12)
    # docs/model.md §6 quotes m̂ ≈ 0.31 kg there.
    assert ev[0] == pytest.approx(0.3074, abs=5e-4)


def test_centroid_analytic_angles():
    # At the centroid d = 0.41/√3 for every arm; γ = acos(d / 2L); α = −2γ in mode (+,+,+).
    d = 0.41 / np.sqrt(3)
    gamma = np.arccos(d / 0.4)
    _, alpha = mj.inverse_kinematics(P, CENTROID)
    np.testing.assert_allclose(alpha, -2 * gamma, atol=1e-14)
    mg = mj.singularity_margins(P, CENTROID)
    np.testing.assert_allclose(mg.sin_alpha, np.sin(2 * gamma), atol=1e-14)
    assert float(mg.cond_j) == pytest.approx(1.0, abs=1e-12)
    # U = [u_i] for three directions 120° apart: UᵀU = 3/2 I.
    assert float(mg.sigma_min_u) == pytest.approx(np.sqrt(1.5), abs=1e-12)


def test_mirror_mode_mirrors_the_default():
    mg_p = mj.singularity_margins(P, CENTROID)
    mg_m = mj.singularity_margins(PAPER[(-1, -1, -1)], CENTROID)
    assert float(mg_m.cond_j) == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(mg_m.sin_alpha, mg_p.sin_alpha, atol=1e-14)


def test_end_effector_mass_adds_identity():
    q = np.array([0.3, 0.1])
    heavy = P.replace(end_effector_mass=0.25)
    np.testing.assert_allclose(mass(heavy, q) - mass(P, q), 0.25 * np.eye(2), atol=1e-14)


def test_horizontal_robot_has_no_gravity_term():
    np.testing.assert_array_equal(mj.gravity_task(P, np.array([0.3, 0.1])), np.zeros(2))


# ----------------------------------------------------------------- identities


@given(poses())
def test_fk_of_ik_is_identity(pq):
    p, q = pq
    theta, _ = ik(p, q)
    np.testing.assert_allclose(fk(p, theta), q, atol=1e-12)
    np.testing.assert_allclose(closure(p, theta), 0.0, atol=1e-12)


@given(poses())
def test_ik_of_fk_is_identity(pq):
    p, q = pq
    theta, alpha = ik(p, q)
    q2 = fk(p, theta)
    theta2, alpha2 = ik(p, q2)
    np.testing.assert_allclose(wrap(theta2 - theta), 0.0, atol=1e-11)
    np.testing.assert_allclose(wrap(alpha2 - alpha), 0.0, atol=1e-11)


@given(poses())
def test_ik_matches_spec_trigonometric_form(pq):
    p, q = pq
    theta, alpha = ik(p, q)
    th_ref, al_ref = ref_ik(p, q)
    np.testing.assert_allclose(wrap(theta - th_ref), 0.0, atol=1e-12)
    np.testing.assert_allclose(wrap(alpha - al_ref), 0.0, atol=1e-12)


def test_all_eight_modes_give_distinct_solutions_at_one_pose():
    q = CENTROID + np.array([0.01, -0.005])
    sols = {m: np.asarray(ik(PAPER[m], q)[0]) for m in MODES}
    for m, th in sols.items():
        np.testing.assert_allclose(fk(PAPER[m], th), q, atol=1e-12)
    keys = list(sols)
    for i in range(len(keys)):
        for j in range(i + 1, len(keys)):
            assert np.max(np.abs(wrap(sols[keys[i]] - sols[keys[j]]))) > 0.1


def test_closure_residual_detects_an_encoder_slip():
    q = np.array([0.3, 0.1])
    theta, _ = ik(P, q)
    bad = np.asarray(theta) + np.array([0.0, 0.01, 0.0])
    assert np.max(np.abs(closure(P, bad))) > 1e-4


# ----------------------------------------------------------------- Jacobians


@given(poses())
def test_closed_form_jacobians_equal_autodiff_of_ik(pq):
    p, q = pq
    w = np.asarray(jac_w(p, q))
    np.testing.assert_allclose(w, ik_ad(p, q), atol=1e-10 * max(1.0, np.abs(w).max()))
    np.testing.assert_allclose(jac_j(p, q), w[:3], atol=0)


@given(poses())
def test_jacobians_equal_central_differences(pq):
    p, q = pq
    h = 1e-6
    f = lambda x: np.concatenate([np.asarray(a) for a in ik(p, x)])
    fd = np.stack([(f(q + h * e) - f(q - h * e)) / (2 * h) for e in np.eye(2)], axis=1)
    w = np.asarray(jac_w(p, q))
    np.testing.assert_allclose(w, fd, atol=1e-6 * max(1.0, np.abs(w).max()))


@given(poses(), velocities)
def test_jacobian_dot_equals_jvp(pq, qd):
    p, q = pq
    wd_ad = jax.jvp(lambda x: mj.jacobian_all(p, x), (q,), (qd,))[1]
    wd = np.asarray(jac_wd(p, q, qd))
    np.testing.assert_allclose(wd, wd_ad, atol=1e-10 * max(1.0, np.abs(wd).max()))


# ----------------------------------------------------------------- dynamics vs the energy


def _perturbed(p, draw_scale):
    return p.replace(proximal_mass=p.proximal_mass * draw_scale[0], distal_mass=p.distal_mass * draw_scale[1],
                     proximal_inertia=p.proximal_inertia * draw_scale[2],
                     distal_inertia=p.distal_inertia * draw_scale[3],
                     end_effector_mass=0.2 * draw_scale[4], actuator_inertia=2.5e-3 * draw_scale[5])


scales = st.lists(st.floats(0.5, 1.5), min_size=6, max_size=6).map(np.array)


@given(poses(), scales)
def test_mass_matrix_equals_hessian_of_link_kinetic_energy(pq, sc):
    p, q = pq
    p = _perturbed(p, sc)
    m = np.asarray(mass(p, q))
    np.testing.assert_allclose(m, ref_mass(p, q), rtol=0, atol=1e-10 * np.abs(m).max())
    assert np.all(np.linalg.eigvalsh(m) > 0)


@given(poses(), velocities, scales)
def test_coriolis_equals_lagrange_velocity_terms(pq, qd, sc):
    p, q = pq
    p = _perturbed(p, sc)
    cq = np.asarray(cor(p, q, qd) @ qd)
    ref_cq = np.asarray(ref_vel(p, q, qd))
    np.testing.assert_allclose(cq, ref_cq, atol=1e-10 * max(1e-3, np.abs(ref_cq).max()))


def _relative_angle_form(p, q, qd):
    """(M̂, Ĉ, N̂) of eq. (2) in the open chain's relative joint angles (θ_i, α_i), as matrices: an
    independent route to the model's dynamics (which is written in absolute angles (θ_i, ψ_i)).

    M̂ = Σ_i Ŵ_iᵀ M_i Ŵ_i + m_e I, Ĉ = Σ_i Ŵ_iᵀ (M_i Ẇ_i + C_i Ŵ_i), N̂ = Σ_i Ŵ_iᵀ N_i − m_e g, with
    Ŵ_i the rows (θ_i, α_i) of W, M_i of eq. (10) written out, the Christoffel-form
    C_i = h [[α̇, θ̇ + α̇], [−θ̇, 0]], h = −m2 l1 lc2 sin α_i, and N_i = ∂V_i/∂(θ_i, α_i)."""
    theta, alpha = (np.asarray(a) for a in ik(p, q))
    w, wd = np.asarray(jac_w(p, q)), np.asarray(jac_wd(p, q, qd))
    l1 = float(p.proximal_length)
    m1, lc1, i1 = (np.asarray(x) for x in (p.proximal_mass, p.proximal_com, p.proximal_inertia))
    m2, lc2, i2 = (np.asarray(x) for x in (p.distal_mass, p.distal_com, p.distal_inertia))
    g, me = np.asarray(p.gravity), float(p.end_effector_mass)
    rates = w @ np.asarray(qd)
    mass_m, cor_m, grav_v = me * np.eye(2), np.zeros((2, 2)), -me * g
    for i in range(3):
        c, s = np.cos(alpha[i]), np.sin(alpha[i])
        m22 = m2[i] * lc2[i] ** 2 + i2[i]
        m12 = m22 + m2[i] * l1 * lc2[i] * c
        m11 = (m1[i] * lc1[i] ** 2 + i1[i] + m2[i] * (l1**2 + lc2[i] ** 2 + 2 * l1 * lc2[i] * c) + i2[i]
               + float(np.asarray(p.actuator_inertia)[i]))
        mi = np.array([[m11, m12], [m12, m22]])
        h = -m2[i] * l1 * lc2[i] * s
        th_d, al_d = rates[i], rates[3 + i]
        ci = h * np.array([[al_d, th_d + al_d], [-th_d, 0.0]])
        wi, wdi = w[[i, 3 + i]], wd[[i, 3 + i]]
        psi = theta[i] + alpha[i]
        vperp_g = -np.sin(theta[i]) * g[0] + np.cos(theta[i]) * g[1]
        uperp_g = -np.sin(psi) * g[0] + np.cos(psi) * g[1]
        n_a = -m2[i] * lc2[i] * uperp_g
        ni = np.array([-(m1[i] * lc1[i] + m2[i] * l1) * vperp_g + n_a, n_a])
        mass_m += wi.T @ mi @ wi
        cor_m += wi.T @ (mi @ wdi + ci @ wi)
        grav_v += wi.T @ ni
    return mass_m, cor_m, grav_v


@given(poses(), velocities, velocities, scales)
def test_dynamics_equals_the_relative_angle_form(pq, qd, w, sc):
    """The one formulation of the dynamics (absolute arm angles): the matrix-free action J, M̂,
    Ĉ(q, q̇)·w + N̂ of the closed loop and the matrices of task_dynamics equal the relative-angle
    matrix form of eq. (2) for any w, with gravity and a payload, and Ĉq̇ + N̂ equals Lagrange's
    velocity and gravity terms of the energy-based model."""
    p, q = pq
    p = _perturbed(p, sc)
    p = p.replace(gravity=jnp.asarray([0.4, -9.81]))
    m_ref, c_ref, n_ref = _relative_angle_form(p, q, qd)
    td = tdyn(p, q, qd)
    a = action(p, q, qd, w)
    # rounding of sums of ~30 products of entries up to |M̂|: 1e-13 relative to the largest entry
    # (the matrices reach 1e5 near singular poses); Ĉ·w and N̂ carry |Ĉ||w| + |N̂|
    np.testing.assert_allclose(np.stack([a.jx, a.jy], -1), td.jacobian, rtol=1e-13,
                               atol=1e-13 * np.abs(td.jacobian).max())
    for got in (np.asarray(td.mass), [[a.m_xx, a.m_xy], [a.m_xy, a.m_yy]]):
        np.testing.assert_allclose(got, m_ref, rtol=0, atol=1e-12 * np.abs(m_ref).max())
    np.testing.assert_allclose(td.coriolis, c_ref, rtol=0, atol=1e-11 * max(1e-3, np.abs(c_ref).max()))
    np.testing.assert_allclose(td.gravity, n_ref, rtol=0, atol=1e-12 * max(1.0, np.abs(n_ref).max()))
    h = c_ref @ np.asarray(w) + n_ref
    scale = max(1.0, np.abs(c_ref).max() * np.abs(w).max(), np.abs(n_ref).max())
    np.testing.assert_allclose([a.h_x, a.h_y], h, rtol=0, atol=1e-11 * scale)
    a_q = action(p, q, qd, qd)
    ref_h = np.asarray(ref_vel(p, q, qd)) + np.asarray(ref_grav(p, q))
    np.testing.assert_allclose([a_q.h_x, a_q.h_y], ref_h, atol=1e-10 * max(1e-3, np.abs(ref_h).max()))


@given(poses(), scales)
def test_joint_mass_matrices_are_eq_10(pq, sc):
    """The open chain's M_i in (θ_i, α_i) (eq. (10)), from the model's arm constants, equals the
    entries of eq. (10) written out."""
    p, q = pq
    p = _perturbed(p, sc)
    c = np.cos(np.asarray(ik(p, q)[1]))
    m11, m12, m22 = (np.asarray(x) for x in mj.joint_mass_matrices(p, jnp.asarray(c)))
    l1 = float(p.proximal_length)
    m1, lc1, i1 = (np.asarray(x) for x in (p.proximal_mass, p.proximal_com, p.proximal_inertia))
    m2, lc2, i2 = (np.asarray(x) for x in (p.distal_mass, p.distal_com, p.distal_inertia))
    e22 = m2 * lc2**2 + i2
    e12 = m2 * (lc2**2 + l1 * lc2 * c) + i2
    e11 = m1 * lc1**2 + i1 + m2 * (l1**2 + lc2**2 + 2 * l1 * lc2 * c) + i2 + np.asarray(p.actuator_inertia)
    # sums of a few terms of order 1e-3 kg·m²: rounding only
    for got, want in ((m11, e11), (m12, e12), (m22, e22)):
        np.testing.assert_allclose(got, want, rtol=1e-13)


def test_kernels_in_the_batch_last_layout_equal_the_per_pose_model():
    """The component kernels on poses of shape S = (n,), with the robot's leaves given a trailing
    size-1 axis (redpar.sim's layout), equal the one-pose model at each pose."""
    rng = np.random.default_rng(3)
    p = P.replace(gravity=jnp.asarray([0.3, -9.81]), end_effector_mass=0.1)
    q = CENTROID + rng.uniform(-0.05, 0.05, size=(6, 2))
    qd, w = rng.uniform(-0.5, 0.5, size=(2, 6, 2))
    pb = jax.tree_util.tree_map(lambda x: jnp.asarray(x)[..., None], p)
    theta = np.stack([np.asarray(ik(p, x)[0]) for x in q], -1)
    with jax.numpy_rank_promotion("allow"):  # per-arm (3, n) meets per-pose (n,)
        a = jax.jit(kn.dynamics_action)(pb, tuple(q.T), tuple(qd.T), tuple(w.T))
        ok = kn.pose_valid_entries(pb, tuple(q.T), 1e-6, 1e-6)
        fx, fy = kn.forward_kinematics_entries(pb, jnp.asarray(theta))
        tau = kn.min_norm_entries(a.jx, a.jy, a.h_x, a.h_y)
        e = kn.dynamics_entries(pb, tuple(q.T), tuple(qd.T))
    assert a.jx.shape == (3, 6) and a.h_x.shape == (6,) and ok.shape == (6,) and bool(jnp.all(ok))
    for n in range(6):
        td = tdyn(p, q[n], qd[n])
        # the same arithmetic per pose: rounding only (1e-12 of the entries' size)
        np.testing.assert_allclose([a.m_xx[n], a.m_xy[n], a.m_yy[n]], np.asarray(td.mass).ravel()[[0, 1, 3]],
                                   rtol=1e-12)
        np.testing.assert_allclose([[e.c_xx[n], e.c_xy[n]], [e.c_yx[n], e.c_yy[n]]], td.coriolis, rtol=1e-12,
                                   atol=1e-12 * np.abs(td.coriolis).max())
        np.testing.assert_allclose([e.n_x[n], e.n_y[n]], td.gravity, rtol=1e-12, atol=1e-12)
        h = np.asarray(td.coriolis @ w[n] + td.gravity)
        np.testing.assert_allclose([a.h_x[n], a.h_y[n]], h, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose([fx[n], fy[n]], q[n], atol=1e-12)  # FK ∘ IK
        tau_n = mj.min_norm_distribution(td.jacobian, h)
        np.testing.assert_allclose(tau[:, n], tau_n, rtol=1e-11, atol=1e-12)


def test_arm_broadcast_and_sum_have_the_plain_derivatives():
    """kernels.arms / kernels.sum_arms (custom tangents, for XLA:CPU's reverse mode) differentiate like the
    broadcast and the sum they are, in forward and reverse mode."""
    x = jnp.array([0.3, -1.2, 2.0])
    y = jnp.array([[0.5, 1.0, -2.0], [1.5, -0.3, 0.2], [0.7, 0.1, 0.9]])

    def f(x, y):
        return kn.sum_arms(jnp.sin(kn.arms(x)) * y) ** 2

    def g(x, y):
        return jnp.sum(jnp.sin(jnp.broadcast_to(x, (3, 3))) * y, axis=0) ** 2

    np.testing.assert_allclose(f(x, y), g(x, y), rtol=1e-15)
    for jac in (jax.jacfwd, jax.jacrev):
        for arg in (0, 1):
            np.testing.assert_allclose(jac(f, arg)(x, y), jac(g, arg)(x, y), rtol=1e-14, atol=1e-14)


@given(poses(), velocities)
def test_mdot_minus_2c_is_skew(pq, qd):
    p, q = pq
    mdot = jax.jvp(lambda x: mj.mass_matrix_task(p, x), (q,), (qd,))[1]
    s = np.asarray(mdot - 2 * cor(p, q, qd))
    np.testing.assert_allclose(s + s.T, 0.0, atol=1e-10 * max(1.0, np.abs(s).max()))


@given(poses())
def test_gravity_is_gradient_of_potential(pq):
    p, q = pq
    p = p.replace(gravity=(0.0, -9.81), end_effector_mass=0.1)
    np.testing.assert_allclose(grav(p, q), ref_grav(p, q), atol=1e-12)


@given(poses(), velocities, st.lists(st.floats(-1, 1), min_size=3, max_size=3).map(np.array))
def test_forward_and_inverse_dynamics_are_consistent(pq, qd, tau):
    p, q = pq
    qdd = fdyn(p, q, qd, tau)
    tau_mn = idyn(p, q, qd, qdd)
    jt = np.asarray(jac_j(p, q)).T
    np.testing.assert_allclose(jt @ np.asarray(tau_mn), jt @ tau, atol=1e-10)
    # the min-norm torque has no component along the null space of Jᵀ
    n = mj.null_space_vector(jac_j(p, q))
    assert abs(float(n @ tau_mn)) < 1e-10


def test_friction_enters_through_jacobian_transpose():
    q, qd = np.array([0.3, 0.1]), np.array([0.05, -0.02])
    b = 0.02
    qdd_f = mj.forward_dynamics(P, q, qd, np.zeros(3), friction=lambda w: b * w)
    jac = np.asarray(mj.jacobian_active(P, q))
    qdd_ref = mj.forward_dynamics(P, q, qd, -b * jac @ qd)
    np.testing.assert_allclose(qdd_f, qdd_ref, atol=1e-12)


def test_kinetic_energy_is_half_qd_m_qd():
    q, qd = np.array([0.25, 0.12]), np.array([0.3, -0.1])
    assert float(mj.kinetic_energy(P, q, qd)) == pytest.approx(
        float(ref.kinetic_energy_direct(P, q, qd)), rel=1e-12)


# ----------------------------------------------------------------- transformations


def test_jit_and_vmap_equal_eager_calls():
    rng = np.random.default_rng(0)
    qs = CENTROID + rng.uniform(-0.03, 0.03, size=(16, 2))
    qds = rng.uniform(-0.5, 0.5, size=(16, 2))
    batched = jax.jit(jax.vmap(lambda q, qd: mj.task_dynamics(P, q, qd)))(qs, qds)
    for i in range(0, 16, 5):
        eager = mj.task_dynamics(P, qs[i], qds[i])
        for a, b in zip(eager, batched, strict=True):
            np.testing.assert_allclose(a, b[i], rtol=1e-13, atol=1e-15)


def test_vmap_over_working_modes():
    ps = jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *[PAPER[m] for m in MODES])
    conds = jax.vmap(lambda p: mj.singularity_margins(p, CENTROID).cond_j)(ps)
    assert conds.shape == (8,)
    assert float(conds[0]) == pytest.approx(1.0, abs=1e-12)
    assert np.all(np.asarray(conds) >= 1.0 - 1e-12)


def test_gradient_wrt_mass_parameter_matches_finite_differences():
    q, qd, tau = np.array([0.3, 0.1]), np.array([0.1, 0.05]), np.array([0.1, -0.05, 0.02])

    def f(m2):
        return jnp.sum(mj.forward_dynamics(P.replace(distal_mass=m2), q, qd, tau) ** 2)

    m0 = P.distal_mass
    g = np.asarray(jax.grad(f)(jnp.asarray(m0)))
    h = 1e-6
    fd = np.array([(float(f(m0 + h * e)) - float(f(m0 - h * e))) / (2 * h) for e in np.eye(3)])
    np.testing.assert_allclose(g, fd, rtol=1e-6)


def test_grad_through_params_pytree():
    q = np.array([0.3, 0.1])
    g = jax.grad(lambda p: mj.mass_matrix_task(p, q)[0, 0])(P)
    assert isinstance(g, RobotParams)
    # M̂ = WᵀMW + m_e I: d M̂[0,0] / d m_e = 1 exactly
    assert float(g.end_effector_mass) == pytest.approx(1.0, abs=1e-12)


# ----------------------------------------------------------------- bad inputs


def test_unreachable_pose_raises_naming_the_arm():
    # (0.205, −0.06) is 0.415 m from A3 (reach 0.4 m) but within reach of arms 1 and 2.
    with pytest.raises(UnreachablePoseError, match=r"arm 3: distance to A3 is 0.415") as exc:
        mj.inverse_kinematics(P, np.array([0.205, -0.06]))
    assert "arm 1" not in str(exc.value) and "arm 2" not in str(exc.value)


def test_pose_on_serial_singularity_raises():
    # Arm 1 stretched to within 1e-13 of its full reach 2L: |sin α1| ≈ 1e-6.
    q = 0.4 * (1 - 1e-13) * np.array([np.cos(0.6), np.sin(0.6)])
    assert bool(mj.reachable(P, q))
    with pytest.raises(SingularPoseError, match="arm 1"):
        mj.jacobian_active(P, q)
    # margins are still defined there (that is what they measure)
    assert float(mj.singularity_margins(P, q).sin_alpha[0]) < 1e-5


@pytest.mark.parametrize("bad", [np.array([np.nan, 0.1]), np.array([0.3, np.inf])])
def test_non_finite_pose_raises(bad):
    with pytest.raises(InvalidInputError, match="finite"):
        mj.mass_matrix_task(P, bad)


@pytest.mark.parametrize("shape", [(3,), (2, 2), ()])
def test_wrong_shape_raises(shape):
    with pytest.raises(InvalidInputError, match="shape"):
        mj.jacobian_active(P, np.zeros(shape))


def test_wrong_params_type_raises():
    with pytest.raises(InvalidInputError, match="RobotParams"):
        mj.jacobian_active({"L": 0.2}, np.array([0.3, 0.1]))


def test_collinear_elbows_raise_in_fk():
    # All three elbows on the x-axis: θ = (0, π, ·) with B3 forced onto the line.
    # A variant whose third base is 0.2 m above the axis: θ3 = −π/2 puts B3 on it too.
    p2 = P.replace(base_positions=np.array([[0.0, 0.0], [0.41, 0.0], [0.205, 0.2]]))
    theta2 = np.array([0.0, np.pi, -np.pi / 2])
    with pytest.raises(SingularPoseError, match="collinear"):
        mj.forward_kinematics(p2, theta2)


def test_invalid_pose_inside_jit_gives_mask_not_nan():
    q = np.array([1.0, 1.0])
    out = jax.jit(mj.task_dynamics)(P, q, np.array([0.1, 0.1]))
    for leaf in jax.tree_util.tree_leaves(out):
        assert np.all(np.isfinite(leaf))
    assert not bool(jax.jit(mj.pose_valid)(P, q))
    assert bool(jax.jit(mj.pose_valid)(P, np.array([0.3, 0.1])))
    th, al = ik(P, q)
    assert np.all(np.isfinite(th)) and np.all(np.isfinite(al))


def test_integer_arrays_are_numbers_and_booleans_are_not():
    """The model's input check takes integer arrays as numbers (converted to float64) and refuses what is
    not a real number (booleans)."""
    from redpar._kinematics import check_shape
    from redpar.errors import InvalidInputError

    out = check_shape("q", np.array([1, 2]), (2,))
    assert out.dtype == jnp.float64 and out.tolist() == [1.0, 2.0]
    with pytest.raises(InvalidInputError, match="real numbers"):
        check_shape("q", np.array([True, False]), (2,))
