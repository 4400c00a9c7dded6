"""The ``redpar`` command's persistent XLA compilation cache: each program compiled once per machine.

JAX's own persistent cache (``jax_compilation_cache_dir``) keeps every compiled XLA executable in a
folder, so that a second ``redpar tune`` or ``redpar verify`` with the same shapes loads its programs
instead of compiling them again.  This module chooses the folder and sets JAX's options; it imports
neither JAX nor NumPy (the command sets the cache up before JAX starts, and ``--help`` stays instant).

Where (:func:`resolve`, first that applies):

1. ``redpar --no-compile-cache``: off; ``redpar --compile-cache DIR``: ``DIR``;
2. the environment variable ``REDPAR_COMPILATION_CACHE`` (:data:`ENV_VAR`): a folder, or one of
   ``0``, ``off``, ``false``, ``no``, ``none`` for off;
3. JAX's own ``JAX_COMPILATION_CACHE_DIR``, when set;
4. the default, :func:`default_folder`: ``$XDG_CACHE_HOME/redpar/jax``, else ``~/.cache/redpar/jax``.

A folder named by the option or an environment variable must be writable (else exit 3, naming it);
when the default folder cannot be created the cache is simply off.

Keys: JAX names each entry by a SHA-256 over the program's StableHLO, the jaxlib version, the backend
and its version, the ``XLA_FLAGS`` in effect (all but the dump flags and the host device count, which
the device assignment in the compile options covers), the compile options and the devices
(``jax/_src/cache_key.py``).  A change of redpar's code, of an option that changes a program
(shapes, dtypes, ``CompileOptions``), of XLA's flags or of the JAX installation therefore gives a new
key, never a stale program; the folder itself needs no version in its name.

Concurrency: JAX writes an entry with a plain ``write_bytes`` into its final name (no temporary file,
no lock) unless the folder has a size limit (``jax_compilation_cache_max_size``).  Two processes
compiling the same program at once could then interleave two writes of different bytes (each entry
starts with its own compile time) into one torn file, which every later run fails to read (a warning
and a recompilation, for good: JAX never overwrites an entry).  With a size limit JAX locks the folder
(:mod:`filelock`) around every read and write, but then lists the whole folder and reads every
entry's access time on each write: with a few thousand entries (the test suite's) a write costs tens of
milliseconds.  So redpar keeps JAX's folder, names and reads, and makes the write atomic instead
(:func:`_install_atomic_put`): the entry is written to a temporary file in the folder and renamed into
place (``os.replace``, atomic on a local file system), so a reader sees no entry or a whole one, and of
two writers one wins, whole.  Where JAX's cache class is not the one this was written against (another
JAX version), redpar falls back to JAX's locked mode with a size limit (:data:`MAX_BYTES`).  Without a
limit the folder grows with each new program (a few kilobytes each); delete it to start afresh.

What is cached: every program, whatever its compile time or size
(:data:`MIN_COMPILE_TIME_S`, :data:`MIN_ENTRY_BYTES`): a run compiles hundreds of small programs
whose compile times add up.  A JAX option set in the environment (``JAX_PERSISTENT_CACHE_*``,
``JAX_COMPILATION_CACHE_MAX_SIZE``) wins over redpar's value.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from ._pytree import after_jax_import

__all__ = [
    "ENV_VAR",
    "MAX_BYTES",
    "MIN_COMPILE_TIME_S",
    "MIN_ENTRY_BYTES",
    "CompileCache",
    "configure",
    "default_folder",
    "resolve",
]

#: The environment variable that moves (a folder) or disables (``0``, ``off``, …) the cache.
ENV_VAR = "REDPAR_COMPILATION_CACHE"
#: Values of :data:`ENV_VAR` that turn the cache off.
OFF_VALUES: frozenset[str] = frozenset({"0", "off", "false", "no", "none"})
#: Size limit of the folder [bytes] in the fallback to JAX's locked mode (JAX then evicts the least
#: recently used entries beyond it; see the module docstring).
MAX_BYTES = 4 * 2**30
#: Entries are written whatever their compile time [s] …
MIN_COMPILE_TIME_S = 0.0
#: … and whatever their size [bytes].
MIN_ENTRY_BYTES = 0

#: JAX option -> redpar's value, each set unless its JAX_... environment variable is set.
_JAX_OPTIONS: dict[str, object] = {
    "jax_persistent_cache_min_compile_time_secs": MIN_COMPILE_TIME_S,
    "jax_persistent_cache_min_entry_size_bytes": MIN_ENTRY_BYTES,
    "jax_compilation_cache_max_size": -1,  # no limit: the atomic writes need no lock (module docstring)
}


@dataclasses.dataclass(frozen=True)
class CompileCache:
    """Where the command's compiled programs go: ``folder`` (absolute), or ``None`` for no cache;
    ``source`` says which setting chose it (``--compile-cache``, ``--no-compile-cache``,
    :data:`ENV_VAR`, ``JAX_COMPILATION_CACHE_DIR`` or ``default``)."""

    folder: Path | None
    source: str


def default_folder(env: Mapping[str, str] | None = None) -> Path:
    """``$XDG_CACHE_HOME/redpar/jax`` (an absolute ``XDG_CACHE_HOME`` only, as the XDG base
    directory specification says), else ``~/.cache/redpar/jax``."""
    env = os.environ if env is None else env
    xdg = env.get("XDG_CACHE_HOME", "")
    base = Path(xdg) if xdg and os.path.isabs(xdg) else Path(env.get("HOME") or Path.home()) / ".cache"
    return base / "redpar" / "jax"


def resolve(folder: Path | str | None = None, disable: bool = False,
            env: Mapping[str, str] | None = None) -> CompileCache:
    """The cache the options and the environment ask for (the order is in the module docstring).

    A folder named explicitly (the option or an environment variable) is checked as an output
    folder (:func:`redpar._cli_common.check_output_dir`: creatable and writable, nothing created):
    :class:`~redpar.errors.InvalidInputError` (exit 3) naming where it came from."""
    env = os.environ if env is None else env
    if disable:
        return CompileCache(None, "--no-compile-cache")
    if folder is not None:
        return _explicit(Path(folder), "--compile-cache")
    value = env.get(ENV_VAR, "").strip()
    if value:
        if value.lower() in OFF_VALUES:
            return CompileCache(None, ENV_VAR)
        return _explicit(Path(value), ENV_VAR)
    jax_dir = env.get("JAX_COMPILATION_CACHE_DIR", "").strip()
    if jax_dir:
        return _explicit(Path(jax_dir), "JAX_COMPILATION_CACHE_DIR")
    try:
        return CompileCache(Path(os.path.abspath(default_folder(env))), "default")
    except RuntimeError:  # no home folder to be found (Path.home()): no default cache
        return CompileCache(None, "default")


def _explicit(folder: Path, source: str) -> CompileCache:
    from ._cli_common import check_output_dir

    check_output_dir(folder, option=source)
    return CompileCache(Path(os.path.abspath(folder)), source)


def configure(cache: CompileCache) -> None:
    """Set JAX's persistent cache to ``cache``: now when JAX is imported, else when it is
    (:func:`redpar._pytree.after_jax_import`) — so this call itself never imports JAX.  In one
    process, a later call with another folder takes over from the next compilation on."""
    after_jax_import(lambda: _apply(cache))


def _apply(cache: CompileCache) -> None:
    import jax
    from jax.experimental.compilation_cache import compilation_cache as cc

    folder = cache.folder
    if folder is not None:
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError:
            folder = None  # the default folder cannot be made (an explicit one was checked): no cache
    enabled = folder is not None
    want = {"jax_enable_compilation_cache": enabled,
            "jax_compilation_cache_dir": str(folder) if enabled else None}
    if enabled:
        want |= {k: v for k, v in _JAX_OPTIONS.items() if k.upper() not in os.environ}
        if not _install_atomic_put() and "JAX_COMPILATION_CACHE_MAX_SIZE" not in os.environ:
            want["jax_compilation_cache_max_size"] = MAX_BYTES  # JAX's own lock instead
    changed = False
    for name, value in want.items():
        if getattr(jax.config, name) != value:
            jax.config.update(name, value)
            changed = True
    if changed:
        cc.reset_cache()  # JAX opens its cache once, at the first compilation after this


def _install_atomic_put() -> bool:
    """Make JAX's file cache write each entry atomically (a temporary file in the folder, then
    ``os.replace``) when it runs without a size limit; returns whether that is in effect.  Only JAX's
    ``LRUCache`` as this was written against is changed (its attributes are checked first); its reads,
    its names and its locked mode with a size limit stay JAX's."""
    try:
        from jax._src import lru_cache
    except ImportError:
        return False
    cls = getattr(lru_cache, "LRUCache", None)
    suffix = getattr(lru_cache, "_CACHE_SUFFIX", None)
    local = getattr(lru_cache, "_is_local_filesystem", None)
    put = getattr(cls, "put", None)
    if getattr(put, "redpar_atomic", False):
        return True
    if cls is None or not isinstance(suffix, str) or local is None or put is None:
        return False
    jax_put = put

    def atomic_put(self: Any, key: str, value: bytes) -> None:
        if getattr(self, "eviction_enabled", True) or not local(str(self.path)):
            return jax_put(self, key, value)  # JAX's locked mode, or a remote folder: JAX's own write
        if not key:
            raise ValueError("key cannot be empty")
        final = Path(str(self.path)) / f"{key}{suffix}"
        if final.exists():
            return None  # as JAX: an entry is never replaced
        fd, tmp = tempfile.mkstemp(prefix=f".{key[:60]}.", suffix=".tmp", dir=final.parent)
        try:
            with os.fdopen(fd, "wb") as f:
                f.write(value)
            os.replace(tmp, final)
        except BaseException:
            with contextlib.suppress(OSError):
                os.unlink(tmp)
            raise
        return None

    atomic_put.redpar_atomic = True  # type: ignore[attr-defined]
    atomic_put.__doc__ = jax_put.__doc__
    cls.put = atomic_put
    return True
