"""Tuning for a task (``redpar tune --task``): the training windows along the task's reference, the loss's
tracking and stop terms against an independent computation, a schedule's domain and its gains following the
reference, and the command end to end (tuned.json's ``task`` and the held-out comparison on the task, then
``redpar export --gains``).

Kept small: a 1.4 s task of two 2 cm moves, 0.4 s training windows, 8 + 2 scenarios.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from redpar import control, sim
from redpar import envelope as env
from redpar.cli import main as cli_main
from redpar.errors import InvalidInputError
from redpar.params import RobotParams, SMCGains
from redpar.task import load_task, sample, task_to_dict
from redpar.tuning import LossWeights, ScenarioSpec, loss_components, make_problem, make_scenarios
from redpar.tuning import objective as obj
from redpar.tuning import schedule as sched
from redpar.tuning import tuner as tune_mod
from tests.figure_checks import assert_figures_checked

DT = 1e-3
WINDOW_S = 0.4  # > the 0.3 s steady-state window + the 0.05 s burn-in: a stop fits in one window's loss
TASK_TOML = """\
[task]
name = "two short moves"
start = [0.205, 0.118]

[[task.targets]]
at = [0.225, 0.118]
move_s = 0.3
dwell_s = 0.4

[[task.targets]]
at = [0.215, 0.135]
move_s = 0.3
dwell_s = 0.4
"""
TRAIN = sim.SimConfig(duration=WINDOW_S, substeps=2, friction="smooth", quantize=False)
EVAL = sim.SimConfig(duration=0.4, substeps=4, friction="stick_slip")
SPEC = ScenarioSpec(n_train=8, n_heldout=2, seed=3)


@pytest.fixture(scope="module")
def task_file(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("task") / "moves.toml"
    path.write_text(TASK_TOML)
    return path


@pytest.fixture(scope="module")
def task(task_file):
    return load_task(task_file)


@pytest.fixture(scope="module")
def scenarios(task):
    return make_scenarios(SPEC, task=task, window_s=WINDOW_S, dt=DT, sse_window_s=0.3)


# --------------------------------------------------------------------------- the scenarios of a task


def test_windows_start_and_move_as_the_task_does(task, scenarios):
    ref = sample(task, DT)
    steps = int(round(WINDOW_S / DT))
    tb = scenarios.train_task
    assert tb.q.shape == (SPEC.n_train, steps, 2)
    q0 = scenarios.draws["q0"][: SPEC.n_train]
    qd0 = np.asarray(scenarios.train.qd0)
    for i, s in enumerate(tb.start_index):
        # each window is the task's reference from its start tick (the task is longer than a window)
        np.testing.assert_array_equal(tb.q[i], ref.q[s:s + steps])
        np.testing.assert_array_equal(tb.qd[i], ref.qd[s:s + steps])
        np.testing.assert_array_equal(tb.qdd[i], ref.qdd[s:s + steps])
        # it starts from the reference's state there, at most window_offset away, moving as it does
        assert np.linalg.norm(q0[i] - ref.q[s]) <= SPEC.window_offset[1] + 1e-15
        np.testing.assert_array_equal(qd0[i], ref.qd[s])
        np.testing.assert_array_equal(scenarios.draws["target"][i], ref.q[s + steps - 1])
        # the burn-in is out of the tracking term when the window starts in motion
        lead = int(round(SPEC.burn_in_s / DT)) if s > 0 else 0
        assert np.all(tb.track_weight[i, :lead] == 0) and np.all(tb.track_weight[i, lead:] == 1)
        # the stop weights are a mean over the stops in the window (each row sums to 1 or 0)
        assert tb.stop_weight[i].sum() == pytest.approx(1.0 if tb.stop_weight[i].any() else 0.0, abs=1e-12)
    # every tick of the task is in a window's loss, and so is every segment (moves and stops)
    tracked = np.zeros(len(ref.t), dtype=bool)
    stopped = np.zeros(len(ref.t), dtype=bool)
    for i, s in enumerate(tb.start_index):
        tracked[s:s + steps] |= tb.track_weight[i] > 0
        stopped[s:s + steps] |= tb.stop_weight[i] > 0
    assert tracked.all()
    kinds = {seg.kind for seg in ref.segments}
    assert {"move", "dwell"} <= kinds
    n_sse = int(round(0.3 / DT))
    assert len(ref.stops) == 2
    for seg in ref.stops:  # the last 0.3 s of each dwell is in some window's stop term, nothing else is
        assert stopped[seg.stop_index - n_sse:seg.stop_index].all()
        assert not stopped[seg.start_index:seg.stop_index - n_sse].any()
    assert stopped.sum() == 2 * n_sse
    # the held-out runs follow the whole task from its start, at rest
    held = scenarios.heldout_task
    np.testing.assert_array_equal(held.q, np.broadcast_to(ref.q, held.q.shape))
    np.testing.assert_array_equal(scenarios.draws["q0"][SPEC.n_train:], np.broadcast_to(ref.q[0], (2, 2)))
    np.testing.assert_array_equal(np.asarray(scenarios.heldout.qd0), np.zeros((2, 2)))
    np.testing.assert_allclose(held.stop_weight.sum(axis=1), 1.0, atol=1e-12)
    # the plant varies as on the default disc
    assert len(set(scenarios.draws["friction_scale"])) == SPEC.n_train + SPEC.n_heldout


def test_too_few_windows_are_refused(task):
    # 1.4 s in 0.4 s windows: 1000 / 400 -> 3 + 1 spread windows and 2 at the stops are needed
    with pytest.raises(InvalidInputError, match="do not cover"):
        make_scenarios(ScenarioSpec(n_train=3, n_heldout=1, seed=0), task=task, window_s=WINDOW_S, dt=DT)
    with pytest.raises(InvalidInputError, match="stop"):  # a window too short to hold a stop after burn-in
        make_scenarios(ScenarioSpec(n_train=40, n_heldout=1, seed=0), task=task, window_s=0.3, dt=DT)


# --------------------------------------------------------------------------- the loss


def test_tracking_and_stop_terms_equal_an_independent_computation():
    rng = np.random.default_rng(0)
    b, t, dt = 2, 60, 0.01
    ref = np.cumsum(rng.normal(0, 1e-3, (b, t, 2)), axis=1) + 0.2
    err = rng.normal(0, 2e-4, (b, t, 2))
    q = ref + err
    tau = rng.normal(0, 0.3, (b, t, 3))
    lim = np.full((b, 3), 2.0)
    w_track = np.ones((b, t))
    w_track[:, :5] = 0.0  # a burn-in
    w_stop = np.zeros((b, t))
    w_stop[0, 20:30] = 0.5 / 10  # two stops in run 0, one in run 1
    w_stop[0, 50:60] = 0.5 / 10
    w_stop[1, 40:50] = 1.0 / 10
    weights = LossWeights()
    c = loss_components(q, tau, ref, lim, weights, dt, w_track, w_stop)
    e = np.linalg.norm(err, axis=-1)
    np.testing.assert_allclose(c["track"], np.sum(e[:, 5:], axis=1) * dt, rtol=1e-9)  # 1 nm regulariser
    sse = [0.5 * (e[0, 20:30].mean() + e[0, 50:60].mean()), e[1, 40:50].mean()]
    np.testing.assert_allclose(c["sse"], sse, rtol=1e-9)
    # chattering at rest: |Δτ| between two ticks of the same stop, per second
    dtau = np.sum(np.abs(np.diff(tau, axis=1)), axis=-1)
    tv0 = (dtau[0, 20:29].sum() + dtau[0, 50:59].sum()) / (18 * dt)
    tv1 = dtau[1, 40:49].sum() / (9 * dt)
    np.testing.assert_allclose(c["tv_end"], [tv0, tv1], rtol=1e-12)
    np.testing.assert_allclose(c["effort"], np.mean(tau**2, axis=(1, 2)), rtol=1e-12)
    # the tracking errors tuned.json reports
    stops = [(20, 30), (50, 60)]
    tr = obj.tracking_errors(q, ref, stops)
    np.testing.assert_allclose(tr["rms_m"], np.sqrt(np.mean(e**2, axis=1)), rtol=1e-12)
    np.testing.assert_allclose(tr["max_m"], e.max(axis=1), rtol=1e-12)
    np.testing.assert_allclose(tr["stops_m"][:, 1], e[:, 50:60].mean(axis=1), rtol=1e-12)


def test_a_set_point_is_a_reference_at_rest_with_one_stop_at_the_end():
    rng = np.random.default_rng(1)
    b, t, dt = 3, 50, 0.01
    target = rng.uniform(0.15, 0.25, (b, 2))
    q = target[:, None, :] + rng.normal(0, 5e-4, (b, t, 2))
    tau = rng.normal(0, 1.9, (b, t, 3))  # partly over the 0.8 × 2 N·m torque margin
    lim = np.full((b, 3), 2.0)
    weights = LossWeights()
    n = int(round(weights.sse_window_s / dt))
    w_stop = np.zeros((b, t))
    w_stop[:, -n:] = 1.0 / n
    a = loss_components(q, tau, target, lim, weights, dt)
    r = loss_components(q, tau, np.repeat(target[:, None, :], t, axis=1), lim, weights, dt, np.ones((b, t)),
                        w_stop)
    for k in a:
        np.testing.assert_allclose(r[k], a[k], rtol=1e-12, err_msg=k)


# --------------------------------------------------------------------------- schedules


def test_scheduled_domain_covers_the_task(task):
    ref = sample(task, DT)
    region = env.default_region(RobotParams.paper())
    boxes = {}
    for which in tune_mod.SCHEDULE_DOMAINS:
        pb = make_problem(SPEC, space="scheduled", train_config=TRAIN, eval_config=EVAL, task=task,
                          schedule_domain=which)
        lo, hi = pb.domain
        boxes[which] = (lo, hi)
        margin = task.path_tolerance_m if which == "task" else 0.0
        assert np.all(ref.q >= lo + margin - 1e-12) and np.all(ref.q <= hi - margin + 1e-12)
        assert np.all(pb.task_points >= lo) and np.all(pb.task_points <= hi)
        # the export region clipped to the domain still holds every sample of the task
        assert env.clip_region(region, lo, hi).contains_many(ref.q).all()
        assert pb.eval_config.duration == pytest.approx(len(ref.t) * DT)
    lo_t, hi_t = boxes["task"]
    lo_r, hi_r = boxes["region"]
    assert np.all(lo_r <= lo_t + 1e-12) and np.all(hi_r >= hi_t - 1e-12)
    with pytest.raises(InvalidInputError, match="schedule_domain"):
        make_problem(SPEC, space="scheduled", train_config=TRAIN, eval_config=EVAL, task=task,
                     schedule_domain="disc")


def test_a_constant_schedule_follows_a_reference_as_the_constant_gains():
    # identity between the two controllers along a moving reference: the schedule's gains at q_d(t)
    cfg = sim.SimConfig(duration=0.08, substeps=2, friction="smooth", quantize=False)
    t = np.arange(cfg.steps) * cfg.dt
    q_ref = np.stack([0.205 + 0.05 * np.sin(t), 0.118 + 0.05 * (1 - np.cos(t))], axis=-1)
    ref = sim.Reference.make(q_ref, np.gradient(q_ref, cfg.dt, axis=0))
    scen = sim.stack_scenarios([sim.Scenario.make(target=q_ref[-1], q0=q_ref[0] + [1e-3, 0.0])] * 2)
    gains = SMCGains(lam=np.array([9.0, 6.0]), k=np.array([7.0, 9.0]), beta=np.array([35.0, 45.0]))
    model = obj.controller_model()
    a = sim.simulate_batch(control.smc_controller(model, gains), scen, cfg, check=False, reference=ref)
    schedule = sched.GainSchedule.constant(gains, np.array([0.1, 0.05]), np.array([0.3, 0.2]))
    b = sim.simulate_batch(sched.scheduled_smc_controller(model, schedule), scen, cfg, check=False,
                           reference=ref)
    np.testing.assert_allclose(np.asarray(b.q), np.asarray(a.q), rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.asarray(b.tau_cmd), np.asarray(a.tau_cmd), rtol=1e-10, atol=1e-12)


# --------------------------------------------------------------------------- the command


def test_cli_tune_task_writes_the_task_and_exports(tmp_path: Path, task_file, task, monkeypatch):
    import jsonschema

    from redpar.tuned import load_tuned, tuned_schema

    monkeypatch.setattr(tune_mod, "DEFAULT_TRAIN_CONFIG", TRAIN)
    monkeypatch.setattr(tune_mod, "DEFAULT_EVAL_CONFIG", EVAL)
    out = tmp_path / "tune"
    rc = cli_main(["tune", "--task", str(task_file), "--out", str(out), "--budget", "3", "--seed", "1",
                   "--n-train", "8", "--n-heldout", "2", "--train-duration", str(WINDOW_S), "--no-progress"])
    assert rc == 0
    doc = json.loads((out / "tuned.json").read_text())
    jsonschema.validate(doc, tuned_schema())
    assert doc["task"] == task_to_dict(task)["task"]
    tuned = load_tuned(out / "tuned.json")
    assert task_to_dict(tuned.task_record()) == task_to_dict(task)
    ref = sample(task, DT)
    for who in ("paper", "tuned"):
        h = doc["heldout"][who]
        assert 0 < h["tracking_rms_m"] <= h["tracking_max_m"] < task.path_tolerance_m
        assert [s["target_m"] for s in h["stops"]] == [list(s.target_m) for s in ref.stops]
        assert all(s["steady_state_error_m"] > 0 for s in h["stops"])
    imp = doc["heldout"]["improvement"]
    p, t = doc["heldout"]["paper"], doc["heldout"]["tuned"]
    assert imp["tracking_rms"] == pytest.approx(p["tracking_rms_m"] / t["tracking_rms_m"], rel=1e-12)
    assert doc["task_check"]["ok"] and doc["task_check"]["n_points"] >= 3
    # it still ends inside the safe envelope: β below the envelope's bound with its margin
    b = doc["beta_limit"]
    assert np.all(np.asarray(doc["gains"]["beta"]) <= np.asarray(b["beta_bound_s_per_m"]))
    assert_figures_checked(out, ["task_paths.png", "trajectories.png", "loss_curve.png",
                                 "heldout_errors.png"])
    run = json.loads((out / "tuning.json").read_text())
    assert run["task_file"] == str(task_file) and run["task"]["name"] == task.name
    assert run["task"]["n_stops"] == 2 and len(run["task"]["window_start_s"]) == 8
    assert cli_main(["export", "--gains", str(out / "tuned.json"), "--out", str(tmp_path / "a.json")]) == 0
    # bad task files: exit 3 before anything is tuned
    assert cli_main(["tune", "--task", str(tmp_path / "missing.toml"), "--out", str(out)]) == 3
    fast = tmp_path / "fast.toml"
    fast.write_text(TASK_TOML.replace("move_s = 0.3", "move_s = 0.01", 1))  # 3.75 m/s > the speed limit
    assert cli_main(["tune", "--task", str(fast), "--out", str(out)]) == 3


def test_cli_scheduled_task_tuning_exports_along_the_task(tmp_path: Path, task_file, task, monkeypatch):
    # a schedule tuned for the task: its domain covers every sample, so the export (which certifies the
    # schedule's gains at every row of the task, redpar.envelope) accepts it and carries the task
    monkeypatch.setattr(tune_mod, "DEFAULT_TRAIN_CONFIG", TRAIN)
    monkeypatch.setattr(tune_mod, "DEFAULT_EVAL_CONFIG", EVAL)
    out = tmp_path / "tune"
    rc = cli_main(["tune", "--task", str(task_file), "--space", "scheduled", "--out", str(out), "--budget",
                   "2", "--n-train", "8", "--n-heldout", "2", "--train-duration", str(WINDOW_S),
                   "--no-progress"])
    assert rc == 0
    doc = json.loads((out / "tuned.json").read_text())
    lo, hi = (np.asarray(doc["schedule"]["domain_m"][k]) for k in ("lo", "hi"))
    ref = sample(task, DT)
    assert np.all(ref.q >= lo) and np.all(ref.q <= hi)
    assert doc["task_check"]["ok"] and doc["task"] == task_to_dict(task)["task"]
    art = tmp_path / "a.json"
    assert cli_main(["export", "--gains", str(out / "tuned.json"), "--out", str(art)]) == 0
    assert json.loads(art.read_text())["controller"]["task"]["name"] == task.name
