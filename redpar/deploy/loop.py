"""The 1 kHz deploy loop: read → estimate/control → write at absolute deadlines, with safety and logging.

Timing.  Tick k's deadline is t0 + k·T (absolute: no drift however late a tick is).  The loop waits for it
with the clock's sleep-then-spin (:class:`~redpar.deploy.clock.RealClock`), reads the board, runs the
:class:`~redpar.deploy.controller.TickController`, writes the codes, stamps the watchdog and appends the
record. ``lateness`` is wake − deadline, ``compute`` the controller's tick alone (counts → DAC codes),
``cycle`` wake → write done.  A tick whose work ends after the next deadline is an *overrun*; the loop then
resumes on the next future grid point (the skipped periods are counted as ``missed``), never bunching ticks
to catch up.

Real time (``LoopConfig.realtime``): CPU affinity (``os.sched_setaffinity``), ``SCHED_FIFO``
(``os.sched_setscheduler``) and ``mlockall(MCL_CURRENT | MCL_FUTURE)`` when permitted, each with a message
when not; the garbage collector is disabled during the loop.  All three are undone at the end.

Per tick nothing is allocated beyond CPython's float and int temporaries, and there is no JAX call (the
simulated board's compiled plant step is the board's business, not the controller's).

Safety (:mod:`redpar.deploy.safety`): torque saturation is counted; a trip flag (region, speed, closure
residual, singularity, stale reads, watchdog, exception) writes zero torque on that tick and stops the
loop.  Every exit path — normal end, trip, exception, SIGINT, SIGTERM — goes through one ``finally`` that
writes zero torque (``board.zero_outputs()``), deactivates the board, stops the watchdog, appends a final
``SHUTDOWN`` record with the zero codes and closes the log.  SIGINT/SIGTERM handlers only set a flag, so
the stop happens between ticks.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import math
import os
import signal
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .artifact import ControllerArtifact
from .board import Board
from .clock import Clock, RealClock
from .controller import TickController
from .log import TickLog
from .safety import DRY_RUN, FAULT, OVERRUN, SATURATED, STALE, TRIP_MASK, WATCHDOG, Watchdog, flag_names

__all__ = ["SHUTDOWN", "LoopConfig", "LoopResult", "RealtimeSettings", "percentiles", "run_loop"]

#: Flag of the final log record: the outputs were zeroed and the board deactivated.
SHUTDOWN = 1024


@dataclass(frozen=True)
class LoopConfig:
    """Settings of one run.

    Attributes:
        duration_s: run length [s] (``None``: until a signal or a trip).
        dry_run: outputs disabled — the loop computes and logs the commands but writes the zero code.
        realtime: try SCHED_FIFO, mlockall and CPU affinity; ``priority`` (1–99) and ``cpu`` (None: the
            last CPU).
        flush_every: ticks between two msync of the log (off the tick's critical path: after the write).
        handle_signals: install SIGINT/SIGTERM handlers (main thread only).
        watchdog: run the watchdog thread (timeout from the artifact's ``limits.watchdog_s``).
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


@dataclass
class LoopResult:
    """What a run did: counts, timing arrays [µs] (one entry per tick), the stop reason and the safety
    events."""

    ticks: int = 0
    overruns: int = 0
    missed: int = 0
    saturated: int = 0
    stale_reads: int = 0
    stop_reason: str = "not started"
    error: BaseException | None = None
    safety_events: list[dict[str, Any]] = field(default_factory=list)
    lateness_us: np.ndarray = field(default_factory=lambda: np.zeros(0))
    compute_us: np.ndarray = field(default_factory=lambda: np.zeros(0))
    cycle_us: np.ndarray = field(default_factory=lambda: np.zeros(0))
    final_q: tuple[float, float] = (math.nan, math.nan)
    final_codes: list[int] = field(default_factory=list)
    realtime_messages: list[str] = field(default_factory=list)
    wall_s: float = 0.0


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
        msgs = self.messages
        if hasattr(os, "sched_setaffinity"):
            try:
                self._old_affinity = os.sched_getaffinity(0)
                cpu = max(self._old_affinity) if self.cpu is None else int(self.cpu)
                os.sched_setaffinity(0, {cpu})
                msgs.append(f"affinity: pinned to CPU {cpu}")
            except (OSError, ValueError) as exc:
                self._old_affinity = None
                msgs.append(f"affinity: not set ({exc})")
        else:
            msgs.append("affinity: not available on this OS")
        if hasattr(os, "sched_setscheduler"):
            try:
                self._old_sched = (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self.priority))
                msgs.append(f"scheduler: SCHED_FIFO priority {self.priority}")
            except (OSError, PermissionError) as exc:
                self._old_sched = None
                msgs.append(
                    f"scheduler: SCHED_FIFO not permitted ({exc}); running at normal priority — grant "
                    f"CAP_SYS_NICE or an rtprio limit (/etc/security/limits.d) for real-time scheduling"
                )
        else:
            msgs.append("scheduler: SCHED_FIFO not available on this OS")
        if self.lock_memory:
            libc_name = ctypes.util.find_library("c")
            try:
                libc = ctypes.CDLL(libc_name, use_errno=True)
                if libc.mlockall(self.MCL_CURRENT | self.MCL_FUTURE) == 0:
                    self._locked = True
                    msgs.append("memory: mlockall(MCL_CURRENT | MCL_FUTURE) done")
                else:
                    err = ctypes.get_errno()
                    msgs.append(
                        f"memory: mlockall not permitted ({os.strerror(err)}); page faults may delay ticks "
                        f"— raise the memlock limit (ulimit -l) or grant CAP_IPC_LOCK"
                    )
            except (OSError, AttributeError) as exc:
                msgs.append(f"memory: mlockall unavailable ({exc})")
        return msgs

    def undo(self) -> None:
        if self._locked:
            libc = ctypes.CDLL(ctypes.util.find_library("c"), use_errno=True)
            libc.munlockall()
            self._locked = False
        if self._old_sched is not None:
            try:
                os.sched_setscheduler(0, self._old_sched[0], os.sched_param(self._old_sched[1]))
            except OSError:
                pass
            self._old_sched = None
        if self._old_affinity is not None:
            try:
                os.sched_setaffinity(0, self._old_affinity)
            except OSError:
                pass
            self._old_affinity = None


def _event(kind: list[str] | str, tick: int, t_s: float, detail: str) -> dict[str, Any]:
    return {
        "kind": kind if isinstance(kind, str) else "+".join(kind),
        "tick": int(tick),
        "t_s": float(t_s),
        "detail": detail,
    }


def run_loop(
    art: ControllerArtifact,
    board: Board,
    config: LoopConfig = LoopConfig(),
    clock: Clock | None = None,
    log: TickLog | None = None,
    controller: TickController | None = None,
    on_tick: Callable[[int], None] | None = None,
) -> LoopResult:
    """Configure and activate ``board``, run the loop, and always end with zero torque (see the module
    docstring).

    Args:
        art: the validated artifact.
        board: configured here (``configure``) unless already, then activated.
        clock: :class:`~redpar.deploy.clock.RealClock` by default; a
            :class:`~redpar.deploy.clock.VirtualClock` runs the loop faster than real time (tests).
        log: where the per-tick records go (``None``: not logged; the timing arrays are kept regardless).
        controller: the per-tick controller (default: a fresh one for ``art``).
        on_tick: called with the tick index after each tick (tests: fault injection).

    Returns:
        the :class:`LoopResult`; an exception in the board or the controller is caught, recorded as a
        ``fault`` safety event and returned in ``error`` (``stop_reason = "fault"``) after the outputs were
        zeroed.
    """
    clock = RealClock(config.spin_s) if clock is None else clock
    ctrl = TickController(art) if controller is None else controller
    lim = art.limits
    period = art.sample_period
    res = LoopResult()
    n_max = None if config.duration_s is None else max(1, int(round(config.duration_s / period)))
    cap = n_max if n_max is not None else int(60.0 / period)
    lat = np.zeros(cap)
    comp = np.zeros(cap)
    cyc = np.zeros(cap)
    state: dict[str, Any] = {"stop": None}
    events = res.safety_events
    pc = time.perf_counter

    def on_stall(age: float) -> None:
        try:
            board.zero_outputs()
        finally:
            state["stop"] = "watchdog"
            events.append(
                _event(
                    "watchdog",
                    res.ticks,
                    clock.now() - t0_box[0],
                    f"no tick for {age * 1e3:.1f} ms (limit {lim.watchdog_s * 1e3:.1f} ms): "
                    f"outputs zeroed by the watchdog thread",
                )
            )

    t0_box = [clock.now()]
    wd = (
        Watchdog(lim.watchdog_s, on_stall, clock=clock.now)
        if (config.watchdog and not clock.virtual)
        else None
    )
    old_handlers: dict[int, Any] = {}
    rt = RealtimeSettings(config.priority, config.cpu) if config.realtime else None
    gc_was_enabled = gc.isenabled()
    k = 0  # grid index of the next deadline
    n = 0  # ticks run
    try:
        if config.handle_signals and threading.current_thread() is threading.main_thread():

            def handler(signum: int, frame: Any) -> None:
                state["stop"] = signal.Signals(signum).name

            for sig in (signal.SIGINT, signal.SIGTERM):
                old_handlers[sig] = signal.signal(sig, handler)
        if not board.configured:
            board.configure(art)
        ctrl.reset()
        gc.collect()
        gc.disable()
        if wd is not None:
            wd.start()  # before the RT settings: the watchdog thread keeps normal scheduling and all CPUs
        if rt is not None:
            res.realtime_messages = rt.apply()
        board.activate()
        zero = ctrl.zero_codes
        codes = ctrl.codes
        dry = config.dry_run
        stale_after = lim.stale_after_s
        max_stale = lim.max_stale_reads
        flush_every = max(1, int(config.flush_every))
        append = log.append if log is not None else None
        counts = board.counts
        t0 = clock.now() + period
        t0_box[0] = t0
        if wd is not None:
            wd.beat(t0)
        prev_stamp = math.nan
        stale_run = 0
        overran = False
        sleep_until = clock.sleep_until
        now = clock.now
        step = ctrl.step
        write = board.write
        read = board.read
        res.stop_reason = "running"
        while True:
            deadline = t0 + k * period
            sleep_until(deadline)
            wake = now()
            if state["stop"] is not None:
                break
            stamp = read(wake)
            dt = stamp - prev_stamp if prev_stamp == prev_stamp else period
            c0 = pc()
            flags = step(counts[0], counts[1], counts[2], dt)
            c1 = pc()
            age = now() - stamp
            if age > stale_after or not (dt > 0.0):
                flags |= STALE
                stale_run += 1
                res.stale_reads += 1
            else:
                stale_run = 0
            prev_stamp = stamp
            if overran:
                flags |= OVERRUN
            trip = flags & TRIP_MASK
            if stale_run >= max_stale:
                trip = STALE
            if trip or state["stop"] is not None:
                write(zero)
            elif dry:
                flags |= DRY_RUN
                write(zero)
            else:
                write(codes)
            end = now()
            if wd is not None:
                wd.beat(end)
            if n < cap:
                lat[n] = (wake - deadline) * 1e6
                comp[n] = (c1 - c0) * 1e6
                cyc[n] = (end - wake) * 1e6
            if append is not None:
                c = ctrl
                append(
                    n + 1,
                    wake - t0,
                    deadline - t0,
                    (wake - deadline) * 1e6,
                    (c1 - c0) * 1e6,
                    (end - wake) * 1e6,
                    counts[0],
                    counts[1],
                    counts[2],
                    c.theta1,
                    c.theta2,
                    c.theta3,
                    c.x,
                    c.y,
                    c.vx,
                    c.vy,
                    c.residual,
                    c.s1,
                    c.s2,
                    c.tau_cmd1,
                    c.tau_cmd2,
                    c.tau_cmd3,
                    c.tau1,
                    c.tau2,
                    c.tau3,
                    codes[0],
                    codes[1],
                    codes[2],
                    c.min_sin,
                    flags,
                )
                if n % flush_every == flush_every - 1:
                    log.flush()  # type: ignore[union-attr]
            n += 1
            res.ticks = n
            if flags & SATURATED:
                res.saturated += 1
            if on_tick is not None:
                on_tick(n - 1)
            if trip:
                names = flag_names(trip if stale_run < max_stale else STALE)
                events.append(_event(names, n - 1, wake - t0, _trip_detail(ctrl, trip, stale_run, age, lim)))
                res.stop_reason = "safety"
                break
            k += 1
            overran = end > t0 + k * period
            if overran:
                res.overruns += 1
                k_next = int(math.floor((end - t0) / period)) + 1
                res.missed += k_next - k
                k = k_next
            if n_max is not None and k >= n_max:
                res.stop_reason = "completed"
                break
        if state["stop"] is not None and res.stop_reason == "running":
            res.stop_reason = str(state["stop"])
    except Exception as exc:  # the board or the controller failed: zero, record, report
        res.error = exc
        res.stop_reason = "fault"
        events.append(_event("fault", n, clock.now() - t0_box[0], f"{type(exc).__name__}: {exc}"))
    finally:
        try:
            board.zero_outputs()
        except Exception as exc:  # keep going: deactivate and report
            events.append(_event("fault", n, clock.now() - t0_box[0], f"zeroing the outputs failed: {exc}"))
            if res.error is None:
                res.error = exc
        try:
            board.deactivate()
        except Exception as exc:
            events.append(_event("fault", n, clock.now() - t0_box[0], f"deactivate failed: {exc}"))
            if res.error is None:
                res.error = exc
        if wd is not None:
            wd.stop()
            if wd.fired and res.stop_reason in ("running", "completed", "fault"):
                res.stop_reason = "watchdog"
        if rt is not None:
            rt.undo()
        if gc_was_enabled:
            gc.enable()
        for sig, h in old_handlers.items():
            signal.signal(sig, h)
        if log is not None:
            z = ctrl.zero_codes
            log.append(
                n + 1,
                clock.now() - t0_box[0],
                math.nan,
                math.nan,
                math.nan,
                math.nan,
                *board.counts,
                ctrl.theta1,
                ctrl.theta2,
                ctrl.theta3,
                ctrl.x,
                ctrl.y,
                ctrl.vx,
                ctrl.vy,
                ctrl.residual,
                ctrl.s1,
                ctrl.s2,
                0.0,
                0.0,
                0.0,
                0.0,
                0.0,
                0.0,
                z[0],
                z[1],
                z[2],
                ctrl.min_sin,
                SHUTDOWN
                | (WATCHDOG if (wd is not None and wd.fired) else 0)
                | (FAULT if res.error is not None else 0),
            )
            log.close()
    m = min(n, cap)
    res.lateness_us = lat[:m].copy()
    res.compute_us = comp[:m].copy()
    res.cycle_us = cyc[:m].copy()
    res.final_q = (ctrl.x, ctrl.y) if n > 0 else (math.nan, math.nan)
    res.final_codes = list(ctrl.zero_codes)
    res.wall_s = n * period
    return res


def _trip_detail(c: TickController, trip: int, stale_run: int, age: float, lim: Any) -> str:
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
    return "; ".join(parts)
