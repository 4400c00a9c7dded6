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
                "erratum_28_detected": True, "beta_max": 31.0}))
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


def test_demo_exports_a_tuned_beta_beyond_the_envelope_capped_just_inside_it(tmp_path):
    """The tuner's β constraint is a surrogate; where its β exceeds the artifact envelope's exact bound the
    demo exports β lowered to 0.1 % inside that bound (and says so), which then exports and loads; a β inside
    is exported as tuned."""
    import json

    import numpy as np

    from redpar.demo import _beta_within_envelope
    from redpar.deploy.artifact import build_artifact, envelope_bounds, load_artifact, save_artifact
    from redpar.params import SMCGains

    lam, k = [39.3, 40.5], [4.0, 5.4]
    base = build_artifact(gains=SMCGains(lam=lam, k=k, beta=10.0), velocity_cutoff_hz=22.0)
    bound = np.asarray(envelope_bounds(base.doc)["beta"][1], float)
    tuned = tmp_path / "tuned.json"
    capped = tmp_path / "capped.json"
    tuned.write_text(json.dumps({"gains": {"lam": lam, "k": k, "beta": (1.05 * bound).tolist()},
                                 "velocity_cutoff_hz": 22.0}))
    line = _beta_within_envelope(tuned, capped)
    assert line is not None and "exceeds the safe envelope" in line
    doc = json.loads(capped.read_text())
    # the bound depends on K·β only, up to its bisection's tolerance (rtol 1e-5 of the scale factor)
    np.testing.assert_allclose(doc["gains"]["beta"], bound * (1 - 1e-3), rtol=1e-4)
    assert doc["gains"]["lam"] == lam and doc["gains"]["k"] == k
    art = build_artifact(gains=SMCGains(**doc["gains"]), velocity_cutoff_hz=22.0)  # inside: no allow_unsafe
    save_artifact(art, tmp_path / "c.json")
    assert load_artifact(tmp_path / "c.json").content_hash == art.content_hash
    tuned.write_text(json.dumps({"gains": {"lam": lam, "k": k, "beta": (0.9 * bound).tolist()},
                                 "velocity_cutoff_hz": 22.0}))
    assert _beta_within_envelope(tuned, tmp_path / "no.json") is None and not (tmp_path / "no.json").exists()
