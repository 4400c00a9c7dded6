"""Per-arm, per-joint and per-axis checks exercised for every index: a loop or a column that skipped one
arm, joint or axis would pass a test that only ever exercises the first."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest
from scipy.optimize import linprog

from redpar import distribution as dist
from redpar import model_jax as mj
from redpar import sim
from redpar.errors import ParameterError, SingularPoseError, UnreachablePoseError
from redpar.identify import estimate as est
from redpar.identify import regressor as reg
from redpar.params import RobotParams
from redpar.verify import singularity as sg

P = RobotParams.paper()
BASES = np.asarray(P.base_positions)
CENTROID = BASES.mean(axis=0)
REACH = float(P.proximal_length + P.distal_length)
ARMS = [0, 1, 2]


def _along_arm(arm: int, distance: float) -> np.ndarray:
    """The pose at ``distance`` from A_arm towards the centroid (the other arms reach it, 0.21 m away)."""
    u = (CENTROID - BASES[arm]) / np.linalg.norm(CENTROID - BASES[arm])
    return BASES[arm] + distance * u


@pytest.mark.parametrize("arm", ARMS)
def test_check_pose_finds_the_serial_singularity_of_each_arm(arm):
    q = _along_arm(arm, REACH * (1 - 1e-14))  # |sin α| ≈ √(8·1e-14) ≈ 3e-7 < SINGULAR_TOL
    m = mj.singularity_margins(P, jnp.asarray(q))  # defined there (margins allow singular poses)
    sin_a = np.asarray(m.sin_alpha)
    assert sin_a[arm] < mj.SINGULAR_TOL and np.delete(sin_a, arm).min() > 0.5
    with pytest.raises(SingularPoseError, match=f"serial \\(type I\\) singularity of arm {arm + 1}"):
        mj.jacobian_active(P, jnp.asarray(q))
    # just inside the tolerance's other side the pose is accepted
    mj.jacobian_active(P, jnp.asarray(_along_arm(arm, REACH * (1 - 1e-9))))


@pytest.mark.parametrize("arm", ARMS)
def test_check_pose_names_each_arm_that_cannot_reach(arm):
    q = _along_arm(arm, REACH * (1 + 1e-3))
    with pytest.raises(UnreachablePoseError, match=f"arm {arm + 1}: distance to A{arm + 1}") as exc:
        mj.inverse_kinematics(P, jnp.asarray(q))
    others = [i + 1 for i in ARMS if i != arm]
    assert all(f"arm {i}:" not in str(exc.value) for i in others)
    assert not bool(mj.reachable(P, jnp.asarray(q)))


@pytest.mark.parametrize("pair", [(0, 1), (0, 2), (1, 2)])
def test_robot_params_refuse_each_pair_of_coinciding_bases(pair):
    b = BASES.copy()
    b[pair[1]] = b[pair[0]]
    with pytest.raises(ParameterError, match=f"bases A{pair[0] + 1} and A{pair[1] + 1} coincide"):
        P.replace(base_positions=b)


@pytest.mark.parametrize("arm", ARMS)
def test_cell_bounds_follow_each_arms_own_distance(arm):
    """A cell across arm i's stretched circle has min |sin α_i| = 0 and only arm i's column says so."""
    c = _along_arm(arm, REACH - 0.0005)
    b = sg.cell_bounds(P, c[None], 0.001)
    assert not b.reachable[0]  # part of the cell is beyond arm i's reach
    assert b.sin_lower[0, arm] == 0.0
    assert np.delete(b.sin_lower[0], arm).min() > 0.5


@pytest.mark.parametrize("joint", ARMS)
def test_limit_distribution_meets_each_joints_own_limit(joint):
    jac = mj.jacobian_active(P, jnp.asarray([0.22, 0.13]))
    force = jnp.asarray([1.0, -0.6])
    a = np.asarray(mj.min_norm_distribution(jac, force))
    lim = np.full(3, 10.0)
    lim[joint] = 0.5 * abs(a[joint])  # only this joint's limit binds
    out = dist.limit_distribution(jac, force, lim)
    tau = np.asarray(out.tau)
    assert bool(out.limited) and not bool(out.saturated) and float(out.scale) == 1.0
    assert abs(tau[joint]) == pytest.approx(lim[joint], rel=1e-12)
    assert np.all(np.abs(np.delete(tau, joint)) < 10.0)
    np.testing.assert_allclose(np.asarray(jac).T @ tau, force, atol=1e-12)


@pytest.mark.parametrize("facet", ARMS)
def test_friction_capacity_checks_each_facet(facet):
    """Just outside the zonotope's facet k (normal ⟂ row k of J) the force is refused, just inside it is
    held; the truth from an independent LP (scipy's HiGHS: is there |f_i| ≤ τ_c,i with Jᵀf = F?)."""
    jac = np.asarray(mj.jacobian_active(P, jnp.asarray([0.21, 0.11])))
    coulomb = np.array([0.03, 0.05, 0.08])
    n = np.array([-jac[facet, 1], jac[facet, 0]])
    n /= np.linalg.norm(n)
    support = float(np.sum(np.abs(jac @ n) * coulomb))
    for scale, inside in ((1 - 1e-6, True), (1 + 1e-6, False)):
        f = scale * support * n
        lp = linprog(np.zeros(3), A_eq=jac.T, b_eq=f, bounds=list(zip(-coulomb, coulomb, strict=True)),
                     method="highs")
        assert (lp.status == 0) == inside
        assert bool(sim.friction_capacity_contains(jnp.asarray(jac), jnp.asarray(coulomb), jnp.asarray(f))) \
            == inside


@pytest.mark.parametrize("axis", [0, 1])
def test_least_squares_weights_each_task_axis_by_its_own_noise(axis):
    """Noise 10× larger on one axis: that axis' weight is 10× smaller, whichever axis it is."""
    rng = np.random.default_rng(axis)
    n = 4000
    y = np.zeros((n, 2, reg.N_PARAMS))
    idx = [reg.param_index(nm) for nm in est.DEFAULT_FREE]
    y[:, :, idx] = rng.standard_normal((n, 2, len(idx)))
    pi = np.zeros(reg.N_PARAMS)
    pi[idx] = 1.0
    sd = np.array([1e-3, 1e-3])
    sd[axis] = 1e-2
    force = np.einsum("nij,j->ni", y, pi) + sd * rng.standard_normal((n, 2))
    e = est.least_squares(y, force, pi, est.DEFAULT_FREE)
    ratio = e.weights[1 - axis] / e.weights[axis]
    # each weight is 1/RMS of ~4000 residuals: within 5 % of the true 10 (σ of an RMS estimate ≈ 1/√(2n))
    assert ratio == pytest.approx(10.0, rel=0.05)
    np.testing.assert_allclose(e.residual_rms_n, sd, rtol=0.05)


@pytest.mark.parametrize("axis", [0, 1])
def test_smc_and_pd_laws_use_each_axis_own_gains(axis):
    """Law (26) and the PD law (16) in vector form, diagonal gains (Λ, K, β; K_p, K_v) that differ only on
    ``axis``, against the component code of redpar.control."""
    from redpar import control as ctl
    from redpar.params import PDGains, SMCGains

    def on_axis(base: float, other: float) -> np.ndarray:
        v = np.full(2, base)
        v[axis] = other
        return v

    g = SMCGains(lam=on_axis(7.5, 11.0), k=on_axis(8.0, 3.0), beta=on_axis(40.0, 90.0))
    q, qd = np.array([0.21, 0.12]), np.array([0.05, -0.08])
    q_des, qd_des, qdd_des = np.array([0.2, 0.13]), np.array([0.02, 0.01]), np.array([-0.3, 0.4])
    dyn = mj.task_dynamics(P, jnp.asarray(q), jnp.asarray(qd))
    m, c, n = (np.asarray(v) for v in (dyn.mass, dyn.coriolis, dyn.gravity))
    lam, k, beta = (np.diag(np.asarray(v)) for v in (g.lam, g.k, g.beta))
    e, ed = q - q_des, qd - qd_des
    s = lam @ e + ed
    expect = m @ (qdd_des - lam @ ed) + c @ (qd_des - lam @ e) + n - k @ np.tanh(beta @ s)
    got = ctl.smc_force(P, g, jnp.asarray(q), jnp.asarray(qd), jnp.asarray(q_des), jnp.asarray(qd_des),
                        jnp.asarray(qdd_des))
    np.testing.assert_allclose(np.asarray(got), expect, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(np.asarray(ctl.sliding_variable(g, jnp.asarray(q), jnp.asarray(qd),
                                                               jnp.asarray(q_des), jnp.asarray(qd_des))), s,
                               rtol=1e-12)
    pd = PDGains(kp=on_axis(400.0, 900.0), kv=on_axis(20.0, 35.0))
    got = ctl.pd_force(pd, jnp.asarray(q), jnp.asarray(qd), jnp.asarray(q_des), jnp.asarray(qd_des))
    expect = np.diag(np.asarray(pd.kp)) @ (q_des - q) + np.diag(np.asarray(pd.kv)) @ (qd_des - qd)
    np.testing.assert_allclose(np.asarray(got), expect, rtol=1e-12)
