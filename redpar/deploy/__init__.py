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
"""

from __future__ import annotations

from .artifact import ARTIFACT_SCHEMA as ARTIFACT_SCHEMA
from .artifact import SCHEMA_VERSION as SCHEMA_VERSION
from .artifact import ControllerArtifact as ControllerArtifact
from .artifact import HardwareProfile as HardwareProfile
from .artifact import build_artifact as build_artifact
from .artifact import content_hash as content_hash
from .artifact import default_region as default_region
from .artifact import gains_from_file as gains_from_file
from .artifact import load_artifact as load_artifact
from .artifact import save_artifact as save_artifact
from .board import Board as Board
from .clock import Clock as Clock
from .clock import RealClock as RealClock
from .clock import VirtualClock as VirtualClock
from .comedi_board import ComediBoard as ComediBoard
from .controller import DacCodec as DacCodec
from .controller import LoopController as LoopController
from .controller import TickController as TickController
from .estimator import EncoderDecoder as EncoderDecoder
from .estimator import VelocityFilter as VelocityFilter
from .estimator import unwrap_delta as unwrap_delta
from .log import COLUMNS as COLUMNS
from .log import TickLog as TickLog
from .log import TickRecord as TickRecord
from .log import read_log as read_log
from .loop import SHUTDOWN as SHUTDOWN
from .loop import LoopConfig as LoopConfig
from .loop import LoopResult as LoopResult
from .loop import run_loop as run_loop
from .model_np import ScalarModel as ScalarModel
from .reference import ReferenceTable as ReferenceTable
from .region import Region as Region
from .region import certified_cells as certified_cells
from .region import conservative_disc as conservative_disc
from .runlock import RunLock as RunLock
from .runlock import RunLocked as RunLocked
from .runner import deploy as deploy
from .runner import summarize as summarize
from .safety import FLAG_NAMES as FLAG_NAMES
from .safety import SafetyLimits as SafetyLimits
from .safety import Watchdog as Watchdog
from .safety import flag_names as flag_names
from .sim_board import SimBoard as SimBoard

__all__ = [
    "ARTIFACT_SCHEMA",
    "COLUMNS",
    "FLAG_NAMES",
    "SCHEMA_VERSION",
    "SHUTDOWN",
    "Board",
    "Clock",
    "ComediBoard",
    "ControllerArtifact",
    "DacCodec",
    "EncoderDecoder",
    "HardwareProfile",
    "LoopConfig",
    "LoopController",
    "LoopResult",
    "RealClock",
    "ReferenceTable",
    "Region",
    "RunLock",
    "RunLocked",
    "SafetyLimits",
    "ScalarModel",
    "SimBoard",
    "TickController",
    "TickLog",
    "TickRecord",
    "VelocityFilter",
    "VirtualClock",
    "Watchdog",
    "build_artifact",
    "certified_cells",
    "conservative_disc",
    "content_hash",
    "default_region",
    "deploy",
    "flag_names",
    "gains_from_file",
    "load_artifact",
    "read_log",
    "run_loop",
    "save_artifact",
    "summarize",
    "unwrap_delta",
]
