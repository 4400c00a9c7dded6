"""Torque-feasible workspace: cvxpy LP (compiled once) vs the closed-form zonotope inradius."""

from __future__ import annotations

import numpy as np
import pytest

from redpar import model_jax as mj
from redpar.errors import InvalidInputError
from redpar.params import RobotParams
from redpar.verify import torque as tq

P = RobotParams.paper()
POSES = np.array([[0.205, 0.1184], [0.3, 0.1], [0.3, 0.15], [0.12, 0.08], [0.2, 0.25]])


@pytest.fixture(scope="module")
def lps():
    return {n: tq.make_force_lp(n) for n in (2, 3)}


def _support_min(jac: np.ndarray, tau_max: np.ndarray, n_dir: int = 200000) -> float:
    """Independent check: min over many unit directions of h_Z(d) = Σ τ̄_i |d·g_i| (dense sampling).

    The minimum sits at a kink of h (d ⊥ some g_k), so the sampling error is at most
    Σ‖τ̄_i g_i‖·π/n_dir."""
    ang = np.linspace(0, np.pi, n_dir, endpoint=False)
    d = np.stack([np.cos(ang), np.sin(ang)], axis=-1)
    return float(np.min(np.abs(d @ (jac * tau_max[:, None]).T).sum(axis=1)))


@pytest.mark.parametrize("arms", [(0, 1, 2), (0, 1), (0, 2), (1, 2)])
def test_closed_form_inside_lp_bracket(lps, arms):
    tau = np.array([2.0, 1.5, 1.0])
    out = tq.force_map(P, POSES, tau, arms, lps[len(arms)])
    cf, t, lower = out["closed_form"], out["lp"], out["lp_lower"]
    assert np.all(cf <= t * (1 + 1e-7)) and np.all(cf >= lower * (1 - 1e-7))
    for q, r in zip(POSES, cf, strict=True):
        jac = np.asarray(mj.jacobian_active(P, q))[list(arms)]
        # the support-function minimum over a dense direction set approaches r from above
        h = _support_min(jac, tau[list(arms)])
        bound = np.sum(np.linalg.norm(jac * tau[list(arms)][:, None], axis=1)) * np.pi / 200000
        assert r * (1 - 1e-12) <= h <= r + bound  # sampling can only overshoot, by at most `bound`


def test_lp_is_dpp_and_compiled_once(lps):
    lp = lps[3]
    assert lp.problem.is_dpp()
    # a second solve reuses the compiled problem: only parameter values change
    a = tq.solve_force_lp(lp, np.asarray(mj.jacobian_active(P, POSES[0])), np.full(3, 2.0))
    b = tq.solve_force_lp(lp, np.asarray(mj.jacobian_active(P, POSES[0])), np.full(3, 4.0))
    assert b == pytest.approx(2 * a, rel=1e-6)  # Z scales with τ̄


def test_hexagon_at_the_centroid():
    """At the centroid (mode +1,+1,+1) the distal links are 120° apart and every |sin α_i| is the
    same, so Z is a regular hexagon with generators of length g = τ̄/(L|sin α|) and inradius √3·g."""
    c = np.asarray(P.base_positions).mean(axis=0)
    d = np.linalg.norm(c - np.asarray(P.base_positions[0]))
    x = d / (2 * 0.2)
    sin_a = 2 * x * np.sqrt(1 - x**2)
    expect = np.sqrt(3.0) * 2.0 / (0.2 * sin_a)
    full = tq.force_map(P, c[None], 2.0)["closed_form"][0]
    assert full == pytest.approx(expect, rel=1e-12)
    pair = tq.force_map(P, c[None], 2.0, (0, 1))["closed_form"][0]
    assert pair == pytest.approx(expect / np.sqrt(3.0) * np.sin(np.pi / 3), rel=1e-12)  # rhombus: g·sin 60°
    assert full > pair


def test_two_arm_force_vanishes_at_its_parallel_singularity():
    # u1 ∥ u2 makes the parallelogram flat: the inradius tends to 0 as the pose approaches it
    g = np.array([[1.0, 0.0], [1.0, 1e-6]])
    assert tq.force_inradius(g, np.ones(2)) < 1e-5
    assert tq.force_inradius(np.array([[1.0, 0.0], [0.0, 1.0]]), np.ones(2)) == pytest.approx(1.0)


def test_bad_inputs_raise_typed_errors(lps):
    with pytest.raises(InvalidInputError):
        tq.solve_force_lp(lps[3], np.zeros((2, 2)), np.ones(3))
    with pytest.raises(InvalidInputError):
        tq.solve_force_lp(lps[3], np.ones((3, 2)), -np.ones(3))
    with pytest.raises(InvalidInputError):
        tq.make_force_lp(4)
    with pytest.raises(InvalidInputError):
        tq.force_map(P, np.array([[0.9, 0.9]]), 2.0)
