"""The I/O board behind a small protocol (after ros2_control's hardware interface lifecycle).

Lifecycle: ``configure(art)`` (open the device, check it, set up counters — may be slow) → ``activate()``
(outputs live, at zero) → ``read(now)`` / ``write(codes)`` once per tick → ``deactivate()`` (zero outputs,
release).

The zero path is separate from the tick's I/O: :meth:`Board.zero_outputs` may be called from another thread
(the watchdog, the signal thread) at any time, including while :meth:`Board.read` or :meth:`Board.write`
is blocked, and it never waits for them.  It first sets a *latch* and then writes zero; from the latch on,
every :meth:`Board.write` (one already under way included: the latch is checked immediately before each
channel is written) writes only the zero code, until the next :meth:`Board.activate`.

- :class:`~redpar.deploy.sim_board.SimBoard`: the simulated plant of :mod:`redpar.sim` advanced by the wall
  clock.
- :class:`~redpar.deploy.comedi_board.ComediBoard`: the Sensoray 626 through Comedi.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Protocol, runtime_checkable

if TYPE_CHECKING:  # pragma: no cover
    from .artifact import ControllerArtifact

__all__ = ["Board"]


@runtime_checkable
class Board(Protocol):
    """What the deploy loop needs from an I/O board.

    Attributes:
        name: a short label for logs (``"sim"``, ``"comedi:/dev/comedi0"``).
        counts: the last raw counter readings (3 ints, ``counter_bits`` wide), filled by :meth:`read`.
        configured: whether :meth:`configure` has run (and :meth:`deactivate` has not released the device).
    """

    name: str
    counts: list[int]
    configured: bool

    def configure(self, art: ControllerArtifact) -> None:
        """Prepare the hardware for this artifact (calibration, channels); outputs stay at zero."""

    def activate(self) -> None:
        """Make the outputs live (at zero torque) and clear the latch."""

    def read(self, now: float) -> float:
        """Sample the encoders into :attr:`counts`; return the time the sample was taken (same clock as
        ``now``)."""

    def write(self, codes: list[int]) -> list[int]:
        """Write the three DAC codes (the zero code is 2^(bits−1)); return the codes actually put on the
        outputs (the zero code on a latched or dry-run board) as a list the board owns and reuses (valid
        until the next call: the loop logs it)."""

    def zero_outputs(self) -> None:
        """Latch, then write zero torque now, without waiting for a read or write under way (thread-safe:
        the watchdog and the signal thread call it).  Returns once zero was written."""

    def deactivate(self) -> None:
        """Zero the outputs and release the hardware (idempotent)."""
