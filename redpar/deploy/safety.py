"""Safety limits, per-tick flags and the software watchdog of the deploy loop.

The s626's hardware watchdog is disabled by the Comedi driver and has no interface (SPEC.md §9), so the
watchdog is a separate thread: the loop stamps a heartbeat after every tick; if the heartbeat is older than
``watchdog_s`` the thread writes zero torque to the board (through the board's thread-safe
:meth:`~redpar.deploy.board.Board.zero_outputs`), records the event and tells the loop to stop.  A Python
thread runs while the loop thread is stuck in Python code or a blocking call that releases the GIL (sleep,
I/O, a ``comedi`` ioctl); it cannot preempt a C extension that holds the GIL forever — for that case the
lab's amplifier enable line should be wired to a hardware watchdog (see the README's lab-PC guide).

Flags (bit field, logged per tick) and which ones trip the loop (zero torque, stop):

======================  ====  ======================================================  ======
flag                    bit   meaning                                                 trips
======================  ====  ======================================================  ======
``SATURATED``           1     a joint torque was clipped at its limit (counted)       no ``STALE``
2     the board's sample is older than ``stale_after_s``      after ``max_stale_reads`` in a row
``OVERRUN``             4     the previous tick ended after its next deadline         no (counted)
``WORKSPACE``           8     the end point left the certified region                 yes ``VELOCITY``
16    ‖q̇‖ above ``task_speed_m_s``                            yes ``CLOSURE``             32    encoder
closure residual above ``closure_residual_m``   yes ``SINGULAR``            64    min_i |sin α_i| below
``min_sin_alpha``                 yes ``WATCHDOG``            128   the watchdog zeroed the outputs
yes ``FAULT``               256   an exception (board, controller)                        yes ``DRY_RUN``
512   outputs disabled: zero written instead of the command   no
======================  ====  ======================================================  ======
"""

from __future__ import annotations

import math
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
    "SINGULAR",
    "STALE",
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
}
#: Flags that stop the loop on the tick they appear.
TRIP_MASK = WORKSPACE | VELOCITY | CLOSURE | SINGULAR | WATCHDOG | FAULT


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


class Watchdog:
    """A thread that calls ``on_stall(age_s)`` once when the heartbeat is older than ``timeout_s``.

    The loop calls :meth:`beat` after every tick (one float store: no lock, no allocation).  ``clock`` is
    the time source shared with the loop (``time.perf_counter`` in real time).
    """

    def __init__(
        self,
        timeout_s: float,
        on_stall: Callable[[float], None],
        clock: Callable[[], float] = time.perf_counter,
        poll_s: float | None = None,
    ) -> None:
        self.timeout_s = float(timeout_s)
        self.on_stall = on_stall
        self.clock = clock
        self.poll_s = float(poll_s) if poll_s is not None else max(min(self.timeout_s / 5.0, 0.01), 5e-4)
        self.last = clock()
        self.fired = False
        self.fired_age_s = 0.0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="redpar-watchdog", daemon=True)

    def beat(self, now: float) -> None:
        self.last = now

    def start(self) -> None:
        self.last = self.clock()
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=1.0)

    def _run(self) -> None:
        while not self._stop.wait(self.poll_s):
            age = self.clock() - self.last
            if age > self.timeout_s and not self.fired:
                self.fired = True
                self.fired_age_s = age
                self.on_stall(age)
