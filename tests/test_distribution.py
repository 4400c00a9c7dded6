"""Closed-form torque distributions (redpar.distribution) against cvxpy on drawn cases."""

from __future__ import annotations

import cvxpy as cp
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import assume, given
from hypothesis import strategies as st

from redpar import distribution as dist
from redpar import model_jax as mj
from redpar.errors import InvalidInputError
from redpar.params import RobotParams

ROBOT = RobotParams.paper()
_jac = jax.jit(lambda q: mj.jacobian_active(ROBOT, q))
_minimax = jax.jit(dist.minimax_lambda)
_preload = jax.jit(dist.preload_lambda)
_limit = jax.jit(dist.limit_distribution)
_distribute = jax.jit(dist.distribute, static_argnames=("mode",))

poses = st.tuples(st.floats(0.16, 0.26), st.floats(0.07, 0.17))
forces = st.tuples(st.floats(-3.0, 3.0), st.floats(-3.0, 3.0)).filter(lambda f: np.hypot(*f) > 1e-3)
limits = st.lists(st.floats(0.1, 1.0), min_size=3, max_size=3)


def _setup(q, f):
    jac = np.asarray(_jac(jnp.asarray(q)))
    return jac, np.asarray(f, float), np.asarray(mj.null_space_vector(jnp.asarray(jac)))


@given(q=poses, f=forces, lim=limits, weighted=st.booleans())
def test_minimax_matches_cvxpy(q, f, lim, weighted):
    jac, force, _ = _setup(q, f)
    w = 1.0 / np.asarray(lim) if weighted else np.ones(3)
    tau = cp.Variable(3)
    prob = cp.Problem(cp.Minimize(cp.max(cp.abs(cp.multiply(w, tau)))), [jac.T @ tau == force])
    prob.solve(solver=cp.CLARABEL)
    lam, val = _minimax(jac, force, np.asarray(lim) if weighted else None)
    tau_cf = np.asarray(dist.torque_from_lambda(jac, force, lam))
    np.testing.assert_allclose(jac.T @ tau_cf, force, atol=1e-10)
    np.testing.assert_allclose(float(val), np.max(np.abs(w * tau_cf)), rtol=1e-12)
    # the closed form is optimal: its value equals the solver's (solver tolerance ~1e-8)
    assert float(val) == pytest.approx(prob.value, rel=1e-6, abs=1e-9)


@given(q=poses, f=forces, p=st.floats(0.0, 0.5), flip=st.integers(0, 7))
def test_preload_matches_cvxpy(q, f, p, flip):
    jac, force, n = _setup(q, f)
    a = np.asarray(mj.min_norm_distribution(jnp.asarray(jac), jnp.asarray(force)))
    sign = np.where(n >= 0, 1.0, -1.0)
    if flip:  # also arbitrary sign patterns (often infeasible)
        sign = sign * np.array([1 - 2 * ((flip >> k) & 1) for k in range(3)])
    lam_v = cp.Variable()
    prob = cp.Problem(cp.Minimize(cp.abs(lam_v)), [cp.multiply(sign, a + lam_v * n) >= p])
    prob.solve(solver=cp.CLARABEL)
    lam, ok = _preload(jac, force, p, sign)
    solver_ok = prob.status in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE)
    if bool(ok) != solver_ok:  # disagreement only on a degenerate (zero-width) interval
        tau = a + float(lam) * n
        assert np.min(sign * tau - p) == pytest.approx(0.0, abs=1e-7)
        return
    if solver_ok:
        assert float(lam) == pytest.approx(float(lam_v.value), abs=1e-6)
        tau = a + float(lam) * n
        assert np.all(sign * tau >= p - 1e-12)
        np.testing.assert_allclose(jac.T @ tau, force, atol=1e-10)
    if not flip:
        assert bool(ok)  # the default pattern sign(n) is always reachable


# XLA:CPU flushes subnormal numbers to zero, so a subnormal preference is 0 to the kernel (the flag would be
# compared against a value the computation never saw)
@given(q=poses, f=forces, lim=limits, lam_pref=st.floats(-1.0, 1.0, allow_subnormal=False))
def test_limit_distribution_matches_cvxpy(q, f, lim, lam_pref):
    jac, force, n = _setup(q, f)
    a = np.asarray(mj.min_norm_distribution(jnp.asarray(jac), jnp.asarray(force)))
    lim = np.asarray(lim)
    c, tau = cp.Variable(), cp.Variable(3)
    prob = cp.Problem(cp.Maximize(c), [jac.T @ tau == c * force, cp.abs(tau) <= lim, c <= 1])
    prob.solve(solver=cp.CLARABEL)
    out = _limit(jac, force, lim, lam_pref)
    tau_cf = np.asarray(out.tau)
    assert float(out.scale) == pytest.approx(prob.value, rel=1e-6)
    assert np.all(np.abs(tau_cf) <= lim * (1 + 1e-12))
    # the direction (and magnitude scale·F) of the task force is kept
    np.testing.assert_allclose(jac.T @ tau_cf, float(out.scale) * force, atol=1e-10)
    assert bool(out.saturated) == (float(out.scale) < 1.0)
    assume(not bool(out.saturated))
    # within the limits λ is the point of the feasible interval nearest the preference
    lam_v = cp.Variable()
    p2 = cp.Problem(cp.Minimize(cp.abs(lam_v - lam_pref)), [cp.abs(a + lam_v * n) <= lim])
    p2.solve(solver=cp.CLARABEL)
    assert float(out.lam) == pytest.approx(float(lam_v.value), abs=1e-6)
    assert bool(out.limited) == (abs(float(out.lam) - lam_pref) > 0)


def test_distribute_modes_and_counts():
    q = jnp.array([0.3, 0.1])
    jac = _jac(q)
    force = jnp.array([1.0, -0.5])
    mn = _distribute(jac, force, mode="min_norm")
    np.testing.assert_allclose(mn.tau, mj.min_norm_distribution(jac, force), atol=0)
    mm = _distribute(jac, force, mode="minimax")
    assert float(jnp.max(jnp.abs(mm.tau))) < float(jnp.max(jnp.abs(mn.tau)))
    pre = _distribute(jac, force, mode="preload", preload=0.2)
    n = mj.null_space_vector(jac)
    assert bool(pre.feasible) and np.all(np.asarray(jnp.sign(n) * pre.tau) >= 0.2 - 1e-12)
    # a preload kept within generous limits is untouched; tight limits move λ, then scale F
    roomy = _distribute(jac, force, mode="preload", preload=0.2, limit=10.0)
    np.testing.assert_allclose(roomy.tau, pre.tau, atol=1e-14)
    assert not bool(roomy.limited) and not bool(roomy.saturated)
    tight = _distribute(jac, 20 * force, mode="min_norm", limit=0.5)
    assert bool(tight.saturated) and 0 < float(tight.scale) < 1
    np.testing.assert_allclose(jac.T @ tight.tau, tight.scale * 20 * force, atol=1e-10)
    # minimax λ sits the torques furthest from the limits: scaling is 1/ρ exactly
    _, rho = _minimax(jac, 20 * force, jnp.full(3, 0.5))
    assert float(tight.scale) == pytest.approx(1.0 / float(rho), rel=1e-12)


def test_bad_inputs():
    jac = np.asarray(_jac(jnp.array([0.3, 0.1])))
    with pytest.raises(InvalidInputError):
        dist.distribute(jac, np.zeros(2), mode="pinv")
    with pytest.raises(InvalidInputError):
        dist.minimax_lambda(jac[:2], np.zeros(2))
    with pytest.raises(InvalidInputError):
        dist.limit_distribution(jac, np.zeros(2), limit=-1.0)
    with pytest.raises(InvalidInputError):
        dist.preload_lambda(jac, np.array([np.nan, 0.0]), 0.1)
    with pytest.raises(InvalidInputError):
        dist.preload_lambda(jac, np.zeros(2), 0.1, sign=[1.0, 0.5, -1.0])
