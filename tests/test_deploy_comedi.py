"""ComediBoard against a fake of the comedilib Python module that checks the call sequence (no board here)."""

from __future__ import annotations

import pytest

import redpar  # noqa: F401
from redpar.deploy import (
    ComediBoard,
    LoopConfig,
    TickController,
    VirtualClock,
    build_artifact,
    run_loop,
)
from redpar.errors import BoardError
from tests.deploy_helpers import TEST_DISC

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

    def __init__(self, prefixed=False):
        self.calls: list[tuple] = []
        self.counter = [0] * 6  # true (unwrapped) hardware counts
        self.configured = [False] * 6
        self.ao = [None] * 4
        self.is_open = False
        self.fail_reads = False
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
        self.calls.append(("open", path))
        self.is_open = True
        return object()

    def close(self, dev):
        self.calls.append(("close",))
        self.is_open = False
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
        assert self.is_open and sub == 1 and aref == self.AREF_GROUND and 0 <= data <= 0x3FFF
        self.calls.append(("write", chan, data))
        self.ao[chan] = data
        return 1

    def do_insnlist(self, dev, il):
        assert self.is_open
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


@pytest.fixture(scope="module")
def art():
    region = TEST_DISC
    return build_artifact(region=region, created_utc="2026-01-01T00:00:00Z")


@pytest.fixture()
def dev(tmp_path):
    p = tmp_path / "comedi0"
    p.write_text("")
    return str(p)


@pytest.mark.parametrize("prefixed", [False, True])
def test_configure_sequence_and_24bit_reads(art, dev, prefixed):
    fake = FakeComedi(prefixed=prefixed)
    preload = (MASK24 - 5, 7, 0)
    b = ComediBoard(device=dev, preload=preload, comedi_module=fake)
    b.configure(art)
    kinds = [c[0] for c in fake.calls]
    assert kinds[0] == "open"
    assert fake.calls[1:4] == [("write", 0, 8192), ("write", 1, 8192), ("write", 2, 8192)]
    assert fake.calls[4:7] == [("config", 0, preload[0]), ("config", 1, 7), ("config", 2, 0)]
    assert "read" not in kinds
    b.activate()
    fake.counter[0] += 9  # counter 1 wraps past 2^24
    fake.counter[1] -= 10  # counter 2 goes below zero
    b.read(0.0)
    assert b.counts == [3, MASK24 - 2, 0]
    b.write([9000, 100, 16383])
    assert fake.ao[:3] == [9000, 100, 16383]
    b.zero_outputs()
    assert fake.ao[:3] == [8192] * 3
    b.write([9000, 100, 16383])  # latched until activate()
    assert fake.ao[:3] == [8192] * 3
    b.deactivate()
    assert fake.calls[-1] == ("close",) and fake.ao[:3] == [8192] * 3 and not b.configured


def test_loop_on_comedi_board_and_dry_run(art, dev):
    for dry in (False, True):
        fake = FakeComedi()
        ctrl = TickController(art)
        # the counters of the robot at rest at (0.25, 0.12), preloaded so that the home pose reads 0
        pose = ctrl.decoder.counts_for_angles(ctrl.model.inverse_kinematics(0.25, 0.12))
        b = ComediBoard(device=dev, preload=pose, dry_run=dry, comedi_module=fake)
        clock = VirtualClock()
        res = run_loop(art, b, LoopConfig(duration_s=0.05, handle_signals=False, dry_run=dry), clock=clock)
        assert res.stop_reason == "completed" and res.ticks == 50
        writes = [c for c in fake.calls if c[0] == "write"]
        reads = [c for c in fake.calls if c[0] == "read"]
        assert len(reads) == 150 and reads[:3] == [("read", 0), ("read", 1), ("read", 2)]
        commanded = [w for w in writes if w[2] != 8192]
        assert (len(commanded) == 0) == dry  # dry run: 0 V only; otherwise the SMC pushes towards the target
        assert fake.calls[-1] == ("close",)
        assert [w[2] for w in writes[-3:]] == [8192] * 3


def test_clear_errors(art, dev, tmp_path, monkeypatch):
    monkeypatch.setitem(__import__("sys").modules, "comedi", None)
    with pytest.raises(BoardError, match="python3-comedilib"):
        ComediBoard(device=dev).configure(art)
    with pytest.raises(BoardError, match="does not exist"):
        ComediBoard(device=str(tmp_path / "nope"), comedi_module=FakeComedi()).configure(art)
    fake = FakeComedi()
    with pytest.raises(BoardError, match="subdevice 0 has type 1, expected SUBD_AO"):
        ComediBoard(device=dev, ao_subdevice=0, comedi_module=fake).configure(art)
    assert not fake.is_open  # released after the failed configure
    with pytest.raises(BoardError, match="channels \\[7\\] do not exist"):
        ComediBoard(device=dev, enc_channels=(0, 1, 7), comedi_module=FakeComedi()).configure(art)
    fake = FakeComedi()
    b = ComediBoard(device=dev, comedi_module=fake)
    b.configure(art)
    b.activate()
    fake.fail_reads = True
    with pytest.raises(BoardError, match="Input/output error"):
        b.read(0.0)
    b.deactivate()
