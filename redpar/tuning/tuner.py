"""Gradient-based tuning of the SMC through the differentiable closed loop (optax).

θ = log of (Λ_x, Λ_y, K_x, K_y, β_x, β_y[, f_c]) (:mod:`redpar.tuning.objective`), or, in the
scheduled space, the log-multipliers of a :class:`~redpar.tuning.schedule.GainSchedule` and log f_c,
optimised on the training scenarios with the smooth training model, then evaluated on the
held-out scenarios with the exact loop.  Two optimisers (``TuneConfig.method``), both in the box
:func:`redpar.tuning.objective.theta_bounds`:

- ``"adam"`` (the default, :func:`optimise`): ``optax.adam`` with a cosine-decayed step, after
  global-norm clipping, projected on the box;
- ``"lbfgs"`` (:func:`optimise_lbfgs`): L-BFGS-B from ``scipy.optimize`` with the exact gradient
  and its Moré–Thuente line search.  It converges in far fewer evaluations where the loss is
  smooth; the training loss is smooth at the scale of 1e-3 in θ but has steps at 1e-2 (where a
  scenario's behaviour changes qualitatively), which is where its line search stalls.

The training model (``DEFAULT_TRAIN_CONFIG``): smooth friction (tanh), the uniform model of the
encoder (``SimConfig(quantizer="uniform")``: each reading the angle plus uniform noise of one
count, fixed per scenario by its seed) and the random encoder phase of the scenarios.  With the
rounding encoder in the loop the loss is piecewise constant in the gains below about 1e-4 and
the straight-through gradient (:func:`redpar.sim.measure_position`) the derivative of another,
unquantised loop: its slope along −∇L then disagreed with ∇L by a factor of five, with either
sign; with the uniform model the two agree (``python -m benchmarks baselines`` measures it).

Where the gradient is unreliable: a scenario whose loop is locally unstable (gains far out of
the box, or a limit cycle) has an exploding reverse-mode derivative, the linearisation through
1000 ticks of it growing without bound.  The box keeps the optimisers away from the gains where
that happens; :func:`make_objective` can also bound each scenario's share of the gradient
(``scenario_clip``), off by default because it biases the gradient near the optimum.

Differentiation mode (chosen by measurement, ``python -m benchmarks.bench_tuning --modes``):
reverse mode through the simulator's own batched loop (:func:`redpar.sim.make_batch_simulator`
with ``SimConfig(remat=True)``: each tick wrapped in ``jax.checkpoint``, its RK4 substeps
unrolled).  The benchmark times the three candidates on the same batch: rematerialised reverse
mode, plain reverse mode (it stores every intermediate of every tick) and forward mode
(``jax.jacfwd``: one tangent per parameter through the whole model); the first runs and
compiles fastest.  Without the closed loop's XLA options the simulator's hand-materialised
intermediates make the reverse pass run and compile many times slower: :func:`make_objective`
warns then.

The loop (:func:`optimise`, generic so that it is testable on synthetic objectives):

- each step evaluates value and gradient at θ_k; a non-finite value or gradient, or a diverged
  training scenario, **rejects** the step that led to θ_k: θ_k is replaced by θ_{k−1} + ½u_{k−1}
  (the previous update halved), the event is recorded in ``events`` and written above the
  progress bar; the optimiser never applies a non-finite update.  More than ``max_rejections``
  consecutive rejections (or a non-finite start) raise :class:`~redpar.errors.TuningError`;
- early stopping: the run ends when the best loss has not improved by a relative
  ``min_delta`` for ``patience`` accepted steps; the best θ seen is returned;
- a ``tqdm`` progress bar shows the loss; the run is deterministic for a seed (the scenario
  draw is seeded; the optimiser has no randomness);
- the training batch is sharded over every JAX device (a ``Mesh`` over ``jax.devices()``,
  ``NamedSharding`` on the scenario axis); ``jit`` partitions the vmapped loop accordingly.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time
import warnings
from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax.sharding import Mesh

import redpar._jaxcfg  # noqa: F401  (float64 before any array)

from .. import _progress, _xla, control, distributed, sim
from .. import envelope as env
from ..errors import InvalidInputError, TuningError
from ..params import PlantParams, RobotParams, SMCGains
from ..schedule_format import FIELDS
from ..spec import ControllerSpec, Rig, default_limits
from . import objective as obj
from . import schedule as sched

__all__ = [
    "DEFAULT_EVAL_CONFIG",
    "DEFAULT_TRAIN_CONFIG",
    "Evaluation",
    "OptimiseResult",
    "TuneConfig",
    "TuneResult",
    "TuningProblem",
    "evaluate",
    "make_objective",
    "make_problem",
    "METHODS",
    "optimise",
    "optimise_lbfgs",
    "schedule_of",
    "shard_batch",
    "tune",
]

#: Training simulation: smooth friction (differentiable), the uniform model of the encoder (the
#: training loss smooth in the gains), 1 s (Λ ≥ 5 /s settles well within), 2 RK4 substeps
#: (h = 0.5 ms keeps the stiff smooth friction, ∂f/∂ω = τ_c/ω₀, stable).
DEFAULT_TRAIN_CONFIG = sim.SimConfig(duration=1.0, substeps=2, friction="smooth", quantizer="uniform")
#: Held-out evaluation: the simulator's faithful settings, stick–slip friction, 3 s.
DEFAULT_EVAL_CONFIG = sim.SimConfig(duration=3.0, substeps=4, friction="stick_slip")


# --------------------------------------------------------------------------- problem


@dataclasses.dataclass(frozen=True, eq=False)
class TuningProblem:
    """Everything the objective needs, built by :func:`make_problem`.

    ``train`` is the training batch already placed (sharded) on the devices; the chattering
    limit is penalised exactly at ``penalty_points`` (P, 2) m (the drawn targets and the nodes of
    the envelope's grid of the default export region) through ``penalty_loop``, the plant side of
    the linearisation there (:func:`redpar.tuning.objective.penalty_loop`); ``region`` is that
    region (:func:`redpar.envelope.default_region` of ``robot``), on which :func:`tune` ends
    inside the envelope;
    ``capacity_train``/``capacity_heldout`` (B, 2) N the friction capacities h of the band term;
    ``robot`` and ``plant`` the nominal robot and plant the scenarios perturb.

    The gains are a log-gain field (:func:`redpar.tuning.objective.field_gains`): ``log_offset``
    (3, 2), and the basis at the training targets ``basis_train`` (B, n_b) and at the penalty
    points ``basis_penalty`` (P, n_b) — ones for constant gains; for the scheduled space the
    tensor B-splines over ``domain`` ((lo, hi) (2,) m, the square around the target disc) and
    the offset the log of the reference gains.
    """

    model: RobotParams
    scenarios: obj.ScenarioSet
    train: sim.Scenario
    space: obj.ParamSpace
    weights: obj.LossWeights
    train_config: sim.SimConfig
    eval_config: sim.SimConfig
    aggregate: str
    reference: SMCGains
    reference_cutoff_hz: float
    capacity_train: Any
    capacity_heldout: np.ndarray
    mesh: Mesh
    robot: RobotParams
    plant: PlantParams
    penalty_points: np.ndarray
    penalty_loop: env.LoopAtPoints
    region: Any
    log_offset: np.ndarray
    basis_train: Any
    basis_penalty: np.ndarray
    domain: tuple[np.ndarray, np.ndarray] | None
    task: Any = None
    track_train: dict[str, Any] | None = None
    task_points: np.ndarray | None = None

    @property
    def task_reference(self) -> Any:
        """The task's sampled reference (:class:`redpar.task.Reference`), or ``None`` (set points)."""
        return self.scenarios.reference


#: What a scheduled tuning's domain covers on a task (``make_problem(schedule_domain=...)``): ``"task"`` the
#: task's samples with its path tolerance (:func:`redpar.tuning.schedule.task_domain`), ``"region"`` the
#: task's whole region (the certified cells of the export, narrowed by the task's own box or disc).
SCHEDULE_DOMAINS: tuple[str, ...] = ("task", "region")
#: The most points along a task at which the chattering limit is penalised and certified.
TASK_POINTS_MAX = 200


def task_points(reference: Any, spacing_m: float = 0.005, most: int = TASK_POINTS_MAX) -> np.ndarray:
    """(n, 2) m: points along a task's reference at which its gains are certified — the first sample, then
    every sample at least ``spacing_m`` along the path from the last one kept, the stops' targets and the
    last sample; thinned evenly to at most ``most``."""
    q = np.asarray(reference.q, dtype=np.float64)
    keep = [0]
    travelled = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(q, axis=0), axis=1))])
    mark = 0.0
    for i in range(1, len(q)):
        if travelled[i] - mark >= spacing_m:
            keep.append(i)
            mark = travelled[i]
    pts = np.vstack([q[keep], [s.target_m for s in reference.stops] or np.zeros((0, 2)), q[-1:]])
    pts = np.unique(np.round(pts, 12), axis=0)
    if len(pts) > most:
        pts = pts[np.linspace(0, len(pts) - 1, most).round().astype(int)]
    return pts


def _schedule_domain(task: Any, reference: Any, region: Any, which: str) -> tuple[np.ndarray, np.ndarray]:
    """The domain box of a schedule for ``task`` (:data:`SCHEDULE_DOMAINS`)."""
    if which not in SCHEDULE_DOMAINS:
        raise InvalidInputError(f"schedule_domain must be one of {SCHEDULE_DOMAINS}, got {which!r}")
    if which == "task":
        return sched.task_domain(reference.q, region, task.path_tolerance_m)
    x0, y0, x1, y1 = region.bounds()
    lo, hi = np.array([x0, y0]), np.array([x1, y1])
    r = task.region
    if r.kind == "box":
        lo, hi = np.maximum(lo, r.lo), np.minimum(hi, r.hi)
    elif r.kind == "disc":
        c = np.asarray(r.centre)
        lo, hi = np.maximum(lo, c - r.radius), np.minimum(hi, c + r.radius)
    return sched.task_domain(np.vstack([lo, hi]), region, 0.0)


def shard_batch(tree: Any, mesh: Mesh) -> Any:
    """Place every leaf's leading (scenario) axis across the mesh's ``batch`` axis (on every process's
    devices in a multi-process run: :func:`redpar.distributed.shard`)."""
    return distributed.shard(tree, mesh, "batch")


def make_problem(
    spec: obj.ScenarioSpec = obj.ScenarioSpec(),
    space: str | obj.ParamSpace = "full",
    weights: obj.LossWeights = obj.LossWeights(),
    aggregate: str = "mean",
    train_config: sim.SimConfig = DEFAULT_TRAIN_CONFIG,
    eval_config: sim.SimConfig = DEFAULT_EVAL_CONFIG,
    reference: SMCGains | None = None,
    model: RobotParams | None = None,
    devices: Sequence[Any] | None = None,
    robot: RobotParams | None = None,
    plant: PlantParams | None = None,
    task: Any = None,
    schedule_domain: str = "task",
) -> TuningProblem:
    """Draw the scenarios, compute the chattering-limit constants and shard the training batch.

    ``task`` (a :class:`redpar.task.Task`; ``None``: the default disc of set points): the training scenarios
    are windows of ``train_config.duration`` along its reference and the held-out ones run the whole task
    (:func:`redpar.tuning.objective.make_scenarios`; ``eval_config.duration`` becomes the task's length); the
    chattering limit is penalised at points along it (:func:`task_points`) and the export region's grid; a
    schedule's domain covers the task (``schedule_domain``, :data:`SCHEDULE_DOMAINS`) and its gains follow the
    reference tick by tick (:func:`redpar.tuning.schedule.scheduled_smc_controller`).

    ``robot`` (default the paper's, :meth:`RobotParams.paper`) and ``plant`` (drives and
    friction, default :meth:`PlantParams.default`) are the nominal robot and plant: the
    scenarios perturb them (:func:`redpar.tuning.objective.make_scenarios`), the targets lie in
    ``robot``'s certified region, and the controller's ``model`` defaults to ``robot`` with
    ``plant``'s reflected rotor inertia (:func:`redpar.tuning.objective.controller_model`).
    ``space``: a name (:func:`redpar.tuning.objective.param_space`) or a
    :class:`~redpar.tuning.objective.ParamSpace` (e.g. :func:`~redpar.tuning.objective.scheduled_space` of a
    larger basis).  ``spec.n_train`` is rounded up to a multiple of the device count (each device gets the
    same number of scenarios).  ``reference`` defaults to the paper's gains
    (:meth:`SMCGains.paper`, Λ = 7.5, K = 8, β = SMCGains.PAPER_BETA = 40 s/m).
    """
    robot = RobotParams.paper() if robot is None else robot
    plant = PlantParams.default() if plant is None else plant
    if not isinstance(robot, RobotParams):
        raise InvalidInputError(f"robot must be RobotParams, got {type(robot).__name__}")
    if not isinstance(plant, PlantParams):
        raise InvalidInputError(f"plant must be PlantParams, got {type(plant).__name__}")
    if aggregate not in obj.AGGREGATES:
        raise InvalidInputError(f"aggregate must be one of {obj.AGGREGATES}, got {aggregate!r}")
    for name, cfg in (("train_config", train_config), ("eval_config", eval_config)):
        if not isinstance(cfg, sim.SimConfig):
            raise InvalidInputError(f"{name} must be a SimConfig, got {type(cfg).__name__}")
    if train_config.friction == "stick_slip":
        raise InvalidInputError(
            "train_config.friction must be 'smooth' or 'none': stick–slip has no useful gradient"
        )
    devs = list(jax.devices() if devices is None else devices)
    n_dev = len(devs)
    n_train = int(math.ceil(spec.n_train / n_dev) * n_dev)
    spec = dataclasses.replace(spec, n_train=n_train)
    model = obj.controller_model(robot, plant.drive) if model is None else model
    reference = SMCGains.paper() if reference is None else reference
    if task is not None and abs(eval_config.dt - train_config.dt) > 1e-15:
        raise InvalidInputError(f"a task is sampled at one period: train_config.dt = {train_config.dt} s and "
                                f"eval_config.dt = {eval_config.dt} s differ")
    scen = obj.make_scenarios(spec, robot=robot, plant=plant, task=task, window_s=train_config.duration,
                              dt=train_config.dt, sse_window_s=weights.sse_window_s)
    from ..verify.singularity import region_contains

    pspace = space if isinstance(space, obj.ParamSpace) else obj.param_space(space)
    region = env.default_region(robot)
    along = None if task is None else task_points(scen.reference)
    if task is not None:
        eval_config = dataclasses.replace(eval_config, duration=len(scen.reference.t) * eval_config.dt)
    domain = None
    if pspace.scheduled:
        domain = (sched.default_domain(scen.centre, spec.target_radius) if task is None
                  else _schedule_domain(task, scen.reference, region, schedule_domain))
    # the penalty points: the drawn targets (or points along the task) and the export region's β grid (a
    # schedule's: inside its domain)
    targets = scen.draws["target"] if along is None else along
    pts = np.vstack([targets[region_contains(obj.certified_region(robot), targets)],
                     env.beta_points(region if domain is None else env.clip_region(region, *domain), None)])
    if domain is not None:
        inside = np.all((pts >= domain[0] - 1e-12) & (pts <= domain[1] + 1e-12), axis=1)
        pts = pts[inside]
    pen_loop = obj.penalty_loop(model, pts, train_config.dt)
    mesh = distributed.global_mesh("batch", devs)
    distributed.check_same("training scenarios or models", scen.train, model)  # multi-process: one problem
    train = shard_batch(scen.train, mesh)
    cap_train = shard_batch(jnp.asarray(obj.friction_capacity(scen.train)), mesh)
    train_targets = np.asarray(scen.train.target)
    if domain is not None:
        assert pspace.schedule_shape is not None
        basis_train = np.asarray(sched.tensor_basis(pspace.schedule_shape, *domain, train_targets))
        basis_pen = np.asarray(sched.tensor_basis(pspace.schedule_shape, *domain, pts))
        log_offset = np.log(np.stack([np.broadcast_to(np.asarray(getattr(reference, f), float), (2,))
                                      for f in FIELDS]))
    else:
        basis_train, basis_pen = np.ones((len(train_targets), 1)), np.ones((len(pts), 1))
        log_offset = np.zeros((3, 2))
    track = None
    if scen.train_task is not None:
        tb = scen.train_task
        track = {"ref": shard_batch(tuple(jnp.asarray(a) for a in (tb.q, tb.qd, tb.qdd, tb.track_weight,
                                                                    tb.stop_weight)), mesh),
                 "domain": None if domain is None else tuple(jnp.asarray(d) for d in domain)}
    return TuningProblem(
        model=model,
        scenarios=scen,
        train=train,
        space=pspace,
        weights=weights,
        train_config=train_config,
        eval_config=eval_config,
        aggregate=aggregate,
        reference=reference,
        reference_cutoff_hz=sim.DEFAULT_VELOCITY_CUTOFF_HZ,
        capacity_train=cap_train,
        capacity_heldout=obj.friction_capacity(scen.heldout),
        mesh=mesh,
        robot=robot,
        plant=plant,
        penalty_points=pts,
        penalty_loop=pen_loop,
        region=region,
        log_offset=log_offset,
        basis_train=shard_batch(jnp.asarray(basis_train), mesh),
        basis_penalty=basis_pen,
        domain=domain,
        task=task,
        track_train=track,
        task_points=along,
    )


# --------------------------------------------------------------------------- objective


@functools.lru_cache(maxsize=16)
def _objective_fns(
    weights: obj.LossWeights,
    config: sim.SimConfig,
    how: str,
    remat: bool,
    horizontal: bool = False,
    task_schedule: tuple[int, int] | None = None,
) -> tuple[Callable[..., Any], Callable[..., Any]]:
    """``(value, value_and_grad)`` of the training loss, jitted (see :func:`make_objective`).

    Both take (θ_field, model, batch, log_offset, basis, basis_pen, pen_loop, cap) — θ in the
    field coordinates of :func:`redpar.tuning.objective.field_gains`, ``pen_loop`` the arrays of the
    penalty points' :class:`~redpar.envelope.LoopAtPoints` (points, ad, bd, mass, dgrav) — and the
    gradient also the per-scenario clipping factor κ (≤ 0: off); on a task also ``track``
    (:attr:`TuningProblem.track_train`: the windows' reference and loss weights, and a schedule's domain).
    ``task_schedule`` (n_x, n_y): a schedule on a task, whose gains follow the reference tick by tick
    (:func:`redpar.tuning.schedule.scheduled_smc_controller`) instead of being each scenario's at its
    target."""
    cfg = dataclasses.replace(config, remat=remat)
    run = sim.make_batch_simulator(control.smc_controller, cfg, check=False, gains_batched=True,
                                   gravity=not horizontal)
    run_schedule = sim.make_batch_simulator(sched.scheduled_smc_controller, cfg, check=False,
                                            gravity=not horizontal)

    def per_scenario(theta: jax.Array, log_offset: jax.Array, basis: jax.Array) -> jax.Array:
        """u (B, 7): each scenario's log Λ (2), log K (2), log β (2) and log f_c."""
        logg = obj.field_log_gains(log_offset, basis, theta)
        return jnp.concatenate([logg.reshape(-1, 6), jnp.broadcast_to(theta[-1], (logg.shape[0], 1))], axis=1)

    def runs(gains: SMCGains, theta: jax.Array, model: RobotParams, batch: sim.Scenario,
             log_offset: jax.Array, track: dict[str, Any] | None) -> tuple[sim.Trajectory, dict[str, Any]]:
        """The training runs and their loss terms: set points, or the windows of a task."""
        limit = batch.plant.drive.torque_limit
        if track is None:
            ro = run(model, gains, batch)
            return ro, obj.loss_components(ro.q, ro.tau_cmd, batch.target, limit, weights, config.dt)
        q, qd, qdd, w_track, w_stop = track["ref"]
        ref = sim.Reference(q=q, qd=qd, qdd=qdd)
        if task_schedule is None:
            ro = run(model, gains, batch, ref)
        else:
            base = jnp.exp(log_offset)
            field = sched.GainSchedule(base=sched.gains_unchecked(base[0], base[1], base[2]),
                                       log_scale=theta[:-1].reshape(3, 2, *task_schedule),
                                       lo=track["domain"][0], hi=track["domain"][1])
            ro = run_schedule(model, field, batch, ref)
        return ro, obj.loss_components(ro.q, ro.tau_cmd, q, limit, weights, config.dt, w_track, w_stop)

    def from_u(u: jax.Array, theta: jax.Array, model: RobotParams, batch: sim.Scenario, basis_pen: jax.Array,
               log_offset: jax.Array, pen_loop: jax.Array, cap: jax.Array,
               track: dict[str, Any] | None) -> tuple[jax.Array, Any]:
        g = jnp.exp(u)
        gains = obj.batched_gains(g[:, 0:2], g[:, 2:4], g[:, 4:6])
        batch = batch.replace(velocity_cutoff_hz=g[:, 6])
        ro, comp = runs(gains, theta, model, batch, log_offset, track)
        gains_pen, fc = obj.field_gains(log_offset, basis_pen, theta)  # the gains at the penalty points
        loop = env.LoopAtPoints(*pen_loop, config.dt)
        spread = obj.schedule_spread(theta, basis_pen.shape[-1])
        comp.update(obj.gain_terms(gains, gains_pen, loop, cap, fc, spread, weights, config.dt,
                                   host_beta=True))  # the β term: make_objective adds it on the host
        per = obj.weighted_loss(comp, weights)
        value = obj.aggregate(per, how, weights.cvar_alpha)
        aux = {
            "diverged": jnp.sum(ro.diverged.astype(jnp.int32)),
            "components": {k: jnp.mean(v) for k, v in comp.items()},
        }
        return value, aux

    def loss(theta: jax.Array, model: RobotParams, batch: sim.Scenario, log_offset: jax.Array,
             basis: jax.Array, basis_pen: jax.Array, pen_loop: jax.Array,
             cap: jax.Array, track: dict[str, Any] | None = None) -> tuple[jax.Array, Any]:
        u = per_scenario(theta, log_offset, basis)
        return from_u(u, theta, model, batch, basis_pen, log_offset, pen_loop, cap, track)

    def value_and_grad(theta: jax.Array, model: RobotParams, batch: sim.Scenario, log_offset: jax.Array,
                       basis: jax.Array, basis_pen: jax.Array, pen_loop: jax.Array, cap: jax.Array,
                       kappa: jax.Array, track: dict[str, Any] | None = None
                       ) -> tuple[tuple[jax.Array, Any], jax.Array]:
        # reverse mode to each scenario's own gains u_b first (one backward pass: they are batched),
        # then the clipping of the scenarios' contributions, then back to θ through the field
        u, u_pullback = jax.vjp(lambda th: per_scenario(th, log_offset, basis), theta)
        value, pullback, aux = jax.vjp(
            lambda uu, th: from_u(uu, th, model, batch, basis_pen, log_offset, pen_loop, cap, track), u,
            theta, has_aux=True)
        g_u, g_theta = pullback(jnp.ones_like(value))
        norms = jnp.sqrt(jnp.sum(g_u * g_u, axis=1))
        finite = jnp.all(jnp.isfinite(g_u), axis=1)
        cap_b = kappa * jnp.median(jnp.where(finite, norms, 0.0))
        clip = (kappa > 0) & finite & (norms > cap_b)
        g_u = jnp.where(clip[:, None], g_u * (cap_b / jnp.where(clip, norms, 1.0))[:, None], g_u)
        grad = u_pullback(g_u)[0] + g_theta
        aux = {**aux, "clipped": jnp.sum(clip.astype(jnp.int32)),
               "scenario_grad_max_over_median": jnp.max(norms) / jnp.maximum(jnp.median(norms), 1e-300)}
        return (value, aux), grad

    return jax.jit(loss), jax.jit(value_and_grad)


@functools.lru_cache(maxsize=1)
def _penalty_fns() -> tuple[Callable[..., Any], Callable[..., Any]]:
    """``(inputs, pullback)``, jitted: the β term's inputs at the penalty points — Λ (P, 2), K_aβ_a (P, 2)
    and f_c — from (θ_field, log_offset, basis_pen), and the pullback of cotangents of those to θ_field.
    The β term itself is computed on the host (:func:`redpar.tuning.objective.beta_term`), outside the
    compiled objective, so that every compiled program of the tuner can be stored in the persistent
    compilation cache (a program with a host callback cannot)."""

    def inputs(theta: jax.Array, log_offset: jax.Array, basis_pen: jax.Array) -> tuple[jax.Array, ...]:
        g, fc = obj.field_gains(log_offset, basis_pen, theta)
        return jnp.asarray(g.lam), jnp.asarray(g.k) * jnp.asarray(g.beta), fc

    def pullback(theta: jax.Array, log_offset: jax.Array, basis_pen: jax.Array,
                 cot: tuple[jax.Array, ...]) -> jax.Array:
        return jax.vjp(lambda th: inputs(th, log_offset, basis_pen), theta)[1](cot)[0]

    return jax.jit(inputs), jax.jit(pullback)


def _objective_args(problem: TuningProblem) -> tuple[Any, ...]:
    """The arguments after θ of the compiled objective (:func:`_objective_fns`) for ``problem``."""
    lp = problem.penalty_loop
    pen_loop = tuple(jnp.asarray(a) for a in (lp.points, lp.ad, lp.bd, lp.mass, lp.dgrav))
    return (problem.model, problem.train, jnp.asarray(problem.log_offset), problem.basis_train,
            jnp.asarray(problem.basis_penalty), pen_loop, problem.capacity_train)


def make_objective(
    problem: TuningProblem, remat: bool = True, scenario_clip: float = 0.0
) -> tuple[Callable[[Any], tuple[float, dict]], Callable[[Any], tuple[float, np.ndarray, dict]]]:
    """``(value(θ) -> (loss, info), value_and_grad(θ) -> (loss, grad, info))`` on the training batch.

    ``scenario_clip`` κ > 0 bounds each training scenario's share of the gradient: reverse mode
    runs to every scenario's own gains u_b (log Λ, log K, log β per axis, log f_c) in one pass,
    and a scenario whose ∂L/∂u_b is longer than κ times the batch median is scaled back to that
    length before the contributions are mapped to θ (a chattering scenario, whose derivative
    through a locally unstable loop grows without bound, cannot dominate the step; where no
    scenario is clipped the gradient is exact).  ``info`` then also counts the ``clipped``
    scenarios and gives ``scenario_grad_max_over_median``.

    Both are jitted once per (weights, training config, aggregation, remat, whether the robots
    are all horizontal: then the gravity terms are compiled out) and per field size n_b — the
    constant spaces share the full space's field, which every one maps into
    (:func:`redpar.tuning.objective.embedding`) — and shared across problems of the same batch
    shape; ``info`` holds ``diverged`` (count) and the batch-mean loss ``components``.
    """
    # the robots are traced inside the objective: say here whether they are all horizontal
    horizontal = sim._horizontal(problem.model, problem.scenarios.train.robot)  # host values, not shards
    why = _xla.disagreement(problem.train_config.compile)  # the flags now: built here, not traced
    if why is not None:
        warnings.warn(f"{why} (the tuning gradient compiles and runs far slower without multi-output "
                      "fusion; call redpar.configure_xla() right after `import redpar`, before JAX "
                      "starts, as the redpar command does)", RuntimeWarning, stacklevel=2)
    task_schedule = problem.space.schedule_shape if problem.task is not None else None
    if task_schedule is not None and scenario_clip > 0:
        raise InvalidInputError("scenario_clip: a schedule on a task has no per-scenario gains to clip (its "
                                "gains follow the reference); leave it at 0")
    f, fg = _objective_fns(problem.weights, problem.train_config, problem.aggregate, remat, horizontal,
                           task_schedule)
    emb_a, emb_b = obj.embedding(problem.space, problem.reference_cutoff_hz)
    args = _objective_args(problem)
    track = {} if problem.track_train is None else {"track": problem.track_train}

    pen_inputs, pen_pullback = _penalty_fns()
    log_offset, basis_pen = args[2], args[4]
    w_beta = float(problem.weights.beta)

    last_scale: list[np.ndarray] = []  # s* of the previous evaluation: it brackets the next one's search

    def beta(th_field: jax.Array, with_grad: bool) -> tuple[float, np.ndarray | None]:
        """The β term (weighted by the caller) and its gradient in the field coordinates: it is the same
        for every scenario, so it adds to the aggregate (mean, CVaR or max) as it is."""
        lam, kb, fc = pen_inputs(th_field, log_offset, basis_pen)
        pen, d, scale = obj.beta_term(lam, kb, fc, problem.penalty_loop, with_grad=with_grad,
                                      guess=last_scale[-1] if last_scale else None)
        last_scale[:] = [scale]
        if d is None:
            return pen, None
        if not any(np.any(x) for x in d):  # inactive everywhere: the pullback of zero is zero
            return pen, np.zeros(th_field.shape)
        cot = (jnp.asarray(d[0]), jnp.asarray(d[1]), jnp.asarray(d[2], jnp.float64))
        return pen, np.asarray(pen_pullback(th_field, log_offset, basis_pen, cot))

    def info_of(aux: Any, pen: float) -> dict:
        return {
            "diverged": int(aux["diverged"]),
            "components": {**{k: float(v) for k, v in aux["components"].items()}, "beta": pen},
        }

    def value(theta: Any) -> tuple[float, dict]:
        th = jnp.asarray(emb_a @ np.asarray(theta, np.float64) + emb_b)
        v, aux = f(th, *args, **track)
        pen, _ = beta(th, False)
        return float(v) + w_beta * pen, info_of(aux, pen)

    kappa = jnp.asarray(float(scenario_clip))

    def value_and_grad(theta: Any) -> tuple[float, np.ndarray, dict]:
        th = jnp.asarray(emb_a @ np.asarray(theta, np.float64) + emb_b)
        (v, aux), g = fg(th, *args, kappa, **track)
        pen, g_pen = beta(th, True)
        info = info_of(aux, pen)
        info.update(clipped=int(aux["clipped"]),
                    scenario_grad_max_over_median=float(aux["scenario_grad_max_over_median"]))
        return float(v) + w_beta * pen, emb_a.T @ (np.asarray(g) + w_beta * g_pen), info

    return value, value_and_grad


def schedule_of(problem: TuningProblem, theta: Any) -> tuple[sched.GainSchedule, float]:
    """(the :class:`~redpar.tuning.schedule.GainSchedule`, f_c [Hz]) of a scheduled θ: the
    reference gains times exp(the B-spline field of θ's coefficients) over ``problem.domain``."""
    space = problem.space
    if not space.scheduled or problem.domain is None:
        raise InvalidInputError(f"schedule_of: the problem's space {space.name!r} is not scheduled")
    th = np.asarray(theta, dtype=np.float64)
    if th.shape != (space.size,):
        raise InvalidInputError(f"schedule_of: expected θ of shape ({space.size},), got {th.shape}")
    assert space.schedule_shape is not None
    c = th[:-1].reshape(3, 2, *space.schedule_shape)
    return sched.GainSchedule(base=problem.reference, log_scale=c, lo=problem.domain[0],
                              hi=problem.domain[1]), float(np.exp(th[-1]))


# --------------------------------------------------------------------------- the loop


class OptimiseResult(NamedTuple):
    """Result of :func:`optimise`.

    ``history``: one dict per evaluation (``step``, ``loss``, ``accepted``, ``grad_norm``,
    ``theta``, ``t_s`` wall time since the start); ``events``: the rejected steps (``step``,
    ``reason``, ``theta``); ``stop_reason``: "budget", "early_stopping".
    """

    theta: np.ndarray
    loss: float
    history: list[dict]
    events: list[dict]
    n_evals: int
    stop_reason: str
    wall_s: float


def optimise(
    fun: Callable[[np.ndarray], tuple[float, np.ndarray, dict]],
    theta0: Any,
    *,
    steps: int = 60,
    learning_rate: float = 0.2,
    clip_norm: float = 1.0,
    patience: int = 12,
    min_delta: float = 1e-3,
    max_rejections: int = 6,
    progress: bool = True,
    desc: str = "tune",
    bounds: tuple[Any, Any] | None = None,
) -> OptimiseResult:
    """Adam on ``fun(θ) -> (loss, grad, info)`` with step rejection and early stopping (module doc).

    The step size decays from ``learning_rate`` to a tenth of it over ``steps`` (cosine).
    ``bounds`` (lo, hi): the box of θ; each new θ is projected onto it (None: no box).

    ``info["diverged"] > 0`` counts as a failed evaluation like a non-finite value or gradient.
    """
    if not (learning_rate > 0 and math.isfinite(learning_rate)):
        raise InvalidInputError(f"learning_rate must be > 0, got {learning_rate!r}")
    run = _Run(theta0, steps, min_delta, max_rejections, progress, desc, "step",
               "retrying with half the previous update")
    theta = run.theta0.copy()
    # cosine decay from the learning rate to a tenth of it over the budget: large steps while far
    # from the optimum, small ones near it (Adam alone oscillates there at a fixed rate)
    schedule = optax.cosine_decay_schedule(learning_rate, decay_steps=steps, alpha=0.1)
    opt = optax.chain(optax.clip_by_global_norm(clip_norm), optax.adam(schedule))
    state = opt.init(jnp.asarray(theta))
    update = jax.jit(opt.update)  # one small compilation instead of eager optax ops at every step
    prev: tuple[np.ndarray, Any, np.ndarray] | None = None
    stop_reason = "budget"
    with run:
        for _ in range(steps):
            loss, grad, reason = run.evaluate(fun, theta)
            if reason is not None:
                assert prev is not None  # a failed first evaluation has raised
                theta_prev, state_prev, upd = prev
                upd = 0.5 * upd
                prev = (theta_prev, state_prev, upd)
                theta = theta_prev + upd
                state = state_prev
                continue
            if run.since_best >= patience:
                stop_reason = "early_stopping"
                break
            updates, new_state = update(jnp.asarray(grad), state, jnp.asarray(theta))
            upd = np.asarray(updates)
            if bounds is not None:  # projected: the step that lands on the box
                upd = np.clip(theta + upd, *bounds) - theta
            prev = (theta.copy(), new_state, upd)
            theta = theta + upd
            state = new_state
    return run.result(stop_reason)


class _Run:
    """The bookkeeping both optimisers share: argument checks, one history entry per evaluation,
    rejected evaluations (``events``; a failed start or more than ``max_rejections`` failures in
    a row raise :class:`~redpar.errors.TuningError`), the best point, the count of evaluations
    since the last improvement by a relative ``min_delta`` (early stopping) and the progress bar.
    Used as a context manager: the bar is closed however the run ends."""

    def __init__(self, theta0: Any, steps: int, min_delta: float, max_rejections: int, progress: bool,
                 desc: str, unit: str, retry: str) -> None:
        if not (isinstance(steps, int) and steps >= 1):
            raise InvalidInputError(f"steps (the budget) must be an integer >= 1, got {steps!r}")
        theta = np.asarray(theta0, dtype=np.float64).copy()
        if theta.ndim != 1 or not np.all(np.isfinite(theta)):
            raise InvalidInputError(f"theta0 must be a finite vector, got {theta0!r}")
        self.theta0, self.steps, self.min_delta, self.max_rejections = theta, steps, min_delta, max_rejections
        self.desc, self.unit, self.retry = desc, unit, retry
        self.history: list[dict] = []
        self.events: list[dict] = []
        self.best_loss, self.best_theta, self.since_best, self.consecutive = math.inf, theta.copy(), 0, 0
        self.t0 = time.perf_counter()
        self.bar = _progress.bar(total=steps, desc=desc, unit=unit, enabled=progress)

    def __enter__(self) -> _Run:
        return self

    def __exit__(self, *exc: object) -> None:
        self.bar.close()

    def evaluate(self, fun: Callable[[np.ndarray], tuple[float, np.ndarray, dict]],
                 theta: np.ndarray) -> tuple[float, np.ndarray, str | None]:
        """``fun(θ)`` recorded: (loss, gradient, why it is invalid or None)."""
        loss, grad, info = fun(theta)
        grad = np.asarray(grad, dtype=np.float64)
        reason = _invalid(loss, grad, info)
        step = len(self.history)
        self.history.append({
            "step": step, "loss": float(loss), "accepted": reason is None,
            "grad_norm": float(np.linalg.norm(grad)) if np.all(np.isfinite(grad)) else math.nan,
            "theta": theta.tolist(), "t_s": time.perf_counter() - self.t0,
            "components": info.get("components", {}),
        })
        self.bar.update(1)
        if reason is not None:
            self.events.append({"step": step, "reason": reason, "theta": theta.tolist()})
            self.bar.write(f"{self.desc}: {self.unit} {step} rejected: {reason}; {self.retry}")
            self.consecutive += 1
            if step == 0:
                raise TuningError(f"{self.desc}: the objective is not finite at the starting point: {reason}")
            if self.consecutive > self.max_rejections:
                raise TuningError(f"{self.desc}: {self.consecutive} consecutive rejected {self.unit}s "
                                  f"(last: {reason})")
            return float(loss), grad, reason
        self.consecutive = 0
        if loss < self.best_loss - self.min_delta * abs(self.best_loss) or not math.isfinite(self.best_loss):
            self.best_loss, self.best_theta, self.since_best = float(loss), theta.copy(), 0
        else:
            self.since_best += 1
            if loss < self.best_loss:
                self.best_loss, self.best_theta = float(loss), theta.copy()
        self.bar.set_postfix(loss=f"{loss:.5g}", best=f"{self.best_loss:.5g}")
        return float(loss), grad, None

    def result(self, stop_reason: str) -> OptimiseResult:
        return OptimiseResult(theta=self.best_theta, loss=self.best_loss, history=self.history,
                              events=self.events, n_evals=len(self.history), stop_reason=stop_reason,
                              wall_s=time.perf_counter() - self.t0)


class _Stop(Exception):
    """Raised inside the L-BFGS objective to end the run: ``reason`` is the stop reason."""


def optimise_lbfgs(
    fun: Callable[[np.ndarray], tuple[float, np.ndarray, dict]],
    theta0: Any,
    *,
    steps: int = 60,
    patience: int = 12,
    min_delta: float = 1e-3,
    max_rejections: int = 6,
    memory: int = 10,
    progress: bool = True,
    desc: str = "tune",
    bounds: tuple[Any, Any] | None = None,
    initial_step: float | None = 0.3,
) -> OptimiseResult:
    """L-BFGS on ``fun(θ) -> (loss, grad, info)``: scipy's L-BFGS-B, exact gradients.

    ``steps`` bounds the evaluations (each one value-and-gradient; the Moré–Thuente line search
    of L-BFGS-B may spend several per iteration), ``memory`` the stored curvature pairs,
    ``bounds`` (lo, hi) the box of θ (:func:`redpar.tuning.objective.theta_bounds`; None: none).

    ``initial_step``: L-BFGS-B starts with the identity as its Hessian model, so its first trial
    step is the whole gradient −g₀ (projected on the box): with ‖g₀‖ in the hundreds, a leap to
    the box's corner.  The objective handed to it is therefore scaled by initial_step/‖g₀‖
    (the minimiser is unchanged), which makes that first step ``initial_step`` long in θ
    (0.3: a 35 % change of a gain); later steps take their length from the curvature pairs.
    None: unscaled.

    An invalid evaluation (non-finite value or gradient, a diverged training scenario) is
    recorded in ``events`` and never accepted.  The line search is told the point is uphill of
    the last valid one: the value best + max(1, |best|) + 4|gᵀΔθ| with the gradient −g, where g
    is the last valid gradient and Δθ the trial's distance from that point.  Its interpolation
    then cuts the step to about a tenth per failure.  (A huge value instead makes the cubic
    interpolation collapse the step to ~1e-14, and a non-finite one makes it NaN.)  A non-finite
    start, or more than ``max_rejections`` consecutive invalid evaluations, raise
    :class:`~redpar.errors.TuningError`.

    Early stopping as in :func:`optimise`, counted in evaluations.  ``stop_reason`` is "budget",
    "early_stopping", "converged" (L-BFGS-B's own tests: relative reduction of f below 1e-9, or
    a projected gradient below 1e-7) or "line_search_failed" (no lower point along the last
    direction: a noisy or non-smooth loss).  The history has one entry per evaluation, in the
    format of :func:`optimise` (``accepted``: the evaluation was valid).
    """
    import scipy.optimize

    run = _Run(theta0, steps, min_delta, max_rejections, progress, desc, "evaluation",
               "the line search shortens its step")
    last = {"theta": run.theta0, "grad": np.zeros_like(run.theta0)}  # the last valid evaluation
    scale: list[float] = []  # the objective's scale, fixed at the first (valid) evaluation

    def counted(th: np.ndarray) -> tuple[float, np.ndarray]:
        if len(run.history) >= steps:
            raise _Stop("budget")
        th = np.asarray(th, dtype=np.float64).copy()
        loss, grad, reason = run.evaluate(fun, th)
        if not scale:
            gn = float(np.linalg.norm(grad))
            scale.append(initial_step / gn if initial_step is not None and gn > 0 else 1.0)
        sc = scale[0]
        if reason is not None:
            # uphill of the last valid point by more the farther the trial went along its gradient:
            # the line search's interpolation then cuts the step to about a tenth per failure
            rise = max(1.0, abs(run.best_loss)) + 4.0 * abs(float(last["grad"] @ (th - last["theta"])))
            return sc * (run.best_loss + rise), -sc * last["grad"]
        last.update(theta=th, grad=grad)
        if run.since_best >= patience:
            raise _Stop("early_stopping")
        return sc * loss, sc * grad

    stop_reason = "converged"
    with run:
        try:
            box = None if bounds is None else scipy.optimize.Bounds(*(np.asarray(b, float) for b in bounds))
            res = scipy.optimize.minimize(counted, run.theta0, jac=True, method="L-BFGS-B", bounds=box,
                                          options={"maxfun": steps, "maxiter": steps, "maxcor": memory,
                                                   "ftol": 1e-9, "gtol": 1e-7})
            if len(run.history) >= steps or res.status == 1:
                stop_reason = "budget"
            elif res.status != 0:
                stop_reason = "line_search_failed"
        except _Stop as stop:
            stop_reason = str(stop)
    return run.result(stop_reason)


def _invalid(loss: float, grad: np.ndarray, info: dict) -> str | None:
    """Why an evaluation cannot be used (non-finite, diverged), or None."""
    if not math.isfinite(loss):
        return f"non-finite loss ({loss})"
    if not np.all(np.isfinite(grad)):
        return f"non-finite gradient ({int(np.sum(~np.isfinite(grad)))} of {grad.size} entries)"
    if int(info.get("diverged", 0)) > 0:
        return f"{int(info['diverged'])} training scenario(s) diverged"
    return None


# --------------------------------------------------------------------------- evaluation


class Evaluation(NamedTuple):
    """Held-out (or any batch) results of one gain set under ``eval_config``.

    Per-scenario arrays (B,): ``loss``, ``sse_m``, ``track_ms``, ``tv`` [N·m/s, whole run],
    ``tv_end`` [N·m/s, last 0.5 s], ``max_torque_ratio`` (max |τ_cmd| / τ_lim), ``saturated_ticks``,
    ``diverged``; ``beta_max`` (P, 2) the envelope's per-axis chattering limit at each of the P points (the
    targets; on a task: :attr:`TuningProblem.task_points`) for the gains there (s*·β,
    :func:`redpar.envelope.scale_at`);
    ``targets`` (B, 2) m;
    ``summary``: aggregates (dict of floats); ``trajectory``: the batched
    :class:`~redpar.sim.Trajectory` (for plots).  On a task also ``reference`` (B, T, 2) m, each run's
    q_d(t_k), and ``tracking`` (:func:`redpar.tuning.objective.tracking_errors`: ``rms_m``, ``max_m`` (B,),
    ``stops_m`` (B, n_stops)); ``None`` for set points.
    """

    loss: np.ndarray
    sse_m: np.ndarray
    track_ms: np.ndarray
    tv: np.ndarray
    tv_end: np.ndarray
    max_torque_ratio: np.ndarray
    saturated_ticks: np.ndarray
    diverged: np.ndarray
    beta_max: np.ndarray
    targets: np.ndarray
    summary: dict[str, float]
    trajectory: sim.Trajectory
    reference: np.ndarray | None = None
    tracking: dict[str, np.ndarray] | None = None


def _gains_at(gains: SMCGains | sched.GainSchedule, points: np.ndarray) -> SMCGains:
    """The gains (leaves (n, 2)) of a constant set or a schedule at ``points`` (n, 2) m."""
    n = len(points)
    if isinstance(gains, sched.GainSchedule):
        values = sched.evaluate_many(gains, points)
    else:
        values = {f: np.broadcast_to(np.asarray(getattr(gains, f), float), (n, 2)) for f in FIELDS}
    return obj.batched_gains(*(np.asarray(values[f]) for f in FIELDS))


def _task_summary(problem: TuningProblem, tracking: dict[str, np.ndarray]) -> dict[str, Any]:
    """The task's part of an evaluation summary: the tracking error along it and the error at each stop."""
    stops = problem.task_reference.stops
    return {
        "tracking_rms_m": float(np.mean(tracking["rms_m"])),
        "tracking_rms_max_m": float(np.max(tracking["rms_m"])),
        "tracking_max_m": float(np.max(tracking["max_m"])),
        "stops": [{"target_m": [float(v) for v in seg.target_m],
                   "t_end_s": float((seg.stop_index - 1) * problem.eval_config.dt),
                   "steady_state_error_m": float(np.mean(tracking["stops_m"][:, i])),
                   "steady_state_error_max_m": float(np.max(tracking["stops_m"][:, i]))}
                  for i, seg in enumerate(stops)],
    }


def _run_eval(problem: TuningProblem, gains: SMCGains | sched.GainSchedule, batch: sim.Scenario,
              per_target: SMCGains, tb: obj.TaskBatch | None, cfg: sim.SimConfig) -> sim.Trajectory:
    """The exact loop ``cfg`` on ``batch``: each scenario at its target with its gains there, or along its
    reference (a schedule's gains following it tick by tick)."""
    if tb is None:
        run = sim.make_batch_simulator(control.smc_controller, cfg, check=False, gains_batched=True)
        return run(problem.model, per_target, batch)
    ref = tb.reference()
    if isinstance(gains, sched.GainSchedule):
        return sim.make_batch_simulator(sched.scheduled_smc_controller, cfg, check=False)(
            problem.model, gains, batch, ref)
    run = sim.make_batch_simulator(control.smc_controller, cfg, check=False, gains_batched=True)
    return run(problem.model, per_target, batch, ref)


def evaluate(
    problem: TuningProblem,
    gains: SMCGains | sched.GainSchedule,
    cutoff_hz: float | None = None,
    which: str = "heldout",
    tv_limit: float = 50.0,
) -> Evaluation:
    """Run ``gains`` (a constant set, or a :class:`~redpar.tuning.schedule.GainSchedule`: each
    scenario then runs the schedule's gains at its target) on the held-out (or training)
    scenarios with ``problem.eval_config``.  On a task each held-out scenario runs the whole task (a
    training one its window), a schedule's gains following the reference, and the summary adds the
    tracking error along it (``tracking_rms_m``, its largest over the scenarios ``tracking_rms_max_m``,
    ``tracking_max_m``) and the error at each stop (``stops``).

    The loss is the training objective's formula (same weights, aggregation and β penalty at
    the same points).  ``summary["chattering_ok"]``: the tanh slopes are within the envelope's
    chattering limit at every target (on a task: at every point along it, :attr:`TuningProblem.task_points`)
    (s* ≥ 1 with that point's gains and ``cutoff_hz``, the
    assumptions of :func:`redpar.envelope.beta_limit`); ``beta_max`` (P, 2) are the per-axis
    limits s*·β_a;
    ``summary["limit_cycle_free"]``: in every scenario the torque variation over the last 0.5 s
    stays below ``tv_limit`` N·m/s (no chattering once the end point has arrived).
    """
    if which not in ("heldout", "train"):
        raise InvalidInputError(f"which must be 'heldout' or 'train', got {which!r}")
    if not isinstance(gains, SMCGains | sched.GainSchedule):
        raise InvalidInputError(f"gains must be SMCGains or a GainSchedule, got {type(gains).__name__}")
    scen = problem.scenarios
    batch = scen.heldout if which == "heldout" else scen.train
    tb = scen.heldout_task if which == "heldout" else scen.train_task
    cap = problem.capacity_heldout if which == "heldout" else obj.friction_capacity(scen.train)
    fc = problem.reference_cutoff_hz if cutoff_hz is None else float(cutoff_hz)
    batch = obj.with_cutoff(batch, jnp.asarray(fc))
    targets = np.asarray(batch.target)
    per_target = _gains_at(gains, targets)
    cfg = problem.eval_config
    if tb is not None and which == "train":  # a training window's length, in the exact loop
        cfg = dataclasses.replace(cfg, duration=tb.q.shape[1] * cfg.dt)
    traj = _run_eval(problem, gains, batch, per_target, tb, cfg)
    w = problem.weights
    lim = np.asarray(batch.plant.drive.torque_limit)
    if tb is None:
        comp = obj.loss_components(traj.q, traj.tau_cmd, batch.target, batch.plant.drive.torque_limit, w,
                                   cfg.dt)
    else:
        comp = obj.loss_components(traj.q, traj.tau_cmd, jnp.asarray(tb.q), batch.plant.drive.torque_limit, w,
                                   cfg.dt, jnp.asarray(tb.track_weight), jnp.asarray(tb.stop_weight))
    spread = jnp.asarray(0.0)
    if isinstance(gains, sched.GainSchedule):  # the training term, on the schedule's coefficients
        c = jnp.asarray(np.asarray(gains.log_scale, dtype=np.float64).ravel())
        spread = obj.schedule_spread(jnp.append(c, 0.0), c.size // 6)
    comp.update(obj.gain_terms(per_target, _gains_at(gains, problem.penalty_points), problem.penalty_loop,
                               jnp.asarray(cap), jnp.asarray(fc), spread, w, cfg.dt))
    per = np.asarray(obj.weighted_loss(comp, w))
    ratio = np.max(np.abs(np.asarray(traj.tau_cmd)) / lim[:, None, :], axis=(1, 2))
    tv_end = np.asarray(sim.total_variation(traj.tau_cmd, cfg.dt, window_s=0.5))
    points = targets if problem.task_points is None else problem.task_points
    per_point = _gains_at(gains, points)
    loop = env.loop_at_points(problem.model, points, problem.train_config.dt)
    scale = env.scale_at(loop, np.asarray(per_point.lam),
                         np.asarray(per_point.k) * np.asarray(per_point.beta), fc)
    bmax = scale[:, None] * np.asarray(per_point.beta)
    diverged = np.asarray(traj.diverged)
    sse = np.asarray(comp["sse"])
    summary = {
        "loss": float(obj.aggregate(jnp.asarray(per), problem.aggregate, w.cvar_alpha)),
        "loss_mean": float(np.mean(per)),
        "steady_state_error_m": float(np.mean(sse)),
        "steady_state_error_median_m": float(np.median(sse)),
        "steady_state_error_max_m": float(np.max(sse)),
        "tracking_error_integral_ms": float(np.mean(np.asarray(comp["track"]))),
        "friction_band_m": float(np.mean(np.asarray(comp["band"]))),
        "torque_variation_nm_per_s": float(np.mean(np.asarray(comp["tv"]))),
        "torque_variation_end_median_nm_per_s": float(np.median(tv_end)),
        "max_torque_ratio": float(np.max(ratio)),
        "saturated_ticks": int(np.sum(np.asarray(traj.saturation_count))),
        "diverged": int(np.sum(diverged)),
        "chattering_margin_min": float(np.min(scale)),
        "beta_max_min": [float(v) for v in np.min(bmax, axis=0)],
        "within_torque_limit": bool(np.max(ratio) <= 1.0),
        "torque_variation_end_max_nm_per_s": float(np.max(tv_end)),
        "chattering_ok": bool(np.all(scale >= 1.0)),
        "limit_cycle_free": bool(np.max(tv_end) <= tv_limit),
        "n_scenarios": int(per.shape[0]),
    }
    tracking = None
    if tb is not None:
        stops = obj.task_stops(scen.reference, int(round(w.sse_window_s / cfg.dt)), tb.q.shape[1])
        tracking = obj.tracking_errors(np.asarray(traj.q), tb.q, stops if which == "heldout" else [])
        summary.update(_task_summary(problem, tracking) if which == "heldout" else
                       {"tracking_rms_m": float(np.mean(tracking["rms_m"])),
                        "tracking_max_m": float(np.max(tracking["max_m"]))})
    return Evaluation(
        loss=per,
        sse_m=sse,
        track_ms=np.asarray(comp["track"]),
        tv=np.asarray(comp["tv"]),
        tv_end=tv_end,
        max_torque_ratio=ratio,
        saturated_ticks=np.asarray(traj.saturation_count),
        diverged=diverged,
        beta_max=bmax,
        targets=np.asarray(batch.target),
        summary=summary,
        trajectory=traj,
        reference=None if tb is None else tb.q,
        tracking=tracking,
    )


# --------------------------------------------------------------------------- tune


#: Gradient optimisers of :func:`tune`: "adam" (:func:`optimise`) and "lbfgs" (:func:`optimise_lbfgs`).
METHODS: tuple[str, ...] = ("adam", "lbfgs")


@dataclasses.dataclass(frozen=True)
class TuneConfig:
    """Settings of :func:`tune`: ``method`` ("adam" or "lbfgs", :data:`METHODS`), ``budget``
    value-and-gradient evaluations, Adam's ``learning_rate`` (in log-gain units per step; L-BFGS
    has none: its line search sets the step), early stopping (``patience``, ``min_delta``),
    ``max_rejections``, ``remat`` (checkpointed tick), ``progress`` (tqdm bar) and
    ``scenario_clip`` κ (:func:`make_objective`; 0, the default: off).

    The defaults (Adam, step 0.2 decayed to 0.02, 100 evaluations, patience 30, no clipping) were
    chosen by measurement on the smooth training objective against the black-box baselines
    (``python -m benchmarks baselines``; docs/tuning-baselines-and-schedules.md): a smaller step or
    patience stops short along the loss's long valley (Λ up, β down at nearly constant βΛ), and
    clipping biases the gradient near the optimum."""

    budget: int = 100
    learning_rate: float = 0.2
    patience: int = 30
    min_delta: float = 1e-3
    max_rejections: int = 6
    remat: bool = True
    progress: bool = True
    method: str = "adam"
    scenario_clip: float = 0.0

    def __post_init__(self) -> None:
        if not (isinstance(self.scenario_clip, int | float) and math.isfinite(self.scenario_clip)
                and self.scenario_clip >= 0):
            raise InvalidInputError(f"scenario_clip must be a finite number >= 0 (0: off), "
                                    f"got {self.scenario_clip!r}")
        if not (isinstance(self.budget, int) and self.budget >= 1):
            raise InvalidInputError(f"budget must be an integer >= 1, got {self.budget!r}")
        if self.method not in METHODS:
            raise InvalidInputError(f"method must be one of {METHODS}, got {self.method!r}")


class TuneResult(NamedTuple):
    """Result of :func:`tune`: the tuned ``gains`` and ``cutoff_hz``, the optimiser's
    :class:`OptimiseResult` ``run``, the initial θ, compile time of the first value-and-gradient
    (``compile_s``), wall time of the whole call (``wall_s``) and the optimiser (``method``).
    In the scheduled space ``schedule`` is the tuned :class:`~redpar.tuning.schedule.GainSchedule`
    and ``gains`` its value at the centre of the target disc.  ``adjustments``: what :func:`tune`
    changed after the optimiser to end inside the safe envelope (:func:`redpar.envelope.project`: the
    loss only penalises its bounds), one sentence each; ``beta_limit`` the envelope's β limit of the
    constant gains on the default export region (:class:`redpar.envelope.BetaLimit`; ``None`` for a
    schedule, whose limit is per pose).  On a task ``task_check`` is the chattering limit at the points along
    it (:attr:`TuningProblem.task_points`) with the gains there
    (:func:`redpar.tuning.schedule.beta_limit_check`, the envelope's limit and margin)."""

    gains: SMCGains
    cutoff_hz: float
    theta: np.ndarray
    theta0: np.ndarray
    run: OptimiseResult
    compile_s: float
    wall_s: float
    method: str = "adam"
    schedule: sched.GainSchedule | None = None
    adjustments: tuple[str, ...] = ()
    beta_limit: env.BetaLimit | None = None
    task_check: sched.BetaLimitCheck | None = None


def schedule_table(schedule: sched.GainSchedule) -> Any:
    """The deploy side's validated table (:class:`~redpar.deploy.schedule_np.ScheduleTable`) of a schedule:
    what an export carries and the envelope checks."""
    from ..deploy.schedule_np import schedule_from_dict

    return schedule_from_dict(sched.schedule_to_dict(schedule))


def tuned_rig(problem: TuningProblem, domain: tuple[Any, Any] | None = None) -> Rig:
    """The rig an export of the tuned gains runs on by default: the nominal robot and drives of the problem,
    the default export region (for a schedule: its cells inside the schedule's ``domain`` (lo, hi), as
    ``redpar export`` clips it) and the default limits."""
    region = problem.region if domain is None else env.clip_region(problem.region, *domain)
    drive = problem.plant.drive
    return Rig(robot=problem.robot, drive=drive, limits=default_limits(drive, region), region=region)


def tune(problem: TuningProblem, config: TuneConfig = TuneConfig(), theta0: Any = None) -> TuneResult:
    """Optimise θ from the reference gains (or ``theta0``) with :func:`optimise` (Adam) or
    :func:`optimise_lbfgs` (``config.method``)."""
    t0 = time.perf_counter()
    if theta0 is None:
        theta0 = obj.pack(problem.space, problem.reference, problem.reference_cutoff_hz)
    theta0 = np.asarray(theta0, dtype=np.float64)
    if theta0.shape != (problem.space.size,):
        raise InvalidInputError(f"theta0: expected shape ({problem.space.size},), got {theta0.shape}")
    _, vg = make_objective(problem, remat=config.remat, scenario_clip=config.scenario_clip)
    tc = time.perf_counter()
    with _progress.stage("the training objective's first value and gradient",
                         compiling="the closed loop in reverse mode"):
        first = vg(theta0)  # compiles; reused as the first evaluation
    compile_s = time.perf_counter() - tc
    cache = {"first": first}

    def fun(theta: np.ndarray) -> tuple[float, np.ndarray, dict]:
        if "first" in cache and np.array_equal(theta, theta0):
            return cache.pop("first")
        return vg(theta)

    common = {"steps": config.budget, "patience": config.patience, "min_delta": config.min_delta,
              "max_rejections": config.max_rejections, "progress": config.progress}
    if config.method == "lbfgs":
        run = optimise_lbfgs(fun, theta0, bounds=obj.theta_bounds(problem.space), **common)
    else:
        run = optimise(fun, theta0, learning_rate=config.learning_rate,
                       bounds=obj.theta_bounds(problem.space), **common)
    if problem.space.scheduled:
        schedule, fc = schedule_of(problem, run.theta)
        table = schedule_table(schedule)
        gains = None
    else:
        g, fc_ = obj.unpack(problem.space, jnp.asarray(run.theta), problem.reference_cutoff_hz)
        gains, fc = SMCGains(lam=np.asarray(g.lam), k=np.asarray(g.k), beta=np.asarray(g.beta)), float(fc_)
        table = None
    rig = tuned_rig(problem, None if table is None else (table.lo, table.hi))
    target, task_doc = env.default_target(rig.robot, rig.region), None
    if problem.task is not None:  # the controller starts where the task starts, and carries it
        from ..task import task_to_dict

        target = tuple(float(v) for v in problem.task_reference.q[0])
        task_doc = task_to_dict(problem.task)["task"]
    spec = ControllerSpec.build(rig, gains, target, float(fc), "tune", table, problem.model, task=task_doc)
    spec, adjustments = env.project(rig, spec)  # the tuner ends inside the envelope
    fc = spec.velocity_cutoff_hz
    if spec.schedule is not None:
        schedule = sched.from_table(spec.schedule)
        at = _gains_at(schedule, np.asarray(problem.scenarios.centre).reshape(1, 2))
        gains = SMCGains(lam=at.lam[0], k=at.k[0], beta=at.beta[0])
        limit = None
    else:
        schedule = None
        gains = spec.gains
        limit = env.beta_limit(problem.model, gains, env.beta_points(rig.region, spec.target),
                               sample_period=rig.sample_period, velocity_cutoff_hz=fc)
    task_check = None
    if problem.task_points is not None:
        along = schedule if schedule is not None else sched.GainSchedule.constant(
            gains, problem.task_points.min(axis=0), problem.task_points.max(axis=0) + 1e-9)
        task_check = sched.beta_limit_check(along, problem.model, problem.task_points, velocity_cutoff_hz=fc,
                                            sample_period=rig.sample_period)
    return TuneResult(
        task_check=task_check,
        adjustments=tuple(adjustments),
        beta_limit=limit,
        schedule=schedule,
        gains=gains,
        cutoff_hz=float(fc),
        theta=run.theta,
        theta0=theta0,
        run=run,
        compile_s=compile_s,
        wall_s=time.perf_counter() - t0,
        method=config.method,
    )
