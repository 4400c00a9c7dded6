"""``redpar reproduce``: the paper's two experiments (Section IV) in the simulated plant.

What is run (docs/model.md §8)
------------------------------
- PD (16)–(18), K_p = 110 I, K_v = 5 I, to X_d = (0.3, 0.15) m, and SMC (26) with tanh(β·),
  Λ = 7.5 I, K = 8 I, to X_d = (0.3, 0.1) m, at 1 kHz, each from ``n_poses`` (default 8) fixed
  start poses q0 = X_d + r(cos φ_k, sin φ_k), φ_k = 2πk/n, r = 0.05 m, at rest.
- The plant: :class:`~redpar.params.PlantParams.default` (rotor inertia N²J_m, encoder
  quantisation, torque limits) with **stick–slip** Coulomb + viscous friction at the default
  :class:`~redpar.params.FrictionParams`; velocity from the 100 Hz filtered difference
  (:mod:`redpar.sim`); ``delay_steps = 0`` — the reading, the law and the DAC write happen inside
  one 1 ms tick (the s626 loop computes in well under a tick), so the torque computed from the
  sample at t_k is held on [t_k, t_k+1).  3 s per run; 4 RK4 substeps per tick.  The controller
  believes the robot with the nominal N²J_m (:func:`redpar.spec.controller_model`), as the tuned
  and the deployed controllers do.
- **β = 40 s/m, inside the β limit**: the limit every command reports
  (:func:`redpar.envelope.beta_limit`: no delay, the estimator above, the controller's model as
  the plant, least over the default export region) is 59.5 s/m for the paper's gains — 77.4 s/m
  at (0.3, 0.1) itself — and the envelope's bound with its 0.1 margin 53.5 s/m; β = 40 keeps a
  gain margin of 1.5 against the region's limit and ≈ 2 (6 dB) at the target.  Inside the limit
  the loop sticks at the edge of its own friction band, ≈ K_p/(KβΛ) = 1/22 of PD's.
- The β limit against the closed loop (``beta_sweep_linear_settings``): a sweep of β around the
  limit at the target with the limit's own settings (no friction, no quantisation, the plant the
  controller's model, no delay, the 100 Hz estimator) finds the first **chattering** β — a
  sustained oscillation of s = Λe + v̂ at the Nyquist frequency (:func:`chattering`: the RMS of its
  second difference over the last 0.25 s not below 0.99 of the 0.25 s before, and above
  :data:`CHATTER_FLOOR`) — within +1 % of the linear limit (measured: first at 1.005·β_max over 2 s).
  Below the limit the oscillation decays geometrically, above it grows until tanh saturates into a
  limit cycle; right at the limit the rate is zero, which a finite window resolves to ≈ 0.5 %.
  With the encoders quantised (500 counts per motor turn) the Nyquist-band RMS of s is ≈ 7e-3 m/s at
  every β from 0.95 to 4 × the limit — the quantisation-driven level, larger than the limit cycle
  itself — so the β sweep of the paper's plant (``beta_sweep``) shows torque variation that grows with
  Kβ·noise and with where the plant sticks, not the small-signal limit: its "chattering from β ≈ 60"
  is that noise, and its stick–slip plant's viscous friction only raises the limit.
- Steady-state error: mean of ‖q − X_d‖ over the last 0.5 s of each run (true position),
  averaged over the start poses.  Chattering: total variation of τ per second over the same
  window (N·m/s).  RMS torque: over the whole run and the three joints.
- The friction band: the set of poses where the joints' static friction can hold the law's
  task force at rest.  The forces static friction can supply form the zonotope
  Z = {Jᵀf : |f_i| ≤ τ_c,i} (J at the target); PD is held where K_p e ∈ Z, so its band is Z/K_p;
  SMC at rest applies −K tanh(βΛe), so its band is {e : K tanh(βΛe) ∈ Z} ≈ Z/(KβΛ).  The band's
  radius (largest ‖e‖ in it) grows in proportion to τ_c.
- Sweeps: β from 10 to 300 s/m (steady-state error and chattering against β, with the β limit
  marked) and friction 0–3× the default (both laws' errors with both bands' radii).

Every simulation of one law is a single call of one compiled batched simulator
(:func:`redpar.sim.make_batch_simulator`, with one gain set per scenario for the SMC), so the
whole reproduction compiles three programs (PD, SMC, the limit's sweep) and runs each once.
"""

from __future__ import annotations

import dataclasses
import itertools
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import click
import jax
import jax.numpy as jnp
import numpy as np
import scipy.spatial

import redpar._jaxcfg  # noqa: F401  (float64 before any array)

from . import control, sim
from . import envelope as env
from . import model_jax as mj
from ._cli_common import (
    check_number,
    check_output_dir,
    closed_loop_xla,
    emit_json,
    json_option,
    out_option,
    write_json,
)
from .errors import InvalidInputError
from .params import FrictionParams, PDGains, PlantParams, RobotParams, SMCGains
from .spec import controller_model

__all__ = [
    "PD_TARGET",
    "REPRO_BETA",
    "SMC_TARGET",
    "ReproSettings",
    "CHATTER_FLOOR",
    "band_radius",
    "chattering",
    "friction_band_vertices",
    "limit_sweep",
    "nyquist_rms",
    "register",
    "reproduce",
    "run_reproduction",
    "start_poses",
    "write_figures",
]

#: The paper's targets (Section IV) [m].
PD_TARGET: tuple[float, float] = (0.3, 0.15)
SMC_TARGET: tuple[float, float] = (0.3, 0.1)
#: β used for the reproduction [s/m] (see the module docstring for the analysis).
REPRO_BETA: float = 40.0
#: Largest ``redpar reproduce --beta`` [s/m]: the boundary layer 1/β is then 0.1 mm/s, far past the
#: 1 kHz stability limit (``beta_limit`` in reproduce.json), so a larger value only asks for divergence.
MAX_BETA: float = 1e4
#: A Nyquist-band RMS of s [m/s] below this is rounding, not an oscillation (the noise-free loop's level
#: inside the limit is ~1e-14 m/s; a limit cycle just above it ~1e-4 m/s).
CHATTER_FLOOR: float = 1e-9


@dataclasses.dataclass(frozen=True)
class ReproSettings:
    """What to run.  The defaults are the full reproduction; :meth:`quick` a reduced one on the
    same code path (for tests)."""

    n_poses: int = 8
    radius: float = 0.05
    duration: float = 3.0
    window_s: float = 0.5
    beta: float = REPRO_BETA
    beta_sweep: tuple[float, ...] = (10.0, 15.0, 20.0, 30.0, 40.0, 50.0, 60.0, 70.0, 80.0, 100.0, 150.0,
                                     200.0, 300.0)
    friction_scales: tuple[float, ...] = (0.0, 0.25, 0.5, 1.0, 1.5, 2.0, 2.5, 3.0)
    #: β / the β limit at the SMC target of the sweep with the limit's own settings
    limit_sweep: tuple[float, ...] = (0.97, 0.99, 0.995, 1.005, 1.01, 1.02, 1.05)
    limit_sweep_s: float = 2.0
    delay_steps: int = 0
    substeps: int = 4
    #: the closed loop's compile choices (the command passes those that suit its XLA flags)
    compile: sim.CompileOptions = sim.CompileOptions()

    @classmethod
    def quick(cls, **kw: Any) -> ReproSettings:
        """8 poses and 3 s runs as in the full run, but 4 β values and 3 friction scales."""
        base = dict(beta_sweep=(20.0, 40.0, 120.0, 300.0), friction_scales=(0.0, 1.0, 2.0),
                    limit_sweep=(0.99, 1.01))
        base.update(kw)
        return cls(**base)

    def sim_config(self) -> sim.SimConfig:
        """The simulator settings of the reproduction (stick–slip friction, 1 kHz)."""
        return sim.SimConfig(duration=self.duration, dt=1e-3, substeps=self.substeps,
                             delay_steps=self.delay_steps, friction="stick_slip", quantize=True,
                             saturate=True, compile=self.compile)

    def __post_init__(self) -> None:
        if not (isinstance(self.n_poses, int) and self.n_poses >= 1):
            raise InvalidInputError(f"n_poses must be a positive integer, got {self.n_poses!r}")
        if not (0 < self.radius < 0.1):
            raise InvalidInputError(f"radius must be in (0, 0.1) m, got {self.radius!r}")
        if not (self.duration > self.window_s > 0):
            raise InvalidInputError("need duration > window_s > 0")
        for b in (self.beta, *self.beta_sweep):
            if not (np.isfinite(b) and b > 0):
                raise InvalidInputError(f"β must be a positive number of s/m, got {b!r}")
        if any(not (np.isfinite(s) and s >= 0) for s in self.friction_scales):
            raise InvalidInputError(f"friction scales must be >= 0, got {self.friction_scales!r}")


# --------------------------------------------------------------------------- analysis


def start_poses(target: Sequence[float], n: int = 8, radius: float = 0.05) -> np.ndarray:
    """(n, 2) start poses X_d + r(cos φ_k, sin φ_k), φ_k = 2πk/n [m]."""
    phi = 2.0 * np.pi * np.arange(n) / n
    return np.asarray(target, float)[None, :] + radius * np.stack([np.cos(phi), np.sin(phi)], -1)


def friction_band_vertices(jac: Any, coulomb: Any) -> np.ndarray:
    """Vertices (counter-clockwise) of the zonotope Z = {Jᵀf : |f_i| ≤ τ_c,i} of task forces [N]
    that static friction can hold (J (3, 2), τ_c (3,) N·m): the convex hull of the 8 points
    Jᵀ(σ∘τ_c), σ ∈ {±1}³ (6 of them for three generators in general position)."""
    jac = np.asarray(jac, float)
    c = np.asarray(coulomb, float)
    pts = np.array([jac.T @ (np.array(s) * c) for s in itertools.product((-1.0, 1.0), repeat=3)])
    if not np.any(c > 0):
        return np.zeros((1, 2))
    return pts[scipy.spatial.ConvexHull(pts).vertices]


def band_radius(jac: Any, coulomb: Any, law: str, gains: PDGains | SMCGains) -> float:
    """Largest ‖e‖ [m] in the friction band of ``law`` ("pd": Z/K_p; "smc": K tanh(βΛe) ∈ Z).

    The squared norm of the (componentwise, odd, monotone, convex on e ≥ 0) map from force to
    e is convex, so its maximum over the zonotope is at a vertex.  An SMC whose K cannot beat
    friction (|F_j| ≥ K_j at a vertex) has an unbounded band: +inf.
    """
    v = friction_band_vertices(jac, coulomb)
    if law == "pd":
        e = v / np.asarray(gains.kp)[None, :]
    elif law == "smc":
        k = np.asarray(gains.k)[None, :]
        if np.any(np.abs(v) >= k):
            return float("inf")
        e = np.arctanh(v / k) / (np.asarray(gains.beta) * np.asarray(gains.lam))[None, :]
    else:
        raise InvalidInputError(f"law must be 'pd' or 'smc', got {law!r}")
    return float(np.max(np.linalg.norm(e, axis=-1)))


def nyquist_rms(s: np.ndarray, window: int) -> np.ndarray:
    """The RMS [m/s] of the Nyquist-band part of s (…, T, 2) over its last ``window`` ticks: the second
    difference Δ²s/4 (gain 1 at the Nyquist frequency, 0 at DC), summed over the axes."""
    d2 = np.diff(np.asarray(s)[..., -window - 2:, :], 2, axis=-2) / 4.0
    return np.sqrt(np.mean(np.sum(d2**2, axis=-1), axis=-1))


def chattering(s: np.ndarray, window: int, floor: float = CHATTER_FLOOR) -> np.ndarray:
    """Whether each run of s (…, T, 2) [m/s] chatters: its Nyquist-band RMS (:func:`nyquist_rms`) over the
    last ``window`` ticks is at least 0.99 of that over the ``window`` before (a sustained oscillation, not a
    decaying transient) and above ``floor`` (the level without any oscillation)."""
    s = np.asarray(s)
    last, before = nyquist_rms(s, window), nyquist_rms(s[..., :-window, :], window)
    return (last >= 0.99 * before) & (last > floor)


# --------------------------------------------------------------------------- the runs


def _scenarios(target: Sequence[float], poses: np.ndarray, robot: RobotParams,
               plants: Sequence[PlantParams]) -> sim.Scenario:
    return sim.stack_scenarios([sim.Scenario.make(target, q0, robot=robot, plant=pl)
                                for pl in plants for q0 in poses])


def _stack(objs: Sequence[Any]) -> Any:
    return jax.tree_util.tree_map(lambda *xs: jnp.stack([jnp.asarray(x) for x in xs]), *objs)


def _np(x: Any) -> np.ndarray:
    return np.asarray(x)


def _simulate(settings: ReproSettings, robot: RobotParams, plant: PlantParams, model: RobotParams
              ) -> tuple[Any, Any, np.ndarray, np.ndarray]:
    """The two batched runs: PD (the experiment at the default friction, then the friction sweep) and SMC
    (the experiment, the β sweep, the friction sweep; one gain set per scenario).  Returns (PD trajectories,
    SMC trajectories, PD start poses, SMC start poses)."""
    n, cfg = settings.n_poses, settings.sim_config()
    scales = tuple(settings.friction_scales)
    plants_f = [PlantParams(drive=plant.drive, friction=plant.friction.scaled(s)) for s in scales]
    smc_gains = SMCGains.paper(beta=settings.beta)
    poses_pd = start_poses(PD_TARGET, n, settings.radius)
    poses_smc = start_poses(SMC_TARGET, n, settings.radius)
    pd_run = sim.make_batch_simulator(control.pd_controller, cfg)
    tr_pd = pd_run(model, PDGains.paper(), _scenarios(PD_TARGET, poses_pd, robot, [plant, *plants_f]))
    betas = tuple(settings.beta_sweep)
    smc_list = [smc_gains] * n + [SMCGains.paper(beta=b) for b in betas for _ in range(n)] \
        + [smc_gains] * (n * len(scales))
    sc_smc = _scenarios(SMC_TARGET, poses_smc, robot, [plant] * (1 + len(betas)) + plants_f)
    smc_run = sim.make_batch_simulator(control.smc_controller, cfg, gains_batched=True)
    tr_smc = smc_run(model, _stack(smc_list), sc_smc)
    jax.block_until_ready((tr_pd.q, tr_smc.q))
    return tr_pd, tr_smc, poses_pd, poses_smc


def run_reproduction(settings: ReproSettings = ReproSettings(), robot: RobotParams | None = None,
                     plant: PlantParams | None = None) -> dict[str, Any]:
    """Run both experiments and the sweeps; return the results (JSON-ready parts under
    ``"json"``, trajectories for the figures under ``"traj"``)."""
    robot = RobotParams.paper() if robot is None else robot
    plant = PlantParams.default() if plant is None else plant
    t_start = time.perf_counter()
    n = settings.n_poses
    cfg = settings.sim_config()
    fr = plant.friction
    scales = tuple(settings.friction_scales)
    betas = tuple(settings.beta_sweep)
    pd_gains = PDGains.paper()
    smc_gains = SMCGains.paper(beta=settings.beta)
    model = controller_model(robot, plant.drive)  # the controller believes the robot with N²J_m
    tr_pd, tr_smc, poses_pd, poses_smc = _simulate(settings, robot, plant, model)
    t_sim = time.perf_counter() - t_start

    w, dt = settings.window_s, cfg.dt
    err_pd = _np(sim.steady_state_error(tr_pd, jnp.asarray(PD_TARGET), w, dt))
    err_smc = _np(sim.steady_state_error(tr_smc, jnp.asarray(SMC_TARGET), w, dt))
    tv_pd = _np(sim.total_variation(tr_pd.tau, dt, w))
    tv_smc = _np(sim.total_variation(tr_smc.tau, dt, w))
    rms_pd, rms_smc = _np(sim.rms_torque(tr_pd.tau)), _np(sim.rms_torque(tr_smc.tau))

    jac_pd = mj.jacobian_active(robot, jnp.asarray(PD_TARGET))
    jac_smc = mj.jacobian_active(robot, jnp.asarray(SMC_TARGET))
    coul = _np(fr.coulomb)
    r_pd = band_radius(jac_pd, coul, "pd", pd_gains)
    r_smc = band_radius(jac_smc, coul, "smc", smc_gains)
    lim = env.beta_limit(model, smc_gains, env.beta_points(env.default_region(robot), SMC_TARGET),
                         sample_period=dt, velocity_cutoff_hz=sim.DEFAULT_VELOCITY_CUTOFF_HZ)
    lsweep = limit_sweep(model, robot, plant, smc_gains, settings)

    sl = slice(0, n)
    nb = len(betas)
    beta_err = err_smc[n:n + n * nb].reshape(nb, n)
    beta_tv = tv_smc[n:n + n * nb].reshape(nb, n)
    f_pd = err_pd[n:].reshape(len(scales), n)
    f_smc = err_smc[n + n * nb:].reshape(len(scales), n)
    pd_mean, smc_mean = float(err_pd[sl].mean()), float(err_smc[sl].mean())
    out = {
        "pd": {
            "steady_state_error_m": pd_mean,
            "steady_state_error_per_pose_m": err_pd[sl].tolist(),
            "max_steady_state_error_m": float(err_pd[sl].max()),
            "rms_torque_Nm": float(rms_pd[sl].mean()),
            "chattering": float(tv_pd[sl].mean()),
            "band_radius_m": r_pd,
            "target_m": list(PD_TARGET),
            "gains": pd_gains.to_dict(),
            "stop_points_m": _np(tr_pd.q_final[sl]).tolist(),
        },
        "smc": {
            "steady_state_error_m": smc_mean,
            "steady_state_error_per_pose_m": err_smc[sl].tolist(),
            "max_steady_state_error_m": float(err_smc[sl].max()),
            "rms_torque_Nm": float(rms_smc[sl].mean()),
            "chattering": float(tv_smc[sl].mean()),
            "band_radius_m": r_smc,
            "target_m": list(SMC_TARGET),
            "gains": smc_gains.to_dict(),
            "beta": settings.beta,
            "stop_points_m": _np(tr_smc.q_final[sl]).tolist(),
        },
        "beta": settings.beta,
        "beta_limit": {**lim.to_dict(), "beta_inside_bound": bool(settings.beta <= min(lim.bound))},
        "beta_sweep_linear_settings": lsweep,
        "friction": fr.to_dict(),
        "start_poses_m": {"pd": poses_pd.tolist(), "smc": poses_smc.tolist()},
        "sim": {**cfg.to_dict(), "velocity_cutoff_hz": sim.DEFAULT_VELOCITY_CUTOFF_HZ,
                "window_s": w, "rotor_inertia_joint_kgm2": float(_np(plant.drive.reflected_inertia))},
        "beta_sweep": {
            "beta": list(betas),
            "steady_state_error_m": beta_err.mean(axis=1).tolist(),
            "chattering": beta_tv.mean(axis=1).tolist(),
            "band_radius_m": [band_radius(jac_smc, coul, "smc", SMCGains.paper(beta=b)) for b in betas],
        },
        "friction_sweep": {
            "scale": list(scales),
            "pd_steady_state_error_m": f_pd.mean(axis=1).tolist(),
            "pd_max_steady_state_error_m": f_pd.max(axis=1).tolist(),
            "smc_steady_state_error_m": f_smc.mean(axis=1).tolist(),
            "smc_max_steady_state_error_m": f_smc.max(axis=1).tolist(),
            "pd_band_radius_m": [r_pd * s for s in scales],
            "smc_band_radius_m": [band_radius(jac_smc, coul * s, "smc", smc_gains) for s in scales],
        },
        "acceptance": {
            "pd_error_at_least_1mm": bool(pd_mean >= 1e-3),
            "smc_at_most_tenth_of_pd": bool(smc_mean <= 0.1 * pd_mean),
        },
        "diverged": int(_np(tr_pd.diverged).sum() + _np(tr_smc.diverged).sum()),
        "seconds": {"simulation_incl_compile": round(t_sim, 2)},
    }
    first = jax.tree_util.tree_map(lambda x: _np(x)[sl], (tr_pd, tr_smc))
    return {"json": out, "traj": {"pd": first[0], "smc": first[1]}, "settings": settings}


def limit_sweep(model: RobotParams, robot: RobotParams, plant: PlantParams, gains: SMCGains,
                 settings: ReproSettings) -> dict[str, Any]:
    """The closed loop of :mod:`redpar.sim` with the β limit's own settings at the SMC target — no friction,
    no quantisation, the plant the controller's model, no delay, the default estimator — at β =
    ``settings.limit_sweep`` × the limit there, from one start pose 2 cm away: the first β that
    :func:`chattering` and its ratio to the limit (module docstring)."""
    fc = sim.DEFAULT_VELOCITY_CUTOFF_HZ
    at = env.beta_scale(model, gains, np.asarray([SMC_TARGET]), sample_period=1e-3, velocity_cutoff_hz=fc)[0]
    limit = float(at * np.asarray(gains.beta, float)[0])
    betas = [limit * r for r in settings.limit_sweep]
    cfg = sim.SimConfig(duration=settings.limit_sweep_s, dt=1e-3, substeps=settings.substeps, delay_steps=0,
                        friction="none", quantize=False, saturate=True, compile=settings.compile)
    bare = PlantParams(drive=plant.drive, friction=FrictionParams.none())
    q0 = start_poses(SMC_TARGET, 1, 0.02)[0]
    sc = sim.stack_scenarios([sim.Scenario.make(SMC_TARGET, q0, robot=robot, plant=bare) for _ in betas])
    run = sim.make_batch_simulator(control.smc_controller, cfg, gains_batched=True, check=False)
    tr = run(model, _stack([gains.replace(beta=np.full(2, b)) for b in betas]), sc)
    s = np.asarray(gains.lam)[None, None, :] * (_np(tr.q_est) - np.asarray(SMC_TARGET)) + _np(tr.qd_est)
    window = 250
    chat = chattering(s, window)
    first = next((b for b, c in zip(betas, chat, strict=True) if c), None)
    return {"limit_at_target_s_per_m": limit, "beta": betas, "beta_over_limit": list(settings.limit_sweep),
            "nyquist_rms_m_s": nyquist_rms(s, window).tolist(), "chattering": chat.tolist(),
            "first_chattering_beta": first, "first_over_limit": None if first is None else first / limit,
            "settings": "no friction, no quantisation, plant = the controller's model, no delay, "
                        f"estimator {fc:g} Hz, {settings.limit_sweep_s:g} s from 2 cm, window 0.25 s"}


# --------------------------------------------------------------------------- figures


def write_figures(result: dict[str, Any], out_dir: Path) -> list[Path]:
    """Figures equivalent to the paper's Figs. 5–10, the band plot and the two sweeps (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    js, tr = result["json"], result["traj"]
    lam = float(js["smc"]["gains"]["lam"][0])
    paths: list[Path] = []

    def save(fig: Any, name: str) -> None:
        p = out_dir / name
        fig.tight_layout()
        fig.savefig(p, dpi=110)
        plt.close(fig)
        paths.append(p)

    for law, tgt, fig_no in (("pd", PD_TARGET, 5), ("smc", SMC_TARGET, 8)):
        t, q = tr[law].t[0], tr[law].q
        fig, ax = plt.subplots(figsize=(5, 4.5))
        for k in range(q.shape[0]):
            ax.plot(q[k, :, 0], q[k, :, 1], lw=1)
            ax.plot(q[k, 0, 0], q[k, 0, 1], "o", ms=3, color="grey")
        ax.plot(*tgt, "k+", ms=12, label="target")
        ax.set(xlabel="x_C [m]", ylabel="y_C [m]", aspect="equal",
               title=f"{law.upper()}: end-effector paths (cf. Fig. {fig_no})")
        ax.legend()
        save(fig, f"fig{fig_no:02d}_{law}_path.png")
        for j, axis in enumerate("xy"):
            fig, ax = plt.subplots(figsize=(6, 3.2))
            ax.plot(t, q[:, :, j].T, lw=1)
            ax.axhline(tgt[j], color="k", ls="--", lw=0.8)
            ax.set(xlabel="t [s]", ylabel=f"{axis}_C [m]", title=f"{law.upper()}: {axis}_C(t)")
            no = fig_no + 1 + j if law == "pd" else fig_no
            save(fig, f"fig{no:02d}_{law}_{axis}.png" if law == "pd" else f"fig08_smc_{axis}.png")
    for j, axis in enumerate("xy"):
        q, qd = tr["smc"].q[:, :, j], tr["smc"].qd[:, :, j]
        fig, ax = plt.subplots(figsize=(5, 4))
        ax.plot(q.T, qd.T, lw=0.8)
        e = np.linspace(q.min(), q.max(), 50)
        ax.plot(e, -lam * (e - SMC_TARGET[j]), "k--", lw=1.2, label="sliding line ė = −Λe")
        ax.set(xlabel=f"{axis}_C [m]", ylabel=f"d{axis}_C/dt [m/s]",
               title=f"SMC phase portrait {axis}–{axis}̇ (cf. Fig. {9 + j})")
        ax.legend()
        save(fig, f"fig{9 + j:02d}_smc_phase_{axis}.png")

    # the friction bands with the stop points
    robot = RobotParams.paper()
    coul = np.asarray(js["friction"]["coulomb"])
    fig, axes = plt.subplots(1, 3, figsize=(13, 4.2))
    for ax, law, tgt in ((axes[0], "pd", PD_TARGET), (axes[1], "smc", SMC_TARGET)):
        jac = np.asarray(mj.jacobian_active(robot, jnp.asarray(tgt)))
        v = friction_band_vertices(jac, coul)
        if law == "pd":
            e = v / np.asarray(js["pd"]["gains"]["kp"])
        else:
            g = js["smc"]["gains"]
            e = np.arctanh(v / np.asarray(g["k"])) / (np.asarray(g["beta"]) * np.asarray(g["lam"]))
        e = np.vstack([e, e[:1]]) * 1e3
        stops = (np.asarray(js[law]["stop_points_m"]) - np.asarray(tgt)) * 1e3
        ax.fill(e[:, 0], e[:, 1], alpha=0.2, label="friction band")
        ax.plot(e[:, 0], e[:, 1], lw=1)
        ax.plot(stops[:, 0], stops[:, 1], "kx", label="stop points")
        ax.set(xlabel="e_x [mm]", ylabel="e_y [mm]", aspect="equal",
               title=f"{law.upper()} band (radius {js[law]['band_radius_m'] * 1e3:.3g} mm)")
        ax.legend(fontsize=8)
    fs = js["friction_sweep"]
    ax = axes[2]
    ax.plot(fs["scale"], np.asarray(fs["pd_band_radius_m"]) * 1e3, "C0-", label="PD band radius")
    ax.plot(fs["scale"], np.asarray(fs["smc_band_radius_m"]) * 1e3, "C1-", label="SMC band radius")
    ax.set(xlabel="friction / default", ylabel="radius [mm]", title="band radius ∝ τ_c")
    ax.legend(fontsize=8)
    save(fig, "band.png")

    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(fs["scale"], np.asarray(fs["pd_steady_state_error_m"]) * 1e3, "C0o-", label="PD mean error")
    ax.plot(fs["scale"], np.asarray(fs["pd_max_steady_state_error_m"]) * 1e3, "C0^", ms=4, label="PD max")
    ax.plot(fs["scale"], np.asarray(fs["pd_band_radius_m"]) * 1e3, "C0--", label="PD band radius")
    ax.plot(fs["scale"], np.asarray(fs["smc_steady_state_error_m"]) * 1e3, "C1o-", label="SMC mean error")
    ax.plot(fs["scale"], np.asarray(fs["smc_band_radius_m"]) * 1e3, "C1--", label="SMC band radius")
    ax.set(xlabel="friction (viscous and Coulomb) / default", ylabel="steady-state error [mm]",
           title="friction sweep")
    ax.legend(fontsize=8)
    save(fig, "friction_sweep.png")

    bs = js["beta_sweep"]
    fig, ax = plt.subplots(figsize=(6.5, 4))
    ax.loglog(bs["beta"], np.asarray(bs["steady_state_error_m"]) * 1e3, "C1o-", label="SMC mean error")
    ax.loglog(bs["beta"], np.asarray(bs["band_radius_m"]) * 1e3, "C1--", lw=1, label="band radius")
    lim = js["beta_limit"]["beta_max_s_per_m"][0]
    ax.axvline(lim, color="r", ls=":", label=f"1 kHz stability limit β ≈ {lim:.0f}")
    ax.axvline(js["beta"], color="g", ls="-.", lw=1, label=f"β used = {js['beta']:g}")
    ax.set(xlabel="β [s/m]", ylabel="steady-state error [mm]", title="β sweep")
    ax2 = ax.twinx()
    ax2.semilogx(bs["beta"], bs["chattering"], "C2s-", ms=4, label="chattering (TV of τ per s)")
    ax2.set_ylabel("chattering [N·m/s]")
    h1, l1 = ax.get_legend_handles_labels()
    h2, l2 = ax2.get_legend_handles_labels()
    ax.legend(h1 + h2, l1 + l2, fontsize=7, loc="lower left")
    save(fig, "beta_sweep.png")
    return paths


def reproduce(out_dir: Path, settings: ReproSettings = ReproSettings(),
              figures: bool = True) -> dict[str, Any]:
    """Run the reproduction, write ``reproduce.json`` (and the figures) into ``out_dir``."""
    t0 = time.perf_counter()
    result = run_reproduction(settings)
    js = result["json"]
    if figures:
        js["figures"] = [p.name for p in write_figures(result, Path(out_dir))]
    js["seconds"]["total"] = round(time.perf_counter() - t0, 2)
    write_json(Path(out_dir) / "reproduce.json", js)
    return js


def register(group: click.Group) -> None:
    """Add ``redpar reproduce`` to the command group."""

    @group.command("reproduce")
    @out_option("out/reproduce")
    @click.option("--beta", type=float, default=None,
                  help=f"SMC tanh slope β [s/m] (default {REPRO_BETA:g}, inside the safe envelope's β limit, "
                       "which reproduce.json reports as beta_limit).")
    @click.option("--quick", is_flag=True, help="Reduced sweeps: 4 β values, 3 friction scales.")
    @json_option
    def reproduce_cmd(out: Path, beta: float | None, quick: bool, json_out: bool) -> None:
        """The paper's PD and SMC experiments (Section IV) with friction; figures and reproduce.json."""
        compile_options = closed_loop_xla()
        if beta is not None:
            check_number("--beta", beta, 0.0, MAX_BETA, lo_open=True, unit="s/m")
        check_output_dir(out)
        kw: dict[str, Any] = {"compile": compile_options, **({} if beta is None else {"beta": beta})}
        settings = ReproSettings.quick(**kw) if quick else ReproSettings(**kw)
        js = reproduce(out, settings)
        if json_out:
            emit_json(js)
            return
        pd, smc = js["pd"], js["smc"]
        echo = click.echo
        echo(f"redpar reproduce: {settings.n_poses} start poses, stick-slip friction "
             f"(τ_c = {js['friction']['coulomb'][0]:g} N·m), {settings.duration:g} s at 1 kHz")
        echo(f"  PD  (K_p 110, K_v 5) → {PD_TARGET}: mean steady-state error "
             f"{pd['steady_state_error_m'] * 1e3:.3f} mm (band radius {pd['band_radius_m'] * 1e3:.3f} mm), "
             f"RMS torque {pd['rms_torque_Nm']:.4f} N·m")
        echo(f"  SMC (Λ 7.5, K 8, β {settings.beta:g}) → {SMC_TARGET}: mean steady-state error "
             f"{smc['steady_state_error_m'] * 1e3:.4f} mm, RMS torque {smc['rms_torque_Nm']:.4f} N·m, "
             f"chattering {smc['chattering']:.3g} N·m/s")
        echo(f"  {env.BetaLimit.from_dict(js['beta_limit']).line()}")
        ls = js["beta_sweep_linear_settings"]
        first = "none" if ls["first_chattering_beta"] is None else (
            f"{ls['first_chattering_beta']:.1f} s/m = {ls['first_over_limit']:.3f} × the limit there")
        echo(f"  closed loop with the limit's settings at {SMC_TARGET}: limit "
             f"{ls['limit_at_target_s_per_m']:.1f} "
             f"s/m, first chattering β {first}")
        echo(f"  acceptance: PD ≥ 1 mm {js['acceptance']['pd_error_at_least_1mm']}, "
             f"SMC ≤ PD/10 {js['acceptance']['smc_at_most_tenth_of_pd']}")
        echo(f"  wrote {Path(out) / 'reproduce.json'} and {len(js.get('figures', []))} figures "
             f"in {js['seconds']['total']:.1f} s")
