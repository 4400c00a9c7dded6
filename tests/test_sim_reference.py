"""The closed loop following a moving reference (redpar.sim.Reference): set points as constant references,
tracking along a circle against an independent loop and against the sampled loop's error order, the law's
two paths (component law, vmapped update), gradients against finite differences, and bad input."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from redpar import control, sim
from redpar import model_jax as mj
from redpar.errors import InvalidInputError
from redpar.params import FrictionParams, PDGains, PlantParams, RobotParams, SMCGains

ROBOT = RobotParams.paper()
PLANT = PlantParams.default()
CENTRE = np.array([0.205, 0.118])


def circle(steps: int, dt: float, radius: float = 0.02, period: float = 2.0,
           phase: float = 0.0) -> sim.Reference:
    """q_d on a circle around the centroid, with its exact q̇_d, q̈_d, sampled at t_k = k·dt."""
    t = np.arange(steps) * dt
    w = 2 * np.pi / period
    a = w * t + phase
    q = CENTRE + radius * np.stack([np.cos(a), np.sin(a)], -1)
    qd = radius * w * np.stack([-np.sin(a), np.cos(a)], -1)
    qdd = -radius * w * w * np.stack([np.cos(a), np.sin(a)], -1)
    return sim.Reference.make(q, qd, qdd)


def user_smc(p: RobotParams, gains: SMCGains) -> control.Controller:
    """The SMC's init and update without its component law: the loop's per-scenario (vmapped) path."""
    c = control.smc_controller(p, gains)
    return control.Controller(c.init, c.update)


# --------------------------------------------------------------------------- set points

#: The evaluation plant (stick–slip friction, quantisation, delay, saturation): every branch of the loop.
CFG = sim.SimConfig(duration=0.2, substeps=2, friction="stick_slip")
TARGETS = np.array([[0.30, 0.10], [0.22, 0.15]])
SC = sim.stack_scenarios([sim.Scenario.make(t, s) for t, s in zip(TARGETS, [(0.25, 0.08), (0.20, 0.12)],
                                                                     strict=True)])


def _constant(targets: np.ndarray) -> sim.Reference:
    return sim.Reference.make(np.repeat(np.asarray(targets)[..., None, :], CFG.steps, axis=-2))


@pytest.mark.parametrize("factory,gains", [(control.smc_controller, SMCGains.paper()),
                                           (control.pd_controller, PDGains.paper()),
                                           (user_smc, SMCGains.paper())], ids=["smc", "pd", "user"])
def test_constant_reference_is_the_set_point_run(factory, gains):
    run = sim.make_batch_simulator(factory, CFG)
    fixed = run(ROBOT, gains, SC)
    per_scenario = run(ROBOT, gains, SC, _constant(TARGETS))  # (B, T, 2)
    # the same float64 operations on the same values (q_d read per tick instead of once): equal to
    # rounding, and a real difference (a wrong tick, a dropped term) moves the torques by O(1) N·m
    for f in ("q", "qd", "tau_cmd", "tau"):
        np.testing.assert_allclose(np.asarray(getattr(per_scenario, f)), np.asarray(getattr(fixed, f)),
                                   rtol=0, atol=1e-12, err_msg=f)
    # one shared (T, 2) reference for a batch with one target
    same = sim.stack_scenarios([sim.Scenario.make(TARGETS[0], s) for s in [(0.25, 0.08), (0.20, 0.12)]])
    shared = run(ROBOT, gains, same, _constant(TARGETS[0]))
    np.testing.assert_allclose(np.asarray(shared.q), np.asarray(run(ROBOT, gains, same).q),
                               rtol=0, atol=1e-12)
    assert float(np.max(np.abs(np.asarray(fixed.q[:, -1] - fixed.q[:, 0])))) > 1e-3  # it moved


# --------------------------------------------------------------------------- tracking

#: The exact model in the loop: no friction, no quantisation, no saturation, no delay.
EXACT = PlantParams(drive=PLANT.drive, friction=FrictionParams.none())


def _exact_case(dt: float, cutoff_hz: float, delay: int = 0,
                duration: float = 1.0) -> tuple[sim.SimConfig, sim.Scenario, sim.Reference]:
    plant = dataclasses.replace(EXACT, drive=EXACT.drive.replace(sample_period=dt))
    cfg = sim.SimConfig(duration=duration, dt=dt, friction="none", quantize=False, saturate=False,
                        delay_steps=delay)
    ref = circle(cfg.steps, dt)
    sc = sim.Scenario.make(ref.q[-1], ref.q[0], ref.qd[0], plant=plant, velocity_cutoff_hz=cutoff_hz)
    return cfg, sc, ref


def _rms(traj: sim.Trajectory, ref: sim.Reference) -> float:
    return float(np.sqrt(np.mean(np.sum((np.asarray(traj.q) - np.asarray(ref.q)) ** 2, axis=-1))))


def test_tracking_a_circle_leaves_only_the_sampled_loops_first_order_error():
    """The law's q̇_d, q̈_d terms make the model terms cancel the known plant's dynamics: what is left is
    the sampling (the torque held over a tick, the velocity from a backward difference, both O(dt)), so
    the tracking error halves with dt.  Without the feedforward terms the law lags by millimetres at
    any dt."""
    model = EXACT.robot(ROBOT)  # the plant exactly: rotor inertia included
    ctrl = control.smc_controller(model, SMCGains.paper())
    rms = {}
    for dt in (1e-3, 5e-4):
        # f_c = 1e7 Hz: a = exp(−2π f_c dt) = 0, the raw backward difference (no filter lag, which
        # would not shrink with dt)
        cfg, sc, ref = _exact_case(dt, 1e7)
        rms[dt] = _rms(sim.simulate(ctrl, sc, cfg, reference=ref), ref)
        lagging = sim.simulate(ctrl, sc, cfg, reference=sim.Reference.make(ref.q))
        # a 2 cm circle at 0.5 Hz: 6 cm/s; the lag without feedforward is of order |q̇_d|/Λ ≈ 8 mm
        assert _rms(lagging, ref) > 3e-3
    # first order: the ratio is 2 up to the O(dt²) remainder (measured 2.03)
    assert 1.8 < rms[1e-3] / rms[5e-4] < 2.2, rms
    # and small: |q̈_d| = 4 cm/s²; the O(dt) terms act on the sliding variable with gain K β, measured
    # 1.26e-5 m at 1 kHz (a 3-fold margin)
    assert rms[1e-3] < 4e-5


def _independent_loop(model: RobotParams, gains: SMCGains, sc: sim.Scenario, ref: sim.Reference,
                      cfg: sim.SimConfig) -> np.ndarray:
    """The loop of the sim module's docstring written again with the vector API and NumPy: the SMC's own
    ``update`` on (2,) vectors, the estimator by hand, one sample of delay, and the plant integrated
    by DOP853 (``solve_ivp``, tolerances far below RK4's) under the held torque."""
    plant_robot = sc.plant.robot(sc.robot)
    ctrl = control.smc_controller(model, gains)
    update = jax.jit(lambda q, v, t, w, a: ctrl.update(ctrl.init(), q, v, t, w, a)[0])
    deriv = jax.jit(lambda x, tau: jnp.concatenate(
        [x[2:], mj.forward_dynamics(plant_robot, x[:2], x[2:], tau)]))
    a = float(np.exp(-2 * np.pi * float(sc.velocity_cutoff_hz) * cfg.dt))
    x = np.concatenate([np.asarray(sc.q0), np.asarray(sc.qd0)])
    q_prev, v = x[:2].copy(), np.zeros(2)
    tau_prev = np.zeros(3)
    qs = []
    for k in range(cfg.steps):
        qs.append(x[:2].copy())
        v = a * v + (1 - a) * (x[:2] - q_prev) / cfg.dt
        q_prev = x[:2].copy()
        tau_cmd = np.asarray(update(x[:2], v, ref.q[k], ref.qd[k], ref.qdd[k]))
        tau = tau_prev if cfg.delay_steps else tau_cmd
        tau_prev = tau_cmd
        sol = solve_ivp(lambda _t, y, tau=tau: np.asarray(deriv(jnp.asarray(y), jnp.asarray(tau))),
                        (0.0, cfg.dt), x, method="DOP853", rtol=1e-11, atol=1e-14)
        x = sol.y[:, -1]
    return np.array(qs)


def test_tracking_matches_an_independent_loop():
    """The batch loop following a circle (the estimator's 100 Hz filter, one sample of delay) against the
    same loop written independently (:func:`_independent_loop`)."""
    cfg, sc, ref = _exact_case(1e-3, 100.0, delay=1, duration=0.3)
    model = EXACT.robot(ROBOT)
    got = sim.simulate(control.smc_controller(model, SMCGains.paper()), sc, cfg, reference=ref)
    want = _independent_loop(model, SMCGains.paper(), sc, ref, cfg)
    assert float(np.max(np.linalg.norm(want - np.asarray(ref.q), axis=-1))) > 1e-5  # a real error to match
    # RK4 at h = 0.25 ms against DOP853: the open-loop comparison (tests/test_sim.py) bounds the
    # integration error by 1e-6 m over 300 ticks; the closed loop damps it (measured 3e-16)
    np.testing.assert_allclose(np.asarray(got.q), want, rtol=0, atol=1e-9)


def test_reference_per_scenario_on_both_law_paths():
    """A (B, T, 2) reference (two phases on the circle) through the component law on the batch and
    through the vmapped update of a user-built controller: the same trajectories."""
    cfg = sim.SimConfig(duration=0.3, substeps=2, friction="smooth")
    refs = [circle(cfg.steps, cfg.dt, phase=ph) for ph in (0.0, 2.0)]
    ref = sim.Reference.make(np.stack([r.q for r in refs]), np.stack([r.qd for r in refs]),
                             np.stack([r.qdd for r in refs]))
    sc = sim.stack_scenarios([sim.Scenario.make(r.q[-1], r.q[0], r.qd[0]) for r in refs])
    law = sim.simulate_batch(control.smc_controller(ROBOT, SMCGains.paper()), sc, cfg, reference=ref)
    user = sim.simulate_batch(user_smc(ROBOT, SMCGains.paper()), sc, cfg, reference=ref)
    # the same law, its Ĉ q̇_r formed as a matrix product instead of the matrix-free action: rounding
    np.testing.assert_allclose(np.asarray(user.q), np.asarray(law.q), rtol=0, atol=1e-10)
    np.testing.assert_allclose(np.asarray(user.tau_cmd), np.asarray(law.tau_cmd), rtol=0, atol=1e-9)
    # each scenario followed its own reference (within the quantised, delayed loop's few millimetres)
    err = np.linalg.norm(np.asarray(law.q) - np.asarray(ref.q), axis=-1)
    assert float(err[:, 100:].max()) < 3e-3
    single = sim.simulate(control.smc_controller(ROBOT, SMCGains.paper()),
                          jax.tree_util.tree_map(lambda x: x[1], sc), cfg, reference=refs[1])
    np.testing.assert_allclose(np.asarray(single.q), np.asarray(law.q[1]), rtol=0, atol=1e-12)


def test_gradient_through_a_reference_run_matches_finite_differences():
    """d(mean squared tracking error)/d(log gains) through the rematerialised loop (the tuner's
    differentiation mode, smooth friction) against central differences.  Without quantisation: the
    encoder's straight-through derivative (sim.measure_position) is that of another loop, O(Δ) ≈ 1e-5
    relative away."""
    cfg = sim.SimConfig(duration=0.25, substeps=2, friction="smooth", quantize=False, remat=True)
    ref = circle(cfg.steps, cfg.dt, radius=0.03)
    sc = sim.stack_scenarios([sim.Scenario.make(ref.q[-1], ref.q[0] + np.asarray(d), noise_seed=i)
                              for i, d in enumerate([(0.0, 0.0), (0.004, -0.003)])])
    run = sim.make_batch_simulator(control.smc_controller, cfg, check=False)

    def loss(u):
        g = jnp.exp(u)
        gains = SMCGains(lam=g[0:2], k=g[2:4], beta=g[4:6])
        tr = run(ROBOT, gains, sc, ref)
        return jnp.mean(jnp.sum((tr.q - ref.q[None]) ** 2, axis=-1)) * 1e6  # mm²

    u0 = jnp.log(jnp.array([7.5, 7.5, 8.0, 8.0, 20.0, 20.0]))
    val, grad = jax.jit(jax.value_and_grad(loss))(u0)
    f = jax.jit(loss)
    h = 1e-5
    fd = np.array([(float(f(u0.at[i].add(h))) - float(f(u0.at[i].add(-h)))) / (2 * h) for i in range(6)])
    grad = np.asarray(grad)
    assert np.all(np.isfinite(grad)) and float(val) > 0
    # central differences at h = 1e-5 in log-gain: truncation O(h²) ≈ 1e-10 relative and rounding
    # 1e-16·|L|/h ≈ 1e-11 relative (measured 4e-10 of the norm); 1e-7 leaves room for the loop's
    # amplification of rounding, and a wrong term (a missed tick's cotangent) is ≥ 1e-3
    np.testing.assert_allclose(grad, fd, rtol=0, atol=1e-7 * float(np.linalg.norm(fd)))
    assert float(np.linalg.norm(fd)) > 1e-3 * float(val)  # the gains matter


def test_a_tasks_sampled_reference_runs_as_it_is():
    """The task module's sampled reference (NumPy arrays with segments) goes straight into the loop:
    a 2 cm circle at 1 Hz for one period, started at rest on it, followed within a millimetre by the
    paper's SMC in the default (quantised, delayed) loop."""
    from redpar.task import parse_task, sample

    task = parse_task({"task": {"path": {"kind": "circle", "centre": [0.205, 0.118], "radius": 0.02,
                                         "period_s": 1.0, "repetitions": 1}}})
    ref = sample(task, period=1e-3)
    cfg = sim.SimConfig(duration=len(ref.q) * 1e-3, friction="smooth")
    sc = sim.Scenario.make(ref.q[-1], ref.q[0])
    tr = sim.simulate(control.smc_controller(ROBOT, SMCGains.paper()), sc, cfg, reference=ref)
    err = np.linalg.norm(np.asarray(tr.q) - ref.q, axis=-1)
    assert float(np.max(np.linalg.norm(ref.q - ref.q[0], axis=-1))) > 0.03  # it went round the circle
    # measured 0.33 mm (the quantised, delayed, filtered loop at 12.6 cm/s); without the reference's
    # q̇_d, q̈_d the same loop lags by 13 mm
    assert float(err.max()) < 1e-3, float(err.max())


# --------------------------------------------------------------------------- input


class _Sampled:
    """Any object with q, qd, qdd arrays (a task's sampled reference) is accepted."""

    def __init__(self, ref: sim.Reference) -> None:
        self.q, self.qd, self.qdd = np.asarray(ref.q), np.asarray(ref.qd), np.asarray(ref.qdd)


def test_reference_input_checks():
    cfg = sim.SimConfig(duration=0.05, friction="smooth")
    ref = circle(cfg.steps, cfg.dt)
    sc = sim.Scenario.make(ref.q[-1], ref.q[0])
    ctrl = control.smc_controller(ROBOT, SMCGains.paper())
    a = sim.simulate(ctrl, sc, cfg, reference=ref)
    b = sim.simulate(ctrl, sc, cfg, reference=_Sampled(ref))
    np.testing.assert_array_equal(np.asarray(a.q), np.asarray(b.q))
    assert sim.Reference.make(ref.q).qdd.shape == (cfg.steps, 2)
    assert not ref.batched and ref.steps == cfg.steps
    with pytest.raises(InvalidInputError, match="SimConfig.steps = 50"):
        sim.simulate(ctrl, sc, cfg, reference=circle(49, cfg.dt))
    with pytest.raises(InvalidInputError, match="simulate_batch"):
        sim.simulate(ctrl, sc, cfg, reference=sim.Reference.make(np.asarray(ref.q)[None]))
    batch = sim.stack_scenarios([sc, sc])
    with pytest.raises(InvalidInputError, match=r"\(2, 50, 2\)"):
        sim.simulate_batch(ctrl, batch, cfg, reference=sim.Reference.make(np.stack([ref.q] * 3)))
    bad = np.array(ref.q)
    bad[3, 0] = np.nan
    with pytest.raises(InvalidInputError, match="finite"):
        sim.Reference.make(bad)
    with pytest.raises(InvalidInputError, match="shape of q"):
        sim.Reference.make(ref.q, np.zeros((cfg.steps + 1, 2)))
    with pytest.raises(InvalidInputError, match=r"\(T, 2\)"):
        sim.Reference.make(np.zeros(5))
    with pytest.raises(InvalidInputError, match="q, qd and qdd"):
        sim.simulate(ctrl, sc, cfg, reference=object())
    # the erratum's controller has no tracking terms: it cannot follow a reference
    with pytest.raises(InvalidInputError, match="qd_des"):
        sim.simulate(control.smc_printed_eq28_controller(ROBOT, SMCGains.paper()), sc, cfg, reference=ref)
