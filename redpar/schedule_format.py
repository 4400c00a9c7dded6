"""The gain-schedule document's fixed vocabulary, shared by its JAX side (:mod:`redpar.tuning.schedule`, which
tunes and writes schedules) and its JAX-free side (:mod:`redpar.deploy.schedule_np`, which reads and evaluates
them for the deploy loop): one definition, imported by both layers (neither may import the other).

A schedule is Λ, K and β (per axis) as ``base · exp(Σ_ij c_ij B_i(u) B_j(v))`` over a box domain, with
``B`` the clamped cubic B-splines on uniform knots and (u, v) the target position scaled to [0, 1]².

:func:`schedule_document` is the one writer of the ``schedule`` document (``tuned.json``'s and the artifact's
``controller.schedule``): both sides call it, so what one writes the other reads.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

__all__ = ["BASIS", "DEGREE", "DOMAIN_TOL_M", "FIELDS", "schedule_document"]

#: The basis name written in (and required of) a ``schedule`` document.
BASIS = "cubic_bspline"
#: Degree of the B-splines.
DEGREE = 3
#: The scheduled gains, in the order of the coefficient array's first axis.
FIELDS: tuple[str, ...] = ("lam", "k", "beta")
#: A target this far outside the domain [m] still counts as inside (rounding of a boundary point).
DOMAIN_TOL_M = 1e-12


def schedule_document(base: Mapping[str, Sequence[float]], log_scale: Sequence[Any], lo: Sequence[float],
                      hi: Sequence[float]) -> dict[str, Any]:
    """The ``schedule`` document: ``basis``, ``domain_m`` {``lo``, ``hi``} [m], ``base`` {``lam``, ``k``,
    ``beta``: per-axis pairs} and ``log_scale`` {each of :data:`FIELDS`: two n_x × n_y grids}, every number a
    Python float.  ``log_scale`` is indexed [field][axis][i][j] in the order of :data:`FIELDS` (nested
    sequences, e.g. an array's ``tolist()``)."""
    return {
        "basis": BASIS,
        "domain_m": {"lo": [float(v) for v in lo], "hi": [float(v) for v in hi]},
        "base": {f: [float(v) for v in base[f]] for f in FIELDS},
        "log_scale": {f: [[[float(c) for c in row] for row in log_scale[i][a]] for a in range(2)]
                      for i, f in enumerate(FIELDS)},
    }
