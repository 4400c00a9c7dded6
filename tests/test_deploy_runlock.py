"""One run per output folder: the flock, the refusal, a killed holder, and an earlier run moved aside."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import time

import pytest

import redpar  # noqa: F401
from redpar.deploy import (
    LoopConfig,
    RealClock,
    RunLock,
    RunLocked,
    VirtualClock,
    build_artifact,
    deploy,
    read_log,
)
from redpar.deploy.runlock import LOCK_NAME
from redpar.errors import InvalidInputError, exit_code_for
from tests.deploy_helpers import TEST_CREATED_UTC, TEST_DISC
from tests.test_deploy_loop import FakeBoard


@pytest.fixture(scope="module")
def art():
    return build_artifact(region=TEST_DISC, created_utc=TEST_CREATED_UTC)


def test_second_run_into_the_same_folder_is_refused_and_the_first_log_intact(art, tmp_path):
    """A deploy runs 0.6 s in a thread; a second deploy into the same folder meanwhile is refused with
    RunLocked (exit code 3) naming the folder and this process's PID, and writes nothing."""
    out = tmp_path / "run"
    first: dict = {}

    def run_first():
        cfg = LoopConfig(duration_s=0.6, handle_signals=False)
        board = FakeBoard(art, _Wall())
        first["summary"] = deploy(art, board, cfg, out_dir=out, clock=RealClock(), plots=False)

    t = threading.Thread(target=run_first)
    t.start()
    deadline = time.monotonic() + 10
    while not (out / "log.json").exists() and time.monotonic() < deadline:
        time.sleep(0.01)
    with pytest.raises(RunLocked) as err:
        deploy(art, FakeBoard(art, VirtualClock()), LoopConfig(duration_s=0.05, handle_signals=False),
               out_dir=out, clock=VirtualClock(), plots=False)
    t.join(30)
    msg = str(err.value)
    assert str(out) in msg and f"PID {__import__('os').getpid()}" in msg and "\n" not in msg
    assert isinstance(err.value, InvalidInputError) and exit_code_for(err.value) == 3
    s = first["summary"]
    assert s["stop_reason"] == "completed" and s["previous_run_moved_to"] is None
    data = read_log(out)  # the first run's log, complete and alone
    assert data["n"] == s["ticks"] + 1 and data["seq"].tolist() == list(range(1, s["ticks"] + 2))
    assert json.loads((out / "summary.json").read_text())["ticks"] == s["ticks"]
    assert sorted(p.name for p in out.iterdir()) == sorted([LOCK_NAME, "log.bin", "log.json", "summary.json"])


class _Wall:
    """FakeBoard's clock on the wall: ``now`` is perf_counter, ``advance`` sleeps."""

    def now(self):
        return time.perf_counter()

    def advance(self, dt):
        pass


def test_a_killed_holder_does_not_block_the_next_run(tmp_path):
    out = tmp_path / "run"
    code = (
        "import sys, time\n"
        "from redpar.deploy.runlock import RunLock\n"
        f"lock = RunLock({str(out)!r}).acquire()\n"
        "print('locked', flush=True)\n"
        "time.sleep(60)\n"
    )
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "locked"
        with pytest.raises(RunLocked, match=f"PID {proc.pid}"):
            RunLock(out).acquire()
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
        proc.stdout.close()
    assert (out / LOCK_NAME).read_text().strip() == str(proc.pid)  # the stale file is still there...
    with RunLock(out) as lock:  # ...and does not block
        assert lock.held
    assert not lock.held


def test_an_earlier_run_is_moved_aside_not_mixed(art, tmp_path):
    out = tmp_path / "run"
    cfg = LoopConfig(duration_s=0.03, handle_signals=False)
    clock = VirtualClock()
    s1 = deploy(art, FakeBoard(art, clock), cfg, out_dir=out, clock=clock, plots=False)
    (out / "notes.txt").write_text("mine")
    clock = VirtualClock()
    s2 = deploy(art, FakeBoard(art, clock), LoopConfig(duration_s=0.05, handle_signals=False), out_dir=out,
                clock=clock, plots=False)
    prev = out / s2["previous_run_moved_to"].rsplit("/", 1)[-1]
    assert s1["previous_run_moved_to"] is None and prev.parent == out and prev.name.startswith("previous-")
    assert sorted(p.name for p in prev.iterdir()) == ["log.bin", "log.json", "summary.json"]
    assert read_log(prev)["n"] == s1["ticks"] + 1 == 31
    assert read_log(out)["n"] == s2["ticks"] + 1 == 51
    assert (out / "notes.txt").read_text() == "mine"  # not a run file: left alone


def test_discard_leaves_the_file_system_as_before(tmp_path):
    """A run that fails before writing (its board would not configure) gives the folder back untouched: the
    lock file and the folders the lock created are removed; a folder holding anything else is kept."""
    from redpar.deploy.runlock import RunLock

    new = tmp_path / "a" / "b" / "run"
    lock = RunLock(new).acquire()
    assert lock.held and (new / ".redpar-run.lock").exists()
    lock.discard()
    assert not lock.held and not (tmp_path / "a").exists()
    (tmp_path / "kept").mkdir()
    (tmp_path / "kept" / "notes.txt").write_text("mine")
    lock = RunLock(tmp_path / "kept").acquire()
    lock.discard()
    assert sorted(p.name for p in (tmp_path / "kept").iterdir()) == ["notes.txt"]
    assert RunLock(new).acquire().held  # and the folder can be locked again at once


def test_runs_moved_aside_within_one_microsecond_get_numbered_folders(tmp_path, monkeypatch):
    """Three earlier runs moved aside at the same clock reading: ``previous-<UTC>``, then ``-1``, ``-2`` —
    none overwritten, each run's files in its own folder."""
    import datetime as dt

    from redpar.deploy import runlock as rl

    frozen = dt.datetime(2026, 12, 15, 4, 0, 0, 123456, tzinfo=dt.UTC)

    class _Frozen(dt.datetime):
        @classmethod
        def now(cls, tz=None):
            return frozen

    monkeypatch.setattr(rl._dt, "datetime", _Frozen)
    moved = []
    for run in range(4):
        with RunLock(tmp_path) as lock:
            moved.append(lock.moved_to)
            (tmp_path / "summary.json").write_text(json.dumps({"run": run}))  # the run's own file
    stamp = "previous-20261215T040000.123456Z"
    assert moved[0] is None
    assert [m.name for m in moved[1:]] == [stamp, f"{stamp}-1", f"{stamp}-2"]
    assert [json.loads((m / "summary.json").read_text())["run"] for m in moved[1:]] == [0, 1, 2]
