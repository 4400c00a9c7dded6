"""One run per output folder: an exclusive ``flock`` on ``<out>/.redpar-run.lock``.

:class:`RunLock` creates the folder if needed and takes the lock before any other file is created there.
A second run into the same folder — another process, or another thread of this one (each lock has its own
open file description) — is refused with :class:`RunLocked` (an
:class:`~redpar.errors.InvalidInputError`: exit code 3) naming the folder and the holder's PID, which the
holder writes into the lock file.  The kernel releases a ``flock`` when its holder dies, however it dies
(SIGKILL included), so a stale lock file never blocks the next run; the file itself stays (removing it
would race with a run that has just opened it).

An earlier run's files in the folder are *moved aside*, never mixed with the new run and never deleted:
once the lock is held, the run files present (:data:`RUN_FILES`) are renamed into
``previous-<UTC time stamp>/`` inside the folder (the path is :attr:`RunLock.moved_to`).  Other files are
left alone.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import errno
import fcntl
import os
from pathlib import Path
from types import TracebackType

from ..errors import InvalidInputError

__all__ = ["LOCK_NAME", "RUN_FILES", "RunLock", "RunLocked"]

#: The lock file's name inside the output folder.
LOCK_NAME = ".redpar-run.lock"
#: The files a deploy run writes in its folder (moved aside when a new run starts there).
RUN_FILES = ("log.bin", "log.json", "summary.json", "timing.png", "tracking.png")


class RunLocked(InvalidInputError):
    """Another run holds the output folder's lock."""


class RunLock:
    """The exclusive lock of one output folder (see the module docstring); a context manager.

    Args:
        out_dir: the run's output folder (created if missing).
    """

    def __init__(self, out_dir: str | os.PathLike[str]) -> None:
        self.dir = Path(out_dir)
        self.path = self.dir / LOCK_NAME
        self.moved_to: Path | None = None
        self._fd: int | None = None
        self._created: list[Path] = []  # the folders acquire() made, innermost first

    @property
    def held(self) -> bool:
        return self._fd is not None

    def acquire(self) -> RunLock:
        """Take the lock (or raise :class:`RunLocked`), then move an earlier run's files aside."""
        if self._fd is not None:
            return self
        self._created = [p for p in (self.dir, *self.dir.parents) if not p.exists()]
        try:
            self.dir.mkdir(parents=True, exist_ok=True)
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        except OSError as exc:
            raise InvalidInputError(
                f"--out {self.dir}: cannot create the run's folder or lock file ({exc.strerror})"
            ) from exc
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            holder = _read_pid(fd)
            os.close(fd)
            if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN):
                raise RunLocked(
                    f"--out {self.dir}: another deploy is running into this folder (PID {holder}); "
                    f"wait for it to end or choose another --out"
                ) from None
            raise InvalidInputError(f"--out {self.dir}: cannot lock {self.path} ({exc.strerror})") from exc
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        self._fd = fd
        try:
            self.moved_to = self._move_previous()
        except OSError as exc:
            self.release()
            raise InvalidInputError(
                f"--out {self.dir}: cannot move the earlier run's files aside ({exc})"
            ) from exc
        return self

    def release(self) -> None:
        """Give the lock up (idempotent); the lock file stays, emptied."""
        fd, self._fd = self._fd, None
        if fd is None:
            return
        with contextlib.suppress(OSError):
            os.ftruncate(fd, 0)
        with contextlib.suppress(OSError):
            fcntl.flock(fd, fcntl.LOCK_UN)
        os.close(fd)

    def discard(self) -> None:
        """Give the lock up and leave the file system as before :meth:`acquire` (a run that failed before
        writing anything, e.g. its board would not configure): the lock file is removed while still held,
        so no other run can slip in between, then the folders acquire() created, while they are empty."""
        if self._fd is None:
            return
        try:
            self.path.unlink(missing_ok=True)
            for folder in self._created:
                if any(folder.iterdir()):
                    break
                folder.rmdir()
        except OSError:  # best effort: the caller is already reporting the error that matters
            pass
        self.release()

    def _move_previous(self) -> Path | None:
        present = [name for name in RUN_FILES if (self.dir / name).exists()]
        if not present:
            return None
        stamp = _dt.datetime.now(_dt.UTC).strftime("%Y%m%dT%H%M%S.%fZ")
        dest = self.dir / f"previous-{stamp}"
        i = 1
        while dest.exists():
            dest = self.dir / f"previous-{stamp}-{i}"
            i += 1
        dest.mkdir()
        for name in present:
            os.replace(self.dir / name, dest / name)
        return dest

    def __enter__(self) -> RunLock:
        return self.acquire()

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.release()


def _read_pid(fd: int) -> str:
    try:
        text = os.pread(fd, 32, 0).decode("ascii", "replace").strip()
    except OSError:
        return "unknown"
    return text if text.isdigit() else "unknown"
