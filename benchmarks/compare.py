"""Side-by-side timing of a previous revision and the working tree: ``python -m benchmarks compare REV``.

REV (any git revision: ``HEAD``, ``main~3``, a commit) is checked out into a temporary ``git worktree`` under
the system's temporary directory (removed afterwards; this tree's index and files are not touched).  For each
of four benchmarks, one worker process per tree imports *that tree's* ``redpar`` (``PYTHONPATH``), builds and
compiles the benchmark, and then the two workers are timed alternately, one repeat at a time, in the order
A B B A A B ... so that a shared machine's load falls on both alike.  Each benchmark is small, so the whole
comparison takes a few minutes:

- ``model``: :func:`redpar.model_jax.model_terms_batch` (jit) over ``--points`` workspace points, five sweeps
  per repeat, XLA's defaults, one device; unit points/s.
- ``sim``: :func:`redpar.sim.make_batch_simulator` with the SMC law, ``--scenarios`` scenarios ×
  ``--duration`` s at 1 kHz, three runs per repeat (default :class:`~redpar.sim.SimConfig`, smooth
  friction), the closed loop's XLA options and one XLA host device per core with the batch sharded over
  them (as ``python -m benchmarks sim``); unit control steps/s.
- ``grad``: value-and-gradients of the tuning objective (:func:`redpar.tuning.make_objective`, 7
  parameters) over ``--grad-scenarios`` scenarios × ``--grad-duration`` s, five per repeat, same XLA
  set-up; unit evaluations/s.
- ``tick``: ``--ticks`` calls of :meth:`redpar.deploy.TickController.step` on encoder readings of a moving
  pose (a 1.5 cm circle about (0.28, 0.11) m), with the default artifact (``build_artifact()``: the paper's
  SMC and the certified region), pure NumPy; unit ticks/s (from the median tick).

Printed: a table of the medians of each side and the ratio this/REV (> 1: the working tree is faster), with
whether the ratio is within ``--tolerance`` (default 10 %) of 1 or better, and beside it the ratio of the work
per CPU-second (less sensitive to other jobs on a loaded machine; the tolerance applies to wall time).  A
benchmark that fails on either tree is reported as failed, and the others still run; the exit code is 0 when
every ratio is within the tolerance.  The JSON
record (date, revisions, per-repeat values, medians, ratios, load average) goes to ``--out`` (default
``out/bench_compare.json``).
``--only model,tick`` runs a subset.  The worker is this file, run by path (``--worker``): it needs from the
other tree only the public API named above.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

BENCHMARKS: tuple[str, ...] = ("model", "sim", "grad", "tick")
UNITS: dict[str, str] = {"model": "points/s", "sim": "steps/s", "grad": "evals/s", "tick": "ticks/s"}
_TAG = "@@compare "  # the protocol's lines on the worker's stdout start with this


# --------------------------------------------------------------------------- worker side


def _setup_xla(multi_device: bool) -> None:
    """Before JAX starts: the closed loop's XLA options and one host device per core (``multi_device``)."""
    if multi_device:
        flags = [t for t in os.environ.get("XLA_FLAGS", "").split()
                 if not t.startswith("--xla_force_host_platform_device_count")]
        flags.append(f"--xla_force_host_platform_device_count={os.cpu_count() or 1}")
        os.environ["XLA_FLAGS"] = " ".join(flags)
        import redpar

        redpar.configure_xla()


def _workspace_points(n: int, seed: int = 0) -> tuple[Any, Any]:
    """n reachable poses with margin and velocities, the same on both sides (NumPy, seeded)."""
    import numpy as np

    base = np.array([[0.0, 0.0], [0.41, 0.0], [0.205, 0.41 * np.sqrt(3) / 2]])
    rng = np.random.default_rng(seed)
    out = np.empty((0, 2))
    while len(out) < n:
        cand = rng.uniform([0.0, 0.0], [0.41, 0.36], size=(2 * n, 2))
        d = np.linalg.norm(cand[:, None, :] - base[None], axis=-1)
        out = np.concatenate([out, cand[np.all((d > 0.02) & (d < 0.39), axis=1)]])
    return out[:n], rng.uniform(-0.5, 0.5, size=(n, 2))


def _build(name: str, args: argparse.Namespace) -> tuple[Any, float]:
    """(one timed repeat as a function returning its amount of work, compile-and-first-call seconds)."""
    t0 = time.perf_counter()
    if name == "model":
        _setup_xla(False)
        import jax
        import jax.numpy as jnp

        import redpar  # noqa: F401  (float64)
        from redpar import RobotParams
        from redpar import model_jax as mj

        p = RobotParams.paper()
        q, qd = (jnp.asarray(a) for a in _workspace_points(args.points))
        fn = jax.jit(mj.model_terms_batch)
        jax.block_until_ready(fn(p, q, qd))

        def once() -> float:  # five sweeps per repeat: one sweep is short beside the machine's noise
            for _ in range(5):
                jax.block_until_ready(fn(p, q, qd))
            return 5.0 * args.points

    elif name in ("sim", "grad"):
        _setup_xla(True)
        import jax
        import numpy as np

        from redpar import sim

        if name == "sim":
            from jax.sharding import Mesh, NamedSharding, PartitionSpec

            from redpar import control
            from redpar.params import RobotParams, SMCGains

            cfg = sim.SimConfig(duration=args.duration, friction="smooth")
            tgt = np.array([0.3, 0.1])
            phi = 2 * np.pi * np.arange(args.scenarios) / args.scenarios
            sc = sim.stack_scenarios([sim.Scenario.make(tgt, tgt + 0.05 * np.array([np.cos(a), np.sin(a)]))
                                      for a in phi])
            k = jax.device_count()
            while args.scenarios % k:
                k -= 1
            if k > 1:
                mesh = Mesh(np.array(jax.devices()[:k]), ("s",))
                sc = jax.device_put(sc, NamedSharding(mesh, PartitionSpec("s")))
            runner = sim.make_batch_simulator(control.smc_controller, cfg)
            robot, gains = RobotParams.paper(), SMCGains.paper()
            jax.block_until_ready(runner(robot, gains, sc))
            steps = float(args.scenarios * cfg.steps)

            def once() -> float:  # three runs per repeat, as for the model
                for _ in range(3):
                    jax.block_until_ready(runner(robot, gains, sc))
                return 3.0 * steps

        else:
            from redpar.tuning import ScenarioSpec, make_objective, make_problem, pack

            cfg = sim.SimConfig(duration=args.grad_duration, substeps=2, friction="smooth")
            pb = make_problem(ScenarioSpec(n_train=args.grad_scenarios, n_heldout=1, seed=0), space="full",
                              train_config=cfg)
            _, vg = make_objective(pb)
            th = np.asarray(pack(pb.space, pb.reference, pb.reference_cutoff_hz))
            vg(th)
            count = [0]

            def once() -> float:  # five evaluations per repeat, at nearby points (the same work)
                for _ in range(5):
                    count[0] += 1
                    vg(th + 1e-4 * (count[0] % 7))
                return 5.0

    elif name == "tick":
        import math

        import numpy as np

        from redpar.deploy import TickController, build_artifact

        ctrl = TickController(build_artifact())  # the defaults: the paper's SMC, the certified region
        period = 2000
        phis = [2 * math.pi * i / period for i in range(period)]
        raws = [ctrl.decoder.counts_for_angles(ctrl.model.inverse_kinematics(
            0.28 + 0.015 * math.cos(a), 0.11 + 0.015 * math.sin(a))) for a in phis]
        ctrl.reset()
        ts = np.empty(args.ticks)

        def once() -> float:
            import gc

            step, pc = ctrl.step, time.perf_counter
            gc.collect()
            gc.disable()
            try:
                for k in range(args.ticks):
                    r = raws[k % period]
                    t = pc()
                    step(r[0], r[1], r[2], 1e-3)
                    ts[k] = pc() - t
            finally:
                gc.enable()
            return 1.0 / float(np.median(ts))  # the median tick's rate: robust to a few descheduled ticks

    else:
        raise ValueError(f"unknown benchmark {name!r}")
    return once, time.perf_counter() - t0


def _worker(name: str, args: argparse.Namespace) -> int:
    """Build ``name``, say ready, then answer each ``time`` line on stdin with one measured repeat."""
    def say(obj: dict[str, Any]) -> None:
        sys.stdout.write(_TAG + json.dumps(obj) + "\n")
        sys.stdout.flush()

    once, first_s = _build(name, args)  # first: the XLA set-up must precede JAX's start
    import redpar

    say({"ready": True, "first_s": first_s, "redpar": str(Path(redpar.__file__).resolve().parent)})
    for line in sys.stdin:
        if line.strip() != "time":
            break
        t0, c0 = time.perf_counter(), time.process_time()
        work = once()
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        # tick reports its rate directly (the median tick), the others work per wall second
        rate = work if name == "tick" else work / wall
        cpu_rate = work if name == "tick" else work / max(cpu, 1e-9)
        say({"rate": rate, "cpu_rate": cpu_rate, "wall_s": wall, "cpu_s": cpu})
    return 0


# --------------------------------------------------------------------------- driver side


class _Worker:
    """One worker process on one tree (stdin/stdout lines)."""

    def __init__(self, script: Path, tree: Path, name: str, passthrough: list[str]) -> None:
        env = dict(os.environ, PYTHONPATH=str(tree), JAX_PLATFORMS="cpu")
        env.pop("XLA_FLAGS", None)
        self.tree = tree
        self.proc = subprocess.Popen([sys.executable, str(script), "--worker", name, *passthrough], cwd=tree,
                                     env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)

    def read(self) -> dict[str, Any]:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            if line.startswith(_TAG):
                return json.loads(line[len(_TAG):])
        raise RuntimeError(f"worker on {self.tree} ended (exit {self.proc.wait()}) before answering")

    def ask(self) -> dict[str, Any]:
        assert self.proc.stdin is not None
        self.proc.stdin.write("time\n")
        self.proc.stdin.flush()
        return self.read()

    def close(self) -> None:
        if self.proc.stdin is not None and not self.proc.stdin.closed:
            self.proc.stdin.close()
        try:
            self.proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()


def _git(*cmd: str, cwd: Path) -> str:
    return subprocess.run(["git", *cmd], cwd=cwd, check=True, capture_output=True, text=True).stdout.strip()


def compare(rev: str, args: argparse.Namespace, passthrough: list[str]) -> dict[str, Any]:
    """Run the comparison of ``rev`` against the working tree; returns the JSON record."""
    here = Path(__file__).resolve().parents[1]
    commit = _git("rev-parse", "--verify", f"{rev}^{{commit}}", cwd=here)
    tmp = Path(tempfile.mkdtemp(prefix="redpar-compare-")).resolve()
    base_tree = tmp / "tree"
    script = tmp / "compare_worker.py"
    shutil.copy2(Path(__file__), script)  # run by path from outside both trees: no package shadows redpar
    rec: dict[str, Any] = {
        "benchmark": "compare", "date_utc": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "rev": rev, "rev_commit": commit, "working_tree": str(here),
        "working_tree_head": _git("rev-parse", "HEAD", cwd=here),
        "working_tree_dirty": bool(_git("status", "--porcelain", "--untracked-files=no", cwd=here)),
        "repeats": args.repeats, "tolerance": args.tolerance, "cpu_count": os.cpu_count(),
        "load_average_start": list(os.getloadavg()), "sizes": {
            "points": args.points, "scenarios": args.scenarios, "duration_s": args.duration,
            "grad_scenarios": args.grad_scenarios, "grad_duration_s": args.grad_duration,
            "ticks": args.ticks},
        "results": {},
    }
    _git("worktree", "add", "--detach", str(base_tree), commit, cwd=here)
    try:
        for name in args.only:
            print(f"[{name}] compiling on both trees ...", flush=True)
            workers: dict[str, _Worker] = {}
            try:
                first = {}
                for side, tree in (("rev", base_tree), ("this", here)):  # one at a time: no competition
                    w = _Worker(script, tree, name, passthrough)
                    workers[side] = w
                    ready = w.read()
                    if not str(ready["redpar"]).startswith(str(tree)):
                        raise RuntimeError(f"the worker on {tree} imported redpar from {ready['redpar']}")
                    first[side] = ready["first_s"]
                runs: dict[str, list[dict[str, Any]]] = {"rev": [], "this": []}
                for r in range(args.repeats):
                    order = ("rev", "this") if r % 2 == 0 else ("this", "rev")
                    for side in order:
                        runs[side].append(workers[side].ask())
            except RuntimeError as exc:  # one benchmark failing on one tree: say so, go on with the next
                print(f"[{name}] FAILED: {exc}", flush=True)
                rec["results"][name] = {"unit": UNITS[name], "error": str(exc)}
                continue
            finally:
                for w in workers.values():
                    w.close()
            med = {s: statistics.median(x["rate"] for x in runs[s]) for s in runs}
            med_cpu = {s: statistics.median(x["cpu_rate"] for x in runs[s]) for s in runs}
            ratio = med["this"] / med["rev"]
            rec["results"][name] = {
                "unit": UNITS[name], "median": med, "ratio_this_over_rev": ratio,
                "median_per_cpu_s": med_cpu, "ratio_per_cpu_s": med_cpu["this"] / med_cpu["rev"],
                "within_tolerance_or_better": ratio >= 1.0 - args.tolerance, "first_call_s": first,
                "rates": {s: [x["rate"] for x in runs[s]] for s in runs},
                "wall_s": {s: [x["wall_s"] for x in runs[s]] for s in runs},
                "cpu_s": {s: [x["cpu_s"] for x in runs[s]] for s in runs},
            }
            print(f"[{name}] {med['rev']:.4g} -> {med['this']:.4g} {UNITS[name]}  ratio {ratio:.3f}",
                  flush=True)
    finally:
        subprocess.run(["git", "worktree", "remove", "--force", str(base_tree)], cwd=here, check=False,
                       capture_output=True)
        shutil.rmtree(tmp, ignore_errors=True)
        subprocess.run(["git", "worktree", "prune"], cwd=here, check=False, capture_output=True)
    rec["load_average_end"] = list(os.getloadavg())
    return rec


def table(rec: dict[str, Any]) -> str:
    """The comparison as a Markdown table of medians and ratios."""
    tol = rec["tolerance"]
    rows = [f"| benchmark | unit | {rec['rev']} ({rec['rev_commit'][:10]}) | working tree | ratio | "
            f"within {tol:.0%} | ratio per CPU-second |", "|---|---|---:|---:|---:|:---:|---:|"]
    for name, r in rec["results"].items():
        if "error" in r:
            rows.append(f"| {name} | {r['unit']} | failed | failed | – | NO | – |")
            continue
        rows.append(f"| {name} | {r['unit']} | {r['median']['rev']:.4g} | {r['median']['this']:.4g} | "
                    f"{r['ratio_this_over_rev']:.3f} | "
                    f"{'yes' if r['within_tolerance_or_better'] else 'NO'} | {r['ratio_per_cpu_s']:.3f} |")
    return "\n".join(rows)


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m benchmarks compare", description=__doc__.splitlines()[0])
    ap.add_argument("rev", nargs="?", default="HEAD", help="the revision to compare with (default HEAD)")
    ap.add_argument("--repeats", type=int, default=9, help="timed repeats per tree and benchmark")
    ap.add_argument("--tolerance", type=float, default=0.10, help="accepted slow-down (fraction)")
    ap.add_argument("--only", default=",".join(BENCHMARKS), help="comma-separated subset of %(default)s")
    ap.add_argument("--out", default="out/bench_compare.json")
    ap.add_argument("--points", type=int, default=200_000)
    ap.add_argument("--scenarios", type=int, default=64)
    ap.add_argument("--duration", type=float, default=1.0)
    ap.add_argument("--grad-scenarios", type=int, default=16)
    ap.add_argument("--grad-duration", type=float, default=0.5)
    ap.add_argument("--ticks", type=int, default=20_000)
    ap.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    return ap


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    args = _parser().parse_args(argv)
    if args.worker is not None:
        return _worker(args.worker, args)
    args.only = [s for s in args.only.split(",") if s]
    unknown = sorted(set(args.only) - set(BENCHMARKS))
    if unknown or args.repeats < 1 or not 0 <= args.tolerance < 1:
        print(f"compare: unknown benchmark(s) {unknown} (available {list(BENCHMARKS)}), or --repeats < 1, "
              "or --tolerance outside [0, 1)", file=sys.stderr)
        return 2
    sizes = ["--points", str(args.points), "--scenarios", str(args.scenarios),
             "--duration", str(args.duration), "--grad-scenarios", str(args.grad_scenarios),
             "--grad-duration", str(args.grad_duration), "--ticks", str(args.ticks)]
    try:
        rec = compare(args.rev, args, sizes)
    except subprocess.CalledProcessError as exc:
        print(f"compare: git {' '.join(exc.cmd[1:])} failed: {exc.stderr.strip()}", file=sys.stderr)
        return 2
    except RuntimeError as exc:
        print(f"compare: {exc}", file=sys.stderr)
        return 1
    text = table(rec)
    rec["table_markdown"] = text
    print()
    print(text)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(rec, indent=2) + "\n", encoding="utf-8")
    print(f"\nwritten {out}; load average {rec['load_average_start']} -> {rec['load_average_end']}")
    return 0 if all(r.get("within_tolerance_or_better", False) for r in rec["results"].values()) else 1


if __name__ == "__main__":
    sys.exit(main())
