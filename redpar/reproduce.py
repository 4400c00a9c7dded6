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

import jax
import jax.numpy as jnp
import numpy as np
import scipy.spatial

import redpar._jaxcfg  # noqa: F401  (float64 before any array)

from . import _progress, control, sim
from . import envelope as env
from . import model_jax as mj
from ._cli_common import write_json
from .errors import InvalidInputError
from .params import FrictionParams, PDGains, PlantParams, RobotParams, SMCGains
from .reproduce_defaults import REPRO_BETA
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
    "reproduce",
    "run_reproduction",
    "start_poses",
    "write_figures",
]

#: The paper's targets (Section IV) [m].
PD_TARGET: tuple[float, float] = (0.3, 0.15)
SMC_TARGET: tuple[float, float] = (0.3, 0.1)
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
    plants_f = [PlantParams(drive=plant.drive, friction=fr.scaled(s)) for s in scales]
    pd_gains = PDGains.paper()
    smc_gains = SMCGains.paper(beta=settings.beta)
    poses_pd = start_poses(PD_TARGET, n, settings.radius)
    poses_smc = start_poses(SMC_TARGET, n, settings.radius)

    steps = _progress.Steps()  # stage lines on stderr, inside a command
    # PD: the experiment (default friction), then the friction sweep, in one batch
    steps.next(f"PD: {n} start poses and the friction sweep ({len(scales)} scales), {n * (1 + len(scales))} "
               f"runs of {settings.duration:g} s", compiling="the closed loop")
    model = controller_model(robot, plant.drive)  # the controller believes the robot with N²J_m
    pd_run = sim.make_batch_simulator(control.pd_controller, cfg)
    sc_pd = _scenarios(PD_TARGET, poses_pd, robot, [plant, *plants_f])
    tr_pd = pd_run(model, pd_gains, sc_pd)
    # SMC: the experiment, the β sweep, the friction sweep, one gain set per scenario
    betas = tuple(settings.beta_sweep)
    steps.next(f"SMC: {n} start poses, the β sweep ({len(betas)} values) and the friction sweep, "
               f"{n * (1 + len(betas) + len(scales))} runs of {settings.duration:g} s",
               compiling="the closed loop with one gain set per run")
    smc_list = [smc_gains] * n + [SMCGains.paper(beta=b) for b in betas for _ in range(n)] \
        + [smc_gains] * (n * len(scales))
    sc_smc = _scenarios(SMC_TARGET, poses_smc, robot, [plant] * (1 + len(betas)) + plants_f)
    smc_run = sim.make_batch_simulator(control.smc_controller, cfg, gains_batched=True)
    tr_smc = smc_run(model, _stack(smc_list), sc_smc)
    jax.block_until_ready((tr_pd.q, tr_smc.q))
    t_sim = time.perf_counter() - t_start

    steps.next("metrics, friction bands and the β limit")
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
    steps.next(f"the closed loop against the β limit: {len(settings.limit_sweep)} runs at β around it, the "
               "limit's own settings", compiling="the frictionless, unquantised closed loop")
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
    steps.close()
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


def _pose_labels(poses: np.ndarray, target: Sequence[float]) -> list[str]:
    """One legend label per start pose: its direction φ_k from the target [deg]."""
    d = np.asarray(poses, float) - np.asarray(target, float)[None, :]
    return [f"start φ = {np.degrees(np.arctan2(dy, dx)) % 360:.0f}°" for dx, dy in d]


def _plot_paths(law: str, tgt: Sequence[float], fig_no: int, q: np.ndarray, labels: list[str],
                robot: RobotParams) -> Any:
    """The end-effector paths from the start poses (right), and the mechanism at the target in the whole
    workspace with the frame of the right panel (left)."""
    from matplotlib.patches import Rectangle

    from ._plotting import draw_mechanism, legend_outside, subplots

    fig, (whole, ax) = subplots(1, 2, figsize=(11, 4.8), gridspec_kw={"width_ratios": [1, 1.25]})
    base = np.asarray(robot.base_positions, float)
    tri = np.vstack([base, base[:1]])
    whole.plot(tri[:, 0], tri[:, 1], "k--s", lw=0.8, ms=4, label="bases A1, A2, A3")
    draw_mechanism(whole, robot, tgt, label=f"mechanism at the target {tuple(tgt)} m")
    lo, hi = q.reshape(-1, 2).min(axis=0), q.reshape(-1, 2).max(axis=0)
    pad = 0.1 * float(np.max(hi - lo))
    whole.add_patch(Rectangle(tuple(lo - pad), *(hi - lo + 2 * pad), fill=False, ec="tab:red", lw=1.2,
                              label="the right panel's view"))
    whole.set(xlabel="x [m]", ylabel="y [m]", aspect="equal", title="the mechanism at the target")
    legend_outside(whole, "below", fontsize=7)
    for k in range(q.shape[0]):
        (line,) = ax.plot(q[k, :, 0], q[k, :, 1], lw=1, label=labels[k])
        ax.plot(q[k, 0, 0], q[k, 0, 1], "o", ms=3, color=line.get_color())
    ax.plot(*tgt, "k+", ms=12, mew=1.5, label="target")
    ax.set(xlabel="x_C [m]", ylabel="y_C [m]", aspect="equal",
           title=f"{law.upper()}: end-effector paths from {q.shape[0]} start poses (dots), cf. Fig. {fig_no}")
    legend_outside(ax, fontsize=7)
    return fig


def write_figures(result: dict[str, Any], out_dir: Path) -> list[Path]:
    """Figures equivalent to the paper's Figs. 5–10, the band plot and the two sweeps (PNG), each written by
    :func:`redpar._plotting.save_figure`; the path figures draw the mechanism at the target."""
    from matplotlib.ticker import FuncFormatter

    from ._plotting import legend_outside, save_figure, subplots

    out_dir.mkdir(parents=True, exist_ok=True)
    js, tr = result["json"], result["traj"]
    lam = float(js["smc"]["gains"]["lam"][0])
    robot = RobotParams.paper()
    paths: list[Path] = []

    def save(fig: Any, name: str) -> None:
        paths.append(save_figure(fig, out_dir / name, dpi=110))

    for law, tgt, fig_no in (("pd", PD_TARGET, 5), ("smc", SMC_TARGET, 8)):
        t, q = np.asarray(tr[law].t[0]), np.asarray(tr[law].q)
        labels = _pose_labels(np.asarray(js["start_poses_m"][law]), tgt)
        save(_plot_paths(law, tgt, fig_no, q, labels, robot), f"fig{fig_no:02d}_{law}_path.png")
        for j, axis in enumerate("xy"):
            fig, ax = subplots(figsize=(7.2, 3.4))
            for k in range(q.shape[0]):
                ax.plot(t, q[k, :, j], lw=1, label=labels[k])
            ax.axhline(tgt[j], color="k", ls="--", lw=0.8, label=f"target {axis}_d = {tgt[j]:g} m")
            ax.set(xlabel="t [s]", ylabel=f"{axis}_C [m]",
                   title=f"{law.upper()}: {axis}_C(t) from {q.shape[0]} start poses")
            legend_outside(ax, fontsize=7)
            no = fig_no + 1 + j if law == "pd" else fig_no
            save(fig, f"fig{no:02d}_{law}_{axis}.png" if law == "pd" else f"fig08_smc_{axis}.png")
    labels = _pose_labels(np.asarray(js["start_poses_m"]["smc"]), SMC_TARGET)
    for j, axis in enumerate("xy"):
        q, qd = np.asarray(tr["smc"].q[:, :, j]), np.asarray(tr["smc"].qd[:, :, j])
        fig, ax = subplots(figsize=(6.6, 4.2))
        for k in range(q.shape[0]):
            ax.plot(q[k], qd[k], lw=0.8, label=labels[k])
        e = np.linspace(q.min(), q.max(), 50)
        ax.plot(e, -lam * (e - SMC_TARGET[j]), "k--", lw=1.2, label=f"sliding line ė = −Λe (Λ = {lam:g} 1/s)")
        ax.set(xlabel=f"{axis}_C [m]", ylabel=f"d{axis}_C/dt [m/s]",
               title=f"SMC phase portrait {axis}–{axis}̇ (cf. Fig. {9 + j})")
        legend_outside(ax, fontsize=7)
        save(fig, f"fig{9 + j:02d}_smc_phase_{axis}.png")

    # the friction bands with the stop points
    coul = np.asarray(js["friction"]["coulomb"])
    fig, axes = subplots(1, 3, figsize=(14, 4.6))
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
        ax.fill(e[:, 0], e[:, 1], alpha=0.25, ec="C0", lw=1, label="friction band")
        ax.plot(stops[:, 0], stops[:, 1], "kx", label=f"stop points ({len(stops)} start poses)")
        ax.set(xlabel="e_x [mm]", ylabel="e_y [mm]", aspect="equal",
               title=f"{law.upper()} band (radius {js[law]['band_radius_m'] * 1e3:.3g} mm)")
        legend_outside(ax, "below", ncols=2)
    fs = js["friction_sweep"]
    ax = axes[2]
    ax.plot(fs["scale"], np.asarray(fs["pd_band_radius_m"]) * 1e3, "C0-", label="PD band radius")
    ax.plot(fs["scale"], np.asarray(fs["smc_band_radius_m"]) * 1e3, "C1-", label="SMC band radius")
    ax.set(xlabel="friction / default [dimensionless]", ylabel="radius [mm]", title="band radius ∝ τ_c")
    ax.legend(fontsize=8)
    fig.suptitle("Friction bands: where static friction holds the law's force at rest, and where the runs "
                 "stopped (error from the target)")
    save(fig, "band.png")

    fig, ax = subplots(figsize=(7.5, 4.2))
    ax.plot(fs["scale"], np.asarray(fs["pd_steady_state_error_m"]) * 1e3, "C0o-", label="PD mean error")
    ax.plot(fs["scale"], np.asarray(fs["pd_max_steady_state_error_m"]) * 1e3, "C0^", ms=4, label="PD max")
    ax.plot(fs["scale"], np.asarray(fs["pd_band_radius_m"]) * 1e3, "C0--", label="PD band radius")
    ax.plot(fs["scale"], np.asarray(fs["smc_steady_state_error_m"]) * 1e3, "C1o-", label="SMC mean error")
    ax.plot(fs["scale"], np.asarray(fs["smc_band_radius_m"]) * 1e3, "C1--", label="SMC band radius")
    ax.set(xlabel="friction (viscous and Coulomb) / default [dimensionless]",
           ylabel="steady-state error [mm]", title="friction sweep: steady-state error over the start poses")
    legend_outside(ax)
    save(fig, "friction_sweep.png")

    bs = js["beta_sweep"]
    fig, ax = subplots(figsize=(7.5, 5.0))
    ax.loglog(bs["beta"], np.asarray(bs["steady_state_error_m"]) * 1e3, "C1o-", label="SMC mean error")
    ax.loglog(bs["beta"], np.asarray(bs["band_radius_m"]) * 1e3, "C1--", lw=1, label="band radius")
    lim = js["beta_limit"]["beta_max_s_per_m"][0]
    ax.axvline(lim, color="r", ls=":", label=f"1 kHz stability limit β ≈ {lim:.0f} s/m")
    ax.axvline(js["beta"], color="g", ls="-.", lw=1, label=f"β used = {js['beta']:g} s/m")
    ax.set(xlabel="β [s/m]", ylabel="steady-state error [mm]",
           title="β sweep: steady-state error and chattering of the SMC")
    ax2 = ax.twinx()
    ax2.semilogx(bs["beta"], bs["chattering"], "C2s-", ms=4, label="chattering (TV of τ per s, right axis)")
    ax2.set_ylabel("chattering [N·m/s]")
    plain = FuncFormatter(lambda v, _pos: f"{v:g}")  # 20, 30, 100 instead of 2×10¹, 3×10¹, 10²
    for axis in (ax.xaxis, ax.yaxis):  # after twinx, whose log scale resets the shared x axis' formatters
        axis.set_major_formatter(plain)
        axis.set_minor_formatter(plain)
    ax.tick_params(which="minor", labelsize=7)
    h1, l1 = ax.get_legend_handles_labels()
    h2, l2 = ax2.get_legend_handles_labels()
    legend_outside(ax, "below", handles=h1 + h2, labels=l1 + l2, ncols=2)  # never over a curve
    save(fig, "beta_sweep.png")
    return paths


def reproduce(out_dir: Path, settings: ReproSettings = ReproSettings(),
              figures: bool = True) -> dict[str, Any]:
    """Run the reproduction, write ``reproduce.json`` (and the figures) into ``out_dir``."""
    t0 = time.perf_counter()
    result = run_reproduction(settings)
    js = result["json"]
    if figures:
        with _progress.stage("writing the figures"):
            js["figures"] = [p.name for p in write_figures(result, Path(out_dir))]
    js["seconds"]["total"] = round(time.perf_counter() - t0, 2)
    write_json(Path(out_dir) / "reproduce.json", js)
    return js
