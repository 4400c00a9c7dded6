"""Scheduled SMC gains on the deploy side: the ``schedule`` of ``tuned.json`` read and evaluated in plain
Python (``math`` on floats, no JAX, no NumPy on the evaluation path).

The schedule (written by :func:`redpar.tuning.schedule.schedule_to_dict`, evaluated in JAX by
:func:`redpar.tuning.schedule.evaluate`) gives each of Λ, K, β of the law (19)–(26), per task axis a ∈ {x, y},
as a smooth function of the target q_d = (x, y) [m, world frame] over a box [lo, hi] of the workspace:

    g_f,a(q_d) = base_f,a · exp( Σ_i Σ_j B_i(u) B_j(v) c_f,a,i,j ),   u = (x − lo_x)/(hi_x − lo_x),
                                                                     v = (y − lo_y)/(hi_y − lo_y),

B_i the clamped uniform cubic B-splines on [0, 1] with n_x (n_y) ≥ 4 control points (knots 0,0,0,0,
1/(n − 3), …, 1,1,1,1), ``base`` the constant gains and c the log-multipliers (all zero: the constant gains,
exactly).  The exponential keeps every gain positive; the B-splines are C² and sum to one, so a constant c
multiplies the gains by e^c everywhere.

Document (``tuned.json``'s ``schedule``)::

    {"basis": "cubic_bspline", "domain_m": {"lo": [x0, y0], "hi": [x1, y1]},
     "base": {"lam": [x, y], "k": [x, y], "beta": [x, y]},
     "log_scale": {"lam": [c_x, c_y], "k": [...], "beta": [...]}}     each c_a an n_x × n_y nested list

:func:`schedule_from_dict` validates it (:class:`~redpar.errors.InvalidInputError` naming the field);
:meth:`ScheduleTable.gains_at` evaluates it once per target change (the basis is local: 4 × 4 control points
contribute at any target).  A whole ``tuned.json`` is read by :mod:`redpar.tuned` (the one reader), which
uses :func:`schedule_from_dict` and :func:`plain_gains_from`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

from ..errors import InvalidInputError
from ..schedule_format import BASIS, DEGREE, DOMAIN_TOL_M, FIELDS, schedule_document

__all__ = [
    "BASIS",
    "DEGREE",
    "FIELDS",
    "PlainGains",
    "ScheduleTable",
    "bspline_basis",
    "bspline_basis_many",
    "plain_gains_from",
    "schedule_from_dict",
]


class PlainGains(NamedTuple):
    """SMC gains as floats, per axis (x, y): ``lam`` 1/s, ``k`` N, ``beta`` s/m."""

    lam: tuple[float, float]
    k: tuple[float, float]
    beta: tuple[float, float]


def bspline_basis(n: int, u: float) -> tuple[int, tuple[float, float, float, float]]:
    """The four cubic B-splines that do not vanish at ``u`` ∈ [0, 1], for ``n`` ≥ 4 clamped uniform control
    points: (first index s, (B_s(u), …, B_s+3(u))).  Piegl and Tiller's local algorithm (The NURBS Book, A2.2)
    on the knots 0,0,0,0, 1/m, …, (m−1)/m, 1,1,1,1 with m = n − 3 segments; u = 1 belongs to the last one."""
    first, basis = bspline_basis_many(n, [float(u)])
    return int(first[0]), tuple(float(b) for b in basis[0])  # type: ignore[return-value]


@dataclass(frozen=True)
class ScheduleTable:
    """A validated gain schedule in plain floats (module docstring).

    ``base``: :class:`PlainGains`; ``log_scale[f][a][i][j]``: the log-multiplier of gain ``FIELDS[f]`` on
    axis a at control point (i, j), i along x (n_x), j along y (n_y); ``lo``/``hi`` the domain's corners [m].
    """

    base: PlainGains
    log_scale: tuple[tuple[tuple[tuple[float, ...], ...], ...], ...]
    lo: tuple[float, float]
    hi: tuple[float, float]

    @property
    def shape(self) -> tuple[int, int]:
        """(n_x, n_y) control points."""
        c = self.log_scale[0][0]
        return len(c), len(c[0])

    def to_dict(self) -> dict[str, Any]:
        """The schedule document (:func:`redpar.schedule_format.schedule_document`): what
        :func:`schedule_from_dict` reads back to this table."""
        return schedule_document({f: getattr(self.base, f) for f in FIELDS}, self.log_scale, self.lo, self.hi)

    def scaled(self, name: str, factor: Sequence[float]) -> ScheduleTable:
        """This schedule with gain ``name`` (one of :data:`FIELDS`) multiplied by ``factor`` (x, y) everywhere
        (its base scaled: the field's shape is kept)."""
        f = FIELDS.index(name)
        base = list(self.base)
        base[f] = (base[f][0] * float(factor[0]), base[f][1] * float(factor[1]))
        return ScheduleTable(base=PlainGains(*base), log_scale=self.log_scale, lo=self.lo, hi=self.hi)

    def contains(self, x: float, y: float) -> bool:
        """Whether (x, y) [m] lies in the domain (within :data:`DOMAIN_TOL_M`)."""
        return (self.lo[0] - DOMAIN_TOL_M <= x <= self.hi[0] + DOMAIN_TOL_M
                and self.lo[1] - DOMAIN_TOL_M <= y <= self.hi[1] + DOMAIN_TOL_M)

    def gains_at(self, x: float, y: float) -> PlainGains:
        """The gains at the target (x, y) [m]; InvalidInputError for a non-finite target or one outside the
        domain."""
        x, y = float(x), float(y)
        if not (math.isfinite(x) and math.isfinite(y)):
            raise InvalidInputError(f"schedule target must be finite, got ({x!r}, {y!r})")
        if not self.contains(x, y):
            raise InvalidInputError(f"target ({x:g}, {y:g}) m lies outside the schedule's domain "
                                    f"[{self.lo[0]:g}, {self.hi[0]:g}] × [{self.lo[1]:g}, {self.hi[1]:g}] m")
        g = self.gains_many([x], [y])[0]  # one evaluation of the field, for one target or many
        return PlainGains(*((float(g[f, 0]), float(g[f, 1])) for f in range(len(FIELDS))))

    def gains_many(self, x: Any, y: Any) -> Any:
        """The gains at many targets at once: (N, 3, 2) float64 — Λ [1/s], K [N], β [s/m] per axis (the
        :data:`FIELDS` order) at each (x_k, y_k) [m] of ``x``, ``y`` (N,): the one evaluation of the field
        (:meth:`gains_at` is this at one target), vectorised over the targets with NumPy
        (:func:`bspline_basis_many`) for the rows of a reference table or the poses of an envelope check.
        InvalidInputError naming the first target that is not finite or lies outside the domain."""
        import numpy as np

        xs = np.asarray(x, dtype=np.float64).reshape(-1)
        ys = np.asarray(y, dtype=np.float64).reshape(-1)
        if xs.shape != ys.shape:
            raise InvalidInputError(f"schedule targets: {xs.size} x values and {ys.size} y values")
        bad = ~(np.isfinite(xs) & np.isfinite(ys))
        if bad.any():
            i = int(np.argmax(bad))
            raise InvalidInputError(f"schedule target {i} must be finite, got ({xs[i]!r}, {ys[i]!r})")
        out_of = ~((xs >= self.lo[0] - DOMAIN_TOL_M) & (xs <= self.hi[0] + DOMAIN_TOL_M)
                   & (ys >= self.lo[1] - DOMAIN_TOL_M) & (ys <= self.hi[1] + DOMAIN_TOL_M))
        if out_of.any():
            i = int(np.argmax(out_of))
            raise InvalidInputError(f"target {i} ({xs[i]:g}, {ys[i]:g}) m lies outside the schedule's domain "
                                    f"[{self.lo[0]:g}, {self.hi[0]:g}] × [{self.lo[1]:g}, {self.hi[1]:g}] m")
        nx, ny = self.shape
        u = np.minimum(np.maximum((xs - self.lo[0]) / (self.hi[0] - self.lo[0]), 0.0), 1.0)
        v = np.minimum(np.maximum((ys - self.lo[1]) / (self.hi[1] - self.lo[1]), 0.0), 1.0)
        si, bu = bspline_basis_many(nx, u)
        sj, bv = bspline_basis_many(ny, v)
        coef = np.asarray(self.log_scale, dtype=np.float64)  # (3, 2, nx, ny)
        out = np.empty((xs.size, len(FIELDS), 2))
        for f, name in enumerate(FIELDS):
            base = getattr(self.base, name)
            for a in range(2):
                c = coef[f, a]
                acc = np.zeros(xs.size)
                for di in range(DEGREE + 1):
                    row = c[si + di]  # (N, ny)
                    inner = np.zeros(xs.size)
                    for dj in range(DEGREE + 1):
                        inner = inner + bv[:, dj] * np.take_along_axis(row, (sj + dj)[:, None], axis=1)[:, 0]
                    acc = acc + bu[:, di] * inner
                # math.exp, not np.exp (whose SIMD version may differ in the last bit with the batch's
                # length): a target's gains do not depend on how many are evaluated with it
                out[:, f, a] = base[a] * np.fromiter(map(math.exp, acc.tolist()), np.float64, xs.size)
        return out


def bspline_basis_many(n: int, u: Any) -> tuple[Any, Any]:
    """:func:`bspline_basis` at each of ``u`` (N,) ∈ [0, 1] at once (NumPy, the same operations in the same
    order): (first indices s (N,) int, basis values (N, 4))."""
    import numpy as np

    u = np.asarray(u, dtype=np.float64)
    m = n - DEGREE
    s = np.where(u > 0.0, np.minimum(np.floor(u * m), m - 1), 0).astype(np.int64)
    i = s + DEGREE

    def knot(j: Any) -> Any:
        return np.minimum(np.maximum(j - DEGREE, 0), m) / m

    left = [np.zeros_like(u) for _ in range(DEGREE + 1)]
    right = [np.zeros_like(u) for _ in range(DEGREE + 1)]
    basis = [np.ones_like(u)] + [np.zeros_like(u) for _ in range(DEGREE)]
    for j in range(1, DEGREE + 1):
        left[j] = u - knot(i + 1 - j)
        right[j] = knot(i + j) - u
        saved = np.zeros_like(u)
        for r in range(j):
            temp = basis[r] / (right[r + 1] + left[j - r])
            basis[r] = saved + right[r + 1] * temp
            saved = left[j - r] * temp
        basis[j] = saved
    return s, np.stack(basis, axis=1)


def _finite(value: Any, where: str, positive: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise InvalidInputError(f"{where}: expected a number, got {value!r:.80}")
    try:
        v = float(value)
    except OverflowError as exc:  # an integer beyond float64
        raise InvalidInputError(f"{where}: {value!r:.40} is out of range") from exc
    if not math.isfinite(v) or (positive and v <= 0):
        what = "a finite positive" if positive else "a finite"
        raise InvalidInputError(f"{where}: expected {what} number, got {v!r}")
    return v


def _pair(value: Any, where: str, positive: bool = False) -> tuple[float, float]:
    if isinstance(value, int | float) and not isinstance(value, bool):
        v = _finite(value, where, positive)
        return v, v
    if not isinstance(value, Sequence) or isinstance(value, str) or len(value) != 2:
        raise InvalidInputError(f"{where}: expected a number or a list of 2 (x, y), got {value!r:.80}")
    return _finite(value[0], f"{where}[0]", positive), _finite(value[1], f"{where}[1]", positive)


def _grid(value: Any, where: str) -> tuple[tuple[float, ...], ...]:
    if not isinstance(value, Sequence) or isinstance(value, str) or len(value) < DEGREE + 1:
        raise InvalidInputError(f"{where}: expected a list of >= {DEGREE + 1} rows (control points along x)")
    rows = []
    for i, row in enumerate(value):
        if not isinstance(row, Sequence) or isinstance(row, str) or len(row) < DEGREE + 1:
            raise InvalidInputError(f"{where}[{i}]: expected a list of >= {DEGREE + 1} numbers (along y)")
        rows.append(tuple(_finite(c, f"{where}[{i}][{j}]") for j, c in enumerate(row)))
    if len({len(r) for r in rows}) != 1:
        raise InvalidInputError(f"{where}: rows of different lengths")
    return tuple(rows)


def schedule_from_dict(doc: Any, where: str = "schedule") -> ScheduleTable:
    """Validate a schedule document (module docstring) into a :class:`ScheduleTable`; raises
    InvalidInputError naming the offending field."""
    if not isinstance(doc, Mapping):
        raise InvalidInputError(f"{where}: expected an object, got {type(doc).__name__}")
    unknown = sorted(set(doc) - {"basis", "domain_m", "base", "log_scale"})
    if unknown:
        raise InvalidInputError(f"{where}: unknown key(s) {unknown}")
    if doc.get("basis") != BASIS:
        raise InvalidInputError(f"{where}.basis: expected {BASIS!r}, got {doc.get('basis')!r:.80}")
    dom = doc.get("domain_m")
    if not isinstance(dom, Mapping) or set(dom) != {"lo", "hi"}:
        raise InvalidInputError(f"{where}.domain_m: expected an object with keys lo, hi")
    lo, hi = _pair(dom["lo"], f"{where}.domain_m.lo"), _pair(dom["hi"], f"{where}.domain_m.hi")
    if not (lo[0] < hi[0] and lo[1] < hi[1]):
        raise InvalidInputError(f"{where}.domain_m: need lo < hi on both axes, got lo={lo}, hi={hi}")
    base, scale = doc.get("base"), doc.get("log_scale")
    for key, val in (("base", base), ("log_scale", scale)):
        if not isinstance(val, Mapping) or set(val) != set(FIELDS):
            raise InvalidInputError(f"{where}.{key}: expected an object with keys {', '.join(FIELDS)}")
    assert isinstance(base, Mapping) and isinstance(scale, Mapping)
    plain = PlainGains(*(_pair(base[f], f"{where}.base.{f}", positive=True) for f in FIELDS))
    grids = []
    for f in FIELDS:
        axes = scale[f]
        if not isinstance(axes, Sequence) or isinstance(axes, str) or len(axes) != 2:
            raise InvalidInputError(f"{where}.log_scale.{f}: expected 2 grids (x, y axis)")
        grids.append(tuple(_grid(axes[a], f"{where}.log_scale.{f}[{a}]") for a in range(2)))
    shapes = {(len(g), len(g[0])) for axes in grids for g in axes}
    if len(shapes) != 1:
        raise InvalidInputError(f"{where}.log_scale: every grid must have the same shape, got "
                                f"{sorted(shapes)}")
    table = ScheduleTable(base=plain, log_scale=tuple(grids), lo=lo, hi=hi)
    # the largest gain anywhere is below base · exp(max c) (the basis is a partition of unity): keep it finite
    for f, name in enumerate(FIELDS):
        top = max(c for axes in grids[f] for row in axes for c in row)
        if top > 700.0 or not all(math.isfinite(b * math.exp(top)) for b in getattr(plain, name)):
            raise InvalidInputError(f"{where}.log_scale.{name}: log-multiplier {top:g} overflows the gain")
    return table


def plain_gains_from(obj: Any, where: str) -> PlainGains:
    """Validated per-axis gains {``lam``, ``k``, ``beta``} (each a positive number or a pair) as
    :class:`PlainGains`; InvalidInputError naming ``where`` otherwise."""
    if not isinstance(obj, Mapping) or not set(FIELDS) <= set(obj):
        raise InvalidInputError(f"{where}: expected gains with keys lam, k, beta, got {obj!r:.120}")
    return PlainGains(*(_pair(obj[f], f"{where}.{f}", positive=True) for f in FIELDS))
