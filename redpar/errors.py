"""The one exception hierarchy of redpar (after dm_control's ``PhysicsError``).

Every error a user can provoke with bad input is a :class:`RedparError`; the CLI maps each
class to a documented exit code (see :data:`EXIT_CODES`) and prints its message, never a
traceback.
"""

from __future__ import annotations

import os
import sys
import traceback
from collections.abc import Iterable

__all__ = [
    "EXIT_CODES",
    "ArtifactError",
    "BoardError",
    "CheckFailed",
    "InvalidInputError",
    "ParameterError",
    "RedparError",
    "SafetyTrip",
    "SimulationDiverged",
    "SingularPoseError",
    "TuningError",
    "UnreachablePoseError",
    "closest_name",
    "exit_code_for",
    "one_line",
    "report_error",
    "unknown_names",
]


class RedparError(Exception):
    """Base class of every error redpar raises on purpose."""


class ParameterError(RedparError, ValueError):
    """A parameter set (robot, drive, plant, gains, TOML file) is invalid."""


class InvalidInputError(RedparError, ValueError):
    """An argument has the wrong shape or dtype, or holds NaN/inf."""


class UnreachablePoseError(RedparError, ValueError):
    """A task-space pose lies outside the reach of at least one arm."""


class SingularPoseError(RedparError, ValueError):
    """A pose lies on (or numerically at) a serial or parallel singularity."""


class SimulationDiverged(RedparError, RuntimeError):
    """A simulation produced a non-finite or runaway state."""


class TuningError(RedparError, RuntimeError):
    """Tuning could not proceed (for example every step was rejected)."""


class ArtifactError(RedparError, ValueError):
    """A controller artifact is malformed, tampered with or incompatible."""


class BoardError(RedparError, RuntimeError):
    """The I/O board (real or simulated) failed or is unavailable."""


class SafetyTrip(RedparError, RuntimeError):
    """The deploy loop's safety layer stopped the robot."""


class CheckFailed(RedparError, RuntimeError):
    """A verification check did not pass."""


#: Exit codes of the ``redpar`` command.  0 success; 2 bad command-line usage (click's own);
#: the rest by error class.  Kept in one place so README and CLI agree.
EXIT_CODES: dict[str, int] = {
    "ok": 0,
    "check_failed": 1,
    "usage": 2,
    "invalid_input": 3,
    "artifact": 4,
    "board": 5,
    "safety": 6,
    "simulation": 7,
    "internal": 70,
}


def exit_code_for(err: BaseException) -> int:
    """Map an exception to the CLI exit code documented in :data:`EXIT_CODES`."""
    if isinstance(err, CheckFailed):
        return EXIT_CODES["check_failed"]
    if isinstance(err, ArtifactError):
        return EXIT_CODES["artifact"]
    if isinstance(err, BoardError):
        return EXIT_CODES["board"]
    if isinstance(err, SafetyTrip):
        return EXIT_CODES["safety"]
    if isinstance(err, SimulationDiverged | TuningError):
        return EXIT_CODES["simulation"]
    if isinstance(err, RedparError):
        return EXIT_CODES["invalid_input"]
    if isinstance(err, OSError):  # a file or folder the user named cannot be read or written
        return EXIT_CODES["invalid_input"]
    return EXIT_CODES["internal"]


#: Longest message :func:`one_line` keeps (a 400-digit number stays readable, a megabyte does not).
MAX_MESSAGE_CHARS = 600


def one_line(text: str) -> str:
    """``text`` with every run of whitespace (newlines included) made one space, cut at
    :data:`MAX_MESSAGE_CHARS`."""
    flat = " ".join(str(text).split())
    return flat if len(flat) <= MAX_MESSAGE_CHARS else flat[: MAX_MESSAGE_CHARS - 1] + "…"


def closest_name(name: str, allowed: Iterable[str]) -> str | None:
    """The name of ``allowed`` nearest to a misspelled ``name`` (:func:`difflib.get_close_matches`,
    similarity ≥ 0.6), or ``None`` when none is close."""
    import difflib

    found = difflib.get_close_matches(str(name), [str(a) for a in allowed], n=1, cutoff=0.6)
    return found[0] if found else None


def unknown_names(names: Iterable[str], allowed: Iterable[str], what: str = "key") -> str:
    """One line naming every unknown name with the nearest valid one; the valid names follow when
    one of them has none, e.g. ``unknown keys 'lenght' (did you mean 'length'?), 'x' (allowed:
    length, mass)``."""
    allowed = sorted(str(a) for a in allowed)
    names = list(names)
    parts, unmatched = [], False
    for n in names:
        near = closest_name(n, allowed)
        unmatched |= near is None
        parts.append(f"{str(n)!r:.80}" + (f" (did you mean {near!r}?)" if near is not None else ""))
    plural = "s" if len(names) != 1 else ""
    tail = f" (allowed: {', '.join(allowed)})" if unmatched else ""
    return f"unknown {what}{plural} {', '.join(parts)}{tail}"


def _os_error_text(err: OSError) -> str:
    what = err.strerror or type(err).__name__
    return f"{err.filename}: {what}" if err.filename is not None else one_line(str(err)) or what


def report_error(err: BaseException, *, debug: bool | None = None) -> int:
    """Print the CLI's one stderr line for ``err`` and return its exit code (:data:`EXIT_CODES`).

    A :class:`RedparError` or :class:`OSError` is ``redpar: error: <message>``; anything else is
    an internal error, ``redpar: internal error: <Type>: <message> (set REDPAR_DEBUG=1 for the
    traceback)``, exit 70.  With ``REDPAR_DEBUG`` set (or ``debug``) the traceback is printed
    first.  Standard library only: the console script uses it even when redpar's CLI cannot be
    imported.
    """
    if debug is None:
        debug = os.environ.get("REDPAR_DEBUG", "") not in ("", "0")
    if debug:
        traceback.print_exception(err, file=sys.stderr)
    code = exit_code_for(err)
    if isinstance(err, RedparError):
        line = f"redpar: error: {one_line(str(err))}"
    elif isinstance(err, OSError):
        line = f"redpar: error: {one_line(_os_error_text(err))}"
    else:
        line = (f"redpar: internal error: {type(err).__name__}: {one_line(str(err))}"
                + ("" if debug else " (set REDPAR_DEBUG=1 for the traceback)"))
    try:
        print(line, file=sys.stderr, flush=True)
    except (OSError, ValueError):  # stderr closed: the exit code still says it
        pass
    return code
