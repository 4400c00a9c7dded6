"""The tuned-gains contract: ``tuned.json``, its JSON Schema and its one reader.

``redpar tune`` writes ``tuned.json``; ``redpar export --gains``, ``redpar gains``, the notebooks and the demo
read it here, and nowhere else.  The file (``schema_version`` :data:`SCHEMA_VERSION`, validated against
``redpar/data/tuned.schema.json`` with ``jsonschema``):

- ``gains`` {``lam`` [1/s], ``k`` [N], ``beta`` [s/m]: per-axis pairs} — the constant gains, or a
  schedule's at the centre of its targets; ``schedule`` (optional) — Λ, K, β as functions of the target (the
  document of :func:`redpar.schedule_format.schedule_document`), used in preference to ``gains``;
- ``velocity_cutoff_hz`` — the velocity estimator's bandwidth the gains were tuned with;
- ``adjustments`` — what the tuner changed after its optimiser to end inside the safe envelope
  (:func:`redpar.envelope.project`), one sentence each;
- ``beta_limit`` — the envelope's β limit of the tuned gains on the default region (``beta_max_s_per_m``
  beside ``beta_limit_assumptions``, :class:`redpar.envelope.BetaLimit`);
- ``provenance`` — ``redpar_version``, ``created_utc``, ``space``, ``method``, ``seed``, ``budget``,
  ``params`` (the parameter file the plant came from, or null);
- ``task`` (optional) — the task the gains were tuned for (``redpar tune --task``): the document of
  ``redpar.task.task_to_dict(task)["task"]`` (its schema :data:`redpar.task.TASK_TABLE_SCHEMA`), checked on
  reading by :func:`redpar.task.task_from_dict` (which imports NumPy, only for a file that has one) and
  carried as that document (:attr:`TunedGains.task`; :meth:`TunedGains.task_record` is the
  :class:`redpar.task.Task`);
- reports (``heldout``, ``acceptance``, ``reference``, ``evaluation``, ``schedule_check``, …) that no reader
  needs.

An earlier file without ``schema_version`` is version 1 (``gains`` or a bare {``lam``, ``k``, ``beta``}
object, or a ``schedule``; the rest optional) and still loads.  Every fault — a missing or unreadable file,
malformed JSON, a schema violation, an invalid value — is :class:`~redpar.errors.InvalidInputError`
(CLI exit 3) naming the file and the field.  JAX-free (NumPy is not needed either, but for a ``task``).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import TYPE_CHECKING, Any

from .errors import InvalidInputError

if TYPE_CHECKING:  # pragma: no cover - typing only
    from .deploy.schedule_np import PlainGains, ScheduleTable
    from .params import SMCGains

__all__ = [
    "SCHEMA_PATH",
    "SCHEMA_VERSION",
    "TunedGains",
    "load_tuned",
    "provenance",
    "tuned_from_dict",
    "tuned_schema",
]

#: The version :mod:`redpar.tuning` writes (1: any earlier file, which has no ``schema_version``).
SCHEMA_VERSION = 2
#: The JSON Schema of ``tuned.json``.
SCHEMA_PATH = Path(__file__).resolve().parent / "data" / "tuned.schema.json"


@lru_cache(maxsize=1)
def tuned_schema() -> dict[str, Any]:
    """The JSON Schema of ``tuned.json`` (draft 2020-12), as loaded from :data:`SCHEMA_PATH`."""
    return json.loads(SCHEMA_PATH.read_text(encoding="utf-8"))


@lru_cache(maxsize=1)
def _validator() -> Any:
    import jsonschema

    return jsonschema.Draft202012Validator(tuned_schema())


@dataclass(frozen=True)
class TunedGains:
    """What a ``tuned.json`` says the controller uses (module docstring): constant ``gains`` or a
    ``schedule`` (exactly one is set), the estimator's ``velocity_cutoff_hz`` [Hz] (``None`` when a version-1
    file does not say), the file's ``schema_version``, the tuner's ``adjustments``, its ``provenance``, the
    ``beta_limit`` it reported and the ``task`` it was tuned for (the document of
    ``redpar.task.task_to_dict(task)["task"]``; ``None``: set points, the default disc)."""

    gains: PlainGains | None
    schedule: ScheduleTable | None
    velocity_cutoff_hz: float | None
    schema_version: int = SCHEMA_VERSION
    adjustments: tuple[str, ...] = ()
    provenance: Mapping[str, Any] = field(default_factory=dict)
    beta_limit: Mapping[str, Any] | None = None
    task: Mapping[str, Any] | None = None

    def task_record(self) -> Any:
        """The :class:`redpar.task.Task` the gains were tuned for (:func:`redpar.task.task_from_dict` of
        :attr:`task`), or ``None``."""
        if self.task is None:
            return None
        from .task import task_from_dict

        return task_from_dict({"task": dict(self.task)}, "tuned.json: task")

    @property
    def kind(self) -> str:
        """ "schedule" or "constant"."""
        return "schedule" if self.schedule is not None else "constant"

    def cutoff_or(self, default_hz: float) -> float:
        """The file's ``velocity_cutoff_hz``, or ``default_hz`` when it gives none."""
        return float(default_hz) if self.velocity_cutoff_hz is None else float(self.velocity_cutoff_hz)

    def gains_at(self, x: float, y: float) -> PlainGains:
        """The gains at the target (x, y) [m] (the constant ones anywhere; InvalidInputError for a target a
        schedule does not cover or a non-finite one)."""
        if self.schedule is not None:
            return self.schedule.gains_at(x, y)
        if not (math.isfinite(float(x)) and math.isfinite(float(y))):
            raise InvalidInputError(f"target must be finite, got ({x!r}, {y!r})")
        assert self.gains is not None
        return self.gains

    def smc_gains(self, target: tuple[float, float] | None = None) -> SMCGains:
        """The gains as :class:`~redpar.params.SMCGains`: the constant ones, or the schedule's at ``target``
        (default: the centre of its domain)."""
        from .params import SMCGains

        if self.schedule is not None:
            s = self.schedule
            x, y = target if target is not None else (0.5 * (s.lo[0] + s.hi[0]), 0.5 * (s.lo[1] + s.hi[1]))
            g = s.gains_at(x, y)
        else:
            assert self.gains is not None
            g = self.gains
        return SMCGains(lam=list(g.lam), k=list(g.k), beta=list(g.beta))


def _schema_error(doc: Any, where: str) -> None:
    import jsonschema

    err = jsonschema.exceptions.best_match(_validator().iter_errors(doc))
    if err is not None:
        at = "/".join(str(p) for p in err.absolute_path) or "(top level)"
        raise InvalidInputError(f"{where}: not a tuned-gains file (schema, at {at}): {err.message}")


def _task_of(task: Any, where: str) -> Mapping[str, Any] | None:
    """The ``task`` document, checked by the task's own reader (InvalidInputError naming ``where``)."""
    if task is None:
        return None
    from .task import task_from_dict

    task_from_dict({"task": task}, f"{where}: task")
    return dict(task)


def tuned_from_dict(doc: Any, where: str = "tuned.json") -> TunedGains:
    """Validate a ``tuned.json`` document (the schema, then every value: finite positive gains, a valid
    schedule) into :class:`TunedGains`.  Raises InvalidInputError naming ``where`` and the field."""
    from .deploy.schedule_np import plain_gains_from, schedule_from_dict

    if not isinstance(doc, Mapping):
        raise InvalidInputError(f"{where}: expected a JSON object, got {type(doc).__name__}")
    _schema_error(doc, where)
    version = int(doc.get("schema_version", 1))
    cutoff = doc.get("velocity_cutoff_hz")
    if cutoff is not None and not (isinstance(cutoff, int | float) and math.isfinite(cutoff) and cutoff > 0):
        raise InvalidInputError(
            f"{where}: velocity_cutoff_hz: expected a finite positive number, got {cutoff!r}"
        )
    common = {
        "velocity_cutoff_hz": None if cutoff is None else float(cutoff),
        "schema_version": version,
        "adjustments": tuple(str(a) for a in doc.get("adjustments", ())),
        "provenance": dict(doc.get("provenance", {})),
        "beta_limit": doc.get("beta_limit"),
        "task": _task_of(doc.get("task"), where),
    }
    if "schedule" in doc:
        if "gains" in doc:  # a reader of constant gains sees these: they must be valid too
            plain_gains_from(doc["gains"], f"{where}: gains")
        return TunedGains(None, schedule_from_dict(doc["schedule"], f"{where}: schedule"), **common)
    gains = doc["gains"] if "gains" in doc else doc
    return TunedGains(plain_gains_from(gains, f"{where}: gains"), None, **common)


def load_tuned(path: str | Path) -> TunedGains:
    """Read ``tuned.json`` at ``path`` (:func:`tuned_from_dict`).  InvalidInputError (CLI exit 3) for a
    missing or unreadable file, malformed JSON or an invalid value, naming the file."""
    from ._jsonfile import read_json

    return tuned_from_dict(read_json(path, "tuned-gains"), str(path))


def provenance(space: str, method: str, seed: int, budget: int, params: str | None) -> dict[str, Any]:
    """The ``provenance`` of a ``tuned.json``: this redpar's version, the time (UTC) and the tuning's
    settings (``params`` the parameter file of the plant, or None for the paper's)."""
    import datetime as _dt

    from . import __version__

    return {
        "redpar_version": __version__,
        "created_utc": _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "space": str(space),
        "method": str(method),
        "seed": int(seed),
        "budget": int(budget),
        "params": None if params is None else str(params),
    }
