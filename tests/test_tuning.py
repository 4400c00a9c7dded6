"""Gradient tuning (redpar.tuning): the rematerialised loop against the simulator, the gradient
against finite differences, step rejection, early stopping, determinism, the scenario batch,
the exact chattering-limit penalty, the robust aggregations, the baselines and ``redpar tune``.

Kept small (2 scenarios, 0.15 s horizons): the compiled value-and-gradient is shared through
``redpar.tuning.tuner``'s cache by every test that uses the module's problem.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from redpar import control, sim
from redpar import envelope as env
from redpar.cli import main as cli_main
from redpar.errors import InvalidInputError, TuningError
from redpar.params import DriveParams, FrictionParams, PlantParams, RobotParams, SMCGains
from redpar.tuning import (
    LossWeights,
    ScenarioSpec,
    TuneConfig,
    aggregate,
    beta_penalty,
    beta_term,
    chattering_scale,
    controller_model,
    embedding,
    evaluate,
    loss_components,
    make_objective,
    make_problem,
    make_scenarios,
    optimise,
    optimise_lbfgs,
    pack,
    param_space,
    tune,
    unpack,
)
from redpar.tuning import tuner as tune_mod
from redpar.tuning.baselines import beta_grid, nelder_mead
from redpar.tuning.objective import target_disc_grid
from redpar.verify.linear import beta_max_map
from redpar.verify.singularity import certify_region, region_contains
from tests.figure_checks import assert_figures_checked

#: Training: smooth friction, no quantisation (so that finite differences see the same smooth
#: function the gradient differentiates), 0.15 s.
TRAIN = sim.SimConfig(duration=0.15, substeps=2, friction="smooth", quantize=False)
EVAL = sim.SimConfig(duration=0.4, substeps=4, friction="stick_slip")
SCENARIO_SPEC = ScenarioSpec(n_train=2, n_heldout=2, seed=3)
#: the simulator's own loop, for the agreement checks (quantised encoders, as in deployment)
SIM_CHECK = sim.SimConfig(duration=0.1, substeps=2, friction="smooth", quantize=True)


@pytest.fixture(scope="module")
def problem():
    return make_problem(SCENARIO_SPEC, space="full", train_config=TRAIN, eval_config=EVAL)


# --------------------------------------------------------------------------- scenarios


def test_scenarios_seeded_split_and_in_range():
    spec = ScenarioSpec(n_train=5, n_heldout=4, seed=11)
    a, b = make_scenarios(spec), make_scenarios(spec)
    c = make_scenarios(ScenarioSpec(n_train=5, n_heldout=4, seed=12))
    np.testing.assert_array_equal(a.draws["target"], b.draws["target"])
    np.testing.assert_array_equal(np.asarray(a.heldout.plant.friction.coulomb),
                                  np.asarray(b.heldout.plant.friction.coulomb))
    assert not np.allclose(a.draws["target"], c.draws["target"])
    assert np.asarray(a.train.target).shape == (5, 2) and np.asarray(a.heldout.target).shape == (4, 2)
    np.testing.assert_array_equal(np.asarray(a.train.target), a.draws["target"][:5])
    np.testing.assert_array_equal(np.asarray(a.heldout.target), a.draws["target"][5:])
    d = a.draws
    assert np.all((d["friction_scale"] >= 0) & (d["friction_scale"] <= 3))
    assert np.all((d["end_effector_mass"] >= 0) & (d["end_effector_mass"] <= 0.3))
    assert np.all(np.abs(d["link_mass_scale"] - 1) <= 0.2)
    off = np.linalg.norm(d["q0"] - d["target"], axis=1)
    assert np.all((off >= 0.005 - 1e-12) & (off <= 0.02 + 1e-12))
    region = certify_region(RobotParams.paper())
    assert np.all(region_contains(region, np.concatenate([d["target"], d["q0"]])))
    # the true robots differ from the nominal one the controller uses
    np.testing.assert_allclose(np.asarray(a.train.robot.end_effector_mass), d["end_effector_mass"][:5])
    with pytest.raises(InvalidInputError):
        ScenarioSpec(friction_scale=(2.0, 1.0))


# --------------------------------------------------------------------------- the loop


def test_remat_changes_no_value_nor_gradient(problem):
    """SimConfig.remat (checkpointed tick, unrolled substeps: what tuning differentiates) gives
    the simulator's values, and the gradient reverse mode gets without it."""
    batch = jax.tree_util.tree_map(lambda x: x[:3], problem.scenarios.train)
    gains = SMCGains.paper()
    remat = dataclasses.replace(SIM_CHECK, remat=True)
    ref = sim.make_batch_simulator(control.smc_controller, SIM_CHECK)(problem.model, gains, batch)
    got = sim.make_batch_simulator(control.smc_controller, remat)(problem.model, gains, batch)
    np.testing.assert_allclose(np.asarray(got.q), np.asarray(ref.q), atol=1e-12, rtol=0)
    np.testing.assert_allclose(np.asarray(got.tau_cmd), np.asarray(ref.tau_cmd), atol=1e-10, rtol=0)
    np.testing.assert_array_equal(np.asarray(got.diverged), np.asarray(ref.diverged))

    def loss(log_k: jax.Array, cfg: sim.SimConfig) -> jax.Array:
        g = dataclasses.replace(gains, k=gains.k * jnp.exp(log_k))
        traj = sim.make_batch_simulator(control.smc_controller, cfg, check=False)(problem.model, g, batch)
        return jnp.mean(jnp.sum((traj.q - batch.target[:, None, :]) ** 2, axis=-1))

    x = jnp.array([0.1, -0.2])
    g_plain = jax.grad(loss)(x, SIM_CHECK)
    g_remat = jax.grad(loss)(x, remat)
    assert np.all(np.isfinite(np.asarray(g_plain))) and np.abs(np.asarray(g_plain)).max() > 0
    np.testing.assert_allclose(np.asarray(g_remat), np.asarray(g_plain), rtol=1e-9, atol=0)


def test_loss_terms_match_simulator_metrics(problem):
    batch = problem.scenarios.train
    traj = sim.make_batch_simulator(control.smc_controller, SIM_CHECK)(problem.model, SMCGains.paper(), batch)
    w = LossWeights(sse_window_s=0.05)
    comp = loss_components(traj.q, traj.tau_cmd, batch.target, batch.plant.drive.torque_limit, w, 1e-3)
    sse_ref = sim.steady_state_error(traj, batch.target, window_s=0.05)
    np.testing.assert_allclose(np.asarray(comp["sse"]), np.asarray(sse_ref), atol=1e-9)
    tv_ref = sim.total_variation(traj.tau_cmd)
    np.testing.assert_allclose(np.asarray(comp["tv"]), np.asarray(tv_ref), rtol=1e-12)
    tv_end_ref = sim.total_variation(traj.tau_cmd, window_s=0.05)
    np.testing.assert_allclose(np.asarray(comp["tv_end"]), np.asarray(tv_end_ref), rtol=1e-12)
    err = np.linalg.norm(np.asarray(traj.q) - np.asarray(batch.target)[:, None, :], axis=-1)
    np.testing.assert_allclose(np.asarray(comp["track"]), err.sum(axis=1) * 1e-3, rtol=1e-9)
    assert np.all(np.asarray(comp["torque"]) >= 0)


# --------------------------------------------------------------------------- objective pieces


def test_pack_unpack_round_trip():
    g = SMCGains(lam=(6.0, 9.0), k=(7.0, 8.5), beta=(20.0, 30.0))
    for name in ("axes", "full"):
        sp = param_space(name)
        g2, fc = unpack(sp, pack(sp, g, 80.0))
        for n in ("lam", "k", "beta"):
            np.testing.assert_allclose(np.asarray(getattr(g2, n)), np.asarray(getattr(g, n)), rtol=1e-14)
        assert math.isclose(float(fc), 80.0 if sp.cutoff else 100.0, rel_tol=1e-14)
    for name in ("shared", "axes", "full"):
        sp = param_space(name)
        a, b = embedding(sp, 100.0)
        th = np.linspace(0.5, 2.5, sp.size)
        g_sp, fc_sp = unpack(sp, jnp.asarray(th))
        g_full, fc_full = unpack(param_space("full"), jnp.asarray(a @ th + b))
        for n in ("lam", "k", "beta"):
            np.testing.assert_allclose(np.asarray(getattr(g_sp, n)), np.asarray(getattr(g_full, n)),
                                       rtol=1e-14)
        assert float(fc_sp) == pytest.approx(float(fc_full), rel=1e-14)
    sp = param_space("shared")
    assert sp.size == 3 and param_space("full").size == 7
    g3, _ = unpack(sp, pack(sp, SMCGains.paper()))
    np.testing.assert_allclose(np.asarray(g3.lam), [7.5, 7.5], rtol=1e-14)
    with pytest.raises(InvalidInputError):
        param_space("everything")


def test_aggregations():
    losses = jnp.asarray([1.0, 5.0, 2.0, 4.0, 3.0, 10.0, 0.5, 6.0])
    assert float(aggregate(losses, "mean")) == pytest.approx(31.5 / 8)
    assert float(aggregate(losses, "max")) == 10.0
    # CVaR_0.75 of 8 losses: mean of the worst ceil(0.25 * 8) = 2
    assert float(aggregate(losses, "cvar", 0.75)) == pytest.approx(8.0)
    assert float(aggregate(losses, "cvar", 0.5)) == pytest.approx((10 + 6 + 5 + 4) / 4)
    with pytest.raises(InvalidInputError):
        aggregate(losses, "median")


PTS = np.array([[0.205, 0.118], [0.24, 0.10], [0.17, 0.15], [0.3, 0.1]])


@pytest.fixture(scope="module")
def pen_loop():
    return env.loop_at_points(controller_model(), PTS, 1e-3)


def test_penalty_scale_is_the_envelopes_exact_limit(pen_loop):
    """The scale the loss penalises (the NumPy callback inside jit) is the envelope's s* at each point, which
    is β_max/β of :func:`redpar.verify.linear.beta_max_map` with the β limit's assumptions (an independent
    bisection on the gains themselves), depends on K·β only, and is higher for a softer axis."""
    model = controller_model()
    lam, kb = jnp.asarray(np.tile([[20.0, 35.0]], (4, 1))), jnp.asarray(np.tile([[320.0, 250.0]], (4, 1)))
    s = np.asarray(jax.jit(lambda a, b, f: chattering_scale(a, b, f, pen_loop))(lam, kb, 80.0))
    np.testing.assert_allclose(s, env.scale_at(pen_loop, np.asarray(lam), np.asarray(kb), 80.0), rtol=1e-12)
    paper = np.asarray(chattering_scale(jnp.full((4, 2), 7.5), jnp.full((4, 2), 320.0), 100.0, pen_loop))
    direct = beta_max_map(model, SMCGains.paper(), PTS, plant=model, velocity_cutoff_hz=100.0, rtol=1e-7)
    np.testing.assert_allclose(paper, direct / SMCGains.PAPER_BETA, rtol=1e-6)  # both bisect to 1e-7
    half_k = env.beta_scale(model, SMCGains(lam=7.5, k=4.0, beta=80.0), PTS, sample_period=1e-3,
                            velocity_cutoff_hz=100.0)
    np.testing.assert_allclose(half_k, paper, rtol=1e-6)
    soft_y = env.beta_scale(model, SMCGains(lam=7.5, k=(8.0, 4.0), beta=40.0), PTS, sample_period=1e-3,
                            velocity_cutoff_hz=100.0)
    assert np.all(soft_y > paper)


def test_penalty_gradient_is_the_implicit_derivative_of_the_limit(pen_loop):
    """The custom VJP of the penalty against central differences of the penalty through the envelope's
    s* bisected to 1e-11 (step 1e-4 in log; both errors below 1e-6 relative); zero where the penalty is
    inactive; the penalty itself zero inside (1 − margin)·β_max and quadratic beyond."""
    def penalty(lam, kb, fc):
        return beta_penalty(chattering_scale(lam, kb, fc, pen_loop))

    def penalty_np(lam, kb, fc):
        sc = env.scale_at(pen_loop, lam, kb, fc, rtol=1e-11)
        return float(np.sum(np.maximum(1.0 / sc - 0.9, 0.0) ** 2))

    s1 = env.scale_at(pen_loop, np.full((4, 2), 20.0), np.full((4, 2), 1.0), 60.0)  # s* of K·β = 1 N·s/m
    kb = np.tile([[1.0, 0.9]], (4, 1)) * np.min(s1) * 1.05  # beyond the limit at the worst point only
    lam = np.full((4, 2), 20.0)
    grads = jax.grad(penalty, argnums=(0, 1, 2))(jnp.asarray(lam), jnp.asarray(kb), jnp.asarray(60.0))
    h = 1e-4
    for which, base in ((0, lam), (1, kb)):
        fd = np.zeros_like(base)
        for idx in np.ndindex(base.shape):
            up, dn = base.copy(), base.copy()
            up[idx] *= math.exp(h)
            dn[idx] *= math.exp(-h)
            args_u = (up, kb, 60.0) if which == 0 else (lam, up, 60.0)
            args_d = (dn, kb, 60.0) if which == 0 else (lam, dn, 60.0)
            fd[idx] = (penalty_np(*args_u) - penalty_np(*args_d)) / (2 * h) / base[idx]
        np.testing.assert_allclose(np.asarray(grads[which]), fd, rtol=1e-3, atol=1e-9 * np.abs(fd).max())
    fd_fc = (penalty_np(lam, kb, 60.0 * math.exp(h)) - penalty_np(lam, kb,
        60.0 * math.exp(-h))) / (2 * h) / 60.0
    assert float(grads[2]) == pytest.approx(fd_fc, rel=1e-3)
    active = 1.0 / env.scale_at(pen_loop, lam, kb, 60.0) > 0.9
    assert 0 < active.sum() < 4 and np.all(np.asarray(grads[1])[~active] == 0.0)
    # the penalty: zero inside (1 − margin)·limit, quadratic beyond
    assert float(beta_penalty(jnp.asarray([2.0, 1.2]))) == 0.0
    assert float(beta_penalty(jnp.asarray([1.0 / 1.2, 2.0]))) == pytest.approx((1.2 - 0.9) ** 2, rel=1e-12)


def test_host_beta_term_is_the_traced_penalty_and_its_gradient(pen_loop):
    """:func:`beta_term` (the tuner's host-side β term, outside the compiled objective) equals the penalty of
    the traced :func:`chattering_scale` and its custom VJP at the same gains, to rounding: one definition,
    two places to evaluate it."""
    s1 = env.scale_at(pen_loop, np.full((4, 2), 20.0), np.full((4, 2), 1.0), 60.0)
    kb = np.tile([[1.0, 0.9]], (4, 1)) * np.min(s1) * 1.05  # active at the worst point only
    lam = np.full((4, 2), 20.0)

    def penalty(a, b, f):
        return beta_penalty(chattering_scale(a, b, f, pen_loop))

    want = float(penalty(jnp.asarray(lam), jnp.asarray(kb), jnp.asarray(60.0)))
    grads = jax.grad(penalty, argnums=(0, 1, 2))(jnp.asarray(lam), jnp.asarray(kb), jnp.asarray(60.0))
    value, d, scale = beta_term(lam, kb, 60.0, pen_loop, with_grad=True)
    assert want > 0 and value == pytest.approx(want, rel=1e-12)
    assert beta_term(lam, kb, 60.0, pen_loop)[0] == pytest.approx(want, rel=1e-12)
    for got, ref in zip(d, grads, strict=True):
        np.testing.assert_allclose(got, np.asarray(ref), rtol=1e-12, atol=1e-300)
    inside, d0, _ = beta_term(lam, kb * 0.5, 60.0, pen_loop, with_grad=True)  # inside the margin: zero
    assert inside == 0.0 and not np.any(d0[0]) and not np.any(d0[1]) and d0[2] == 0.0
    # bracketed by s* of nearby gains (the tuner's previous evaluation): the same value and gradient
    near = beta_term(lam * 1.002, kb * 0.998, 60.0, pen_loop, with_grad=True)
    warm = beta_term(lam * 1.002, kb * 0.998, 60.0, pen_loop, with_grad=True, guess=scale)
    np.testing.assert_allclose(warm.scale, near.scale, rtol=1e-8)
    assert warm.value == pytest.approx(near.value, rel=1e-6)
    for got, ref in zip(warm.grad, near.grad, strict=True):
        np.testing.assert_allclose(got, ref, rtol=1e-4, atol=1e-9 * np.max(np.abs(ref)))


# --------------------------------------------------------------------------- gradient


def test_gradient_matches_finite_differences(problem):
    value, value_and_grad = make_objective(problem)
    theta = np.asarray(pack(problem.space, SMCGains(lam=(8.0, 7.0), k=(7.5, 8.5), beta=(22.0, 26.0)), 90.0))
    v, g, info = value_and_grad(theta)
    assert info["diverged"] == 0
    assert v == pytest.approx(value(theta)[0], rel=1e-12)
    h = 1e-5
    fd = np.array([(value(theta + h * e)[0] - value(theta - h * e)[0]) / (2 * h) for e in np.eye(theta.size)])
    # central differences: truncation O(h²·f''') and rounding O(ε·f/h) are both < 1e-7 relative
    np.testing.assert_allclose(g, fd, rtol=2e-4, atol=1e-6 * np.max(np.abs(fd)))
    assert np.max(np.abs(g)) > 0
    # the 3-parameter space through the same compiled objective: chain rule and finite differences
    shared = dataclasses.replace(problem, space=param_space("shared"))
    value_s, vg_s = make_objective(shared)
    th_s = np.log([9.0, 7.0, 25.0])
    vs, gs, _ = vg_s(th_s)
    fds = np.array([(value_s(th_s + h * e)[0] - value_s(th_s - h * e)[0]) / (2 * h) for e in np.eye(3)])
    np.testing.assert_allclose(gs, fds, rtol=2e-4, atol=1e-6 * np.max(np.abs(fds)))


def test_tune_is_deterministic_and_reports(problem):
    cfg = TuneConfig(budget=3, progress=False, patience=10)
    a = tune(problem, cfg)
    b = tune(problem, cfg)
    np.testing.assert_array_equal(a.theta, b.theta)
    assert [h["loss"] for h in a.run.history] == [h["loss"] for h in b.run.history]
    assert a.run.n_evals == 3 and a.run.events == []
    # Adam's first step moves every coordinate by about the learning rate, downhill
    first, second = a.run.history[0], a.run.history[1]
    assert second["loss"] < first["loss"]
    np.testing.assert_allclose(np.abs(np.subtract(second["theta"], first["theta"])), cfg.learning_rate,
                               rtol=1e-3)
    assert a.run.loss == min(h["loss"] for h in a.run.history)
    ev = evaluate(problem, a.gains, a.cutoff_hz)
    assert ev.loss.shape == (2,) and np.all(np.isfinite(ev.loss))
    assert set(ev.summary) >= {"loss", "steady_state_error_m", "chattering_ok", "within_torque_limit"}


# --------------------------------------------------------------------------- the optimiser loop


def _quadratic(theta):
    return float(np.sum((theta - 1.0) ** 2)), 2.0 * (theta - 1.0), {"diverged": 0}


def test_nonfinite_gradient_rejected_never_applied():
    calls = []

    def fun(theta):
        calls.append(theta.copy())
        v, g, info = _quadratic(theta)
        if theta[0] > 0.35:  # a region where the "simulation" breaks down
            return v, np.full_like(g, np.nan), info
        return v, g, info

    res = optimise(fun, np.zeros(2), steps=12, learning_rate=0.2, progress=False, patience=100)
    assert res.events, "the non-finite gradient must be reported"
    assert all("non-finite gradient" in e["reason"] for e in res.events)
    for e in res.events:
        assert e["theta"][0] > 0.35
    # after a rejection the next point is the previous accepted point plus half the update
    i = next(k for k, h in enumerate(res.history) if not h["accepted"])
    prev, bad, retry = (np.asarray(res.history[j]["theta"]) for j in (i - 1, i, i + 1))
    np.testing.assert_allclose(retry - prev, 0.5 * (bad - prev), rtol=1e-12)
    assert all(np.all(np.isfinite(c)) for c in calls)
    assert res.theta[0] <= 0.35 and np.all(np.isfinite(res.theta))


def test_nonfinite_start_and_repeated_failures_raise():
    def nan_everywhere(theta):
        return math.nan, np.zeros_like(theta), {"diverged": 0}

    with pytest.raises(TuningError, match="starting point"):
        optimise(nan_everywhere, np.zeros(2), steps=3, progress=False)

    def diverges_after_first(theta):
        v, g, _ = _quadratic(theta)
        return v, g, {"diverged": int(np.any(theta != 0))}

    with pytest.raises(TuningError, match="consecutive"):
        optimise(diverges_after_first, np.zeros(2), steps=20, progress=False, max_rejections=3)
    # "more than max_rejections": the third rejection in a row is still retried, the fourth ends the run
    calls = []

    def counted(theta):
        calls.append(theta)
        return diverges_after_first(theta)

    with pytest.raises(TuningError, match="^tune: 4 consecutive rejected steps"):
        optimise(counted, np.zeros(2), steps=20, progress=False, max_rejections=3)
    assert len(calls) == 5  # the start, then four rejected steps
    with pytest.raises(InvalidInputError):
        optimise(_quadratic, np.array([np.nan, 0.0]), steps=3, progress=False)


def test_target_disc_grid_is_the_centre_and_its_rings():
    pts = target_disc_grid((0.2, 0.1), 0.04, rings=4, per_ring=12)
    assert pts.shape == (1 + 4 * 12, 2)
    r = np.hypot(pts[:, 0] - 0.2, pts[:, 1] - 0.1)
    assert r[0] == 0.0
    np.testing.assert_allclose(np.sort(np.unique(np.round(r[1:], 12))), [0.01, 0.02, 0.03, 0.04], atol=1e-12)
    ang = np.arctan2(pts[1:13, 1] - 0.1, pts[1:13, 0] - 0.2)  # the first ring: 12 equal steps from 0
    np.testing.assert_allclose(np.mod(np.diff(np.unwrap(ang)), 2 * np.pi), 2 * np.pi / 12, atol=1e-12)


def test_early_stopping_and_best_point():
    res = optimise(_quadratic, np.zeros(3), steps=500, learning_rate=0.1, patience=5, min_delta=1e-3,
                   progress=False)
    assert res.stop_reason == "early_stopping" and res.n_evals < 500
    np.testing.assert_allclose(res.theta, 1.0, atol=0.05)
    assert res.loss == min(h["loss"] for h in res.history)


def _ill_conditioned(theta):
    w = np.array([1.0, 10.0, 100.0])
    return float(np.sum(w * (theta - 1.0) ** 2)), 2.0 * w * (theta - 1.0), {"diverged": 0}


def test_lbfgs_converges_rejects_and_stops():
    # a condition number of 100: quasi-Newton converges in a few tens of evaluations
    res = optimise_lbfgs(_ill_conditioned, np.zeros(3), steps=60, progress=False, patience=60)
    assert res.stop_reason == "converged" and res.n_evals < 40
    np.testing.assert_allclose(res.theta, 1.0, atol=1e-5)
    assert res.loss == min(h["loss"] for h in res.history) and res.events == []
    # a region where the gradient is NaN: reported, never accepted, the search goes on below it
    def broken(theta):
        v, g, info = _ill_conditioned(theta)
        return (v, np.full_like(g, np.nan), info) if theta[0] > 0.35 else (v, g, info)

    res = optimise_lbfgs(broken, np.zeros(3), steps=30, progress=False, patience=100)
    assert res.events and all("non-finite gradient" in e["reason"] for e in res.events)
    assert all(e["theta"][0] > 0.35 for e in res.events)
    assert res.theta[0] <= 0.35 and res.loss < _ill_conditioned(np.zeros(3))[0] / 10
    for h in res.history:
        assert h["accepted"] == (h["theta"][0] <= 0.35)
    # failures and early stopping as with Adam
    with pytest.raises(TuningError, match="starting point"):
        optimise_lbfgs(lambda t: (math.nan, np.zeros_like(t), {"diverged": 0}), np.zeros(2), progress=False)
    with pytest.raises(TuningError, match="consecutive"):
        optimise_lbfgs(lambda t: (*_ill_conditioned(t)[:2], {"diverged": int(np.any(t != 0))}),
                       np.zeros(3), steps=20, progress=False, max_rejections=3)

    def flat(theta):  # a loss that never falls although the gradient says it should
        return 1.0, np.ones_like(theta), {"diverged": 0}

    res = optimise_lbfgs(flat, np.zeros(2), steps=50, progress=False, patience=4)
    assert res.stop_reason == "early_stopping" and res.n_evals == 5
    with pytest.raises(InvalidInputError):
        TuneConfig(method="bfgs")


def test_tune_with_lbfgs_is_deterministic(problem):
    cfg = TuneConfig(budget=4, progress=False, patience=10, method="lbfgs")
    a, b = tune(problem, cfg), tune(problem, cfg)
    assert [h["loss"] for h in a.run.history] == [h["loss"] for h in b.run.history]
    assert a.run.n_evals == 4 and a.run.stop_reason == "budget"
    assert a.run.loss < a.run.history[0]["loss"]  # the line search found a lower point


# --------------------------------------------------------------------------- baselines


def test_baselines_improve_on_reference(problem):
    value, _ = make_objective(problem)
    theta0 = np.asarray(pack(problem.space, problem.reference, problem.reference_cutoff_hz))
    v0 = value(theta0)[0]
    nm = nelder_mead(problem, budget=10)
    assert nm.n_evals <= 12 and nm.loss <= v0 + 1e-12
    assert nm.history[0]["loss"] == pytest.approx(v0, rel=1e-12)
    grid = beta_grid(problem, betas=[10.0, 20.0, 40.0])
    assert grid.best_loss == pytest.approx(grid.losses.min())
    i40 = 2
    assert grid.losses[i40] == pytest.approx(v0, rel=1e-12)  # β = 40 is the reference point


def test_make_problem_perturbs_the_given_robot_and_plant(problem):
    """The nominal robot and plant of make_problem reach the scenarios and the controller model."""
    paper = RobotParams.paper()
    robot = paper.replace(distal_mass=np.asarray(paper.distal_mass) * 1.5, end_effector_mass=0.1)
    plant = PlantParams(drive=DriveParams().replace(rotor_inertia=2e-6),
                        friction=FrictionParams().scaled(2.0))
    pb = make_problem(SCENARIO_SPEC, space="full", train_config=TRAIN, eval_config=EVAL, robot=robot,
                      plant=plant)
    assert pb.robot is robot and pb.plant is plant and problem.robot.to_dict() == paper.to_dict()
    # the controller's model: the given robot plus the given drive's reflected inertia N²J_m
    np.testing.assert_allclose(np.asarray(pb.model.distal_mass), np.asarray(robot.distal_mass), rtol=1e-15)
    np.testing.assert_allclose(np.asarray(pb.model.actuator_inertia),
                               np.asarray(robot.actuator_inertia) + 50.0 ** 2 * 2e-6, rtol=1e-12)
    # every scenario scales the nominal values by its recorded draws (products of floats: 1e-12)
    d = pb.scenarios.draws
    n_tr = SCENARIO_SPEC.n_train
    np.testing.assert_allclose(np.asarray(pb.scenarios.train.robot.distal_mass),
                               np.asarray(robot.distal_mass)[None, :] * d["link_mass_scale"][:n_tr, 1],
                               rtol=1e-12)
    # the payload draw is added to the nominal (e.g. identified) payload
    np.testing.assert_allclose(np.asarray(pb.scenarios.train.robot.end_effector_mass),
                               0.1 + d["end_effector_mass"][:n_tr], rtol=1e-12)
    np.testing.assert_allclose(np.asarray(pb.scenarios.heldout.plant.friction.coulomb),
                               2.0 * 0.05 * d["friction_scale"][n_tr:, None] * np.ones(3), rtol=1e-12)
    np.testing.assert_allclose(np.asarray(pb.scenarios.train.plant.drive.rotor_inertia),
                               2e-6 * d["rotor_inertia_scale"][:n_tr], rtol=1e-12)
    # the same seed draws the same poses: only the nominal values changed
    np.testing.assert_array_equal(d["target"], problem.scenarios.draws["target"])
    with pytest.raises(InvalidInputError):
        make_problem(SCENARIO_SPEC, train_config=TRAIN, eval_config=EVAL, robot="paper")  # type: ignore[arg-type]
    with pytest.raises(InvalidInputError):
        make_problem(SCENARIO_SPEC, train_config=TRAIN, eval_config=EVAL, plant=FrictionParams())  # type: ignore[arg-type]


# --------------------------------------------------------------------------- sharding


def test_batch_sharded_over_two_devices(tmp_path):
    code = textwrap.dedent("""
        import json, numpy as np, jax
        import redpar
        from redpar import sim
        from redpar.tuning import ScenarioSpec, make_problem, make_objective, pack
        cfg = sim.SimConfig(duration=0.05, substeps=1, friction="smooth", quantize=False)
        pb = make_problem(ScenarioSpec(n_train=3, n_heldout=1, seed=5), train_config=cfg, eval_config=cfg)
        leaf = pb.train.target
        value, _ = make_objective(pb)
        th = np.asarray(pack(pb.space, pb.reference, 100.0))
        v2 = value(th)[0]
        one = make_problem(ScenarioSpec(n_train=4, n_heldout=1, seed=5), train_config=cfg, eval_config=cfg,
                           devices=jax.devices()[:1])
        v1 = make_objective(one)[0](th)[0]
        print(json.dumps({"n_devices": len(jax.devices()), "n_train": int(leaf.shape[0]),
                          "leaf_devices": len(leaf.sharding.device_set), "v2": v2, "v1": v1}))
    """)
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2", JAX_PLATFORMS="cpu")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=240)
    assert out.returncode == 0, out.stderr[-2000:]
    res = json.loads(out.stdout.strip().splitlines()[-1])
    assert res["n_devices"] == 2 and res["leaf_devices"] == 2
    assert res["n_train"] == 4  # 3 rounded up to a multiple of the device count
    assert res["v2"] == pytest.approx(res["v1"], rel=1e-12)


# --------------------------------------------------------------------------- CLI


def test_cli_tune_writes_outputs(tmp_path: Path, problem, monkeypatch):
    # the module's small configurations, so that the compiled objective is shared with the tests above
    monkeypatch.setattr(tune_mod, "DEFAULT_TRAIN_CONFIG", TRAIN)
    monkeypatch.setattr(tune_mod, "DEFAULT_EVAL_CONFIG", EVAL)
    out = tmp_path / "tune"
    rc = cli_main(["tune", "--out", str(out), "--budget", "2", "--seed", "1", "--n-train", "2",
                   "--n-heldout", "2", "--train-duration", "0.15", "--no-progress"])
    assert rc == 0
    doc = json.loads((out / "tuned.json").read_text())
    for key in ("lam", "k", "beta"):
        assert len(doc["gains"][key]) == 2 and all(v > 0 for v in doc["gains"][key])
    for who in ("paper", "tuned"):
        assert doc["heldout"][who]["loss"] > 0 and doc["heldout"][who]["steady_state_error_m"] > 0
    assert doc["reference"]["gains"]["beta"] == [SMCGains.PAPER_BETA] * 2
    # the tuned-gains contract: versioned, schema-valid, read back by the one reader, inside the envelope
    import jsonschema

    from redpar.tuned import SCHEMA_VERSION, load_tuned, tuned_schema

    assert doc["schema_version"] == SCHEMA_VERSION == 2
    jsonschema.validate(doc, tuned_schema())
    tuned = load_tuned(out / "tuned.json")
    assert tuned.velocity_cutoff_hz == doc["velocity_cutoff_hz"]
    assert list(tuned.adjustments) == doc["adjustments"]
    assert doc["provenance"]["seed"] == 1 and doc["provenance"]["space"] == "full"
    b = doc["beta_limit"]
    assert np.all(np.asarray(doc["gains"]["beta"]) <= np.asarray(b["beta_bound_s_per_m"]))
    assert b["beta_limit_assumptions"]["computation_delay_samples"] == 0
    run = json.loads((out / "tuning.json").read_text())
    assert len(run["history"]) == 2 and run["space"]["names"][0] == "log_lam_x"
    for png in ("loss_curve.png", "trajectories.png", "heldout_errors.png"):
        assert (out / png).stat().st_size > 1000
    assert_figures_checked(out, ["loss_curve.png", "trajectories.png", "heldout_errors.png"])
    assert run["method"] == "adam"
    assert run["nominal"]["friction"]["coulomb"] == pytest.approx([0.05] * 3, rel=1e-12)  # the default plant
    # the L-BFGS tuner through the same command and files, on the plant of a parameter file
    lab = tmp_path / "lab.toml"
    lab.write_text("[friction]\ncoulomb = [0.07, 0.06, 0.08]\nviscous = [0.02, 0.02, 0.02]\n"
                   "[drive]\nrotor_inertia = 1.5e-6\n")
    rc = cli_main(["tune", "--out", str(out), "--budget", "3", "--seed", "1", "--n-train", "2",
                   "--n-heldout", "2", "--train-duration", "0.15", "--no-progress", "--method", "lbfgs",
                   "--params", str(lab)])
    assert rc == 0
    run = json.loads((out / "tuning.json").read_text())
    assert run["method"] == "lbfgs" and "L-BFGS" in run["optimiser"] and len(run["history"]) == 3
    assert run["best_train_loss"] == min(h["loss"] for h in run["history"] if h["accepted"])
    # the file's friction is the nominal the scenarios scale (exact: a product of two floats)
    assert run["nominal"]["friction"]["coulomb"] == pytest.approx([0.07, 0.06, 0.08], rel=1e-12)
    assert run["nominal"]["drive"]["rotor_inertia"] == pytest.approx(1.5e-6, rel=1e-12)
    assert cli_main(["tune", "--out", str(out), "--params", str(tmp_path / "missing.toml")]) == 3
    assert cli_main(["tune", "--out", str(out), "--mode", "1,2,1"]) == 3  # not a working mode
    assert cli_main(["tune", "--out", str(out), "--budget", "0"]) == 3
    assert cli_main(["tune", "--out", str(out), "--method", "newton"]) == 2


def test_acceptance_criteria():
    from types import SimpleNamespace

    from redpar.tuning.report import acceptance

    base = {"loss": 10.0, "steady_state_error_m": 3e-4, "within_torque_limit": True, "chattering_ok": False,
            "diverged": 0, "torque_variation_nm_per_s": 200.0, "torque_variation_end_max_nm_per_s": 900.0}
    good = dict(base, loss=4.0, steady_state_error_m=1e-4, chattering_ok=True,
                torque_variation_nm_per_s=20.0, torque_variation_end_max_nm_per_s=100.0)
    paper = SimpleNamespace(summary=base)
    acc = acceptance(paper, SimpleNamespace(summary=good))
    assert acc["passed"] and acc["loss_ratio"] == pytest.approx(2.5)
    assert acc["steady_state_error_ratio"] == pytest.approx(3.0)
    for change in ({"loss": 6.0}, {"steady_state_error_m": 2e-4}, {"within_torque_limit": False},
                   {"chattering_ok": False}, {"diverged": 1}, {"torque_variation_end_max_nm_per_s": 901.0}):
        assert not acceptance(paper, SimpleNamespace(summary=dict(good, **change)))["passed"], change
