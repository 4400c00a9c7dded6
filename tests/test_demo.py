"""The demo pipeline's orchestration: stage order, summary from the stages' documented JSON keys,
report.md with the figures, and the exit status (the stages themselves have their own tests)."""

from __future__ import annotations

import json
from pathlib import Path

from redpar.demo import TASK_FILE, run_demo


def _fake_runner(fail: str | None = None):
    calls: list[list[str]] = []

    def runner(args: list[str]) -> int:
        calls.append(args)
        cmd = args[0]
        out = Path(args[args.index("--out") + 1])
        if cmd == fail:
            return 1
        if cmd == "verify":
            out.mkdir(parents=True)
            (out / "report.json").write_text(json.dumps({
                "checks": [{"name": "a", "passed": True}, {"name": "b", "passed": True}],
                "certified_region": {"description": "cells", "area_m2": 0.1043},
                "erratum_28_detected": True, "beta_limit": {"beta_max_s_per_m": [59.47, 59.47]}}))
            (out / "map.png").write_bytes(b"\x89PNG")
        elif cmd == "reproduce":
            out.mkdir(parents=True)
            (out / "reproduce.json").write_text(json.dumps({
                "pd": {"steady_state_error_m": 3.6e-3, "rms_torque_Nm": 0.06},
                "smc": {"steady_state_error_m": 1.8e-4, "rms_torque_Nm": 0.23, "chattering": 0.0}}))
        elif cmd == "tune":
            out.mkdir(parents=True)
            (out / "tuned.json").write_text(json.dumps({
                "gains": {"lam": [9.0, 9.5], "k": [10.0, 11.0], "beta": [30.0, 30.0]},
                "heldout": {"paper": {"loss": 2.0, "steady_state_error_m": 4e-4},
                            "tuned": {"loss": 0.5, "steady_state_error_m": 1e-4}}}))
        elif cmd == "identify":  # the identified plant: here the paper's robot and plant, as a parameter file
            from redpar import load_toml, save_toml
            from redpar.identify.stages import DEMO_TRUTH

            save_toml(out, **{k: v for k, v in DEMO_TRUTH.items() if k != "friction"})
            assert load_toml(out)
        elif cmd == "export":
            out.write_text("{}")
        elif cmd == "deploy":
            out.mkdir(parents=True)
            (out / "summary.json").write_text(json.dumps({
                "ticks": 10000, "overruns": 0, "lateness_us": {"p50": 3.0, "p99": 40.0},
                "compute_us": {"p50": 8.0, "p99": 20.0}, "final_error_m": 1e-4, "safety_events": []}))
        return 0

    return runner, calls


def test_demo_runs_stages_in_order_and_summarises(tmp_path):
    runner, calls = _fake_runner()
    lines: list[str] = []
    code, summary = run_demo(tmp_path / "out", seed=3, budget=7, duration=2.0, runner=runner,
                             echo=lines.append)
    assert code == 0
    assert [c[0] for c in calls] == ["verify", "reproduce", "excite", "excite", "identify", "tune", "export",
                                     "deploy", "tune", "tune", "export", "export", "deploy", "deploy"]
    assert calls[5][-4:] == ["--seed", "3", "--budget", "7"]
    # the task stages: one more tuning run (the tuning stage's, for the circle), its export and the paper's
    # gains' export of the same task, and both deployed on a virtual clock
    assert calls[9] == [*calls[5][:calls[5].index("--out") + 1], str(tmp_path / "out" / "tune_task"),
                        *calls[5][calls[5].index("--out") + 2:], "--task", str(TASK_FILE)]
    assert calls[10][calls[10].index("--gains") + 1].endswith("tune_task/tuned.json")
    lab = ["--params", str(tmp_path / "out" / "identify" / "lab.toml")]  # both for the identified plant
    assert calls[10][1:3] == lab and calls[11][:5] == ["export", *lab, "--task", str(TASK_FILE)]
    assert all("--virtual-time" in c and "--duration" not in c for c in calls[12:])
    # the last stage tunes a schedule on the same scenarios and plant, into its own folder
    assert calls[8] == [*calls[5][:calls[5].index("--out") + 1], str(tmp_path / "out" / "tune_scheduled"),
                        *calls[5][calls[5].index("--out") + 2:], "--space", "scheduled"]
    # the tuning stage tunes against the identified plant
    assert calls[5][1:3] == ["--params", str(tmp_path / "out" / "identify" / "lab.toml")]
    assert calls[7][calls[7].index("--duration") + 1] == "2"
    assert calls[6][calls[6].index("--gains") + 1].endswith("tune/tuned.json")
    assert summary["verify"]["checks_passed"] == 2 and summary["verify"]["checks_total"] == 2
    assert summary["reproduce"]["pd_steady_state_error_m"] == 3.6e-3
    assert summary["tune"]["tuned_loss"] == 0.5
    assert summary["tune_scheduled"]["tuned_loss"] == 0.5  # the fake tuner's file in tune_scheduled/
    assert summary["deploy"]["ticks"] == 10000
    text = "\n".join(lines)
    assert "3.6 mm" in text and "0.18 mm" in text and "2/2 checks passed" in text
    assert "β limit (59.5, 59.5) s/m" in text  # the verify report's beta_limit, the one every command prints
    report = (tmp_path / "out" / "report.md").read_text()
    assert "![map](verify/map.png)" in report
    assert "### Scheduled gains" in report and "steady-state error 0.1 mm (constant 0.1 mm)" in report
    assert json.loads((tmp_path / "out" / "demo.json").read_text())["tune"]["paper_loss"] == 2.0


def test_demo_reports_first_failure_and_carries_on(tmp_path):
    runner, calls = _fake_runner(fail="tune")
    lines: list[str] = []
    code, summary = run_demo(tmp_path / "out", runner=runner, echo=lines.append)
    assert code == 1
    # no tuned.json: export falls back to the paper's gains, and deploy still runs
    # no tune_task/tuned.json: the task's export and deploy of tuned gains are skipped, the paper's run stays
    assert [c[0] for c in calls] == ["verify", "reproduce", "excite", "excite", "identify", "tune", "export",
                                     "deploy", "tune", "tune", "export", "deploy"]
    assert "--gains" not in calls[6]
    assert summary["stages"]["deploy-task"]["exit_code"] == 1 and "deploy_task_paper" in calls[11][-1]
    assert summary["stages"]["tune"]["exit_code"] == 1
    assert any("FAILED(1)" in line for line in lines)


def test_demo_exports_the_tuned_json_as_tune_wrote_it(tmp_path):
    """The demo has no β cap of its own: the export stage's command line is exactly ``export --gains
    tune/tuned.json`` (tune ends inside the safe envelope: tests/test_tune_exports.py)."""
    runner, calls = _fake_runner()
    run_demo(tmp_path / "out", runner=runner, echo=lambda _: None)
    export = next(c for c in calls if c[0] == "export")
    assert export == ["export", "--params", str(tmp_path / "out" / "identify" / "lab.toml"),
                      "--gains", str(tmp_path / "out" / "tune" / "tuned.json"),
                      "--out", str(tmp_path / "out" / "controller.json")]  # for the plant it was tuned for
    import redpar.demo as demo

    assert not hasattr(demo, "_beta_within_envelope")


def test_the_task_stages_export_deploy_and_report_the_circle_for_real(tmp_path):
    """The task stages run by the real commands (export --gains of a tuned.json that names the circle, export
    --task with the paper's gains, two 10 s deploys on the simulated board's virtual clock); only the tuning
    runs (and the other stages) are faked: ``tune --task`` writes the tuned.json TASKTUNE's tuner writes,
    gains and the ``task`` document.  The summary carries both runs' tracking, and the report draws the
    paths over the reference."""
    from redpar.cli import main
    from redpar.task import load_task, task_to_dict

    fake, calls = _fake_runner()

    def runner(args: list[str]) -> int:
        out = Path(args[args.index("--out") + 1])
        if args[0] == "tune" and "--task" in args:
            calls.append(args)
            out.mkdir(parents=True)
            task = load_task(Path(args[args.index("--task") + 1]))
            (out / "tuned.json").write_text(json.dumps({
                "gains": {"lam": [9.0, 9.5], "k": [8.0, 8.0], "beta": [35.0, 35.0]},
                "velocity_cutoff_hz": 85.0,
                "task": task_to_dict(task)["task"],
                "heldout": {"paper": {"loss": 2.0}, "tuned": {"loss": 1.5}}}))
            return 0
        if "task" in out.name:  # export-task, export-task-paper, deploy-task, deploy-task-paper
            calls.append(args)
            return main([*args, "--no-plots"] if args[0] == "deploy" else args)
        return fake(args)

    out = tmp_path / "out"
    code, summary = run_demo(out, runner=runner, echo=lambda _: None)
    assert code == 0, summary["stages"]
    k = summary["task"]
    for run in (k["tuned"], k["paper"]):
        # the whole 10 s circle (one tick per reference row), followed within its 10 mm path tolerance and
        # ending inside the 1 mm goal tolerance (tests/test_task_deploy.py bounds the tracking itself)
        assert run["ticks"] == 10001 and run["stop_reason"] == "completed"
        assert 0.0 < run["rms_m"] <= run["max_m"] < 0.01
        assert len(run["stop_errors_m"]) == 1 and run["within_goal_tolerance"] == [True]
    assert k["tuned"]["rms_m"] != k["paper"]["rms_m"]  # two controllers, two runs
    assert k["gains"]["lam"] == [9.0, 9.5] and k["tuned_loss"] == 1.5
    assert json.loads((out / "controller_task.json").read_text())["controller"]["task"]["name"] == \
        "circle 5 cm at 0.5 Hz"
    report = (out / "report.md").read_text()
    assert "## 5. The lab's task: a circle" in report and "![task_paths](task_paths.png)" in report
    from tests.figure_checks import assert_figures_checked

    assert_figures_checked(out, ["task_paths.png"])
