"""``redpar verify``: run every check, and write ``report.md``, ``report.json`` and PNG maps.

:func:`run_verification` returns a JSON-ready dict (the content of ``report.json``);
:func:`write_report` writes the files.  Every threshold is a field of :class:`VerifySettings`
with its reason, and is printed in the report.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Any

import numpy as np

from .. import _progress
from .._cli_common import write_json
from ..errors import InvalidInputError
from ..params import DriveParams, FrictionParams, PDGains, PlantParams, RobotParams, SMCGains
from . import linear, properties, singularity, torque

__all__ = ["PAPER_TARGETS", "SETTING_REASONS", "VerifySettings", "run_verification", "sample_region",
           "write_report"]

#: The paper's targets (Section IV) [m].
PAPER_TARGETS: dict[str, tuple[float, float]] = {"pd": (0.3, 0.15), "smc": (0.3, 0.1)}


@dataclasses.dataclass(frozen=True)
class VerifySettings:
    """Every threshold and sample size of ``redpar verify`` (reasons in :data:`SETTING_REASONS`)."""

    eps_sin: float = singularity.DEFAULT_EPS_SIN
    eps_u: float = singularity.DEFAULT_EPS_U
    cell_h0_m: float = singularity.DEFAULT_H0
    cell_levels: int = singularity.DEFAULT_LEVELS
    skew_rtol: float = properties.DEFAULT_SKEW_RTOL
    lyapunov_rtol: float = properties.DEFAULT_LYAPUNOV_RTOL
    energy_rtol: float = properties.DEFAULT_ENERGY_RTOL
    energy_step_s: float = 1e-4
    energy_duration_s: float = 0.2
    energy_torque_nm: float = 0.02
    n_states: int = 256
    n_trajectories: int = 16
    max_speed_mps: float = properties.DEFAULT_MAX_SPEED
    layer_width: float = properties.DEFAULT_LAYER_WIDTH
    force_grid_m: float = 0.025
    force_lp_directions: int = torque.DEFAULT_DIRECTIONS
    map_grid_m: float = 0.004
    redundancy_grid_m: float = 0.002
    beta_grid_m: float = 0.02

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if not np.isfinite(v) or v <= 0:
                raise InvalidInputError(f"VerifySettings.{f.name} must be > 0, got {v}")


SETTING_REASONS: dict[str, str] = {
    "eps_sin": "ε₁ on |sin α_i|: J's rows stay within 10× their best norm (torque per force ≤ 10× best)",
    "eps_u": "ε₂ on σ_min(U): σ_min(J) ≥ ε₂/l1 = 0.5 rad/m, a tenfold loss from the centroid's √1.5",
    "cell_h0_m": "coarsest certification cell side",
    "cell_levels": "quadtree refinements (finest cell = h0/2^levels = 1 mm)",
    "skew_rtol": "dM̂/dt − 2Ĉ skew: exact identity, rounding is ~1e-15 at these margins",
    "lyapunov_rtol": "V̇ = −sᵀK tanh(βs) (27): exact identity, rounding ~1e-15",
    "energy_rtol": "work–energy: RK4 at 1e-4 s has ~1e-14 error here (step halving); a wrong Ĉ gives ~1e-2",
    "energy_step_s": "RK4 step of the energy check",
    "energy_duration_s": "horizon of each energy trajectory",
    "energy_torque_nm": "torque scale of the energy trajectories (keeps them inside the margins)",
    "n_states": "states drawn (uniformly in the certified region) for the identities",
    "n_trajectories": "trajectories of the energy check",
    "max_speed_mps": "task-speed bound for the friction bound and drawn states (paper's motions < 0.3 m/s)",
    "layer_width": "boundary layer ‖βs‖_∞ < w; outside it tanh ≥ tanh(w)",
    "force_grid_m": "grid of the cvxpy force map (one LP per point)",
    "force_lp_directions": "LP directions m: bracket t*·cos(π/2m) ≤ r ≤ t* (0.12 % at 32)",
    "map_grid_m": "grid of the margin maps (all working modes)",
    "redundancy_grid_m": "grid of the sampled singularity-free fractions",
    "beta_grid_m": "grid of the β_max map over the certified region",
}


def sample_region(region: singularity.CertifiedRegion, n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` points (n, 2) [m] drawn uniformly in the union of the region's cells."""
    c = region.cells
    if len(c) == 0:
        raise InvalidInputError("the certified region is empty: loosen eps_sin / eps_u")
    area = (c[:, 2] - c[:, 0]) * (c[:, 3] - c[:, 1])
    idx = rng.choice(len(c), size=n, p=area / area.sum())
    u = rng.uniform(size=(n, 2))
    return np.column_stack([c[idx, 0] + u[:, 0] * (c[idx, 2] - c[idx, 0]),
                            c[idx, 1] + u[:, 1] * (c[idx, 3] - c[idx, 1])])


def _disc(n: int, radius: float, rng: np.random.Generator) -> np.ndarray:
    r = radius * np.sqrt(rng.uniform(size=n))
    a = rng.uniform(-np.pi, np.pi, size=n)
    return np.column_stack([r * np.cos(a), r * np.sin(a)])


def _grid_in_region(region: singularity.CertifiedRegion, step: float) -> np.ndarray:
    c = region.cells
    lo, hi = c[:, :2].min(axis=0), c[:, 2:].max(axis=0)
    gx, gy = np.meshgrid(np.arange(lo[0] + 0.5 * step, hi[0], step),
                         np.arange(lo[1] + 0.5 * step, hi[1], step))
    pts = np.stack([gx.ravel(), gy.ravel()], axis=-1)
    return pts[singularity.region_contains(region, pts)]


def _regions(p: RobotParams, s: VerifySettings) -> dict[str, Any]:
    """The certified regions (all three arms and each pair), the margin maps of every working mode and whether
    the paper's targets lie in the region."""
    rows, regions = singularity.redundancy_comparison(p, s.eps_sin, s.eps_u, h0=s.cell_h0_m,
                                                      levels=s.cell_levels, grid_step=s.redundancy_grid_m)
    region = regions["1-2-3"]
    lo, hi = singularity.workspace_box(p)
    xs = np.arange(lo[0], hi[0] + 1e-12, s.map_grid_m)
    ys = np.arange(lo[1], hi[1] + 1e-12, s.map_grid_m)
    maps = {m: singularity.margins_grid(p.replace(working_mode=m), xs, ys)
            for m in _progress.bar(singularity.WORKING_MODES, desc="margin maps", unit="mode")}
    targets_in = {k: bool(singularity.region_contains(region, np.array(v))[0]) for k,
        v in PAPER_TARGETS.items()}
    return {"rows": rows, "regions": regions, "region": region, "maps": maps, "targets_in": targets_in}


def _property_checks(p: RobotParams, smc: SMCGains, friction: FrictionParams, s: VerifySettings,
                     region: singularity.CertifiedRegion, rng: np.random.Generator) -> dict[str, Any]:
    """The identities on states drawn in the certified region (M̂ ≻ 0, skew symmetry, Lyapunov (26) and the
    erratum of (28), energy balance) and the switching gain against the friction bound."""
    n = s.n_states
    q, qd, q_des = sample_region(region, n, rng), _disc(n, s.max_speed_mps, rng), sample_region(region, n,
        rng)
    checks = [properties.check_mass_matrix(p, q, s.eps_u)]
    mass_bound = properties.mass_matrix_lower_bound(p, float(region.sigma_u_lower.min()))
    checks.append(properties.check_skew_symmetry(p, q, qd, s.skew_rtol))
    lyap26 = properties.check_lyapunov(p, smc, q, qd, q_des, "eq26", s.lyapunov_rtol)
    lyap28 = properties.check_lyapunov(p, smc, q, qd, q_des, "eq28_printed", s.lyapunov_rtol)
    checks.append(lyap26)
    erratum = not lyap28.passed
    checks.append(properties.CheckResult(
        "erratum_28_detected", erratum, lyap28.worst_residual, lyap28.samples, s.lyapunov_rtol,
        "the law as printed in (28) must FAIL the Lyapunov identity (residual above the tolerance)"))
    nt = s.n_trajectories
    q0, qd0 = sample_region(region, nt, rng), _disc(nt, 0.05, rng)
    tq = np.zeros((nt, 4, 3))
    tq[:, 0] = rng.uniform(-1, 1, (nt, 3)) * s.energy_torque_nm
    tq[:, 1] = rng.uniform(0, 1, (nt, 3)) * s.energy_torque_nm
    tq[:, 2] = rng.uniform(1.0, 40.0, (nt, 3))
    tq[:, 3] = rng.uniform(0.0, 2 * np.pi, (nt, 3))
    checks.append(properties.check_energy_balance(p, q0, qd0, tq, eps=min(s.eps_sin, s.eps_u),
        rtol=s.energy_rtol,
                                                  step=s.energy_step_s, duration=s.energy_duration_s))
    centres = 0.5 * (region.cells[:, :2] + region.cells[:, 2:])
    kw = {"max_speed": s.max_speed_mps, "layer_width": s.layer_width}
    k_needed = float(properties.friction_gain_bound(p, centres, friction, **kw).max())
    k_certified = properties.friction_gain_certified(p, region.sin_lower, friction, **kw)
    k_at_target = float(properties.friction_gain_bound(p, np.array([PAPER_TARGETS["smc"]]), friction,
        **kw)[0])
    checks.append(properties.check_friction_gain(p, smc, q, qd, q_des, friction, k_needed, **kw))
    friction_gain = {"k_needed_region_max_N": k_needed, "k_needed_at_smc_target_N": k_at_target,
                     "k_needed_region_certified_N": k_certified,
                     "k_needed_region_max_is": "max over the certified cells' centres (sampled)",
                     "k_configured_N": np.asarray(smc.k).tolist(),
                     "coulomb_Nm": np.asarray(friction.coulomb).tolist(),
                     "viscous_Nms": np.asarray(friction.viscous).tolist(),
                     "max_speed_mps": s.max_speed_mps, "layer_width": s.layer_width}
    return {"checks": checks, "mass_bound": mass_bound, "erratum": erratum, "friction_gain": friction_gain}


def _torque_feasible(p: RobotParams, drive: DriveParams, s: VerifySettings,
                     region: singularity.CertifiedRegion) -> dict[str, Any]:
    """The largest task force available in every direction (cvxpy LPs against the closed-form zonotope
    inradius) over the certified region, for all three arms and each pair."""
    tau_max = np.asarray(drive.torque_limit)
    fpts = _grid_in_region(region, s.force_grid_m)
    force: dict[str, Any] = {"tau_max_Nm": tau_max.tolist(), "grid_m": s.force_grid_m, "points": len(fpts),
                             "lp_directions": s.force_lp_directions, "sets": {}}
    lps = {n_arms: torque.make_force_lp(n_arms, s.force_lp_directions) for n_arms in (2, 3)}
    worst_bracket = 0.0
    force_fine: dict[str, np.ndarray] = {}
    fine_pts = _grid_in_region(region, s.map_grid_m * 2)
    for name, arms in _progress.bar(singularity.SUBSETS.items(), desc="force maps", unit="arm set"):
        fm = torque.force_map(p, fpts, tau_max, arms, lps[len(arms)])
        cf = fm["closed_form"]
        # relative distance of the closed form outside the LP bracket [lower, upper]
        above = np.maximum(cf - fm["lp"], 0.0) / fm["lp"]
        below = np.maximum(fm["lp_lower"] - cf, 0.0) / fm["lp"]
        worst_bracket = max(worst_bracket, float(np.max(np.maximum(above, below))))
        force["sets"][name] = {"min_N": float(cf.min()), "median_N": float(np.median(cf)),
                               "max_N": float(cf.max()), "lp_min_N": float(fm["lp"].min())}
        force_fine[name] = torque.force_map(p, fine_pts, tau_max, arms)["closed_form"]
    # the figure's map (force_map.png): the closed form on a finer grid, whose minima lie nearer the edge
    force["map"] = {"grid_m": s.map_grid_m * 2, "points": len(fine_pts),
                    "min_N": {k: float(v.min()) for k, v in force_fine.items()}}
    force_tol = 1e-6
    check = properties.CheckResult(
        "force_lp_vs_closed_form", worst_bracket <= force_tol, worst_bracket, 4 * len(fpts), force_tol,
        "closed-form zonotope inradius inside the cvxpy LP bracket [t*cos(π/2m), t*] (solver tolerance)")
    return {"force": force, "check": check, "force_fine": force_fine, "fine_pts": fine_pts}


def _loop_json(a: linear.LoopAnalysis) -> dict[str, Any]:
    return {"spectral_radius": a.spectral_radius, "stable": a.stable,
            "poles_abs": np.sort(np.abs(a.poles)).tolist(), "min_damping": float(np.min(a.damping)),
            "gain_margin": a.gain_margin.tolist(), "phase_margin_deg": a.phase_margin.tolist()}


def _envelope(p: RobotParams, plant: PlantParams, smc: SMCGains, velocity_cutoff_hz: float) -> dict[str, Any]:
    """The configured SMC gains against the safe envelope of the default export (:mod:`redpar.envelope`: the
    rig of ``p`` and the plant's drives, the default region and limits, the paper's SMC target), with the β
    limit every command reports, and the check that fails when a gain lies outside it."""
    from .. import envelope as env
    from ..spec import ControllerSpec, Rig, default_limits

    region = env.default_region(p)
    rig = Rig(robot=p, drive=plant.drive, limits=default_limits(plant.drive, region), region=region)
    spec = ControllerSpec.build(rig, smc, PAPER_TARGETS["smc"], velocity_cutoff_hz, "verify")
    result = env.check(rig, spec)
    gain_rows = [v for v in result.violations if v.field in ("beta", "lam", "k", "estimator.cutoff_hz")]
    check = properties.CheckResult(
        "smc_gains_in_envelope", not gain_rows, float(len(gain_rows)), 1, 0.0,
        "the configured SMC gains (Λ, K, β, f_c) inside the safe envelope of the default export: "
        + ("; ".join(v.message for v in gain_rows) if gain_rows else "every bound holds"))
    lim = result.beta
    return {"check": check, "violations": [v.message for v in gain_rows], "model": spec.model,
            "beta_limit": None if lim is None else lim.to_dict(), "limit": lim,
            "bounds": {k: [None if b is None else np.asarray(b).tolist() for b in v]
                       for k, v in result.bounds.items() if k in ("beta", "lam", "k")}}


def _linear(p: RobotParams, plant: PlantParams, smc: SMCGains, pd: PDGains, s: VerifySettings,
            region: singularity.CertifiedRegion, envelope: dict[str, Any], fc: float) -> dict[str, Any]:
    """The linear analysis with the β limit's assumptions (no delay, the filtered velocity at ``fc``, the
    controller's model as the plant): the β_max map over the certified region for the configured gains, the
    python-control cross-check of the limit at its worst point, and the SMC and PD loops at their targets."""
    from .. import envelope as env

    model, ts = envelope["model"], float(plant.drive.sample_period)
    bpts = _grid_in_region(region, s.beta_grid_m)
    loop = env.loop_at_points(model, bpts, ts)
    beta = np.broadcast_to(np.asarray(smc.beta, float), (2,))
    kb = np.asarray(smc.k, float) * beta
    bmap = env.scale_at(loop, np.broadcast_to(np.asarray(smc.lam, float), (len(bpts), 2)),
                        np.broadcast_to(kb, (len(bpts), 2)), fc) * float(beta.min())
    kw = {"plant": model, "sample_period": ts, "velocity_cutoff_hz": fc}
    checks = []
    lim = envelope["limit"]
    if lim is not None:  # independent cross-check with python-control: just inside / outside the limit
        at = lim.worst_point
        a_in = linear.analyse_loop(model, smc.replace(beta=beta * lim.scale * (1 - 1e-3)), at, **kw)
        a_out = linear.analyse_loop(model, smc.replace(beta=beta * lim.scale * (1 + 1e-3)), at, **kw)
        checks.append(properties.CheckResult(
            "beta_max_bracket", bool(a_in.stable and not a_out.stable), abs(a_in.spectral_radius - 1.0), 2,
                1e-3,
            "python-control poles at the β limit's worst pose: stable at 0.999·β_max, unstable at "
            "1.001·β_max "
            "(residual: 1 − ρ inside)"))
    a_smc = linear.analyse_loop(model, smc, PAPER_TARGETS["smc"], **kw)
    a_pd = linear.analyse_loop(model, pd, PAPER_TARGETS["pd"], **kw)
    checks.append(properties.CheckResult(
        "pd_loop_stable", a_pd.stable, a_pd.spectral_radius, 1, 1.0,
        "sampled PD loop at (0.3, 0.15) with the paper's gains: spectral radius < 1"))
    return {"checks": checks, "beta_points": bpts, "beta_map": bmap,
            "linear": {"smc_at_target": _loop_json(a_smc), "pd_at_target": _loop_json(a_pd),
                       "smc_beta": beta.tolist(), "delay_samples": 0, "velocity_cutoff_hz": fc},
            "map": {"region_min": float(bmap.min()), "region_max": float(bmap.max()),
                "region_points": len(bpts)}}


def run_verification(p: RobotParams | None = None, *, plant: PlantParams | None = None,
                     smc: SMCGains | None = None, pd: PDGains | None = None,
                     settings: VerifySettings | None = None, seed: int = 0,
                     velocity_cutoff_hz: float | None = None) -> dict[str, Any]:
    """Run every verification check on robot ``p`` in its working mode; returns report.json's content.

    ``plant`` supplies the friction (friction-gain bound), the torque limit (force maps, the envelope's K
    bound) and the rotor inertia (the controller's model, :func:`redpar.spec.controller_model`, for the β
    limit and the loop analysis); ``velocity_cutoff_hz`` the estimator's bandwidth (default
    :data:`redpar.sim.DEFAULT_VELOCITY_CUTOFF_HZ`).  The configured ``smc`` gains outside the safe envelope
    fail the check ``smc_gains_in_envelope``.
    """
    t_start = time.perf_counter()
    p = RobotParams.paper() if p is None else p
    plant = PlantParams.default() if plant is None else plant
    smc = SMCGains.paper() if smc is None else smc
    pd = PDGains.paper() if pd is None else pd
    s = VerifySettings() if settings is None else settings
    for name, obj, typ in (("p", p, RobotParams), ("plant", plant, PlantParams), ("smc", smc, SMCGains),
                           ("pd", pd, PDGains), ("settings", s, VerifySettings)):
        if not isinstance(obj, typ):
            raise InvalidInputError(f"{name}: expected {typ.__name__}, got {type(obj).__name__}")
    if velocity_cutoff_hz is None:
        from ..spec import default_cutoff_hz

        velocity_cutoff_hz = default_cutoff_hz()
    rng = np.random.default_rng(seed)
    timings: dict[str, float] = {}
    tick = [time.perf_counter()]

    def lap(name: str) -> None:
        now = time.perf_counter()
        timings[name] = now - tick[0]
        tick[0] = now

    steps = _progress.Steps()  # stage lines on stderr, inside a command
    steps.next("certified regions (all three arms and each pair) and the margin maps of the 8 working modes")
    reg = _regions(p, s)
    lap("regions")
    steps.next(f"property checks on {s.n_states} states and {s.n_trajectories} energy trajectories",
               compiling="the model's checks")
    props = _property_checks(p, smc, plant.friction, s, reg["region"], rng)
    lap("properties")
    steps.next("torque-feasible workspace (cvxpy LPs against the closed form)")
    tf = _torque_feasible(p, plant.drive, s, reg["region"])
    lap("torque")
    steps.next("the safe envelope of the configured gains, the β limit, the linear analysis (python-control)")
    envl = _envelope(p, plant, smc, float(velocity_cutoff_hz))
    lin = _linear(p, plant, smc, pd, s, reg["region"], envl, float(velocity_cutoff_hz))
    lap("linear")
    steps.close()
    checks = [*props["checks"], tf["check"], envl["check"], *lin["checks"]]
    result = _result(p, s, reg, props, tf, envl, lin, checks, timings)
    result["_figures"] = {"maps": reg["maps"], "regions": reg["regions"], "force_points": tf["fine_pts"],
                          "force": tf["force_fine"], "beta_points": lin["beta_points"],
                              "beta_map": lin["beta_map"],
                          "rows": reg["rows"]}
    result["timings_s"]["total"] = time.perf_counter() - t_start
    return result


def _result(p: RobotParams, s: VerifySettings, reg: dict[str, Any], props: dict[str, Any], tf: dict[str, Any],
            envl: dict[str, Any], lin: dict[str, Any], checks: list[properties.CheckResult],
            timings: dict[str, float]) -> dict[str, Any]:
    """report.json's content from the steps' results."""
    region, rows = reg["region"], reg["rows"]
    return {
        "robot": {"working_mode": list(region.working_mode), "params": p.to_dict()},
        "settings": dataclasses.asdict(s),
        "setting_reasons": SETTING_REASONS,
        "checks": [c.as_dict() for c in checks],
        "all_passed": all(c.passed for c in checks),
        "certified_region": {
            "description": region.description, "area_m2": region.area_m2, "cells": len(region.cells),
            "finest_cell_m": region.finest_cell_m, "undecided_area_m2": region.undecided_area_m2,
            "reachable_area_m2": rows[0]["reachable_area_m2"],
            "fraction_of_reachable": region.area_m2 / rows[0]["reachable_area_m2"],
            "eps_sin": region.eps_sin, "eps_u": region.eps_u,
            "min_sin_alpha_lower": float(region.sin_lower.min()),
            "min_sigma_u_lower": float(region.sigma_u_lower.min()),
            "mass_eig_lower_bound_kg": props["mass_bound"],
            "contains_paper_targets": reg["targets_in"],
        },
        "redundancy": rows,
        "erratum_28_detected": props["erratum"],
        "beta_limit": envl["beta_limit"],
        "envelope": {"violations": envl["violations"], "bounds": envl["bounds"],
                     "model_actuator_inertia_kgm2": np.asarray(envl["model"].actuator_inertia).tolist()},
        "beta_map": lin["map"],
        "friction_gain": props["friction_gain"],
        "torque_feasible": tf["force"],
        "linear": lin["linear"],
        "timings_s": timings,
    }


def _fmt(v: float) -> str:
    return f"{v:.3e}" if (v != 0 and (abs(v) < 1e-2 or abs(v) >= 1e4)) else f"{v:.4g}"


def _linear_md(r: dict[str, Any]) -> list[str]:
    """report.md's linear-analysis section: the β limit with its assumptions, the map's range, the envelope of
    the configured gains, the SMC and PD loops at their targets."""
    b, bm, envl, cr = r["beta_limit"], r["beta_map"], r["envelope"], r["certified_region"]
    ls, lpd = r["linear"]["smc_at_target"], r["linear"]["pd_at_target"]
    outside = ("yes" if not envl["violations"]
               else "**NO**: " + "; ".join(envl["violations"]).replace("|", "\\|"))
    if b is not None:
        a = b["beta_limit_assumptions"]
        bm_, bb_ = b["beta_max_s_per_m"], b["beta_bound_s_per_m"]
        limit = (f"- **β limit {bm_[0]:.2f}, {bm_[1]:.2f} s/m** (the one every command reports: {a['loop']}, "
                 f"{a['hold']} hold at {a['sample_period_s'] * 1e3:g} ms, no computation delay, the "
                 f"{a['velocity']} at {a['velocity_cutoff_hz']:g} Hz, {a['plant']}; least over {b['points']} "
                 f"poses of the default export region at {tuple(round(v, 4) for v in b['worst_point_m'])} "
                 "m); "
                 f"the envelope's bound with the {a['margin']:g} margin: {bb_[0]:.2f}, {bb_[1]:.2f} s/m")
    else:
        limit = "- β limit: undefined (no pose of the default region is certified)"
    return ["", "## Linear analysis (1 kHz, zero-order hold, no computation delay, the filtered velocity)",
              "", limit,
              f"- over the certified region (ε = {cr['eps_sin']:g}) the limit for the configured gains "
              f"ranges {bm['region_min']:.2f} … {bm['region_max']:.2f} s/m ({bm['region_points']} poses; "
              "beta_max.png)",
              "- configured gains inside the safe envelope: " + outside,
              f"- SMC at the target with the configured β: spectral radius {ls['spectral_radius']:.5f} "
              f"(stable: {ls['stable']}), gain margins {np.round(ls['gain_margin'], 3).tolist()}, "
              f"phase margins {np.round(ls['phase_margin_deg'], 2).tolist()} deg",
              f"- PD at (0.3, 0.15): spectral radius {lpd['spectral_radius']:.5f}, gain margins "
              f"{np.round(lpd['gain_margin'], 2).tolist()}, phase margins "
              f"{np.round(lpd['phase_margin_deg'], 2).tolist()} deg, min damping "
              f"{lpd['min_damping']:.3f}", ""]


def _markdown(r: dict[str, Any]) -> str:
    cr = r["certified_region"]
    fg = r["friction_gain"]
    lines = ["# redpar verify", "",
             f"Robot: the paper's parameters (Table I), working mode {tuple(r['robot']['working_mode'])}.",
             f"Overall: **{'PASS' if r['all_passed'] else 'FAIL'}**.", "", "## Checks", "",
             "| check | passed | worst residual | tolerance | samples | what |", "|---|---|---|---|---|---|"]
    for c in r["checks"]:
        detail = c["detail"].replace("|", "\\|")  # a literal bar inside a Markdown table cell
        lines.append(f"| {c['name']} | {'yes' if c['passed'] else '**NO**'} | {_fmt(c['worst_residual'])} | "
                     f"{_fmt(c['tolerance'])} | {c['samples']} | {detail} |")
    lines += ["", f"Erratum (28) detected: **{r['erratum_28_detected']}**.", "",
              "## Certified singularity-free region", "", cr["description"] + ".", "",
              f"- area {cr['area_m2']:.5f} m² = {100 * cr['fraction_of_reachable']:.1f} % of the reachable "
              f"workspace ({cr['reachable_area_m2']:.5f} m²); undecided at the finest level "
              f"{cr['undecided_area_m2']:.5f} m²",
              f"- certified min |sin α| ≥ {cr['min_sin_alpha_lower']:.4f}, min σ_min(U) ≥ "
              f"{cr['min_sigma_u_lower']:.4f}; λ_min(M̂) ≥ {cr['mass_eig_lower_bound_kg']:.3e} kg on it "
              "(sound, loose)",
              f"- paper targets inside: {cr['contains_paper_targets']}", "",
              "## Redundancy: singularity-free fraction of the three-arm reachable workspace", "",
              f"At ε₁ = {cr['eps_sin']:g}, ε₂ = {cr['eps_u']:g}.", "",
              "| actuated arms | certified area [m²] | certified fraction | sampled fraction |",
              "|---|---|---|---|"]
    for row in r["redundancy"]:
        lines.append(f"| {row['arms']} | {row['certified_area_m2']:.5f} | {row['certified_fraction']:.3f} | "
                     f"{row['sampled_fraction']:.3f} |")
    tf = r["torque_feasible"]
    lines += ["", "## Torque-feasible workspace", "",
              f"Largest task force available in every direction with |τ_i| ≤ {tf['tau_max_Nm']} N·m, "
              f"over the certified region ({tf['points']} points of a {tf['grid_m'] * 1e3:g} mm grid, "
              "one cvxpy LP each, "
              "checked against the closed-form zonotope inradius).", "",
              "| actuated arms | min [N] | median [N] | max [N] |", "|---|---|---|---|"]
    for name, v in tf["sets"].items():
        lines.append(f"| {name} | {v['min_N']:.3f} | {v['median_N']:.3f} | {v['max_N']:.3f} |")
    if "map" in tf:
        from .plots import force_map_note

        fm = tf["map"]
        lines += ["", f"force_map.png (three arms: min {fm['min_N']['1-2-3']:.3f} N): "
                  + force_map_note(fm["grid_m"], fm["points"], tf["grid_m"], tf["points"]) + "."]
    lines += _linear_md(r)
    lines += ["## Friction and the switching gain", "",
              f"With τ_c = {fg['coulomb_Nm']} N·m, b = {fg['viscous_Nms']} N·m·s/rad and ‖q̇‖ ≤ "
              f"{fg['max_speed_mps']} m/s, V̇ < 0 outside the boundary layer ‖βs‖_∞ ≥ {fg['layer_width']:g} "
              f"needs K > {fg['k_needed_region_max_N']:.3f} N over the certified region (max over its cells' "
              f"centres; a sound bound at every point of it: {fg['k_needed_region_certified_N']:.1f} N) "
              f"({fg['k_needed_at_smc_target_N']:.3f} N at the SMC target); configured K = "
              f"{fg['k_configured_N']} N.",
              "", "## Settings", "", "| setting | value | reason |", "|---|---|---|"]
    for k, v in r["settings"].items():
        lines.append(f"| {k} | {v} | {r['setting_reasons'].get(k, '')} |")
    lines += ["", "Figures: margins_modes.png, certified_region.png, redundancy.png, force_map.png, "
              "beta_max.png.",
              "", f"Run time {r['timings_s']['total']:.1f} s."]
    return "\n".join(lines) + "\n"


def write_report(result: dict[str, Any], out: Path) -> list[Path]:
    """Write report.json, report.md and the PNG figures into ``out``; returns the paths."""
    from . import plots  # here, not at the top: matplotlib loads only when figures are written

    out = Path(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InvalidInputError(f"--out {out}: cannot create directory: {exc}") from exc
    figs = result["_figures"]
    paths = plots.write_figures(figs, result, out, PAPER_TARGETS)
    data = {k: v for k, v in result.items() if k != "_figures"}
    paths.append(write_json(out / "report.json", data))
    md = out / "report.md"
    md.write_text(_markdown(data), encoding="utf-8")
    paths.append(md)
    return paths
