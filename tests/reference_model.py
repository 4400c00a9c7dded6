"""An independent route to the robot's kinematics and energy, for cross-checking model_jax.

Nothing here is shared with redpar.model_jax: angles come from docs/model.md's trigonometric
formulas (eqs. (6)–(9) with acos/atan2, equal links only), link centres of mass and angular
rates are written directly from the angles, and dynamics come from autodiff of the energy.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def ik_spec(p, q):
    """θ_i = φ_i + s_i acos(d_i/2L), α_i = −2 s_i acos(d_i/2L)  (docs/model.md §2, l1 = l2 = L)."""
    L = p.proximal_length
    r = q[None, :] - p.base_positions
    d = jnp.sqrt(jnp.sum(r**2, axis=-1))
    phi = jnp.arctan2(r[:, 1], r[:, 0])
    g = jnp.arccos(d / (2 * L))
    return phi + p.working_mode * g, -2 * p.working_mode * g


def link_points(p, q):
    """Centres of mass of the six links and the end point, from the angles of ik_spec."""
    th, al = ik_spec(p, q)
    L = p.proximal_length
    a = p.base_positions
    v = jnp.stack([jnp.cos(th), jnp.sin(th)], -1)
    u = jnp.stack([jnp.cos(th + al), jnp.sin(th + al)], -1)
    c1 = a + p.proximal_com[:, None] * v
    c2 = a + L * v + p.distal_com[:, None] * u
    return c1, c2, th, th + al


def kinetic_energy_direct(p, q, qd):
    """Σ ½ m |ṗ_com|² + ½ I ω² over the six links, + ½ m_e |q̇|², + ½ I_act θ̇²."""
    (c1, c2, th, psi), (c1d, c2d, thd, psid) = jax.jvp(lambda x: link_points(p, x), (q,), (qd,))
    t = 0.5 * jnp.sum(p.proximal_mass * jnp.sum(c1d**2, -1) + p.proximal_inertia * thd**2)
    t += 0.5 * jnp.sum(p.distal_mass * jnp.sum(c2d**2, -1) + p.distal_inertia * psid**2)
    t += 0.5 * jnp.sum(p.actuator_inertia * thd**2)
    return t + 0.5 * p.end_effector_mass * jnp.sum(qd**2)


def potential_energy_direct(p, q):
    """−Σ m g·p_com − m_e g·q (in-plane gravity)."""
    c1, c2, _, _ = link_points(p, q)
    g = p.gravity
    return -(jnp.sum(p.proximal_mass * (c1 @ g)) + jnp.sum(p.distal_mass * (c2 @ g))
             + p.end_effector_mass * (q @ g))


def mass_matrix_energy(p, q):
    """M̂ as the Hessian in q̇ of the direct kinetic energy."""
    return jax.hessian(lambda qd: kinetic_energy_direct(p, q, qd))(jnp.zeros(2))


def velocity_terms_lagrange(p, q, qd):
    """Ĉ(q, q̇) q̇ from Lagrange's equations: d/dt(∂T/∂q̇) − ∂T/∂q with q̈ = 0."""
    dT_dqd = lambda x: jax.grad(kinetic_energy_direct, argnums=2)(p, x, qd)
    mdot_qd = jax.jvp(dT_dqd, (q,), (qd,))[1]
    dT_dq = jax.grad(kinetic_energy_direct, argnums=1)(p, q, qd)
    return mdot_qd - dT_dq
