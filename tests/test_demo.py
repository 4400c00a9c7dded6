"""The demo pipeline's orchestration: stage order, summary from the stages' documented JSON keys,
report.md with the figures, and the exit status (the stages themselves have their own tests)."""

from __future__ import annotations

import json
from pathlib import Path

from redpar.demo import run_demo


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
                                     "deploy", "tune"]
    assert calls[5][-4:] == ["--seed", "3", "--budget", "7"]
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
    assert [c[0] for c in calls] == ["verify", "reproduce", "excite", "excite", "identify", "tune", "export",
                                     "deploy", "tune"]
    assert "--gains" not in calls[6]
    assert summary["stages"]["tune"]["exit_code"] == 1
    assert any("FAILED(1)" in line for line in lines)


def test_demo_exports_the_tuned_json_as_tune_wrote_it(tmp_path):
    """The demo has no β cap of its own: the export stage's command line is exactly ``export --gains
    tune/tuned.json`` (tune ends inside the safe envelope: tests/test_tune_exports.py)."""
    runner, calls = _fake_runner()
    run_demo(tmp_path / "out", runner=runner, echo=lambda _: None)
    export = next(c for c in calls if c[0] == "export")
    assert export == ["export", "--gains", str(tmp_path / "out" / "tune" / "tuned.json"),
                      "--out", str(tmp_path / "out" / "controller.json")]
    import redpar.demo as demo

    assert not hasattr(demo, "_beta_within_envelope")
