"""XLA:CPU compiler options for the closed loop (:func:`configure`, :func:`use_all_cores`), and the
compile choices of the simulator's code shape (:class:`CompileOptions`, re-exported by :mod:`redpar.sim`).

The closed loop (:mod:`redpar.sim`) evaluates the model 17 times per 1 kHz tick on a few hundred
scenarios: many small elementwise kernels.  Two XLA:CPU options make it faster (measured side
by side, ``python -m benchmarks sim`` with and without ``REDPAR_XLA_DEFAULTS=0``):

- ``--xla_backend_extra_options=xla_cpu_use_multi_output_fusion``: XLA:CPU fuses sibling
  elementwise kernels into multi-output kernels and stops duplicating shared intermediates into
  every consumer (without it, XLA recomputes the arm geometry inside each kernel that uses it,
  and the simulator should materialise the intermediates by hand instead:
  ``CompileOptions(materialise=True)``).
- ``--xla_cpu_prefer_vector_width=512`` (only where the CPU has AVX-512F): 8 doubles per vector.

Neither changes a value (fusion and vector width only).  They are not set by ``import redpar``:
a sweep of 10⁶ poses in one kernel (``model_terms_batch``, ``python -m benchmarks model``) is
faster without multi-output fusion, because there XLA's recomputation saves memory
traffic.  They must be in ``XLA_FLAGS`` before JAX starts its CPU backend; :func:`configure`
adds them unless the backend is already running, the user's ``XLA_FLAGS`` already sets
``xla_backend_extra_options`` (theirs wins), or ``REDPAR_XLA_DEFAULTS=0``.

Nothing in redpar reads ``XLA_FLAGS`` while it traces: the code shape is the value
:class:`CompileOptions` in :class:`redpar.sim.SimConfig`.  :func:`compile_options` builds the
choice that suits the flags in effect (the ``redpar`` command calls it once, after
:func:`configure`), and :func:`disagreement` says when a given choice does not suit them.
"""

from __future__ import annotations

import dataclasses
import os
import sys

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
    if "jax" not in sys.modules:  # no backend without JAX (and asking must not import it)
        return False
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
    """Whether ``XLA_FLAGS`` asks XLA:CPU for multi-output fusion (XLA reads the flags once, when
    its backend starts; redpar reads them only to build or check a :class:`CompileOptions`)."""
    flags = os.environ.get("XLA_FLAGS", "")
    return any(tok.startswith(_EXTRA + "=") and _MOF in tok for tok in flags.split())


@dataclasses.dataclass(frozen=True)
class CompileOptions:
    """How the closed loop is traced (frozen, hashable: part of the compiled program's key).

    None of them changes a value beyond rounding (``tests/test_sim_compile.py`` checks every
    combination); they trade compile time, run time and memory.

    - ``materialise``: compute the model's shared intermediates (arm geometry, Jacobians) once,
      by hand (:func:`redpar.kernels.once`).  Faster where XLA:CPU runs without multi-output
      fusion (it would recompute them inside every consumer), slower where it runs with it.
      Default ``False``: the shape for the options :func:`configure` sets, which the ``redpar``
      command uses; a script that does not call :func:`configure` should pass
      :func:`compile_options` (or ``materialise=True``).
    - ``unroll``: unroll the plant's RK4 substeps in each tick (XLA fuses across them; more
      compile time); ``None`` (default): unroll up to 4 substeps, and always with ``remat``
      (a rolled inner loop would store its residuals per substep: a slower gradient).
    - ``remat``: wrap each tick in :func:`jax.checkpoint`, so that reverse mode stores only the
      loop carry per tick and recomputes the tick's internals on the way back (the tuning
      gradient).  Also reachable as ``SimConfig(remat=...)``.
    - ``gravity``: whether the compiled loop computes the gravity terms N̂ of the model and the
      plant.  ``None`` (default): decided per call, left out when every robot's gravity is
      concretely zero (the horizontal robot: the same values, less work); ``False`` promises a
      horizontal robot also where the robots are traced (the tuning objective), checked where
      they are concrete; ``True``: always computed.
    """

    materialise: bool = False
    unroll: bool | None = None
    remat: bool = False
    gravity: bool | None = None

    def __post_init__(self) -> None:
        from .errors import ParameterError

        for name in ("materialise", "unroll", "remat", "gravity"):
            v = getattr(self, name)
            if not (isinstance(v, bool) or (v is None and name in ("unroll", "gravity"))):
                allowed = "None, True or False" if name in ("unroll", "gravity") else "True or False"
                raise ParameterError(f"CompileOptions.{name} must be {allowed}, got {v!r}")


def compile_options(**choices: bool | None) -> CompileOptions:
    """The :class:`CompileOptions` that suit the ``XLA_FLAGS`` in effect now: ``materialise``
    exactly when multi-output fusion is off; ``choices`` set the other fields (or override).
    Read once, where the caller builds its configuration (never at trace time)."""
    return CompileOptions(**{"materialise": not multi_output_fusion(), **choices})


def disagreement(options: CompileOptions) -> str | None:
    """A one-line explanation when ``options`` do not suit the ``XLA_FLAGS`` in effect (the
    values are the same either way; only speed differs), else ``None``."""
    fusion = multi_output_fusion()
    if options.materialise and fusion:
        return ("CompileOptions(materialise=True) with XLA:CPU multi-output fusion on (XLA_FLAGS): "
                "the hand-materialised intermediates only cost time")
    if not options.materialise and not fusion:
        return ("CompileOptions(materialise=False) without XLA:CPU multi-output fusion (XLA_FLAGS): "
                "XLA recomputes shared intermediates in every kernel (slow); use "
                "redpar.configure_xla() before JAX starts, or materialise=True")
    return None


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
