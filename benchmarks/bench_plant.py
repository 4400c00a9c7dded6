"""The simulated board's plant step per tick: the plain-Python plant against the compiled JAX plant.

What the loop's thread pays for the simulated robot every tick (``SimBoard.read`` integrates the plant over
the period since the last read: one call of the plant step, 2 RK4 substeps, stick–slip friction):

- ``step``: the plant step alone — :class:`redpar.deploy.plant_np.ScalarPlant` (``numpy``, plain Python on
  floats) and the compiled :func:`redpar.sim.plant_step` as the board calls it (``jax``: arrays in, one
  jitted call, floats out);
- ``read``: a whole ``SimBoard.read`` (integration, inverse kinematics, encoder counts) with each plant, on a
  virtual clock advanced by one period per call.

Each is timed per call (``perf_counter``) in ``--rounds`` interleaved rounds of ``--calls`` calls (the two
plants alternate, so a change of the machine's load falls on both); reported are the medians over rounds of
each round's p50 and p99 [µs] and the ratio jax / numpy of the medians, with the machine's load average.
The state moves (a slow circle of applied torques) so that the friction does not keep the plant stuck, which
would skip three of the four RK4 stages.

Run: ``python -m benchmarks plant [--calls N] [--rounds R] [--out FILE.json]`` (default
``out/bench_plant.json``).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from typing import Any

import numpy as np

from benchmarks import _record


def _torques(n: int) -> list[tuple[float, float, float]]:
    """A torque sequence that keeps the simulated robot moving near the centroid (N·m)."""
    return [(0.15 * math.cos(2 * math.pi * i / 400), 0.15 * math.sin(2 * math.pi * i / 400),
             -0.1 * math.cos(2 * math.pi * i / 400)) for i in range(n)]


def _time_steps(fn: Any, state0: tuple[float, ...], taus: list[tuple[float, float, float]]) -> np.ndarray:
    ts = np.empty(len(taus))
    pc = time.perf_counter
    st = state0
    for i, (t1, t2, t3) in enumerate(taus):
        c0 = pc()
        st = fn(*st, t1, t2, t3, 1e-3)
        ts[i] = pc() - c0
        if not (abs(st[2]) < 1.0 and abs(st[3]) < 1.0):  # keep the state near the start (never diverge)
            st = state0
    return ts * 1e6


def _time_reads(board: Any, taus: list[tuple[float, float, float]]) -> np.ndarray:
    ts = np.empty(len(taus))
    pc = time.perf_counter
    clock = board.clock
    for i, tau in enumerate(taus):
        board.write([board.dac.code(j, tau[j]) for j in range(3)])
        clock.advance(1e-3)
        c0 = pc()
        board.read(clock.now())
        ts[i] = pc() - c0
    return ts * 1e6


def run(calls: int, rounds: int) -> dict[str, Any]:
    import redpar  # noqa: F401  (x64)
    from redpar.deploy import SimBoard, VirtualClock, build_artifact
    from redpar.deploy.sim_board import _compiled_step, _scalar_step
    from redpar.params import FrictionParams, PlantParams

    art = build_artifact()
    plant = PlantParams(drive=art.drive, friction=FrictionParams())
    steps = {kind: make(art.robot, plant, "stick_slip", 2)
             for kind, make in (("numpy", _scalar_step), ("jax", _compiled_step))}
    c = np.asarray(art.robot.base_positions).mean(axis=0)
    state0 = (float(c[0]), float(c[1]), 0.01, -0.01)
    taus = _torques(calls)
    boards = {}
    for kind in steps:
        steps[kind](*state0, 0.0, 0.0, 0.0, 1e-3)  # compiled, first calls done
        b = SimBoard(q0=(float(c[0]), float(c[1])), clock=VirtualClock(), plant=kind)
        b.configure(art)
        b.activate()
        boards[kind] = b
    per: dict[str, dict[str, list[float]]] = {f"{w}_{k}": {"p50": [], "p99": []} for w in ("step", "read")
                                              for k in steps}
    for _ in range(rounds):
        for kind in steps:
            for what, ts in (("step", _time_steps(steps[kind], state0, taus)),
                             ("read", _time_reads(boards[kind], taus))):
                p50, p99 = np.percentile(ts, [50, 99])
                per[f"{what}_{kind}"]["p50"].append(float(p50))
                per[f"{what}_{kind}"]["p99"].append(float(p99))
    med = {name: {q: float(np.median(v)) for q, v in d.items()} for name, d in per.items()}
    return {
        "calls_per_round": calls,
        "rounds": rounds,
        "us": med,
        "per_round_us": per,
        "ratio_jax_over_numpy": {w: {q: med[f"{w}_jax"][q] / med[f"{w}_numpy"][q] for q in ("p50", "p99")}
                                 for w in ("step", "read")},
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="bench_plant", description=__doc__.splitlines()[0])
    ap.add_argument("--calls", type=int, default=2000, help="calls per round and plant (default %(default)s)")
    ap.add_argument("--rounds", type=int, default=5, help="interleaved rounds (default %(default)s)")
    ap.add_argument("--out", default="out/bench_plant.json", help="JSON record (default %(default)s)")
    args = ap.parse_args([] if argv is None else argv)
    if not (args.calls >= 100 and args.rounds >= 1):
        ap.error("need --calls >= 100 and --rounds >= 1")
    r = run(args.calls, args.rounds)
    for what in ("step", "read"):
        n, j, q = r["us"][f"{what}_numpy"], r["us"][f"{what}_jax"], r["ratio_jax_over_numpy"][what]
        print(f"plant {what:4s}: numpy p50 {n['p50']:7.1f} p99 {n['p99']:7.1f} µs | jax p50 {j['p50']:7.1f} "
              f"p99 {j['p99']:7.1f} µs | jax/numpy {q['p50']:.2f} (p50), {q['p99']:.2f} (p99)")
    out = _record.write(args.out, {**_record.stamp("plant"), **r})
    print(f"  written {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
