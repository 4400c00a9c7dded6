"""What long work prints while it runs: stage lines with their elapsed time, and progress bars (stderr).

A stage line names the work that starts and, when it ends, how long it took::

    redpar verify [   0.0 s] certified regions (quadtree, 4 arm sets) and margin maps …
    redpar verify [   2.3 s] certified regions (quadtree, 4 arm sets) and margin maps: done in 2.3 s

(the bracket: seconds since the command's first stage line).  A progress bar (tqdm) counts the steps of
work that iterates: tuning steps, verification grids, sweeps.  Everything goes to stderr, so the JSON that
``--json`` prints on stdout stays clean.

Where it shows — one rule, :func:`stages_enabled` and :func:`bars_enabled`:

- inside a ``redpar`` command (a click context): ``--progress`` shows stage lines and bars, ``--no-progress``
  hides both; without either, both show when stderr is a terminal.  Bars never show under ``--json``.
- outside a command (library use, notebooks): no stage lines; a bar shows only where its caller asks for
  one (e.g. ``TuneConfig(progress=True)``), as tqdm decides for the front end.
- :func:`override` fixes the choice for the work inside it, whatever the command says (``redpar demo``
  hands its own choice to the stages it runs in-process; tests).

Neither matplotlib nor tqdm nor click is imported until a bar or the option is made.
"""

from __future__ import annotations

import contextlib
import sys
import time
from collections.abc import Callable, Iterable, Iterator
from typing import Any, TypeVar

__all__ = ["Steps", "bar", "bars_enabled", "note", "override", "progress_option", "stage", "stages_enabled"]

F = TypeVar("F", bound=Callable[..., Any])

#: ``ctx.meta`` key of the command's explicit ``--progress``/``--no-progress`` (absent: automatic).
_META_CHOICE = "redpar.progress"
#: ``ctx.meta`` key of the monotonic time of the command's first stage line.
_META_T0 = "redpar.progress.t0"

#: The choices of :func:`override`, innermost last.
_OVERRIDES: list[bool] = []
#: The start time of stage lines printed outside any command (under :func:`override`).
_T0: list[float] = []


def _context() -> Any:
    """The current click context, or None (outside a command, or click not loaded)."""
    click = sys.modules.get("click")
    if click is None:
        return None
    return click.get_current_context(silent=True)


def _explicit(ctx: Any) -> bool | None:
    """The command's explicit choice: ``--progress`` True, ``--no-progress`` False, neither None."""
    choice = ctx.meta.get(_META_CHOICE)
    if choice is None:  # a command with its own exposed --progress/--no-progress flag (redpar tune)
        choice = ctx.params.get("progress")
    return None if choice is None else bool(choice)


def _isatty() -> bool:
    try:
        return bool(sys.stderr.isatty())
    except (AttributeError, ValueError):  # replaced or closed stream
        return False


def stages_enabled() -> bool:
    """Whether stage lines are printed now (module docstring)."""
    if _OVERRIDES:
        return _OVERRIDES[-1]
    ctx = _context()
    if ctx is None:
        return False
    choice = _explicit(ctx)
    return _isatty() if choice is None else choice


def bars_enabled(asked: bool | None = None) -> bool:
    """Whether a progress bar is drawn now (module docstring): as stage lines, never under ``--json``;
    outside a command only where its caller ``asked`` for one (True).  ``asked=False`` hides it always."""
    if asked is False:
        return False
    ctx = _context()
    if ctx is not None and ctx.params.get("json_out"):
        return False
    if _OVERRIDES:
        return _OVERRIDES[-1]
    if ctx is None:
        return asked is True
    return stages_enabled()


@contextlib.contextmanager
def override(show: bool) -> Iterator[None]:
    """Show (True) or hide (False) stage lines and bars for the work inside, whatever the command's own
    option (bars stay hidden under ``--json``)."""
    _OVERRIDES.append(bool(show))
    try:
        yield
    finally:
        _OVERRIDES.pop()


def _label_and_t0() -> tuple[str, float]:
    ctx = _context()
    now = time.monotonic()
    if ctx is None:
        if not _T0:
            _T0.append(now)
        return "redpar", _T0[0]
    return ctx.command_path or "redpar", ctx.meta.setdefault(_META_T0, now)


def note(text: str) -> None:
    """One stage line (``text`` after the command's name and the elapsed time), if stage lines show."""
    if not stages_enabled():
        return
    label, t0 = _label_and_t0()
    line = f"{label} [{time.monotonic() - t0:7.1f} s] {text}"
    if "tqdm" in sys.modules:  # above a bar that is drawing, not through it
        from tqdm import tqdm

        tqdm.write(line, file=sys.stderr)
    else:
        sys.stderr.write(line + "\n")
        sys.stderr.flush()


def _start_text(what: str, compiling: str | None) -> str:
    if compiling is None:
        return f"{what} …"
    return f"{what} (compiling {compiling} first) …"


@contextlib.contextmanager
def stage(what: str, *, compiling: str | None = None) -> Iterator[None]:
    """A stage line when the work inside starts (``what …``; with ``compiling``, the line says what is
    compiled first, e.g. ``"the closed loop"``) and one when it ends (``what: done in X s``).  When the
    work raises, nothing more is printed: the command's one error line follows."""
    t = time.monotonic()
    note(_start_text(what, compiling))
    yield
    note(f"{what}: done in {time.monotonic() - t:.1f} s")


class Steps:
    """Stages one after another, without a ``with`` block each: :meth:`next` ends the current stage (its
    ``done`` line) and starts the next; :meth:`close` ends the last.  For a function whose stages are
    consecutive blocks of code.  Also a context manager (closes on a normal exit)."""

    def __init__(self) -> None:
        self._what: str | None = None
        self._t = 0.0

    def next(self, what: str, *, compiling: str | None = None) -> None:
        """End the current stage (if any) and start ``what`` (see :func:`stage`)."""
        self.close()
        self._what, self._t = what, time.monotonic()
        note(_start_text(what, compiling))

    def close(self) -> None:
        """End the current stage (its ``done in X s`` line); no-op when none is open."""
        if self._what is not None:
            note(f"{self._what}: done in {time.monotonic() - self._t:.1f} s")
            self._what = None

    def __enter__(self) -> Steps:
        return self

    def __exit__(self, exc_type: object, *_: object) -> None:
        if exc_type is None:
            self.close()


T = TypeVar("T")


def bar(iterable: Iterable[T] | None = None, *, total: int | None = None, desc: str = "",
        unit: str = "it", enabled: bool | None = None) -> Any:
    """A tqdm progress bar on stderr over ``iterable`` (or one updated by hand: ``total``, ``.update(n)``,
    ``.close()``), drawn where :func:`bars_enabled` allows (``enabled``: the caller's own choice, e.g. a
    ``progress`` argument: True shows it in library use too, False never); otherwise the same object,
    silent.  It leaves no line behind when it closes."""
    show = bars_enabled(enabled)
    if show and _context() is None and not _OVERRIDES:
        from tqdm.auto import tqdm  # library use: a notebook gets its widget
    else:
        from tqdm import tqdm
    return tqdm(iterable, total=total, desc=desc, unit=unit, disable=not show, leave=False,
                dynamic_ncols=True, file=sys.stderr)


def progress_option(f: F) -> F:
    """``--progress/--no-progress`` for a ``redpar`` subcommand: shows (or hides) its stage lines and progress
    bars whether or not stderr is a terminal (default: shown on a terminal).  Not passed to the command's
    function: :func:`stages_enabled` and :func:`bars_enabled` read it from the command's context."""
    import click

    def remember(ctx: click.Context, _param: click.Parameter, value: bool | None) -> None:
        if value is not None:
            ctx.meta[_META_CHOICE] = bool(value)

    return click.option("--progress/--no-progress", "progress_choice", default=None, expose_value=False,
                        callback=remember, is_eager=True,
                        help="Show (or hide) stage lines with elapsed times and progress bars on stderr "
                             "[default: shown when stderr is a terminal].")(f)
