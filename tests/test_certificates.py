"""Every step of the certificates as a claim, against sampled ground truth where it is worst, with its
tightness: the region's cell bounds (distances, |sin α|, ψ, σ_min(U)), the M̂ lower bound and the
friction gain bound (redpar.verify.claims)."""

from __future__ import annotations

import numpy as np
import pytest

from redpar.params import FrictionParams, RobotParams, SMCGains
from redpar.verify import properties as pr
from redpar.verify import singularity as sg
from redpar.verify.claims import Claim

P = RobotParams.paper()
#: A robot with almost massless distal links: the M̂ bound's dropped terms vanish, so it is attained
#: (at |cos α| = 1, |sin α| = 1) and its σ_min(U)² law is the true one near a parallel singularity.
LIGHT = P.replace(distal_mass=np.full(3, 1e-4), distal_inertia=np.full(3, 1e-8))
#: Working modes with (1, 1, 1)'s symmetric neighbours: (1, 1, −1) has parallel singularities inside
#: the reachable workspace (σ_min(U) down to 0.04 on a 5 mm grid), (1, 1, 1) has none.
MODES = [(1, 1, 1), (1, 1, -1), (-1, 1, -1)]


def _cells(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    c = np.column_stack([rng.uniform(0.0, 0.41, n), rng.uniform(-0.05, 0.4, n)])
    return c, rng.uniform(2e-4, 0.01, n)  # the quadtree's cells are 1–16 mm


def _poses(p: RobotParams, n: int, seed: int, eps: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    lo, hi = sg.workspace_box(p)
    pts = np.random.default_rng(seed).uniform(lo, hi, (6 * n, 2))
    pm = sg.margins_at(p, pts)
    ok = pm.reachable & (pm.sin_alpha.min(axis=1) > eps) & (pm.sigma_min_u > 0.5 * eps)
    return pts[ok][:n], np.asarray(pm.sigma_min_u)[ok][:n]


def test_claim_sides_and_factor():
    c = Claim("x", "lhs ≤ rhs", np.array([[1.0, 2.0], [1.0, 4.0]]), np.array([[4.0], [8.0]]))
    assert c.holds and c.worst == -2.0
    np.testing.assert_allclose(c.factor(axis=1), [2.0, 2.0])  # min rhs / max lhs per row
    np.testing.assert_allclose(c.ratio(), [[4.0, 2.0], [8.0, 2.0]])
    assert not Claim("y", "", np.array([1.0, np.nan]), np.array([2.0, 2.0])).holds  # NaN never holds
    assert Claim("z", "", np.array([1.0 + 1e-13]), np.array([1.0]), atol=1e-12).holds
    assert c.as_dict()["samples"] == 4 and c.as_dict()["closest_ratio"] == 2.0


# --------------------------------------------------------------------------- the region's cells


@pytest.fixture(scope="module", params=[(m, a) for m in MODES for a in ((0, 1, 2), (0, 1), (1, 2))],
                ids=lambda v: f"mode{v[0]}-arms{v[1]}")
def cell_claims(request):
    mode, arms = request.param
    p = P.replace(working_mode=mode)
    c, h = _cells(1500, seed=sum(mode) + len(arms))
    return sg.cell_claims(p, c, h, sg.cell_probe_points(p, c, h, per_edge=8), arms)


def test_every_cell_claim_holds_at_corners_edges_and_nearest_points(cell_claims):
    assert set(cell_claims) == {"distance_lower", "distance_upper", "sin_lower", "sin_upper", "phi", "gamma",
                                "psi", "sigma2_change", "sigma_lower", "sigma_upper"}
    for name, claim in cell_claims.items():
        assert claim.holds, (name, claim.worst)
        assert claim.name == name and "≤" in claim.statement
    # enough reachable cells to mean something (the others get only the distance claims)
    assert np.broadcast_arrays(cell_claims["psi"].lhs, cell_claims["psi"].rhs)[0].shape[0] > 300


def _per_cell(claim: Claim) -> np.ndarray:
    lhs, rhs = np.broadcast_arrays(claim.lhs, claim.rhs)
    f = claim.factor(axis=1)  # per cell (and arm)
    return f[np.isfinite(f) & (np.max(lhs, axis=1) > 0)]


def test_exact_cell_steps_are_attained(cell_claims):
    """Steps 1–3's exact ranges are attained at the probe points (the farthest corner, the nearest
    point, the distance extremes): factor 1 to rounding, so a bound loosened in any way fails."""
    for name in ("distance_lower", "distance_upper", "sin_lower", "gamma"):
        f = _per_cell(cell_claims[name])
        assert f.size > 0 and f.max() < 1 + 1e-6, (name, f.max())


def test_lipschitz_steps_are_within_their_stated_factors(cell_claims):
    # φ: the bound asin(ρ/d) with ρ = √2·h is attained at a corner along the tangent; a cell seen along an
    # axis has its farthest tangential offset h, a factor √2 less (plus the curvature at h/d ≤ 0.1)
    phi = cell_claims["phi"]
    small = np.min(np.broadcast_arrays(phi.lhs, phi.rhs)[1], axis=1) < 0.1  # cells with ρ/d < 0.1
    f = phi.factor(axis=1)[small]
    assert small.sum() > 1000 and f.min() >= 1.0 and f.max() < 1.45
    # ψ: Δψ = Δφ + Δγ' is attained by neither alone; max|Δψ| ≥ max(Δφ/√2, Δγ') gives a factor ≤ 1 + √2
    f = _per_cell(cell_claims["psi"])
    assert f.max() < 1 + np.sqrt(2)
    # σ²: the triangle inequality through Σ|sin Δψ_i| is not tight where σ² is stationary at the centre or
    # the arms' ψ turn together (a two-arm σ² sees only ψ_i − ψ_j), so per cell it can be loose; its median
    # over the cells is 2.0–3.8, and 12.3 for arms 1–2 in mode (−1, 1, −1) (measured); a √slack bound
    # (cells' slack 0.01–0.1) would multiply these by 3–10
    assert np.median(_per_cell(cell_claims["sigma2_change"])) < 15.0
    # the certified σ bounds themselves: median factor 1.06–1.12 (lower), 1.05–1.74 (upper), measured
    assert np.median(_per_cell(cell_claims["sigma_lower"])) < 1.3
    assert np.median(_per_cell(cell_claims["sigma_upper"])) < 2.0


@pytest.mark.parametrize("arm", [0, 1, 2])
def test_the_lipschitz_radius_is_the_half_diagonal(arm):
    """A cell seen from A_i at 45° to the axes: its corner along the tangent is √2·h from the centre and
    turns φ_i by atan(√2 h/d) > asin(h/d), so a radius of h (the half-side) would be unsound there."""
    base = np.asarray(P.base_positions)[arm]
    centroid = np.asarray(P.base_positions).mean(axis=0)
    d, h = 0.1, 0.004
    ang = np.arctan2(*(centroid - base)[::-1])
    ang = np.round((ang - np.pi / 4) / (np.pi / 2)) * (np.pi / 2) + np.pi / 4  # the diagonal nearest
    c = base + d * np.array([np.cos(ang), np.sin(ang)])
    corner = c + h * np.sign(np.array([-np.sin(ang), np.cos(ang)]))  # tangential corner
    cl = sg.cell_claims(P, c[None], h, corner[None, None], (0, 1, 2))
    turn = cl["phi"].lhs[0, 0, arm]
    assert turn == pytest.approx(np.arctan(np.sqrt(2) * h / d), rel=1e-9)
    assert turn > np.arcsin(h / d) * 1.4
    assert cl["phi"].holds and cl["phi"].rhs[0, 0, arm] == pytest.approx(np.arcsin(np.sqrt(2) * h / d))


def test_cell_claims_refuse_points_outside_their_cells():
    from redpar.errors import InvalidInputError

    c = np.array([[0.2, 0.1]])
    with pytest.raises(InvalidInputError, match="lie in its cell"):
        sg.cell_claims(P, c, 0.001, np.array([[[0.2, 0.102]]]))
    with pytest.raises(InvalidInputError, match="points"):
        sg.cell_claims(P, c, 0.001, np.zeros((2, 1, 2)))


# --------------------------------------------------------------------------- M̂ lower bound


def test_mass_bound_steps_hold_and_the_bound_is_within_3x_for_the_paper_robot():
    pts, _ = _poses(P, 600, seed=4)
    cl = pr.mass_bound_claims(P, pts)
    for name, claim in cl.items():
        assert claim.holds, (name, claim.worst)
        assert claim.name == name and "≤" in claim.statement  # what the report prints for it
    # measured: λ_min(M̂) is 2.78× the bound at the best pose (σ_min(U) ≈ 1.2, about the centroid; 30000
    # poses), 2.80× here; the distal links' own inertia (c_i ψ̇²) is what the bound leaves out
    assert cl["mass"].ratio().min() < 3.0
    # the Schur step is exact at |cos α| = 1 and the J/U step at |sin α| = 1: both are approached
    assert cl["schur"].ratio().min() < 1.05
    assert cl["jacobian"].ratio().min() < 1.05


@pytest.mark.parametrize("mode", MODES)
def test_mass_bound_is_attained_for_light_distal_links_near_parallel_singularities(mode):
    """With the distal links' terms ~0 the only loss left is 1/sin²α, so the bound is attained where
    |sin α| ≈ 1 and stays within 3× of λ_min(M̂) where σ_min(U) < 0.15: there λ_min falls like
    σ_min(U)², so a bound in σ_min(U) (not squared) would exceed it tenfold at σ = 0.1."""
    p = LIGHT.replace(working_mode=mode)
    pts, sig = _poses(p, 3000, seed=5)
    cl = pr.mass_bound_claims(p, pts)
    assert cl["mass"].holds and cl["schur"].holds and cl["jacobian"].holds
    r = cl["mass"].ratio()
    assert r.min() < 1.02
    near = sig < 0.15
    if mode != (1, 1, 1):  # (1, 1, 1) has no parallel singularity in its workspace
        assert near.sum() > 20
        assert r[near].max() < 3.0  # measured 1.25–2.7


def test_mass_matrix_lower_bound_at_the_centroid_is_the_schur_term():
    # s_i ≥ J1 + I_act: the proximal link's inertia about its joint and the rotor's
    j1 = np.asarray(P.proximal_mass) * np.asarray(P.proximal_com) ** 2 + np.asarray(P.proximal_inertia)
    assert np.all(pr.proximal_schur(P) >= j1)
    # m_e adds to λ_min of M̂ exactly (the payload's ½m_e‖q̇‖²), and so to the bound
    heavy = P.replace(end_effector_mass=0.3)
    assert pr.mass_matrix_lower_bound(heavy, 0.5) == pytest.approx(pr.mass_matrix_lower_bound(P, 0.5) + 0.3)
    pts, _ = _poses(P, 50, seed=6)
    lam0 = pr.mass_bound_claims(P, pts)["mass"].rhs
    lam1 = pr.mass_bound_claims(heavy, pts)["mass"].rhs
    np.testing.assert_allclose(lam1 - lam0, 0.3, rtol=1e-9)


# --------------------------------------------------------------------------- friction gain


@pytest.fixture(scope="module")
def friction_case():
    pts, _ = _poses(P, 300, seed=7, eps=0.1)
    f = FrictionParams(viscous=(0.006, 0.012, 0.009), coulomb=(0.03, 0.05, 0.08))  # per joint
    return pts, f, pr.friction_gain_claims(P, pts, f)


def test_friction_gain_steps_hold_and_are_tight(friction_case):
    pts, f, cl = friction_case
    assert cl["friction_axis"].holds and cl["gain"].holds
    # |(Jᵀf)_i| ≤ φ_i is attained at a vertex friction: the maximum over the 8 is φ_i exactly
    lhs = np.max(cl["friction_axis"].lhs, axis=1)
    np.testing.assert_allclose(lhs, cl["friction_axis"].rhs[:, 0, :], rtol=1e-12)
    # the needed gain lies in [max_i φ_i, φ_1 + φ_2]/tanh(w): the bound is within 2× of it
    r = cl["gain"].ratio()
    assert r.min() >= 1.0 and r.max() <= 2.0
    phi_max = np.max(cl["friction_axis"].rhs[:, 0, :], axis=1) / np.tanh(pr.DEFAULT_LAYER_WIDTH)
    assert np.all(cl["gain"].lhs >= phi_max * (1 - 1e-12))
    # at most poses the worst s is oblique: the needed gain exceeds max_i φ_i/tanh(w) strictly
    assert np.mean(cl["gain"].lhs > phi_max * 1.01) > 0.5


def test_the_needed_gain_is_where_the_closed_loop_loses_dissipation(friction_case):
    """At s = δt* (the worst direction) and the worst friction, the model's V̇ (by jax.jvp along the
    closed loop) is > 0 with K 0.1 % below the needed gain and < 0 with the bound."""
    pts, f, cl = friction_case
    g = SMCGains.paper()
    need, t = pr.friction_gain_needed(P, pts[:40], f)
    np.testing.assert_allclose(need, cl["gain"].lhs[:40], rtol=1e-12)
    delta = pr.DEFAULT_LAYER_WIDTH / float(np.asarray(g.beta)[0])
    s = delta * (1 + 1e-9) * t
    q_des = pts[:40] - s / np.asarray(g.lam)  # at rest: s = Λ(q − q_d)
    qd = np.zeros_like(s)
    for k in range(40):
        one = slice(k, k + 1)
        below = pr.check_friction_gain(P, g, pts[one], qd[one], q_des[one], f, need[k] * (1 - 1e-3))
        assert not below.passed and below.worst_residual > 0
    ok = pr.check_friction_gain(P, g, pts[:40], qd, q_des, f, float(cl["gain"].rhs[:40].max()))
    assert ok.passed


def test_friction_gain_certified_dominates_the_pointwise_bound_where_the_margin_holds(friction_case):
    pts, f, cl = friction_case
    sin_min = np.asarray(sg.margins_at(P, pts).sin_alpha).min(axis=1)
    # per pose, with the pose's own margin as the set's: never below the pointwise bound, and within
    # √2·(max_j ‖J_j‖ l1 s)⁻¹-type slack: measured ≤ 6× at these poses
    cert = np.array([pr.friction_gain_certified(P, [s], f) for s in sin_min])
    assert np.all(cert >= cl["gain"].rhs * (1 - 1e-12))
    assert np.max(cert / cl["gain"].rhs) < 10.0


# --------------------------------------------------------------------------- force map


@pytest.mark.parametrize("arms", [(0, 1, 2), (0, 1)])
def test_force_map_bounds_hold_and_are_tight(arms):
    from redpar.verify import torque as tq

    pts, _ = _poses(P, 12, seed=8, eps=0.1)
    lp = tq.make_force_lp(len(arms))
    tau = np.array([2.0, 1.5, 1.0])
    cl = tq.force_claims(P, pts, tau, lp, arms)
    assert all(c.holds for c in cl.values()), {k: c.worst for k, c in cl.items()}
    # the inradius is the support function's minimum (at a kink, d ⟂ some g_k): the least of 4096
    # directions exceeds it by at most the sampling error Σ‖τ̄_i g_i‖·π/4096
    from redpar import model_jax as mj

    jac = np.stack([np.asarray(mj.jacobian_active(P, q))[list(arms)] for q in pts])
    err = np.sum(np.linalg.norm(jac * tau[list(arms)][None, :, None], axis=2), axis=1) * np.pi / 4096
    f = cl["support"].factor(axis=1)
    r0 = np.asarray(cl["support"].lhs)[:, 0]
    assert np.all(f >= 1.0) and np.all(f <= 1.0 + err / r0)
    # the LP's bracket is cos(π/2m) wide: t*/r ≤ 1/cos(π/64) = 1.0012
    r = cl["lp_upper"].ratio()
    assert r.min() >= 1 - 1e-7 and r.max() <= 1 / np.cos(np.pi / 64) + 1e-7
