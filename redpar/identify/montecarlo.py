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

__all__ = ["DEFAULT_DEVIATION_M", "CleanRun", "clean_run", "encoder_step", "monte_carlo", "synthetic_record"]


#: RMS path deviation per axis [m] of the replicas (:func:`clean_run`): 0.3 mm, below the deploy loop's
#: measured tracking error (≤ 1.6 mm) and above the encoder step at C (≈ 45 µm).
DEFAULT_DEVIATION_M: float = 3e-4


def encoder_step(drive: DriveParams) -> float:
    """The joint-angle resolution Δ = 2π/(cpr·N) [rad] of a motor-side encoder (2.5e-4 rad by default)."""
    return float(2.0 * np.pi / (float(drive.encoder_cpr) * float(drive.gear_ratio)))


class CleanRun(NamedTuple):
    """An excitation tracked exactly by a plant: ``t`` (n,) s on the 1 kHz grid, ``theta`` (n, 3) rad the
    joint angles, ``tau`` (n, 3) N·m the minimum-norm joint torques of the plant's inverse dynamics."""

    t: np.ndarray
    theta: np.ndarray
    tau: np.ndarray


#: Frequencies [Hz] of the path deviation of :func:`clean_run`: incommensurate with every excitation
#: harmonic (0.2–2 Hz), so that no two periods of the excitation are tracked alike.
_DEVIATION_HZ = np.array([0.37, 0.83, 1.41, 2.29, 3.17])


def clean_run(exc: Excitation, robot: RobotParams, pi: np.ndarray, deviation_m: float = 0.0,
              seed: int = 0) -> CleanRun:
    """The noise-free :class:`CleanRun` of ``exc`` on the plant with standard parameters ``pi`` (28,)
    (:mod:`~redpar.identify.regressor`: friction and rotor inertia included) and geometry ``robot``.

    ``deviation_m`` > 0 adds a smooth path deviation of that RMS per axis [m] (sines at
    :data:`_DEVIATION_HZ` of random amplitude and phase from ``numpy.random.default_rng(seed)``), as the
    tracking error of a real loop does: a path tracked exactly repeats every period, so its quantisation
    error would repeat too — perfectly correlated across periods, which no real run is (the deploy loop's
    tracking error, ~1 mm, is twenty encoder steps at C).  The torques are those of the deviated path."""
    import jax
    import jax.numpy as jnp

    from .. import model_jax as mj

    t = np.arange(int(round(exc.duration_s * dat.SAMPLE_RATE_HZ)) + 1) / dat.SAMPLE_RATE_HZ
    q, qd, qdd = exc.sample(t)
    if deviation_m > 0:
        rng = np.random.default_rng(seed)
        w = 2 * np.pi * _DEVIATION_HZ
        amp = rng.normal(size=(2, w.size)) * deviation_m * np.sqrt(2.0 / w.size)
        ph = rng.uniform(0, 2 * np.pi, (2, w.size))
        arg = t[:, None, None] * w[None, None, :] + ph[None]
        # faded in and out over the first and last second, so that the run still starts and ends at rest
        fade = np.clip(np.minimum(t, t[-1] - t), 0.0, 1.0)[:, None]
        fade = fade**3 * (10 - 15 * fade + 6 * fade**2)  # smoothstep: C² at both ends
        dq = np.sum(amp * np.sin(arg), axis=-1)
        dqd = np.sum(amp * w * np.cos(arg), axis=-1)
        dqdd = -np.sum(amp * w**2 * np.sin(arg), axis=-1)
        f1 = np.gradient(fade[:, 0], t)[:, None]
        f2 = np.gradient(f1[:, 0], t)[:, None]
        q, qd, qdd = q + fade * dq, qd + fade * dqd + f1 * dq, qdd + fade * dqdd + 2 * f1 * dqd + f2 * dq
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
                cutoff_hz: float = dat.DEFAULT_CUTOFF_HZ, deviation_m: float = DEFAULT_DEVIATION_M
                ) -> dict[str, Any]:
    """Identify one replica per seed of ``exc`` on the plant ``truth`` (a :class:`~redpar.identify.pipeline.
    Prior`: robot, drive, friction) about ``prior``, by :func:`~redpar.identify.estimate.least_squares` with
    the Newey–West σ; each replica's path deviates from the design by ``deviation_m`` RMS (its own seed,
    :func:`clean_run`).  Returns ``names``; per seed ``values``, ``sigma`` (sandwich), ``sigma_iid``
    (independent rows), each (n_seeds, p), and ``cov`` (n_seeds, p, p); ``truth`` (p,); ``fitted`` samples
    per replica; ``lags``."""
    idx = [reg.param_index(n) for n in free]
    step = encoder_step(truth.drive)
    clean = clean_run(exc, truth.robot, truth.pi) if deviation_m <= 0 else None
    out: dict[str, list[Any]] = {"values": [], "sigma": [], "sigma_iid": [], "cov": []}
    fitted = 0
    lags = est.hac_lags(cutoff_hz, dat.SAMPLE_RATE_HZ)
    for seed in seeds:
        run = clean if clean is not None else clean_run(exc, truth.robot, truth.pi, deviation_m, int(seed))
        s = dat.prepare([synthetic_record(run, step, int(seed))], prior.robot, cutoff_hz=cutoff_hz,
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
