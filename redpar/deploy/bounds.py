"""Bounds of a deploy run that the ``redpar`` command checks before it imports anything heavy (plain
numbers: importing this module imports nothing; the loop, :mod:`redpar.deploy.loop`, imports them)."""

from __future__ import annotations

__all__ = ["MAX_DURATION_S"]

#: The longest run :class:`~redpar.deploy.loop.LoopConfig` accepts [s] (30 days).
MAX_DURATION_S = 30 * 86400.0
