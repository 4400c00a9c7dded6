"""One step of a certificate as a checkable claim: an inequality with both sides evaluated.

A certificate (the certified region's cell bounds, the M̂ lower bound, the friction gain) is a chain
of inequalities; each link is written as a function that returns a :class:`Claim` — the two sides
``lhs ≤ rhs``, elementwise — evaluated at ground-truth samples (the model at cell corners and edges,
near-singular poses, worst-case friction directions).  Tests, ``redpar verify`` and the notebooks
share these functions: :func:`redpar.verify.singularity.cell_claims`,
:func:`redpar.verify.properties.mass_bound_claims`, :func:`redpar.verify.properties.friction_gain_claims`.

Two questions are asked of a claim:

- **soundness**, :attr:`Claim.holds`: lhs ≤ rhs + atol everywhere (``atol`` covers float64 rounding);
- **tightness**, :meth:`Claim.factor`: min(rhs)/max(lhs) over the samples of one case (a cell, a
  pose), the factor by which the bound side exceeds the sampled extreme of the other.  A test asserts
  it stays below a stated factor, so that a bound loose by a wrong power (σ for σ², h for √2·h the
  other way) fails although it is still "sound".
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

__all__ = ["Claim"]


class Claim(NamedTuple):
    """``lhs ≤ rhs`` (elementwise, after broadcasting), evaluated."""

    name: str
    statement: str  #: the inequality in words, with its units
    lhs: np.ndarray
    rhs: np.ndarray
    atol: float = 0.0  #: allowance for float64 rounding

    @property
    def holds(self) -> bool:
        """Soundness: every lhs ≤ rhs + atol (NaN fails)."""
        lhs, rhs = np.broadcast_arrays(self.lhs, self.rhs)
        return bool(np.all(lhs <= rhs + self.atol))

    @property
    def worst(self) -> float:
        """max(lhs − rhs): ≤ atol when the claim holds (its distance from failing otherwise)."""
        lhs, rhs = np.broadcast_arrays(self.lhs, self.rhs)
        return float(np.max(lhs - rhs))

    def factor(self, axis: Any = None) -> np.ndarray:
        """min(rhs)/max(lhs) over ``axis`` (all samples by default): for an upper bound (rhs) the
        factor it exceeds the sampled maximum by, for a lower bound (lhs) the factor the sampled
        minimum exceeds it by.  ≥ 1 where the claim holds with positive sides."""
        lhs, rhs = np.broadcast_arrays(np.asarray(self.lhs, float), np.asarray(self.rhs, float))
        with np.errstate(divide="ignore", invalid="ignore"):  # 0/0 where a side vanishes: NaN, inf
            return np.min(rhs, axis=axis) / np.max(lhs, axis=axis)

    def ratio(self) -> np.ndarray:
        """rhs/lhs elementwise: per sample, how far the claim is from equality (≥ 1 where it holds
        with positive sides)."""
        lhs, rhs = np.broadcast_arrays(np.asarray(self.lhs, float), np.asarray(self.rhs, float))
        with np.errstate(divide="ignore", invalid="ignore"):
            return rhs / lhs

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready: the statement, ``holds``, ``worst`` (max lhs − rhs), ``samples`` and ``closest_ratio``,
        the least rhs/lhs over the samples whose sides are both positive (1: the bound is met with equality
        somewhere; a large value: loose everywhere)."""
        lhs, rhs = np.broadcast_arrays(self.lhs, self.rhs)
        pos = (lhs > 0) & (rhs > 0)
        closest = float(np.min(rhs[pos] / lhs[pos])) if np.any(pos) else float("nan")
        return {"name": self.name, "statement": self.statement, "holds": self.holds, "worst": self.worst,
                "atol": float(self.atol), "samples": int(lhs.size), "closest_ratio": closest}
