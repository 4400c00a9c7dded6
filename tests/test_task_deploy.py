"""Export, certify and deploy a task: ``redpar export --task``, the task from tuned.json, ``redpar deploy``
following the artifact's task (and ``--task``), the path-tolerance trip, the goal tolerance at each stop, the
start-pose refusal, and the log's reference against the task's.

The deploys run on the simulated board with a virtual clock (faster than real time; the loop's arithmetic is
the real one).  The CLI is called in-process (``redpar.cli.main``) so that the certified region, the task's
sampling and the tick's set-up are paid once per module.
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pytest

from redpar.cli import main as cli_main
from redpar.deploy import LoopConfig, SimBoard, VirtualClock, deploy, load_artifact, read_log
from redpar.deploy.controller import DacCodec
from redpar.deploy.safety import SHUTDOWN, TRACKING
from redpar.params import DriveParams
from redpar.task import load_task, sample, task_to_dict

ROOT = Path(__file__).resolve().parents[1]
TASKS = ROOT / "examples" / "tasks"
CIRCLE = TASKS / "circle.toml"
#: The gains the paper's SMC uses (the tuned.json fixture carries them, with the circle as its task).
PAPER = {"lam": [7.5, 7.5], "k": [8.0, 8.0], "beta": [40.0, 40.0]}


def _errors(capsys) -> list[str]:
    return [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("redpar: error")]


@pytest.fixture(scope="module")
def tuned(tmp_path_factory) -> Path:
    """A tuned.json as ``redpar tune --task circle.toml`` writes it: gains and the ``task`` it was tuned for
    (the document of ``task_to_dict(task)["task"]``)."""
    path = tmp_path_factory.mktemp("tuned") / "tuned.json"
    doc = {"gains": PAPER, "velocity_cutoff_hz": 85.0, "task": task_to_dict(load_task(CIRCLE))["task"]}
    path.write_text(json.dumps(doc))
    return path


@pytest.fixture(scope="module")
def circle_art(tuned, tmp_path_factory) -> Path:
    """`redpar export --gains tuned.json` (no --task: the task tuned.json names)."""
    out = tmp_path_factory.mktemp("art") / "controller.json"
    assert cli_main(["export", "--gains", str(tuned), "--out", str(out)]) == 0
    return out


def _write_task(folder: Path, name: str, body: str) -> Path:
    p = folder / f"{name}.toml"
    p.write_text(body)
    return p


@pytest.mark.parametrize("name", ["circle", "line", "figure8", "points", "csv"])
def test_each_kind_exports_and_loads_with_its_task(name, tmp_path):
    """`export --task` of each example writes a version-4 artifact whose task reads back equal to the file's
    and whose reference is the task's, sample for sample; the target is where the reference starts."""
    task = load_task(TASKS / f"{name}.toml")
    out = tmp_path / "a.json"
    assert cli_main(["export", "--task", str(TASKS / f"{name}.toml"), "--out", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert doc["schema_version"] == 4
    assert doc["controller"]["task"] == task_to_dict(task)["task"]
    art = load_artifact(out)
    assert task_to_dict(art.task) == task_to_dict(task)
    ref, want = art.reference(), sample(task, art.sample_period)
    for a, b in ((ref.q, want.q), (ref.qd, want.qd), (ref.qdd, want.qdd)):
        assert np.array_equal(a, b)
    assert tuple(art.target) == pytest.approx(tuple(want.q[0]), abs=0.0)


def test_export_defaults_to_the_task_tuned_json_names(circle_art):
    art = load_artifact(circle_art)
    assert art.task is not None and art.task.kind == "path"
    assert task_to_dict(art.task) == task_to_dict(load_task(CIRCLE))
    assert art.gains.lam == pytest.approx((7.5, 7.5)) and art.gains_source == "file:tuned.json"


def test_export_of_a_set_point_tuned_json_targets_where_it_was_tuned(tmp_path):
    """A tuned.json without a task: the set point is the centre of tuning's default disc (the base centroid),
    not the paper's (0.3, 0.1), which lies outside it."""
    g = tmp_path / "tuned.json"
    g.write_text(json.dumps({"gains": PAPER, "velocity_cutoff_hz": 85.0}))
    out = tmp_path / "a.json"
    assert cli_main(["export", "--gains", str(g), "--out", str(out)]) == 0
    art = load_artifact(out)
    assert art.task is None
    from redpar.params import RobotParams

    centroid = np.asarray(RobotParams.paper().base_positions).mean(axis=0)
    assert art.target == pytest.approx(tuple(centroid), abs=1e-12)


REFUSED = {
    # a target 25 cm right of the centroid: the move leaves the certified region (with the 10 mm margin)
    "region": ("[task]\n[[task.targets]]\nat = [0.205, 0.118]\ndwell_s = 0.2\n"
               "[[task.targets]]\nat = [0.45, 0.118]\nmove_s = 1.0\ndwell_s = 0.5\n", "task.region"),
    # a 5.5 cm move in 0.2 s with a generous accel/torque budget: the minimum-jerk peak speed
    # 1.875·0.055/0.2 = 0.52 m/s exceeds the task's 0.3 m/s
    "speed": ("[task]\nmax_speed_m_s = 0.3\nmax_accel_m_s2 = 20.0\ntorque_fraction = 1.0\n"
              "[[task.targets]]\nat = [0.205, 0.118]\ndwell_s = 0.2\n"
              "[[task.targets]]\nat = [0.26, 0.118]\nmove_s = 0.2\ndwell_s = 0.5\n", "task.speed"),
    # a 5 cm move in 0.3 s (peak speed 1.875·0.05/0.3 = 0.31 m/s, accel 5.77·0.05/0.3² = 3.2 m/s², both within
    # the defaults) that needs ≈ 0.1 N·m of feed-forward, 5 % of the 2 N·m limit, with 3 % allowed
    "torque": ("[task]\ntorque_fraction = 0.03\n"
               "[[task.targets]]\nat = [0.205, 0.118]\ndwell_s = 0.2\n"
               "[[task.targets]]\nat = [0.255, 0.118]\nmove_s = 0.3\ndwell_s = 0.5\n", "task.torque"),
}


@pytest.mark.parametrize("case", sorted(REFUSED))
def test_a_task_outside_the_envelope_is_refused_with_exit_4_naming_the_sample(case, tmp_path, capsys):
    body, row = REFUSED[case]
    task = _write_task(tmp_path, case, body)
    out = tmp_path / "a.json"
    code = cli_main(["export", "--task", str(task), "--out", str(out)])
    err = _errors(capsys)
    assert code == 4 and len(err) == 1 and not out.exists()
    assert f"{row}: sample " in err[0] and "(t = " in err[0], err[0]
    # the named sample's time is its index times the period
    m = re.search(rf"{re.escape(row)}: sample (\d+) \(t = ([0-9.]+) s\)", err[0])
    assert m and float(m.group(2)) == pytest.approx(int(m.group(1)) * 1e-3, abs=5e-4)
    # --allow-unsafe ROW overrides that row, as for the other fields: what is still refused (if anything)
    # is another row
    code = cli_main(["export", "--task", str(task), "--out", str(out), "--allow-unsafe", row])
    err = _errors(capsys)
    assert (code == 0 and out.exists()) or (code == 4 and f"{row}: " not in err[0])


def test_deploy_task_is_checked_like_export(circle_art, tmp_path, capsys):
    """`deploy --task` refuses a task outside the envelope with the artifact's gains, exit 4, before any
    file is written."""
    task = _write_task(tmp_path, "far", REFUSED["region"][0])
    out = tmp_path / "run"
    code = cli_main(["deploy", "--artifact", str(circle_art), "--task", str(task), "--out", str(out),
                     "--virtual-time", "--no-plots"])
    err = _errors(capsys)
    assert code == 4 and len(err) == 1 and "task.region: sample " in err[0] and not out.exists()


@pytest.fixture(scope="module")
def circle_run(circle_art, tmp_path_factory):
    """`redpar deploy --artifact A --virtual-time --json`: the whole circle task (10 s) on the simulated
    board."""
    out = tmp_path_factory.mktemp("run") / "run"
    return out, cli_main(["deploy", "--artifact", str(circle_art), "--out", str(out), "--virtual-time",
                          "--no-plots"])


def test_deploy_follows_the_task_within_the_sliding_layer_bound(circle_run, circle_art):
    """The run lasts the task (one tick per reference row) and follows the circle within the bound of the
    SMC's boundary layer.

    Derivation: per axis the law is F_a = M(q̈_d − Λ_a ė_a) + … − K_a tanh(β_a s_a) with s_a = ė_a + Λ_a e_a.
    With the model's dynamics cancelled, M ṡ = −K tanh(β s) + d, d the unmodelled force (the plant's friction
    and rotor inertia the model does not hold, the DAC's and encoders' quantisation).  While |d_a| ≤
    K_a·tanh(1) (6.1 N for K = 8 N; the simulated plant's friction is a fraction of a newton at the end
    point), s_a cannot leave |s_a| ≤ 1/β_a, and the run starts on the reference at rest (s = 0).  Then e_a
    obeys ė + Λe = s with e(0) = 0, so |e_a| ≤ 1/(β_a Λ_a) (3.33 mm for the paper's gains) and ‖e‖ ≤ √Σ(1/(β_a
    Λ_a))² = 4.71 mm. The measured error is well under it (0.35 mm); a tick that drops the q̇_d, q̈_d terms
    lags the 0.157 m/s circle by far more (v/Λ = 21 mm), so the bound tells the two apart."""
    out, code = circle_run
    assert code == 0
    s = json.loads((out / "summary.json").read_text())
    art = load_artifact(circle_art)
    n = len(art.reference())
    assert s["stop_reason"] == "completed" and s["ticks"] == n == 10001
    bound = math.hypot(*(1.0 / (b * lam) for b, lam in zip(art.gains.beta, art.gains.lam, strict=True)))
    assert bound == pytest.approx(4.714e-3, rel=1e-3)
    tr = s["tracking"]
    assert 0.0 < tr["rms_m"] <= tr["max_m"] < bound
    assert tr["within_path_tolerance"] is True and tr["path_tolerance_m"] == 0.01
    assert [g["kind"] for g in tr["segments"]] == ["move", "path", "dwell"]
    assert sum(g["ticks"] for g in tr["segments"]) == tr["ticks"] == n
    (stop,) = s["stops"]
    assert stop["target_m"] == pytest.approx([0.255, 0.118], abs=1e-12)
    assert stop["complete"] and stop["within_goal_tolerance"] is True
    assert 0.0 <= stop["steady_state_error_m"] <= 1e-3
    assert s["task"]["samples"] == n and s["task"]["kind"] == "path"


def test_the_log_holds_the_tasks_reference_bit_for_bit(circle_run, circle_art):
    """Row by row: the log's x_d, y_d at tick k are the task's sample k (ref_index k: no missed deadline on
    the virtual clock), to the last bit."""
    out, _ = circle_run
    data = read_log(out)
    keep = (data["flags"].astype(np.int64) & SHUTDOWN) == 0
    ref = sample(load_artifact(circle_art).task, 1e-3)
    idx = data["ref_index"][keep]
    assert np.array_equal(idx, np.arange(len(ref), dtype=np.float64))
    assert np.array_equal(data["x_d"][keep], ref.q[:, 0]) and np.array_equal(data["y_d"][keep], ref.q[:, 1])


def test_redpar_log_reports_the_same_tracking_as_summary_json(circle_run, capsys):
    out, _ = circle_run
    s = json.loads((out / "summary.json").read_text())
    assert cli_main(["log", str(out), "--json"]) == 0
    lg = json.loads(capsys.readouterr().out)
    assert lg["tracking"] == s["tracking"] and lg["stops"] == s["stops"]


def test_a_plant_that_cannot_follow_trips_the_path_tolerance(circle_art, tmp_path):
    """Motors that deliver 2 % of their rated torque (the plant's torque limit 0.04 N·m): the end point falls
    behind the circle, and when ‖q̂ − q_d‖ passes the task's 10 mm path tolerance the tick writes zero and the
    run stops on a ``tracking`` safety event."""
    art = load_artifact(circle_art)
    weak = DriveParams().replace(torque_limit=0.04)
    clock = VirtualClock()
    out = tmp_path / "run"
    s = deploy(art, SimBoard(clock=clock, drive=weak), LoopConfig(duration_s=10.0, handle_signals=False),
               out_dir=out, clock=clock, plots=False)
    assert s["stop_reason"] == "safety" and s["ticks"] < 10001
    ev = s["safety_events"][-1]
    assert ev["kind"] == "tracking" and "path tolerance 10 mm" in ev["detail"]
    data = read_log(out)
    flags = data["flags"].astype(np.int64)
    trip = int(np.flatnonzero(flags & TRACKING)[0])
    err = math.hypot(data["x"][trip] - data["x_d"][trip], data["y"][trip] - data["y_d"][trip])
    before = np.hypot(data["x"][:trip] - data["x_d"][:trip], data["y"][:trip] - data["y_d"][:trip])
    assert err > 0.01 and np.all(before <= 0.01)  # it trips on the first tick beyond the tolerance
    zero = DacCodec.from_drive(art.drive).zero_code
    assert [data[f"code{i}"][trip] for i in (1, 2, 3)] == [zero] * 3  # zero volts on the trip's own tick
    assert s["sim_final_torque_nm"] == [0.0, 0.0, 0.0]
    assert s["tracking"]["within_path_tolerance"] is False


def test_the_path_tolerance_trip_is_exit_6_with_one_line(tmp_path, capsys):
    """The CLI's side of the trip: a task whose path tolerance (0.05 mm) the paper's gains cannot hold on the
    circle (they track it to ≈ 0.3 mm): one stderr line, exit 6, the summary says so."""
    body = CIRCLE.read_text().replace("[task.path]", "path_tolerance_m = 5e-5\n\n[task.path]")
    task = _write_task(tmp_path, "tight", body)
    art = tmp_path / "a.json"
    assert cli_main(["export", "--task", str(task), "--out", str(art)]) == 0
    capsys.readouterr()
    out = tmp_path / "run"
    code = cli_main(["deploy", "--artifact", str(art), "--out", str(out), "--virtual-time", "--no-plots"])
    err = _errors(capsys)
    assert code == 6 and len(err) == 1 and "tracking" in err[0] and "path tolerance 0.05 mm" in err[0]
    s = json.loads((out / "summary.json").read_text())
    assert s["stop_reason"] == "safety" and s["safety_events"][-1]["kind"] == "tracking"


def test_a_stop_outside_its_goal_tolerance_is_reported(circle_art, tmp_path, capsys):
    """`deploy --task` with a 0.1 mm goal tolerance (the paper's gains end ≈ 0.17 mm off the end point): the
    stop is reported outside it; the run itself completes (exit 0).  (The same tolerance bounds where the run
    may start, and the simulated robot starts on the task's start, within the encoders' resolution.)"""
    body = CIRCLE.read_text().replace("[task.path]", "goal_tolerance_m = 1e-4\n\n[task.path]")
    task = _write_task(tmp_path, "strict", body)
    out = tmp_path / "run"
    code = cli_main(["deploy", "--artifact", str(circle_art), "--task", str(task), "--out", str(out),
                     "--virtual-time", "--no-plots"])
    assert code == 0
    assert "OUTSIDE the goal tolerance" in capsys.readouterr().out
    (stop,) = json.loads((out / "summary.json").read_text())["stops"]
    assert stop["complete"] and stop["within_goal_tolerance"] is False and stop["steady_state_error_m"] > 1e-4


def test_a_robot_away_from_the_tasks_start_is_refused_before_any_output(circle_art, tmp_path, capsys):
    """The simulated robot 2 cm from where the circle starts (more than its 1 mm goal tolerance): exit 6,
    nothing run, the outputs never left zero."""
    out = tmp_path / "run"
    code = cli_main(["deploy", "--artifact", str(circle_art), "--out", str(out), "--virtual-time",
                     "--no-plots", "--start", "0.225,0.118"])
    err = _errors(capsys)
    assert code == 6 and len(err) == 1 and "from where the task starts" in err[0]


def test_deploy_duration_shortens_or_holds_the_task(circle_art, tmp_path):
    out = tmp_path / "run"
    assert cli_main(["deploy", "--artifact", str(circle_art), "--out", str(out), "--virtual-time",
                     "--no-plots", "--duration", "2"]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["ticks"] == 2000 and s["stops"][0]["complete"] is False
    assert s["stops"][0]["steady_state_error_m"] is None and s["stops"][0]["within_goal_tolerance"] is None


def test_virtual_time_needs_the_simulated_board(circle_art, tmp_path, capsys):
    code = cli_main(["deploy", "--artifact", str(circle_art), "--board", "comedi", "--virtual-time",
                     "--out", str(tmp_path / "r")])
    assert code == 2 and not (tmp_path / "r").exists()


@pytest.mark.parametrize("fixture", ["artifact_v1.json", "artifact_v2_schedule.json", "artifact_v3.json"])
def test_older_artifacts_load_as_set_points(fixture):
    art = load_artifact(ROOT / "tests" / "data" / fixture)
    assert art.task is None and art.reference() is None


def test_a_schedule_whose_domain_covers_the_task_exports_and_follows_it_with_its_gains(tmp_path):
    """A scheduled tuned.json over the 13 cm square about the centroid (the circle's 10 cm extent inside it
    with 15 mm to spare: the task's 10 mm margin from the region, which export clips to the domain, and the
    region's 1 mm grid) exports the circle (no sample refused), and the deploy tick's table carries the
    schedule's gains at each row's position, precomputed for every row at once, equal bit for bit to one
    evaluation per row."""
    from redpar.deploy import TickController
    from redpar.params import RobotParams, SMCGains
    from redpar.tuned import tuned_from_dict
    from redpar.tuning import schedule as sch

    centre = np.asarray(RobotParams.paper().base_positions).mean(axis=0)
    lo, hi = sch.default_domain(centre, 0.065)
    s = sch.GainSchedule.constant(SMCGains.paper(), lo, hi)
    s = s.with_log_scale(np.random.default_rng(5).normal(0.0, 0.05, (3, 2, 4, 4)))
    doc = {"gains": PAPER, "velocity_cutoff_hz": 85.0, "schedule": sch.schedule_to_dict(s),
           "task": task_to_dict(load_task(CIRCLE))["task"]}
    g = tmp_path / "tuned.json"
    g.write_text(json.dumps(doc))
    out = tmp_path / "a.json"
    assert cli_main(["export", "--gains", str(g), "--out", str(out)]) == 0
    art = load_artifact(out)
    assert art.schedule is not None and art.task is not None
    table = TickController(art).reference
    assert table.has_gains and len(table) == 10001
    sched = tuned_from_dict(doc).schedule
    for i in (0, 1234, 5000, 10000):
        gi = sched.gains_at(float(table.x[i]), float(table.y[i]))
        assert (table.lam1[i], table.lam2[i], table.k1[i], table.k2[i], table.beta1[i], table.beta2[i]) == \
            (*gi.lam, *gi.k, *gi.beta)
    # the schedule does vary along the circle: the rows are not one constant copied
    assert float(np.ptp(table.k1)) > 1e-3


@pytest.mark.parametrize("command", ["export", "deploy"])
def test_a_bad_task_file_is_exit_3_with_one_line_before_anything_is_written(command, circle_art, tmp_path,
                                                                           capsys):
    bad = _write_task(tmp_path, "bad", "[task]\n[task.path]\nkind = \"spiral\"\n")
    out = tmp_path / ("a.json" if command == "export" else "run")
    args = [command, "--task", str(bad), "--out", str(out)]
    if command == "deploy":
        args += ["--artifact", str(circle_art), "--virtual-time"]
    code = cli_main(args)
    err = _errors(capsys)
    assert code == 3 and len(err) == 1 and err[0].startswith("redpar: error: --task: ") and not out.exists()


def test_export_takes_a_target_or_a_task_not_both(tmp_path):
    out = tmp_path / "a.json"
    assert cli_main(["export", "--task", str(CIRCLE), "--target", "0.2,0.1", "--out", str(out)]) == 2
    assert not out.exists()
