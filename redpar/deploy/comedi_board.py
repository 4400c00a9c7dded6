"""The Sensoray 626 through Comedi's ``s626`` driver and the comedilib Python bindings
(``python3-comedilib``).

Subdevices (configurable): analog outputs on subdevice 1 (4 channels, 14 bit, ±10 V; code 8192
is 0 V), encoder counters on subdevice 5 (6 channels, 24 bit, counting 1×).  The sequence:

- ``configure``: ``comedi.open(device)``; check the subdevices' types, channel counts and maxdata (16383 on
  the AO, 2²⁴ − 1 on the counters); write 0 V on the three AO channels; configure each counter with one
  ``INSN_CONFIG`` instruction (``n = 1``, ``data[0]`` the preload value, chanspec
  ``cr_pack(chan, 0, AREF_OTHER)``, as the s626 driver documents — *every channel must be configured before
  reading*), all in one ``do_insnlist``; and build the read list (one ``INSN_READ`` per counter) once.
- ``configure`` also opens a *second handle* of the same device, used only to write zero.
- ``read``: one ``do_insnlist`` (one ioctl for the three counters); the values are masked to 24 bits — the
  wrap-around is unwrapped by :class:`~redpar.deploy.estimator.EncoderDecoder`.
- ``write``: ``comedi.data_write(dev, ao_subdevice, chan, range, AREF_GROUND, code)`` per channel; with
  ``dry_run`` the zero code is written instead of the command (outputs disabled, everything else live).
  The latch is checked immediately before each channel's write, and again after it: a channel whose write
  was under way when the latch was set is written zero again at once.  Returns the codes written.
- ``zero_outputs`` (watchdog and signal threads, exit paths): sets the latch, then writes 0 V on every AO
  channel through the zero handle.  Read and write take no lock, so nothing in this process makes the zero
  write wait for a tick's I/O (the loop thread is the only one that reads and writes).  Two assumptions
  bound what this achieves (docs/deploy.md): the Comedi core serialises the instruction ioctls of one
  device (``dev->mutex``), so a zero write still waits for an ioctl that is *inside the kernel* on the
  other handle — the s626's instructions are short register accesses with bounded waits; and the SWIG
  bindings keep the GIL during a call, so no Python thread runs while a comedilib call is blocked.
- ``deactivate``: zero, then ``close`` both handles.

Both naming styles of the bindings are accepted (``comedi.open`` and the older ``comedi.comedi_open``).  A
missing library or device gives :class:`~redpar.errors.BoardError` saying what to install or check.
"""

from __future__ import annotations

import importlib
import os
import threading
import time
from collections.abc import Sequence
from types import ModuleType
from typing import Any

from ..errors import BoardError
from .artifact import ControllerArtifact

__all__ = ["ComediBoard"]

_INSTALL_HINT = (
    "install the comedilib Python bindings: `sudo apt install libcomedi0 python3-comedilib` "
    "(and use a venv created with --system-site-packages)"
)


def _fn(mod: Any, name: str) -> Any:
    """``mod.name`` or ``mod.comedi_name`` (the bindings' two naming styles)."""
    for cand in (name, "comedi_" + name, "COMEDI_" + name):
        f = getattr(mod, cand, None)
        if f is not None:
            return f
    raise BoardError(f"the comedi module has no {name!r} (an unsupported comedilib version?)")


class ComediBoard:
    """The s626 board (see the module docstring).

    Args:
        device: the Comedi device file.
        ao_subdevice, ao_channels, ao_range: analog outputs driving the three amplifiers (θ1, θ2, θ3
            order).
        enc_subdevice, enc_channels: the encoder counters (θ1, θ2, θ3 order).
        preload: counter values loaded at configure (the home pose reads these).
        dry_run: outputs disabled — the zero code is written instead of every command.
        comedi_module: the bindings module (default: ``import comedi``); tests pass a fake.
    """

    def __init__(
        self,
        device: str = "/dev/comedi0",
        ao_subdevice: int = 1,
        ao_channels: Sequence[int] = (0, 1, 2),
        ao_range: int = 0,
        enc_subdevice: int = 5,
        enc_channels: Sequence[int] = (0, 1, 2),
        preload: Sequence[int] = (0, 0, 0),
        dry_run: bool = False,
        comedi_module: ModuleType | Any | None = None,
    ) -> None:
        if len(ao_channels) != 3 or len(enc_channels) != 3 or len(preload) != 3:
            raise BoardError(
                "ComediBoard needs exactly 3 AO channels, 3 encoder channels and 3 preload values"
            )
        self.device = str(device)
        self.name = f"comedi:{self.device}"
        self.ao_subdevice = int(ao_subdevice)
        self.ao_channels = tuple(int(c) for c in ao_channels)
        self.ao_range = int(ao_range)
        self.enc_subdevice = int(enc_subdevice)
        self.enc_channels = tuple(int(c) for c in enc_channels)
        self.preload = tuple(int(v) for v in preload)
        self.dry_run = bool(dry_run)
        self._mod = comedi_module
        self._dev: Any = None
        self._zdev: Any = None  # the handle used only by the zero path
        # zero writes against the zero handle's close; never held by read/write; re-entrant for a signal
        # handler that zeroes in the main thread while it is inside a zero write
        self._zlock = threading.RLock()
        self.counts = [0, 0, 0]
        self.zero_code = 8192
        self.written = [self.zero_code] * 3
        self.active = False
        self.latched = True  # outputs held at zero until activate()
        self.zero_writes = 0

    @property
    def configured(self) -> bool:
        return self._dev is not None

    # ------------------------------------------------------------------ lifecycle
    def _load(self) -> Any:
        if self._mod is not None:
            return self._mod
        try:
            self._mod = importlib.import_module("comedi")
        except ImportError as exc:
            raise BoardError(f"the comedi Python module is not available ({exc}); {_INSTALL_HINT}") from exc
        return self._mod

    def _err(self, what: str) -> BoardError:
        c = self._mod
        try:
            msg = _fn(c, "strerror")(_fn(c, "errno")())
        except Exception:  # best effort: the message only
            msg = "unknown error"
        return BoardError(f"{self.name}: {what} failed: {msg}")

    def configure(self, art: ControllerArtifact) -> None:
        c = self._load()
        if not os.path.exists(self.device):
            raise BoardError(
                f"{self.device} does not exist: is the s626 driver loaded (`sudo modprobe s626`) and "
                f"the board attached (`comedi_config`, `ls -l /dev/comedi*`)?"
            )
        if not os.access(self.device, os.R_OK | os.W_OK):
            raise BoardError(
                f"{self.device}: permission denied: add the user to the device's group "
                f'(`sudo usermod -aG iocard $USER`, or a udev rule MODE="0660")'
            )
        self._open = _fn(c, "open")
        self._close = _fn(c, "close")
        self._data_write = _fn(c, "data_write")
        self._do_insnlist = _fn(c, "do_insnlist")
        self._aref_ground = int(_fn(c, "AREF_GROUND"))
        aref_other = int(_fn(c, "AREF_OTHER"))
        dev = self._open(self.device)
        if not dev:
            raise self._err(f"comedi.open({self.device!r})")
        self._dev = dev
        try:
            zdev = self._open(self.device)
            if not zdev:
                raise self._err(f"comedi.open({self.device!r}) of the zero handle")
            self._zdev = zdev
            self._check_subdevices(c, art)
            self.zero_code = 1 << (int(art.drive.dac_bits) - 1)
            self.written = [self.zero_code] * 3
            self._write_zero()
            self._mask = (1 << art.counter_bits) - 1
            cfg, self._cfg_bufs = self._insnlist(c, int(_fn(c, "INSN_CONFIG")), aref_other, self.preload)
            ret = self._do_insnlist(dev, cfg)
            if ret != 3:
                raise self._err(
                    f"INSN_CONFIG of the encoder counters on subdevice {self.enc_subdevice} (returned {ret})"
                )
            self._read_list, self._read_bufs = self._insnlist(
                c, int(_fn(c, "INSN_READ")), aref_other, (0, 0, 0)
            )
        except BaseException:
            self._release()
            raise

    def _check_subdevices(self, c: Any, art: ControllerArtifact) -> None:
        dev = self._dev
        n_sub = _fn(c, "get_n_subdevices")(dev)
        for sub in (self.ao_subdevice, self.enc_subdevice):
            if not (0 <= sub < n_sub):
                raise BoardError(f"{self.name}: subdevice {sub} does not exist (the board has {n_sub})")
        checks = (
            (self.ao_subdevice, self.ao_channels, "SUBD_AO", (1 << int(art.drive.dac_bits)) - 1),
            (self.enc_subdevice, self.enc_channels, "SUBD_COUNTER", (1 << art.counter_bits) - 1),
        )
        for sub, chans, kind, maxdata in checks:
            typ = _fn(c, "get_subdevice_type")(dev, sub)
            if typ != int(_fn(c, kind)):
                raise BoardError(
                    f"{self.name}: subdevice {sub} has type {typ}, expected {kind} — "
                    f"check --ao-subdevice/--enc-subdevice for this board"
                )
            nch = _fn(c, "get_n_channels")(dev, sub)
            bad = [ch for ch in chans if not (0 <= ch < nch)]
            if bad:
                raise BoardError(
                    f"{self.name}: channels {bad} do not exist on subdevice {sub} ({nch} channels)"
                )
            md = _fn(c, "get_maxdata")(dev, sub, chans[0])
            if md != maxdata:
                raise BoardError(
                    f"{self.name}: subdevice {sub} has maxdata {md}, the artifact's calibration "
                    f"expects {maxdata}"
                )

    def _insnlist(self, c: Any, insn_code: int, aref: int, values: Sequence[int]) -> tuple[Any, list[Any]]:
        """An instruction list of one instruction per counter channel, each with a 1-sample buffer."""
        insn_cls = _fn(c, "insn_struct")
        list_cls = _fn(c, "insnlist_struct")
        arr = _fn(c, "insn_array")(3)
        bufs = []
        for i, ch in enumerate(self.enc_channels):
            ins = insn_cls()
            ins.insn = insn_code
            ins.n = 1
            buf = _fn(c, "lsampl_array")(1)
            buf[0] = int(values[i])
            ins.data = buf.cast()
            ins.subdev = self.enc_subdevice
            ins.chanspec = _fn(c, "cr_pack")(ch, 0, aref)
            arr[i] = ins
            bufs.append(buf)
        il = list_cls()
        il.n_insns = 3
        il.insns = arr.cast()
        return il, [arr, *bufs]  # keep the arrays alive as long as the list

    def activate(self) -> None:
        if self._dev is None:
            raise BoardError(f"{self.name}: activate() before configure()")
        self._write_zero()
        self.latched = False
        self.active = True

    def read(self, now: float) -> float:
        stamp = time.perf_counter()
        ret = self._do_insnlist(self._dev, self._read_list)
        if ret != 3:
            raise self._err(f"reading the encoder counters (do_insnlist returned {ret})")
        b = self._read_bufs
        m = self._mask
        cnt = self.counts
        cnt[0] = b[1][0] & m
        cnt[1] = b[2][0] & m
        cnt[2] = b[3][0] & m
        return stamp

    def write(self, codes: list[int]) -> list[int]:
        if not self.active:
            raise BoardError(f"{self.name}: write() while not active")
        out = self.written
        zero = self.zero_code
        dw, dev, sub, rng = self._data_write, self._dev, self.ao_subdevice, self.ao_range
        aref = self._aref_ground
        for i, ch in enumerate(self.ao_channels):
            code = zero if (self.dry_run or self.latched) else codes[i]
            if dw(dev, sub, ch, rng, aref, code) < 0:
                raise self._err(f"data_write(AO channel {ch}, code {code})")
            if code != zero and self.latched:  # latched while this write was under way: undo it now
                if dw(dev, sub, ch, rng, aref, zero) < 0:
                    raise self._err(f"data_write(AO channel {ch}, code {zero}) undoing code {code}")
                code = zero
            out[i] = code
        return out

    def _write_zero(self) -> None:
        """0 V on every AO channel through the zero handle."""
        with self._zlock:
            zdev = self._zdev
            if zdev is None:
                return
            dw, sub, rng, aref = self._data_write, self.ao_subdevice, self.ao_range, self._aref_ground
            failed = [ch for ch in self.ao_channels if dw(zdev, sub, ch, rng, aref, self.zero_code) < 0]
            self.zero_writes += 1
        if failed:
            raise self._err(f"writing 0 V on AO channels {failed}")

    def zero_outputs(self) -> None:
        if self._dev is None:
            return
        self.latched = True  # first: any write from now on writes zero
        self._write_zero()

    def _release(self) -> None:
        dev, self._dev = self._dev, None
        with self._zlock:
            zdev, self._zdev = self._zdev, None
        for handle in (dev, zdev):
            if handle is not None:
                self._close(handle)

    def deactivate(self) -> None:
        if self._dev is None:
            return
        try:
            self.zero_outputs()
        finally:
            self.active = False
            self._release()
