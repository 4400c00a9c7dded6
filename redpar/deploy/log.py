"""The per-tick log: a preallocated, memory-mapped file of fixed-size records, and its reader.

Layout of a log directory:

- ``log.json`` — the header, written before the first tick: ``format`` (``"redpar.ticklog"``), ``version``
  (:data:`LOG_VERSION`), ``columns`` (names, in record order), ``record_bytes``, ``dtype`` (``"<f8"``:
  every column a little-endian float64), ``started_utc``, and the run's fields
  (:func:`redpar.deploy.runner.log_meta`): ``sample_period_s``, ``artifact_hash``, ``artifact`` (the
  artifact's whole document: robot, drive, gains, limits, region — so that a log explains itself:
  ``redpar log``, notebook 04), ``board``, ``target_m``, ``dry_run``.
- ``log.bin`` — the records, back to back.  The file is preallocated (and grown by whole segments if a run
  outlasts it) and mapped with ``MAP_SHARED``: a record is one ``struct.pack_into`` into the mapping, i.e.
  into the kernel's page cache, with no system call and no allocation on the tick.  A crash or a kill of
  the process (even SIGKILL) therefore loses nothing that was recorded — the kernel owns those pages — and
  a power cut loses at most what the kernel had not yet written back, bounded by :meth:`TickLog.flush`
  (requested by the loop every ``flush_every`` ticks and done by the log's flusher thread with
  ``fdatasync``, which releases the GIL: a slow disk never stalls a tick; synchronously at the end).
- Unwritten records are all zero; the first column ``seq`` is the tick number + 1, so the reader keeps the
  records with ``seq > 0`` — the log is complete up to the last tick that ran.

Columns (:data:`COLUMNS`, one :class:`TickRecord` per tick): ``seq``; ``t_s`` (wake time since the first
deadline), ``deadline_s``, ``lateness_us`` (wake − deadline), ``compute_us`` (the controller's tick:
counts → codes), ``cycle_us`` (wake → write done); ``count1..3`` (raw counter readings); ``theta1..3``
[rad]; ``x, y`` [m]; ``vx, vy`` [m/s]; ``residual_m``; ``s1, s2``; ``tau_cmd1..3`` (the law's torque before
limits) [N·m]; ``tau1..3`` (the torque the written codes stand for) [N·m]; ``code1..3`` (the DAC codes the
board actually put on the outputs that tick: zero on a trip, a signal, after a watchdog latch and in a dry
run); ``min_sin_alpha``; ``flags`` (:mod:`redpar.deploy.safety` bits: why the codes are what they are);
``x_d, y_d`` [m] and ``ref_index`` — the reference the controller followed that tick (a controller with
``xd``, ``yd`` and ``ref_index`` attributes: the row of its reference table; a set point: the target and 0).

Versions: 2 (this layout) added ``x_d``, ``y_d``, ``ref_index`` and the header's ``artifact``; a version-1 log
(without them) still reads, with ``x_d``, ``y_d`` filled from its ``target_m`` and ``ref_index`` 0
(:data:`V1_COLUMNS`).
"""

from __future__ import annotations

import datetime as _dt
import json
import math
import mmap
import operator
import os
import struct
import threading
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InvalidInputError

__all__ = ["COLUMNS", "LOG_FORMAT", "LOG_VERSION", "UNITS", "V1_COLUMNS", "TickLog", "TickRecord", "read_log"]

LOG_FORMAT = "redpar.ticklog"
LOG_VERSION = 2
#: The versions :func:`read_log` reads.
READABLE_VERSIONS = (1, 2)

COLUMNS: tuple[str, ...] = (
    "seq",
    "t_s",
    "deadline_s",
    "lateness_us",
    "compute_us",
    "cycle_us",
    "count1",
    "count2",
    "count3",
    "theta1",
    "theta2",
    "theta3",
    "x",
    "y",
    "vx",
    "vy",
    "residual_m",
    "s1",
    "s2",
    "tau_cmd1",
    "tau_cmd2",
    "tau_cmd3",
    "tau1",
    "tau2",
    "tau3",
    "code1",
    "code2",
    "code3",
    "min_sin_alpha",
    "flags",
    "x_d",
    "y_d",
    "ref_index",
)
#: The columns of a version-1 log (before the reference columns).
V1_COLUMNS: tuple[str, ...] = COLUMNS[: COLUMNS.index("flags") + 1]
#: Each column's unit ("" for counts, codes, indices and flags), for exports (``redpar log --csv``).
UNITS: dict[str, str] = {
    "seq": "", "t_s": "s", "deadline_s": "s", "lateness_us": "us", "compute_us": "us", "cycle_us": "us",
    "count1": "count", "count2": "count", "count3": "count",
    "theta1": "rad", "theta2": "rad", "theta3": "rad",
    "x": "m", "y": "m", "vx": "m/s", "vy": "m/s", "residual_m": "m", "s1": "m/s", "s2": "m/s",
    "tau_cmd1": "N*m", "tau_cmd2": "N*m", "tau_cmd3": "N*m", "tau1": "N*m", "tau2": "N*m", "tau3": "N*m",
    "code1": "code", "code2": "code", "code3": "code", "min_sin_alpha": "", "flags": "", "x_d": "m",
    "y_d": "m", "ref_index": "",
}
#: The name of the log's flusher thread (in a run's thread-failure report).
FLUSHER_THREAD = "redpar-log-flush"
_FMT = "<" + "d" * len(COLUMNS)
RECORD_BYTES = struct.calcsize(_FMT)
#: The record's values in :data:`COLUMNS` order (the one place that order is spelled out).
_VALUES = operator.attrgetter(*COLUMNS)


class TickRecord:
    """One log record, mutable and reused: one attribute per column of :data:`COLUMNS` (all floats; ``seq``,
    counts, codes and flags are exact in float64)."""

    __slots__ = COLUMNS

    def __init__(self) -> None:
        for name in COLUMNS:
            setattr(self, name, 0.0)

    def values(self) -> tuple[float, ...]:
        """The values in :data:`COLUMNS` order."""
        return _VALUES(self)  # type: ignore[no-any-return]


class TickLog:
    """Writer of a log directory (see the module docstring).

    Args:
        directory: created if missing; ``log.bin`` and ``log.json`` inside are overwritten.
        capacity: records preallocated (grown by ``capacity`` more when full).
        meta: extra header fields (artifact hash, board, period…).
    """

    def __init__(self, directory: str | Path, capacity: int, meta: Mapping[str, Any] | None = None) -> None:
        if capacity < 1:
            raise InvalidInputError(f"log capacity must be >= 1 record, got {capacity}")
        self.dir = Path(directory)
        self.dir.mkdir(parents=True, exist_ok=True)
        self.path = self.dir / "log.bin"
        self.segment = int(capacity)
        self.capacity = 0
        self.n = 0
        header = {
            "format": LOG_FORMAT,
            "version": LOG_VERSION,
            "columns": list(COLUMNS),
            "record_bytes": RECORD_BYTES,
            "dtype": "<f8",
            "started_utc": _dt.datetime.now(_dt.UTC).isoformat(timespec="milliseconds"),
        }
        header.update(dict(meta or {}))
        (self.dir / "log.json").write_text(json.dumps(header, indent=2) + "\n", encoding="utf-8")
        self._fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_TRUNC, 0o644)
        self._mm: mmap.mmap | None = None
        self._want_flush = threading.Event()
        self._closing = False
        #: the exception that ended the flusher thread (its ``fdatasync`` failed, or anything else): the log
        #: is no longer written back, and the loop stops the run on its next tick
        self.thread_error: BaseException | None = None
        #: called (from the flusher thread) with that exception; the loop sets it for the run
        self.on_failure: Callable[[str, BaseException], None] | None = None
        self._rt_priority: int | None = None
        #: what :meth:`use_realtime` got ("" until the thread applied it)
        self.sched_message = ""
        self._grow()
        # started here, before the loop's real-time settings: normal priority, and no thread start on a tick
        self._flusher = threading.Thread(target=self._flush_loop, name=FLUSHER_THREAD, daemon=True)
        self._flusher.start()
        self.pack = struct.Struct(_FMT).pack_into

    def _grow(self) -> None:
        self.capacity += self.segment
        os.ftruncate(self._fd, self.capacity * RECORD_BYTES)
        if self._mm is not None:
            self._mm.close()
        self._mm = mmap.mmap(
            self._fd, self.capacity * RECORD_BYTES, mmap.MAP_SHARED, mmap.PROT_READ | mmap.PROT_WRITE
        )
        self.buf = self._mm

    def write(self, rec: TickRecord) -> None:
        """Append ``rec`` (one ``struct.pack_into`` into the mapping)."""
        if self.n >= self.capacity:
            self._grow()
        self.pack(self.buf, self.n * RECORD_BYTES, *_VALUES(rec))
        self.n += 1

    def append(self, *values: float) -> None:
        """Append one record given as ``len(COLUMNS)`` numbers in column order, ``seq`` first."""
        if self.n >= self.capacity:
            self._grow()
        self.pack(self.buf, self.n * RECORD_BYTES, *values)
        self.n += 1

    def flush(self) -> None:
        """Request a write-back of the records so far and return at once: the log's flusher thread runs
        ``fdatasync`` on the file (the mapped pages are the file's page cache).  ``mmap.flush`` (msync)
        would run on the caller's thread holding the GIL, for milliseconds on a busy disk — a stalled tick."""
        if self._mm is not None:
            self._want_flush.set()

    def use_realtime(self, priority: int) -> None:
        """Ask the flusher thread to run ``SCHED_FIFO`` at ``priority`` (it applies it itself, at the wake-up
        this call causes; :attr:`sched_message` then says whether it was permitted).

        A real-time loop needs this: the flusher holds the GIL for a few bytecodes around each ``fdatasync``,
        and a thread at normal priority that a busy machine deschedules right then keeps the ``SCHED_FIFO``
        loop waiting for the GIL (measured: a 358 ms stall at load 12 on two cores).  Below the loop's
        priority, the flusher preempts no tick; above every normal task, it never sits on the GIL."""
        self._rt_priority = int(priority)
        self._want_flush.set()

    def _apply_priority(self, priority: int) -> None:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
            self.sched_message = f"log flusher: SCHED_FIFO priority {priority}"
        except (OSError, AttributeError) as exc:
            self.sched_message = f"log flusher: SCHED_FIFO not permitted ({exc}); normal priority"

    @property
    def flush_error(self) -> BaseException | None:
        """The flusher thread's failure (:attr:`thread_error`)."""
        return self.thread_error

    def _flush_loop(self) -> None:
        applied: int | None = None
        try:
            while True:
                self._want_flush.wait()
                self._want_flush.clear()
                if self._closing:
                    return
                wanted = self._rt_priority
                if wanted is not None and wanted != applied:
                    applied = wanted
                    self._apply_priority(wanted)
                os.fdatasync(self._fd)
        except BaseException as exc:  # noqa: BLE001 - the thread's failure goes to the run, never to stderr
            self.thread_error = exc
            notify = self.on_failure
            if notify is not None:
                notify(FLUSHER_THREAD, exc)

    def close(self) -> None:
        """Flush, trim the file to the records written, and unmap."""
        if self._mm is None:
            return
        self._closing = True
        self._want_flush.set()
        self._flusher.join(timeout=5.0)
        self._mm.flush()  # every page of the mapping (and of earlier ones: the file's page cache) on disk
        os.fdatasync(self._fd)
        self._mm.close()
        self._mm = None
        os.ftruncate(self._fd, self.n * RECORD_BYTES)
        os.close(self._fd)

    def __enter__(self) -> TickLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def read_log(directory: str | Path) -> dict[str, Any]:
    """Read a log directory: ``{"meta": header, "n": records, column: (n,) float64 array, ...}``.

    Keeps the records written (``seq > 0``) in order; works on the log of a run that was killed mid-way.
    Reads versions :data:`READABLE_VERSIONS` (a version-1 log gets the reference columns of a set point, see
    the module docstring).  Raises :class:`~redpar.errors.InvalidInputError` for a missing, unreadable or
    foreign log.
    """
    d = Path(directory)
    try:
        meta = json.loads((d / "log.json").read_text(encoding="utf-8"))
    except FileNotFoundError as exc:
        raise InvalidInputError(f"{d}: no log.json (not a redpar deploy log)") from exc
    except (OSError, ValueError, RecursionError) as exc:  # ValueError: bad JSON, bad UTF-8
        raise InvalidInputError(f"{d}/log.json: unreadable: {exc}") from exc
    if not isinstance(meta, dict) or meta.get("format") != LOG_FORMAT:
        raise InvalidInputError(f"{d}/log.json: not a {LOG_FORMAT} log header")
    version = meta.get("version")
    if version not in READABLE_VERSIONS:
        readable = ", ".join(str(v) for v in READABLE_VERSIONS)
        raise InvalidInputError(f"{d}: not a {LOG_FORMAT} log this redpar reads (version {version!r}; it "
                                f"reads versions {readable})")
    cols = meta.get("columns")
    if not (isinstance(cols, list) and cols and all(isinstance(c, str) for c in cols) and cols[0] == "seq"):
        raise InvalidInputError(f"{d}/log.json: 'columns' must be a non-empty list of names, 'seq' first")
    dtype = meta.get("dtype")
    if dtype != "<f8" or meta.get("record_bytes") != 8 * len(cols):
        raise InvalidInputError(
            f"{d}/log.json: records of {meta.get('record_bytes')!r} bytes of {dtype!r}, expected "
            f"{8 * len(cols)} bytes of '<f8' ({len(cols)} columns)"
        )
    try:
        raw = np.fromfile(d / "log.bin", dtype=dtype)
    except OSError as exc:
        raise InvalidInputError(f"{d}/log.bin: unreadable: {exc}") from exc
    nrec = raw.size // len(cols)
    data = raw[: nrec * len(cols)].reshape(nrec, len(cols))
    data = data[data[:, 0] > 0]
    out: dict[str, Any] = {"meta": meta, "n": int(data.shape[0])}
    for j, name in enumerate(cols):
        out[name] = data[:, j].copy()
    if version == 1:  # the reference columns of version 2: a set-point run's
        xd, yd = _target(meta)
        out.setdefault("x_d", np.full(out["n"], xd))
        out.setdefault("y_d", np.full(out["n"], yd))
        out.setdefault("ref_index", np.zeros(out["n"]))
    return out


def _target(meta: Mapping[str, Any]) -> tuple[float, float]:
    """The header's ``target_m`` as two floats (NaN where it is missing or malformed)."""
    t = meta.get("target_m")
    try:
        x, y = (float(v) for v in t)  # type: ignore[union-attr]
    except (TypeError, ValueError):
        return math.nan, math.nan
    return x, y
