"""Deployment: the exported controller artifact and the 1 kHz loop for the lab PC.

- :mod:`~redpar.deploy.artifact`: versioned, schema-validated, hashed JSON artifact (``redpar export``).
- :mod:`~redpar.deploy.model_np`, :mod:`~redpar.deploy.estimator`, :mod:`~redpar.deploy.controller`: the
  per-tick estimation and SMC in plain Python floats (no JAX on the hot path), checked against
  :mod:`redpar.model_jax`, and run compiled (``redpar.deploy._tick``); :mod:`~redpar.deploy.reference`: the
  reference table the tick follows.
- :mod:`~redpar.deploy.board`: the ``Board`` protocol; :mod:`~redpar.deploy.sim_board` (``SimBoard``) and
  :mod:`~redpar.deploy.comedi_board` (``ComediBoard``, Sensoray 626 via Comedi).
- :mod:`~redpar.deploy.loop`: the real-time loop (start, arm, tick, stop) with safety, watchdog and
  logging; :mod:`~redpar.deploy.log` the memory-mapped per-tick log; :mod:`~redpar.deploy.runner` one run
  with ``summary.json`` and plots (``redpar deploy``), under the output folder's
  :mod:`~redpar.deploy.runlock` lock.

``import redpar.deploy`` is light: the names below are loaded on first use (PEP 562), so that a module of
the package that needs neither JAX nor the artifact (the log and its reader, the safety flags: ``redpar
log``) is imported without them.
"""

from __future__ import annotations

from .._lazy import lazy_attributes

#: The public API: name -> submodule.  Loaded lazily (PEP 562), so that importing one submodule (e.g. the
#: ``redpar`` command's ``redpar.deploy.cli``) does not import every other one (JAX, NumPy, matplotlib).
_EXPORTS: dict[str, str] = {
    "ARTIFACT_SCHEMA": "artifact",
    "SCHEMA_VERSION": "artifact",
    "ControllerArtifact": "artifact",
    "HardwareProfile": "artifact",
    "build_artifact": "artifact",
    "content_hash": "artifact",
    "default_region": "artifact",
    "gains_from_file": "artifact",
    "load_artifact": "artifact",
    "save_artifact": "artifact",
    "Board": "board",
    "Clock": "clock",
    "RealClock": "clock",
    "VirtualClock": "clock",
    "ComediBoard": "comedi_board",
    "DacCodec": "controller",
    "LoopController": "controller",
    "TickController": "controller",
    "EncoderDecoder": "estimator",
    "VelocityFilter": "estimator",
    "unwrap_delta": "estimator",
    "COLUMNS": "log",
    "TickLog": "log",
    "TickRecord": "log",
    "read_log": "log",
    "SHUTDOWN": "loop",
    "LoopConfig": "loop",
    "LoopResult": "loop",
    "run_loop": "loop",
    "ScalarModel": "model_np",
    "ReferenceTable": "reference",
    "Region": "region",
    "certified_cells": "region",
    "conservative_disc": "region",
    "RunLock": "runlock",
    "RunLocked": "runlock",
    "deploy": "runner",
    "summarize": "runner",
    "FLAG_NAMES": "safety",
    "SafetyLimits": "safety",
    "Watchdog": "safety",
    "flag_names": "safety",
    "SimBoard": "sim_board",
}

__all__ = sorted(_EXPORTS)

__getattr__, __dir__ = lazy_attributes(__name__, _EXPORTS, globals())
