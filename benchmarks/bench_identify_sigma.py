"""Identification σ against the Monte-Carlo spread over encoder-noise seeds.

One 20 s excitation of the acceptance design (seed 0, f₀ = 0.2 Hz, 5 harmonics, about the base centroid, a
0.08 m disc) tracked exactly by the acceptance plant (τ_c = (0.03, 0.05, 0.08) N·m, b = (0.006, 0.012,
0.009) N·m·s/rad, rotor inertia 1.3× nominal, 0.2 kg payload); ``--seeds`` replicas whose encoder angles
are quantised at the joint resolution with a random phase per seed (:mod:`redpar.identify.montecarlo`), each
identified by weighted least squares.  Per parameter: the spread (sample SD) of the estimates over the
seeds, the mean σ of the Newey–West sandwich (what ``redpar identify`` reports) and of the independent-rows
formula, and their ratios; overall, √(mean of the whitened squared deviations) — 1 when the reported
covariance is the spread's (standard error ≈ 1/√(2(n−1)p)).

Run: ``python -m benchmarks identify_sigma [-- --seeds N --out FILE.json]``; writes
``out/bench_identify_sigma.json``.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from benchmarks import _record


def main(argv: list[str] | None = None) -> int:
    """Command-line entry (``benchmarks/__main__.py`` protocol): prints, writes ``--out``, returns 0."""
    ap = argparse.ArgumentParser(prog="bench_identify_sigma")
    ap.add_argument("--seeds", type=int, default=40, help="noise replicas (default 40)")
    ap.add_argument("--duration", type=float, default=20.0, help="excitation length [s] (default 20)")
    ap.add_argument("--out", default="out/bench_identify_sigma.json",
                    help="JSON record (default %(default)s)")
    args = ap.parse_args(argv or [])

    import redpar

    redpar.configure_xla()
    from benchmarks.bench_identify import _truth
    from redpar.deploy.region import Region
    from redpar.identify import montecarlo as mc
    from redpar.identify.excitation import ExcitationSpec, design
    from redpar.identify.pipeline import Prior
    from redpar.params import DriveParams, FrictionParams, RobotParams

    robot = RobotParams.paper()
    centre = tuple(np.asarray(robot.base_positions).mean(axis=0).tolist())
    prior = Prior(robot, DriveParams(), FrictionParams())
    disc = Region(shape="disc", params={"centre_m": list(centre), "radius_m": 0.08})
    t0 = time.perf_counter()
    exc = design(robot, prior.pi, centre, disc, 1.5, 2.0, ExcitationSpec(duration_s=args.duration, seed=0))
    t_design = time.perf_counter() - t0
    t0 = time.perf_counter()
    res = mc.monte_carlo(exc, _truth(), prior, range(args.seeds))
    t_mc = time.perf_counter() - t0
    spread = res["values"].std(axis=0, ddof=1)
    sig, sig_iid = res["sigma"].mean(axis=0), res["sigma_iid"].mean(axis=0)
    dev = res["values"] - res["values"].mean(axis=0)
    chol = np.linalg.cholesky(res["cov"].mean(axis=0))
    z = np.linalg.solve(chol, dev.T)
    whitened = float(np.sqrt(np.sum(z**2) / ((args.seeds - 1) * len(res["names"]))))
    rows = {}
    print(f"{args.seeds} replicas of a {args.duration:g} s excitation ({res['fitted']} samples fitted each, "
          f"Newey-West {res['lags']} lags): design {t_design:.1f} s, Monte Carlo {t_mc:.1f} s")
    print(f"  {'parameter':<24} {'spread':>10} {'σ sandwich':>11} {'ratio':>6} {'σ iid':>10} {'ratio':>6}")
    for k, name in enumerate(res["names"]):
        rows[name] = {"truth": float(res["truth"][k]), "mean": float(res["values"][:, k].mean()),
                      "spread": float(spread[k]), "sigma": float(sig[k]), "sigma_iid": float(sig_iid[k]),
                      "spread_over_sigma": float(spread[k] / sig[k]),
                      "spread_over_sigma_iid": float(spread[k] / sig_iid[k]),
                      "sigma_cv": float(res["sigma"][:, k].std(ddof=1) / sig[k])}
        print(f"  {name:<24} {spread[k]:10.3g} {sig[k]:11.3g} {spread[k] / sig[k]:6.2f} {sig_iid[k]:10.3g} "
              f"{spread[k] / sig_iid[k]:6.2f}")
    diag_iid = float(np.sqrt(np.mean((dev / res["sigma_iid"].mean(axis=0)) ** 2)))
    print(f"  whitened spread √(mean z²) with the sandwich covariance: {whitened:.3f} (1 ± "
          f"{1 / np.sqrt(2 * (args.seeds - 1) * len(res['names'])):.3f}); RMS standardised deviation with "
          f"the independent-rows σ: {diag_iid:.2f}")
    rec = {**_record.stamp("identify_sigma"), "seeds": args.seeds, "duration_s": args.duration,
           "fitted_samples": res["fitted"], "hac_lags": res["lags"], "design_s": t_design,
           "monte_carlo_s": t_mc,
           "parameters": rows, "whitened_rms": whitened, "standardised_rms_iid": diag_iid,
           "spread_over_sigma_range": [float(min(r["spread_over_sigma"] for r in rows.values())),
                                       float(max(r["spread_over_sigma"] for r in rows.values()))],
           "spread_over_sigma_iid_range": [float(min(r["spread_over_sigma_iid"] for r in rows.values())),
                                           float(max(r["spread_over_sigma_iid"] for r in rows.values()))]}
    print(f"  written {_record.write(args.out, rec)}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
