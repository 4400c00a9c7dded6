"""ComediBoard against the fake comedilib module of tests/fake_comedi.py, which checks the call sequence
(no board here); the watchdog's fault cases with it are in test_deploy_watchdog.py."""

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
from tests.fake_comedi import MASK24, FakeComedi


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
    assert kinds[:2] == ["open", "open"]  # the loop's handle and the zero path's
    assert fake.calls[2:5] == [("write", 0, 8192), ("write", 1, 8192), ("write", 2, 8192)]
    assert fake.calls[5:8] == [("config", 0, preload[0]), ("config", 1, 7), ("config", 2, 0)]
    assert "read" not in kinds
    # 0 V at configure goes through the zero handle; the counters' configuration through the loop's
    assert {h for _, h, _, _ in fake.ao_history} == {1}
    b.activate()
    assert b.active is True and b.latched is False  # the flags other threads read, exactly booleans
    fake.counter[0] += 9  # counter 1 wraps past 2^24
    fake.counter[1] -= 10  # counter 2 goes below zero
    b.read(0.0)
    assert b.counts == [3, MASK24 - 2, 0]
    assert b.write([9000, 100, 16383]) == [9000, 100, 16383]
    assert fake.ao[:3] == [9000, 100, 16383]
    b.zero_outputs()
    assert fake.ao[:3] == [8192] * 3
    assert b.write([9000, 100, 16383]) == [8192] * 3  # latched until activate(): reports what it wrote
    assert fake.ao[:3] == [8192] * 3
    b.deactivate()
    assert fake.calls[-2:] == [("close",), ("close",)] and fake.ao[:3] == [8192] * 3 and not b.configured
    assert not fake.is_open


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
        # one read of the three counters per tick, plus the warm-up's
        assert len(reads) == 3 * (50 + 1) and reads[:3] == [("read", 0), ("read", 1), ("read", 2)]
        commanded = [w for w in writes if w[2] != 8192]
        assert (len(commanded) == 0) == dry  # dry run: 0 V only; otherwise the SMC pushes towards the target
        assert fake.calls[-1] == ("close",) and not fake.is_open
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
