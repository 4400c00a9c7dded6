"""The simulated board in real time: a stop the simulator causes is named as the simulator's, and the board
keeps 1 kHz under ``--realtime``, and beside two CPU-bound processes without it.

The plant step is made slow where a simulator can be slow (inside the board's read, holding the plant's
lock); a controller made slow the same way is the contrast — the same guard trips, and it is the robot's
side.  The acceptance runs (ten one-second ``--realtime`` deploys, a deploy beside two busy loops) use the
artifact's default timing guards: 3 ms staleness (3 in a row), a 50 ms watchdog.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import pytest

import redpar  # noqa: F401
from redpar.cli import main as cli_main
from redpar.deploy import (
    LoopConfig,
    SafetyLimits,
    SimBoard,
    TickController,
    TickLog,
    build_artifact,
    read_log,
    run_loop,
    save_artifact,
)
from redpar.deploy.plant_np import ScalarPlant
from redpar.deploy.safety import STALE, WATCHDOG
from tests.deploy_helpers import TEST_CREATED_UTC, TEST_DISC, fifo_permitted

ZERO = [8192.0] * 3
#: staleness after 20 ms (3 in a row), watchdog 100 ms: far above the shared machine's usual hiccups, far
#: below the 30 ms and 400 ms slow steps injected
LIMITS = SafetyLimits(torque_nm=(2.0, 2.0, 2.0), stale_after_s=0.02, max_stale_reads=3, watchdog_s=0.1,
                      min_sin_alpha=0.3)
UNSAFE = ("limits.min_sin_alpha", "limits.stale_after_s")


@pytest.fixture(scope="module")
def art():
    return build_artifact(region=TEST_DISC, limits=LIMITS, created_utc=TEST_CREATED_UTC, allow_unsafe=UNSAFE)


@pytest.fixture(scope="module")
def default_artifact_file(tmp_path_factory):
    """The exported controller with the default timing guards, as `redpar export` writes it."""
    art = build_artifact(region=TEST_DISC, created_utc=TEST_CREATED_UTC)
    return save_artifact(art, tmp_path_factory.mktemp("art") / "controller.json")


class _SlowPlantBoard(SimBoard):
    """A SimBoard whose plant integration takes ``sleep_s`` longer (once) in the reads number ``slow``
    (0-based, after the warm-up's read)."""

    def __init__(self, slow, sleep_s, **kw):
        super().__init__(**kw)
        self.slow, self.sleep_s, self.slept, self.reading = set(slow), sleep_s, set(), False

    def read(self, now):
        self.reading = True
        try:
            return super().read(now)
        finally:
            self.reading = False

    def configure(self, art):
        super().configure(art)
        fast, coarse = self._step, self._step_coarse

        def slow(inner):
            def step(*a):
                k = self.reads - 1  # reads counts the warm-up's read too
                if self.reading and k in self.slow and k not in self.slept:
                    self.slept.add(k)
                    time.sleep(self.sleep_s)
                return inner(*a)
            return step

        self._step, self._step_coarse = slow(fast), slow(coarse)


class _SlowController(TickController):
    """The tick controller, sleeping ``sleep_s`` in the steps ``slow`` (0-based, after the warm-up)."""

    def __init__(self, art, slow, sleep_s):
        super().__init__(art)
        self.slow, self.sleep_s, self.k = set(slow), sleep_s, -3  # the warm-up's three steps

    def step(self, r1, r2, r3, dt):
        if self.k in self.slow:
            time.sleep(self.sleep_s)
        self.k += 1
        return super().step(r1, r2, r3, dt)


def _run(art, tmp_path, board, controller=None, duration=1.0):
    log = TickLog(tmp_path, capacity=int(duration * 1000) + 16)
    res = run_loop(art, board, LoopConfig(duration_s=duration, handle_signals=False), log=log,
                   controller=controller)
    return res, read_log(tmp_path)


def test_stale_samples_from_a_slow_plant_step_are_a_simulator_overrun(art, tmp_path):
    """Three plant steps of 30 ms (reads 100–102) make three samples older than 20 ms: the stale-read trip
    is the simulator's (stop reason simulator_overrun, the detail naming the plant step's share), and the
    tick that tripped wrote zero."""
    res, data = _run(art, tmp_path, _SlowPlantBoard(range(100, 103), 0.03, q0=(0.29, 0.1)))
    assert res.stop_reason == "simulator_overrun", res.safety_events
    ev = res.safety_events[-1]
    assert ev["kind"] == "stale_read" and ev["tick"] == 102
    assert "the simulated board's plant step took 3" in ev["detail"]
    assert "not a fault of the robot" in ev["detail"]
    assert int(data["flags"][102]) & STALE and [data[f"code{i}"][102] for i in (1, 2, 3)] == ZERO


def test_stale_samples_from_a_slow_controller_are_the_robots_side(art, tmp_path):
    """The same three 30 ms delays in the controller's step instead: the same stale-read trip, but a safety
    stop — the simulator took a few µs of those 30 ms."""
    board = SimBoard(q0=(0.29, 0.1))
    res, data = _run(art, tmp_path, board, controller=_SlowController(art, range(100, 103), 0.03))
    assert res.stop_reason == "safety", res.safety_events
    ev = res.safety_events[-1]
    assert ev["kind"] == "stale_read" and ev["tick"] == 102 and "simulat" not in ev["detail"]


def test_a_plant_step_hung_past_the_watchdog_is_a_simulator_overrun(art, tmp_path):
    """One plant step of 400 ms (read 100), watchdog 100 ms: the watchdog zeroes the outputs while the loop
    thread is in the plant step, and the stop is the simulator's; the watchdog's own account stays in the
    event."""
    board = _SlowPlantBoard([100], 0.4, q0=(0.29, 0.1))
    res, data = _run(art, tmp_path, board)
    assert res.stop_reason == "simulator_overrun", res.safety_events
    ev = [e for e in res.safety_events if "watchdog" in e["kind"].split("+")]
    assert len(ev) == 1 and ev[0]["detail"].startswith("no tick for ")
    assert "the simulated board's plant step took" in ev[0]["detail"]
    assert board.applied_torque == (0.0, 0.0, 0.0)
    assert int(data["flags"][-2]) & WATCHDOG and [data[f"code{i}"][-2] for i in (1, 2, 3)] == ZERO


def test_the_command_names_the_simulator_in_its_one_line(art, tmp_path, monkeypatch, capsys):
    """Through `redpar deploy`: a plant step that hangs 400 ms in the middle of the run is exit 5 (the
    simulated board could not keep up — not 6, a trip of the robot's guards), one stderr line that says
    so, and summary.json's stop reason simulator_overrun."""
    calls = {"n": 0}
    real = ScalarPlant.step

    def step(self, *a):
        calls["n"] += 1
        if calls["n"] == 200:
            time.sleep(0.4)
        return real(self, *a)

    monkeypatch.setattr(ScalarPlant, "step", step)
    path = save_artifact(art, tmp_path / "controller.json")
    out = tmp_path / "run"
    code = cli_main(["deploy", "--artifact", str(path), "--duration", "1", "--out", str(out), "--no-plots",
                     *[a for f in UNSAFE for a in ("--allow-unsafe", f)]])
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.startswith("redpar: ")]
    assert code == 5 and len(lines) == 1 and "Traceback" not in err, err
    assert "simulator_overrun stop" in lines[0] and "simulator could not keep up" in lines[0]
    assert json.loads((out / "summary.json").read_text())["stop_reason"] == "simulator_overrun"


@pytest.mark.skipif(not fifo_permitted(), reason="SCHED_FIFO not permitted (root or CAP_SYS_NICE)")
@pytest.mark.timing
def test_ten_one_second_realtime_sim_deploys_all_complete(default_artifact_file, tmp_path, capsys):
    """`redpar deploy --board sim --realtime --duration 1`, ten times, with the default timing guards (3 ms
    staleness, 50 ms watchdog): every run completes its 1000 ticks (exit 0, no safety event)."""
    results = []
    for i in range(10):
        out = tmp_path / f"run{i}"
        code = cli_main(["deploy", "--artifact", str(default_artifact_file), "--duration", "1", "--realtime",
                         "--out", str(out), "--no-plots", "--start", "0.29,0.1"])
        s = json.loads((out / "summary.json").read_text())
        results.append((code, s["stop_reason"], s["ticks"], s["missed_deadlines"], s["cycle_us"]["max"]))
    capsys.readouterr()
    assert all(r[0] == 0 and r[1] == "completed" for r in results), results
    assert all(r[2] + r[3] == 1000 for r in results), results  # every period ticked or counted as missed
    print("ten 1 s --realtime runs (code, stop, ticks, missed, cycle max µs):", results)


_BUSY = "import time\nt = time.monotonic() + 120\nwhile time.monotonic() < t:\n    pass\n"


def _runnable_elsewhere(samples: int = 10) -> float:
    """The median number of runnable tasks on the machine besides this one (/proc/loadavg's instantaneous
    count), over ``samples`` readings 50 ms apart."""
    counts = []
    for _ in range(samples):
        with open("/proc/loadavg", encoding="ascii") as f:
            counts.append(int(f.read().split()[3].split("/")[0]) - 1)
        time.sleep(0.05)
    return sorted(counts)[len(counts) // 2]


@pytest.mark.timing
def test_a_sim_deploy_beside_two_cpu_bound_processes_does_not_trip(default_artifact_file, tmp_path, capsys):
    """`make demo`'s deploy stage (`redpar deploy --board sim`, normal scheduling, the default guards) with
    two CPU-bound processes running beside it on the machine's cores: 3 s complete, no safety event.

    The case is two CPU-bound processes and the run (load ≈ 3 on two cores): the loop's need, about 0.1 ms of
    work and the 0.2 ms spin per 1 ms tick, is within a third of a core.  A machine that other work already
    keeps busy (more than one runnable task besides this test) is not that case — there the fair share of a
    core can fall below the loop's need and the run may rightly stop — so the test skips, saying why."""
    if not os.path.exists("/proc/loadavg"):
        pytest.skip("no /proc/loadavg to check that the machine is otherwise idle")
    elsewhere = _runnable_elsewhere()
    if elsewhere > 1:
        pytest.skip(f"the machine is already busy ({elsewhere} runnable tasks besides this test): the case "
                    f"is two CPU-bound processes beside the run, not {elsewhere + 2}")
    busy = [subprocess.Popen([sys.executable, "-c", _BUSY]) for _ in range(2)]
    try:
        time.sleep(0.5)  # both spinning
        out = tmp_path / "run"
        code = cli_main(["deploy", "--artifact", str(default_artifact_file), "--board", "sim", "--duration",
                         "3", "--out", str(out), "--no-plots", "--start", "0.29,0.1"])
    finally:
        for p in busy:
            p.kill()
            p.wait(10)
    err = capsys.readouterr().err
    s = json.loads((out / "summary.json").read_text())
    assert code == 0 and s["stop_reason"] == "completed", (err, s["safety_events"])
    assert s["safety_events"] == []
    assert s["ticks"] + s["missed_deadlines"] == 3000
    print(f"beside two busy loops: {s['ticks']} ticks, {s['overruns']} overruns, lateness p50/p99/max "
          f"{s['lateness_us']['p50']:.0f}/{s['lateness_us']['p99']:.0f}/{s['lateness_us']['max']:.0f} µs, "
          f"sim read mean/max {s['sim_plant']['read_us_mean']:.0f}/{s['sim_plant']['read_us_max']:.0f} µs")
