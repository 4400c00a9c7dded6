"""The instant command line: ``--help`` and every error in the arguments, paths and parameter files come
back without importing JAX (or NumPy, for ``--help``); the rule every command module follows.

The checks run in fresh interpreters (this test process has imported JAX already): one runs every case
in-process through :func:`redpar.cli.run` and reports, case by case, the heavy modules that appeared; the
real console script is run under ``python -X importtime`` for a few cases, whose import log must not name
JAX.  The wall times are the benchmark's (``benchmarks/bench_cli.py``), not asserted here.
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import click
import pytest

from redpar.cli import _COMMAND_MODULES, app

#: Libraries that cost much to import; none may come with ``redpar.cli`` or a command module.
HEAVY = ("jax", "jaxlib", "numpy", "scipy", "matplotlib", "cvxpy", "control", "optax", "jsonschema")
#: Allowed once a parameter file or a point is checked (the TOML validation and the workspace use NumPy).
CHECKS_MAY_IMPORT = {"numpy"}


def _python(code: str, *args: str, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code), *args], capture_output=True,
                          text=True, timeout=timeout)


def _all_commands(group: click.Group, prefix: tuple[str, ...] = ()) -> list[tuple[str, ...]]:
    """Every command path of the ``redpar`` group (subgroups included)."""
    paths = []
    for name, cmd in sorted(group.commands.items()):
        paths.append((*prefix, name))
        if isinstance(cmd, click.Group):
            paths += _all_commands(cmd, (*prefix, name))
    return paths


# --------------------------------------------------------------------------- import time


def _heavy_imports(modules: list[str], path: Path | None = None) -> dict[str, list[str]]:
    """{module: the heavy libraries that first appeared when it was imported}, importing ``modules`` one
    after the other in a fresh interpreter (``path`` first on ``sys.path``)."""
    proc = _python("""
        import importlib, json, sys
        if sys.argv[1]:
            sys.path.insert(0, sys.argv[1])
        heavy, found, seen = json.loads(sys.argv[2]), {}, set()
        for name in json.loads(sys.argv[3]):
            importlib.import_module(name)
            new = sorted(m for m in heavy if m in sys.modules and m not in seen)
            if new:
                found[name] = new
                seen.update(new)
        print(json.dumps(found))
        """, str(path or ""), json.dumps(HEAVY), json.dumps(modules))
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout)


def test_importing_the_cli_and_each_command_module_imports_nothing_heavy():
    """The rule for every module of ``_COMMAND_MODULES`` (a later addition included)."""
    assert _heavy_imports(["redpar", "redpar.cli", *_COMMAND_MODULES]) == {}


def test_the_rule_sees_a_module_that_breaks_it(tmp_path):
    # the same check on a throw-away command module that imports NumPy at its top: it is named
    (tmp_path / "heavy_cmd.py").write_text("import numpy\n\n\ndef register(group):\n    pass\n")
    assert _heavy_imports(["redpar.cli", "heavy_cmd"], tmp_path) == {"heavy_cmd": ["numpy"]}


# ----------------------------------------------------------------------- help and input errors, in-process


def _error_cases(tmp: Path) -> list[tuple[list[str], int, str]]:
    """(arguments, exit code, a piece of the one stderr line) of input errors found before any work."""
    bad_keys = tmp / "bad_keys.toml"
    bad_keys.write_text("[robot]\nproximal_mas = 0.1\n[smc]\nlamda = 7.5\nbeta = 40\n")
    negative = tmp / "negative.toml"
    negative.write_text("[robot]\nproximal_mass = -1.0\n")
    huge = tmp / "huge.toml"
    huge.write_text("[robot]\nproximal_length = 1e308\ndistal_length = 1e308\n")
    a_file = tmp / "a-file.json"
    a_file.write_text("{}")
    missing = str(tmp / "no-such-file")
    mm = "did you mean 0.3,0.1 m?"
    return [
        (["deploy", "--artifact", missing, "--out", str(tmp / "d")], 3, "--artifact"),
        (["deploy", "--artifact", str(tmp), "--out", str(tmp / "d")], 3, "it is a directory"),
        (["deploy", "--artifact", str(a_file), "--duration", "nan"], 3, "--duration"),
        (["deploy", "--artifact", str(a_file), "--start", "300,100", "--out", str(tmp / "d")], 3, mm),
        (["deploy", "--artifact", str(a_file), "--params", missing], 3, "no such parameter file"),
        (["export", "--target", "300,100", "--out", str(tmp / "c.json")], 3, mm),
        (["export", "--target", "5,5", "--out", str(tmp / "c.json")], 3, "outside the robot's workspace"),
        (["export", "--gains", missing, "--out", str(tmp / "c.json")], 3, "no such gains file"),
        (["export", "--velocity-cutoff-hz", "600", "--out", str(tmp / "c.json")], 3, "Nyquist"),
        (["gains", "--tuned", missing, "--target", "0.3,0.1"], 3, "no such tuned-gains file"),
        (["gains", "--tuned", str(a_file), "--target", "300,100"], 3, mm),
        (["excite", "--start", "300,100", "--out", str(tmp / "e")], 3, mm),
        (["excite", "--plant-params", missing, "--out", str(tmp / "e")], 3, "no such parameter file"),
        (["identify", "--log", missing, "--out", str(tmp / "i.toml")], 3, "no such log directory"),
        (["identify", "--csv", missing, "--out", str(tmp / "i.toml")], 3, "no such CSV file"),
        (["identify", "--log", str(a_file), "--out", str(tmp / "i.toml")], 3, "not a directory"),
        (["identify", "--csv", str(a_file), "--validate", missing, "--out", str(tmp / "i.toml")], 3,
         "--validate"),
        (["identify", "--csv", str(a_file), "--truth", missing, "--out", str(tmp / "i.toml")], 3, "--truth"),
        (["verify", "--params", str(bad_keys), "--out", str(tmp / "v")], 3, "did you mean 'proximal_mass'?"),
        (["verify", "--params", str(bad_keys), "--out", str(tmp / "v")], 3, "did you mean 'lam'?"),
        (["tune", "--params", str(negative), "--out", str(tmp / "t")], 3, "proximal_mass must be > 0"),
        (["info", "--params", str(huge)], 3, "would overflow float64"),
        (["tune", "--budget", "0", "--out", str(tmp / "t")], 3, "--budget"),
        (["tune", "--train-duration", "inf", "--out", str(tmp / "t")], 3, "--train-duration"),
        (["reproduce", "--beta", "0", "--out", str(tmp / "r")], 3, "--beta"),
        (["demo", "--duration", "nan", "--out", str(tmp / "m")], 3, "--duration"),
        (["info", "--mode", "1,2,3"], 3, "--mode"),
        (["verify", "--out", str(a_file / "sub")], 3, "it is inside"),
        (["--compile-cache", "/proc/redpar-cache", "info"], 3, "--compile-cache"),
        (["tune", "--bogus"], 2, "No such option"),
    ]


_IN_PROCESS = """
    import contextlib, io, json, sys
    from redpar.cli import run
    cases = json.loads(sys.argv[1])
    heavy = set(json.loads(sys.argv[2]))
    allowed = set(json.loads(sys.argv[3]))
    results = []
    for args, _code, _msg, is_help in cases:
        err, out = io.StringIO(), io.StringIO()
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
            code = run(args)
        loaded = sorted(m for m in heavy if m in sys.modules)
        results.append([code, err.getvalue(), out.getvalue()[:200], loaded])
        if set(loaded) - (set() if is_help else allowed):
            break  # what came later would be blamed on this case
    print(json.dumps(results))
"""


def test_help_of_every_command_imports_nothing_heavy():
    cases = [[["--help"], 0, "", True]] + [[[*path, "--help"], 0, "", True] for path in _all_commands(app)]
    proc = _python(_IN_PROCESS, json.dumps(cases), json.dumps(HEAVY), json.dumps([]))
    assert proc.returncode == 0, proc.stderr
    results = json.loads(proc.stdout)
    assert len(results) == len(cases), f"stopped at {cases[len(results) - 1][0]}: {results[-1][3]}"
    for (args, *_), (code, err, out, loaded) in zip(cases, results, strict=True):
        assert (code, err, loaded) == (0, "", []), args
        assert "Usage: redpar" in out, args


def test_input_errors_come_back_without_jax(tmp_path):
    cases = [[args, code, msg, False] for args, code, msg in _error_cases(tmp_path)]
    proc = _python(_IN_PROCESS, json.dumps(cases), json.dumps(HEAVY), json.dumps(sorted(CHECKS_MAY_IMPORT)))
    assert proc.returncode == 0, proc.stderr
    results = json.loads(proc.stdout)
    assert len(results) == len(cases), f"stopped at {cases[len(results) - 1][0]}: {results[-1][3]}"
    for (args, code, msg, _), (got, err, _out, loaded) in zip(cases, results, strict=True):
        assert got == code, (args, err)
        lines = err.splitlines()
        assert len(lines) == 1 and lines[0].startswith("redpar: ") and msg in lines[0], (args, lines)
        assert set(loaded) <= CHECKS_MAY_IMPORT, (args, loaded)
    # nothing was created where the outputs would have gone
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a-file.json", "bad_keys.toml", "huge.toml",
                                                          "negative.toml"]


def test_every_unknown_key_is_named_with_its_nearest_in_one_line(tmp_path, capsys):
    from redpar.cli import main

    f = tmp_path / "p.toml"
    f.write_text("[robots]\n[robot]\nproximal_mas = 0.1\ndistal_lenght = 0.2\nzzz = 1\n[smc]\nlamda = 7.5\n")
    assert main(["info", "--params", str(f)]) == 3
    err = capsys.readouterr().err
    assert err.count("\n") == 1, err
    for piece in ("unknown table 'robots' (did you mean 'robot'?)",
                  "'proximal_mas' (did you mean 'proximal_mass'?)",
                  "'distal_lenght' (did you mean 'distal_length'?)",
                  "'zzz' (allowed: actuator_inertia,",  # no near key: the valid ones are listed
                  "[smc]: unknown key 'lamda' (did you mean 'lam'?)"):
        assert piece in err, (piece, err)


def test_a_present_but_bad_artifact_is_still_exit_4(tmp_path, capsys):
    # a missing artifact is an input path (3); one that is there but not an artifact is the artifact's (4)
    from redpar.cli import main

    bad = tmp_path / "c.json"
    bad.write_text('{"not": "an artifact"}')
    assert main(["deploy", "--artifact", str(bad), "--out", str(tmp_path / "run")]) == 4
    assert main(["deploy", "--artifact", str(tmp_path / "c.jsn"), "--out", str(tmp_path / "run")]) == 3
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 2, err
    assert err[1] == f"redpar: error: --artifact {tmp_path / 'c.jsn'}: no such artifact file"
    assert not (tmp_path / "run").exists()


# --------------------------------------------------------------------------- the console script


MISSING_ARTIFACT = "redpar: error: --artifact /no/such/c.json: no such artifact file"


@pytest.mark.parametrize(("args", "code", "stderr"), [
    (["--help"], 0, []),
    (["deploy", "--help"], 0, []),
    (["deploy", "--artifact", "/no/such/c.json"], 3, [MISSING_ARTIFACT]),
])
def test_console_script_imports_no_jax(args, code, stderr):
    proc = subprocess.run([sys.executable, "-X", "importtime", "-m", "redpar", *args], capture_output=True,
                          text=True, timeout=120)
    lines = proc.stderr.splitlines()
    imported = {line.split("|")[-1].strip() for line in lines if line.startswith("import time:")}
    assert "redpar.cli" in imported, "no import log"
    assert not {m for m in imported if m.split(".")[0] in ("jax", "jaxlib", "numpy")}, sorted(imported)
    assert proc.returncode == code
    assert [line for line in lines if not line.startswith("import time:")] == stderr


# --------------------------------------------------------------------------- parameter files without JAX


def test_params_read_and_check_without_jax_and_become_pytrees_when_jax_comes(tmp_path):
    f = tmp_path / "p.toml"
    f.write_text("[robot]\nend_effector_mass = 0.5\n[smc]\nbeta = 30\n")
    proc = _python("""
        import json, sys
        from redpar.params import load_toml
        p = load_toml(sys.argv[1])
        before = "jax" in sys.modules
        import jax, jax.numpy as jnp
        doubled = jax.tree_util.tree_map(lambda x: 2 * x, p["smc"])
        total = jax.jit(lambda r: r.end_effector_mass + r.proximal_mass.sum())(p["robot"])
        print(json.dumps([before, len(jax.tree_util.tree_leaves(p["robot"])), type(doubled).__name__,
                          doubled.beta.tolist(), float(total), str(jnp.asarray(0.1).dtype)]))
        """, str(f))
    assert proc.returncode == 0, proc.stderr
    before, n, typ, beta, total, dtype = json.loads(proc.stdout)
    assert (before, n, typ, beta, dtype) == (False, 13, "SMCGains", [60.0, 60.0], "float64")
    # a jit over the PyTree; float64 (a float32 sum would be off by ~1e-8): rounding of four terms only
    assert total == pytest.approx(0.5 + 3 * 104.65e-3, rel=0, abs=1e-15)
