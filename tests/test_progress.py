"""Long work shows that it is working (:mod:`redpar._progress`): stage lines with their elapsed time and
progress bars on stderr, shown on a terminal or with ``--progress``, hidden with ``--no-progress``, bars never
under ``--json`` (whose stdout stays parseable), nothing in library use unless asked."""

from __future__ import annotations

import contextlib
import io
import json
import re
import time
from pathlib import Path

import click
import pytest
from click.testing import CliRunner

from redpar import _progress
from redpar.cli import main
from redpar.demo import run_demo

#: A stage's first line: the command, the seconds since its first stage line, what starts.
_HEAD = r"^(?P<cmd>redpar[\w ]*) \[ *(?P<at>\d+\.\d) s\] (?P<what>.+)"
START = re.compile(_HEAD + r" …$")
#: A stage's last line.
DONE = re.compile(_HEAD + r": done in (?P<took>\d+\.\d) s$")


def test_a_stage_prints_what_starts_and_how_long_it_took(capsys):
    with _progress.override(True):
        with _progress.stage("sleeping", compiling="nothing"):
            time.sleep(0.25)
    out, err = capsys.readouterr()
    assert out == ""
    first, last = err.splitlines()
    m = START.match(first)
    assert m and m["what"] == "sleeping (compiling nothing first)", first
    m = DONE.match(last)
    assert m and m["what"] == "sleeping", last
    # the sleep, within the machine's scheduling (a loaded machine may add ~1 s, never less than the sleep)
    assert 0.2 <= float(m["took"]) < 2.0 and float(m["at"]) >= float(m["took"])


def test_steps_end_each_stage_before_the_next_and_a_failure_prints_no_done_line(capsys):
    with _progress.override(True):
        steps = _progress.Steps()
        steps.next("one")
        steps.next("two")
        steps.close()
        steps.close()  # nothing open: nothing printed
        with pytest.raises(RuntimeError), _progress.stage("three"):
            raise RuntimeError("boom")
    lines = capsys.readouterr().err.splitlines()
    kinds = [("start", START.match(x)["what"]) if START.match(x) else ("done", DONE.match(x)["what"])
             for x in lines]
    assert kinds == [("start", "one"), ("done", "one"), ("start", "two"), ("done", "two"), ("start", "three")]


def test_library_use_prints_no_stage_line_and_a_bar_only_when_asked(capsys):
    assert not _progress.stages_enabled()
    assert not _progress.bars_enabled() and _progress.bars_enabled(True) and not _progress.bars_enabled(False)
    with _progress.stage("quiet"):
        pass
    for _ in _progress.bar(range(3), desc="quiet bar"):
        pass
    assert capsys.readouterr().err == ""
    with _progress.override(False):
        assert not _progress.bars_enabled(True)


@click.command()
@click.option("--json", "json_out", is_flag=True)
@_progress.progress_option
def _work(json_out: bool) -> None:
    with _progress.stage("counting"):
        for _ in _progress.bar(range(50), desc="count", unit="item"):
            time.sleep(0.002)
    click.echo(json.dumps({"bars": _progress.bars_enabled(), "stages": _progress.stages_enabled()}))


@pytest.mark.parametrize(("args", "stages", "bars"), [
    ([], False, False),  # CliRunner's stderr is not a terminal
    (["--progress"], True, True),
    (["--progress", "--json"], True, False),
    (["--no-progress"], False, False),
])
def test_a_command_shows_what_its_options_and_stderr_say(args, stages, bars):
    res = CliRunner().invoke(_work, args)
    assert res.exit_code == 0, res.output
    assert json.loads(res.stdout) == {"bars": bars, "stages": stages}  # stdout: the JSON alone
    err = res.stderr
    assert bool(re.search(r"\] counting: done in \d+\.\d s$", err, re.M)) is stages, err
    assert ("count:" in err) is bars, err  # tqdm's bar, with its description


def test_export_prints_its_stages_on_stderr_and_json_on_stdout(tmp_path: Path):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(["export", "--region", "disc", "--out", str(tmp_path / "c.json"), "--json", "--progress"])
    assert code == 0, err.getvalue()
    doc = json.loads(out.getvalue())
    assert doc["artifact"] == str(tmp_path / "c.json")
    lines = err.getvalue().splitlines()
    done = [DONE.match(x) for x in lines if DONE.match(x)]
    assert [m["cmd"] for m in done] == ["redpar export"] * 2
    assert done[1]["what"].startswith("building the artifact and checking its safe envelope")
    # without --progress (stderr not a terminal): not a line
    err = io.StringIO()
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(err):
        assert main(["export", "--region", "disc", "--out", str(tmp_path / "d.json")]) == 0
    assert err.getvalue() == ""


def test_demo_numbers_its_stages_with_elapsed_times_and_hands_its_choice_down(tmp_path: Path):
    seen: list[bool] = []

    def runner(args: list[str]) -> int:
        seen.append(_progress.stages_enabled())
        return 1  # every stage fails at once: the demo carries on and reports

    lines: list[str] = []
    code, summary = run_demo(tmp_path / "out", runner=runner, echo=lines.append, progress=True)
    assert code == 1 and seen and all(seen)
    starts = [x for x in lines if x.startswith("\n── [")]
    assert len(starts) == len(seen)
    assert re.match(r"^\n── \[1/\d+, 0:0\d\] verify: redpar verify --out ", starts[0]), starts[0]
    ends = [x for x in lines if re.match(r"^── \S+: exit 1 in \d+\.\d s \(demo total \d+:\d\d\)$", x)]
    assert len(ends) == len(seen)
    seen.clear()
    run_demo(tmp_path / "out2", runner=runner, echo=lines.append, progress=False)
    assert seen and not any(seen)
