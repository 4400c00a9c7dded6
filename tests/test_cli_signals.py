"""SIGINT/SIGTERM sent to the real ``redpar`` command at every stage of its life.

Each case starts the console script (``.venv/bin/redpar``, else ``python -m redpar``) in its own
process and sends one signal: right after the process has blocked the two signals (its first
instruction, read from ``SigBlk`` in /proc — the heavy imports follow), during JAX's start-up and
compilation, while the simulated board is being configured (after the deploy's banner), during the
1 kHz loop (once the log exists), and at the very end (while the plots are drawn, after
``summary.json`` is written).  Every case must end with exit status 130 (SIGINT) or 143 (SIGTERM) —
an exit, not a death by signal, so no core dump — with exactly one stderr line about the signal
(after the deploy's one-line banner where it was printed), no traceback, no "Exception ignored";
and where the board was live, ``summary.json`` records the stop and the simulated plant's last
torque is zero.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from redpar import _signals

pytestmark = pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="needs Linux /proc")

_SCRIPT = Path(sys.executable).with_name("redpar")
COMMAND = [str(_SCRIPT)] if _SCRIPT.exists() else [sys.executable, "-m", "redpar"]
#: A job started in the background of a shell inherits SIGINT ignored (and a process keeps an
#: ignored signal ignored, redpar included); the user's terminal does not.  So each child first
#: restores the default disposition and then execs the command (through a small interpreter
#: rather than ``preexec_fn``, which would fork this multithreaded, JAX-importing process).
DEFAULT_SIGINT = [
    sys.executable,
    "-c",
    "import os, signal, sys; signal.signal(signal.SIGINT, signal.SIG_DFL); "
    "os.execv(sys.argv[1], sys.argv[1:])",
]
#: How long any one case may take before it counts as hung [s] (a loaded 2-core machine needs
#: about 10 s to import, load the artifact and compile the simulated board).
HANG_S = 90.0


def _blocked(pid: int) -> bool:
    """Whether the process's main thread blocks SIGINT and SIGTERM (its first instruction ran)."""
    try:
        text = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return False
    for line in text.splitlines():
        if line.startswith("SigBlk:"):
            mask = int(line.split()[1], 16)
            return all(mask & (1 << (s - 1)) for s in (signal.SIGINT, signal.SIGTERM))
    return False


def _threads(pid: int) -> int:
    try:
        return len(os.listdir(f"/proc/{pid}/task"))
    except OSError:
        return 0


class Run:
    """One ``redpar`` process with its stderr collected line by line as it comes."""

    def __init__(self, args: list[str], env: dict[str, str] | None = None) -> None:
        self.proc = subprocess.Popen(
            [*DEFAULT_SIGINT, *COMMAND, *args],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
            env={**os.environ, "REDPAR_DEBUG": "", **(env or {})},
        )
        self.err: list[str] = []
        self.t0 = time.monotonic()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stderr is not None
        for line in self.proc.stderr:
            self.err.append(line.rstrip("\n"))

    def wait_for(self, cond, what: str) -> None:
        while not cond():
            if self.proc.poll() is not None or time.monotonic() - self.t0 > HANG_S:
                self.proc.kill()
                self.proc.wait()
                self._reader.join(5)
                self.proc.stderr.close()
                pytest.fail(f"no {what}: exit {self.proc.returncode}, stderr {self.err}")
            time.sleep(0.002)

    def finish(self, sig: int) -> tuple[int, list[str]]:
        assert self.proc.poll() is None, f"exited ({self.proc.returncode}) before the signal: {self.err}"
        self.proc.send_signal(sig)
        code = self.proc.wait(timeout=HANG_S)
        self._reader.join(5)
        assert self.proc.stderr is not None
        self.proc.stderr.close()
        return code, self.err


def _check(code: int, err: list[str], sig: int, banner: bool) -> None:
    assert code == _signals.exit_code(sig) == 128 + sig, (code, err)  # an exit status, not a death
    text = "\n".join(err)
    assert "Traceback" not in text and "Exception ignored" not in text and "Fatal" not in text, text
    expected = ([err[0]] if banner else []) + [f"redpar: interrupted by {signal.Signals(sig).name}"]
    if banner:
        assert err[0].startswith("redpar deploy: "), err
    assert err == expected, err


# Every process started here inherits the session's compilation cache (tests/conftest.py sets
# REDPAR_COMPILATION_CACHE): each deploy loads the simulated board's compiled step instead of compiling it.


@pytest.fixture(scope="module")
def artifact(tmp_path_factory) -> Path:
    """A valid artifact with the longest watchdog timeout the envelope allows (0.2 s), so that a
    scheduling stall of the loaded test machine is not a watchdog stop before the signal."""
    from redpar.deploy.artifact import content_hash

    d = tmp_path_factory.mktemp("sigart")
    path = d / "controller.json"
    proc = subprocess.run(
        [*COMMAND, "export", "--region", "disc", "--out", str(path)],
        capture_output=True,
        text=True,
        timeout=HANG_S,
    )
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(path.read_text())
    doc["rig"]["limits"]["watchdog_s"] = 0.2
    doc["content_hash"]["value"] = content_hash(doc)
    path.write_text(json.dumps(doc))
    return path


@pytest.fixture
def deploy(artifact):
    def start(out: Path, duration: str, plots: bool = False) -> Run:
        args = ["deploy", "--artifact", str(artifact), "--duration", duration, "--out", str(out)]
        return Run(args + ([] if plots else ["--no-plots"]))

    return start


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_signal_during_imports(sig):
    run = Run(["info"])
    run.wait_for(lambda: _blocked(run.proc.pid), "the blocked signal mask")
    code, err = run.finish(sig)
    _check(code, err, sig, banner=False)
    assert time.monotonic() - run.t0 < HANG_S


def test_signal_during_jax_start_and_compile():
    # `redpar info` imports JAX, starts its CPU backend (a pool of threads: the process goes from
    # 2-4 threads to 16 or more) and compiles the model at three poses: the signal comes just after
    # the backend's threads appear, so in the backend's start-up or the first compilation
    run = Run(["info"])
    run.wait_for(lambda: _blocked(run.proc.pid), "the blocked signal mask")
    run.wait_for(lambda: _threads(run.proc.pid) >= 10, "JAX's CPU backend threads")
    code, err = run.finish(signal.SIGTERM)
    _check(code, err, signal.SIGTERM, banner=False)


def _zero_torque(summary: dict) -> None:
    tau = summary.get("sim_final_torque_nm")
    assert tau is not None and all(t == 0.0 for t in tau), summary.get("sim_final_torque_nm")


def test_signal_during_board_configuration(deploy, tmp_path):
    out = tmp_path / "run"
    run = deploy(out, "30")
    run.wait_for(lambda: any(e.startswith("redpar deploy: ") for e in run.err), "the deploy banner")
    code, err = run.finish(signal.SIGTERM)
    _check(code, err, signal.SIGTERM, banner=True)
    # configure runs inside live_outputs: the signal zeroed the board and the run stopped at once
    s = json.loads((out / "summary.json").read_text())
    assert s["stop_reason"] == "SIGTERM"
    _zero_torque(s)


def test_signal_during_the_loop(deploy, tmp_path):
    # (SIGTERM's path is the same from the signal thread on: the board-configuration case sends it)
    out = tmp_path / "run"
    run = deploy(out, "60")
    run.wait_for(lambda: (out / "log.bin").exists(), "the log")
    time.sleep(0.5)  # the loop is running (the log is opened just before the board goes live)
    code, err = run.finish(signal.SIGINT)
    _check(code, err, signal.SIGINT, banner=True)
    s = json.loads((out / "summary.json").read_text())
    assert s["stop_reason"] == "SIGINT", s["stop_reason"]
    assert s["ticks"] > 0
    _zero_torque(s)
    log = json.loads((out / "log.json").read_text())
    assert log  # the log's index was written at the stop


def test_signal_at_the_very_end(deploy, tmp_path):
    out = tmp_path / "run"
    run = deploy(out, "0.5", plots=True)
    run.wait_for(lambda: (out / "summary.json").exists(), "summary.json")  # the plots come next
    code, err = run.finish(signal.SIGINT)
    _check(code, err, signal.SIGINT, banner=True)
    s = json.loads((out / "summary.json").read_text())
    _zero_torque(s)  # the loop ended on its own; its last write was zero all the same


# --------------------------------------------------------------------------- redpar._signals itself

_SCRIPT_TEXT = r"""
import signal, sys, time
signal.signal(signal.SIGINT, signal.SIG_DFL)  # not ignored, as in a background job (see DEFAULT_SIGINT)
from redpar import _signals as s
s.install_process_handlers()
mode = sys.argv[1]
if mode == "plain":
    print("ready", flush=True)
    time.sleep(30)
elif mode == "live":
    with s.live_outputs(lambda: print("zero", s.requested(), flush=True)):
        print("ready", flush=True)
        while s.requested() is None:
            time.sleep(0.001)
        print("stopping", flush=True)
        time.sleep(float(sys.argv[2]))  # the loop's own teardown, still live: a second signal forces the exit
    print("teardown", flush=True)
    time.sleep(0.3)
s.finish(0)
"""


def _signals_script(mode: str, sigs: list[int], teardown_s: float = 0.3) -> tuple[int, str, str]:
    """Run the script; send the first signal once it is ready, each further one once it says
    ``stopping`` (the first was taken)."""
    proc = subprocess.Popen(
        [sys.executable, "-c", _SCRIPT_TEXT, mode, str(teardown_s)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert proc.stdout is not None
    lines = [proc.stdout.readline()]
    assert lines == ["ready\n"]
    for n, sig in enumerate(sigs):
        if n:
            while lines[-1] not in ("stopping\n", ""):
                lines.append(proc.stdout.readline())
        proc.send_signal(sig)
    out, err = proc.communicate(timeout=60)
    return proc.returncode, "".join(lines[1:]) + out, err


def test_process_mode_exits_at_once_outside_live_outputs():
    t0 = time.monotonic()
    code, out, err = _signals_script("plain", [signal.SIGTERM])
    assert (code, out, err) == (143, "", "redpar: interrupted by SIGTERM\n")
    assert time.monotonic() - t0 < 10  # not the 30 s sleep


def test_process_mode_zeroes_live_outputs_and_lets_the_run_finish():
    code, out, err = _signals_script("live", [signal.SIGINT])
    assert (code, err) == (130, "redpar: interrupted by SIGINT\n")
    assert out == "zero 2\nstopping\nteardown\n"  # zeroed from the signal thread, then a clean stop


def test_a_second_signal_forces_the_exit_with_the_first_code():
    # SIGTERM while live (zero, stop requested), then SIGINT during the live teardown: zeroed
    # again and the process ends at once, with SIGTERM's code and still one line
    code, out, err = _signals_script("live", [signal.SIGTERM, signal.SIGINT], teardown_s=30.0)
    assert (code, err) == (143, "redpar: interrupted by SIGTERM\n")
    assert out == "zero 15\nstopping\nzero 15\n"


def test_library_mode_records_and_restores_the_handlers():
    before = signal.getsignal(signal.SIGINT)
    zeroed = []
    _signals.clear()
    try:
        with _signals.scoped_handlers():
            with _signals.live_outputs(lambda: zeroed.append(_signals.requested())):
                os.kill(os.getpid(), signal.SIGINT)
                time.sleep(0.01)  # the handler runs between bytecodes
            assert _signals.requested() == signal.SIGINT  # recorded: no KeyboardInterrupt
            os.kill(os.getpid(), signal.SIGTERM)  # outside live outputs: recorded only (the first stays)
            time.sleep(0.01)
        assert zeroed == [signal.SIGINT] and _signals.requested() == signal.SIGINT
        assert signal.getsignal(signal.SIGINT) is before
    finally:
        _signals.clear()
    assert _signals.requested() is None
