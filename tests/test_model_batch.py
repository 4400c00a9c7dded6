"""The batched whole-model path (model_terms_batch) against the single-pose functions and the
NumPy benchmark baseline (so the baseline the benchmark times is itself checked)."""

from __future__ import annotations

import jax
import numpy as np

from benchmarks.bench_model import workspace_points
from benchmarks.numpy_model import full_model_numpy
from redpar import RobotParams
from redpar import model_jax as mj

P = RobotParams.paper()
batch = jax.jit(mj.model_terms_batch)


def test_batch_equals_single_pose_functions_and_numpy():
    q, qd = workspace_points(64, seed=3)
    out = batch(P, q, qd)
    assert bool(np.all(out.valid))
    for i in (0, 17, 63):
        np.testing.assert_allclose(out.jacobian_all[i], mj.jacobian_all(P, q[i]), rtol=1e-13, atol=1e-13)
        np.testing.assert_allclose(out.jacobian_all_dot[i], mj.jacobian_all_dot(P, q[i], qd[i]),
                                   rtol=1e-13, atol=1e-12)
        np.testing.assert_allclose(out.mass[i], mj.mass_matrix_task(P, q[i]), rtol=1e-13)
        np.testing.assert_allclose(out.coriolis[i], mj.coriolis_task(P, q[i], qd[i]), rtol=1e-12, atol=1e-14)
        th, al = mj.inverse_kinematics(P, q[i])
        np.testing.assert_allclose(out.theta[i], th, atol=1e-14)
        np.testing.assert_allclose(out.alpha[i], al, atol=1e-14)
        mg = mj.singularity_margins(P, q[i])
        np.testing.assert_allclose(out.cond_j[i], mg.cond_j, rtol=1e-12)
    ref = full_model_numpy(P, q, qd)
    np.testing.assert_allclose(out.mass, ref["M"], rtol=1e-11)
    np.testing.assert_allclose(out.coriolis, ref["C"], rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(out.jacobian_all_dot, ref["Wdot"], rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(out.sigma_min_u, ref["sigma_min_u"], rtol=1e-11)


def test_batch_marks_invalid_poses_without_nan():
    q = np.array([[0.3, 0.1], [1.0, 1.0], [0.205, -0.06]])
    out = batch(P, q, np.zeros_like(q))
    np.testing.assert_array_equal(out.valid, [True, False, False])
    for leaf in jax.tree_util.tree_leaves(out):
        assert not np.any(np.isnan(np.asarray(leaf, dtype=float)))


def test_gradient_through_batch():
    q, qd = workspace_points(8, seed=1)
    g = jax.grad(lambda p: batch(p, q, qd).mass.sum())(P)
    assert float(g.end_effector_mass) == 16.0  # d/dm_e of Σ (M̂ + m_e I) entries = 2 per pose
