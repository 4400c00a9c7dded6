"""Identification: the acceptance run and the time to identify 20 s of data.

1. Two excitations of the simulated board (stick–slip friction, encoder quantisation) whose true plant differs
   from the nominal: τ_c = (0.03, 0.05, 0.08) N·m, b = (0.006, 0.012, 0.009) N·m·s/rad, rotor inertia 1.3×
   nominal, a 0.2 kg payload.  One 20 s excitation (seed 0, f₀ = 0.2 Hz) to identify from, one 20 s (seed 1,
   f₀ = 0.25 Hz) to validate on; both through the deploy runner on a virtual clock.
2. ``identify`` (load, filter, regressor, base parameters, least squares, cvxpy, validation) on them,
   ``--repeats`` times in this process: the first call includes JAX compilation; the median of all.  Also the
   cold ``redpar identify`` command (a fresh process: imports included).  Target: under 10 s.
3. The acceptance figures: each estimate's error against the truth (τ_c within 10 %, b within 25 %, payload
   and rotor inertia within 15 %) and the validation R² (≥ 0.95).

Run: ``python -m benchmarks identify [-- --repeats N --out FILE.json]``; writes ``out/bench_identify.json``.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from benchmarks import _record

TARGET_S = 10.0
TOL = {"coulomb": 0.10, "viscous": 0.25, "reflected_inertia": 0.15, "end_effector_mass": 0.15}


def _truth():
    from redpar.identify.pipeline import Prior
    from redpar.params import DriveParams, FrictionParams, RobotParams

    return Prior(RobotParams.paper().replace(end_effector_mass=0.2), DriveParams(rotor_inertia=1.3e-6),
                 FrictionParams(viscous=(0.006, 0.012, 0.009), coulomb=(0.03, 0.05, 0.08)))


def main(argv: list[str] | None = None) -> int:
    """Command-line entry (``benchmarks/__main__.py`` protocol): prints, writes ``--out``, returns 0."""
    ap = argparse.ArgumentParser(prog="bench_identify")
    ap.add_argument("--repeats", type=int, default=3, help="identifications timed in-process (default 3)")
    ap.add_argument("--out", default="out/bench_identify.json", help="JSON record (default %(default)s)")
    args = ap.parse_args(argv or [])

    import redpar

    redpar.configure_xla()  # the `redpar` command's XLA options, before JAX starts (as the CLI and the tests)
    from redpar.deploy import VirtualClock
    from redpar.identify import regressor as reg
    from redpar.identify.excitation import ExcitationSpec
    from redpar.identify.pipeline import Prior, excite, identify
    from redpar.params import DriveParams, FrictionParams, RobotParams, save_toml

    prior = Prior(RobotParams.paper(), DriveParams(), FrictionParams())
    truth = _truth()
    rec: dict = {**_record.stamp("identify"), "target_s": TARGET_S}
    with tempfile.TemporaryDirectory() as tmp:
        runs = {}
        for name, spec in (("fit", ExcitationSpec(duration_s=20.0, seed=0, base_hz=0.2)),
                           ("val", ExcitationSpec(duration_s=20.0, seed=1, base_hz=0.25))):
            t0 = time.perf_counter()
            s = excite(prior, Path(tmp) / name, spec, clock=VirtualClock(), plots=False, truth=truth)
            runs[name] = Path(tmp) / name
            m = s["excitation"]["excitation"]["metrics"]
            rec[f"excite_{name}"] = {"wall_s": time.perf_counter() - t0, "stop_reason": s["stop_reason"],
                                     "condition_number": m["condition_number"],
                                     "max_tracking_error_m": s["excitation"]["max_tracking_error_m"]}
            print(f"excite {name}: {rec[f'excite_{name}']['wall_s']:.1f} s wall for {spec.duration_s:g} s, "
                  f"stop {s['stop_reason']}, design condition number {m['condition_number']:.3g}, tracking "
                  f"error {s['excitation']['max_tracking_error_m'] * 1e3:.2f} mm", flush=True)
        times = []
        res = None
        for _ in range(max(1, args.repeats)):
            t0 = time.perf_counter()
            res = identify([runs["fit"]], prior, validate=[runs["val"]])
            times.append(time.perf_counter() - t0)
        truth_pi = truth.pi
        errors = {}
        ok = True
        for n, v in zip(res.chosen.names, res.chosen.values, strict=True):
            e = float(v / truth_pi[reg.param_index(n)] - 1.0)
            tol = TOL[n.split(".")[-1]]
            errors[n] = {"estimate": float(v), "truth": float(truth_pi[reg.param_index(n)]), "rel_error": e,
                         "tolerance": tol, "within": abs(e) <= tol}
            ok &= abs(e) <= tol
        r2 = float(res.validation["r2"])
        ok &= r2 >= 0.95
        tpath = Path(tmp) / "truth.toml"
        save_toml(tpath, robot=truth.robot, drive=truth.drive, friction=truth.friction)
        t0 = time.perf_counter()
        proc = subprocess.run([sys.executable, "-m", "redpar.cli", "identify", "--log", str(runs["fit"]),
                               "--validate", str(runs["val"]), "--out", str(Path(tmp) / "lab.toml"),
                               "--truth", str(tpath)], capture_output=True, text=True, env=dict(os.environ))
        cold = time.perf_counter() - t0
        if proc.returncode != 0:
            raise SystemExit(f"redpar identify failed ({proc.returncode}): {proc.stderr.strip()}")
    rec.update({"identify_first_s": times[0], "identify_median_s": float(np.median(times)),
                "identify_times_s": times, "identify_cold_process_s": cold, "stages_s": res.timings_s,
                "samples": int(res.samples.t.size), "fitted": int(res.samples.fit.sum()),
                "condition_number": res.wls.condition_number, "validation_r2": r2,
                "validation_r2_all_samples": float(res.validation["r2_all_samples"]),
                "validation_rms_n": float(res.validation["rms_n"]), "estimates": errors,
                "acceptance_met": bool(ok), "target_met": float(np.median(times)) < TARGET_S})
    print(f"identify 20 s of data: first {times[0]:.2f} s (JAX compilation included), median of {len(times)} "
          f"{np.median(times):.2f} s, cold `redpar identify` process {cold:.2f} s; target {TARGET_S:g} s")
    for n, e in errors.items():
        print(f"  {n:<24} {e['estimate']:.5g} (truth {e['truth']:.5g}) {100 * e['rel_error']:+6.1f} %  "
              f"(tolerance ±{100 * e['tolerance']:.0f} %{'' if e['within'] else ', NOT met'})")
    print(f"  validation R² = {r2:.5f} (≥ 0.95), on every sample {rec['validation_r2_all_samples']:.4f}; "
          f"acceptance {'met' if ok else 'NOT met'}")
    print(f"  written {_record.write(args.out, rec)}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
