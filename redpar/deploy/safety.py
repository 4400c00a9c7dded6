"""Safety limits, per-tick flags and the software watchdog of the deploy loop.

The s626's hardware watchdog is disabled by the Comedi driver and has no interface, so the watchdog is a
separate thread (:class:`Watchdog`).  It is armed when the loop's first deadline is set (after start-up:
real-time settings, board configuration and the warm-up), then the loop stamps a heartbeat after every
tick.  The thread sleeps until shortly before the heartbeat would be ``timeout_s`` old, spins to that
deadline, and if no newer heartbeat came it calls the loop's stall handler once, which latches and writes
zero torque through the board's lock-free :meth:`~redpar.deploy.board.Board.zero_outputs`.  The time
from the last heartbeat to zero is therefore ``timeout_s`` + the part of the thread's wake-up latency
beyond its spin lead + the zero write (see docs/deploy.md).  A Python
thread runs while the loop thread is stuck in Python code or in a blocking call that releases the GIL
(sleep, file I/O); it cannot run while a C extension holds the GIL (the comedilib bindings do during each
call) — for that case the amplifiers' enable line should be wired to a hardware watchdog.

Flags (bit field, logged per tick) and which ones trip the loop (zero torque, stop):

==============  =====  ======================================================  ===================
flag            bit    meaning                                                 trips
==============  =====  ======================================================  ===================
``SATURATED``   1      a joint torque was clipped at its limit (counted)       no
``STALE``       2      the board's sample is older than ``stale_after_s``      after
                                                                               ``max_stale_reads``
                                                                               in a row
``OVERRUN``     4      the previous tick ended after its next deadline         no (counted)
``WORKSPACE``   8      the end point left the certified region                 yes
``VELOCITY``    16     ‖q̇‖ above ``task_speed_m_s``                            yes
``CLOSURE``     32     encoder closure residual above ``closure_residual_m``   yes
``SINGULAR``    64     min_i |sin α_i| below ``min_sin_alpha``                 yes
``WATCHDOG``    128    the watchdog latched the outputs at zero                yes
``FAULT``       256    non-finite torque or an exception (board, controller)   yes
``DRY_RUN``     512    outputs disabled: zero written instead of the command   no
``SHUTDOWN``    1024   the final record: outputs zeroed, board deactivated     (end)
``SIGNAL``      2048   SIGINT/SIGTERM requested the stop: zero written         yes
``THREAD``      4096   a thread of the loop (watchdog, log flusher) failed     yes
``TRACKING``    8192   ‖q̂ − q_d‖ above the reference's path tolerance          yes
==============  =====  ======================================================  ===================
"""

from __future__ import annotations

import math
import os
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass
from typing import Any

from ..errors import ArtifactError

__all__ = [
    "CLOSURE",
    "DRY_RUN",
    "FAULT",
    "FLAG_NAMES",
    "OVERRUN",
    "SATURATED",
    "SHUTDOWN",
    "SIGNAL",
    "SINGULAR",
    "STALE",
    "THREAD",
    "TRACKING",
    "TRIP_MASK",
    "VELOCITY",
    "WATCHDOG",
    "WORKSPACE",
    "SafetyLimits",
    "Watchdog",
    "flag_names",
]

SATURATED = 1
STALE = 2
OVERRUN = 4
WORKSPACE = 8
VELOCITY = 16
CLOSURE = 32
SINGULAR = 64
WATCHDOG = 128
FAULT = 256
DRY_RUN = 512
SHUTDOWN = 1024
SIGNAL = 2048
THREAD = 4096
TRACKING = 8192

FLAG_NAMES: dict[int, str] = {
    SATURATED: "saturated",
    STALE: "stale_read",
    OVERRUN: "overrun",
    WORKSPACE: "workspace",
    VELOCITY: "velocity",
    CLOSURE: "encoder_closure",
    SINGULAR: "singular",
    WATCHDOG: "watchdog",
    FAULT: "fault",
    DRY_RUN: "dry_run",
    SHUTDOWN: "shutdown",
    SIGNAL: "signal",
    THREAD: "thread",
    TRACKING: "tracking",
}
#: Flags of a safety trip: zero torque on the tick they appear, and the loop stops (``SIGNAL`` also stops
#: the loop with zero torque, but it is a request, not a trip).
TRIP_MASK = WORKSPACE | VELOCITY | CLOSURE | SINGULAR | WATCHDOG | FAULT | THREAD | TRACKING


def flag_names(flags: int) -> list[str]:
    """The names of the bits set in ``flags``."""
    return [name for bit, name in FLAG_NAMES.items() if flags & bit]


@dataclass(frozen=True)
class SafetyLimits:
    """The limits the loop enforces (stored in the artifact under ``limits``).

    Attributes:
        torque_nm: (3,) per-joint torque limits [N·m]; commands beyond are clipped and counted.
        task_speed_m_s: ‖q̇‖ limit [m/s] (trip).
        closure_residual_m: max_i |‖C − B_i‖ − l2| limit [m] (trip; an encoder glitch or slip).
        min_sin_alpha: serial-singularity margin min_i |sin α_i| (trip).
        stale_after_s: a sample older than this when the controller uses it is stale [s].
        max_stale_reads: consecutive stale samples that trip the loop.
        watchdog_s: heartbeat age at which the watchdog zeroes the outputs [s].
    """

    torque_nm: tuple[float, float, float]
    task_speed_m_s: float = 1.5
    closure_residual_m: float = 1.0e-3
    min_sin_alpha: float = 0.2
    stale_after_s: float = 3.0e-3
    max_stale_reads: int = 3
    watchdog_s: float = 0.05

    def __post_init__(self) -> None:
        tq = tuple(float(v) for v in self.torque_nm)
        object.__setattr__(self, "torque_nm", tq)
        if len(tq) != 3 or not all(v > 0 and math.isfinite(v) for v in tq):
            raise ArtifactError(f"limits.torque_nm must be 3 positive numbers, got {list(tq)}")
        for name in ("task_speed_m_s", "closure_residual_m", "stale_after_s", "watchdog_s"):
            v = float(getattr(self, name))
            if not (v > 0 and math.isfinite(v)):
                raise ArtifactError(f"limits.{name} must be > 0, got {v}")
            object.__setattr__(self, name, v)
        if not (0.0 <= float(self.min_sin_alpha) < 1.0):
            raise ArtifactError(f"limits.min_sin_alpha must be in [0, 1), got {self.min_sin_alpha}")
        if int(self.max_stale_reads) < 1:
            raise ArtifactError(f"limits.max_stale_reads must be >= 1, got {self.max_stale_reads}")
        object.__setattr__(self, "min_sin_alpha", float(self.min_sin_alpha))
        object.__setattr__(self, "max_stale_reads", int(self.max_stale_reads))

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["torque_nm"] = list(self.torque_nm)
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> SafetyLimits:
        return cls(**dict(d))


#: The watchdog thread's longest single sleep [s]: it re-reads the heartbeat at least this often.
MAX_WAIT_S = 1.0


class Watchdog:
    """A thread that calls ``on_stall(age_s)`` once when the heartbeat is older than ``timeout_s``.

    Created and started idle (:meth:`start`); :meth:`arm` sets the first heartbeat (the loop's first
    deadline).  From then on the thread sleeps until ``lead_s`` before the heartbeat would be
    ``timeout_s`` old, re-reading the heartbeat each time it wakes (no periodic polling); if no beat came,
    it spins for the last ``lead_s`` — which absorbs a late wake-up of up to ``lead_s`` — and fires at the
    deadline.  The spin only happens when the loop has already been silent for ``timeout_s − lead_s``.
    With ``priority`` the thread asks for ``SCHED_FIFO`` at that priority for itself (above the loop's:
    it preempts it only to zero); :attr:`sched_message` says whether it got it.

    The loop calls :meth:`beat` after every tick (one float store: no lock, no allocation).  ``clock`` is
    the time source shared with the loop (``time.perf_counter`` in real time).

    An exception inside the thread ends it with :attr:`error` set and ``on_failure(thread name, exception)``
    called: the loop zeroes the outputs and stops the run (nothing reaches stderr).

    After firing: ``fired`` is true, ``fired_age_s`` is the heartbeat's age when the stall was seen,
    ``fired_at`` the clock time ``on_stall`` was called and ``done_at`` the time it returned (the outputs
    were zero by then).
    """

    def __init__(
        self,
        timeout_s: float,
        on_stall: Callable[[float], None],
        clock: Callable[[], float] = time.perf_counter,
        lead_s: float = 5.0e-3,
        priority: int | None = None,
        on_failure: Callable[[str, BaseException], None] | None = None,
    ) -> None:
        self.timeout_s = float(timeout_s)
        self.on_stall = on_stall
        self.clock = clock
        self.lead_s = min(float(lead_s), self.timeout_s / 4.0)
        self.priority = priority
        self.sched_message = ""
        self.last = math.inf
        self.fired = False
        self.fired_age_s = math.nan
        self.fired_at = math.nan
        self.done_at = math.nan
        #: the exception that ended the thread (then there is no watchdog: the loop stops the run)
        self.error: BaseException | None = None
        #: called (from the watchdog thread) with the thread's name and that exception
        self.on_failure = on_failure
        self._armed = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="redpar-watchdog", daemon=True)

    def beat(self, now: float) -> None:
        self.last = now

    def start(self) -> None:
        """Start the thread (idle until :meth:`arm`)."""
        self._thread.start()

    def arm(self, first_beat: float) -> None:
        """Start watching: the heartbeat is ``first_beat`` (may lie in the future: the first deadline)."""
        self.last = float(first_beat)
        self._armed.set()

    def stop(self) -> None:
        self._stop.set()
        self._armed.set()
        if self._thread.is_alive():
            self._thread.join(timeout=1.0)

    def _set_priority(self) -> None:
        if self.priority is None or not hasattr(os, "sched_setscheduler"):
            return
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(self.priority)))
            self.sched_message = f"watchdog: SCHED_FIFO priority {self.priority}"
        except OSError as exc:
            self.sched_message = f"watchdog: SCHED_FIFO not permitted ({exc}); normal priority"

    def _run(self) -> None:
        try:
            self._watch()
        except BaseException as exc:  # noqa: BLE001 - reported to the run (on_failure), never to stderr
            self.error = exc
            if self.on_failure is not None:
                self.on_failure(self._thread.name, exc)

    def _watch(self) -> None:
        self._set_priority()
        self._armed.wait()
        clock = self.clock
        while not self._stop.is_set():
            last = self.last
            due = last + self.timeout_s
            wait = due - self.lead_s - clock()
            if wait > 0.0:
                if self._stop.wait(min(wait, MAX_WAIT_S)):  # bounded: a huge timeout is no timer overflow
                    return
                continue
            now = clock()
            while now <= due and self.last == last:  # the last lead_s: spin to the deadline
                now = clock()
            if self.last != last or self._stop.is_set():
                continue  # a beat came (or the run ended) meanwhile
            self.fired = True
            self.fired_age_s = now - last
            self.fired_at = now
            try:
                self.on_stall(now - last)
            finally:
                self.done_at = clock()
            return
