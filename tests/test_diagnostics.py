"""Diagnostic outputs a user reads, each against an independent value: the distribution's ``limited`` /
``saturated`` / ``scale`` (cvxpy), the check results' counts and residuals, the certified region's area and
margins (the model at the cells' probe points)."""

from __future__ import annotations

import cvxpy as cp
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from redpar import distribution as dist
from redpar import model_jax as mj
from redpar.params import FrictionParams, RobotParams, SMCGains
from redpar.verify import properties as pr
from redpar.verify import singularity as sg

P = RobotParams.paper()
_jac = jax.jit(lambda q: mj.jacobian_active(P, q))
_limit = jax.jit(dist.limit_distribution)


def _cvx_scale(jac: np.ndarray, force: np.ndarray, lim: np.ndarray) -> float:
    """The largest c ≤ 1 with Jᵀτ = cF, |τ| ≤ limit (cvxpy, Clarabel)."""
    c, tau = cp.Variable(), cp.Variable(3)
    prob = cp.Problem(cp.Maximize(c), [jac.T @ tau == c * force, cp.abs(tau) <= lim, c <= 1])
    prob.solve(solver=cp.CLARABEL)
    return float(prob.value)


@settings(max_examples=40)
@given(q=st.tuples(st.floats(0.16, 0.26), st.floats(0.07, 0.17)),
       f=st.tuples(st.floats(-8.0, 8.0), st.floats(-8.0, 8.0)).filter(lambda v: np.hypot(*v) > 0.5),
       lim=st.lists(st.floats(0.05, 1.0), min_size=3, max_size=3), lam_pref=st.floats(-1.0, 1.0))
def test_limited_and_saturated_flags_against_cvxpy(q, f, lim, lam_pref):
    """``saturated`` ⇔ the solver's largest deliverable fraction c* < 1; ``limited`` ⇔ not saturated and
    the solver's nearest feasible λ differs from the preference.  The two are exclusive: a saturated
    result scales the force, it does not report λ as merely moved (large forces here: most draws
    saturate)."""
    jac = np.asarray(_jac(jnp.asarray(q)))
    force, lim = np.asarray(f), np.asarray(lim)
    out = _limit(jac, force, lim, lam_pref)
    c_star = _cvx_scale(jac, force, lim)
    if abs(c_star - 1.0) < 1e-6:  # on the boundary the solver cannot tell
        return
    assert bool(out.saturated) == (c_star < 1.0)
    assert float(out.scale) == pytest.approx(c_star, rel=1e-6)
    if c_star < 1.0:
        assert not bool(out.limited)
        return
    a = np.asarray(mj.min_norm_distribution(jnp.asarray(jac), jnp.asarray(force)))
    n = np.asarray(mj.null_space_vector(jnp.asarray(jac)))
    lam = cp.Variable()
    prob = cp.Problem(cp.Minimize(cp.abs(lam - lam_pref)), [cp.abs(a + lam * n) <= lim])
    prob.solve(solver=cp.CLARABEL)
    moved = abs(float(lam.value) - lam_pref) > 1e-6
    if abs(float(lam.value) - lam_pref) > 1e-9 and not moved:  # within the solver's tolerance: undecided
        return
    assert bool(out.limited) == moved


def test_saturated_result_is_not_limited_at_every_preference():
    """A force no torque within the limits can deliver: saturated for every λ preference, never limited."""
    jac = _jac(jnp.asarray([0.3, 0.1]))
    force = jnp.asarray([20.0, -10.0])
    for lam_pref in (-1.0, 0.0, 0.3, 2.0):
        out = dist.limit_distribution(jac, force, 0.5, lam_pref)
        assert bool(out.saturated) and not bool(out.limited)
        c_star = _cvx_scale(np.asarray(jac), np.asarray(force), np.full(3, 0.5))
        assert float(out.scale) == pytest.approx(c_star, rel=1e-6)
    roomy = dist.limit_distribution(jac, force, 1e3, 0.3)
    assert not bool(roomy.saturated) and not bool(roomy.limited) and float(roomy.lam) == 0.3


def test_check_results_report_their_own_counts_and_worst_residual():
    """``samples`` is the number of states kept, ``worst_residual`` the largest residual (recomputed here
    from the residual function itself), ``passed`` the comparison with ``tolerance``."""
    rng = np.random.default_rng(3)
    lo, hi = sg.workspace_box(P)
    pts = rng.uniform(lo, hi, (400, 2))
    pm = sg.margins_at(P, pts)
    ok = pm.reachable & (pm.sin_alpha.min(axis=1) > 0.1) & (pm.sigma_min_u > 0.1)
    q = pts[ok][:64]
    qd = 0.2 * rng.standard_normal(q.shape)
    g = SMCGains.paper()
    q_des = q + rng.normal(scale=0.01, size=q.shape)
    # the printed law (28) fails the identity by O(1e-2): a residual well above rounding to compare
    r = pr.check_lyapunov(P, g, q, qd, q_des, "eq28_printed")
    one = jax.jit(lambda a, b, c: pr.lyapunov_residuals(P, g, a, b, c, "eq28_printed"))
    each = np.array([float(one(a, b, c)) for a, b, c in zip(q, qd, q_des, strict=True)])
    assert r.samples == len(q) and r.worst_residual == pytest.approx(each.max(), rel=1e-9)
    assert not r.passed and each.max() > r.tolerance
    # the friction check drops the states inside the layer and those faster than the speed bound
    s = np.asarray(g.lam) * (q - q_des) + qd
    keep = (np.max(np.abs(s) * np.asarray(g.beta), axis=1) >= 1.0) & (np.linalg.norm(qd, axis=1) <= 0.5)
    fr = pr.check_friction_gain(P, g, q, qd, q_des, FrictionParams(), 50.0)
    assert fr.samples == int(keep.sum()) > 0
    m = pr.check_mass_matrix(P, q, 0.1)
    lam = pr.mass_bound_claims(P, q)["mass"].rhs
    assert f"{lam.min():.4g} kg" in m.detail and m.passed


def test_certified_region_reports_area_and_margins_the_cells_have():
    reg = sg.certify_region(P, 0.1, 0.1, h0=0.016, levels=3)
    w = reg.cells[:, 2] - reg.cells[:, 0]
    assert reg.area_m2 == pytest.approx(float(np.sum(w * (reg.cells[:, 3] - reg.cells[:, 1]))), rel=1e-12)
    assert reg.finest_cell_m == pytest.approx(0.016 / 8)
    # each cell's reported lower bounds hold at its probe points and are what cell_bounds gives it
    centres = 0.5 * (reg.cells[:, :2] + reg.cells[:, 2:])
    pick = np.random.default_rng(0).choice(len(centres), 300, replace=False)
    half = 0.5 * w[pick]
    pts = sg.cell_probe_points(P, centres[pick], half)
    m = sg.margins_at(P, pts.reshape(-1, 2))
    sin_min = np.asarray(m.sin_alpha).reshape(len(pick), -1, 3).min(axis=(1, 2))
    sig_min = np.asarray(m.sigma_min_u).reshape(len(pick), -1).min(axis=1)
    assert np.all(reg.sin_lower[pick] <= sin_min) and np.all(reg.sigma_u_lower[pick] <= sig_min)
    assert np.all(reg.sin_lower[pick] >= 0.1) and np.all(reg.sigma_u_lower[pick] >= 0.1)
    b = sg.cell_bounds(P, centres[pick], half)
    # (the centres recomputed from the cells' corners differ from the quadtree's by rounding)
    np.testing.assert_allclose(reg.sin_lower[pick], b.sin_lower.min(axis=1), rtol=1e-9)
    np.testing.assert_allclose(reg.sigma_u_lower[pick], b.sigma_lower, rtol=1e-9)
