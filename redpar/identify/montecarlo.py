"""The identification's uncertainty checked by Monte Carlo: noise-only replicas of one excitation.

:func:`clean_run` and :func:`synthetic_record` make the record the rig would log if it tracked an
excitation exactly with a known plant: the end point follows the designed q(t), the joint torques are the
plant's inverse dynamics τ = J(JᵀJ)⁻¹ Y(q, q̇, q̈) π (the model's task force, minimum-norm distributed; the
null-space part is invisible to the motion), and the encoder angles are quantised at the joint resolution
2π/(cpr·N) with a random phase per joint and seed — the noise of a motor-side encoder, uniform of variance
Δ²/12, different for every seed while the motion stays the same.  :func:`monte_carlo` identifies each
replica and compares the spread of the estimates with the σ each estimate reports
(:mod:`redpar.identify.estimate`): the spread is what σ claims to be.

Used by tests/test_identify_uncertainty.py and ``python -m benchmarks identify_sigma``.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

from ..params import DriveParams, RobotParams
from . import data as dat
from . import estimate as est
from . import regressor as reg
from .excitation import Excitation

__all__ = ["CleanRun", "clean_run", "encoder_step", "monte_carlo", "synthetic_record"]


def encoder_step(drive: DriveParams) -> float:
    """The joint-angle resolution Δ = 2π/(cpr·N) [rad] of a motor-side encoder (2.5e-4 rad by default)."""
    return float(2.0 * np.pi / (float(drive.encoder_cpr) * float(drive.gear_ratio)))


class CleanRun(NamedTuple):
    """An excitation tracked exactly by a plant: ``t`` (n,) s on the 1 kHz grid, ``theta`` (n, 3) rad the
    joint angles, ``tau`` (n, 3) N·m the minimum-norm joint torques of the plant's inverse dynamics."""

    t: np.ndarray
    theta: np.ndarray
    tau: np.ndarray


def clean_run(exc: Excitation, robot: RobotParams, pi: np.ndarray) -> CleanRun:
    """The noise-free :class:`CleanRun` of ``exc`` on the plant with standard parameters ``pi`` (28,)
    (:mod:`~redpar.identify.regressor`: friction and rotor inertia included) and geometry ``robot``."""
    import jax
    import jax.numpy as jnp

    from .. import model_jax as mj

    t = np.arange(int(round(exc.duration_s * dat.SAMPLE_RATE_HZ)) + 1) / dat.SAMPLE_RATE_HZ
    q, qd, qdd = exc.sample(t)
    force = np.einsum("nij,j->ni", np.asarray(reg.regressor_batch(robot, q, qd, qdd)), np.asarray(pi, float))
    qj = jnp.asarray(q)
    theta = np.asarray(jax.vmap(lambda x: mj.inverse_kinematics(robot, x)[0])(qj))
    jac = jax.vmap(lambda x: mj.jacobian_active(robot, x))(qj)
    return CleanRun(t, theta, np.asarray(jax.vmap(mj.min_norm_distribution)(jac, jnp.asarray(force))))


def synthetic_record(clean: CleanRun, step: float, seed: int, source: str = "synthetic") -> dat.Record:
    """One noisy replica: the clean angles quantised at ``step`` [rad] with a phase drawn from
    ``numpy.random.default_rng(seed)`` per joint (uniform in [0, step)); torques exact."""
    phase = np.random.default_rng(seed).uniform(0.0, step, 3)
    theta = step * np.round((clean.theta + phase) / step) - phase
    return dat.Record(clean.t, theta, clean.tau, np.zeros(clean.t.size, bool), f"{source} (seed {seed})")


def monte_carlo(exc: Excitation, truth: Any, prior: Any, seeds: Any, *,
                free: tuple[str, ...] = est.DEFAULT_FREE,
                min_joint_speed: float = dat.DEFAULT_MIN_JOINT_SPEED,
                cutoff_hz: float = dat.DEFAULT_CUTOFF_HZ) -> dict[str, Any]:
    """Identify one replica per seed of ``exc`` on the plant ``truth`` (a :class:`~redpar.identify.pipeline.
    Prior`: robot, drive, friction) about ``prior``, by :func:`~redpar.identify.estimate.least_squares` with
    the Newey–West σ.  Returns ``names``; per seed ``values``, ``sigma`` (sandwich), ``sigma_iid``
    (independent rows), each (n_seeds, p), and ``cov`` (n_seeds, p, p); ``truth`` (p,); ``fitted`` samples
    per replica; ``lags``."""
    idx = [reg.param_index(n) for n in free]
    clean = clean_run(exc, truth.robot, truth.pi)
    step = encoder_step(truth.drive)
    out: dict[str, list[Any]] = {"values": [], "sigma": [], "sigma_iid": [], "cov": []}
    fitted = 0
    lags = est.hac_lags(cutoff_hz, dat.SAMPLE_RATE_HZ)
    for seed in seeds:
        s = dat.prepare([synthetic_record(clean, step, int(seed))], prior.robot, cutoff_hz=cutoff_hz,
                        min_joint_speed=min_joint_speed)
        y, force = est.stack(s, prior.robot)
        e = est.least_squares(y, force, prior.pi, free, index=est.sample_index(s, lags=lags), lags=lags)
        out["values"].append(e.values)
        out["sigma"].append(e.sigma)
        out["sigma_iid"].append(e.sigma_iid)
        out["cov"].append(e.cov)
        fitted = int(s.fit.sum())
    res: dict[str, Any] = {k: np.asarray(v) for k, v in out.items()}
    res.update(names=tuple(free), truth=np.asarray(truth.pi)[idx], fitted=fitted, lags=lags)
    return res
