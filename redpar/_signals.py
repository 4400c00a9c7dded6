"""SIGINT/SIGTERM for the ``redpar`` command and for library use (standard library only).

Two modes:

*Process mode* (:func:`install_process_handlers`, called by the console script's first
instruction, before JAX or NumPy is imported).  SIGINT and SIGTERM are blocked in the main thread
(every thread started later — XLA's, the deploy watchdog — inherits the mask), and one daemon
thread takes them with :func:`signal.sigwait`.  A signal is therefore handled at once even while
the main thread is inside an import, an XLA compilation or any C call, and Python never raises
``KeyboardInterrupt`` anywhere.  What the thread does:

- inside :func:`live_outputs` (a board's outputs can be non-zero): it records the request
  (:func:`requested`) and calls every registered ``zero()`` at once, from the signal thread; the
  main thread sees the request, stops its loop, writes its records and summary, and the command
  ends through :func:`finish` with one line on stderr and exit code ``128 + signum``;
- outside (nothing can be driving a motor): it prints one line on stderr
  (``redpar: interrupted by SIGINT``), flushes stdout/stderr and ends the process at once with
  ``128 + signum`` (130 for SIGINT, 143 for SIGTERM) through :func:`os._exit` — no interpreter
  teardown runs beside half-initialised XLA threads;
- a further signal after a request was recorded (the user insisting while the run tears down or
  hangs): outputs are zeroed again if still live, then the process ends at once as above, with the
  code of the *first* signal.  The line is printed once in every case.

*Library mode* (:func:`scoped_handlers`, for a deploy run from a script or a test, when the
process mode is not installed): ``signal.signal`` handlers in the main thread that only record the
request (and call the live ``zero()`` callbacks); they are restored on exit.  Python runs such a
handler between bytecodes of the main thread, so a signal arriving during a long C call is acted
on when the call returns.

Child processes inherit a blocked signal mask across ``fork``/``exec``; redpar itself starts
none.  Code that does must unblock the two signals in the child: pass
``preexec_fn=redpar._signals.unblock_in_child`` to :class:`subprocess.Popen`.

:func:`requested` is one module-attribute read, cheap enough for every 1 kHz tick.
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys
import threading
from collections.abc import Callable, Iterator

__all__ = [
    "SIGNALS",
    "announce",
    "clear",
    "exit_code",
    "finish",
    "install_process_handlers",
    "live_outputs",
    "message",
    "process_mode",
    "requested",
    "scoped_handlers",
    "unblock_in_child",
    "zero_errors",
]

#: The signals redpar handles.
SIGNALS: frozenset[int] = frozenset({signal.SIGINT, signal.SIGTERM})

_requested: int | None = None  # the first signal received (read by requested(); written under _lock)
_zeros: list[Callable[[], None]] = []  # live_outputs callbacks, innermost last
_zero_errors: list[BaseException] = []  # exceptions raised by a zero() callback in the signal thread
_lock = threading.RLock()
_announced = False  # the one stderr line was written
_thread: threading.Thread | None = None  # the sigwait thread (process mode)


def exit_code(signum: int) -> int:
    """The exit code for a run ended by ``signum``: ``128 + signum`` (SIGINT 130, SIGTERM 143)."""
    return 128 + int(signum)


def message(signum: int) -> str:
    """The one stderr line for a run ended by ``signum``."""
    try:
        name = signal.Signals(signum).name
    except ValueError:
        name = f"signal {signum}"
    return f"redpar: interrupted by {name}"


def requested() -> int | None:
    """The number of the first SIGINT/SIGTERM received since start (or :func:`clear`), else None."""
    return _requested


def clear() -> None:
    """Forget a recorded request (tests; a library caller reusing the process)."""
    global _requested, _announced
    with _lock:
        _requested = None
        _announced = False
        _zero_errors.clear()


def process_mode() -> bool:
    """Whether :func:`install_process_handlers` has run in this process."""
    return _thread is not None


def _flush_std(timeout_s: float = 0.5) -> None:
    """Flush sys.stdout/sys.stderr, giving up after ``timeout_s`` (a full pipe must not hang an exit)."""

    def flush() -> None:
        for stream in (sys.stdout, sys.stderr):
            try:
                if stream is not None:
                    stream.flush()
            except (OSError, ValueError):  # closed or broken pipe: nothing more can be said there
                pass

    t = threading.Thread(target=flush, name="redpar-flush", daemon=True)
    t.start()
    t.join(timeout_s)


def announce(signum: int) -> None:
    """Write the one stderr line :func:`message` (at most once per process, or per :func:`clear`).

    Process mode writes straight to file descriptor 2 (no lock that a stuck thread could hold);
    library mode to ``sys.stderr`` (so that a caller capturing it sees the line).
    """
    global _announced
    with _lock:
        if _announced:
            return
        _announced = True
    line = message(signum) + "\n"
    try:
        if process_mode():
            os.write(2, line.encode())
        else:
            sys.stderr.write(line)
            sys.stderr.flush()
    except (OSError, ValueError):
        pass


def _exit_now(signum: int) -> None:
    _flush_std()
    announce(signum)
    os._exit(exit_code(signum))


def _zero_all() -> None:
    for zero in reversed(list(_zeros)):
        try:
            zero()
        except BaseException as exc:  # noqa: BLE001 - the signal thread must survive; the loop reports
            _zero_errors.append(exc)


def _on_signal(signum: int, *, may_exit: bool) -> None:
    """What a SIGINT/SIGTERM does (both modes; ``may_exit`` only in process mode)."""
    global _requested
    with _lock:
        first = _requested is None
        if first:
            _requested = signum
        if _zeros:
            _zero_all()
            if first or not may_exit:
                return
        elif not may_exit:
            return
        _exit_now(_requested if _requested is not None else signum)


def _sigwait_loop() -> None:
    while True:
        signum = signal.sigwait(SIGNALS)
        _on_signal(signum, may_exit=True)


def install_process_handlers() -> None:
    """Process mode (the console script only; main thread, before anything starts a thread).

    Blocks SIGINT/SIGTERM in the calling thread and starts the daemon thread that waits for them.
    Idempotent.
    """
    global _thread
    if _thread is not None:
        return
    if threading.current_thread() is not threading.main_thread():
        raise RuntimeError("install_process_handlers() must be called from the main thread")
    signal.pthread_sigmask(signal.SIG_BLOCK, SIGNALS)
    _thread = threading.Thread(target=_sigwait_loop, name="redpar-signals", daemon=True)
    _thread.start()


def unblock_in_child() -> None:
    """Unblock SIGINT/SIGTERM (a ``preexec_fn`` for a child process started in process mode)."""
    signal.pthread_sigmask(signal.SIG_UNBLOCK, SIGNALS)


@contextlib.contextmanager
def scoped_handlers() -> Iterator[None]:
    """Library mode: record SIGINT/SIGTERM while inside (restoring the previous handlers after).

    A no-op in process mode (the signal thread already records) and outside the main thread
    (Python allows signal handlers only there).
    """
    if process_mode() or threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum: int, _frame: object) -> None:
        _on_signal(signum, may_exit=False)

    previous = {}
    try:
        for sig in SIGNALS:
            previous[sig] = signal.signal(sig, handler)
        yield
    finally:
        for sig, h in previous.items():
            signal.signal(sig, h)


@contextlib.contextmanager
def live_outputs(zero: Callable[[], None]) -> Iterator[None]:
    """While inside, a SIGINT/SIGTERM records the request and calls ``zero()`` at once.

    ``zero`` must be thread-safe, must not block on a lock a board read or write can hold, and
    must not exit the process.  In process mode it runs in the signal thread the moment the
    signal arrives; in library mode in the main thread, between bytecodes.  A request recorded
    *before* entering is honoured too: ``zero()`` is called on entry (the loop then stops at
    its first check of :func:`requested`).  Exceptions raised by ``zero()`` in the signal thread
    are kept (:func:`zero_errors`), never printed.
    """
    with _lock:
        _zeros.append(zero)
        pending = _requested is not None
    try:
        if pending:
            zero()
        yield
    finally:
        with _lock:
            # remove this registration (identity, not equality: the same callable may be nested)
            for i in range(len(_zeros) - 1, -1, -1):
                if _zeros[i] is zero:
                    del _zeros[i]
                    break


def zero_errors() -> list[BaseException]:
    """Exceptions raised by ``zero()`` callbacks run from a signal (oldest first)."""
    return list(_zero_errors)


def finish(code: int) -> None:
    """End the process (process mode): flush, then ``os._exit`` with ``code`` — or, if a signal
    was received, with its code and the one stderr line.  Never returns.

    The signal lock is held from the final check to the exit, so a signal the sigwait thread is
    handling is either counted here or ends the process itself; one still pending (blocked, not
    yet taken) is counted too.  No interpreter teardown runs (see the module docstring).
    """
    _flush_std()
    with _lock:
        signum = _requested
        if signum is None:
            pending = SIGNALS & set(signal.sigpending())
            if pending:
                signum = signal.SIGINT if signal.SIGINT in pending else signal.SIGTERM
        if signum is not None:
            announce(signum)
            code = exit_code(signum)
        os._exit(code)
