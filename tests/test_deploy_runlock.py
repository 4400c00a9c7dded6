"""One run per output folder: the flock, the refusal, a killed holder, an earlier run moved aside once the run
starts, a symlink or foreign file at the lock's path refused and never written through, a failed run leaving
the folder as it found it, the lock file kept while held, and three runs racing for one folder."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time

import pytest

import redpar  # noqa: F401
from redpar.cli import main as cli_main
from redpar.deploy import (
    LoopConfig,
    RealClock,
    RunLock,
    RunLocked,
    VirtualClock,
    build_artifact,
    deploy,
    read_log,
    save_artifact,
)
from redpar.deploy.runlock import LOCK_NAME, ForeignLockFile
from redpar.errors import BoardError, InvalidInputError, exit_code_for
from tests.deploy_helpers import LOOSE_LIMITS, LOOSE_UNSAFE, TEST_CREATED_UTC, TEST_DISC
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
            assert lock.moved_to is None  # nothing moves before the run starts
            moved.append(lock.begin())
            (tmp_path / "summary.json").write_text(json.dumps({"run": run}))  # the run's own file
    stamp = "previous-20261215T040000.123456Z"
    assert moved[0] is None
    assert [m.name for m in moved[1:]] == [stamp, f"{stamp}-1", f"{stamp}-2"]
    assert [json.loads((m / "summary.json").read_text())["run"] for m in moved[1:]] == [0, 1, 2]


# --------------------------------------------------------------------------- helpers of the tests below

_LIMITS, _UNSAFE = LOOSE_LIMITS, LOOSE_UNSAFE  # about the folder, not the shared machine's timing


@pytest.fixture(scope="module")
def artifact_file(tmp_path_factory):
    art = build_artifact(region=TEST_DISC, limits=_LIMITS, created_utc=TEST_CREATED_UTC, allow_unsafe=_UNSAFE)
    return save_artifact(art, tmp_path_factory.mktemp("art") / "controller.json")


def _deploy_args(artifact_file, out, *extra):
    return ["deploy", "--artifact", str(artifact_file), "--duration", "0.05", "--out", str(out), "--no-plots",
            *[a for f in _UNSAFE for a in ("--allow-unsafe", f)], *extra]


def _snapshot(folder):
    """Every path under ``folder`` with its bytes (None for a folder) and whether it is a link."""
    out = {}
    for p in sorted(folder.rglob("*")):
        rel = str(p.relative_to(folder))
        out[rel] = ("link", os.readlink(p)) if p.is_symlink() else (None if p.is_dir() else p.read_bytes())
    return out


def _one_error_line(err):
    lines = [ln for ln in err.splitlines() if ln.strip() and not ln.startswith("redpar deploy:")]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


# --------------------------------------------------------------------------- the lock file is never followed


def test_a_symlink_at_the_lock_path_is_refused_and_its_target_untouched(artifact_file, tmp_path, capsys):
    """``ln -s ~/precious.txt out/run/.redpar-run.lock`` then a deploy into out/run: exit 3, one line naming
    the link, the file outside --out untouched (bytes and modification time), nothing written into the
    folder; the same for a dangling link (which O_CREAT alone would create a file through)."""
    precious = tmp_path / "home" / "precious.txt"
    precious.parent.mkdir()
    precious.write_text("my thesis\n")
    before = (precious.read_bytes(), precious.stat().st_mtime_ns)
    out = tmp_path / "out" / "run"
    out.mkdir(parents=True)
    (out / LOCK_NAME).symlink_to(precious)
    code = cli_main(_deploy_args(artifact_file, out))
    line = _one_error_line(capsys.readouterr().err)
    assert code == 3 and "symbolic link" in line and LOCK_NAME in line
    assert (precious.read_bytes(), precious.stat().st_mtime_ns) == before
    assert _snapshot(out) == {LOCK_NAME: ("link", str(precious))}
    dangling = tmp_path / "home" / "not-yet.txt"
    (out / LOCK_NAME).unlink()
    (out / LOCK_NAME).symlink_to(dangling)
    with pytest.raises(ForeignLockFile, match="symbolic link"):
        RunLock(out).acquire()
    assert not dangling.exists() and not os.path.lexists(out / "log.json")


@pytest.mark.parametrize("kind", ["hard link", "folder", "fifo", "other contents"])
def test_a_foreign_file_at_the_lock_path_is_refused_and_left_as_it_is(tmp_path, kind):
    """A hard link to another file, a folder, a FIFO or a file with other contents where the lock file goes:
    ForeignLockFile (exit code 3), nothing changed."""
    out = tmp_path / "run"
    out.mkdir()
    path = out / LOCK_NAME
    other = tmp_path / "other.txt"
    other.write_text("not a lock\n")
    if kind == "hard link":
        os.link(other, path)
    elif kind == "folder":
        path.mkdir()
    elif kind == "fifo":
        os.mkfifo(path)
    else:
        path.write_text("results of the last calibration\n")
    before = _snapshot(tmp_path) if kind != "fifo" else None
    with pytest.raises(ForeignLockFile) as err:
        RunLock(out).acquire()
    assert exit_code_for(err.value) == 3 and str(path) in str(err.value) and "\n" not in str(err.value)
    if before is not None:
        assert _snapshot(tmp_path) == before
    assert other.read_text() == "not a lock\n"


# --------------------------------------------------------------------------- a failed run changes nothing


def test_a_failed_deploy_into_an_earlier_runs_folder_leaves_it_exactly_as_it_was(artifact_file, tmp_path,
                                                                                  capsys):
    """Deploy into f/m1, then again with ``--board comedi --device /nonexistent``: exit 5, one line, and the
    folder — the first run's log, summary and lock file — byte for byte as it was (no previous-<stamp>/)."""
    out = tmp_path / "f" / "m1"
    assert cli_main(_deploy_args(artifact_file, out)) == 0
    capsys.readouterr()
    before = _snapshot(tmp_path)
    assert {f"f/m1/{n}" for n in ("log.bin", "log.json", "summary.json", LOCK_NAME)} <= set(before)
    code = cli_main(_deploy_args(artifact_file, out, "--board", "comedi", "--device", "/nonexistent"))
    _one_error_line(capsys.readouterr().err)
    assert code == 5
    assert _snapshot(tmp_path) == before


def test_a_failed_deploy_into_a_new_folder_leaves_no_trace(artifact_file, tmp_path, capsys):
    """The same failure into a folder that did not exist: not even the folders are left behind."""
    code = cli_main(_deploy_args(artifact_file, tmp_path / "new" / "run", "--board", "comedi", "--device",
                                 "/nonexistent"))
    _one_error_line(capsys.readouterr().err)
    assert code == 5 and list(tmp_path.iterdir()) == []


def test_a_run_whose_board_fails_before_the_first_tick_moves_the_earlier_run_back(art, tmp_path):
    """The board configures but its activation fails (library deploy): deploy raises the board's error, and
    the folder holds the earlier run's files again, unchanged, with no previous-<stamp>/ folder."""
    out = tmp_path / "run"
    clock = VirtualClock()
    deploy(art, FakeBoard(art, clock), LoopConfig(duration_s=0.02, handle_signals=False), out_dir=out,
           clock=clock, plots=False)
    before = _snapshot(out)

    def fail():
        raise BoardError("injected: amplifier enable line did not come up")

    clock = VirtualClock()
    with pytest.raises(BoardError, match="amplifier enable"):
        deploy(art, FakeBoard(art, clock, on={"activate": fail}),
               LoopConfig(duration_s=0.02, handle_signals=False), out_dir=out, clock=clock, plots=False)
    assert _snapshot(out) == before


def test_moving_aside_that_fails_half_way_moves_back_what_it_moved(tmp_path, monkeypatch):
    """``begin`` moves the earlier run's files one by one; a rename that fails (here the third) moves the
    first two back, removes the empty previous-<stamp>/ folder and raises InvalidInputError (exit 3)."""
    from redpar.deploy import runlock as rl

    for name in ("log.bin", "log.json", "summary.json"):
        (tmp_path / name).write_text(name)
    before = _snapshot(tmp_path)
    real = os.replace
    calls = []

    def flaky(src, dst):
        calls.append(src)
        if len(calls) == 3:
            raise OSError(5, "Input/output error")
        return real(src, dst)

    monkeypatch.setattr(rl.os, "replace", flaky)
    with RunLock(tmp_path) as lock, pytest.raises(InvalidInputError, match="cannot move"):
        lock.begin()
    monkeypatch.setattr(rl.os, "replace", real)
    after = _snapshot(tmp_path)
    assert {k: v for k, v in after.items() if k != LOCK_NAME} == before
    assert len(calls) == 5  # three moves aside (the last failing), two back


# --------------------------------------------------------------------------- the lock file stays while held


def test_a_run_that_opened_a_removed_lock_file_starts_over_and_never_shares_the_folder(tmp_path):
    """Run B opens the lock file; run A (which created it) discards it — removing it while holding it — before
    B's flock.  B's flock on the removed file succeeds, but the path no longer names that file: B starts over,
    creates and locks a new lock file, and a third run C is refused: never two holders."""
    out = tmp_path / "run"
    a = RunLock(out).acquire()

    class _B(RunLock):
        opened = 0

        def _open(self):
            fd, made = super()._open()
            _B.opened += 1
            if _B.opened == 1:
                a.discard()  # between B's open and B's flock
            return fd, made

    b = _B(out).acquire()
    try:
        assert _B.opened == 2 and b.held and not a.held
        st = (out / LOCK_NAME).stat()
        assert st.st_ino == os.fstat(b._fd).st_ino  # B holds the file the path names...
        assert (out / LOCK_NAME).read_text().strip() == str(os.getpid())
        with pytest.raises(RunLocked):  # ...so the next run is refused
            RunLock(out).acquire()
    finally:
        b.release()


def test_release_keeps_the_file_and_discard_removes_only_what_it_made(tmp_path):
    """A released lock leaves its file (emptied); discarding a lock whose file was there before leaves that
    file too (emptied, as it was); only a file the lock itself created is removed."""
    out = tmp_path / "run"
    with RunLock(out):
        pass
    assert (out / LOCK_NAME).read_text() == ""
    lock = RunLock(out).acquire()
    assert (out / LOCK_NAME).read_text().strip() == str(os.getpid())
    lock.discard()
    assert (out / LOCK_NAME).exists() and (out / LOCK_NAME).read_text() == ""


# --------------------------------------------------------------------------- three runs race for one folder

_RACER = """
import os, sys, time
from redpar.cli import run
go = {go!r}
print("ready", flush=True)
while not os.path.exists(go):
    time.sleep(0.001)
code = run({args!r})
print("exit", code, flush=True)
sys.exit(code)
"""


def test_three_runs_racing_for_one_folder_exactly_one_runs(artifact_file, tmp_path):
    """Three `redpar deploy` processes, released at the same instant into one folder holding an earlier run:
    exactly one runs (its log and summary in the folder, the earlier run in one previous-<stamp>/); the other
    two exit 3 with one line naming the holder, and leave nothing behind (no other file, no second
    previous-<stamp>/ folder)."""
    out = tmp_path / "run"
    out.mkdir()
    (out / "summary.json").write_text('{"earlier": true}')
    go = tmp_path / "go"
    args = _deploy_args(artifact_file, out)
    args[args.index("--duration") + 1] = "2"
    procs = [subprocess.Popen([sys.executable, "-c", _RACER.format(go=str(go), args=args)],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for _ in range(3)]
    try:
        for p in procs:
            assert p.stdout.readline().strip() == "ready"
        go.write_text("")
        results = [p.communicate(timeout=300) for p in procs]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait(10)
    codes = sorted(p.returncode for p in procs)
    losers = [err for p, (_, err) in zip(procs, results, strict=True) if p.returncode == 3]
    assert codes[0] in (0, 6) and codes[1:] == [3, 3], [r[1] for r in results]  # 6: a trip still ran
    for err in losers:
        line = _one_error_line(err)
        assert "another deploy is running into this folder (PID " in line
    names = sorted(p.name for p in out.iterdir())
    prev = [n for n in names if n.startswith("previous-")]
    assert len(prev) == 1 and names == sorted([LOCK_NAME, "log.bin", "log.json", "summary.json", *prev])
    assert json.loads((out / prev[0] / "summary.json").read_text()) == {"earlier": True}
    s = json.loads((out / "summary.json").read_text())
    assert s["ticks"] > 0 and s["previous_run_moved_to"].endswith(prev[0])
    assert read_log(out)["n"] == s["ticks"] + 1
