"""The gain-schedule document's fixed vocabulary, shared by its JAX side (:mod:`redpar.tuning.schedule`, which
tunes and writes schedules) and its JAX-free side (:mod:`redpar.deploy.schedule_np`, which reads and evaluates
them for the deploy loop): one definition, imported by both layers (neither may import the other).

A schedule is Λ, K and β (per axis) as ``base · exp(Σ_ij c_ij B_i(u) B_j(v))`` over a box domain, with
``B`` the clamped cubic B-splines on uniform knots and (u, v) the target position scaled to [0, 1]².
"""

from __future__ import annotations

__all__ = ["BASIS", "DEGREE", "DOMAIN_TOL_M", "FIELDS"]

#: The basis name written in (and required of) a ``schedule`` document.
BASIS = "cubic_bspline"
#: Degree of the B-splines.
DEGREE = 3
#: The scheduled gains, in the order of the coefficient array's first axis.
FIELDS: tuple[str, ...] = ("lam", "k", "beta")
#: A target this far outside the domain [m] still counts as inside (rounding of a boundary point).
DOMAIN_TOL_M = 1e-12
