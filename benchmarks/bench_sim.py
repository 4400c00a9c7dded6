"""Throughput of the batched closed-loop simulation (redpar.sim): control steps per second.

``python -m benchmarks sim [-- --scenarios 256 --duration 3 --friction smooth --repeats 7]`` or
``python -m benchmarks.bench_sim``.  One compiled :func:`redpar.sim.make_batch_simulator` runs
``scenarios`` SMC scenarios (start poses on a 5 cm ring around (0.3, 0.1), default plant) for
``duration`` s at 1 kHz with the plant's 4 RK4 substeps per tick, encoder quantisation, the
velocity estimator, saturation and one sample of delay (the default :class:`~redpar.sim.SimConfig`, with
the compile choices that suit the XLA flags passed explicitly, ``benchmarks/_cores.py``).
Printed: the compile time (first call minus a run), the best and the median wall time of
``repeats`` runs, the aggregated control steps per second (scenarios × ticks / wall time) of
both, the same per CPU-second (robust on a shared machine), and the model evaluations per second
this implies, and what XLA made of the loop (``xla_program``: the kernels each device launches per tick,
``benchmarks/_hlo.py``).  Target: ≥ 3e6 control steps/s on 2 cores after compilation, judged on the
median run.  The figures, dated, go to ``--out`` (default ``out/bench_sim.json``).

Set-up, as the ``redpar`` command has it (``benchmarks/_cores.py``): the closed loop's XLA:CPU
options (:func:`redpar.configure_xla`; ``REDPAR_XLA_DEFAULTS=0`` measures without them) and one
XLA host device per core, since XLA:CPU runs the loop's small kernels on one thread per device;
the scenario batch is sharded across the devices (``jax.sharding.NamedSharding`` on the leading
axis: the scenarios are independent, so each device runs its share of the same compiled loop).
If JAX was already started otherwise, the benchmark re-runs itself in a fresh process.
``--devices 1`` measures one device.  ``--scaling 8,32,128,512`` adds the profile of the loop: its CPU
time per tick on one device against the batch size, split into a fixed part (kernel launches) and a part per
scenario (``scaling`` in the record).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
from typing import Any

from benchmarks import _cores, _hlo, _record

_cores.setup()  # one XLA host device per core, before JAX starts (see benchmarks/_cores.py)

import jax  # noqa: E402  (after the device setup)
import numpy as np  # noqa: E402
from jax.sharding import Mesh, NamedSharding, PartitionSpec  # noqa: E402

import redpar  # noqa: E402,F401  (float64)
from redpar import control, sim  # noqa: E402
from redpar.params import RobotParams, SMCGains  # noqa: E402

#: Model evaluations (redpar.model_jax.task_dynamics) per control tick: 4 substeps × 4 RK4
#: stages in the plant, 1 in the SMC law (measurement FK/IK and the divergence test are extra).
MODEL_EVALS_PER_TICK = 17
TARGET_STEPS_PER_S = 3e6


def scenarios(n: int) -> sim.Scenario:
    """n start poses on a 5 cm ring around the SMC target, default plant."""
    phi = 2 * np.pi * np.arange(n) / n
    tgt = np.array([0.3, 0.1])
    return sim.stack_scenarios([sim.Scenario.make(tgt, tgt + 0.05 * np.array([np.cos(a), np.sin(a)]))
                                for a in phi])


def shard(sc: sim.Scenario, n_devices: int) -> tuple[sim.Scenario, int]:
    """The batch split over the first ``n_devices`` devices (fewer if they do not divide it)."""
    n = int(np.shape(sc.q0)[0])
    k = max(1, min(n_devices, jax.device_count()))
    while n % k:
        k -= 1
    if k == 1:
        return sc, 1
    mesh = Mesh(np.array(jax.devices()[:k]), ("scenario",))
    return jax.device_put(sc, NamedSharding(mesh, PartitionSpec("scenario"))), k


def run(n_scenarios: int = 256, duration: float = 3.0, friction: str = "smooth",
        repeats: int = 3, devices: int | None = None) -> dict[str, Any]:
    """Measure; returns the numbers printed by :func:`main`."""
    cfg = sim.SimConfig(duration=duration, friction=friction, compile=_cores.compile_options())
    robot = RobotParams.paper()
    gains = SMCGains.paper()
    sc, n_dev = shard(scenarios(n_scenarios), jax.device_count() if devices is None else devices)
    runner = sim.make_batch_simulator(control.smc_controller, cfg)
    t0 = time.perf_counter()
    jax.block_until_ready(runner(robot, gains, sc))
    first = time.perf_counter() - t0
    resolved = sim._resolve(cfg, [robot, robot])  # the program the runner compiled, for its statistics
    hlo = _hlo.stats(sim._batch_runner(control.smc_controller, resolved, False)
                     .lower(robot, gains, sc).compile())
    walls, cpus = [], []
    for _ in range(repeats):
        w, c = time.perf_counter(), time.process_time()
        traj = runner(robot, gains, sc)
        jax.block_until_ready(traj)
        walls.append(time.perf_counter() - w)
        cpus.append(time.process_time() - c)
    best = min(walls)
    median = float(np.median(walls))
    steps = n_scenarios * cfg.steps
    return {
        "scenarios": n_scenarios, "ticks": cfg.steps, "substeps": cfg.substeps, "friction": friction,
        "compile_options": dataclasses.asdict(cfg.compile),
        "compile_s": first - best, "run_s": best, "run_median_s": median, "cpu_s": min(cpus),
        "steps_per_s": steps / best, "steps_per_s_median": steps / median,
        "steps_per_cpu_s": steps / min(cpus),
        "model_evals_per_s": steps * MODEL_EVALS_PER_TICK / best,
        "diverged": int(np.asarray(traj.diverged).sum()), "devices": n_dev,
        "xla_program": {"kernels_per_tick": max(hlo["loop_body_kernels"], default=0)},
        "cpus": os.cpu_count(), "load_avg_1min": os.getloadavg()[0] if hasattr(os, "getloadavg") else None,
    }


def scaling(sizes: list[int], duration: float = 1.0, friction: str = "smooth",
            repeats: int = 5) -> dict[str, Any]:
    """The profile of the loop on one device: the CPU time per tick at each batch size (medians of
    ``repeats``, sizes interleaved) and its least-squares line a + b·B — a, the per-tick cost that does not
    grow with the batch (kernel launches), b the cost per scenario-tick."""
    cfg = sim.SimConfig(duration=duration, friction=friction, compile=_cores.compile_options())
    robot, gains = RobotParams.paper(), SMCGains.paper()
    runner = sim.make_batch_simulator(control.smc_controller, cfg)
    batches = {n: scenarios(n) for n in sizes}
    for sc in batches.values():
        jax.block_until_ready(runner(robot, gains, sc))
    cpu: dict[int, list[float]] = {n: [] for n in sizes}
    for _ in range(repeats):
        for n, sc in batches.items():
            c = time.process_time()
            jax.block_until_ready(runner(robot, gains, sc))
            cpu[n].append((time.process_time() - c) / cfg.steps)
    per_tick = {n: float(np.median(v)) for n, v in cpu.items()}
    b, a = np.polyfit(np.asarray(sizes, float), np.asarray([per_tick[n] for n in sizes]), 1)
    return {"sizes": sizes, "duration_s": duration,
            "cpu_s_per_tick": {str(n): v for n, v in per_tick.items()},
            "fixed_cpu_s_per_tick": float(a), "cpu_s_per_scenario_tick": float(b)}


def main(argv: list[str] | None = None) -> int:
    """Command-line entry (``benchmarks/__main__.py`` protocol): prints, returns 0."""
    ap = argparse.ArgumentParser(prog="bench_sim", description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", type=int, default=256)
    ap.add_argument("--duration", type=float, default=3.0)
    ap.add_argument("--friction", choices=sim.FRICTION_MODES, default="smooth")
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--devices", type=int, default=None, help="XLA devices to shard over (default: all)")
    ap.add_argument("--scaling", default="", metavar="B1,B2,...",
                    help="also profile the CPU time per tick against the batch size on one device")
    ap.add_argument("--out", default="out/bench_sim.json", help="JSON record (default %(default)s)")
    args = ap.parse_args([] if argv is None else argv)
    rc = _cores.rerun_if_needed("benchmarks.bench_sim", argv, args.devices)
    if rc is not None:
        return rc
    r = run(args.scenarios, args.duration, args.friction, args.repeats, args.devices)
    print(f"closed loop: {r['scenarios']} scenarios x {r['ticks']} ticks (1 kHz, {r['substeps']} RK4 "
          f"substeps, friction={r['friction']}, SMC), {r['cpus']} CPUs, load {r['load_avg_1min']}, "
          f"sharded over {r['devices']} XLA device(s)")
    print(f"  compile        {r['compile_s']:8.2f} s")
    print(f"  run (best of {args.repeats}) {r['run_s']:8.3f} s wall (median {r['run_median_s']:.3f} s), "
          f"{r['cpu_s']:.3f} s CPU")
    print(f"  control steps  {r['steps_per_s']:12.4g} /s aggregated, best run; median "
          f"{r['steps_per_s_median']:.4g} /s  ({r['steps_per_cpu_s']:.4g} per CPU-second)")
    print(f"  model evals    {r['model_evals_per_s']:12.4g} /s  ({MODEL_EVALS_PER_TICK} per tick)")
    x = r["xla_program"]
    print(f"  XLA program    {x['kernels_per_tick']} kernels per tick (each device)")
    ok = r["steps_per_s_median"] >= TARGET_STEPS_PER_S
    print(f"  target {TARGET_STEPS_PER_S:.0e} steps/s (median run): {'met' if ok else 'NOT met'}; "
          f"diverged: {r['diverged']}")
    rec = {**_record.stamp("sim"), **r, "repeats": args.repeats, "target_steps_per_s": TARGET_STEPS_PER_S,
           "target_met": ok}
    if args.scaling:
        sc = scaling([int(v) for v in args.scaling.split(",") if v], friction=args.friction)
        rec["scaling"] = sc
        print(f"  one device: CPU per tick = {sc['fixed_cpu_s_per_tick'] * 1e6:.1f} µs + "
              f"{sc['cpu_s_per_scenario_tick'] * 1e9:.0f} ns per scenario (batch sizes {sc['sizes']})")
    out = _record.write(args.out, rec)
    print(f"  written {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
