"""XLA:CPU compiler options for the closed loop: :func:`configure` (the ``redpar`` command and
the simulation benchmarks call it before JAX starts; a script may too) and :func:`use_all_cores`.

The closed loop (:mod:`redpar.sim`) evaluates the model 17 times per 1 kHz tick on a few hundred
scenarios: many small elementwise kernels.  Two XLA:CPU options make it faster (measured side
by side, ``python -m benchmarks sim`` with and without ``REDPAR_XLA_DEFAULTS=0``):

- ``--xla_backend_extra_options=xla_cpu_use_multi_output_fusion``: XLA:CPU fuses sibling
  elementwise kernels into multi-output kernels and stops duplicating shared intermediates into
  every consumer (without it, XLA recomputes the arm geometry inside each kernel that uses it,
  and the simulator materialises the intermediates by hand instead, see :func:`materialise_by_hand`).
- ``--xla_cpu_prefer_vector_width=512`` (only where the CPU has AVX-512F): 8 doubles per vector.

Neither changes a value (fusion and vector width only).  They are not set by ``import redpar``:
a sweep of 10⁶ poses in one kernel (``model_terms_batch``, ``python -m benchmarks model``) is
faster without multi-output fusion, because there XLA's recomputation saves memory
traffic.  They must be in ``XLA_FLAGS`` before JAX starts its CPU backend; :func:`configure`
adds them unless the backend is already running, the user's ``XLA_FLAGS`` already sets
``xla_backend_extra_options`` (theirs wins), or ``REDPAR_XLA_DEFAULTS=0``.
:func:`multi_output_fusion` tells the simulator which code shape to trace.
"""

from __future__ import annotations

import os

_MOF = "xla_cpu_use_multi_output_fusion"
_DEVICES = "--xla_force_host_platform_device_count"
_EXTRA = "--xla_backend_extra_options"
_WIDTH = "--xla_cpu_prefer_vector_width"


def _has_avx512() -> bool:
    try:
        with open("/proc/cpuinfo", encoding="ascii", errors="replace") as f:
            for line in f:
                if line.startswith("flags"):
                    return "avx512f" in line.split()
    except OSError:
        pass
    return False


def _backend_started() -> bool:
    from jax._src import xla_bridge

    return bool(xla_bridge.backends_are_initialized())


def configure(enable: bool = True) -> bool:
    """Add redpar's XLA:CPU options to ``XLA_FLAGS`` (``enable``) where that still takes effect
    (see the module docstring).  Returns whether multi-output fusion is on, as far as redpar can
    tell (``enable=False`` only reads the user's ``XLA_FLAGS``)."""
    flags = os.environ.get("XLA_FLAGS", "")
    wanted = enable and os.environ.get("REDPAR_XLA_DEFAULTS", "1") not in ("0", "false", "no", "")
    if wanted and _EXTRA not in flags and not _backend_started():
        extra = [f"{_EXTRA}={_MOF}"]
        if _WIDTH not in flags and _has_avx512():
            extra.append(f"{_WIDTH}=512")
        flags = " ".join([flags, *extra]).strip()
        os.environ["XLA_FLAGS"] = flags
    return multi_output_fusion()


def multi_output_fusion() -> bool:
    """Whether ``XLA_FLAGS`` asks XLA:CPU for multi-output fusion (read when the simulator is
    traced; XLA reads the flags once, when its backend starts)."""
    flags = os.environ.get("XLA_FLAGS", "")
    return any(tok.startswith(_EXTRA + "=") and _MOF in tok for tok in flags.split())


def materialise_by_hand() -> bool:
    """Whether the simulator should materialise shared intermediates itself
    (:func:`redpar.model_jax._once`): only where XLA:CPU runs without multi-output fusion, which
    would otherwise recompute them inside every consumer; with it, hand-made kernels only cost
    time.  Read at trace time by :mod:`redpar.sim` and the batched control laws."""
    return not multi_output_fusion()


def use_all_cores(n: int | None = None) -> int:
    """Expose ``n`` XLA host devices (default: one per core) so that work sharded over
    ``jax.devices()`` (the tuning batch, ``benchmarks/bench_sim.py``) runs on every core: XLA:CPU
    runs a loop of small kernels on one thread per device.  Adds
    ``--xla_force_host_platform_device_count`` to ``XLA_FLAGS`` unless it is set already or the
    backend has started (then nothing changes).  Returns the count that will be in effect when
    this call could set it, else the current device count."""
    flags = os.environ.get("XLA_FLAGS", "")
    if _DEVICES in flags:
        for tok in flags.split():
            if tok.startswith(_DEVICES + "="):
                return int(tok.split("=", 1)[1])
    if _backend_started():
        import jax

        return jax.device_count()
    n = max(1, int(n if n is not None else (os.cpu_count() or 1)))
    os.environ["XLA_FLAGS"] = f"{flags} {_DEVICES}={n}".strip()
    return n
