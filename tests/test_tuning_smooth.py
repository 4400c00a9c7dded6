"""The smooth training objective, bounded gradients and the scheduled space of the tuner.

- the encoder's smooth model (``SimConfig(quantizer="uniform")``) and the random encoder phase of
  the scenario batch;
- truncated back-propagation (``SimConfig.gradient_window``) leaves the values alone;
- the loss's own slope agrees with the gradient (the smooth objective), where it does not with
  the rounding encoder in the loop;
- per-scenario clipping of the gradient (``TuneConfig.scenario_clip``);
- the scheduled space: the constant schedule is the constant gains, in value and (summed over the
  partition of unity) in gradient; its gains agree with :func:`redpar.tuning.schedule.evaluate`;
- L-BFGS-B's box and first step; ``redpar tune --space scheduled`` end to end.

Small batches (4 scenarios, 0.15–0.3 s) share one compiled objective per configuration.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from redpar import control, sim
from redpar.cli import main as cli_main
from redpar.errors import InvalidInputError, ParameterError
from redpar.params import DriveParams, SMCGains
from redpar.tuning import (
    ScenarioSpec,
    TuneConfig,
    evaluate,
    make_objective,
    make_problem,
    make_scenarios,
    optimise_lbfgs,
    pack,
    param_space,
    tune,
)
from redpar.tuning import objective as obj
from redpar.tuning import schedule as sched
from redpar.tuning import tuner as tune_mod
from tests.figure_checks import assert_figures_checked

#: the smooth training model at test size: smooth friction, the uniform quantiser model
SMOOTH = sim.SimConfig(duration=0.3, substeps=2, friction="smooth", quantizer="uniform")
EVAL = sim.SimConfig(duration=0.3, substeps=2, friction="stick_slip")
SPEC = ScenarioSpec(n_train=4, n_heldout=2, seed=5)


@pytest.fixture(scope="module")
def constant_problem():
    return make_problem(SPEC, space="full", train_config=SMOOTH, eval_config=EVAL)


@pytest.fixture(scope="module")
def scheduled_problem():
    return make_problem(SPEC, space="scheduled", train_config=SMOOTH, eval_config=EVAL)


# --------------------------------------------------------------------------- the encoder model


def test_uniform_quantiser_noise_is_uniform_seeded_and_per_scenario():
    u = np.asarray(sim._encoder_noise(jnp.asarray([3.0, 7.0]), 4000))  # (T, 3, 2)
    assert u.shape == (4000, 3, 2)
    assert np.all(np.abs(u) <= 0.5)
    # U(-1/2, 1/2): mean 0 (sd of the mean of 12000 draws: 0.0026) and variance 1/12
    assert abs(u.mean()) < 0.015
    assert abs(u.var() - 1 / 12) < 0.1 / 12
    # the same seed alone gives the same stream: a scenario's noise does not depend on its batch
    alone = np.asarray(sim._encoder_noise(jnp.asarray(7.0), 4000))
    np.testing.assert_array_equal(alone, u[:, :, 1])
    assert not np.allclose(u[:, :, 0], u[:, :, 1])
    # successive ticks are uncorrelated (white): lag-1 autocorrelation within 4 sd of 0
    x = u[:, 0, 0] - u[:, 0, 0].mean()
    assert abs(np.dot(x[1:], x[:-1]) / np.dot(x, x)) < 4 / np.sqrt(4000)


def test_uniform_quantiser_reads_within_half_a_count():
    """In the loop the uniform model's reading differs from the true end point by what half a
    count at each joint moves it, as the rounding encoder's does."""
    sc = make_scenarios(ScenarioSpec(n_train=3, n_heldout=1, seed=2))
    out = {}
    for qz in sim.QUANTIZERS:
        cfg = sim.SimConfig(duration=0.2, substeps=2, friction="smooth", quantizer=qz)
        tr = sim.make_batch_simulator(control.smc_controller, cfg)(obj.controller_model(), SMCGains.paper(),
                                                                  sc.train)
        out[qz] = np.abs(np.asarray(tr.q_est) - np.asarray(tr.q))
    # half a count at the coarsest encoder (250 cpr: 5e-4 rad) moves the end point by at most
    # ~ |J⁻¹|·Δ/2 ≈ 60 µm here; both models stay within that, and differ from the truth
    for qz, err in out.items():
        assert 1e-7 < err.max() < 8e-5, qz
    # the two models have the same scale of error (the uniform one is the rounding's statistics)
    assert 0.5 < out["uniform"].std() / out["round"].std() < 2.0


def test_config_and_scenario_validation():
    with pytest.raises(ParameterError):
        sim.SimConfig(quantizer="dither")
    with pytest.raises(ParameterError):
        sim.SimConfig(gradient_window=-1)
    with pytest.raises(ParameterError):
        sim.SimConfig(gradient_window=True)
    with pytest.raises(InvalidInputError):
        sim.Scenario.make(target=(0.2, 0.12), q0=(0.2, 0.13), noise_seed=-1)
    with pytest.raises(InvalidInputError):
        ScenarioSpec(encoder_phase="yes")  # type: ignore[arg-type]
    with pytest.raises(InvalidInputError):
        param_space("curved")
    assert param_space("constant") == param_space("full")


def test_encoder_phase_draws_home_offsets_within_one_count():
    spec = ScenarioSpec(n_train=6, n_heldout=2, seed=9)
    a = make_scenarios(spec)
    b = make_scenarios(dataclasses.replace(spec, encoder_phase=False))
    # the encoder's draws come from their own stream: everything else is as without them
    np.testing.assert_array_equal(a.draws["target"], b.draws["target"])
    np.testing.assert_array_equal(a.draws["friction_scale"], b.draws["friction_scale"])
    ph = a.draws["home_offset_counts"]
    assert ph.shape == (8, 3) and np.all((ph >= 0) & (ph < 1)) and np.ptp(ph) > 0.3
    np.testing.assert_array_equal(b.draws["home_offset_counts"], 0.0)
    delta = 2 * np.pi / (a.draws["encoder_cpr"] * DriveParams().gear_ratio)
    offs = np.concatenate([np.asarray(a.train.plant.drive.home_offset),
                           np.asarray(a.heldout.plant.drive.home_offset)])
    np.testing.assert_allclose(offs, ph * delta[:, None], rtol=1e-12)
    assert len(set(a.draws["noise_seed"].tolist())) == 8


def test_gradient_window_keeps_values():
    sc = make_scenarios(ScenarioSpec(n_train=2, n_heldout=1, seed=1)).train
    base = sim.SimConfig(duration=0.15, substeps=2, friction="smooth", quantizer="uniform", remat=True)
    cut = dataclasses.replace(base, gradient_window=40)
    model = obj.controller_model()

    def loss(log_k: jax.Array, cfg: sim.SimConfig) -> jax.Array:
        g = SMCGains(lam=7.5, k=8.0 * jnp.exp(log_k), beta=40.0)
        tr = sim.make_batch_simulator(control.smc_controller, cfg, check=False)(model, g, sc)
        return jnp.mean(jnp.sum((tr.q - sc.target[:, None, :]) ** 2, axis=-1))

    x = jnp.array([0.1, -0.1])
    assert float(loss(x, cut)) == float(loss(x, base))
    g_full, g_cut = np.asarray(jax.grad(loss)(x, base)), np.asarray(jax.grad(loss)(x, cut))
    assert np.all(np.isfinite(g_cut)) and np.all(np.abs(g_full) > 0)
    # the truncated derivative leaves out the state's sensitivity carried across windows: it differs
    assert np.max(np.abs(g_cut - g_full) / np.abs(g_full)) > 1e-3


# --------------------------------------------------------------------------- smoothness


def _slope_over_gradient(f, fg, theta, h):
    _, g, _ = fg(theta)
    gn = float(np.linalg.norm(g))
    d = -g / gn
    return ((f(theta + h * d)[0] - f(theta - h * d)[0]) / (2 * h)) / (-gn)


def test_smooth_objective_slope_agrees_with_gradient(constant_problem):
    """Along −∇L the loss's own slope (central differences, exact to O(h²)) is the gradient's
    within 20 % at steps 1e-3 and 1e-2 — the smooth training objective."""
    f, fg = make_objective(constant_problem)
    th = np.asarray(pack(constant_problem.space, constant_problem.reference, 100.0))
    for h in (1e-3, 1e-2):
        assert abs(_slope_over_gradient(f, fg, th, h) - 1.0) < 0.2, h


def test_scenario_clipping(constant_problem):
    f, fg = make_objective(constant_problem)  # no clipping
    _, fg_huge = make_objective(constant_problem, scenario_clip=1e12)
    _, fg_one = make_objective(constant_problem, scenario_clip=1.0)
    th = np.asarray(pack(constant_problem.space, constant_problem.reference, 100.0)) + 0.05
    v0, g0, i0 = fg(th)
    v1, g1, i1 = fg_huge(th)
    assert v0 == v1 and i1["clipped"] == 0
    np.testing.assert_allclose(g1, g0, rtol=1e-12, atol=0)
    # κ = 1: every scenario longer than the median is cut to it (4 scenarios: the 2 above the median)
    v2, g2, i2 = fg_one(th)
    assert v2 == v0 and i2["clipped"] == 2
    assert i2["scenario_grad_max_over_median"] > 1.0
    assert np.linalg.norm(g2) < np.linalg.norm(g0)
    with pytest.raises(InvalidInputError):
        TuneConfig(scenario_clip=-1.0)


# --------------------------------------------------------------------------- the scheduled space


def test_scheduled_space_is_the_constant_gains_at_zero(constant_problem, scheduled_problem):
    """c = 0 is the reference everywhere: the same loss; and since the B-splines sum to one, the
    gradient summed over a gain's coefficients is the constant space's gradient in that log gain."""
    sp = scheduled_problem.space
    assert sp.scheduled and sp.size == 97 and sp.n_basis == 16
    _, fg_c = make_objective(constant_problem)
    _, fg_s = make_objective(scheduled_problem)
    th_c = np.asarray(pack(constant_problem.space, constant_problem.reference, 100.0))
    th_s = np.asarray(pack(sp, scheduled_problem.reference, 100.0))
    np.testing.assert_array_equal(th_s[:-1], 0.0)
    vc, gc, _ = fg_c(th_c)
    vs, gs, _ = fg_s(th_s)
    assert vs == pytest.approx(vc, rel=1e-12)
    summed = gs[:-1].reshape(6, 16).sum(axis=1)
    np.testing.assert_allclose(summed, gc[:6], rtol=1e-8, atol=1e-10)
    assert gs[-1] == pytest.approx(gc[6], rel=1e-8)


def test_field_gains_match_the_schedule(scheduled_problem):
    rng = np.random.default_rng(4)
    th = rng.normal(0.0, 0.3, scheduled_problem.space.size)
    schedule, fc = tune_mod.schedule_of(scheduled_problem, th)
    assert fc == pytest.approx(np.exp(th[-1]))
    pts = np.asarray(scheduled_problem.scenarios.train.target)
    basis = sched.tensor_basis(schedule.shape, schedule.lo, schedule.hi, pts)
    g, _ = obj.field_gains(jnp.asarray(scheduled_problem.log_offset), basis, jnp.asarray(th))
    ref = sched.evaluate_many(schedule, pts)
    for f in sched.FIELDS:
        np.testing.assert_allclose(np.asarray(getattr(g, f)), ref[f], rtol=1e-12)
    with pytest.raises(InvalidInputError):
        tune_mod.schedule_of(scheduled_problem, th[:-1])


def test_evaluate_a_constant_schedule_as_its_gains(scheduled_problem):
    lo, hi = scheduled_problem.domain
    gains = SMCGains(lam=[9.0, 10.0], k=[7.0, 6.5], beta=[30.0, 33.0])
    a = evaluate(scheduled_problem, gains, 90.0)
    b = evaluate(scheduled_problem, sched.GainSchedule.constant(gains, lo, hi), 90.0)
    for key in ("loss", "steady_state_error_m", "chattering_margin_min", "max_torque_ratio"):
        assert b.summary[key] == pytest.approx(a.summary[key], rel=1e-9), key
    with pytest.raises(InvalidInputError):
        evaluate(scheduled_problem, {"lam": 1.0}, 90.0)  # type: ignore[arg-type]


def test_tune_scheduled_improves_and_stays_in_the_box(scheduled_problem):
    r = tune(scheduled_problem, TuneConfig(budget=4, progress=False))
    assert r.schedule is not None and r.run.n_evals == 4
    assert r.run.loss < r.run.history[0]["loss"]
    lo, hi = obj.theta_bounds(scheduled_problem.space)
    assert np.all((r.theta >= lo) & (r.theta <= hi)) and np.abs(r.theta[:-1]).max() > 0.05
    assert lo[0] == -obj.SCHEDULE_LOG_BOUND and hi[-1] == pytest.approx(np.log(500.0))
    # the reported gains are the schedule's at the centre of the targets
    at = sched.evaluate(r.schedule, jnp.asarray(scheduled_problem.scenarios.centre))
    np.testing.assert_allclose(r.gains.beta, np.asarray(at.beta), rtol=1e-12)


# --------------------------------------------------------------------------- L-BFGS-B


def test_lbfgs_first_step_and_box():
    """On a steep quadratic the first trial step is ``initial_step`` long (not the raw gradient,
    which would leap to the box), and the result respects the box."""
    centre = np.array([3.0, -2.0])

    def fun(th):
        d = th - centre
        return 50.0 * float(d @ d), 100.0 * d, {"diverged": 0}

    r = optimise_lbfgs(fun, np.zeros(2), steps=40, progress=False, initial_step=0.3,
                       bounds=(np.array([-1.0, -1.0]), np.array([1.0, 1.0])))
    first = np.asarray(r.history[1]["theta"])
    assert np.linalg.norm(first) == pytest.approx(0.3, rel=1e-9)
    np.testing.assert_allclose(r.theta, [1.0, -1.0], atol=1e-6)
    unbounded = optimise_lbfgs(fun, np.zeros(2), steps=40, progress=False)
    np.testing.assert_allclose(unbounded.theta, centre, atol=1e-5)


def test_theta_bounds_contain_the_reference():
    for name in ("full", "axes", "shared", "scheduled"):
        sp = param_space(name)
        lo, hi = obj.theta_bounds(sp)
        th = np.asarray(pack(sp, SMCGains.paper(), 100.0))
        assert lo.shape == hi.shape == (sp.size,) and np.all((lo < th) & (th < hi)), name


# --------------------------------------------------------------------------- CLI


def test_cli_tune_scheduled_writes_the_schedule(tmp_path: Path):
    out = tmp_path / "tune"
    rc = cli_main(["tune", "--space", "scheduled", "--out", str(out), "--budget", "2", "--n-train", "2",
                   "--n-heldout", "2", "--train-duration", "0.1", "--no-progress", "--seed", "3"])
    assert rc == 0
    doc = json.loads((out / "tuned.json").read_text())
    assert doc["space"] == "scheduled"
    assert set(doc["schedule"]) == {"basis", "domain_m", "base", "log_scale"}
    assert np.asarray(doc["schedule"]["log_scale"]["beta"]).shape == (2, 4, 4)
    chk = doc["schedule_check"]
    assert chk["n_points"] > 100 and isinstance(chk["ok"], bool) and chk["worst_ratio"] > 0
    assert (out / "schedule_map.png").stat().st_size > 10_000
    assert_figures_checked(out, ["loss_curve.png", "trajectories.png", "heldout_errors.png",
                                 "schedule_map.png"])
    # the gains a target gets, read back by `redpar gains` from the same file
    rc = cli_main(["gains", "--tuned", str(out / "tuned.json"), "--target", "0.2,0.12", "--json"])
    assert rc == 0
    # the tuned schedule exports as tune wrote it: on the certified cells inside its domain, at a default
    # target inside them, with no --allow-unsafe (tune ended inside the envelope)
    assert cli_main(["export", "--gains", str(out / "tuned.json"), "--out", str(tmp_path / "c.json")]) == 0
    art = json.loads((tmp_path / "c.json").read_text())
    assert "schedule" in art["controller"] and "allowed_unsafe" not in art


def test_schedule_spread_is_zero_for_constant_fields_and_shrinks_a_schedule():
    c = np.zeros((3, 2, 16))
    c[2, 0, :] = 0.7  # a constant shift of β_x: no spread
    # (the mean of sixteen 0.7s is 0.7 to rounding: a residue of 1e-31, not 0)
    assert float(obj.schedule_spread(jnp.append(jnp.asarray(c.ravel()), 4.6), 16)) == pytest.approx(
        0.0, abs=1e-24)
    c[1, 1, 3] += 1.6  # one coefficient of K_y 1.6 above the others: spread 1.6² (1 − 1/16)
    assert float(obj.schedule_spread(jnp.append(jnp.asarray(c.ravel()), 4.6), 16)) == pytest.approx(
        1.6**2 * (1 - 1 / 16), rel=1e-12)
    # constant gains (one basis function) never spread
    assert float(obj.schedule_spread(jnp.asarray(np.arange(7.0)), 1)) == 0.0


def test_lambda_limit_is_the_envelopes_bound():
    """The tuner's Λ bound is the envelope's (redpar.envelope.lambda_max, traced): at f_c = 14.01 Hz the
    envelope refuses Λ above 44.01 /s; above 31.8 Hz the 0.1/T bound (100 /s) rules."""
    from redpar import envelope as env

    for fc in (14.01, 31.0, 200.0):
        assert float(obj.lambda_limit(fc)) == pytest.approx(env.lambda_max(fc, 1e-3), rel=1e-15)
    assert float(obj.lambda_limit(14.01)) == pytest.approx(44.01, abs=0.005)
    assert float(obj.lambda_limit(200.0)) == pytest.approx(100.0)
    inside = obj.lambda_penalty(jnp.asarray([40.0, 41.0]), 14.01, 0.05)
    outside = obj.lambda_penalty(jnp.asarray([44.01, 30.0]), 14.01, 0.05)
    excess = 44.01 / (0.5 * 2 * np.pi * 14.01) - 0.95  # x beyond 95 % of its bound; y inside
    assert float(inside) == 0.0 and float(outside) == pytest.approx(excess**2, rel=1e-9)
