"""The persistent XLA compilation cache of the ``redpar`` command (:mod:`redpar._cache`): where it is, how
it is switched, that two processes can share it, that its keys follow the program and the XLA flags, and
that a second command loads every program instead of compiling it.

Processes that must start JAX afresh run as subprocesses (this one's cache is the session's,
tests/conftest.py); each counts JAX's own cache events (``jax.monitoring``) rather than timing anything.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import jax
import pytest

from redpar import _cache
from redpar.errors import InvalidInputError

# --------------------------------------------------------------------------- where


def test_resolve_takes_the_option_then_the_variables_then_the_default(tmp_path):
    env = {"HOME": str(tmp_path / "home")}
    assert _cache.resolve(env=env) == _cache.CompileCache(tmp_path / "home" / ".cache" / "redpar" / "jax",
                                                          "default")
    env["XDG_CACHE_HOME"] = str(tmp_path / "xdg")
    assert _cache.resolve(env=env).folder == tmp_path / "xdg" / "redpar" / "jax"
    env["XDG_CACHE_HOME"] = "relative/xdg"  # ignored, as the XDG specification says
    assert _cache.resolve(env=env).folder == tmp_path / "home" / ".cache" / "redpar" / "jax"
    env["JAX_COMPILATION_CACHE_DIR"] = str(tmp_path / "jaxdir")
    assert _cache.resolve(env=env) == _cache.CompileCache(tmp_path / "jaxdir", "JAX_COMPILATION_CACHE_DIR")
    env[_cache.ENV_VAR] = str(tmp_path / "mine")
    assert _cache.resolve(env=env) == _cache.CompileCache(tmp_path / "mine", _cache.ENV_VAR)
    for off in ("0", "off", "OFF", "false", "no", "none"):
        assert _cache.resolve(env={**env, _cache.ENV_VAR: off}) == _cache.CompileCache(None, _cache.ENV_VAR)
    opt = _cache.CompileCache(tmp_path / "opt", "--compile-cache")
    assert _cache.resolve(tmp_path / "opt", env=env) == opt
    assert _cache.resolve(tmp_path / "opt", disable=True, env=env).folder is None
    assert not any(tmp_path.iterdir())  # resolving creates nothing


def test_no_home_folder_means_no_default_cache(monkeypatch):
    def no_home() -> Path:
        raise RuntimeError("Could not determine home directory.")

    monkeypatch.setattr(Path, "home", staticmethod(no_home))
    assert _cache.resolve(env={}) == _cache.CompileCache(None, "default")


def test_a_relative_folder_is_made_absolute(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert _cache.resolve("rel", env={}).folder == tmp_path / "rel"


@pytest.mark.parametrize("source", ["option", _cache.ENV_VAR])
def test_a_folder_that_cannot_be_written_is_refused_naming_its_source(tmp_path, source):
    (tmp_path / "file").write_text("x")
    bad = tmp_path / "file" / "cache"
    named = "--compile-cache" if source == "option" else source
    with pytest.raises(InvalidInputError, match=re.escape(f"cannot write to {named} {bad}")):
        if source == "option":
            _cache.resolve(bad, env={})
        else:
            _cache.resolve(env={source: str(bad)})


def test_the_tests_share_the_session_folder():
    # tests/conftest.py: this process and every subprocess (the variable is inherited) use one folder
    chosen = _cache.resolve()
    if chosen.folder is None:
        pytest.skip(f"the compilation cache is off ({chosen.source})")
    assert jax.config.jax_compilation_cache_dir == str(chosen.folder)
    assert jax.config.jax_persistent_cache_min_compile_time_secs == _cache.MIN_COMPILE_TIME_S
    # no size limit (no lock, no folder scan on each write): the writes are atomic instead
    from jax._src.lru_cache import LRUCache

    assert jax.config.jax_compilation_cache_max_size == -1 and LRUCache.put.redpar_atomic


def test_an_entry_appears_whole_or_not_at_all(tmp_path, monkeypatch):
    # JAX's file cache as redpar runs it: the entry is written beside its name and renamed into place
    from jax._src.lru_cache import LRUCache

    cache = LRUCache(str(tmp_path), max_size=-1)
    value = bytes(range(256)) * 1000
    renames = []
    real_replace = os.replace

    def spy(src, dst):
        renames.append((Path(dst).name, Path(dst).exists(), Path(src).read_bytes() == value))
        real_replace(src, dst)

    monkeypatch.setattr(os, "replace", spy)
    cache.put("k1", value)
    cache.put("k1", b"other")  # an entry is never replaced (as JAX)
    assert renames == [("k1-cache", False, True)]  # the name appeared once, whole
    assert cache.get("k1") == value
    assert sorted(p.name for p in tmp_path.iterdir()) == ["k1-cache"]  # no temporary file left


# --------------------------------------------------------------------------- switching, in one process

_COUNT = """
import jax
events = {"hits": 0, "misses": 0}
def _listen(name, **kw):
    if name == "/jax/compilation_cache/cache_hits":
        events["hits"] += 1
    elif name == "/jax/compilation_cache/cache_misses":
        events["misses"] += 1
jax.monitoring.register_event_listener(_listen)
"""


def _python(code: str, *args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code), *args], capture_output=True,
                          text=True, timeout=300, env={**os.environ, **(env or {})})


def test_the_command_sets_the_cache_when_jax_starts_and_can_switch_it(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    proc = _python("""
        import io, contextlib, json, sys
        from pathlib import Path
        import click
        from redpar.cli import app, main, run
        a, b = Path(sys.argv[1]), Path(sys.argv[2])
        def quiet(args):
            with contextlib.redirect_stdout(io.StringIO()):
                assert run(args) == 0
        def entries(d):
            return len(list(d.glob("*-cache"))) if d.exists() else 0
        quiet(["--compile-cache", str(a), "info", "--help"])
        out = {"jax_before": "jax" in sys.modules, "a_before": a.exists()}
        import jax
        import numpy as np
        out["dir"] = jax.config.jax_compilation_cache_dir
        x = np.ones(3)  # a NumPy input: each jit below is the one program compiled
        jax.jit(lambda x: x * 2.0 + 1.0)(x).block_until_ready()
        out["a_after_one"] = entries(a)
        quiet(["--no-compile-cache", "info", "--help"])
        jax.jit(lambda x: x * 3.0 - 1.0)(x).block_until_ready()
        out["a_after_off"] = entries(a)
        quiet(["--compile-cache", str(b), "info", "--help"])
        jax.jit(lambda x: x * 5.0 - 2.0)(x).block_until_ready()
        out["a_end"], out["b_end"] = entries(a), entries(b)
        # a command run inside another (the demo's stages, through main) keeps the outer one's cache
        @click.command("outer")
        def outer():
            main(["info", "--help"])
            out["nested"] = jax.config.jax_compilation_cache_dir
        app.add_command(outer)
        quiet(["--compile-cache", str(a), "outer"])
        print(json.dumps(out))
        """, str(a), str(b))
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    # nothing is imported or created until JAX starts; then the folder is JAX's, and each switch holds
    assert out == {"jax_before": False, "a_before": False, "dir": str(a), "a_after_one": 1, "a_after_off": 1,
                   "a_end": 1, "b_end": 1, "nested": str(a)}, out


# --------------------------------------------------------------------------- two processes, keys

#: A child that compiles N distinct programs (a small loop each, so that every write takes a moment),
#: after a start signal shared with a sibling, and prints its results and cache events.
_COMPILE_N = _COUNT + """
import json, os, sys, time
from pathlib import Path
import jax.numpy as jnp
import numpy as np
from redpar import _cache
_cache.configure(_cache.resolve(sys.argv[1]))
go = Path(sys.argv[2])
Path(sys.argv[3]).touch()          # ready
while not go.exists():             # both start compiling at once
    time.sleep(0.001)
results = []
for k in range(int(sys.argv[4])):
    def f(x, k=k):
        def body(i, c):
            return jnp.sin(c) * (1.0 + k) + jnp.cos(c * i)
        return jax.lax.fori_loop(0, 8, body, x).sum()
    results.append(float(jax.jit(f)(np.linspace(0.0, 1.0, 64))))  # a NumPy input: no other program
print(json.dumps({"results": results, **events}))
"""


def _start_pair(folder: Path, tmp: Path, n: int, tag: str, env=None) -> list[subprocess.Popen]:
    go = tmp / f"go-{tag}"
    procs, ready = [], []
    for i in range(2):
        ready.append(tmp / f"ready-{tag}-{i}")
        procs.append(subprocess.Popen(
            [sys.executable, "-c", _COMPILE_N, str(folder), str(go), str(ready[-1]), str(n)],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env={**os.environ, **(env or {})}))
    deadline = time.monotonic() + 240
    while not all(r.exists() for r in ready):
        assert time.monotonic() < deadline and all(p.poll() is None for p in procs), "a child did not start"
        time.sleep(0.01)
    go.touch()
    return procs


def _finish(proc: subprocess.Popen) -> dict:
    out, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err
    assert err == "", err  # no "Error reading/writing persistent compilation cache entry" warning
    return json.loads(out)


def test_two_processes_compiling_the_same_programs_into_one_folder(tmp_path):
    folder, n = tmp_path / "shared", 8
    first = [_finish(p) for p in _start_pair(folder, tmp_path, n, "a")]
    assert first[0]["results"] == first[1]["results"]
    # every program was written (once: JAX skips a key already there) and every entry reads back whole
    entries = sorted(folder.glob("*-cache"))
    assert len(entries) == n and not list(folder.glob(".*.tmp"))
    from jax._src import compilation_cache as cc

    for e in entries:
        cc.decompress_executable(e.read_bytes())  # raises on a torn or interleaved write
    # a third process loads all of them: n hits, no miss, the same values
    third = json.loads(_python(_COMPILE_N, str(folder), str(tmp_path / "go-a"), str(tmp_path / "r3"),
                               str(n)).stdout)
    assert (third["hits"], third["misses"]) == (n, 0)
    assert third["results"] == first[0]["results"]


def test_keys_follow_the_program_and_the_xla_flags(tmp_path):
    folder = tmp_path / "keys"
    code = _COUNT + textwrap.dedent("""
        import json, sys
        import numpy as np
        from redpar import _cache
        _cache.configure(_cache.resolve(sys.argv[1]))
        scales = [float(s) for s in sys.argv[2].split(",")]
        values = [float(jax.jit(lambda x, s=s: (x * s).sum())(np.arange(4.0))) for s in scales]
        print(json.dumps({"values": values, **events}))
        """)

    def run(scales: str, xla_flags: str) -> dict:
        proc = _python(code, str(folder), scales, env={"XLA_FLAGS": xla_flags})
        assert proc.returncode == 0, proc.stderr
        return json.loads(proc.stdout)

    cold = run("2.0,3.0", "")
    assert (cold["misses"], cold["values"]) == (2, [12.0, 18.0])  # two programs (a constant differs)
    again = run("2.0", "")
    assert (again["misses"], again["hits"], again["values"]) == (0, 1, [12.0])
    flagged = run("2.0", "--xla_backend_extra_options=xla_cpu_use_multi_output_fusion")
    assert (flagged["misses"], flagged["values"]) == (1, [12.0])  # other XLA flags: a new key


# --------------------------------------------------------------------------- the command, twice


def test_a_second_command_loads_every_program(tmp_path):
    folder = tmp_path / "cli"
    env = {**os.environ, _cache.ENV_VAR: str(folder), "JAX_LOG_COMPILES": "1"}

    def info() -> tuple[str, int, int]:
        proc = subprocess.run([sys.executable, "-m", "redpar", "info", "--json"], capture_output=True,
                              text=True, timeout=300, env=env)
        assert proc.returncode == 0, proc.stderr[-2000:]
        programs = len(re.findall(r"Finished XLA compilation of", proc.stderr))
        hits = len(re.findall(r"Persistent compilation cache hit for", proc.stderr))
        return proc.stdout, programs, hits

    out1, programs1, _ = info()
    assert programs1 > 0 and len(list(folder.glob("*-cache"))) > 0
    out2, programs2, hits2 = info()
    assert (programs2, hits2) == (programs1, programs1)  # every executable came from the folder
    assert json.loads(out2) == json.loads(out1)
