"""The 1 kHz deploy loop: read → estimate/control → write at absolute deadlines, with safety and logging.

A run has four phases (:func:`run_loop`, one :class:`_Run` holding the run's state):

1. **start** — inside the signal scope (:func:`redpar._signals.scoped_handlers` and
   :func:`~redpar._signals.live_outputs` with the board's ``zero_outputs``): configure the board if it is
   not yet, reset the controller, start the (idle) watchdog thread, apply the real-time settings
   (affinity, ``SCHED_FIFO``, ``mlockall``), collect and disable the garbage collector, activate the
   board and warm the tick up (a read, a few controller steps and a zero write, so that first-call costs
   and allocations happen here, not on the first deadline); a controller with ``check_start`` (a task's)
   refuses here, before any output, to start away from its reference's first row.  However long this takes,
   no deadline and no watchdog timer is running yet.
2. **arm** — the first deadline t0 is set one period after start-up ended, and the watchdog is armed
   with t0 as its first heartbeat.
3. **tick** — one :meth:`_Run.tick` per period: tick k's deadline is t0 + k·T (absolute: no drift however
   late a tick is); wait (the clock's sleep-then-spin), read, step the controller, write, stamp the
   watchdog, record.  The controller's reference advances one row per deadline, missed ones included
   (``advance_reference``), so that row k is the reference of deadline k.  ``lateness`` is wake −
   deadline, ``compute`` the controller's step alone (counts → DAC codes), ``cycle`` wake → write done.
   A tick whose work ends after the next deadline is an *overrun*; the loop then resumes on the next
   future grid point (the skipped periods are counted as ``missed``), never bunching ticks to catch up.
4. **stop** — always, on every path (end, trip, exception, signal, watchdog): zero the outputs,
   deactivate the board, stop the watchdog, undo the real-time settings, re-enable the collector, append
   the final ``SHUTDOWN`` record and close the log.

The log is the truth: each record holds the codes the board reports it actually wrote that tick
(:meth:`~redpar.deploy.board.Board.write` returns them: zero on a trip, a signal, after a watchdog latch,
in a dry run) and the flags that caused them; ``tau1..3`` are the torques those codes stand for.

Per tick nothing is allocated beyond CPython's float, int and small-tuple temporaries, and there is no
JAX call (the simulated board integrates its plant in plain Python, :mod:`redpar.deploy.plant_np`).

Threads: the watchdog's and the log flusher's failures are the run's (``THREAD``: zero, stop, reported in
``thread_failure``); a timing trip that the simulated board's own plant work caused is ``simulator_overrun``.

Signals: the loop polls :func:`redpar._signals.requested` (one call, no system call) before and after
each write; a request ends the run on that tick with zero written and the ``SIGNAL`` flag, and one that
arrives during start-up ends it before the first tick.  The stop reason is the signal's name.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import gc
import math
import os
import signal
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .. import _signals
from ..errors import BoardError, InvalidInputError
from .artifact import ControllerArtifact
from .board import Board
from .bounds import MAX_DURATION_S
from .clock import Clock, RealClock
from .controller import DacCodec, LoopController, TickController
from .log import FLUSHER_THREAD, TickLog, TickRecord
from .safety import (
    DRY_RUN,
    FAULT,
    OVERRUN,
    SATURATED,
    SHUTDOWN,
    SIGNAL,
    STALE,
    THREAD,
    TRIP_MASK,
    WATCHDOG,
    Watchdog,
    flag_names,
)

__all__ = ["SHUTDOWN", "LoopConfig", "LoopResult", "RealtimeSettings", "percentiles", "run_loop"]

#: Ticks of the warm-up (controller steps on a real read, before the first deadline).
WARMUP_STEPS = 3
#: With real time, the watchdog thread's SCHED_FIFO priority is the loop's plus this (it sleeps, and
#: preempts the loop only to zero the outputs).
WATCHDOG_PRIORITY_ABOVE = 5
#: With real time, the log flusher thread's SCHED_FIFO priority is the loop's minus this
#: (:meth:`~redpar.deploy.log.TickLog.use_realtime`).
FLUSHER_PRIORITY_BELOW = 1
#: Ticks whose timings are kept for the percentiles (the first 10 minutes at 1 kHz; 14 MB).
TIMING_CAP = 600_000
#: A timing trip (stale sample, watchdog) on a simulated board is the simulator's (stop reason
#: ``simulator_overrun``) when the simulator's own work took at least this share of the delay that tripped it.
SIMULATOR_SHARE = 0.5


@dataclass(frozen=True)
class LoopConfig:
    """Settings of one run.

    Attributes:
        duration_s: run length [s] (``None``: until a signal or a trip).
        dry_run: outputs disabled — the loop computes the commands (logged as ``tau_cmd1..3``) but writes
            the zero code (logged as ``code1..3``, with ``DRY_RUN``).
        realtime: try SCHED_FIFO, mlockall and CPU affinity; ``priority`` (1–99) and ``cpu`` (None: the
            last CPU).
        flush_every: ticks between two write-back requests of the log (the log's flusher thread runs
            ``fdatasync``; the tick only sets an event).
        handle_signals: take SIGINT/SIGTERM as stop requests (:mod:`redpar._signals`: the process handlers
            of the ``redpar`` command, else handlers installed for the run in the main thread).
        watchdog: run the watchdog thread (timeout from the artifact's ``limits.watchdog_s``).
        watchdog_priority: SCHED_FIFO priority (1–99) of the watchdog thread when permitted (default: the
            loop's ``priority`` + 5 with ``realtime``, else normal scheduling).
        spin_s: the last part of each wait spent spinning instead of sleeping [s] (RealClock; the default
            0.2 ms hides most of the scheduler's wake-up latency, a full period keeps a dedicated core hot).
    """

    duration_s: float | None = 10.0
    dry_run: bool = False
    realtime: bool = False
    priority: int = 80
    cpu: int | None = None
    flush_every: int = 250
    handle_signals: bool = True
    watchdog: bool = True
    spin_s: float = 2.0e-4
    watchdog_priority: int | None = None

    def __post_init__(self) -> None:
        d = self.duration_s
        number = isinstance(d, int | float) and not isinstance(d, bool)
        if d is not None and not (number and 0 < d <= MAX_DURATION_S):
            raise InvalidInputError(f"duration_s must be in (0, {MAX_DURATION_S:g}] s, got {d!r}")
        for name in ("priority", "watchdog_priority"):
            v = getattr(self, name)
            if v is not None and not (isinstance(v, int) and not isinstance(v, bool) and 1 <= v <= 99):
                raise InvalidInputError(f"{name} must be an integer in 1..99, got {v!r}")
        if int(self.flush_every) < 1:
            raise InvalidInputError(f"flush_every must be >= 1 tick, got {self.flush_every!r}")
        if not (0.0 <= float(self.spin_s) <= 1.0):
            raise InvalidInputError(f"spin_s must be in [0, 1] s, got {self.spin_s!r}")


@dataclass
class LoopResult:
    """What a run did: counts, timing arrays [µs] (one entry per tick, the first :data:`TIMING_CAP`
    ticks), the stop reason and the safety events.

    ``stop_reason``: ``completed``, ``safety``, ``watchdog``, ``simulator_overrun`` (a stale-sample or
    watchdog trip on a simulated board whose own plant work took at least :data:`SIMULATOR_SHARE` of the
    delay: the simulator could not keep up in real time — not a fault of the robot), ``fault``, ``SIGINT``,
    ``SIGTERM``.  A thread of the loop that fails (the watchdog, the log's flusher) trips the run
    (``safety``, flag ``THREAD``, outputs zeroed); ``thread_failure`` then names it and its error.
    ``fault_source`` (with ``fault``): ``"board"`` (configure, activate, read, write, zeroing),
    ``"controller"`` (the tick controller or its law) or ``"internal"`` (the loop itself, the log).
    ``wall_s``: measured time from the first deadline to the end of the last tick [s].
    ``watchdog_zeroed_at_s``: when the watchdog's zero write had returned, on the run's clock relative to
    the first deadline [s]; ``watchdog_stall_age_s``: the heartbeat's age when the watchdog fired;
    ``watchdog_zero_after_beat_s``: last heartbeat → zero written (NaN when the watchdog did not fire).
    ``startup_s``: duration of the start phase; ``realtime_apply_s``: of the real-time settings alone.
    ``final_q``: the last estimate [m]; ``final_reference``: the reference of the last tick [m] (the target
    of a set point).
    """

    ticks: int = 0
    overruns: int = 0
    missed: int = 0
    saturated: int = 0
    stale_reads: int = 0
    stop_reason: str = "not started"
    error: BaseException | None = None
    fault_source: str | None = None
    safety_events: list[dict[str, Any]] = field(default_factory=list)
    lateness_us: np.ndarray = field(default_factory=lambda: np.zeros(0))
    compute_us: np.ndarray = field(default_factory=lambda: np.zeros(0))
    cycle_us: np.ndarray = field(default_factory=lambda: np.zeros(0))
    final_q: tuple[float, float] = (math.nan, math.nan)
    final_reference: tuple[float, float] = (math.nan, math.nan)
    final_codes: list[int] = field(default_factory=list)
    realtime_messages: list[str] = field(default_factory=list)
    wall_s: float = 0.0
    startup_s: float = 0.0
    realtime_apply_s: float = 0.0
    watchdog_zeroed_at_s: float = math.nan
    watchdog_stall_age_s: float = math.nan
    watchdog_zero_after_beat_s: float = math.nan
    thread_failure: str | None = None


def percentiles(x: np.ndarray) -> dict[str, float]:
    """p50, p99, p999 and max of ``x`` (NaN-free; zeros for an empty array)."""
    if x.size == 0:
        return {"p50": 0.0, "p99": 0.0, "p999": 0.0, "max": 0.0}
    p = np.percentile(x, [50, 99, 99.9])
    return {"p50": float(p[0]), "p99": float(p[1]), "p999": float(p[2]), "max": float(np.max(x))}


class RealtimeSettings:
    """Applies and undoes affinity, SCHED_FIFO and mlockall for the calling thread (Linux), noting what
    failed."""

    MCL_CURRENT = 1
    MCL_FUTURE = 2

    def __init__(self, priority: int = 80, cpu: int | None = None, lock_memory: bool = True) -> None:
        self.priority = int(priority)
        self.cpu = cpu
        self.lock_memory = lock_memory
        self.messages: list[str] = []
        self._old_affinity: set[int] | None = None
        self._old_sched: tuple[int, int] | None = None
        self._locked = False

    def apply(self) -> list[str]:
        self._affinity()
        self._scheduler()
        if self.lock_memory:
            self._mlockall()
        return self.messages

    def _affinity(self) -> None:
        if not hasattr(os, "sched_setaffinity"):
            self.messages.append("affinity: not available on this OS")
            return
        try:
            self._old_affinity = os.sched_getaffinity(0)
            cpu = max(self._old_affinity) if self.cpu is None else int(self.cpu)
            os.sched_setaffinity(0, {cpu})
            self.messages.append(f"affinity: pinned to CPU {cpu}")
        except (OSError, ValueError) as exc:
            self._old_affinity = None
            self.messages.append(f"affinity: not set ({exc})")

    def _scheduler(self) -> None:
        if not hasattr(os, "sched_setscheduler"):
            self.messages.append("scheduler: SCHED_FIFO not available on this OS")
            return
        try:
            self._old_sched = (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self.priority))
            self.messages.append(f"scheduler: SCHED_FIFO priority {self.priority}")
        except (OSError, PermissionError) as exc:
            self._old_sched = None
            self.messages.append(
                f"scheduler: SCHED_FIFO not permitted ({exc}); running at normal priority — grant "
                f"CAP_SYS_NICE or an rtprio limit (/etc/security/limits.d) for real-time scheduling"
            )

    def _mlockall(self) -> None:
        try:
            libc = ctypes.CDLL(ctypes.util.find_library("c"), use_errno=True)
            if libc.mlockall(self.MCL_CURRENT | self.MCL_FUTURE) == 0:
                self._locked = True
                self.messages.append("memory: mlockall(MCL_CURRENT | MCL_FUTURE) done")
            else:
                err = ctypes.get_errno()
                self.messages.append(
                    f"memory: mlockall not permitted ({os.strerror(err)}); page faults may delay ticks "
                    f"— raise the memlock limit (ulimit -l) or grant CAP_IPC_LOCK"
                )
        except (OSError, AttributeError) as exc:
            self.messages.append(f"memory: mlockall unavailable ({exc})")

    def undo(self) -> None:
        if self._locked:
            libc = ctypes.CDLL(ctypes.util.find_library("c"), use_errno=True)
            libc.munlockall()
            self._locked = False
        if self._old_sched is not None:
            with contextlib.suppress(OSError):
                os.sched_setscheduler(0, self._old_sched[0], os.sched_param(self._old_sched[1]))
            self._old_sched = None
        if self._old_affinity is not None:
            with contextlib.suppress(OSError):
                os.sched_setaffinity(0, self._old_affinity)
            self._old_affinity = None


def _event(kind: list[str] | str, tick: int, t_s: float, detail: str) -> dict[str, Any]:
    return {
        "kind": kind if isinstance(kind, str) else "+".join(kind),
        "tick": int(tick),
        "t_s": float(t_s),
        "detail": detail,
    }


class _NoWatchdog:
    """Stands in for :class:`~redpar.deploy.safety.Watchdog` when there is none (virtual clock, off)."""

    fired = False

    def beat(self, now: float) -> None:
        pass


class _Run:
    """The state of one run and its phases (see the module docstring)."""

    def __init__(
        self,
        art: ControllerArtifact,
        board: Board,
        config: LoopConfig,
        clock: Clock,
        log: TickLog | None,
        controller: LoopController,
        on_tick: Callable[[int], None] | None,
    ) -> None:
        self.art, self.board, self.config, self.clock, self.log = art, board, config, clock, log
        self.ctrl = controller
        self.on_tick = on_tick
        self.res = LoopResult()
        self.period = art.sample_period
        dur = config.duration_s
        self.n_max = None if dur is None else max(1, int(round(dur / self.period)))
        self.cap = TIMING_CAP if self.n_max is None else min(self.n_max, TIMING_CAP)
        self.lat = np.zeros(self.cap)
        self.comp = np.zeros(self.cap)
        self.cyc = np.zeros(self.cap)
        self.dac = DacCodec.from_drive(art.drive)
        self.zero = [self.dac.zero_code] * 3
        self.rec = TickRecord()
        self.rt = RealtimeSettings(config.priority, config.cpu) if config.realtime else None
        self.wd: Watchdog | _NoWatchdog = _NoWatchdog()
        if config.watchdog and not clock.virtual:
            wd_priority = config.watchdog_priority
            if wd_priority is None and config.realtime:
                wd_priority = min(99, config.priority + WATCHDOG_PRIORITY_ABOVE)
            self.wd = Watchdog(art.limits.watchdog_s, self._on_stall, clock=clock.now, priority=wd_priority,
                               on_failure=self._on_thread_failure)
        self.wd_error: BaseException | None = None
        self.wd_sim_s = math.nan  # the simulator's work within the stall when the watchdog fired [s]
        #: (thread name, exception) of the first thread of the loop that failed
        self.thread_failed: tuple[str, BaseException] | None = None
        self.simulated = bool(getattr(board, "simulated", False))
        # the reference the controller follows, logged per tick: its own, or the fixed target
        self.has_ref = all(hasattr(controller, a) for a in ("xd", "yd", "ref_index"))
        self.target = (float(art.target[0]), float(art.target[1]))
        self.requested: Callable[[], int | None] = (
            _signals.requested if config.handle_signals else (lambda: None)
        )
        self.gc_was_enabled = gc.isenabled()
        # the tick's callees and limits, looked up once
        self.read, self.write, self.step = board.read, board.write, controller.step
        # a missed deadline advances the reference too: the reference stays on the deadline grid (wall clock)
        self.advance: Callable[[int], None] | None = getattr(controller, "advance_reference", None)
        self.now, self.sleep_until = clock.now, clock.sleep_until
        self.stale_after, self.max_stale = art.limits.stale_after_s, art.limits.max_stale_reads
        self.dry = config.dry_run
        self.t_start = clock.now()
        self.t0 = self.t_start + self.period  # set again by arm()
        self.t_end = math.nan
        self.k = 0  # grid index of the next deadline
        self.n = 0  # ticks run
        self.prev_stamp = math.nan
        self.stale_run = 0
        self.age = 0.0  # the last sample's age when the controller used it [s]
        self.overran = False

    # ------------------------------------------------------------------ phases
    @contextlib.contextmanager
    def signal_scope(self) -> Iterator[None]:
        """Signals are stop requests, and zero the outputs at once, from before configure to after stop."""
        if not self.config.handle_signals:
            yield
            return
        with _signals.scoped_handlers(), _signals.live_outputs(self.board.zero_outputs):
            yield

    def start(self) -> bool:
        """Configure, real-time settings, GC off, activate, warm-up.  False if a signal asks to stop."""
        board, ctrl, src = self.board, self.ctrl, "board"
        try:
            if not board.configured:
                board.configure(self.art)
            if self._signalled():
                return False
            src = "controller"
            ctrl.reset()
            src = "internal"
            if self.log is not None:
                self.log.on_failure = self._on_thread_failure
                if self.log.thread_error is not None:  # it failed before the run took it
                    self._on_thread_failure(FLUSHER_THREAD, self.log.thread_error)
            if isinstance(self.wd, Watchdog):
                self.wd.start()  # idle until armed; before the RT settings: normal scheduling, all CPUs
            if self.rt is not None:
                t = time.perf_counter()
                self.res.realtime_messages = self.rt.apply()
                self.res.realtime_apply_s = time.perf_counter() - t
                if self.log is not None:  # below the loop: never on the GIL while descheduled
                    self.log.use_realtime(max(1, self.config.priority - FLUSHER_PRIORITY_BELOW))
            gc.collect()
            gc.disable()
            src = "board"
            board.activate()
            self._warm_up()
        except Exception:
            if self.res.fault_source is None:  # the warm-up names the controller itself
                self.res.fault_source = src
            raise
        return not self._signalled()

    def _warm_up(self) -> None:
        """First calls of the tick's functions (a real read, controller steps, a zero write)."""
        board, ctrl = self.board, self.ctrl
        now = self.clock.now()
        board.read(now)
        c = board.counts
        try:
            for _ in range(WARMUP_STEPS):
                ctrl.step(c[0], c[1], c[2], self.period)
            check_start = getattr(ctrl, "check_start", None)
            if check_start is not None:  # a task starts where the robot is (its goal tolerance) or not
                check_start()
            ctrl.reset()
        except Exception:
            self.res.fault_source = "controller"
            raise
        written = board.write(self.zero)
        if not (isinstance(written, list | tuple) and len(written) == 3):
            raise BoardError(
                f"{board.name}: write() must return the 3 codes it put on the outputs, got {written!r}"
            )
        self.rec.t_s = self.rec.deadline_s = 0.0
        self._fill(written, 0)  # the record's first use, off the tick path

    def arm(self) -> None:
        """The first deadline, one period from now; the watchdog counts from it."""
        self.res.startup_s = self.clock.now() - self.t_start
        self.t0 = self.clock.now() + self.period
        if isinstance(self.wd, Watchdog):
            self.wd.arm(self.t0)
        self.res.stop_reason = "running"

    def tick(self) -> bool:
        """One period (see the module docstring).  Returns whether the loop goes on."""
        src = "board"
        try:
            deadline = self.t0 + self.k * self.period
            self.sleep_until(deadline)
            now = self.now
            wake = now()
            stamp = self.read(wake)
            c = self.board.counts
            dt = stamp - self.prev_stamp if self.n else self.period
            self.prev_stamp = stamp
            src = "controller"
            c0 = time.perf_counter()
            flags = self.step(c[0], c[1], c[2], dt)
            c1 = time.perf_counter()
            src = "internal"
            flags |= self._timing_flags(now() - stamp, dt) | self._stop_flags()
            trip = flags & TRIP_MASK | (STALE if self.stale_run >= self.max_stale else 0)
            if self.dry and not (trip or flags & SIGNAL):
                flags |= DRY_RUN
            src = "board"
            written = self.write(self.zero if (trip or flags & (SIGNAL | DRY_RUN)) else self.ctrl.codes)
            end = now()
            self.wd.beat(end)
            src = "internal"
            flags |= self._stop_flags()  # a latch, a signal or a failed thread during the write
            trip |= flags & (WATCHDOG | THREAD)
            self._account(wake, deadline, c1 - c0, end, flags, written)
            return self._go_on(wake, end, flags, trip)
        except Exception:
            self.res.fault_source = src
            raise

    def fault(self, exc: Exception) -> None:
        """An exception in start-up or a tick: recorded (the stop phase zeroes the outputs)."""
        res = self.res
        res.error = exc
        res.stop_reason = "fault"
        if res.fault_source is None:
            res.fault_source = "internal"
        res.safety_events.append(
            _event("fault", self.n, self.clock.now() - self.t0, f"{type(exc).__name__}: {exc}")
        )

    def stop(self) -> None:
        """Zero, deactivate, stop the watchdog, undo the real-time settings, final record, close the log."""
        self._board_call(self.board.zero_outputs, "zeroing the outputs")
        self._board_call(self.board.deactivate, "deactivate")
        if isinstance(self.wd, Watchdog):
            self.wd.stop()
            self._watchdog_report(self.wd)
            if self.wd.sched_message:
                self.res.realtime_messages.append(self.wd.sched_message)
        if self.rt is not None:
            self.rt.undo()
        if self.gc_was_enabled:
            gc.enable()
        res = self.res
        sig = self.requested()
        if sig is not None and res.stop_reason in ("running", "not started", "completed"):
            res.stop_reason = signal.Signals(sig).name
        if self.thread_failed is not None:
            name, exc = self.thread_failed
            res.thread_failure = f"{name}: {type(exc).__name__}: {exc}"
        if self.log is not None:
            try:
                self._shutdown_record(sig)
                self.log.close()
                if self.log.sched_message:
                    res.realtime_messages.append(self.log.sched_message)
            except Exception as exc:  # the log's own failure: recorded, never raised out of the stop phase
                ev = _event("fault", self.n, self.clock.now() - self.t0,
                            f"closing the log failed: {type(exc).__name__}: {exc}")
                if res.stop_reason in ("running", "completed"):
                    res.stop_reason = "fault"
                    res.safety_events.append(ev)
                else:  # the run already stopped for a reason: its event stays the last (the one reported)
                    res.safety_events.insert(max(len(res.safety_events) - 1, 0), ev)
                if res.error is None:
                    res.error = exc
                    res.fault_source = "internal"

    def result(self) -> LoopResult:
        res, m = self.res, min(self.n, self.cap)
        res.lateness_us = self.lat[:m].copy()
        res.compute_us = self.comp[:m].copy()
        res.cycle_us = self.cyc[:m].copy()
        res.final_q = (self.ctrl.x, self.ctrl.y) if self.n > 0 else (math.nan, math.nan)
        c = self.ctrl
        res.final_reference = (c.xd, c.yd) if self.has_ref else self.target  # type: ignore[attr-defined]
        res.final_codes = list(self.zero)
        res.wall_s = max(0.0, self.t_end - self.t0) if self.n > 0 else 0.0
        return res

    # ------------------------------------------------------------------ tick helpers
    def _signalled(self) -> bool:
        return self.requested() is not None

    def _stop_flags(self) -> int:
        """``SIGNAL`` if a stop was requested, ``WATCHDOG`` if the watchdog latched the outputs, ``THREAD``
        if a thread of the loop failed."""
        return ((SIGNAL if self.requested() is not None else 0) | (WATCHDOG if self.wd.fired else 0)
                | (THREAD if self.thread_failed is not None else 0))

    def _timing_flags(self, age: float, dt: float) -> int:
        """``STALE`` (counting the run of stale samples) and ``OVERRUN`` (of the previous tick)."""
        flags = OVERRUN if self.overran else 0
        self.age = age
        if age > self.stale_after or not (dt > 0.0):
            self.stale_run += 1
            self.res.stale_reads += 1
            return flags | STALE
        self.stale_run = 0
        return flags

    def _account(self, wake: float, deadline: float, compute: float, end: float, flags: int,
                 written: list[int]) -> None:
        """Timing arrays, the tick's log record and the counters."""
        n = self.n
        self.t_end = end
        if n < self.cap:
            self.lat[n] = (wake - deadline) * 1e6
            self.comp[n] = compute * 1e6
            self.cyc[n] = (end - wake) * 1e6
        if self.log is not None:
            r = self.rec
            r.t_s = wake - self.t0
            r.deadline_s = deadline - self.t0
            r.lateness_us = (wake - deadline) * 1e6
            r.compute_us = compute * 1e6
            r.cycle_us = (end - wake) * 1e6
            self._fill(written, flags)
            self.log.write(r)
            if n % self.config.flush_every == self.config.flush_every - 1:
                self.log.flush()
        self.n = n + 1
        self.res.ticks = n + 1
        if flags & SATURATED:
            self.res.saturated += 1

    def _fill(self, written: list[int], flags: int) -> None:
        """The record's state columns from the board and the controller, its codes from ``written``."""
        r, c, cnt, kinv, half = self.rec, self.ctrl, self.board.counts, self.dac.kinv, self.dac.half
        r.seq = self.n + 1
        r.count1, r.count2, r.count3 = cnt[0], cnt[1], cnt[2]
        r.theta1, r.theta2, r.theta3 = c.theta1, c.theta2, c.theta3
        r.x, r.y, r.vx, r.vy = c.x, c.y, c.vx, c.vy
        r.residual_m, r.s1, r.s2, r.min_sin_alpha = c.residual, c.s1, c.s2, c.min_sin
        r.tau_cmd1, r.tau_cmd2, r.tau_cmd3 = c.tau_cmd1, c.tau_cmd2, c.tau_cmd3
        w1, w2, w3 = written[0], written[1], written[2]
        r.code1, r.code2, r.code3 = w1, w2, w3
        r.tau1, r.tau2, r.tau3 = (w1 - half) * kinv[0], (w2 - half) * kinv[1], (w3 - half) * kinv[2]
        r.flags = flags
        if self.has_ref:
            r.x_d, r.y_d, r.ref_index = c.xd, c.yd, c.ref_index  # type: ignore[attr-defined]
        else:
            r.x_d, r.y_d = self.target

    def _go_on(self, wake: float, end: float, flags: int, trip: int) -> bool:
        """Stop on a trip or a signal; else the next deadline (skipping the missed ones) and the end."""
        if self.on_tick is not None:
            self.on_tick(self.n - 1)
        res = self.res
        if trip:
            detail = _trip_detail(self.ctrl, trip, self.stale_run, self.age, self.art.limits)
            reason = "watchdog" if trip & WATCHDOG else "safety"
            if trip & THREAD and self.thread_failed is not None:
                name, exc = self.thread_failed
                detail += (f"; the {_THREADS.get(name, name)} thread failed ({type(exc).__name__}: {exc}): "
                           f"stopped with zero outputs")
            elif trip == STALE and self.simulated:
                read_s = float(getattr(self.board, "last_read_plant_s", math.nan))
                if self._simulator_caused(read_s, self.age):
                    detail += "; " + _simulator_note(read_s, self.age, "the sample's age")
                    reason = "simulator_overrun"
            res.safety_events.append(_event(flag_names(trip), self.n - 1, wake - self.t0, detail))
            res.stop_reason = reason
            return False
        if flags & SIGNAL:
            res.stop_reason = signal.Signals(self.requested() or signal.SIGINT).name
            return False
        self.k += 1
        self.overran = end > self.t0 + self.k * self.period
        if self.overran:
            res.overruns += 1
            k_next = int(math.floor((end - self.t0) / self.period)) + 1
            res.missed += (k_next if self.n_max is None else min(k_next, self.n_max)) - self.k
            if self.advance is not None:
                self.advance(k_next - self.k)
            self.k = k_next
        if self.n_max is not None and self.k >= self.n_max:
            res.stop_reason = "completed"
            return False
        return True

    # ------------------------------------------------------------------ stop helpers
    def _on_stall(self, age: float) -> None:
        """The watchdog thread: latch and zero (the report is written by :meth:`stop`), then note how much of
        the stall the simulator's own work took (a simulated board)."""
        try:
            self.board.zero_outputs()
        except Exception as exc:  # reported by stop(); the loop's own zeroing follows
            self.wd_error = exc
        if self.simulated:
            with contextlib.suppress(Exception):
                self.wd_sim_s = float(self.board.simulator_s_since_write())  # type: ignore[attr-defined]

    def _on_thread_failure(self, name: str, exc: BaseException) -> None:
        """A thread of the loop failed (its own thread calls this): the loop trips on its next tick; a failed
        watchdog zeroes the outputs at once (there is no watchdog any more)."""
        if self.thread_failed is None:
            self.thread_failed = (name, exc)
        if name != FLUSHER_THREAD:
            with contextlib.suppress(Exception):
                self.board.zero_outputs()

    def _simulator_caused(self, sim_s: float, delay_s: float) -> bool:
        """Whether the simulator's own work ``sim_s`` took at least :data:`SIMULATOR_SHARE` of ``delay_s``."""
        return self.simulated and sim_s == sim_s and delay_s > 0.0 and sim_s >= SIMULATOR_SHARE * delay_s

    def _board_call(self, fn: Callable[[], None], what: str) -> None:
        try:
            fn()
        except Exception as exc:  # keep going: the rest of the teardown must run
            self.res.safety_events.append(
                _event("fault", self.n, self.clock.now() - self.t0, f"{what} failed: {exc}")
            )
            if self.res.error is None:
                self.res.error = exc
                self.res.fault_source = "board"
                self.res.stop_reason = "fault"

    def _watchdog_report(self, wd: Watchdog) -> None:
        if not wd.fired:
            return
        res, lim = self.res, self.art.limits
        res.watchdog_stall_age_s = wd.fired_age_s
        res.watchdog_zeroed_at_s = wd.done_at - self.t0
        res.watchdog_zero_after_beat_s = wd.done_at - (wd.fired_at - wd.fired_age_s)
        if self.wd_error is None:
            how = (f"outputs zeroed by the watchdog thread at t = {res.watchdog_zeroed_at_s:.4f} s, "
                   f"{res.watchdog_zero_after_beat_s * 1e3:.2f} ms after the last heartbeat")
        else:
            how = f"the watchdog's zero write failed ({self.wd_error}); zeroed again by the loop"
        detail = f"no tick for {wd.fired_age_s * 1e3:.1f} ms (limit {lim.watchdog_s * 1e3:.1f} ms): {how}"
        simulator = self._simulator_caused(self.wd_sim_s, wd.fired_age_s)
        if simulator:
            detail += "; " + _simulator_note(self.wd_sim_s, wd.fired_age_s, "the silence")
        seen = [e for e in res.safety_events if "watchdog" in e["kind"].split("+")]
        if seen:  # the tick that saw the latch: one event, with the watchdog's own account first
            seen[0]["detail"] = f"{detail}; {seen[0]['detail']}"
        else:
            res.safety_events.append(_event("watchdog", self.n, wd.fired_at - self.t0, detail))
        if res.stop_reason in ("running", "completed", "fault", "safety", "watchdog"):
            res.stop_reason = "simulator_overrun" if simulator else "watchdog"

    def _shutdown_record(self, sig: int | None) -> None:
        r = self.rec
        r.t_s = self.clock.now() - self.t0
        r.deadline_s = r.lateness_us = r.compute_us = r.cycle_us = math.nan
        flags = (
            SHUTDOWN
            | (WATCHDOG if self.wd.fired else 0)
            | (FAULT if self.res.error is not None else 0)
            | (SIGNAL if sig is not None else 0)
            | (THREAD if self.thread_failed is not None else 0)
        )
        self._fill(self.zero, flags)
        r.tau_cmd1 = r.tau_cmd2 = r.tau_cmd3 = 0.0
        self.log.write(r)  # type: ignore[union-attr]


def run_loop(
    art: ControllerArtifact,
    board: Board,
    config: LoopConfig = LoopConfig(),
    clock: Clock | None = None,
    log: TickLog | None = None,
    controller: LoopController | None = None,
    on_tick: Callable[[int], None] | None = None,
) -> LoopResult:
    """Configure and activate ``board``, run the loop, and always end with zero torque (see the module
    docstring).

    Args:
        art: the validated artifact.
        board: configured here (``configure``) unless already, then activated.
        clock: :class:`~redpar.deploy.clock.RealClock` by default; a
            :class:`~redpar.deploy.clock.VirtualClock` runs the loop faster than real time (tests; no
            watchdog thread then).
        log: where the per-tick records go (``None``: not logged; the timing arrays are kept regardless).
        controller: the per-tick controller, any :class:`~redpar.deploy.controller.LoopController`
            (default: a fresh :class:`~redpar.deploy.controller.TickController` for ``art``).
        on_tick: called with the tick index after each tick (tests: fault injection).

    Returns:
        the :class:`LoopResult`; an exception in the board or the controller is caught, recorded as a
        ``fault`` safety event and returned in ``error`` (``stop_reason = "fault"``, ``fault_source``
        says where) after the outputs were zeroed.
    """
    clock = RealClock(config.spin_s) if clock is None else clock
    run = _Run(art, board, config, clock, log, TickController(art) if controller is None else controller,
               on_tick)
    with run.signal_scope():
        try:
            if run.start():
                run.arm()
                while run.tick():
                    pass
        except Exception as exc:  # the board or the controller failed: zeroed by stop(), reported
            run.fault(exc)
        finally:
            run.stop()
    return run.result()


#: Thread names in one-line reports.
_THREADS = {"redpar-watchdog": "watchdog", FLUSHER_THREAD: "log's write-back (flusher)"}


def _simulator_note(sim_s: float, delay_s: float, what: str) -> str:
    return (f"the simulated board's plant step took {sim_s * 1e3:.1f} ms of {what} ({delay_s * 1e3:.1f} ms): "
            f"the simulator could not keep up in real time on this machine (not a fault of the robot)")


def _trip_detail(c: LoopController, trip: int, stale_run: int, age: float, lim: Any) -> str:
    parts = [f"q = ({c.x:.5f}, {c.y:.5f}) m"]
    names = flag_names(trip)
    if "encoder_closure" in names:
        parts.append(f"closure residual {c.residual:.3g} m > {lim.closure_residual_m:.3g} m")
    if "velocity" in names:
        parts.append(f"|q̇| = {math.hypot(c.vx, c.vy):.3g} m/s > {lim.task_speed_m_s:.3g} m/s")
    if "workspace" in names:
        parts.append("outside the artifact's region")
    if "singular" in names:
        parts.append(f"min|sin α| = {c.min_sin:.3g} < {lim.min_sin_alpha:.3g}")
    if "stale_read" in names:
        parts.append(f"{stale_run} stale samples in a row (last {age * 1e3:.2f} ms old)")
    if "fault" in names:
        parts.append("non-finite torque")
    if "watchdog" in names:
        parts.append("the watchdog latched the outputs at zero during this tick")
    if "tracking" in names:
        xd, yd = getattr(c, "xd", math.nan), getattr(c, "yd", math.nan)
        tol = getattr(c, "path_tolerance_m", None)
        parts.append(f"tracking error ‖q̂ − q_d‖ = {math.hypot(c.x - xd, c.y - yd) * 1e3:.3f} mm from the "
                     f"reference ({xd:.5f}, {yd:.5f}) m (row {getattr(c, 'ref_index', '?')}) > the path "
                     f"tolerance {math.nan if tol is None else tol * 1e3:g} mm")
    return "; ".join(parts)
