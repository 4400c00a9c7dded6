"""Stages of a pipeline as ``redpar`` subprocesses, several at once, each when the stages it needs have ended.

What ``redpar demo`` uses to run its independent stages side by side (verification, the reproduction, the
identification chain, the tuning runs) on a machine with more than one core.  Each stage is one command line
of the ``redpar`` command, started as ``python -m redpar ARGS`` once every stage named in its ``after`` has
ended (whatever its exit status: the stage itself decides what a missing input means).  At most ``jobs``
run at once; among the stages that are ready, the first in the given order starts first.

What each stage prints (its stdout and stderr, merged) is relayed line by line, each line prefixed with the
stage's name; a progress bar's redraws (text ended by a carriage return) are relayed at most once every
:data:`BAR_EVERY_S` seconds per stage, as lines.  Every stage shares the persistent compilation cache of
the command (:mod:`redpar._cache`), so a program compiled by one stage is loaded by the others.

A SIGINT/SIGTERM to the pipeline's process (the ``redpar`` command's signal thread) is passed on to every
running stage, no further stage starts, and the pipeline returns once the running ones have ended.
"""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any, Protocol

__all__ = ["BAR_EVERY_S", "PipelineStage", "run_parallel"]

#: The least interval between two relayed redraws of one stage's progress bar [s].
BAR_EVERY_S = 5.0


class PipelineStage(Protocol):
    """What :func:`run_parallel` reads and writes of a stage."""

    name: str
    args: list[str]
    after: tuple[str, ...]
    exit_code: int | None
    seconds: float


class _Relay:
    """Copies one stage's output to ``echo``, line by line, prefixed (module docstring)."""

    def __init__(self, name: str, stream: Any, echo: Callable[[str], None], lock: threading.Lock) -> None:
        self.name, self.stream, self.echo, self.lock = name, stream, echo, lock
        self.thread = threading.Thread(target=self._run, name=f"relay-{name}", daemon=True)
        self.thread.start()

    def _emit(self, text: str) -> None:
        text = text.strip()
        if text:
            with self.lock:
                self.echo(f"[{self.name}] {text}")

    def _run(self) -> None:
        buf, last_bar = "", 0.0
        for chunk in iter(lambda: self.stream.read1(4096), b""):
            buf += chunk.decode("utf-8", errors="replace")
            while True:
                i_n, i_r = buf.find("\n"), buf.find("\r")
                if i_n < 0 and i_r < 0:
                    break
                if i_r >= 0 and (i_n < 0 or i_r < i_n):  # a bar's redraw
                    seg, buf = buf[:i_r], buf[i_r + 1:]
                    now = time.monotonic()
                    if seg.strip() and now - last_bar >= BAR_EVERY_S:
                        last_bar = now
                        self._emit(seg)
                else:
                    seg, buf = buf[:i_n], buf[i_n + 1:]
                    self._emit(seg)
        self._emit(buf)
        self.stream.close()


def run_parallel(stages: Sequence[PipelineStage], *, jobs: int, echo: Callable[[str], None],
                 prepare: Callable[[PipelineStage], bool] | None = None,
                 on_start: Callable[[PipelineStage], None] | None = None,
                 on_end: Callable[[PipelineStage], None] | None = None,
                 extra_args: Callable[[PipelineStage], list[str]] | None = None,
                 command: Sequence[str] | None = None, poll_s: float = 0.02) -> None:
    """Run ``stages`` (module docstring) and set each one's ``exit_code`` and ``seconds`` [s].

    ``prepare(stage)`` runs when a stage is ready, before it starts: it may change ``stage.args``, and
    returning False skips the stage (its ``exit_code`` must then be set by ``prepare``).  ``on_start`` and
    ``on_end`` are told when a stage starts and ends (with ``exit_code`` and ``seconds`` set);
    ``extra_args(stage)`` are appended to its command line.  ``command``: the program and its first
    arguments (default ``python -m redpar``).  A stage named in ``after`` that is not in ``stages`` is an
    error (``ValueError``), as is ``jobs < 1``.
    """
    from . import _signals

    if jobs < 1:
        raise ValueError(f"run_parallel: jobs must be ≥ 1, got {jobs}")
    names = {st.name for st in stages}
    for st in stages:
        unknown = [a for a in st.after if a not in names]
        if unknown:
            raise ValueError(f"run_parallel: stage {st.name!r} comes after unknown stages {unknown}")
    cmd = list(command) if command is not None else [sys.executable, "-m", "redpar"]
    lock = threading.Lock()
    pending = list(stages)
    done: set[str] = set()
    running: dict[str, tuple[PipelineStage, subprocess.Popen[bytes], _Relay, float]] = {}
    stopping = threading.Event()

    def stop_all() -> None:  # the signal thread: pass the signal on, start nothing more
        stopping.set()
        for _, proc, _, _ in list(running.values()):
            try:
                proc.terminate()
            except OSError:
                pass

    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    with _signals.live_outputs(stop_all):
        while pending or running:
            started = False
            for st in list(pending):
                if stopping.is_set() or len(running) >= jobs:
                    break
                if any(a not in done for a in st.after):
                    continue
                pending.remove(st)
                if prepare is not None and not prepare(st):
                    done.add(st.name)
                    started = True
                    continue
                if on_start is not None:
                    with lock:
                        on_start(st)
                args = [*cmd, *st.args, *(extra_args(st) if extra_args is not None else [])]
                proc = subprocess.Popen(args, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                        stderr=subprocess.STDOUT, env=env)
                running[st.name] = (st, proc, _Relay(st.name, proc.stdout, echo, lock), time.perf_counter())
                started = True
            if stopping.is_set() and not running:
                break
            for name, (st, proc, relay, t0) in list(running.items()):
                code = proc.poll()
                if code is None:
                    continue
                relay.thread.join()
                st.exit_code = code if code >= 0 else 128 - code  # a stage killed by a signal: 128 + signal
                st.seconds = time.perf_counter() - t0
                del running[name]
                done.add(name)
                started = True
                if on_end is not None:
                    with lock:
                        on_end(st)
            if not started:
                time.sleep(poll_s)
