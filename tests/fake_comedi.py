"""A fake of the comedilib Python bindings for :class:`redpar.deploy.ComediBoard` (no board needed).

:class:`FakeComedi` implements the parts of the SWIG bindings the board uses with a Sensoray 626 layout
(AO subdevice 1: 4 channels, 14 bit; counters on subdevice 5: 6 channels, 24 bit), records every call
(``calls``) and every analog-output write with its time and handle (``ao_history``), and can make reads
or writes block, for the watchdog's fault cases:

- :meth:`FakeComedi.block_reads` — the next ``count`` counter reads (after ``after`` more) block for
  ``ms`` inside ``do_insnlist``;
- :meth:`FakeComedi.block_writes` — the same for ``data_write`` on the *first* handle opened (the loop's);
  the value is stored when the block ends, i.e. the write is in flight for the whole block.

``data_write`` is as strict as the real call: a code that is not an ``int`` in ``[0, maxdata]``, or a
subdevice / channel / range / aref the layout does not have, is refused (TypeError / OverflowError from
the bindings' argument conversion, -1 from the driver), so a board that would send ``None`` or an
out-of-range code cannot pass a test.

What it does not model: the Comedi core runs every instruction ioctl of a device under one mutex, so on
a real board a write on another handle waits for an ioctl that is inside the kernel; and the real
bindings keep the GIL during a call, where this fake's block (``time.sleep``) releases it.  The block
hooks therefore stand for a stall of the loop thread in user space around the call (see
docs/deploy.md).
"""

from __future__ import annotations

import threading
import time

MASK24 = (1 << 24) - 1


class _Arr(list):
    """SWIG's %array_class: indexable, ``cast()`` gives the pointer (here: itself)."""

    def __init__(self, n):
        super().__init__([0] * n)

    def cast(self):
        return self


class _Insn:
    insn = n = subdev = chanspec = 0
    data = None


class _InsnList:
    n_insns = 0
    insns = None


class _Handle:
    """A ``comedi_t *``: which open it came from."""

    def __init__(self, index: int) -> None:
        self.index = index
        self.open = True

    def __repr__(self) -> str:
        return f"<fake comedi handle {self.index}>"


class _Block:
    def __init__(self, ms: float, count: int, after: int) -> None:
        self.s = ms * 1e-3
        self.count = count
        self.after = after
        self.started: list[float] = []  # times a blocked call entered
        self.ended: list[float] = []  # ... and left

    def hit(self) -> bool:
        if self.after > 0:
            self.after -= 1
            return False
        if self.count > 0:
            self.count -= 1
            return True
        return False

    def wait(self) -> None:
        self.started.append(time.perf_counter())
        time.sleep(self.s)
        self.ended.append(time.perf_counter())


class FakeComedi:
    """The parts of comedilib's bindings ComediBoard uses, recording every call; a Sensoray 626 layout."""

    INSN_READ = 0x04000000
    INSN_CONFIG = 0x0C000000 | 0x10
    AREF_GROUND = 0
    AREF_OTHER = 3
    SUBD_AO = 2
    SUBD_COUNTER = 6
    _TYPES = {0: 1, 1: 2, 2: 5, 3: 5, 4: 5, 5: 6}
    _NCHAN = {0: 16, 1: 4, 2: 16, 3: 16, 4: 16, 5: 6}
    _MAXDATA = {0: 0x3FFF, 1: 0x3FFF, 5: MASK24}

    def __init__(self, prefixed: bool = False) -> None:
        self.calls: list[tuple] = []
        self.counter = [0] * 6  # true (unwrapped) hardware counts
        self.configured = [False] * 6
        self.ao = [None] * 4
        #: (time, handle index, channel, code) of every AO write, in the order the values were stored
        self.ao_history: list[tuple[float, int, int, int]] = []
        self.handles: list[_Handle] = []
        self.fail_reads = False
        self._read_block: _Block | None = None
        self._write_block: _Block | None = None
        self._lock = threading.Lock()  # the fake's own bookkeeping (never held across a block)
        if prefixed:  # the older bindings: comedi_open, comedi_data_write, ...
            for name in (
                "open",
                "close",
                "data_write",
                "do_insnlist",
                "get_n_subdevices",
                "get_subdevice_type",
                "get_n_channels",
                "get_maxdata",
            ):
                setattr(self, "comedi_" + name, getattr(self, name))
                setattr(self, name, None)

    insn_struct = _Insn
    insnlist_struct = _InsnList

    # ------------------------------------------------------------------ fault hooks
    def block_reads(self, ms: float, count: int = 1, after: int = 0) -> _Block:
        """Block the next ``count`` counter reads (after letting ``after`` through) for ``ms`` each."""
        self._read_block = _Block(ms, count, after)
        return self._read_block

    def block_writes(self, ms: float, count: int = 1, after: int = 0) -> _Block:
        """Block the next ``count`` AO writes on the first handle (after ``after`` more) for ``ms`` each,
        storing the value when the block ends."""
        self._write_block = _Block(ms, count, after)
        return self._write_block

    @property
    def is_open(self) -> bool:
        return any(h.open for h in self.handles)

    # ------------------------------------------------------------------ the bindings
    @staticmethod
    def insn_array(n):
        return _Arr(n)

    @staticmethod
    def lsampl_array(n):
        return _Arr(n)

    @staticmethod
    def cr_pack(chan, rng, aref):
        return ((aref & 3) << 24) | ((rng & 0xFF) << 16) | (chan & 0xFFFF)

    def errno(self):
        return 5

    def strerror(self, e):
        return "Input/output error"

    def open(self, path):
        h = _Handle(len(self.handles))
        self.handles.append(h)
        self.calls.append(("open", path))
        return h

    def close(self, dev):
        assert dev.open, "closing a closed handle"
        dev.open = False
        self.calls.append(("close",))
        return 0

    def get_n_subdevices(self, dev):
        return 6

    def get_subdevice_type(self, dev, sub):
        return self._TYPES[sub]

    def get_n_channels(self, dev, sub):
        return self._NCHAN[sub]

    def get_maxdata(self, dev, sub, chan):
        return self._MAXDATA.get(sub, 1)

    def data_write(self, dev, sub, chan, rng, aref, data):
        """As ``comedi_data_write``: every argument after ``dev`` must be an ``int`` (SWIG refuses anything
        else with TypeError, a negative value with OverflowError); a subdevice, channel or range the board
        does not have, an aref other than ground, or a code above maxdata returns -1 (the driver's
        EINVAL), without touching the output."""
        assert dev.open, "data_write on a closed handle"
        for i, v in enumerate((sub, chan, rng, aref, data)):
            if not isinstance(v, int) or isinstance(v, bool):
                raise TypeError(f"in method 'comedi_data_write', argument {i + 2} of type 'unsigned int'")
            if v < 0:
                raise OverflowError(f"in method 'comedi_data_write', argument {i + 2} of type 'unsigned int'")
        bad_address = sub != 1 or chan >= self._NCHAN[1] or rng != 0 or aref != self.AREF_GROUND
        if bad_address or data > self._MAXDATA[1]:
            with self._lock:
                self.calls.append(("write-refused", sub, chan, rng, aref, data))
            return -1
        blk = self._write_block
        if blk is not None and dev.index == 0:
            with self._lock:
                hit = blk.hit()
            if hit:
                blk.wait()
        with self._lock:
            self.calls.append(("write", chan, data))
            self.ao[chan] = data
            self.ao_history.append((time.perf_counter(), dev.index, chan, data))
        return 1

    def do_insnlist(self, dev, il):
        assert dev.open
        blk = self._read_block
        if blk is not None and any(ins.insn == self.INSN_READ for ins in il.insns[: il.n_insns]):
            with self._lock:
                hit = blk.hit()
            if hit:
                blk.wait()
        for ins in il.insns[: il.n_insns]:
            chan = ins.chanspec & 0xFFFF
            assert ins.subdev == 5 and ins.n == 1 and (ins.chanspec >> 24) & 3 == self.AREF_OTHER
            if ins.insn == self.INSN_CONFIG:
                self.calls.append(("config", chan, ins.data[0]))
                self.counter[chan] = ins.data[0]
                self.configured[chan] = True
            elif ins.insn == self.INSN_READ:
                if not self.configured[chan] or self.fail_reads:
                    return -1  # the s626: every channel must be configured before reading
                self.calls.append(("read", chan))
                ins.data[0] = self.counter[chan] & MASK24
            else:
                return -1
        return il.n_insns
