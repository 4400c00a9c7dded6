"""Elementwise numerics of the model: guarded division and square root, a fusible atan2, the sum over
and the broadcast along the arm axis, 2×2 solves and eigenvalues, and the materialisation of shared
intermediates.

Everything is written for component arrays (any common broadcast shape; per-arm quantities carry
the arm axis, size 3, first) and is NaN-free: inputs to divisions and square roots are guarded with
a "double where", which keeps gradients finite too.  Private: the public names are re-exported by
:mod:`redpar.kernels`.
"""

from __future__ import annotations

from typing import TypeVar

import jax
import jax.numpy as jnp
import numpy as np

import redpar._jaxcfg  # noqa: F401  (float64 before any array)

from ._types import Array

_T = TypeVar("_T")


@jax.custom_jvp
def sum_arms(x: Array) -> Array:
    """Σ over the leading arm axis (size 3) of ``x`` (3, *S), as explicit adds: (S).

    Reductions over tiny axes are written out by hand throughout the model: XLA:CPU hands
    reductions to a library kernel, which breaks the elementwise fusion and materialises
    intermediates when the model is vmapped over many poses.  The tangent is a ``sum`` all the
    same: reverse mode transposes it into a broadcast, where the slices' transpose (pads) makes
    XLA:CPU re-evaluate the cotangent once per pad inside its fused kernels, compounding through
    the model (see :func:`arms`).
    """
    return x[0] + x[1] + x[2]


@sum_arms.defjvp
def _sum_arms_jvp(primals: tuple[Array], tangents: tuple[Array]) -> tuple[Array, Array]:
    (x,), (t,) = primals, tangents
    return sum_arms(x), jnp.sum(t, axis=0)


@jax.custom_jvp
def arms(x: Array) -> Array:
    """``x`` (S) broadcast along a new leading arm axis: (3, *S).

    Per-pose quantities that meet per-arm ones go through this rather than implicit
    broadcasting, for reverse mode: the tangent is a stack, which transposes into a sum of
    three slices (elementwise); a broadcast transposes into a reduction, which XLA:CPU fuses
    into the elementwise kernels that use it and re-evaluates per element (the closed loop's
    gradient runs an order of magnitude slower).  The value is a plain broadcast (a stack here
    slows the forward pass).  Same values either way.
    """
    return jnp.broadcast_to(x, (3, *jnp.shape(x)))


@arms.defjvp
def _arms_jvp(primals: tuple[Array], tangents: tuple[Array]) -> tuple[Array, Array]:
    (x,), (t,) = primals, tangents
    return arms(x), jnp.stack([t, t, t])


def safe_div(num: Array, den: Array) -> Array:
    """num/den, 0 where den is 0 (double-where: finite gradients too)."""
    ok = den != 0
    return jnp.where(ok, num / jnp.where(ok, den, 1.0), 0.0)


def reciprocal(x: Array) -> Array:
    """1/x, 0 where x == 0 (double-where: finite values and gradients at invalid poses).

    The model divides only through this (once per quantity) and multiplies by the result:
    XLA treats a division as expensive and will not duplicate it into several fusions, so
    fewer divisions means fewer kernels and less memory traffic when vmapped.
    """
    ok = x != 0
    return jnp.where(ok, 1.0 / jnp.where(ok, x, 1.0), 0.0)


def safe_sqrt(x: Array) -> Array:
    """√x, 0 where x ≤ 0 (double-where)."""
    ok = x > 0
    return jnp.where(ok, jnp.sqrt(jnp.where(ok, x, 1.0)), 0.0)


# Cephes' rational minimax approximation of atan on [−tan(π/8), tan(π/8)] (relative error
# ≈ 1e-16): atan(w) = w + w·z·P(z)/Q(z), z = w².
_ATAN_P = (-8.750608600031904122785e-1, -1.615753718733365076637e1, -7.500855792314704667340e1,
           -1.228866684490136173410e2, -6.485021904942025371773e1)
_ATAN_Q = (2.485846490142306297962e1, 1.650270098316988542046e2, 4.328810604912902668951e2,
           4.853903996359136964868e2, 1.945506571482613964425e2)
_TAN_PI_8 = 0.41421356237309503


def atan2(y: Array, x: Array) -> Array:
    """atan2(y, x) ∈ [−π, π] [rad] (the conventions of ``jnp.arctan2``, signed zeros included), as
    elementwise polynomial arithmetic with one range reduction and two divisions; any common shape.

    XLA:CPU lowers float64 ``atan2`` to a scalar kernel it cannot fuse or vectorise, several times
    the cost of this.  Agrees with ``jnp.arctan2`` to ≈ 2 ulp; its derivative is the rational's,
    equal to the exact one to ≈ 1e-15 relative.  atan2(0, 0) = 0 (±0, ±π for signed zeros, as the
    C library).
    """
    ax, ay = jnp.abs(x), jnp.abs(y)
    hi = jnp.maximum(ax, ay)
    lo = jnp.minimum(ax, ay)
    big = lo > _TAN_PI_8 * hi  # atan(lo/hi) > π/8: reduce by atan((t − 1)/(t + 1)) = atan t − π/4
    num = jnp.where(big, lo - hi, lo)
    den = jnp.where(big, lo + hi, hi)
    w = safe_div(num, den)
    z = w * w
    pz = (((_ATAN_P[0] * z + _ATAN_P[1]) * z + _ATAN_P[2]) * z + _ATAN_P[3]) * z + _ATAN_P[4]
    qz = ((((z + _ATAN_Q[0]) * z + _ATAN_Q[1]) * z + _ATAN_Q[2]) * z + _ATAN_Q[3]) * z + _ATAN_Q[4]
    a = w + w * (z * pz / qz)
    a = jnp.where(big, a + 0.25 * np.pi, a)  # atan(lo/hi) ∈ [0, π/4]
    a = jnp.where(ay > ax, 0.5 * np.pi - a, a)
    a = jnp.where(jnp.signbit(x), np.pi - a, a)
    return jnp.copysign(a, y)


def sym2_eigvals(a: Array, b: Array, c: Array) -> tuple[Array, Array]:
    """Eigenvalues (λ_min, λ_max) of the symmetric 2×2 matrix [[a, b], [b, c]], in closed form."""
    mean = 0.5 * (a + c)
    rad = safe_sqrt((0.5 * (a - c)) ** 2 + b**2)
    return mean - rad, mean + rad


def solve2(a: Array, b: Array, c: Array, d: Array, r0: Array, r1: Array) -> tuple[Array, Array]:
    """Solve [[a, b], [c, d]] (x0, x1) = (r0, r1) by Cramer's rule, in components of any common shape.

    Returns (0, 0) where the determinant is exactly 0 (no NaN; there the system has no unique
    solution and the caller's validity mask is False).
    """
    inv_det = reciprocal(a * d - b * c)
    return (d * r0 - b * r1) * inv_det, (a * r1 - c * r0) * inv_det


def min_norm_entries(jx: Array, jy: Array, fx: Array, fy: Array) -> Array:
    """τ = J (JᵀJ)⁻¹ F, the minimum-norm solution of Jᵀτ = F (eqs. (17)–(18)), in components.

    Args:
        jx, jy: the columns of J (3, *S) [rad/m] (row i: arm i).
        fx, fy: the task force F (S) [N].

    Returns:
        τ (3, *S) [N·m].
    """
    a = sum_arms(jx * jx)
    b = sum_arms(jx * jy)
    c = sum_arms(jy * jy)
    x0, x1 = solve2(a, b, b, c, fx, fy)
    return jx * arms(x0) + jy * arms(x1)


def _materialize_leaf(x: Array) -> Array:
    if not jnp.issubdtype(jnp.result_type(x), jnp.floating):
        return x
    # x + (−0) == x exactly for every x (±0, ±inf and NaN included); XLA keeps the reduction
    # as its own kernel, so x is computed once and read by its consumers
    return jnp.sum(jnp.stack([x, jnp.full_like(x, -0.0)]), axis=0)


def once(split: bool, tree: _T) -> _T:
    """Each floating leaf of ``tree`` computed once by XLA:CPU when ``split`` (else ``tree`` as it is).

    A sum with −0 over a new axis of size 2, a reduction, which XLA:CPU without multi-output fusion
    does not duplicate into every consumer (``redpar.sim.CompileOptions.materialise`` chooses it for
    the closed loop).  Changes no value, nor gradient.
    """
    return jax.tree_util.tree_map(_materialize_leaf, tree) if split else tree


#: Marks a value to be kept as one by XLA's early passes (no value changes).
barrier = jax.lax.optimization_barrier
