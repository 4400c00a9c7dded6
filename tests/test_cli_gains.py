"""``redpar gains --tuned tuned.json --target X,Y [--json]``: constant and scheduled gains, bad input."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from redpar.cli import main
from redpar.params import RobotParams, SMCGains
from redpar.tuning import schedule as sch

CENTRE = np.asarray(RobotParams.paper().base_positions).mean(axis=0)
LO, HI = sch.default_domain(CENTRE, 0.06)
TARGET = f"{CENTRE[0] + 0.01:.6f},{CENTRE[1] - 0.02:.6f}"
KEYS = {"lam", "k", "beta", "velocity_cutoff_hz"}

#: today's tuned.json (redpar.tuning.report.tuned_document), trimmed to what a reader may meet
CONSTANT = {
    "gains": {"lam": [9.5, 11.25], "k": [6.5, 7.0], "beta": [33.0, 29.5]},
    "velocity_cutoff_hz": 85.0,
    "reference": {"gains": {"lam": [7.5, 7.5], "k": [8.0, 8.0], "beta": [40.0, 40.0]},
                  "velocity_cutoff_hz": 100.0},
    "heldout": {"paper": {"loss": 3.0}, "tuned": {"loss": 1.0}},
    "seed": 0, "budget": 60, "space": "full",
}


def _schedule() -> sch.GainSchedule:
    c = np.random.default_rng(0).normal(0.0, 0.2, (3, 2, 4, 4))
    return sch.GainSchedule.constant(SMCGains.paper(), LO, HI).with_log_scale(c)


def _write(tmp_path, doc, name="tuned.json"):
    p = tmp_path / name
    p.write_text(doc if isinstance(doc, str) else json.dumps(doc), encoding="utf-8")
    return p


def _json(args, capsys) -> dict:
    assert main(args) == 0
    return json.loads(capsys.readouterr().out)


def test_constant_gains_json(tmp_path, capsys):
    out = _json(["gains", "--tuned", str(_write(tmp_path, CONSTANT)), "--target", TARGET, "--json"], capsys)
    assert set(out) == KEYS
    assert out == {**CONSTANT["gains"], "velocity_cutoff_hz": 85.0}  # copied exactly, no arithmetic


def test_bare_gains_object_gets_the_default_cutoff(tmp_path, capsys):
    p = _write(tmp_path, {"lam": 7.5, "k": 8.0, "beta": 40.0})
    out = _json(["gains", "--tuned", str(p), "--target", TARGET, "--json"], capsys)
    assert out == {"lam": [7.5, 7.5], "k": [8.0, 8.0], "beta": [40.0, 40.0], "velocity_cutoff_hz": 100.0}


def test_scheduled_gains_follow_the_target(tmp_path, capsys):
    s = _schedule()
    doc = {**CONSTANT, "schedule": sch.schedule_to_dict(s), "velocity_cutoff_hz": 90.0}
    p = _write(tmp_path, doc)
    got = []
    for q in (np.array([CENTRE[0] + 0.01, CENTRE[1] - 0.02]), np.array([CENTRE[0] - 0.03, CENTRE[1] + 0.04])):
        target = f"{float(q[0])!r},{float(q[1])!r}"
        out = _json(["gains", "--tuned", str(p), "--target", target, "--json"], capsys)
        assert set(out) == KEYS and out["velocity_cutoff_hz"] == 90.0
        g = sch.evaluate(s, q)
        for key in ("lam", "k", "beta"):
            # the deploy-side evaluator against the JAX one: rounding only
            np.testing.assert_allclose(out[key], np.asarray(getattr(g, key)), rtol=1e-13)
        got.append(out["k"])
    assert not np.allclose(got[0], got[1], rtol=1e-3)  # the schedule does vary over the region


def test_text_output(tmp_path, capsys):
    assert main(["gains", "--tuned", str(_write(tmp_path, CONSTANT)), "--target", TARGET]) == 0
    out = capsys.readouterr().out
    assert "constant gains" in out
    assert "lam   = [9.5, 11.25] 1/s" in out and "beta  = [33, 29.5] s/m" in out
    assert "velocity_cutoff_hz = 85 Hz" in out


def _bad_docs() -> list[tuple[str, object]]:
    sched = sch.schedule_to_dict(_schedule())
    bad_basis = {**sched, "basis": "rbf"}
    return [
        ("malformed", "{not json"),
        ("nan gain", '{"gains": {"lam": [NaN, 7.5], "k": [8, 8], "beta": [40, 40]}}'),
        ("negative gain", {"gains": {"lam": [7.5, 7.5], "k": [-8, 8], "beta": [40, 40]}}),
        ("string gain", {"gains": {"lam": "7.5", "k": [8, 8], "beta": [40, 40]}}),
        ("missing key", {"gains": {"lam": [7.5, 7.5], "k": [8, 8]}}),
        ("infinite cutoff", '{"gains": {"lam": 7.5, "k": 8, "beta": 40}, "velocity_cutoff_hz": Infinity}'),
        ("not an object", "[1, 2, 3]"),
        ("deep", "[" * 100_000 + "]" * 100_000),
        ("bad schedule", {"schedule": bad_basis}),
        ("null schedule", {"schedule": None}),
        ("huge int", '{"gains": {"lam": 1' + "0" * 400 + ', "k": 8, "beta": 40}}'),
    ]


@pytest.mark.parametrize(("label", "doc"), _bad_docs(), ids=[d[0] for d in _bad_docs()])
def test_bad_files_exit_3_with_one_line(label, doc, tmp_path, capsys):
    p = _write(tmp_path, doc)
    assert main(["gains", "--tuned", str(p), "--target", TARGET, "--json"]) == 3
    cap = capsys.readouterr()
    assert cap.out == ""
    lines = cap.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("redpar: error:") and str(p) in lines[0], label
    assert "Traceback" not in cap.err


@pytest.mark.parametrize(
    ("target", "code", "msg"),
    [
        ("0.6,0.6", 3, "outside the robot's workspace"),  # no arm reaches it
        ("nan,0.1", 3, "finite numbers"),
        ("0.2", 3, "two comma-separated"),
        ("0.2,inf", 3, "finite numbers"),
        (f"{LO[0] + 0.001},{LO[1] - 0.004}", 3, "outside the schedule's domain"),  # certified, not in the box
    ],
)
def test_bad_targets(target, code, msg, tmp_path, capsys):
    p = _write(tmp_path, {**CONSTANT, "schedule": sch.schedule_to_dict(_schedule())})
    assert main(["gains", "--tuned", str(p), "--target", target]) == code
    err = capsys.readouterr().err
    assert msg in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err


def test_missing_file_directory_and_usage(tmp_path, capsys):
    assert main(["gains", "--tuned", str(tmp_path / "nope.json"), "--target", TARGET]) == 3
    assert "no such tuned-gains file" in capsys.readouterr().err
    assert main(["gains", "--tuned", str(tmp_path), "--target", TARGET]) == 3
    assert "cannot read" in capsys.readouterr().err
    assert main(["gains", "--tuned", str(_write(tmp_path, CONSTANT))]) == 2  # --target is required
    assert "Missing option" in capsys.readouterr().err


def test_gains_outside_the_envelope_are_warned_about_with_the_beta_limit(tmp_path, capsys):
    """The gains at the target are checked against the safe envelope of the default export (the one list of
    violations export and deploy refuse): each violation is a warning line; the β limit is printed; the JSON
    keeps exactly its four keys."""
    doc = {"gains": {"lam": [7.5, 7.5], "k": [8.0, 8.0], "beta": [200.0, 200.0]}, "velocity_cutoff_hz": 100.0}
    p = _write(tmp_path, doc)
    assert main(["gains", "--tuned", str(p), "--target", TARGET]) == 0
    cap = capsys.readouterr()
    assert "warning: outside the safe envelope: beta: β = [200, 200] s/m > (1 − 0.1)·β_max" in cap.err
    assert "β limit 59.5, 59.5 s/m" in cap.out  # the paper's Λ, K: the number verify and export print
    assert set(_json(["gains", "--tuned", str(p), "--target", TARGET, "--json"], capsys)) == KEYS


def test_version_1_file_loads(capsys):
    """A tuned.json written before the contract had a version (``tests/data/tuned_v1.json``) loads as
    version 1."""
    from pathlib import Path

    from redpar.tuned import load_tuned

    path = Path(__file__).resolve().parent / "data" / "tuned_v1.json"
    t = load_tuned(path)
    assert t.schema_version == 1 and t.kind == "constant" and t.velocity_cutoff_hz == 85.0
    out = _json(["gains", "--tuned", str(path), "--target", TARGET, "--json"], capsys)
    assert out == {"lam": [9.5, 11.25], "k": [6.5, 7.0], "beta": [33.0, 29.5], "velocity_cutoff_hz": 85.0}


def test_a_schedule_covering_the_region_gives_gains_at_every_certified_target(tmp_path, capsys):
    """The region `redpar gains` accepts is the one an export carries (redpar.envelope.default_region): with a
    schedule whose domain is that region's bounding box, every one of 12 targets drawn uniformly in the
    region (seeded) gets its gains, equal to the deploy-side evaluator's; a target in the region but outside
    a smaller domain is refused naming the domain and the way out."""
    from redpar import envelope as env
    from redpar.tuned import tuned_from_dict

    region = env.default_region(RobotParams.paper())
    x0, y0, x1, y1 = region.bounds()
    wide = sch.GainSchedule.constant(SMCGains.paper(), np.array([x0, y0]), np.array([x1, y1]))
    wide = wide.with_log_scale(np.random.default_rng(3).normal(0.0, 0.1, (3, 2, 4, 4)))
    doc = {**CONSTANT, "schedule": sch.schedule_to_dict(wide)}
    p = _write(tmp_path, doc)
    table = tuned_from_dict(doc).schedule
    rng = np.random.default_rng(7)
    targets: list[tuple[float, float]] = []
    while len(targets) < 12:
        x, y = (float(v) for v in rng.uniform((x0, y0), (x1, y1)))
        if region.contains(x, y):
            targets.append((x, y))
    assert max(math.hypot(x - CENTRE[0], y - CENTRE[1]) for x, y in targets) > 0.085  # beyond the 12 cm box
    for x, y in targets:
        out = _json(["gains", "--tuned", str(p), "--target", f"{x!r},{y!r}", "--json"], capsys)
        g = table.gains_at(x, y)
        assert out["lam"] == list(g.lam) and out["k"] == list(g.k) and out["beta"] == list(g.beta)
    small = _write(tmp_path, {**CONSTANT, "schedule": sch.schedule_to_dict(_schedule())}, "small.json")
    x, y = next((x, y) for x, y in targets if not (LO[0] <= x <= HI[0] and LO[1] <= y <= HI[1]))
    assert main(["gains", "--tuned", str(small), "--target", f"{x!r},{y!r}"]) == 3
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "inside the certified region but outside the schedule's domain" in err[0]
    assert "redpar tune --task" in err[0]
