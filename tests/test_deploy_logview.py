"""``redpar log`` and its library (redpar.deploy.logview), and the log layout's versions.

The summary is checked against numbers known by construction (a synthetic log with a reference that moves,
stops and moves again, the end point a known distance off it) and against the run's own summary.json; the
CSV against the records it came from; old logs (a version-1 fixture written by the layout before the reference
columns) still read; and every bad input is exit 3 with one line.
"""

from __future__ import annotations

import csv
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import redpar  # noqa: F401
from redpar.cli import main as cli_main
from redpar.deploy import (
    LoopConfig,
    SimBoard,
    TickLog,
    VirtualClock,
    build_artifact,
    deploy,
    logview,
    read_log,
)
from redpar.deploy.log import COLUMNS, LOG_VERSION, V1_COLUMNS
from redpar.deploy.safety import OVERRUN, SATURATED, SHUTDOWN
from redpar.errors import InvalidInputError
from tests.deploy_helpers import TEST_CREATED_UTC, TEST_DISC
from tests.figure_checks import assert_figures_checked

ROOT = Path(__file__).resolve().parents[1]
V1_LOG = ROOT / "tests" / "data" / "deploy_log_v1"


@pytest.fixture(scope="module")
def art():
    return build_artifact(region=TEST_DISC, created_utc=TEST_CREATED_UTC)


@pytest.fixture(scope="module")
def sim_run(art, tmp_path_factory):
    """A 1.5 s run of the paper's SMC on the simulated board (virtual clock), with its summary."""
    out = tmp_path_factory.mktemp("sim") / "run"
    clock = VirtualClock()
    s = deploy(art, SimBoard(clock=clock), LoopConfig(duration_s=1.5, handle_signals=False), out_dir=out,
               clock=clock, plots=False)
    return out, s


def _synthetic_path_log(folder: Path, art) -> dict:
    """A log of 1.0 s whose reference moves along x for 0.3 s, rests 0.3 s at (0.25, 0.12), moves along y for
    0.2 s and rests the last 0.2 s at (0.25, 0.13).  The end point is 1 mm behind the reference on every tick
    the reference moves on from, 0.5 mm off it at the first stop and 0.2 mm at the second; tick 100 is an
    overrun after which the deadline grid skips one period, ticks 400–409 are saturated.  Returns what the
    summary must say."""
    from redpar.deploy.runner import log_meta

    n = 1000
    i = np.arange(n)
    t = i * 1e-3
    xd = np.where(i < 300, 0.22 + 1e-4 * i, 0.25)
    yd = np.where(i <= 600, 0.12, np.where(i < 800, 0.12 + 5e-5 * (i - 600), 0.13))
    stop1, stop2 = (i >= 300) & (i <= 600), i >= 800  # the reference at rest: ticks 300–600 and 800–999
    moving = ~(stop1 | stop2)
    ox = np.where(moving, 1e-3, np.where(stop1, 0.0, -2e-4))
    oy = np.where(stop1, 5e-4, 0.0)
    meta = log_meta(art, SimBoard(), LoopConfig(duration_s=1.0))
    log = TickLog(folder, capacity=1100, meta=meta)
    rec = {c: 0.0 for c in COLUMNS}
    for k in range(n):
        flags = (OVERRUN if k == 100 else 0) | (SATURATED if 400 <= k < 410 else 0)
        rec.update(seq=k + 1, t_s=t[k], deadline_s=t[k] if k < 100 else t[k] + 1e-3, lateness_us=10.0 + k % 7,
                   compute_us=20.0, cycle_us=40.0, x=xd[k] - ox[k], y=yd[k] - oy[k], x_d=xd[k], y_d=yd[k],
                   ref_index=k, flags=flags, theta1=1.0, theta2=2.0, theta3=-1.0)
        log.append(*(rec[c] for c in COLUMNS))
    rec.update(seq=n + 1, t_s=1.0, deadline_s=math.nan, flags=SHUTDOWN)
    log.append(*(rec[c] for c in COLUMNS))
    log.close()
    return {"ticks": n, "overruns": 1, "missed": 1, "saturated": 10, "moving": int(np.sum(moving))}


def test_the_summary_of_a_path_log_is_what_was_logged(art, tmp_path):
    """Path errors, stops and counts of a log built with known values: 2 stops (0.3 s and 0.2 s) with errors
    0.5 and 0.2 mm at their ends, the path's rms and max error over the moving ticks, one overrun, one
    missed deadline (the grid skips one period at tick 100), 10 saturated ticks."""
    want = _synthetic_path_log(tmp_path, art)
    s = logview.summarize(logview.load(tmp_path))
    assert s["ticks"] == want["ticks"] and s["records"] == want["ticks"] + 1
    assert s["overruns"] == want["overruns"] and s["missed_deadlines"] == want["missed"]
    assert s["saturated_ticks"] == want["saturated"] and s["flag_ticks"] == {"saturated": 10, "overrun": 1}
    assert s["reference"] == "path" and s["stop"]["reason"] == "completed" and s["stop"]["shutdown_record"]
    stops = s["errors"]["stops"]
    assert [(round(st["x_d_m"], 9), round(st["y_d_m"], 9)) for st in stops] == [(0.25, 0.12), (0.25, 0.13)]
    np.testing.assert_allclose([st["error_end_m"] for st in stops], [5e-4, 2e-4], rtol=1e-9)
    np.testing.assert_allclose([st["t_end_s"] - st["t_start_s"] for st in stops], [0.3, 0.199], atol=1e-9)
    # the moving ticks are 1 mm behind the reference: rms = max = 1 mm (to the rounding of x - 1e-3)
    assert s["errors"]["path"]["rms_m"] == pytest.approx(1e-3, rel=1e-9)
    assert s["errors"]["path"]["max_m"] == pytest.approx(1e-3, rel=1e-9)
    assert s["errors"]["path"]["ticks"] == want["moving"] == 499
    assert s["errors"]["final_m"] == pytest.approx(2e-4, rel=1e-9)
    # under 1 mm from the last stop on (its first tick, where the reference arrived)
    assert s["errors"]["settled_1mm_s"] == pytest.approx(0.8, abs=1.5e-3)
    assert s["lateness_us"]["max"] == 16.0 and s["gains"] == {"lam": [7.5, 7.5], "k": [8.0, 8.0],
                                                             "beta": [40.0, 40.0]}


def test_the_summary_of_a_run_agrees_with_its_summary_json(sim_run):
    out, s_run = sim_run
    s = logview.summarize(logview.load(out))
    assert s["ticks"] == s_run["ticks"] and s["overruns"] == s_run["overruns"]
    assert s["missed_deadlines"] == s_run["missed_deadlines"]
    assert s["stop"] == {**s["stop"], "reason": "completed", "source": "summary.json"}
    assert s["errors"]["final_m"] == pytest.approx(s_run["final_error_m"], rel=1e-12)
    assert s["reference"] == "set point" and s["target_m"] == s_run["target_m"]
    for key in ("lateness_us", "compute_us", "cycle_us"):
        for q in ("p50", "p99", "p999", "max"):
            assert s[key][q] == pytest.approx(s_run[key][q], rel=1e-12, abs=1e-9)
    text = logview.format_summary(s)
    assert f"{s_run['ticks']} ticks" in text and "stop: completed" in text and len(text.splitlines()) <= 24


def test_the_csv_has_one_row_per_tick_with_units(sim_run, tmp_path):
    out, s_run = sim_run
    path = logview.write_csv(logview.load(out), tmp_path / "run.csv")
    with path.open(newline="") as f:
        rows = list(csv.reader(f))
    header, body = rows[0], rows[1:]
    assert len(body) == s_run["ticks"]
    assert header[:3] == ["seq", "t_s [s]", "deadline_s [s]"] and header[-1] == "flag_names"
    assert "x [m]" in header and "tau1 [N*m]" in header and "x_d [m]" in header and "ref_index" in header
    data = read_log(out)
    j = header.index("x [m]")
    np.testing.assert_allclose([float(r[j]) for r in body], data["x"][: len(body)], rtol=1e-9)
    k = header.index("code1 [code]")
    assert [int(r[k]) for r in body] == [int(v) for v in data["code1"][: len(body)]]


def test_the_version_1_fixture_still_reads(tmp_path, capsys):
    """A log written by the layout before the reference columns: read_log gives the v2 columns it lacks
    (the header's target as the reference, index 0), `redpar log` summarises it, and the animation asks for
    the artifact the v1 header does not carry."""
    meta = json.loads((V1_LOG / "log.json").read_text())
    assert meta["version"] == 1 and meta["columns"] == list(V1_COLUMNS) and LOG_VERSION == 2
    data = read_log(V1_LOG)
    assert data["n"] == 121 and data["seq"].tolist() == list(range(1, 122))
    assert np.all(data["x_d"] == meta["target_m"][0]) and np.all(data["y_d"] == meta["target_m"][1])
    assert np.all(data["ref_index"] == 0)
    assert cli_main(["log", str(V1_LOG)]) == 0
    assert "120 ticks" in capsys.readouterr().out
    code = cli_main(["log", str(V1_LOG), "--animate", str(tmp_path / "a.gif")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 3 and len(err) == 1 and "--artifact" in err[0]


def test_plot_and_animate_from_the_log_alone(sim_run, art, tmp_path, capsys):
    """`redpar log DIR --plot --plot-dir F --animate A.gif --json`: the deploy figures and a GIF of the
    mechanism, one frame per 1/fps s of the run, and the JSON summary naming what it wrote."""
    out, s_run = sim_run
    gif = tmp_path / "run.gif"
    code = cli_main(["log", str(out), "--plot", "--plot-dir", str(tmp_path / "fig"), "--animate", str(gif),
                     "--fps", "10", "--json"])
    s = json.loads(capsys.readouterr().out)
    assert code == 0 and s["ticks"] == s_run["ticks"]
    assert sorted(Path(w).name for w in s["written"]) == ["run.gif", "timing.png", "tracking.png"]
    assert_figures_checked(tmp_path / "fig", ["timing.png", "tracking.png"])  # titles, labels, legends
    from PIL import Image

    with Image.open(gif) as im:
        assert im.n_frames == 16  # 1.5 s at 10 frames/s: t = 0, 0.1, …, 1.4, and the last tick


def test_animation_frames_are_subsampled_to_a_watchable_rate():
    t = np.arange(0, 600.0, 1e-3)  # a 10-minute run
    idx, speed = logview.animation_frames(t, 20)
    # 600 frames for 599.999 s at 20 frames/s: played 20 times faster
    assert speed == pytest.approx(20.0, rel=1e-5) and len(idx) <= logview.ANIMATION_MAX_FRAMES + 2
    assert idx[0] == 0 and idx[-1] == t.size - 1
    idx, speed = logview.animation_frames(t[:2000], 20)  # 2 s: real time
    assert speed == 1.0 and len(idx) == 41


@pytest.mark.parametrize("case", ["missing", "a file", "no log.json", "bad header", "bad suffix",
                                  "plot-dir alone", "no artifact file"])
def test_bad_input_is_exit_3_with_one_line(sim_run, tmp_path, capsys, case):
    out, _ = sim_run
    args = ["log", str(tmp_path / "nope")]
    if case == "a file":
        (tmp_path / "f.txt").write_text("x")
        args = ["log", str(tmp_path / "f.txt")]
    elif case == "no log.json":
        args = ["log", str(tmp_path)]
    elif case == "bad header":
        (tmp_path / "log.json").write_bytes(b"\xff\xfe not json")
        (tmp_path / "log.bin").write_bytes(b"")
        args = ["log", str(tmp_path)]
    elif case == "bad suffix":
        args = ["log", str(out), "--animate", str(tmp_path / "a.avi")]
    elif case == "plot-dir alone":
        args = ["log", str(out), "--plot-dir", str(tmp_path / "p")]
    elif case == "no artifact file":
        args = ["log", str(out), "--artifact", str(tmp_path / "none.json")]
    code = cli_main(args)
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert code == 3 and len(err) == 1 and err[0].startswith("redpar: error: "), err


def test_the_log_library_needs_no_jax(tmp_path):
    """Summarising, exporting and the command module import neither JAX nor matplotlib (only --plot and
    --animate load matplotlib)."""
    code = (
        "import sys\n"
        "import redpar.log_cli\n"
        "from redpar.deploy import logview\n"
        f"run = logview.load({str(V1_LOG)!r})\n"
        "logview.summarize(run)\n"
        f"logview.write_csv(run, {str(tmp_path / 'run.csv')!r})\n"
        "print(sorted(m for m in ('jax', 'matplotlib') if m in sys.modules))\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert r.returncode == 0 and r.stdout.strip() == "[]", r.stderr


def test_load_refuses_a_missing_folder():
    with pytest.raises(InvalidInputError, match="no such folder"):
        logview.load("/nonexistent/run")
