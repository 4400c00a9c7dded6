"""Malformed inputs thrown at the loaders and the CLI: always a clean error, never a traceback.

Hypothesis generates TOML parameter files (valid TOML with wrong content, and broken text),
controller artifacts (JSON mutations of a valid one) and argument lists; each must give a
RedparError from the library, and from the CLI a one-line message and a documented non-zero
exit code (never 70 = internal error, never a Python traceback).
"""

from __future__ import annotations

import json
import string
from pathlib import Path

import pytest
import tomli_w
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from redpar import ParameterError, load_toml
from redpar.cli import main
from redpar.errors import EXIT_CODES

FUZZ = settings(max_examples=40, deadline=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])

SECTIONS = ["robot", "drive", "friction", "pd", "smc"]
KEYS = {
    "robot": ["base_positions", "proximal_length", "distal_mass", "working_mode", "gravity", "bogus"],
    "drive": ["gear_ratio", "encoder_cpr", "torque_limit", "home_offset", "encoder_sign", "bogus"],
    "friction": ["viscous", "coulomb", "smoothing_velocity", "bogus"],
    "pd": ["kp", "kv", "bogus"],
    "smc": ["lam", "k", "beta", "bogus"],
}
scalars = st.one_of(st.floats(allow_nan=False, allow_infinity=False, width=32), st.integers(-10, 10),
                    st.text(max_size=5), st.booleans())
values = st.one_of(scalars, st.lists(scalars, max_size=4),
                   st.lists(st.lists(scalars, max_size=3), max_size=4),
                   st.dictionaries(st.text(string.ascii_letters, min_size=1, max_size=4), scalars,
                                   max_size=2))


@st.composite
def toml_documents(draw):
    doc = {}
    for sec in draw(st.lists(st.sampled_from(SECTIONS + ["other"]), min_size=1, max_size=3, unique=True)):
        keys = KEYS.get(sec, ["x"])
        doc[sec] = {k: draw(values) for k in draw(st.lists(st.sampled_from(keys), max_size=3, unique=True))}
    return doc


def _cli_is_clean(code: int, err: str) -> None:
    assert code != 0 or err == ""
    assert code != EXIT_CODES["internal"], err
    assert "Traceback" not in err, err


@FUZZ
@given(doc=toml_documents())
def test_fuzzed_toml_loads_or_raises_parameter_error(tmp_path_factory, doc):
    path = Path(tmp_path_factory.mktemp("fz")) / "p.toml"
    path.write_text(tomli_w.dumps(doc))
    try:
        loaded = load_toml(path)
    except ParameterError as exc:
        assert str(exc)
    else:
        assert set(loaded) <= set(SECTIONS)


@FUZZ
@given(text=st.text(max_size=200))
def test_arbitrary_text_as_toml(tmp_path_factory, text):
    path = Path(tmp_path_factory.mktemp("fz")) / "p.toml"
    path.write_text(text, encoding="utf-8")
    try:
        load_toml(path)
    except ParameterError:
        pass


@FUZZ
@given(doc=toml_documents())
def test_fuzzed_toml_through_the_cli(tmp_path_factory, capsys, doc):
    path = Path(tmp_path_factory.mktemp("fz")) / "p.toml"
    path.write_text(tomli_w.dumps(doc))
    code = main(["info", "--params", str(path), "--json"])
    err = capsys.readouterr().err
    _cli_is_clean(code, err)
    assert code in (0, EXIT_CODES["invalid_input"])


#: (command, option) pairs whose value the fuzzer corrupts; the rest of each command line is valid,
#: so a clean rejection of the bad value is the only way the command can end quickly.
OPTION_VALUES = {
    ("verify", "--mode"): ["1,1", "2,1,1", "a,b,c", ""],
    ("verify", "--params"): ["/nonexistent/p.toml"],
    ("verify", "--seed"): ["abc", "1.5"],
    ("reproduce", "--beta"): ["-5", "0", "abc", "nan"],
    ("tune", "--budget"): ["0", "-3", "abc"],
    ("tune", "--seed"): ["x"],
    ("deploy", "--duration"): ["-1", "abc", "nan"],
    ("deploy", "--board"): ["usb", ""],
    ("deploy", "--artifact"): ["/nonexistent/controller.json"],
    ("export", "--gains"): ["/nonexistent/tuned.json"],
    ("export", "--target"): ["1,1", "0.3", "a,b", "nan,0.1"],
    ("demo", "--duration"): ["-2", "abc"],
    ("demo", "--budget"): ["0", "abc"],
}
OTHER = ["--json", "--seed", "3", "--mode", "1,1,1", "--out"]


@FUZZ
@given(key=st.sampled_from(sorted(OPTION_VALUES)), data=st.data())
def test_bad_option_values_exit_cleanly(tmp_path_factory, capsys, key, data):
    cmd, opt = key
    bad = data.draw(st.sampled_from(OPTION_VALUES[key]))
    out = str(tmp_path_factory.mktemp("o"))
    args = [cmd, opt, bad, "--out", out]
    if cmd == "deploy" and opt != "--artifact":
        args += ["--artifact", "/nonexistent/controller.json"]
    code = main(args)
    err = capsys.readouterr().err
    _cli_is_clean(code, err)
    assert code in (EXIT_CODES["usage"], EXIT_CODES["invalid_input"], EXIT_CODES["artifact"]), (args, err)


@FUZZ
@given(words=st.lists(st.sampled_from([*OTHER, "abc", "-5", "1,2,3", "--bogus", "x.toml"]), max_size=4))
def test_fuzzed_info_arguments_never_traceback(capsys, words):
    code = main(["info", *words])
    err = capsys.readouterr().err
    _cli_is_clean(code, err)


@pytest.mark.parametrize("bad", ["{", "[]", "{\"schema_version\": 999}", "null", "{\"gains\": {}}"])
def test_bad_artifact_files_exit_cleanly(tmp_path, capsys, bad):
    f = tmp_path / "controller.json"
    f.write_text(bad)
    code = main(["deploy", "--artifact", str(f), "--board", "sim", "--duration", "0.1",
                 "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    _cli_is_clean(code, err)
    assert code == EXIT_CODES["artifact"], err


def test_json_mutations_of_a_valid_artifact(tmp_path, capsys):
    out = tmp_path / "controller.json"
    assert main(["export", "--out", str(out)]) == 0
    capsys.readouterr()
    good = json.loads(out.read_text())

    @FUZZ
    @given(path=st.lists(st.sampled_from(sorted(good)), min_size=1, max_size=1),
           value=st.one_of(scalars, st.none(), st.lists(scalars, max_size=3)))
    def check(path, value):
        doc = json.loads(json.dumps(good))
        doc[path[0]] = value
        assume(doc != good)
        f = tmp_path / "mut.json"
        f.write_text(json.dumps(doc))
        code = main(["deploy", "--artifact", str(f), "--board", "sim", "--duration", "0.05",
                     "--out", str(tmp_path / "o")])
        err = capsys.readouterr().err
        _cli_is_clean(code, err)
        assert code == EXIT_CODES["artifact"], (path, value, err)

    check()
