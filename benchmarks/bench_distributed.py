"""Speed-up of the tuning gradient on JAX's multi-process runtime (``redpar.distributed``): P processes on
this host, each with its own XLA host devices, against one process.

``python -m benchmarks distributed [-- --scenarios 64 --duration 3 --repeats 5 --processes 2 --out FILE]``.
Three layouts of the same value-and-gradient of the tuning objective (``redpar.tuning.make_objective``, the
7-parameter space, ``--scenarios`` training scenarios × ``--duration`` s, the training model), each in fresh
processes (``benchmarks/_distributed_worker.py``):

- ``one_process_one_device``: the baseline, one XLA host device (XLA:CPU runs the loop on one thread);
- ``processes``: ``--processes`` P processes of one device each, joined by ``jax.distributed`` (a global
  mesh of P devices, gloo collectives over TCP on localhost), the batch sharded over them;
- ``one_process_p_devices``: one process with P host devices (what ``redpar tune`` does on one host,
  ``redpar.use_all_cores``), for comparison.

Reported per layout: the median wall time of ``--repeats`` value-and-gradients after the first (which
compiles), the first call, and the speed-up of P processes over the baseline (target: more than 1.5× for 2
processes on 2 free cores); and whether the P-process loss and gradient equal the baseline's (to 1e-12).
On a machine whose cores are busy with other work the processes share them and the speed-up shrinks: the
record carries the load average.  Default record ``out/bench_distributed.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from benchmarks import _record

WORKER = Path(__file__).resolve().with_name("_distributed_worker.py")
ROOT = WORKER.parents[1]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _layout(processes: int, devices: int, args: argparse.Namespace, tmp: Path) -> dict[str, Any]:
    """Run the worker in ``processes`` processes of ``devices`` host devices each; process 0's record."""
    out = tmp / f"p{processes}d{devices}.json"
    common = [str(out), "--devices", str(devices), "--scenarios", str(args.scenarios), "--duration",
              str(args.duration), "--substeps", str(args.substeps), "--repeats", str(args.repeats),
              "--grid", "0", "--timeout", "600"]
    env = {k: v for k, v in os.environ.items() if not k.startswith("REDPAR_")}
    cluster: list[list[str]] = [[]]
    if processes > 1:
        port = _free_port()
        cluster = [["--coordinator", f"127.0.0.1:{port}", "--num-processes", str(processes), "--process-id",
                    str(i)] for i in range(processes)]
    t0 = time.perf_counter()
    procs = [subprocess.Popen([sys.executable, str(WORKER), *common, *c], cwd=ROOT, env=env,
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True) for c in cluster]
    logs = [p.communicate()[0] for p in procs]
    wall = time.perf_counter() - t0
    if any(p.returncode != 0 for p in procs):
        raise RuntimeError(f"worker failed ({processes} x {devices}):\n" + "\n".join(logs)[-3000:])
    rec = json.loads(out.read_text(encoding="utf-8"))
    rec["median_s"] = statistics.median(rec["value_and_grad_s"])
    rec["command_wall_s"] = wall
    return rec


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks distributed", description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", type=int, default=64)
    ap.add_argument("--duration", type=float, default=3.0)
    ap.add_argument("--substeps", type=int, default=2, help="RK4 substeps per tick (the tuner's: 2)")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--processes", type=int, default=2)
    ap.add_argument("--out", default="out/bench_distributed.json")
    args = ap.parse_args([] if argv is None else argv)
    p = args.processes
    if p < 2 or args.scenarios % p:
        print(f"--processes must be >= 2 and divide --scenarios ({args.scenarios})", file=sys.stderr)
        return 2
    rec: dict[str, Any] = {**_record.stamp("distributed"), "scenarios": args.scenarios,
                           "duration_s": args.duration, "repeats": args.repeats, "processes": p}
    with tempfile.TemporaryDirectory(prefix="redpar-bench-dist-") as d:
        tmp = Path(d)
        base = _layout(1, 1, args, tmp)
        multi = _layout(p, 1, args, tmp)
        local = _layout(1, p, args, tmp)
    rec["layouts"] = {"one_process_one_device": base, "processes": multi, "one_process_p_devices": local}
    rec["speedup_processes"] = base["median_s"] / multi["median_s"]
    rec["speedup_one_process_p_devices"] = base["median_s"] / local["median_s"]
    import numpy as np

    rel = abs(multi["loss"] - base["loss"]) / abs(base["loss"])
    gerr = float(np.max(np.abs(np.asarray(multi["grad"]) - np.asarray(base["grad"])))
                 / np.linalg.norm(base["grad"]))
    rec["same_loss_and_gradient"] = bool(rel <= 1e-12 and gerr <= 1e-12)
    rec["load_average_end"] = list(os.getloadavg())
    print(f"value-and-gradient, {args.scenarios} scenarios x {args.duration} s, load {rec['load_average']}:")
    for name, r in rec["layouts"].items():
        print(f"  {name:<24} {r['processes']} process(es) x {r['local_devices']} device(s): median "
              f"{r['median_s']:.3f} s (first call {r['first_s']:.1f} s)")
    print(f"  speed-up of {p} processes over one: {rec['speedup_processes']:.2f}x "
          f"(one process with {p} devices: {rec['speedup_one_process_p_devices']:.2f}x); "
          f"loss and gradient equal to 1e-12: {rec['same_loss_and_gradient']}")
    out = _record.write(args.out, rec)
    print(f"  written {out}")
    return 0 if rec["same_loss_and_gradient"] else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
