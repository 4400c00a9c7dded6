"""One process of the multi-process runs (``benchmarks/bench_distributed.py``, ``tests/test_distributed.py``).

``python benchmarks/_distributed_worker.py OUT.json [--coordinator H:P --num-processes N --process-id I]
[--devices D] [--scenarios B --duration S --substeps K --repeats R] [--grid N]``: joins the run (if given),
builds the tuning problem of ``redpar.tuning.make_problem`` (B training scenarios of S s with K RK4 substeps,
the training model, the 7-parameter space, seed 3) and its objective, evaluates value and gradient at the
paper's gains (R more times after the first call, timed), and the margins of a verification grid of N × N
poses (``redpar.verify.singularity.margins_grid``, the pose batch of ``redpar verify``; N = 0: none);
process 0 writes them to OUT.json.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("out")
    ap.add_argument("--coordinator")
    ap.add_argument("--num-processes")
    ap.add_argument("--process-id")
    ap.add_argument("--devices", type=int, default=1, help="XLA host devices of this process")
    ap.add_argument("--scenarios", type=int, default=4)
    ap.add_argument("--duration", type=float, default=0.1)
    ap.add_argument("--substeps", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=0)
    ap.add_argument("--grid", type=int, default=24)
    ap.add_argument("--timeout", type=int, default=300, help="seconds to wait for the other processes")
    args = ap.parse_args(argv)
    flags = [t for t in os.environ.get("XLA_FLAGS", "").split()
             if not t.startswith("--xla_force_host_platform_device_count")]
    os.environ["XLA_FLAGS"] = " ".join([*flags, f"--xla_force_host_platform_device_count={args.devices}"])
    import redpar

    redpar.configure_xla()
    from redpar import distributed

    cluster = distributed.cluster_from(args.coordinator, args.num_processes, args.process_id, environ={},
                                       timeout_s=args.timeout)
    distributed.initialize(cluster)
    import jax
    import numpy as np

    from redpar import _xla, sim
    from redpar.params import RobotParams
    from redpar.tuning import ScenarioSpec, make_objective, make_problem, pack
    from redpar.verify.singularity import margins_grid

    cfg = sim.SimConfig(duration=args.duration, substeps=args.substeps, friction="smooth",
                        quantizer="uniform", compile=_xla.compile_options())
    t0 = time.perf_counter()
    pb = make_problem(ScenarioSpec(n_train=args.scenarios, n_heldout=1, seed=3), space="full",
                      train_config=cfg)
    _, vg = make_objective(pb)
    th = np.asarray(pack(pb.space, pb.reference, pb.reference_cutoff_hz))
    loss, grad, info = vg(th)
    first_s = time.perf_counter() - t0
    times = []
    for i in range(args.repeats):
        t = time.perf_counter()
        vg(th + 1e-3 * (i + 1))
        times.append(time.perf_counter() - t)
    grid = None
    if args.grid > 0:
        grid = margins_grid(RobotParams.paper(), np.linspace(0.05, 0.36, args.grid),
                            np.linspace(0.04, 0.32, args.grid))
    if distributed.is_primary():
        rec = {"processes": distributed.process_count(), "devices": jax.device_count(),
               "local_devices": jax.local_device_count(), "n_train": int(pb.train.target.shape[0]),
               "loss": loss, "grad": [float(v) for v in grad], "diverged": info["diverged"],
               "first_s": first_s, "value_and_grad_s": times}
        if grid is not None:
            rec.update(grid_devices=grid.devices, grid_sigma_min_j=np.asarray(grid.sigma_min_j).tolist(),
                       grid_reachable=np.asarray(grid.reachable).tolist())
        with open(args.out, "w", encoding="utf-8") as f:
            json.dump(rec, f)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
