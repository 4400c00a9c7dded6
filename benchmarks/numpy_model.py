"""A plain NumPy-vectorised implementation of the model's per-pose quantities: the baseline
the JAX model is timed against (and checked against, so the baseline is itself correct).

Same quantities as :func:`benchmarks.bench_model.full_model`: IK angles, J, W, Ẇ, M̂, Ĉ and the
singularity margins, for N poses at once; arrays are (N, ...).
"""

from __future__ import annotations

import numpy as np


def full_model_numpy(p, q: np.ndarray, qd: np.ndarray) -> dict[str, np.ndarray]:
    l1 = float(p.proximal_length)
    l2 = float(p.distal_length)
    a = np.asarray(p.base_positions)
    s = np.asarray(p.working_mode)
    r = q[:, None, :] - a[None]  # (N, 3, 2)
    d2 = np.sum(r * r, axis=-1)
    d = np.sqrt(d2)
    cg = (d2 + l1**2 - l2**2) / (2 * l1 * d)
    sg = s * np.sqrt(np.clip(1 - cg**2, 0, None))
    e = r / d[..., None]
    ep = np.stack([-e[..., 1], e[..., 0]], -1)
    v = cg[..., None] * e + sg[..., None] * ep
    u = (r - l1 * v) / l2
    sa = v[..., 0] * u[..., 1] - v[..., 1] * u[..., 0]
    ca = np.sum(v * u, -1)
    theta = np.arctan2(v[..., 1], v[..., 0])
    alpha = np.arctan2(sa, ca)
    jac = u / (l1 * sa[..., None])
    jac_a = -(v / l2 + u / l1) / sa[..., None]
    thd = np.einsum("nij,nj->ni", jac, qd)
    ald = np.einsum("nij,nj->ni", jac_a, qd)
    psid = thd + ald
    up = np.stack([-u[..., 1], u[..., 0]], -1)
    vp = np.stack([-v[..., 1], v[..., 0]], -1)
    rate = (ca * ald / sa)[..., None]
    jd = psid[..., None] * up / (l1 * sa[..., None]) - jac * rate
    jad = -(thd[..., None] * vp / l2 + psid[..., None] * up / l1) / sa[..., None] - jac_a * rate
    m2, lc2, i2 = np.asarray(p.distal_mass), np.asarray(p.distal_com), np.asarray(p.distal_inertia)
    m22 = m2 * lc2**2 + i2
    m12 = m22 + m2 * l1 * lc2 * ca
    m11 = (np.asarray(p.proximal_mass) * np.asarray(p.proximal_com) ** 2 + np.asarray(p.proximal_inertia)
           + m2 * l1**2 + 2 * m2 * l1 * lc2 * ca + m22 + np.asarray(p.actuator_inertia))
    r0 = m11[..., None] * jac + m12[..., None] * jac_a
    r1 = m12[..., None] * jac + m22[..., None] * jac_a
    mass = np.einsum("nik,nil->nkl", jac, r0) + np.einsum("nik,nil->nkl", jac_a, r1)
    mass += float(p.end_effector_mass) * np.eye(2)
    h = -m2 * l1 * lc2 * sa
    c0 = (m11[..., None] * jd + m12[..., None] * jad + (h * ald)[..., None] * jac
          + (h * psid)[..., None] * jac_a)
    c1 = m12[..., None] * jd + m22[..., None] * jad - (h * thd)[..., None] * jac
    cor = np.einsum("nik,nil->nkl", jac, c0) + np.einsum("nik,nil->nkl", jac_a, c1)
    ju = np.einsum("nik,nil->nkl", u, u)
    sig_u = np.sqrt(np.linalg.eigvalsh(ju)[:, 0].clip(0))
    jj = np.einsum("nik,nil->nkl", jac, jac)
    ev = np.linalg.eigvalsh(jj).clip(0)
    sj = np.sqrt(ev)
    return {
        "theta": theta, "alpha": alpha, "W": np.concatenate([jac, jac_a], 1),
        "Wdot": np.concatenate([jd, jad], 1), "M": mass, "C": cor, "sin_alpha": np.abs(sa),
        "sigma_min_u": sig_u, "sigma_min_j": sj[:, 0], "cond_j": sj[:, 1] / sj[:, 0],
    }
