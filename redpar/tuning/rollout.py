"""The closed loop of :mod:`redpar.sim`, re-assembled from its public pieces with a
rematerialised tick, for reverse-mode gradients.

Why a second assembly of the loop (not of the model)
----------------------------------------------------
:func:`redpar.sim.simulate_batch` is one ``lax.scan`` whose body is private, so reverse mode
through it stores every intermediate of every tick (3000 ticks × 4 RK4 substeps × the model)
and compiles slowly.  Wrapping the tick in :func:`jax.checkpoint` keeps only the carry per tick
and recomputes the tick's internals in the backward pass.  That needs access to the tick, so
:func:`rollout` composes exactly the same public pieces the simulator exposes, in the same order
(:func:`~redpar.sim.measure_position`, :func:`~redpar.sim.estimator_update`, the controller,
the delay, :func:`~redpar.sim.saturate_torque`, :func:`~redpar.sim.plant_step`, the divergence
test).  The model is still only :mod:`redpar.model_jax`; the loop is checked against
:func:`redpar.sim.simulate_batch` trajectory-for-trajectory in ``tests/test_tuning.py`` (agreement
to 1e-10 m), so it is not an unchecked copy.

What it returns is a :class:`Rollout` — only what the tuning objective needs (positions, applied
and commanded torques, the divergence flag) — not a full :class:`~redpar.sim.Trajectory`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from .. import model_jax as mj
from .. import sim
from .._types import Array
from ..control import Controller
from ..params import RobotParams

__all__ = ["Rollout", "rollout", "rollout_batch"]

#: The simulator's divergence tolerance on |sin α_i| and σ_min(U) (redpar.sim, step 6).
_DIVERGENCE_EPS = 1e-6


class Rollout(NamedTuple):
    """One closed-loop run (a leading batch axis from :func:`rollout_batch`).

    ``q`` (T, 2) m true end point at t_k; ``tau_cmd`` (T, 3) N·m controller output at t_k;
    ``tau`` (T, 3) N·m applied torque on [t_k, t_k+1) before saturation (so that a
    torque-limit penalty sees the excess); ``diverged`` () bool.
    """

    q: Array
    tau_cmd: Array
    tau: Array
    diverged: Array


def _valid(robot: RobotParams, q: Array, qd: Array, max_speed: float) -> Array:
    finite = jnp.all(jnp.isfinite(q)) & jnp.all(jnp.isfinite(qd))
    qs = jnp.where(finite, q, 0.0)
    qds = jnp.where(finite, qd, 0.0)
    ok = mj.pose_valid(robot, qs, _DIVERGENCE_EPS, _DIVERGENCE_EPS)
    return finite & ok & (jnp.sum(qds * qds) < max_speed**2)


def rollout(controller: Controller, sc: sim.Scenario, config: sim.SimConfig, remat: bool = True) -> Rollout:
    """Run one scenario through the closed loop of :mod:`redpar.sim` (same tick, same order).

    Args:
        controller: e.g. :func:`redpar.control.smc_controller` (gains may be traced).
        sc: one :class:`~redpar.sim.Scenario` (no batch axis).
        config: the simulator's static settings (friction mode, substeps, delay, ...).
        remat: wrap the tick in :func:`jax.checkpoint` (reverse mode stores only the carry).
    """
    dt = config.dt
    drive = sc.plant.drive
    target = jnp.asarray(sc.target, jnp.float64)
    q0 = jnp.asarray(sc.q0, jnp.float64)
    qd0 = jnp.asarray(sc.qd0, jnp.float64)

    def measure(q: Array) -> Array:
        return sim.measure_position(sc.robot, drive, q, config.quantize)

    ok0 = _valid(sc.robot, q0, qd0, config.max_speed)
    init = (sim.PlantState(q0, qd0), sim.estimator_init(measure(q0)), controller.init(), jnp.zeros(3), ~ok0)

    def tick(carry: tuple[Any, ...], _: Array) -> tuple[tuple[Any, ...], tuple[Array, ...]]:
        st, est, ctrl, tau_prev, diverged = carry
        q_hat = measure(st.q)
        v_hat, est = sim.estimator_update(est, q_hat, sc.velocity_cutoff_hz, dt)
        tau_cmd, ctrl = controller.update(ctrl, q_hat, v_hat, target)
        cmd_ok = jnp.all(jnp.isfinite(tau_cmd))
        tau_cmd = jnp.where(cmd_ok, tau_cmd, 0.0)
        tau_in = tau_cmd if config.delay_steps == 0 else tau_prev
        tau_app = sim.saturate_torque(drive, tau_in)[0] if config.saturate else tau_in
        new = sim.plant_step(sc.robot, sc.plant, st, tau_app, dt, config.friction, config.substeps)
        ok = _valid(sc.robot, new.q, new.qd, config.max_speed) & cmd_ok
        div = diverged | ~ok
        new = sim.PlantState(jnp.where(div, st.q, new.q), jnp.where(div, st.qd, new.qd))
        return (new, est, ctrl, tau_cmd, div), (st.q, tau_cmd, tau_in)

    body: Callable[..., Any] = jax.checkpoint(tick) if remat else tick
    final, (q, tau_cmd, tau) = jax.lax.scan(body, init, jnp.arange(config.steps))
    return Rollout(q=q, tau_cmd=tau_cmd, tau=tau, diverged=final[4])


def rollout_batch(
    controller: Controller, scenarios: sim.Scenario, config: sim.SimConfig, remat: bool = True
) -> Rollout:
    """:func:`rollout` ``vmap``-ed over a batch of scenarios (leading axis on every leaf)."""
    return jax.vmap(lambda s: rollout(controller, s, config, remat))(scenarios)
