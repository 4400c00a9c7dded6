"""redpar.task: the task file, its sampled reference, the checks, ``redpar task check|sample``.

Layers: the profiles' analytic values (minimum jerk, the paths' speeds and shapes); the reference against
finite differences of itself; a CSV trajectory against the analytic derivative it was sampled from; the
region clearance against a brute-force distance to every empty cell; the feed-forward torque against
``model_jax.inverse_dynamics`` called pose by pose; refusals through the CLI (exit 3, the sample named);
the document's round trip, bit for bit, and its JSON Schema.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import jsonschema
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from redpar import task as T
from redpar.cli import main
from redpar.errors import InvalidInputError
from redpar.params import DriveParams, RobotParams
from redpar.task import profiles as P

EXAMPLES = Path(__file__).resolve().parents[1] / "examples" / "tasks"
#: example file -> (kind, number of stops)
EXAMPLE_KINDS = {"circle": ("path", 1), "points": ("targets", 3), "line": ("path", 1),
                 "figure8": ("path", 0), "csv": ("csv", 1)}
CENTRE = (0.205, 0.118)
DT = 1e-3


def _example(name: str) -> T.Task:
    return T.load_task(EXAMPLES / f"{name}.toml")


def _write(tmp_path: Path, text: str, name: str = "task.toml") -> Path:
    p = tmp_path / name
    p.write_text(text, encoding="utf-8")
    return p


def _run(args: list[str], capsys) -> tuple[int, str, str]:
    code = main(args)
    out, err = capsys.readouterr()
    return code, out, err


# --------------------------------------------------------------------------- the example files


@pytest.mark.parametrize("name", sorted(EXAMPLE_KINDS))
def test_example_passes_task_check(name, capsys):
    code, out, err = _run(["task", "check", str(EXAMPLES / f"{name}.toml"), "--json"], capsys)
    assert code == 0, err
    rep = json.loads(out)
    assert rep["ok"] and rep["violations"] == []
    assert rep["kind"] == EXAMPLE_KINDS[name][0]
    assert len(rep["stops_m"]) == EXAMPLE_KINDS[name][1]
    # inside the certified region with the margin at every sample, and well inside the limits
    assert rep["min_clearance_m"]["value"] >= rep["margin_m"] == 0.01
    assert rep["peak_speed_m_s"]["value"] <= 0.5 and rep["peak_accel_m_s2"]["value"] <= 5.0
    assert rep["peak_torque_fraction"]["value"] <= 0.5


def test_benchmark_examples_are_what_the_benchmarks_need():
    # a circle of radius >= 5 cm at >= 0.5 Hz; set-points >= 12 cm apart
    p = _example("circle").path
    assert p.kind == "circle" and p.radius >= 0.05 and 1.0 / p.period_s >= 0.5
    task = _example("points")
    pts = [task.start] + [g.at for g in task.targets]
    assert min(math.dist(a, b) for a, b in zip(pts[:-1], pts[1:], strict=True)) >= 0.12


def test_check_text_output_names_the_figures(capsys):
    code, out, _ = _run(["task", "check", str(EXAMPLES / "circle.toml")], capsys)
    assert code == 0
    for word in ("extent", "peak speed", "peak accel", "peak torque", "region", "ok:"):
        assert word in out
    assert "0.1571 m/s" in out  # 2π · 0.05 m / 2 s


# --------------------------------------------------------------------------- profiles, analytic


def test_minimum_jerk_profile_analytic_values():
    p0, p1, dur = np.array([0.13, 0.075]), np.array([0.28, 0.095]), 1.2
    d = p1 - p0
    u_acc = 0.5 - math.sqrt(3.0) / 6.0
    q, qd, qdd = P.min_jerk(p0, p1, dur, np.array([0.0, 0.5 * dur, dur, u_acc * dur]))
    assert np.array_equal(q[0], p0) and np.allclose(q[2], p1, rtol=0, atol=1e-16)
    assert np.allclose(q[1], 0.5 * (p0 + p1), rtol=0, atol=1e-16)
    # zero velocity and acceleration at both ends, exactly (Horner form)
    assert np.all(qd[[0, 2]] == 0.0) and np.all(qdd[[0, 2]] == 0.0)
    # peak speed 1.875 d/T at mid-move, along d; peak acceleration (10/√3) d/T² at u = ½ − √3/6
    assert np.allclose(qd[1], 1.875 * d / dur, rtol=1e-15, atol=0)
    assert np.allclose(qdd[3], (10.0 / math.sqrt(3.0)) * d / dur**2, rtol=1e-13, atol=0)
    # and these are the maxima over a fine grid
    tau = np.linspace(0.0, dur, 100_001)
    _, qd, qdd = P.min_jerk(p0, p1, dur, tau)
    assert np.hypot(*qd.T).max() == pytest.approx(1.875 * np.hypot(*d) / dur, rel=1e-12)
    assert np.hypot(*qdd.T).max() == pytest.approx(P.MIN_JERK_PEAK_ACCEL * np.hypot(*d) / dur**2, rel=1e-8)


def test_peak_speed_sets_the_move_duration():
    target = {"at": [0.28, 0.075], "peak_speed_m_s": 0.25, "dwell_s": 0.5}
    task = T.parse_task({"task": {"start": [0.13, 0.075], "targets": [target]}})
    ref = T.sample(task)
    move = ref.segments[0]
    assert move.kind == "move"
    assert ref.t[move.stop_index] == pytest.approx(1.875 * 0.15 / 0.25, abs=DT)
    assert np.hypot(*ref.qd.T).max() == pytest.approx(0.25, rel=1e-5)  # the grid misses the peak by < ½ ms


def test_circle_speed_on_the_steady_part_is_2_pi_r_over_period():
    task = _example("circle")
    ref = T.sample(task)
    p = task.path
    seg = next(s for s in ref.segments if s.kind == "path")
    t0 = ref.t[seg.start_index]
    steady = (ref.t >= t0 + p.ramp_s) & (ref.t <= t0 + p.repetitions * p.period_s)
    assert steady.sum() > 1000
    speed = np.hypot(*ref.qd[steady].T)
    assert np.allclose(speed, 2 * math.pi * p.radius / p.period_s, rtol=1e-12, atol=0)
    # every path sample on the circle; the centripetal acceleration ω²r on the steady part
    r = np.hypot(*(ref.q[seg.slice] - np.asarray(p.centre)).T)
    assert np.allclose(r, p.radius, rtol=0, atol=1e-15)
    assert np.allclose(np.hypot(*ref.qdd[steady].T), (2 * math.pi / p.period_s) ** 2 * p.radius, rtol=1e-12)
    # the ramp: speed rising from rest to the steady value, never beyond it
    ramp = ref.t[seg.slice] - t0 < p.ramp_s
    s_ramp = np.hypot(*ref.qd[seg.slice][ramp].T)
    assert s_ramp[0] == 0.0 and np.all(np.diff(s_ramp) >= 0)


def test_line_and_figure8_shapes():
    line = _example("line")
    ref = T.sample(line)
    p = line.path
    d = np.array([math.cos(math.radians(p.direction_deg)), math.sin(math.radians(p.direction_deg))])
    rel = ref.q - np.asarray(p.centre)
    assert np.allclose(rel[:, 0] * d[1] - rel[:, 1] * d[0], 0.0, atol=1e-15)  # on the line
    along = rel @ d
    assert along.min() == pytest.approx(-p.radius, abs=1e-15)
    assert along.max() == pytest.approx(p.radius, abs=1e-9)
    assert np.hypot(*ref.qd.T).max() == pytest.approx(p.radius * 2 * math.pi / p.period_s, rel=1e-9)
    f8 = _example("figure8")
    ref = T.sample(f8)
    p = f8.path
    x, y = (ref.q - np.asarray(p.centre)).T
    # the lemniscate of Gerono with x = r sin φ, y = (r/2) sin 2φ: r² y² = x² (r² − x²)
    assert np.allclose(p.radius**2 * y**2, x**2 * (p.radius**2 - x**2), rtol=0, atol=1e-16)
    assert np.hypot(*ref.qd.T).max() == pytest.approx(math.sqrt(2) * p.radius * 2 * math.pi / p.period_s,
                                                      rel=1e-9)


@pytest.mark.parametrize("kind", P.PATH_KINDS)
@pytest.mark.parametrize("clockwise", [False, True])
def test_paths_return_to_their_first_point_at_rest(kind, clockwise):
    doc = {"kind": kind, "centre": list(CENTRE), "radius": 0.04, "period_s": 1.5, "repetitions": 2,
           "direction_deg": 20.0, "ramp_s": 0.7}
    if kind != "line":
        doc["clockwise"] = clockwise
    elif clockwise:
        return
    ref = T.sample(T.parse_task({"task": {"path": doc}}))
    assert ref.duration_s == pytest.approx(2 * 1.5 + 0.7, abs=DT)
    assert np.allclose(ref.q[0], ref.q[-1], rtol=0, atol=1e-15)
    for row in (0, -1):
        assert np.all(ref.qd[row] == 0.0) and np.all(ref.qdd[row] == 0.0)


# --------------------------------------------------------------------------- derivatives


def _fd_tolerances(ref: T.Reference) -> tuple[float, float]:
    """Central differences: |(q_{k+1} − q_{k−1})/2h − q̇_k| ≤ (h²/6)·sup|q⃛| and, where the jerk jumps (the
    ends of a minimum-jerk move), |(q̇_{k+1} − q̇_{k−1})/2h − q̈_k| ≤ (h/4)·|Δq⃛| + (h²/6)·sup|q⁗| ≤ h·sup|q⃛|
    here.  sup|q⃛| from the differences of q̈ (each is q⃛ somewhere in its step), doubled for the part of
    the step it averages away; plus float64 rounding of q/h."""
    h = ref.period
    jerk = 2.0 * np.abs(np.diff(ref.qdd, axis=0)).max() / h
    return h**2 / 6.0 * jerk + 1e-12, h * jerk + 1e-9


@pytest.mark.parametrize("name", sorted(EXAMPLE_KINDS))
def test_derivatives_agree_with_finite_differences(name):
    ref = T.sample(_example(name))
    tol_v, tol_a = _fd_tolerances(ref)
    h = ref.period
    fd_v = (ref.q[2:] - ref.q[:-2]) / (2 * h)
    fd_a = (ref.qd[2:] - ref.qd[:-2]) / (2 * h)
    assert np.abs(fd_v - ref.qd[1:-1]).max() <= tol_v
    assert np.abs(fd_a - ref.qdd[1:-1]).max() <= tol_a
    # the bounds are tight enough to mean something: a reference off by 1 % in q̇ fails them
    assert np.abs(fd_v - 1.01 * ref.qd[1:-1]).max() > tol_v


def _ellipse(t: np.ndarray, duration: float = 4.0):
    """The trajectory examples/tasks/ellipse.csv samples, and its derivatives (closed form)."""
    u = t / duration
    s = u**3 * (10 - 15 * u + 6 * u * u)
    s1 = 30 * u * u * (1 - u) ** 2 / duration
    s2 = 60 * u * (1 - u) * (1 - 2 * u) / duration**2
    phi, w, dw = 2 * np.pi * s, 2 * np.pi * s1, 2 * np.pi * s2
    c, sn = np.cos(phi), np.sin(phi)
    q = np.stack([0.205 + 0.06 * c, 0.118 + 0.04 * sn], -1)
    qd = np.stack([-0.06 * sn * w, 0.04 * c * w], -1)
    qdd = np.stack([-0.06 * (c * w * w + sn * dw), 0.04 * (-sn * w * w + c * dw)], -1)
    return q, qd, qdd


def test_csv_smoothing_spline_derivatives_match_the_analytic_ones():
    ref = T.sample(_example("csv"))
    seg = next(s for s in ref.segments if s.kind == "csv")
    q, qd, qdd = _ellipse(ref.t[seg.slice])
    # The file holds positions rounded to 1 µm (uniform error, σ = 0.29 µm) at 100 Hz; the trajectory's own
    # content lies below 2 Hz, where the 20 Hz spline changes amplitudes by < 1e-6.  What is left is the
    # rounding through the filter H(f) = 1/(1 + (f/20 Hz)⁴): noise density σ²/50 Hz, so
    # σ_v² = σ²/50 ∫ (2πf)² H² df ≈ (1.2e-5 m/s)² and σ_a² = σ²/50 ∫ (2πf)⁴ H² df ≈ (2.2e-3 m/s²)².
    # Bounds of about 8σ over the 400 samples: 2 µm, 1e-4 m/s, 0.015 m/s² (measured: 0.42 µm, 3.2e-5 m/s,
    # 4.2e-3 m/s²).
    assert np.abs(ref.q[seg.slice] - q).max() < 2e-6
    assert np.abs(ref.qd[seg.slice] - qd).max() < 1e-4
    assert np.abs(ref.qdd[seg.slice] - qdd).max() < 1.5e-2


def test_csv_smoothing_halves_content_at_its_cutoff():
    # H(f) = 1/(1 + (f/f_c)⁴): amplitude 0.5 at f_c, 0.94 at f_c/2, 0.059 at 2 f_c (CsvSpec.rows)
    t = np.arange(0.0, 20.0, 0.01)
    approach = T.Approach(1.0, None, 0.0)
    for f, want in ((2.5, 1 / (1 + 0.5**4)), (5.0, 0.5), (10.0, 1 / (1 + 2.0**4))):
        y = 1e-3 * np.sin(2 * np.pi * f * t)
        spec = T.CsvSpec(t, np.stack([y, y], -1), None, None, 5.0, approach)
        mid = slice(len(t) // 4, 3 * len(t) // 4)  # away from the ends
        amp = np.sqrt(2 * np.mean(spec.rows[0][mid, 0] ** 2)) / 1e-3
        assert amp == pytest.approx(want, rel=1e-3)


def test_csv_with_derivative_columns_is_interpolated_through_them(tmp_path):
    t = np.linspace(0.0, 2.0, 21)
    q, qd, qdd = _ellipse(t, 2.0)
    rows = "\n".join(",".join(repr(float(v)) for v in (a, *b, *c, *d))
                     for a, b, c, d in zip(t, q, qd, qdd, strict=True))
    _write(tmp_path, "t,x,y,vx,vy,ax,ay\n" + rows + "\n", "traj.csv")
    task = T.load_task(_write(tmp_path, '[task.csv]\nfile = "traj.csv"\n'))
    ref = T.sample(task)
    at_rows = np.rint(t / DT).astype(int)
    # the quintic Hermite interpolant passes through every row's q, q̇, q̈ (to rounding)
    assert np.allclose(ref.q[at_rows], q, rtol=0, atol=1e-15)
    assert np.allclose(ref.qd[at_rows], qd, rtol=0, atol=1e-13)
    assert np.allclose(ref.qdd[at_rows], qdd, rtol=0, atol=1e-11)
    # between the rows (0.1 s apart) within the quintic's interpolation error of the closed form
    q_all, qd_all, _ = _ellipse(ref.t[: len(ref.t) - 1], 2.0)
    assert np.abs(ref.q[:-1] - q_all).max() < 1e-6 and np.abs(ref.qd[:-1] - qd_all).max() < 1e-4


# --------------------------------------------------------------------------- the reference


@pytest.mark.parametrize("name", sorted(EXAMPLE_KINDS))
def test_reference_layout(name):
    task = _example(name)
    ref = T.sample(task)
    n = len(ref)
    assert ref.t.shape == (n,) and ref.q.shape == ref.qd.shape == ref.qdd.shape == (n, 2)
    assert np.array_equal(ref.t, np.arange(n) * DT)
    for arr in (ref.t, ref.q, ref.qd, ref.qdd):
        assert arr.dtype == np.float64 and arr.flags.c_contiguous and not arr.flags.writeable
    # the segments cover every sample once, in order
    assert ref.segments[0].start_index == 0 and ref.segments[-1].stop_index == n
    for a, b in zip(ref.segments[:-1], ref.segments[1:], strict=True):
        assert a.stop_index == b.start_index > a.start_index
    # at rest at both ends; the start is the task's (or the first point)
    for row in (0, -1):
        assert np.all(ref.qd[row] == 0.0) and np.all(ref.qdd[row] == 0.0)
    assert ref.start == (task.start if task.start is not None else tuple(ref.q[0]))
    # every stop holds its target exactly
    for s in ref.stops:
        assert s.kind == "dwell" and np.all(ref.q[s.slice] == np.asarray(s.target_m))
        assert np.all(ref.qd[s.slice] == 0.0)
    ids = ref.segment_ids()
    assert ids[0] == 0 and ids[-1] == len(ref.segments) - 1 and np.all(np.diff(ids) >= 0)


def test_targets_are_visited_in_order_from_the_start():
    task = _example("points")
    ref = T.sample(task)
    kinds = [s.kind for s in ref.segments]
    assert kinds == ["move", "dwell"] * 3
    assert [s.target_m for s in ref.stops] == [g.at for g in task.targets]
    assert np.array_equal(ref.q[0], task.start)
    # move, dwell, … durations: 1.2 + 1.0, twice, then 1.875·d/0.2 + 1.0; the last row is the first tick at or
    # after the end
    total = 2 * 2.2 + 1.875 * math.dist(task.targets[1].at, task.targets[2].at) / 0.2 + 1.0
    assert total <= ref.duration_s < total + DT


def test_without_a_start_the_reference_begins_at_the_first_target():
    task = T.parse_task({"task": {"targets": [{"at": [0.2, 0.1], "dwell_s": 0.5},
                                              {"at": [0.25, 0.1], "move_s": 0.5, "dwell_s": 0.5}]}})
    ref = T.sample(task)
    assert [s.kind for s in ref.segments] == ["dwell", "move", "dwell"]
    assert ref.start == (0.2, 0.1) and np.array_equal(ref.q[0], [0.2, 0.1])


@given(st.lists(st.tuples(st.floats(-0.06, 0.06), st.floats(-0.06, 0.06), st.floats(0.05, 2.0),
                          st.floats(0.0, 1.0)), min_size=1, max_size=5),
       st.sampled_from([1e-3, 5e-4, 2e-3]))
def test_random_targets_tasks_start_and_end_at_rest_and_stop_on_target(targets, period):
    task = T.parse_task({"task": {"start": list(CENTRE), "targets": [
        {"at": [CENTRE[0] + dx, CENTRE[1] + dy], "move_s": m, "dwell_s": w} for dx, dy, m, w in targets]}})
    ref = T.sample(task, period)
    assert np.all(ref.qd[[0, -1]] == 0.0) and np.all(ref.qdd[[0, -1]] == 0.0)
    assert np.allclose(ref.q[-1], task.targets[-1].at, rtol=0, atol=1e-15)
    # no sample jumps further than the fastest move allows in one period
    vmax = max(1.875 * math.dist(a, b) / g.move_s for a, b, g in zip(
        [task.start] + [g.at for g in task.targets[:-1]], [g.at for g in task.targets], task.targets,
        strict=True))
    step = np.hypot(*np.diff(ref.q, axis=0).T)  # (empty for a task that stays put: one sample)
    assert np.all(step <= vmax * period * (1 + 1e-9) + 1e-15)
    assert ref.duration_s == pytest.approx(T.task_duration(task), abs=period)


def test_sixty_second_task_samples_sixty_thousand_rows():
    task = T.parse_task({"task": {"path": {"kind": "circle", "centre": list(CENTRE), "radius": 0.05,
                                           "period_s": 2.0, "repetitions": 29}}})
    ref = T.sample(task)
    assert len(ref) == 60_001 and ref.duration_s == 60.0


def test_disc_task_has_no_reference():
    task = T.default_task(RobotParams.paper())
    assert task.kind == "disc" and task.disc.radius_m == 0.06
    with pytest.raises(InvalidInputError, match="distribution of set-points"):
        T.sample(task)


def test_default_task_draws_what_make_scenarios_draws():
    from redpar.tuning.objective import ScenarioSpec, make_scenarios

    robot = RobotParams.paper()
    disc = T.default_task(robot).disc
    spec = ScenarioSpec()
    assert (disc.radius_m, disc.start_offset_m) == (spec.target_radius, spec.start_offset)
    for seed in (0, 7):
        sc = make_scenarios(ScenarioSpec(seed=seed, n_train=1, n_heldout=1), robot)
        target, q0 = disc.draw(np.random.default_rng(seed))  # the first scenario's four draws
        assert np.array_equal(sc.draws["target"][0], target) and np.array_equal(sc.draws["q0"][0], q0)


# --------------------------------------------------------------------------- the document


def _docs(tmp_path: Path) -> list[T.Task]:
    t = np.linspace(0.0, 1.0, 11)
    q, qd, qdd = _ellipse(t, 1.0)
    samples = {"t": t.tolist(), "x": q[:, 0].tolist(), "y": q[:, 1].tolist(), "vx": qd[:, 0].tolist(),
               "vy": qd[:, 1].tolist(), "ax": qdd[:, 0].tolist(), "ay": qdd[:, 1].tolist()}
    inline = T.parse_task({"task": {"start": [0.2, 0.1],
                                    "csv": {"samples": samples, "approach_speed_m_s": 0.1},
                                    "region": {"kind": "box", "lo": [0.1, 0.0], "hi": [0.3, 0.2]}}})
    box = T.parse_task({"task": {"name": "boxed", "region": {"kind": "disc", "centre": list(CENTRE),
                                                              "radius": 0.1, "margin_m": 0.002},
                                 "path": {"kind": "figure8", "centre": list(CENTRE), "radius": 0.03,
                                          "period_s": 1.0, "clockwise": True, "approach_speed_m_s": 0.2}}})
    return [_example(n) for n in sorted(EXAMPLE_KINDS)] + [inline, box]


def test_task_document_round_trips_bit_for_bit(tmp_path):
    for task in _docs(tmp_path):
        doc = T.task_to_dict(task)
        text = json.dumps(doc, allow_nan=False)
        back = T.task_from_dict(json.loads(text))
        assert T.task_to_dict(back) == doc
        a, b = T.sample(task), T.sample(back)
        for name in ("t", "q", "qd", "qdd"):
            assert np.array_equal(getattr(a, name), getattr(b, name)), name
        assert a.segments == b.segments and a.start == b.start
    disc = T.default_task(RobotParams.paper())
    assert T.task_from_dict(T.task_to_dict(disc)).disc == disc.disc


def test_csv_document_embeds_the_samples(tmp_path):
    doc = T.task_to_dict(_example("csv"))
    csv = doc["task"]["csv"]
    assert csv["file"] == "ellipse.csv" and len(csv["samples"]["t"]) == 401
    # read back where no file is beside it: the samples are enough
    back = T.task_from_dict(json.loads(json.dumps(doc)), source="artifact.task")
    assert np.array_equal(T.sample(back).q, T.sample(_example("csv")).q)


def test_task_schema_accepts_every_document_and_refuses_bad_ones(tmp_path):
    validator = jsonschema.Draft202012Validator(T.TASK_SCHEMA)
    jsonschema.Draft202012Validator.check_schema(T.TASK_SCHEMA)
    tasks = [*_docs(tmp_path), T.default_task(RobotParams.paper())]
    docs = [T.task_to_dict(t) for t in tasks]
    table = jsonschema.Draft202012Validator(T.TASK_TABLE_SCHEMA)
    for doc in docs:
        validator.validate(json.loads(json.dumps(doc)))
        table.validate(json.loads(json.dumps(doc["task"])))
    good = T.task_to_dict(_example("circle"))
    for mutate in (lambda d: d["task"]["path"].update(radus=0.05),  # unknown key
                   lambda d: d["task"]["path"].update(radius=-0.05),  # negative size
                   lambda d: d["task"].update(targets=[{"at": [0.2, 0.1]}]),  # two kinds
                   lambda d: d["task"]["path"].pop("period_s"),  # a required key
                   lambda d: d["task"].update(version=2)):
        bad = json.loads(json.dumps(good))
        mutate(bad)
        assert not validator.is_valid(bad)
        with pytest.raises(InvalidInputError):
            T.task_from_dict(bad)


# --------------------------------------------------------------------------- the checks


def test_region_clearance_is_the_distance_to_the_nearest_empty_cell():
    robot = RobotParams.paper()
    region = T.certified_region_for(_example("circle"), robot)
    h = float(region.params["grid_m"])
    x0, y0, x1, y1 = region.bounds()
    nx, ny = round((x1 - x0) / h), round((y1 - y0) / h)
    gx, gy = np.meshgrid(x0 + h * (np.arange(nx) + 0.5), y0 + h * (np.arange(ny) + 0.5))
    centres = np.stack([gx.ravel(), gy.ravel()], -1)
    empty = centres[~region.contains_many(centres)]
    rng = np.random.default_rng(5)
    # points near the edge (within 25 mm of an empty cell), where the stencil search decides
    cand = rng.uniform([x0, y0], [x1, y1], size=(4000, 2))
    pts = cand[region.contains_many(cand)][:300]
    cap = 0.02
    got = T.region_clearance(region, pts, cap)
    for p, g in zip(pts, got, strict=True):
        # brute force over every empty cell of the grid, and the grid's own border
        dx = np.maximum(np.abs(p[0] - empty[:, 0]) - 0.5 * h, 0.0)
        dy = np.maximum(np.abs(p[1] - empty[:, 1]) - 0.5 * h, 0.0)
        border = min(p[0] - x0, x1 - p[0], p[1] - y0, y1 - p[1])
        want = min(np.hypot(dx, dy).min(), border, cap)
        assert g == pytest.approx(want, abs=1e-12)
    assert (got < cap).sum() > 20 and (got == cap).sum() > 20  # both branches were exercised
    assert np.all(T.region_clearance(region, np.array([[0.0, 0.0], [0.5, 0.5]]), cap) == -1.0)


def test_region_clearance_of_a_disc_a_box_and_a_polygon():
    from redpar.deploy.region import Region

    disc = Region("disc", {"centre_m": [0.2, 0.1], "radius_m": 0.05})
    box = Region("box", {"lo_m": [0.1, 0.0], "hi_m": [0.3, 0.1]})
    pts = np.array([[0.2, 0.1], [0.24, 0.1], [0.29, 0.05], [0.4, 0.4]])
    assert np.allclose(T.region_clearance(disc, pts, 1.0), [0.05, 0.01, -1.0, -1.0], atol=1e-15)
    assert np.allclose(T.region_clearance(box, pts, 1.0), [0.0, 0.0, 0.01, -1.0], atol=1e-15)
    # the triangle (0, 0), (0.2, 0), (0, 0.2): distance to the nearest edge, the hypotenuse (x + y = 0.2)
    # at |x + y − 0.2|/√2
    tri = Region("polygon", {"vertices_m": [[0.0, 0.0], [0.2, 0.0], [0.0, 0.2]]})
    pts = np.array([[0.05, 0.05], [0.01, 0.15], [0.09, 0.1], [0.15, 0.15]])
    want = [0.05, min(0.01, 0.04 / math.sqrt(2)), 0.01 / math.sqrt(2), -1.0]
    assert np.allclose(T.region_clearance(tri, pts, 1.0), want, atol=1e-15)
    assert np.allclose(T.region_clearance(tri, pts, 0.02), np.minimum(want, 0.02), atol=1e-15)
    assert T.first_outside(tri, pts, 0.02) == 1 and T.first_outside(tri, pts[:1], 0.02) is None


def test_feedforward_torque_is_the_models_inverse_dynamics():
    from redpar import model_jax as mj
    from redpar.params import FrictionParams, PlantParams

    robot, drive = RobotParams.paper(), DriveParams()
    ref = T.sample(_example("points"))
    tau = T.feedforward_torque(robot, drive, ref)
    model = PlantParams(drive=drive, friction=FrictionParams()).robot(robot)
    for k in (0, 350, 600, 1234, len(ref) - 1):
        want = np.asarray(mj.inverse_dynamics(model, ref.q[k], ref.qd[k], ref.qdd[k]))
        assert np.allclose(tau[k], want, rtol=1e-12, atol=1e-15)
    # the rotor inertia is in it: without N²J_m the peak torque is lower
    bare = T.feedforward_torque(robot, drive.replace(rotor_inertia=0.0), ref)
    assert np.abs(tau).max() > np.abs(bare).max()


def _first_error_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("redpar: error: "), err
    return lines[0]


def test_task_leaving_the_region_is_refused_naming_the_sample(tmp_path, capsys):
    path = _write(tmp_path, f"[task.path]\nkind = 'circle'\ncentre = {list(CENTRE)}\nradius = 0.16\n"
                            "period_s = 4.0\n")
    code, _, err = _run(["task", "check", str(path)], capsys)
    assert code == 3
    line = _first_error_line(err)
    task = T.load_task(path)
    ref = T.sample(task)
    region = T.certified_region_for(task, RobotParams.paper())
    clear = T.region_clearance(region, ref.q, 0.01)
    k = int(np.argmax(clear < 0.01))
    assert k > 0 and clear[k - 1] >= 0.01
    assert f"sample {k} (t = {ref.t[k]:.3f} s)" in line and "certified" in line and "margin of 10 mm" in line


def test_speed_spike_is_refused_naming_the_sample(tmp_path, capsys):
    d, v, amax = 0.15, 0.8, 100.0
    path = _write(tmp_path, f"[task]\nstart = [0.13, 0.075]\nmax_accel_m_s2 = {amax}\n[[task.targets]]\n"
                            f"at = [0.28, 0.075]\npeak_speed_m_s = {v}\n")
    code, _, err = _run(["task", "check", str(path)], capsys)
    assert code == 3
    # the first sample whose minimum-jerk speed 30u²(1−u)²·d/T exceeds 0.5 m/s, T = 1.875 d/v
    dur = 1.875 * d / v
    u = np.arange(int(dur / DT) + 1) * DT / dur
    k = int(np.argmax(30 * u**2 * (1 - u) ** 2 * d / dur > 0.5))
    line = _first_error_line(err)
    assert f"sample {k} (t = {k * DT:.3f} s) exceeds the speed limit" in line and "0.5 m/s" in line


def test_acceleration_beyond_the_bound_is_refused(tmp_path, capsys):
    path = _write(tmp_path, "[task]\nstart = [0.13, 0.075]\n[[task.targets]]\nat = [0.28, 0.075]\n"
                            "move_s = 0.4\n")
    code, _, err = _run(["task", "check", str(path)], capsys)
    assert code == 3 and "exceeds the acceleration bound" in _first_error_line(err)


def test_torque_beyond_the_limit_is_refused_naming_the_sample(tmp_path, capsys):
    from redpar import model_jax as mj
    from redpar.params import FrictionParams, PlantParams

    path = _write(tmp_path, "[task]\nstart = [0.13, 0.075]\nmax_speed_m_s = 10.0\nmax_accel_m_s2 = 1000.0\n"
                            "[[task.targets]]\nat = [0.28, 0.075]\nmove_s = 0.06\n")
    code, _, err = _run(["task", "check", str(path)], capsys)
    assert code == 3
    line = _first_error_line(err)
    assert "feed-forward torque" in line
    k = int(line.split("sample ")[1].split(" ")[0])
    # independently: the model's inverse dynamics, pose by pose, crosses half the 2 N·m limit at sample k
    ref = T.sample(T.load_task(path))
    model = PlantParams(drive=DriveParams(), friction=FrictionParams()).robot(RobotParams.paper())
    tau = [np.abs(np.asarray(mj.inverse_dynamics(model, ref.q[i], ref.qd[i], ref.qdd[i]))).max()
           for i in range(k + 1)]
    assert tau[k] > 1.0 and max(tau[:k]) <= 1.0


def test_a_declared_box_narrows_the_region(tmp_path, capsys):
    path = _write(tmp_path, "[task]\n[task.region]\nkind = 'box'\nlo = [0.15, 0.05]\nhi = [0.25, 0.2]\n"
                            f"margin_m = 0.0\n[task.path]\nkind = 'circle'\ncentre = {list(CENTRE)}\n"
                            "radius = 0.05\nperiod_s = 2.0\n")
    code, _, err = _run(["task", "check", str(path)], capsys)
    assert code == 3
    line = _first_error_line(err)
    # the circle's first point (0.255, 0.118) is already outside the box x <= 0.25
    assert "sample 0 (t = 0.000 s)" in line and "the task's box" in line


def test_report_without_refusal_lists_every_check():
    task = T.parse_task({"task": {"start": [0.13, 0.075], "torque_fraction": 1e-4, "max_speed_m_s": 0.1,
                                  "targets": [{"at": [0.28, 0.075], "move_s": 1.0}]}})
    rep = T.check_task(task, refuse=False)
    assert not rep.ok
    assert [v.check for v in rep.violations] == ["torque", "speed"]  # earliest sample first
    assert rep.violations[0].index < rep.violations[1].index
    with pytest.raises(InvalidInputError, match="feed-forward torque"):
        T.check_task(task)


# --------------------------------------------------------------------------- the CLI


def test_task_sample_writes_one_row_per_tick_at_rest_at_both_ends(tmp_path, capsys):
    out = tmp_path / "ref.csv"
    code, stdout, err = _run(["task", "sample", str(EXAMPLES / "points.toml"), "--out", str(out)], capsys)
    assert code == 0, err
    assert "ref.csv" in stdout
    header = out.read_text().splitlines()[0]
    assert header == "t,x,y,vx,vy,ax,ay"
    data = np.loadtxt(out, delimiter=",", skiprows=1)
    ref = T.sample(_example("points"))
    assert data.shape == (len(ref), 7)
    assert np.array_equal(data[:, 0], ref.t) and np.array_equal(data[:, 1:3], ref.q)  # 17 digits: exact
    assert np.array_equal(data[:, 3:5], ref.qd) and np.array_equal(data[:, 5:7], ref.qdd)
    assert np.all(data[[0, -1], 3:] == 0.0)
    code, _, _ = _run(["task", "sample", str(EXAMPLES / "circle.toml"), "--out", str(out), "--period",
                       "0.002"], capsys)
    data = np.loadtxt(out, delimiter=",", skiprows=1)
    assert code == 0 and np.allclose(np.diff(data[:, 0]), 0.002, rtol=1e-12)


def test_task_check_plot(tmp_path, capsys):
    png = tmp_path / "task.png"
    code, out, _ = _run(["task", "check", str(EXAMPLES / "points.toml"), "--plot", str(png)], capsys)
    assert code == 0 and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and str(png) in out
    from redpar._plotting import check_of_png

    assert check_of_png(png) == "ok"  # written by save_figure, its titles, labels and legend checked
    # a refused task writes no plot
    bad = _write(tmp_path, "[task]\nstart = [0.13, 0.075]\n[[task.targets]]\nat = [0.28, 0.075]\n"
                           "move_s = 0.2\n")
    png2 = tmp_path / "refused.png"
    code, _, _ = _run(["task", "check", str(bad), "--plot", str(png2)], capsys)
    assert code == 3 and not png2.exists()


BAD_FILES = [
    ("[task.path]\nkind = 'circle'\ncentre = [0.2, 0.1]\nradus = 0.05\nperiod_s = 2\n",
     "unknown key 'radus' (did you mean 'radius'?)"),
    ("[task.path]\nkind = 'circel'\ncentre = [0.2, 0.1]\nradius = 0.05\nperiod_s = 2\n",
     "(did you mean 'circle'?)"),
    ("[task]\nstrat = [0.2, 0.1]\n[task.path]\nkind = 'circle'\ncentre = [0.2, 0.1]\nradius = 0.05\n"
     "period_s = 2\n", "(did you mean 'start'?)"),
    ("[task.path]\ncentre = [0.2, 0.1]\nradius = 0.05\nperiod_s = 2\n", "[task.path] kind: missing"),
    ("[task.path]\nkind = 'line'\ncentre = [0.2, 0.1]\nradius = 0.05\nperiod_s = 2\nclockwise = true\n",
     "not to a line"),
    ("[task.path]\nkind = 'circle'\ncentre = [0.2, 0.1]\nradius = -0.05\nperiod_s = 2\n",
     "[task.path] radius: must be a finite number in (0, 1] m, got -0.05"),
    ("[task.path]\nkind = 'circle'\ncentre = [0.2, 0.1]\nradius = true\nperiod_s = 2\n", "radius"),
    ("[task.path]\nkind = 'circle'\ncentre = [0.2, 0.1]\nradius = 0.05\nperiod_s = 2\nramp_s = 5\n",
     "ramp_s: 5 s is longer than the 1 repetition(s)"),
    ("[task.path]\nkind = 'circle'\ncentre = [0.2, 0.1]\nradius = 0.05\nperiod_s = 2\nrepetitions = 2.5\n",
     "repetitions: must be an integer"),
    ("[task.path]\nkind = 'circle'\ncentre = [0.2, 'x']\nradius = 0.05\nperiod_s = 2\n", "centre"),
    ("[task.path]\nkind = 'circle'\ncentre = [0.2, 0.1]\nradius = 0.05\nperiod_s = 2000\nrepetitions = 3\n",
     "the task lasts 8000 s; at most 3600 s"),
    ("[task]\nstart = [0.2, 0.1]\n", "give exactly one of"),
    ("[[task.targets]]\nat = [0.2, 0.1]\n[task.path]\nkind = 'circle'\ncentre = [0.2, 0.1]\nradius = 0.05\n"
     "period_s = 2\n", "(got targets and path)"),
    ("[[task.targets]]\nat = [0.2, 0.1]\nmove_s = 1\npeak_speed_m_s = 0.1\n", "not both"),
    ("[[task.targets]]\nat = [0.2, 0.1]\nmove_s = 0\n", "[task.targets 1] move_s"),
    ("[[task.targets]]\ndwell_s = 1\n", "[task.targets 1] at: missing"),
    ("[task]\n[task.region]\nkind = 'box'\nlo = [0.3, 0.1]\nhi = [0.2, 0.2]\n[[task.targets]]\n"
     "at = [0.2, 0.1]\n", "lo < hi"),
    ("[task]\n[task.region]\nkind = 'disc'\nlo = [0.3, 0.1]\n[[task.targets]]\nat = [0.2, 0.1]\n",
     "unknown key 'lo'"),
    ("[robot]\nproximal_mass = 1\n", "unknown table [robot]"),
    ("[task]\nversion = 2\n", "task version 1"),
    ("[task\n", "not valid TOML"),
]


@pytest.mark.parametrize(("text", "fragment"), BAD_FILES)
def test_bad_task_files_are_one_line_and_exit_3(tmp_path, capsys, text, fragment):
    path = _write(tmp_path, text)
    sample = ["task", "sample", str(path), "--out", str(tmp_path / "r.csv")]
    for cmd in (["task", "check", str(path)], sample):
        code, out, err = _run(cmd, capsys)
        assert code == 3 and out == ""
        assert fragment in _first_error_line(err)
    assert not (tmp_path / "r.csv").exists()


BAD_CSV = [
    ("t,x,y\n0,0.2,0.1\n0.1,0.2,0.1\n0.1,0.2,0.1\n0.3,0.2,0.1\n0.4,0.2,0.1\n",
     "line 4: t = 0.1 s does not increase"),
    ("t,x,y\n0,0.2,0.1\n0.1,0.2,nan\n0.2,0.2,0.1\n0.3,0.2,0.1\n0.4,0.2,0.1\n", "line 3: y = 'nan'"),
    ("t,x,y\n0,0.2,0.1\n0.1,0.2,abc\n", "line 3: y = 'abc' is not a number"),
    ("t,x,y\n0,0.2,0.1\n0.1,0.2,0.1\n", "2 row(s); a trajectory needs at least 5"),
    ("t,x,z\n0,0.2,0.1\n", "unknown column 'z'"),
    ("t,x,y,vx\n0,0.2,0.1,0\n0.1,0.2,0.1,0\n0.2,0.2,0.1,0\n0.3,0.2,0.1,0\n0.4,0.2,0.1,0\n",
     "give all of vx, vy, ax, ay or none"),
    ("t,x,y\n0,0.2,0.1\n0.1\n", "line 3: 1 values"),
    ("", "empty"),
    # moving at its first row: 0.1 m/s from t = 0
    ("t,x,y\n" + "".join(f"{0.1 * i:.1f},{0.2 + 0.01 * i:.3f},0.1\n" for i in range(8)),
     "must start and end at rest"),
]


@pytest.mark.parametrize(("text", "fragment"), BAD_CSV)
def test_bad_csv_trajectories_name_the_row(tmp_path, capsys, text, fragment):
    _write(tmp_path, text, "traj.csv")
    path = _write(tmp_path, '[task.csv]\nfile = "traj.csv"\n')
    code, _, err = _run(["task", "check", str(path)], capsys)
    assert code == 3
    assert fragment in _first_error_line(err)


def test_missing_csv_file_and_task_file(tmp_path, capsys):
    path = _write(tmp_path, '[task.csv]\nfile = "nowhere.csv"\n')
    code, _, err = _run(["task", "check", str(path)], capsys)
    assert code == 3 and "nowhere.csv: no such file" in err
    code, _, err = _run(["task", "check", str(tmp_path / "absent.toml")], capsys)
    assert code == 3 and "no such task file" in err


def test_importing_the_task_package_imports_no_jax():
    code = ("import sys, redpar.task; "
            "t = redpar.task.load_task(sys.argv[1]); redpar.task.sample(t); "
            "bad = [m for m in ('jax', 'redpar.params', 'matplotlib') if m in sys.modules]; "
            "print(bad); sys.exit(1 if bad else 0)")
    proc = subprocess.run([sys.executable, "-c", code, str(EXAMPLES / "csv.toml")], capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_the_drives_sample_period_is_the_default_period(tmp_path, capsys):
    params = _write(tmp_path, "[drive]\nsample_period = 0.002\n", "lab.toml")
    out = tmp_path / "ref.csv"
    code, _, err = _run(["task", "sample", str(EXAMPLES / "line.toml"), "--out", str(out), "--params",
                         str(params), "--json"], capsys)
    assert code == 0, err
    code, stdout, _ = _run(["task", "check", str(EXAMPLES / "line.toml"), "--params", str(params), "--json"],
                           capsys)
    rep = json.loads(stdout)
    data = np.loadtxt(out, delimiter=",", skiprows=1)
    assert code == 0 and rep["period_s"] == 0.002 and rep["samples"] == len(data)
    assert np.allclose(np.diff(data[:, 0]), 0.002, rtol=1e-12)


@pytest.mark.parametrize("args", [["--period", "nan"], ["--period", "0"], ["--period", "2"],
                                  ["--plot", "/proc/task.png"], ["--plot", "{tmp}/file.txt/task.png"],
                                  ["--params", "{tmp}/absent.toml"]])
def test_bad_options_are_one_line_and_exit_3(tmp_path, capsys, args):
    (tmp_path / "file.txt").write_text("a file, not a folder")
    args = [a.replace("{tmp}", str(tmp_path)) for a in args]
    code, out, err = _run(["task", "check", str(EXAMPLES / "circle.toml"), *args], capsys)
    assert code == 3 and out == ""
    _first_error_line(err)

def test_sample_out_must_be_a_file(tmp_path, capsys):
    # a folder is refused by click's path check (usage, as for `redpar export --out`); /proc by redpar
    code, _, err = _run(["task", "sample", str(EXAMPLES / "circle.toml"), "--out", str(tmp_path)], capsys)
    assert code == 2 and "is a directory" in err and len(err.strip().splitlines()) == 1
    code, _, err = _run(["task", "sample", str(EXAMPLES / "circle.toml"), "--out", "/proc/ref.csv"], capsys)
    assert code == 3 and "virtual file system" in _first_error_line(err)


def test_samples_outside_the_region_are_refused_by_the_region_check_alone():
    # a circle that leaves the certified region: its region violation is reported; the model's torques at
    # unreachable poses are not judged (they mean nothing there)
    task = T.parse_task({"task": {"path": {"kind": "circle", "centre": list(CENTRE), "radius": 0.25,
                                           "period_s": 8.0}}})
    rep = T.check_task(task, refuse=False)
    assert [v.check for v in rep.violations] == ["region"]
    assert rep.violations[0].index == 0 and rep.violations[0].value == -1.0  # its first point is outside
    assert rep.clearance.value == -1.0


_JUNK = st.one_of(st.none(), st.booleans(), st.integers(-10**400, 10**400), st.floats(allow_nan=True),
                  st.text(max_size=5), st.lists(st.floats(-1.0, 1.0), max_size=3),
                  st.dictionaries(st.text(max_size=3), st.integers(), max_size=2))


def _leaves(obj, path=()):
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from _leaves(v, (*path, k))
    elif isinstance(obj, list) and obj and isinstance(obj[0], dict | list):
        for i, v in enumerate(obj):
            yield from _leaves(v, (*path, i))
    yield path


@given(st.sampled_from(sorted(EXAMPLE_KINDS)), st.data())
def test_any_mutation_of_a_task_document_is_a_clear_error_or_a_task(name, data):
    doc = T.task_to_dict(_example(name))
    if name == "csv":  # keep the document small: 8 rows at rest
        doc["task"]["csv"]["samples"] = {"t": [0.1 * i for i in range(8)], "x": [0.2] * 8, "y": [0.1] * 8}
    paths = [p for p in _leaves(doc) if len(p) > 1]
    path = data.draw(st.sampled_from(paths))
    parent = doc
    for k in path[:-1]:
        parent = parent[k]
    action = data.draw(st.sampled_from(["replace", "delete", "add"]))
    if action == "replace":
        parent[path[-1]] = data.draw(_JUNK)
    elif action == "delete" and isinstance(parent, dict):
        del parent[path[-1]]
    elif isinstance(parent, dict):
        parent[data.draw(st.text(min_size=1, max_size=8))] = data.draw(_JUNK)
    try:
        task = T.task_from_dict(doc)
        ref = T.sample(task)
    except InvalidInputError as exc:
        assert str(exc) and "\n" not in str(exc)
        return
    assert np.all(np.isfinite(ref.q)) and np.all(ref.qd[[0, -1]] == 0.0)
