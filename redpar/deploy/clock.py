"""Time sources for the loop: the real monotonic clock with a sleep-then-spin wait, and a virtual clock.

:class:`RealClock` waits for an absolute deadline by sleeping until ``spin_s`` before it (``time.sleep``,
i.e. ``clock_nanosleep``) and spinning on ``time.perf_counter`` for the rest: the sleep gives the CPU back,
the spin removes the scheduler's wake-up latency from most ticks.  ``spin_s = 0`` is a pure sleep.

:class:`VirtualClock` is a faster-than-real-time clock for tests: ``sleep_until`` jumps to the deadline,
and a board or a test can :meth:`~VirtualClock.advance` it to model time spent (a slow read, a stall).
"""

from __future__ import annotations

import time
from typing import Protocol

__all__ = ["Clock", "RealClock", "VirtualClock"]


class Clock(Protocol):
    """Interface: ``now() -> float`` seconds (monotonic), ``sleep_until(t)``, and ``virtual`` (bool)."""

    virtual: bool

    def now(self) -> float:
        """The current time [s]."""

    def sleep_until(self, t: float) -> None:
        """Return at (or as soon as possible after) time ``t``."""


class RealClock:
    """``time.perf_counter`` (CLOCK_MONOTONIC) with a sleep-then-spin wait (see the module docstring)."""

    virtual = False

    def __init__(self, spin_s: float = 2.0e-4) -> None:
        self.spin_s = max(0.0, float(spin_s))
        self.now = time.perf_counter  # type: ignore[method-assign]

    def sleep_until(self, t: float) -> None:
        now = time.perf_counter
        rem = t - now()
        if rem > self.spin_s:
            time.sleep(rem - self.spin_s)
        if self.spin_s > 0.0:
            while now() < t:
                pass


class VirtualClock:
    """A clock that only moves when told: ``sleep_until`` jumps forward, :meth:`advance` adds time."""

    virtual = True

    def __init__(self, start: float = 0.0) -> None:
        self.t = float(start)

    def now(self) -> float:
        return self.t

    def sleep_until(self, t: float) -> None:
        if t > self.t:
            self.t = t

    def advance(self, dt: float) -> None:
        self.t += float(dt)
