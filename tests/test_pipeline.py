"""redpar._pipeline: stages as subprocesses, side by side, each after the stages it needs (no JAX)."""

from __future__ import annotations

import sys
import threading
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from redpar import _pipeline

#: A stand-in for the ``redpar`` command: ``SCRIPT LOG NAME SECONDS CODE [TEXT…]`` appends "start NAME t"
#: and "end NAME t" (monotonic time) to LOG around a sleep, prints each TEXT (a "BAR:" prefix prints it as
#: a progress bar's redraw, ended by a carriage return), and exits with CODE.  A child inherits the signal
#: mask of a pipeline in process mode (SIGINT/SIGTERM blocked); the ``redpar`` command takes them in its
#: signal thread, this script unblocks them (default action: the process ends).
SCRIPT = r"""
import signal, sys, time
signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT, signal.SIGTERM})  # as redpar's own signal thread
log, name, secs, code, *texts = sys.argv[1:]
with open(log, "a") as f:
    f.write(f"start {name} {time.monotonic()}\n")
for t in texts:
    if t.startswith("BAR:"):
        sys.stdout.write(t[4:] + "\r")
    else:
        print(t)
    sys.stdout.flush()
time.sleep(float(secs))
with open(log, "a") as f:
    f.write(f"end {name} {time.monotonic()}\n")
sys.exit(int(code))
"""


@dataclass
class St:
    name: str
    args: list[str]
    after: tuple[str, ...] = ()
    exit_code: int | None = None
    seconds: float = 0.0
    notes: list[str] = field(default_factory=list)


def _times(log: Path) -> dict[tuple[str, str], float]:
    out = {}
    for line in log.read_text().splitlines():
        kind, name, t = line.split()
        out[(kind, name)] = float(t)
    return out


def _run(stages, jobs, **kw):
    lines: list[str] = []
    lock = threading.Lock()

    def echo(s: str) -> None:
        with lock:
            lines.append(s)

    _pipeline.run_parallel(stages, jobs=jobs, echo=echo, command=[sys.executable, "-c", SCRIPT], **kw)
    return lines


def test_stages_wait_for_what_they_need_and_run_side_by_side(tmp_path):
    log = str(tmp_path / "log")
    a = St("a", [log, "a", "0.6", "0", "hello from a"])
    b = St("b", [log, "b", "0.6", "0"])
    c = St("c", [log, "c", "0.1", "3"], after=("a",))
    d = St("d", [log, "d", "0.1", "0"], after=("b", "c"))
    lines = _run([a, b, c, d], jobs=2)
    t = _times(Path(log))
    # a and b overlap (two jobs); c starts after a ended, d after both b and c
    assert t[("start", "b")] < t[("end", "a")] and t[("start", "a")] < t[("end", "b")]
    assert t[("start", "c")] >= t[("end", "a")]
    assert t[("start", "d")] >= max(t[("end", "b")], t[("end", "c")])
    # a failed stage does not stop the ones after it (they decide what a missing input means)
    assert (a.exit_code, b.exit_code, c.exit_code, d.exit_code) == (0, 0, 3, 0)
    assert a.seconds >= 0.6 and c.seconds >= 0.1
    assert "[a] hello from a" in lines


def test_one_job_runs_the_stages_one_after_another_in_order(tmp_path):
    log = str(tmp_path / "log")
    stages = [St(n, [log, n, "0.05", "0"]) for n in "xyz"]
    _run(stages, jobs=1)
    t = _times(Path(log))
    assert t[("end", "x")] <= t[("start", "y")] and t[("end", "y")] <= t[("start", "z")]


def test_prepare_changes_or_skips_a_stage_and_hooks_see_each_end(tmp_path):
    log = str(tmp_path / "log")
    a = St("a", [log, "a", "0.05", "0"])
    b = St("b", [log, "b", "0.05", "0"], after=("a",))
    skipped = St("s", [log, "s", "0.05", "0"], after=("a",))

    def prepare(st) -> bool:
        if st.name == "s":
            st.exit_code = 7
            return False
        if st.name == "b":
            st.args[3] = "4"  # its exit code
        return True

    started, ended = [], []
    _run([a, b, skipped], jobs=2, prepare=prepare, on_start=lambda st: started.append(st.name),
         on_end=lambda st: ended.append((st.name, st.exit_code)))
    assert sorted(started) == ["a", "b"] and sorted(ended) == [("a", 0), ("b", 4)]
    assert skipped.exit_code == 7 and ("start", "s") not in _times(Path(log))


def test_bar_redraws_are_thinned_and_lines_relayed_whole(tmp_path):
    log = str(tmp_path / "log")
    # three redraws in one burst: the first is relayed, the next two fall within BAR_EVERY_S of it
    a = St("a", [log, "a", "0.05", "0", "BAR:1/3", "BAR:2/3", "BAR:3/3", "done"])
    lines = _run([a], jobs=1)
    assert lines == ["[a] 1/3", "[a] done"]


def test_extra_arguments_are_appended(tmp_path):
    log = str(tmp_path / "log")
    a = St("a", [log, "a", "0.0"])  # its exit code comes from extra_args
    _run([a], jobs=1, extra_args=lambda st: ["5", "extra"])
    assert a.exit_code == 5


@pytest.mark.parametrize("bad", ["unknown", "jobs"])
def test_bad_pipelines_are_value_errors(tmp_path, bad):
    stages = [St("a", ["x"], after=("nope",) if bad == "unknown" else ())]
    with pytest.raises(ValueError, match="unknown stages" if bad == "unknown" else "jobs must be"):
        _pipeline.run_parallel(stages, jobs=0 if bad == "jobs" else 1, echo=print)


def test_a_signal_to_the_pipeline_ends_its_running_stages_and_starts_no_more(tmp_path):
    """The pipeline in process mode (the ``redpar`` command's signal thread): SIGTERM while a 30 s stage
    runs ends that stage at once (its exit status 128 + 15), the stage after it never starts, and the
    process ends with 143 after the pipeline has returned (the stage's end is reported first)."""
    import signal
    import subprocess
    import time

    log = tmp_path / "log"
    driver = (
        "import sys\n"
        "from redpar import _signals, _pipeline\n"
        "_signals.install_process_handlers()\n"
        "class St:\n"
        "    def __init__(s, n, a, after=()):\n"
        "        s.name, s.args, s.after, s.exit_code, s.seconds = n, a, after, None, 0.0\n"
        f"log = {str(log)!r}\n"
        "a = St('a', [log, 'a', '30', '0'])\n"
        "b = St('b', [log, 'b', '0', '0'], after=('a',))\n"
        f"_pipeline.run_parallel([a, b], jobs=1, echo=print, command=[sys.executable, '-c', {SCRIPT!r}])\n"
        "print('codes', a.exit_code, b.exit_code, flush=True)\n"
        "_signals.finish(0)\n"
    )
    proc = subprocess.Popen([sys.executable, "-c", driver], stdout=subprocess.PIPE, text=True)
    t0 = time.monotonic()
    while not (log.exists() and "start a" in log.read_text()):
        assert proc.poll() is None and time.monotonic() - t0 < 60, "the stage did not start"
        time.sleep(0.01)
    proc.send_signal(signal.SIGTERM)
    out, _ = proc.communicate(timeout=60)
    assert proc.returncode == 143, out
    assert "codes 143 None" in out
    assert time.monotonic() - t0 < 30  # the 30 s stage did not run out
    assert "start b" not in log.read_text()
