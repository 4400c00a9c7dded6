"""The model over a batch of poses in plain NumPy: the baseline :func:`redpar.model_jax.model_terms_batch`
is timed against, written with the same care (and checked against it, ``tests/test_model_batch.py`` and
every run of ``python -m benchmarks model``).

Same quantities, same closed forms, same layout as :class:`redpar.model_jax.WorkspaceTerms`: the
algebraic inverse kinematics (one square root and one division per arm, atan2 only for the two angle
outputs), J and J_α from the unit vectors (eqs. (13)–(14)), their time derivatives in closed form, the
entries of M̂ and Ĉ written out over the arms' 2×2 blocks (eqs. (2), (10)–(11)), and the singularity
margins from the closed-form eigenvalues of the 2×2 Gram matrices UᵀU and JᵀJ — no ``np.linalg``, no
einsum over stacked matrices.  Arrays are structure-of-arrays with the arm axis first, (3, n), so every
operation runs over contiguous rows; the batch is processed in chunks of ``chunk`` poses, so that the
intermediates stay in cache (NumPy evaluates one operation at a time and would otherwise stream every
intermediate of 10⁶ poses through memory, where XLA fuses them into one kernel).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from redpar.model_jax import SINGULAR_TOL

__all__ = ["FIELDS", "model_terms_numpy"]

#: The outputs, named as the fields of :class:`redpar.model_jax.WorkspaceTerms`.
FIELDS: tuple[str, ...] = (
    "theta", "alpha", "j_x", "j_y", "j_alpha_x", "j_alpha_y", "jd_x", "jd_y", "jd_alpha_x", "jd_alpha_y",
    "mass_xx", "mass_xy", "mass_yy", "coriolis_xx", "coriolis_xy", "coriolis_yx", "coriolis_yy",
    "sin_alpha", "sigma_min_u", "sigma_min_j", "cond_j", "valid",
)
_PER_ARM = {"theta", "alpha", "j_x", "j_y", "j_alpha_x", "j_alpha_y", "jd_x", "jd_y", "jd_alpha_x",
            "jd_alpha_y", "sin_alpha"}


def _sum3(a: np.ndarray) -> np.ndarray:
    """Σ over the arm axis of a (3, n) array (three row additions)."""
    return a[0] + a[1] + a[2]


def _sym2_min_max(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Closed-form eigenvalues (λ_min, λ_max) of [[a, b], [b, c]] (n,) each."""
    mean = 0.5 * (a + c)
    half = 0.5 * (a - c)
    rad = np.sqrt(half * half + b * b)
    return mean - rad, mean + rad


def _chunk(p: Any, x: np.ndarray, y: np.ndarray, xd: np.ndarray, yd: np.ndarray,
           out: dict[str, np.ndarray], sl: slice) -> None:
    """The model at the poses (x, y) [m] with velocities (xd, yd) [m/s], (n,) each, written into
    ``out[name][..., sl]``."""
    l1, l2 = float(p.proximal_length), float(p.distal_length)
    inv_l1, inv_l2 = 1.0 / l1, 1.0 / l2
    base = np.asarray(p.base_positions, dtype=np.float64)
    s = np.asarray(p.working_mode, dtype=np.float64)[:, None]
    # -- inverse kinematics (6)–(9), algebraic: v = (cos γ/d) r + s (sin γ/d) r⊥
    rx = x - base[:, 0:1]  # (3, n): C − A_i
    ry = y - base[:, 1:2]
    d2 = rx * rx + ry * ry
    inv_d2 = 1.0 / d2
    cg = (d2 + (l1 * l1 - l2 * l2)) * (0.5 * inv_l1) * inv_d2  # cos γ / d
    sg = inv_d2 - cg * cg
    np.maximum(sg, 0.0, out=sg)
    np.sqrt(sg, out=sg)
    sg *= s  # s·sin γ / d
    reach = (d2 > (l1 - l2) ** 2) & (d2 < (l1 + l2) ** 2)
    vx = cg * rx - sg * ry
    vy = cg * ry + sg * rx
    ux = (rx - l1 * vx) * inv_l2
    uy = (ry - l1 * vy) * inv_l2
    sin_a = sg * d2
    sin_a *= -inv_l2  # sin α = v × u
    cos_a = (cg * d2 - l1) * inv_l2  # cos α = v · u
    out["theta"][:, sl] = np.arctan2(vy, vx)
    out["alpha"][:, sl] = np.arctan2(sin_a, cos_a)
    # -- J rows u/(l1 sin α), J_α rows −(v/l2 + u/l1)/sin α (13)–(14)
    inv_s = 1.0 / sin_a
    k = inv_s * inv_l1
    jx, jy = ux * k, uy * k
    ax = -(vx * inv_l2 + ux * inv_l1) * inv_s
    ay = -(vy * inv_l2 + uy * inv_l1) * inv_s
    # -- their rates along (ẋ, ẏ): v̇ = θ̇ v⊥, u̇ = ψ̇ u⊥, (sin α)˙ = cos α α̇
    th_d = jx * xd + jy * yd
    al_d = ax * xd + ay * yd
    rate = cos_a * al_d * inv_s
    w = (th_d + al_d) * inv_s * inv_l1
    t = th_d * inv_s * inv_l2
    jdx = -w * uy - jx * rate
    jdy = w * ux - jy * rate
    jdax = t * vy + w * uy - ax * rate
    jday = -t * vx - w * ux - ay * rate
    # -- M_i entries (10) and the Christoffel C_i (11), h = −m2 l1 lc2 sin α
    m2 = np.asarray(p.distal_mass, dtype=np.float64)[:, None]
    lc2 = np.asarray(p.distal_com, dtype=np.float64)[:, None]
    i2 = np.asarray(p.distal_inertia, dtype=np.float64)[:, None]
    m22 = m2 * lc2 ** 2 + i2
    c12 = m2 * l1 * lc2
    m11_0 = (np.asarray(p.proximal_mass, dtype=np.float64) * np.asarray(p.proximal_com, dtype=np.float64) ** 2
             + np.asarray(p.proximal_inertia, dtype=np.float64)
             + np.asarray(p.actuator_inertia, dtype=np.float64))[:, None] + m2 * l1 * l1 + m22
    m12 = m22 + c12 * cos_a
    m11 = m11_0 + 2.0 * c12 * cos_a
    me = float(p.end_effector_mass)
    # -- M̂ = Σ_i Ŵ_iᵀ M_i Ŵ_i + m_e I (2), entry by entry
    r0x, r0y = m11 * jx + m12 * ax, m11 * jy + m12 * ay
    r1x, r1y = m12 * jx + m22 * ax, m12 * jy + m22 * ay
    out["mass_xx"][sl] = _sum3(jx * r0x + ax * r1x) + me
    out["mass_xy"][sl] = _sum3(jx * r0y + ax * r1y)
    out["mass_yy"][sl] = _sum3(jy * r0y + ay * r1y) + me
    # -- Ĉ = Σ_i Ŵ_iᵀ (M_i Ẇ_i + C_i Ŵ_i) (2)
    h = -c12 * sin_a
    ha, hp, ht = h * al_d, h * (th_d + al_d), h * th_d
    c0x = m11 * jdx + m12 * jdax + ha * jx + hp * ax
    c0y = m11 * jdy + m12 * jday + ha * jy + hp * ay
    c1x = m12 * jdx + m22 * jdax - ht * jx
    c1y = m12 * jdy + m22 * jday - ht * jy
    out["coriolis_xx"][sl] = _sum3(jx * c0x + ax * c1x)
    out["coriolis_xy"][sl] = _sum3(jx * c0y + ax * c1y)
    out["coriolis_yx"][sl] = _sum3(jy * c0x + ay * c1x)
    out["coriolis_yy"][sl] = _sum3(jy * c0y + ay * c1y)
    for name, val in (("j_x", jx), ("j_y", jy), ("j_alpha_x", ax), ("j_alpha_y", ay), ("jd_x", jdx),
                      ("jd_y", jdy), ("jd_alpha_x", jdax), ("jd_alpha_y", jday)):
        out[name][:, sl] = val
    # -- margins: |sin α_i|, σ_min(U), σ_min(J), cond(J) from the 2×2 Gram matrices
    abs_s = np.abs(sin_a)
    out["sin_alpha"][:, sl] = abs_s
    lo_u, _ = _sym2_min_max(_sum3(ux * ux), _sum3(ux * uy), _sum3(uy * uy))
    sig_u = np.sqrt(np.maximum(lo_u, 0.0))
    out["sigma_min_u"][sl] = sig_u
    lo, hi = _sym2_min_max(_sum3(jx * jx), _sum3(jx * jy), _sum3(jy * jy))
    out["sigma_min_j"][sl] = np.sqrt(np.maximum(lo, 0.0))
    pos = lo > 0
    out["cond_j"][sl] = np.where(pos, np.sqrt(np.maximum(hi, 0.0) / np.where(pos, lo, 1.0)), np.inf)
    ok_s = abs_s >= SINGULAR_TOL
    out["valid"][sl] = (reach[0] & reach[1] & reach[2] & ok_s[0] & ok_s[1] & ok_s[2]
                        & (sig_u >= SINGULAR_TOL))


def model_terms_numpy(p: Any, q: np.ndarray, qd: np.ndarray, chunk: int = 4096) -> dict[str, np.ndarray]:
    """The model at n poses ``q`` (n, 2) [m] with velocities ``qd`` (n, 2) [m/s] for the robot ``p``
    (:class:`redpar.params.RobotParams`), as {field of WorkspaceTerms: array}: per-arm fields (n, 3)
    (column i is arm i, a transposed view of the (3, n) array computed), the rest (n,).

    ``chunk`` poses are evaluated at a time (0: all at once).  Like :func:`model_terms_batch`, no
    per-pose validation: ``valid`` marks the poses that are reachable and off the singularities;
    the values elsewhere mean nothing (they may be ±inf or NaN; NumPy's warnings are silenced).
    """
    q = np.asarray(q, dtype=np.float64)
    qd = np.asarray(qd, dtype=np.float64)
    n = q.shape[0]
    x, y = np.ascontiguousarray(q[:, 0]), np.ascontiguousarray(q[:, 1])
    xd, yd = np.ascontiguousarray(qd[:, 0]), np.ascontiguousarray(qd[:, 1])
    out = {name: np.empty((3, n) if name in _PER_ARM else (n,), dtype=bool if name == "valid" else np.float64)
           for name in FIELDS}
    step = n if chunk <= 0 else chunk
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        for i in range(0, n, max(step, 1)):
            sl = slice(i, min(i + step, n))
            _chunk(p, x[sl], y[sl], xd[sl], yd[sl], out, sl)
    return {k: (v.T if k in _PER_ARM else v) for k, v in out.items()}
