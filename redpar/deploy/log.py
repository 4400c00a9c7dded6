"""The per-tick log: a preallocated, memory-mapped file of fixed-size records, and its reader.

Layout of a log directory:

- ``log.json`` — the header, written before the first tick: ``format`` (``"redpar.ticklog"``), ``version``,
  ``columns`` (names, in record order), ``record_bytes``, ``dtype`` (``"<f8"``: every column a
  little-endian float64), ``sample_period_s``, ``artifact_hash``, ``board``, ``started_utc``.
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
run); ``min_sin_alpha``; ``flags`` (:mod:`redpar.deploy.safety` bits: why the codes are what they are).
"""

from __future__ import annotations

import datetime as _dt
import json
import mmap
import operator
import os
import struct
import threading
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InvalidInputError

__all__ = ["COLUMNS", "LOG_FORMAT", "TickLog", "TickRecord", "read_log"]

LOG_FORMAT = "redpar.ticklog"
LOG_VERSION = 1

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
)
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
        #: an error of the flusher thread's fdatasync (the run goes on; the caller may report it)
        self.flush_error: OSError | None = None
        self._grow()
        # started here, before the loop's real-time settings: normal priority, and no thread start on a tick
        self._flusher = threading.Thread(target=self._flush_loop, name="redpar-log-flush", daemon=True)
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

    def _flush_loop(self) -> None:
        while True:
            self._want_flush.wait()
            self._want_flush.clear()
            if self._closing:
                return
            try:
                os.fdatasync(self._fd)
            except OSError as exc:  # kept for close(), which reports it: the tick must not see it
                self.flush_error = exc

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
    Raises :class:`~redpar.errors.InvalidInputError` for a missing or foreign log.
    """
    d = Path(directory)
    try:
        meta = json.loads((d / "log.json").read_text(encoding="utf-8"))
    except FileNotFoundError as exc:
        raise InvalidInputError(f"{d}: no log.json (not a redpar deploy log)") from exc
    except (OSError, json.JSONDecodeError) as exc:
        raise InvalidInputError(f"{d}/log.json: unreadable: {exc}") from exc
    if meta.get("format") != LOG_FORMAT or meta.get("version") != LOG_VERSION:
        raise InvalidInputError(f"{d}: not a {LOG_FORMAT} v{LOG_VERSION} log")
    cols = meta.get("columns")
    if not (isinstance(cols, list) and cols and all(isinstance(c, str) for c in cols)):
        raise InvalidInputError(f"{d}/log.json: 'columns' must be a non-empty list of names")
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
    return out
