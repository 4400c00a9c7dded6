"""Property suites: M̂, skew-symmetry, energy balance, Lyapunov (27), erratum (28), friction gain."""

from __future__ import annotations

import jax
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from redpar import model_jax as mj
from redpar.errors import InvalidInputError
from redpar.params import FrictionParams, RobotParams, SMCGains
from redpar.verify import properties as pr
from redpar.verify import strategies as vs

P = RobotParams.paper()
G = SMCGains.paper()
EPS = vs.DEFAULT_POSE_EPS
_skew = jax.jit(pr.skew_symmetry_residuals)
_lyap = jax.jit(pr.lyapunov_residuals, static_argnames="law")


@st.composite
def robot_state(draw, perturb: bool = True):
    base = draw(vs.perturbed_robots()) if perturb else P
    mode = draw(vs.working_modes())
    p = base.replace(working_mode=mode)
    q = draw(vs.reachable_poses(p))
    qd = draw(vs.task_velocities())
    return p, q, qd


@settings(max_examples=60)
@given(robot_state())
def test_skew_symmetry(state):
    p, q, qd = state
    assert float(_skew(p, q, qd)) <= pr.DEFAULT_SKEW_RTOL


def test_skew_check_catches_a_wrong_coriolis():
    """The residual is not trivially zero: Ĉ without its C-term (WᵀMẆ only) fails it."""
    q, qd = np.array([0.22, 0.12]), np.array([0.3, -0.2])
    mdot = jax.jvp(lambda x: mj.mass_matrix_task(P, x), (q,), (qd,))[1]
    w = np.asarray(mj.jacobian_all(P, q))
    wd = np.asarray(mj.jacobian_all_dot(P, q, qd))
    m6 = np.zeros((6, 6))
    m11, m12, m22 = (np.asarray(v) for v in mj.joint_mass_matrices(P, np.cos(mj.inverse_kinematics(P, q)[1])))
    for i in range(3):
        m6[np.ix_([i, 3 + i], [i, 3 + i])] = [[m11[i], m12[i]], [m12[i], m22[i]]]
    wrong = w.T @ m6 @ wd
    n = np.asarray(mdot) - 2 * wrong
    assert np.linalg.norm(n + n.T) / (np.linalg.norm(mdot) + 2 * np.linalg.norm(wrong)) > 1e-3


@settings(max_examples=60)
@given(robot_state(), vs.smc_gains(), st.data())
def test_lyapunov_27_holds_for_law_26(state, gains, data):
    p, q, qd = state
    q_des = data.draw(vs.targets(p))
    assert float(_lyap(p, gains, q, qd, q_des, law="eq26")) <= pr.DEFAULT_LYAPUNOV_RTOL


def _states(p: RobotParams, n: int, seed: int):
    rng = np.random.default_rng(seed)
    lo, hi = np.asarray(p.base_positions).min(0), np.asarray(p.base_positions).max(0)
    pts = rng.uniform(lo, hi, size=(8 * n, 2))
    ok = np.array([bool(mj.pose_valid(p, x, EPS, EPS)) for x in pts[: 4 * n]])
    pts = pts[: 4 * n][ok][:n]
    qd = rng.normal(scale=0.2, size=(len(pts), 2))
    return pts, qd, pts[rng.permutation(len(pts))]


def test_erratum_28_detected_and_law_26_passes():
    q, qd, qs = _states(P, 64, seed=3)
    good = pr.check_lyapunov(P, G, q, qd, qs, "eq26")
    printed = pr.check_lyapunov(P, G, q, qd, qs, "eq28_printed")
    assert good.passed and good.worst_residual < 1e-12
    erratum_28_detected = not printed.passed
    assert erratum_28_detected is True
    assert printed.worst_residual > 1e-2  # not a rounding effect: the Ĉ term has the wrong sign
    # at rest (q̇ = 0) Ĉ = 0 and the two laws agree: the check sees the Ĉ term, nothing else
    at_rest = pr.check_lyapunov(P, G, q, np.zeros_like(qd), qs, "eq28_printed")
    assert at_rest.passed


@settings(max_examples=30)
@given(vs.perturbed_robots(), st.data())
def test_mass_matrix_spd_and_certified_lower_bound(p, data):
    q = data.draw(vs.reachable_poses(p, eps_sin=0.05, eps_u=0.05))
    m = np.asarray(mj.mass_matrix_task(p, q))
    sig = float(mj.singularity_margins(p, q).sigma_min_u)
    lam = np.linalg.eigvalsh(m)
    assert np.allclose(m, m.T, rtol=0, atol=1e-15 * np.abs(m).max())
    assert lam[0] > 0
    assert lam[0] >= pr.mass_matrix_lower_bound(p, sig)


def test_check_mass_matrix_reports_bound():
    q, _, _ = _states(P, 50, seed=1)
    r = pr.check_mass_matrix(P, q, EPS)
    assert r.passed and r.samples == len(q)
    with pytest.raises(InvalidInputError):
        pr.check_mass_matrix(P, q, 2.0)  # no pose has σ_min(U) ≥ 2


def _torques(n: int, seed: int, scale: float = 0.02) -> np.ndarray:
    rng = np.random.default_rng(seed)
    tq = np.zeros((n, 4, 3))
    tq[:, 0] = rng.uniform(-scale, scale, (n, 3))
    tq[:, 1] = rng.uniform(0, scale, (n, 3))
    tq[:, 2] = rng.uniform(1.0, 40.0, (n, 3))
    tq[:, 3] = rng.uniform(0, 2 * np.pi, (n, 3))
    return tq


def test_energy_balance_to_integrator_tolerance():
    q, qd, _ = _states(P, 8, seed=5)
    qd = 0.2 * qd
    tq = _torques(len(q), seed=6)
    r1, sig, sin_a = pr.energy_balance_residuals(P, q, qd, tq, step=1e-4)
    r2, _, _ = pr.energy_balance_residuals(P, q, qd, tq, step=2e-4)
    assert np.all((sig > 0.05) & (sin_a > 0.05))
    # RK4 is 4th order: halving h cuts the error 16×; both are far below the tolerance
    assert r1.max() < pr.DEFAULT_ENERGY_RTOL / 100 and r2.max() < pr.DEFAULT_ENERGY_RTOL / 10
    res = pr.check_energy_balance(P, q, qd, tq, eps=0.05)
    assert res.passed and res.samples == len(q)


def test_energy_balance_residual_measures_integration_error():
    """The residual compares two independent quantities (½q̇ᵀM̂q̇ and ∫q̇ᵀJᵀτ): a coarse step makes
    them disagree, so the check is not vacuous."""
    q, qd, _ = _states(P, 4, seed=7)
    tq = _torques(len(q), seed=8, scale=0.05)
    fine, _, _ = pr.energy_balance_residuals(P, q, 0.5 * qd, tq, step=1e-4, duration=0.2)
    coarse, _, _ = pr.energy_balance_residuals(P, q, 0.5 * qd, tq, step=2.5e-2, duration=0.2)
    assert fine.max() < 1e-11
    assert coarse.max() > pr.DEFAULT_ENERGY_RTOL


def test_friction_gain_bound_sufficient_and_necessary_direction():
    f = FrictionParams()
    q, qd, qs = _states(P, 128, seed=11)
    k_needed = float(pr.friction_gain_bound(P, q, f).max())
    assert k_needed > 0
    ok = pr.check_friction_gain(P, G, q, qd, qs, f, k_needed)
    assert ok.passed and ok.worst_residual < 0
    # with a tiny K the worst-case friction makes V̇ > 0 somewhere outside the layer
    bad = pr.check_friction_gain(P, G, q, qd, qs, f, 1e-3 * k_needed)
    assert not bad.passed
    # the certified bound from |sin α| ≥ EPS dominates the pointwise one at every such pose
    assert pr.friction_gain_certified(P, [EPS], f) >= k_needed
    assert pr.friction_gain_certified(P, [EPS], FrictionParams.none()) == 0.0
    # no friction: the bound is 0; β cancels out of it
    assert np.all(pr.friction_gain_bound(P, q, FrictionParams.none()) == 0.0)
    # twice the friction, twice the gain
    np.testing.assert_allclose(pr.friction_gain_bound(P, q, f.scaled(2.0)),
                               2 * pr.friction_gain_bound(P, q, f), rtol=1e-12)


def test_strategies_respect_margins():
    @settings(max_examples=30)
    @given(vs.robot_and_pose(), vs.task_velocities())
    def inner(rq, qd):
        p, q = rq
        m = mj.singularity_margins(p, q)
        assert float(np.min(m.sin_alpha)) >= EPS and float(m.sigma_min_u) >= EPS
        assert np.linalg.norm(qd) <= vs.MAX_TASK_SPEED + 1e-12

    inner()

    @settings(max_examples=30)
    @given(vs.perturbed_robots())
    def masses(p):
        for name in ("proximal_mass", "distal_mass", "proximal_inertia", "distal_inertia"):
            ratio = np.asarray(getattr(p, name)) / np.asarray(getattr(P, name))
            assert np.all((ratio >= 0.5 - 1e-12) & (ratio <= 1.5 + 1e-12))
        assert 0.0 <= float(p.end_effector_mass) <= 0.5

    masses()


def test_bad_inputs_raise_typed_errors():
    q = np.array([[0.2, 0.1]])
    with pytest.raises(InvalidInputError):
        pr.check_skew_symmetry(P, q, np.zeros((2, 2)))
    with pytest.raises(InvalidInputError):
        pr.check_lyapunov(P, G, q, q, q, law="eq99")
    with pytest.raises(InvalidInputError):
        pr.check_skew_symmetry(P, np.array([[np.nan, 0.1]]), np.zeros((1, 2)))
    with pytest.raises(InvalidInputError):
        pr.friction_gain_bound(P, q, "friction")  # type: ignore[arg-type]
