"""One XLA host device per core for the benchmarks that shard their batch over ``jax.devices()``.

XLA:CPU runs a loop of small kernels on one thread per device, so a benchmark that wants both
cores exposes one host device per core (``redpar._xla.use_all_cores``, which must run before JAX
starts its backend) and shards its batch across them.  When JAX was already started with fewer
devices (another benchmark ran first in this process), :func:`rerun_if_needed` runs the
benchmark again in a fresh process.
"""

from __future__ import annotations

import os
import subprocess
import sys

from redpar import _xla

_CHILD = "_REDPAR_BENCH_CHILD"


def setup() -> int:
    """Ask for redpar's XLA:CPU options for the closed loop (as the ``redpar`` command does) and
    one host device per core (no-ops once JAX's backend is running)."""
    _xla.configure()
    return _xla.use_all_cores()


def compile_options(**choices: bool | None) -> _xla.CompileOptions:
    """The closed loop's compile choices for the XLA flags in effect after :func:`setup` (as the
    ``redpar`` command builds them: :func:`redpar._xla.compile_options`), for the benchmarks to
    pass explicitly in ``SimConfig(compile=...)``; ``choices`` override fields."""
    return _xla.compile_options(**choices)


def rerun_if_needed(module: str, argv: list[str] | None, wanted: int | None = None) -> int | None:
    """If JAX runs with fewer devices than ``wanted`` (default: the cores), or without the closed
    loop's XLA options (JAX was started before :func:`setup`), run ``python -m module argv`` in
    a fresh process with both and return its exit code; else ``None`` (carry on here)."""
    import jax

    cores = os.cpu_count() or 1
    wanted = cores if wanted is None else min(wanted, cores)
    opted_out = os.environ.get("REDPAR_XLA_DEFAULTS", "1") in ("0", "false", "no", "")
    fusion_ok = _xla.multi_output_fusion() or opted_out
    if (jax.device_count() >= wanted and fusion_ok) or os.environ.get(_CHILD):
        return None
    flags = " ".join(t for t in os.environ.get("XLA_FLAGS", "").split()
                     if not t.startswith("--xla_force_host_platform_device_count"))
    env = dict(os.environ, **{_CHILD: "1"},
               XLA_FLAGS=f"{flags} --xla_force_host_platform_device_count={cores}".strip())
    print(f"(re-running in a fresh process with {cores} XLA host devices and the closed loop's XLA "
          "options)", flush=True)
    return subprocess.run([sys.executable, "-m", module, *(argv or [])], env=env, check=False).returncode
