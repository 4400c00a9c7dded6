"""Malformed inputs thrown at the loaders and at every subcommand: always a clean, documented answer.

Hypothesis generates TOML parameter files (valid TOML with wrong content, and broken text),
controller artifacts (JSON mutations of a valid one, and semantically bad ones re-hashed with the
artifact module's own :func:`~redpar.deploy.artifact.content_hash`, so that they reach the
semantic checks), gains files, and option values for every subcommand.  Each goes through the CLI
in-process (:func:`redpar.cli.main`), and each case asserts: the documented exit code (2 for a
value click cannot parse, 3 for a bad value, path or parameter file, 4 for a bad artifact),
exactly one line on stderr (``redpar: ...``), no traceback, and nothing created in ``--out``.
Every generated input is invalid by construction, so a missing check shows up as a wrong exit code
(or as a slow test), never as silent success.  The number of generated CLI cases is printed in the
terminal summary (tests/conftest.py) and must reach 300 in the CI profile.
"""

from __future__ import annotations

import contextlib
import io
import itertools
import json
import math
import os
import string
from collections import Counter
from pathlib import Path

import pytest
import tomli_w
from hypothesis import HealthCheck, assume, example, given, settings
from hypothesis import strategies as st

from redpar import ParameterError, load_toml
from redpar.cli import app, main
from redpar.deploy.artifact import SCHEMA_VERSION, content_hash
from redpar.errors import EXIT_CODES

#: The profile's example count (tests/conftest.py: 30 in CI), without the per-test fixture check.
FUZZ = settings(suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])

USAGE, BAD, ARTIFACT = EXIT_CODES["usage"], EXIT_CODES["invalid_input"], EXIT_CODES["artifact"]

#: CLI cases run, by test (printed in the terminal summary by tests/conftest.py).
CASES: Counter[str] = Counter()
_serial = itertools.count()


@pytest.fixture(scope="module", autouse=True)
def _publish_counts(pytestconfig):
    pytestconfig.redpar_cli_fuzz_cases = CASES  # read by conftest's pytest_terminal_summary
    yield


@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("fuzz")
    (d / "a-file").write_text("not a folder\n")
    return d


def fresh(work: Path, name: str = "out") -> Path:
    """A path that does not exist yet (each case gets its own)."""
    return work / f"{name}-{next(_serial)}"


def run_cli(kind: str, args: list[str], expect: int | set[int], out: Path | None = None) -> str:
    """Run ``redpar ARGS`` in-process and check the clean-failure contract; return stderr."""
    CASES[kind] += 1
    err, std = io.StringIO(), io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(std):
        code = main(args)
    text = err.getvalue()
    allowed = {expect} if isinstance(expect, int) else expect
    assert code in allowed, (args, code, text)
    assert "Traceback" not in text and "Exception ignored" not in text, text
    lines = text.splitlines()
    assert len(lines) == 1 and lines[0].startswith("redpar: "), (args, lines)
    if out is not None:
        assert not out.exists(), f"{args}: left {out} behind"
    return text


# --------------------------------------------------------------------------- TOML files

SECTIONS = ["robot", "drive", "friction", "pd", "smc"]
#: Numeric keys per table; those after "|" must be positive (a negative value is invalid there).
KEYS = {
    "robot": [
        "base_positions",
        "gravity",
        "working_mode",
        "end_effector_mass",
        "|",
        "proximal_length",
        "distal_length",
        "proximal_mass",
        "distal_inertia",
    ],
    "drive": [
        "home_offset",
        "encoder_sign",
        "|",
        "gear_ratio",
        "encoder_cpr",
        "torque_limit",
        "torque_per_volt",
        "sample_period",
    ],
    "friction": ["|", "smoothing_velocity"],
    "pd": ["|", "kp"],
    "smc": ["|", "lam", "k", "beta"],
}
scalars = st.one_of(
    st.floats(allow_nan=False, allow_infinity=False, width=32),
    st.integers(-10, 10),
    st.text(max_size=5),
    st.booleans(),
)
values = st.one_of(
    scalars,
    st.lists(scalars, max_size=4),
    st.lists(st.lists(scalars, max_size=3), max_size=4),
    st.dictionaries(st.text(string.ascii_letters, min_size=1, max_size=4), scalars, max_size=2),
)
#: Values that no numeric parameter accepts.
never_numbers = st.one_of(
    st.booleans(),
    st.text(max_size=8),
    st.integers(min_value=10**309, max_value=10**420),
    st.integers(max_value=-(10**309), min_value=-(10**420)),
    st.sampled_from([math.nan, math.inf, -math.inf]),
    st.lists(st.booleans(), min_size=1, max_size=3),
    st.lists(st.text(max_size=3), min_size=1, max_size=3),
    st.dictionaries(st.sampled_from(["a", "b"]), st.integers(0, 3), min_size=1, max_size=2),
    st.lists(
        st.lists(st.lists(st.integers(0, 3), min_size=1, max_size=2), min_size=1, max_size=2),
        min_size=1,
        max_size=2,
    ),  # 3-deep: no parameter has that shape
)


@st.composite
def toml_documents(draw):
    """Any TOML document over the known tables (valid or not: for the loader and `info`)."""
    doc = {}
    for sec in draw(st.lists(st.sampled_from(SECTIONS + ["other"]), min_size=1, max_size=3, unique=True)):
        keys = [k for k in KEYS.get(sec, ["x"]) if k != "|"] + ["bogus"]
        doc[sec] = {k: draw(values) for k in draw(st.lists(st.sampled_from(keys), max_size=3, unique=True))}
    return doc


@st.composite
def bad_toml_texts(draw) -> str:
    """TOML text that is certainly not a valid parameter file."""
    kind = draw(st.sampled_from(["value", "negative", "unknown", "table", "broken", "deep"]))
    sec = draw(st.sampled_from(SECTIONS))
    keys = KEYS[sec]
    pos = keys[keys.index("|") + 1 :]
    if kind == "broken":  # an unclosed table header, then anything
        return f"[{sec}\n" + draw(st.text(max_size=60))
    if kind == "deep":  # arrays nested far deeper than any parameter (or than the parser recurses)
        n = draw(st.sampled_from([5, 50, 5000, 100_000]))
        return f"[{sec}]\n{draw(st.sampled_from(pos))} = " + "[" * n + "1" + "]" * n + "\n"
    doc: dict = {sec: {}}
    if kind == "value":
        doc[sec][draw(st.sampled_from([k for k in keys if k != "|"]))] = draw(never_numbers)
    elif kind == "negative":
        doc[sec][draw(st.sampled_from(pos))] = -draw(st.floats(min_value=1e-3, max_value=1e6))
    elif kind == "unknown":
        doc[sec][
            draw(
                st.text(string.ascii_lowercase + "_", min_size=1, max_size=8).filter(lambda k: k not in keys)
            )
        ] = 1.0
    else:  # a table redpar does not know, or a known one that is not a table
        name = draw(
            st.text(string.ascii_lowercase, min_size=1, max_size=6).filter(lambda k: k not in SECTIONS)
        )
        doc = {name: {"x": 1.0}} if draw(st.booleans()) else {sec: 1.0}
    return tomli_w.dumps(doc)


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
def test_fuzzed_toml_through_info(work, doc):
    path = fresh(work, "p")
    path.write_text(tomli_w.dumps(doc))
    CASES["info --params (any TOML)"] += 1
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        code = main(["info", "--params", str(path), "--json"])
    text = err.getvalue()
    assert code in (0, BAD) and "Traceback" not in text, text
    assert (code == 0) == (text == "") and len(text.splitlines()) <= 1, text


#: The subcommands that read ``--params``, with the rest of a valid command line.
PARAMS_COMMANDS = ["info", "verify", "export", "deploy", "tune", "excite"]


def _base_args(cmd: str, work: Path, artifact: Path, out: Path) -> list[str]:
    if cmd == "info":
        return ["info"]
    if cmd == "export":
        return ["export", "--out", str(out / "controller.json")]
    if cmd == "deploy":
        return ["deploy", "--artifact", str(artifact), "--duration", "0.05", "--no-plots", "--out", str(out)]
    if cmd == "excite":
        return ["excite", "--virtual-clock", "--duration", "5", "--no-plots", "--out", str(out)]
    return [cmd, "--out", str(out)]


@pytest.mark.parametrize("cmd", [c for c in PARAMS_COMMANDS if c in app.commands])
@FUZZ
@given(text=bad_toml_texts())
@example(text="[smc]\nbeta = " + "9" * 400 + "\n")  # a 400-digit integer
@example(text="[robot]\nproximal_mass = true\n")  # a boolean is not 1.0 kg
def test_bad_parameter_files_through_every_command(work, artifact, cmd, text):
    path = fresh(work, "p")
    path.write_text(text)
    out = fresh(work)
    run_cli(
        f"{cmd} --params (bad TOML)", [*_base_args(cmd, work, artifact, out), "--params", str(path)], BAD, out
    )


# --------------------------------------------------------------------------- option values

#: Per subcommand: numeric options (name, type, lo, hi, lo_open, hi_open), point options (x,y),
#: choice options, and whether --out is a file (export, identify) or a folder.
NUMERIC = {
    "verify": [("--seed", int, 0, 2**32 - 1, False, False)],
    "export": [("--velocity-cutoff-hz", float, 0.0, 500.0, True, True)],
    "deploy": [
        ("--duration", float, 0.0, 30 * 86400.0, True, False),
        ("--spin-us", float, 0.0, 1000.0, False, False),
        ("--cpu", int, 0, (os.cpu_count() or 1) - 1, False, False),
        ("--ao-subdevice", int, 0, 255, False, False),
        ("--enc-subdevice", int, 0, 255, False, False),
    ],
    "tune": [
        ("--budget", int, 1, 100_000, False, False),
        ("--n-train", int, 1, 4096, False, False),
        ("--n-heldout", int, 1, 4096, False, False),
        ("--train-duration", float, 0.05, 10.0, False, False),
        ("--lr", float, 0.0, 10.0, True, False),
        ("--seed", int, 0, 2**32 - 1, False, False),
    ],
    "demo": [
        ("--duration", float, 0.1, 3600.0, False, False),
        ("--budget", int, 1, 100_000, False, False),
        ("--seed", int, 0, 2**32 - 1, False, False),
    ],
    "reproduce": [("--beta", float, 0.0, 1e4, True, False)],
    "excite": [
        ("--duration", float, 0.0, 3600.0, True, False),
        ("--base-hz", float, 0.0, 5.0, True, False),
        ("--harmonics", int, 2, 12, False, False),
        ("--seed", int, 0, 2**32 - 1, False, False),
    ],
    "identify": [("--cutoff-hz", float, 0.0, 500.0, True, True)],
}
POINTS = {"export": ["--target"], "deploy": ["--start"], "excite": ["--start"]}
TRIPLES = {
    "deploy": ["--ao-channels", "--enc-channels"],
    "info": ["--mode"],
    "verify": ["--mode"],
    "tune": ["--mode"],
    "export": ["--mode"],
}
CHOICES = {"deploy": ["--board"], "export": ["--region"], "tune": ["--space", "--robust", "--method"]}
FILE_OUT = {"export", "identify"}
OPTION_COMMANDS = [
    c
    for c in ["info", "verify", "export", "deploy", "tune", "demo", "reproduce", "excite", "identify"]
    if c in app.commands
]

not_a_number = st.one_of(
    st.sampled_from(["abc", "", "1,2", "0x1g", "--", "1..5", "one"]),
    st.text(string.ascii_letters, min_size=1, max_size=6),
)


@st.composite
def bad_numeric(draw, typ, lo, hi, lo_open, hi_open) -> tuple[str, int]:
    """(text, expected exit code) for a value of a numeric option that must be refused."""
    kind = draw(
        st.sampled_from(
            ["unparseable", "low", "high", "huge"] + (["nonfinite"] if typ is float else ["fraction"])
        )
    )
    if kind == "unparseable":
        return draw(not_a_number), USAGE
    if kind == "fraction":  # "1.5" for an integer option
        return f"{draw(st.integers(0, 100))}.5", USAGE
    if kind == "nonfinite":
        return draw(st.sampled_from(["nan", "inf", "-inf", "1e999", "-nan"])), BAD
    if kind == "huge":
        digits = draw(st.integers(309, 420))
        return ("-" if draw(st.booleans()) else "") + "9" * digits, BAD
    if kind == "low":
        if typ is int:
            return str(lo - draw(st.integers(1, 10**6))), BAD
        v = draw(st.floats(max_value=lo, allow_nan=False, allow_infinity=False, exclude_max=not lo_open))
        return repr(v), BAD
    if typ is int:
        return str(hi + draw(st.integers(1, 10**6))), BAD
    v = draw(st.floats(min_value=hi, allow_nan=False, allow_infinity=False, exclude_min=not hi_open))
    return repr(v), BAD


@st.composite
def bad_options(draw, cmd: str) -> tuple[list[str], int, str]:
    """(option words, expected exit code, what) for one bad option of ``cmd``."""
    kinds = ["out"] if cmd != "info" else []  # info writes nothing
    kinds += ["numeric"] * bool(NUMERIC.get(cmd)) + ["point"] * bool(POINTS.get(cmd))
    kinds += ["triple"] * bool(TRIPLES.get(cmd)) + ["choice"] * bool(CHOICES.get(cmd)) + ["unknown"]
    kind = draw(st.sampled_from(kinds))
    if kind == "numeric":
        name, typ, lo, hi, lo_open, hi_open = draw(st.sampled_from(NUMERIC[cmd]))
        text, code = draw(bad_numeric(typ, lo, hi, lo_open, hi_open))
        return [f"{name}={text}"], code, name
    if kind == "point":
        name = draw(st.sampled_from(POINTS[cmd]))
        text = draw(
            st.one_of(
                st.sampled_from(["nan,nan", "0.3,inf", "1e999,0", "0.3", "0.3,0.1,0.2", "a,b", "", ","]),
                st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=1, max_size=3)
                .filter(lambda v: len(v) != 2 or not all(math.isfinite(x) for x in v))
                .map(lambda v: ",".join(repr(x) for x in v)),
            )
        )
        return [f"{name}={text}"], BAD, name
    if kind == "triple":
        name = draw(st.sampled_from(TRIPLES[cmd]))
        if name == "--mode":
            text = draw(
                st.sampled_from(["1,1", "2,1,1", "a,b,c", "", "0,0,0", "1,1,1,1", "9" * 400 + ",1,1"])
            )
        else:
            text = draw(
                st.sampled_from(["0,1", "0,1,256", "-1,0,1", "a,b,c", "", "0,1,2,3", "9" * 400 + ",0,1"])
            )
        return [f"{name}={text}"], BAD, name
    if kind == "choice":
        name = draw(st.sampled_from(CHOICES[cmd]))
        return [name, draw(st.sampled_from(["usb", "", "SIM", "x" * 30]))], USAGE, name
    if kind == "unknown":
        return [draw(st.sampled_from(["--bogus", "--out-dir", "--durations", "-z"])), "1"], USAGE, "unknown"
    return ["--out", "@BADOUT@"], BAD, "--out"


def _option_base(cmd: str, work: Path, artifact: Path, out: Path) -> list[str]:
    if cmd == "info":
        return ["info"]
    if cmd == "export":
        return ["export", "--region", "disc", "--out", str(out / "controller.json")]
    if cmd == "deploy":
        return ["deploy", "--artifact", str(artifact), "--duration", "0.05", "--no-plots", "--out", str(out)]
    if cmd == "reproduce":
        return ["reproduce", "--quick", "--out", str(out)]
    if cmd == "excite":
        return ["excite", "--virtual-clock", "--duration", "5", "--no-plots", "--out", str(out)]
    if cmd == "identify":
        # an existing folder: a missing one is refused while the command line is parsed (before the option
        # under test); this one is never read, every generated option being invalid
        return ["identify", "--log", str(work), "--out", str(out / "identified.toml")]
    return [cmd, "--out", str(out)]


@pytest.mark.parametrize("cmd", OPTION_COMMANDS)
@FUZZ
@given(data=st.data())
def test_bad_option_values_of_every_command(work, artifact, cmd, data):
    words, code, what = data.draw(bad_options(cmd))
    out = fresh(work)
    if what == "--out":  # an --out that cannot be written: beside a file, or in a virtual file system
        bad = data.draw(
            st.sampled_from([work / "a-file" / "sub", Path("/proc/redpar-out"), Path("/sys/redpar/out")])
        )
        words = ["--out", str(bad / "controller.json" if cmd in FILE_OUT else bad)]  # the last --out wins
    run_cli(f"{cmd} options", [*_option_base(cmd, work, artifact, out), *words], code, out)


# --------------------------------------------------------------------------- artifacts


@pytest.fixture(scope="module")
def artifact(tmp_path_factory) -> Path:
    """A valid artifact (the paper's gains, the conservative disc region)."""
    path = tmp_path_factory.mktemp("art") / "controller.json"
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        assert main(["export", "--region", "disc", "--out", str(path)]) == 0, err.getvalue()
    return path


def _set(doc: dict, dotted: str, value) -> None:
    cur = doc
    parts = dotted.split(".")
    for p in parts[:-1]:
        cur = cur[p]
    cur[parts[-1]] = value


#: Semantically unsafe or impossible values (each outside the artifact's safe envelope or schema).
UNSAFE = {
    "rig.limits.task_speed_m_s": [1e300, 1e3, 0.0, -1.0],
    "rig.limits.watchdog_s": [1e100, 10.0, 1e-5, 0.0],
    "rig.limits.closure_residual_m": [1e100, 1.0, -1e-3],
    "rig.limits.min_sin_alpha": [0.0, -0.5, 1.5],
    "rig.limits.stale_after_s": [1e100, 0.0],
    "rig.limits.max_stale_reads": [10**6, 0, -3],
    "rig.limits.torque_nm": [[1e9, 1e9, 1e9], [0.0, 0.0, 0.0], [-1.0, 2.0, 2.0]],
    "controller.gains.beta": [[1e6, 1e6], [1e9, 1e9], [-1.0, -1.0], [0.0, 40.0]],
    "controller.gains.k": [[1e9, 1e9], [-8.0, 8.0]],
    "controller.gains.lam": [[1e6, 1e6], [-7.5, 7.5]],
    "controller.target_m": [[1e3, 1e3], [10.0, 0.1], [0.3]],
    "rig.sample_period_s": [1e-9, 1.0, 0.0],
    "controller.estimator.cutoff_hz": [1e9, 0.0, 600.0],
    "rig.robot.proximal_length": [1e300, -0.2],
    "rig.robot.proximal_mass": [[-1.0, 0.1, 0.1], [True, True, True]],
    "schema_version": [SCHEMA_VERSION + 1, 0, "1"],  # a version from the future, none, not a number
}


@FUZZ
@given(
    edits=st.lists(
        st.sampled_from(sorted(UNSAFE)).flatmap(lambda k: st.tuples(st.just(k), st.sampled_from(UNSAFE[k]))),
        min_size=1,
        max_size=3,
        unique_by=lambda kv: kv[0],
    )
)
def test_rehashed_unsafe_artifacts_are_refused(work, artifact, edits):
    doc = json.loads(artifact.read_text())
    for key, value in edits:
        _set(doc, key, value)
    doc["content_hash"]["value"] = content_hash(doc)  # well hashed: only the semantics are wrong
    path = fresh(work, "art")
    path.write_text(json.dumps(doc))
    out = fresh(work)
    text = run_cli(
        "deploy --artifact (re-hashed, unsafe)",
        ["deploy", "--artifact", str(path), "--duration", "0.05", "--no-plots", "--out", str(out)],
        ARTIFACT,
        out,
    )
    assert "content hash mismatch" not in text  # it reached the semantic checks


@FUZZ
@given(data=st.data())
def test_json_mutations_of_a_valid_artifact(work, artifact, data):
    good = json.loads(artifact.read_text())
    doc = json.loads(json.dumps(good))
    key = data.draw(st.sampled_from(sorted(good)))
    value = data.draw(st.one_of(scalars, st.none(), st.lists(scalars, max_size=3)))
    doc[key] = value
    assume(doc != good)
    path = fresh(work, "art")
    path.write_text(json.dumps(doc))
    out = fresh(work)
    run_cli(
        "deploy --artifact (mutated)",
        ["deploy", "--artifact", str(path), "--duration", "0.05", "--no-plots", "--out", str(out)],
        ARTIFACT,
        out,
    )


BROKEN_JSON = [
    "{",
    "[]",
    '{"schema_version": 999}',
    "null",
    '{"gains": {}}',
    "",
    "\x00\x01",
    "1e999",
    "[" * 200_000 + "]" * 200_000,
    '{"a": ' * 100_000 + "1" + "}" * 100_000,
    "9" * 5000,
]


@pytest.mark.parametrize("text", BROKEN_JSON, ids=lambda t: f"{t[:12]!r}({len(t)})")
def test_broken_artifact_files(work, text):
    path = fresh(work, "art")
    path.write_text(text)
    out = fresh(work)
    run_cli(
        "deploy --artifact (broken JSON)",
        ["deploy", "--artifact", str(path), "--duration", "0.05", "--out", str(out)],
        ARTIFACT,
        out,
    )


gains_values = st.one_of(
    never_numbers,
    st.lists(st.floats(max_value=0.0), min_size=2, max_size=2),
    st.lists(st.floats(min_value=1.0, max_value=10.0), min_size=3, max_size=3),
)


@st.composite
def bad_gains_texts(draw) -> str:
    kind = draw(st.sampled_from(["text", "shape", "value"]))
    if kind == "text":
        return draw(st.sampled_from(BROKEN_JSON + ["[1, 2]", '"gains"', '{"gains": 5}']))
    g = {"lam": [7.5, 7.5], "k": [8.0, 8.0], "beta": [40.0, 40.0]}
    name = draw(st.sampled_from(sorted(g)))
    if kind == "shape":
        del g[name]
    else:
        g[name] = draw(gains_values)
    return json.dumps({"gains": g})


@FUZZ
@given(text=bad_gains_texts())
@example(text="[" * 200_000 + "]" * 200_000)  # nested 200 000 deep
def test_bad_gains_files(work, text):
    path = fresh(work, "gains")
    path.write_text(text)
    out = fresh(work)
    run_cli(
        "export --gains (bad file)",
        ["export", "--region", "disc", "--gains", str(path), "--out", str(out / "c.json")],
        BAD,
        out,
    )


# --------------------------------------------------------------------------- the count


def test_generated_case_count():
    """The module's generated CLI cases (printed in the terminal summary): at least 300 in CI."""
    total = sum(CASES.values())
    profile = settings().max_examples
    if len(CASES) < 10:
        pytest.skip(f"only part of the module ran ({total} cases)")
    assert total >= 10 * profile, CASES
    if profile >= 30:
        assert total >= 300, CASES
