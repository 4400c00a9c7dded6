"""The batched whole-model path (model_terms_batch) against the single-pose functions and the
NumPy benchmark baseline (so the baseline the benchmark times is itself checked)."""

from __future__ import annotations

import jax
import numpy as np

from benchmarks.bench_model import max_relative_difference, workspace_points
from benchmarks.numpy_model import FIELDS, model_terms_numpy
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


def test_numpy_baseline_equals_the_jax_batch():
    """The benchmark's NumPy baseline computes what model_terms_batch computes, field by field.

    Same closed forms in float64, evaluated in a different order: the differences are rounding,
    ≈ 1e-13 relative at most for the rates (Ẇ, Ĉ: products of up to five rounded factors); 1e-11
    leaves two orders of margin and still catches any wrong term (those are O(1) relative)."""
    q, qd = workspace_points(512, seed=5)
    out = batch(P, q, qd)
    for chunk in (0, 100):  # all at once, and chunks that do not divide the batch
        ref = model_terms_numpy(P, q, qd, chunk=chunk)
        assert set(ref) == set(FIELDS) == set(out._fields)
        for name in FIELDS:
            got, want = np.asarray(getattr(out, name)), ref[name]
            assert got.shape == want.shape, name
            if name == "valid":
                np.testing.assert_array_equal(got, want)
            else:
                np.testing.assert_allclose(got, want, rtol=1e-11, atol=1e-11, err_msg=name)
    assert max_relative_difference(out, ref) < 1e-11
    # the validity mask: an unreachable pose is marked, and a mismatch of masks counts as infinite
    bad = np.vstack([q[:3], [[1.0, 1.0]]])
    ref_bad = model_terms_numpy(P, bad, np.zeros_like(bad))
    np.testing.assert_array_equal(ref_bad["valid"], [True, True, True, False])
    good = model_terms_numpy(P, q[:4], np.zeros_like(bad))
    assert max_relative_difference(batch(P, bad, np.zeros_like(bad)), good) == float("inf")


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
