"""One run per output folder: an exclusive ``flock`` on ``<out>/.redpar-run.lock``.

:class:`RunLock` creates the folder if needed and takes the lock before any other file is created there.
A second run into the same folder — another process, or another thread of this one (each lock has its own
open file description) — is refused with :class:`RunLocked` (an
:class:`~redpar.errors.InvalidInputError`: exit code 3) naming the folder and the holder's PID, which the
holder writes into the lock file.  The kernel releases a ``flock`` when its holder dies, however it dies
(SIGKILL included), so a stale lock file never blocks the next run.

**The lock file is opened, never followed.**  It is created with ``O_CREAT | O_EXCL | O_NOFOLLOW`` (this run
made it) or, when it exists, opened with ``O_NOFOLLOW`` and checked before anything is written into it: it
must be a regular file with one link, owned by this user, holding nothing or a PID.  A symbolic link, a
hard link, a folder, a FIFO or a file with other contents in its place is refused with
:class:`ForeignLockFile` (exit code 3) and left as it is — nothing is ever written through it.

**A held lock file names the lock.**  After its ``flock`` succeeds, a run checks that the path still names
the file it locked (same device and inode); if not, the file was removed by a run that gave up meanwhile,
and it starts over on the new file.  So a lock file is removed only by its holder, only one it created
itself, and only while holding it (:meth:`RunLock.discard`, a run that failed before it started): a run
that had opened the removed file finds it no longer names the lock and never believes it holds the folder.
Otherwise the file stays, emptied, when the lock is released.

**An earlier run's files are moved aside only once the new run starts**, never mixed with the new run and
never deleted: :meth:`RunLock.begin` (called by :func:`~redpar.deploy.runner.deploy` just before it creates
the log; ``redpar deploy`` has configured the board by then) renames the run files present
(:data:`RUN_FILES`) into ``previous-<UTC time stamp>/`` inside the folder (the path is
:attr:`RunLock.moved_to`); other files are left alone.  A run that fails before its first tick gives the
folder back as it found it: :meth:`RunLock.restore` moves the files back and removes the ``previous-…``
folder, and :meth:`RunLock.discard` (also what leaving the ``with`` block on an exception does before
:meth:`begin`) removes what the lock itself created — its file and the folders it made.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import errno
import fcntl
import os
import stat
from pathlib import Path
from types import TracebackType

from ..errors import InvalidInputError

__all__ = ["LOCK_NAME", "RUN_FILES", "ForeignLockFile", "RunLock", "RunLocked"]

#: The lock file's name inside the output folder.
LOCK_NAME = ".redpar-run.lock"
#: The files a deploy run writes in its folder (moved aside when a new run starts there).
RUN_FILES = ("log.bin", "log.json", "summary.json", "timing.png", "tracking.png")
#: Bytes of a lock file read to recognise it (a PID and a newline).
_PID_BYTES = 32
#: Times :meth:`RunLock.acquire` starts over when the file it locked was removed meanwhile (each start-over
#: needs another run to create, lock and remove its file in between: more than a few is not a race).
_ATTEMPTS = 20


class RunLocked(InvalidInputError):
    """Another run holds the output folder's lock."""


class ForeignLockFile(InvalidInputError):
    """Something that is not a redpar lock file (a symbolic link, another file) sits at the lock's path."""


class RunLock:
    """The exclusive lock of one output folder (see the module docstring); a context manager.

    Args:
        out_dir: the run's output folder (created if missing).
    """

    def __init__(self, out_dir: str | os.PathLike[str]) -> None:
        self.dir = Path(out_dir)
        self.path = self.dir / LOCK_NAME
        self.moved_to: Path | None = None
        self.started = False
        self._moved: list[str] = []  # the run files begin() moved into moved_to
        self._fd: int | None = None
        self._made_file = False  # this lock created its file
        self._created: list[Path] = []  # the folders acquire() made, innermost first

    @property
    def held(self) -> bool:
        return self._fd is not None

    # ------------------------------------------------------------------ taking and giving up the lock
    def acquire(self) -> RunLock:
        """Take the lock, or raise :class:`RunLocked` (another run holds it), :class:`ForeignLockFile`
        (something else is at the lock's path) or :class:`~redpar.errors.InvalidInputError` (the folder or
        the file cannot be made).  Moves nothing (:meth:`begin` does)."""
        if self._fd is not None:
            return self
        created = [p for p in (self.dir, *self.dir.parents) if not p.exists()]
        try:
            self.dir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise InvalidInputError(
                f"--out {self.dir}: cannot create the run's folder ({exc.strerror})"
            ) from exc
        self._created = [p for p in created if p.is_dir()]
        for _ in range(_ATTEMPTS):
            fd, made = self._open()
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as exc:
                holder = _read_pid(fd)
                os.close(fd)  # never unlinked here: the file is the holder's now, even if this run made it
                if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN):
                    raise RunLocked(
                        f"--out {self.dir}: another deploy is running into this folder (PID {holder}); "
                        f"wait for it to end or choose another --out"
                    ) from None
                raise InvalidInputError(
                    f"--out {self.dir}: cannot lock {self.path} ({exc.strerror})"
                ) from exc
            if self._names(fd):
                try:
                    _check_contents(fd, self)
                except BaseException:
                    fcntl.flock(fd, fcntl.LOCK_UN)
                    os.close(fd)
                    raise
                break
            os.close(fd)  # the file was removed (or replaced) between the open and the lock: start over
        else:
            raise InvalidInputError(f"--out {self.dir}: the lock file keeps being replaced; is another "
                                    f"program removing {self.path}?")
        try:
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        except OSError as exc:
            os.close(fd)
            raise InvalidInputError(f"--out {self.dir}: cannot write {self.path} ({exc.strerror})") from exc
        self._fd = fd
        self._made_file = made
        return self

    def _open(self) -> tuple[int, bool]:
        """The lock file's descriptor, and whether this call created the file; never follows a link."""
        flags = os.O_RDWR | os.O_NOFOLLOW | os.O_CLOEXEC | os.O_NONBLOCK
        for _ in range(_ATTEMPTS):
            try:
                return os.open(self.path, flags | os.O_CREAT | os.O_EXCL, 0o644), True
            except FileExistsError:
                pass
            except FileNotFoundError:  # a run that gave up removed the (empty) folder it had made: again
                with contextlib.suppress(OSError):
                    self.dir.mkdir(parents=True, exist_ok=True)
                continue
            except OSError as exc:
                raise InvalidInputError(f"--out {self.dir}: cannot create the lock file {self.path} "
                                        f"({exc.strerror})") from exc
            try:
                fd = os.open(self.path, flags)
            except FileNotFoundError:
                continue  # removed in between: create it
            except OSError as exc:
                raise self._foreign(exc) from None
            try:
                self._check_ours(fd)
            except BaseException:
                os.close(fd)
                raise
            return fd, False
        raise InvalidInputError(f"--out {self.dir}: the lock file {self.path} keeps appearing and vanishing")

    def _foreign(self, exc: OSError | None, what: str = "") -> ForeignLockFile:
        if exc is not None and exc.errno == errno.ELOOP:
            what = "a symbolic link"
        elif exc is not None:
            what = f"not a file this run can open ({exc.strerror})"
        return ForeignLockFile(
            f"--out {self.dir}: {self.path} is {what}, not a redpar lock file; it was left untouched — "
            f"remove it or choose another --out"
        )

    def _check_ours(self, fd: int) -> None:
        """Refuse (:class:`ForeignLockFile`) an existing file that cannot be a lock file: not a regular
        file, more than one link, another owner (its contents are checked once it is locked: a run that
        holds it may be between creating and writing it)."""
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise self._foreign(None, "not a regular file")
        if st.st_nlink != 1:
            raise self._foreign(None, f"a file with {st.st_nlink} hard links")
        if hasattr(os, "geteuid") and st.st_uid != os.geteuid():
            raise self._foreign(None, f"owned by another user (uid {st.st_uid})")

    def _names(self, fd: int) -> bool:
        """Whether the lock's path still names the file behind ``fd`` (same device and inode)."""
        try:
            on_path = os.stat(self.path, follow_symlinks=False)
        except FileNotFoundError:
            return False
        mine = os.fstat(fd)
        return (on_path.st_dev, on_path.st_ino) == (mine.st_dev, mine.st_ino)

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
        """Give the lock up and leave the folder as :meth:`acquire` found it (a run that failed before it
        started, e.g. its board would not configure): the earlier run's files are moved back
        (:meth:`restore`); a lock file this lock created is removed while still held (a run that opened it
        meanwhile sees it no longer names the lock and starts over), then the folders acquire() created,
        while they are empty; a lock file that was there before stays, emptied."""
        if self._fd is None:
            return
        try:
            self.restore()
            if self._made_file and self._names(self._fd):
                self.path.unlink()
                for folder in self._created:
                    if any(folder.iterdir()):
                        break
                    folder.rmdir()
        except OSError:  # best effort: the caller is already reporting the error that matters
            pass
        self.release()

    # ------------------------------------------------------------------ the earlier run's files
    def begin(self) -> Path | None:
        """The run starts: move an earlier run's files aside (lock held; idempotent).  Returns where they
        went (:attr:`moved_to`, ``None`` if there were none).  A failure moves back what was moved and
        raises :class:`~redpar.errors.InvalidInputError`."""
        if self._fd is None:
            raise InvalidInputError(f"--out {self.dir}: begin() without the folder's lock")
        if self.started:
            return self.moved_to
        present = [name for name in RUN_FILES if (self.dir / name).exists()]
        if present:
            stamp = _dt.datetime.now(_dt.UTC).strftime("%Y%m%dT%H%M%S.%fZ")
            dest = self.dir / f"previous-{stamp}"
            i = 1
            while dest.exists():
                dest = self.dir / f"previous-{stamp}-{i}"
                i += 1
            try:
                dest.mkdir()
                self.moved_to = dest
                for name in present:
                    os.replace(self.dir / name, dest / name)
                    self._moved.append(name)
            except OSError as exc:
                self.restore()
                raise InvalidInputError(
                    f"--out {self.dir}: cannot move the earlier run's files aside ({exc})"
                ) from exc
        self.started = True
        return self.moved_to

    def restore(self) -> None:
        """Undo :meth:`begin`: the moved files back in place (unless the new run has written a file of that
        name since: then the new one stays and the old one stays aside) and the ``previous-…`` folder removed
        when it is empty again."""
        dest = self.moved_to
        if dest is not None:
            for name in list(self._moved):
                with contextlib.suppress(OSError):
                    if not (self.dir / name).exists():
                        os.replace(dest / name, self.dir / name)
                        self._moved.remove(name)
            with contextlib.suppress(OSError):
                if not any(dest.iterdir()):
                    dest.rmdir()
                    self.moved_to = None
        self.started = False

    def __enter__(self) -> RunLock:
        return self.acquire()

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        """Release; on an exception before :meth:`begin` (the run never started), :meth:`discard`."""
        if exc_type is not None and not self.started:
            self.discard()
        else:
            self.release()


def _check_contents(fd: int, lock: RunLock) -> None:
    """Refuse (:class:`ForeignLockFile`) a locked file holding anything but nothing or a PID."""
    text = os.pread(fd, _PID_BYTES + 1, 0)
    if len(text) > _PID_BYTES or not (text.strip() == b"" or text.strip().isdigit()):
        raise lock._foreign(None, "a file with other contents")


def _read_pid(fd: int) -> str:
    try:
        text = os.pread(fd, _PID_BYTES, 0).decode("ascii", "replace").strip()
    except OSError:
        return "unknown"
    return text if text.isdigit() else "unknown"
