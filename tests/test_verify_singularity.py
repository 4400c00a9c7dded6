"""Singularity margins, the certified region (soundness), sharding and redundancy."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import minimize

from redpar.errors import InvalidInputError
from redpar.params import RobotParams
from redpar.verify import singularity as sg
from redpar.verify.strategies import WORKING_MODES

P = RobotParams.paper()
EPS = (sg.DEFAULT_EPS_SIN, sg.DEFAULT_EPS_U)


@pytest.fixture(scope="module")
def comparison():
    return sg.redundancy_comparison(P)


def _uniform_in_cells(cells: np.ndarray, n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    c = cells[rng.integers(0, len(cells), n)]
    u = rng.uniform(size=(n, 2))
    return np.column_stack([c[:, 0] + u[:, 0] * (c[:, 2] - c[:, 0]), c[:, 1] + u[:, 1] * (c[:, 3] - c[:, 1])])


def test_sigma_closed_form_matches_model_all_modes():
    lo, hi = sg.workspace_box(P)
    xs, ys = np.linspace(lo[0], hi[0], 40), np.linspace(lo[1], hi[1], 40)
    for mode in WORKING_MODES:
        g = sg.margins_grid(P.replace(working_mode=mode), xs, ys)
        m = g.reachable
        assert m.sum() > 500
        np.testing.assert_allclose(sg.sigma_min_u_subset(g.psi, (0, 1, 2))[m], g.sigma_min_u[m], atol=1e-12)


@pytest.mark.parametrize("name", list(sg.SUBSETS))
def test_dense_sampling_inside_region_never_violates(comparison, name):
    region = comparison[1][name]
    arms = list(region.arms)
    pts = _uniform_in_cells(region.cells, 20000, seed=len(name))
    # also every corner of every cell (the closed cells are certified)
    c = region.cells
    corners = np.concatenate([c[:, [0, 1]], c[:, [2, 1]], c[:, [0, 3]], c[:, [2, 3]]])
    pm = sg.margins_at(P, np.concatenate([pts, corners]))
    assert pm.reachable.all()
    assert pm.sin_alpha[:, arms].min() >= region.eps_sin
    assert sg.sigma_min_u_subset(pm.psi, arms).min() >= region.eps_u


def test_known_singular_poses_lie_outside(comparison):
    regions = comparison[1]
    # serial (type I): arm 1 stretched, d1 = 2L, yet arms 2 and 3 reach it
    q1 = np.asarray(P.base_positions[0]) + 0.4 * np.array([np.cos(np.pi / 6), np.sin(np.pi / 6)])
    pm = sg.margins_at(P, q1[None] * (1 - 1e-12))
    assert pm.sin_alpha[0, 0] < 1e-5
    for reg in regions.values():
        assert not sg.region_contains(reg, q1)[0]
    # parallel (type II) of the subset 1-2: u1 ∥ u2, found by minimising σ_min(U_12)
    lo, hi = sg.workspace_box(P)
    g = sg.margins_grid(P, np.linspace(lo[0], hi[0], 120), np.linspace(lo[1], hi[1], 120))
    ok = g.reachable & (g.sin_alpha.min(axis=-1) > 0.3)
    sig12 = np.where(ok, sg.sigma_min_u_subset(g.psi, (0, 1)), 9.0)
    j, i = np.unravel_index(np.argmin(sig12), sig12.shape)
    f = lambda q: float(sg.sigma_min_u_subset(sg.margins_at(P, q[None]).psi, (0, 1))[0] ** 2)
    res = minimize(f, np.array([g.x[i], g.y[j]]), method="Nelder-Mead",
                   options={"xatol": 1e-10, "fatol": 1e-14})
    q2 = res.x
    assert res.fun < 1e-8
    pm2 = sg.margins_at(P, q2[None])
    assert pm2.reachable[0] and pm2.sigma_min_u[0] > 0.5  # the three-arm robot is fine there
    assert not sg.region_contains(regions["1-2"], q2)[0]
    assert sg.region_contains(regions["1-2-3"], q2)[0]


@settings(max_examples=40)
@given(x=st.floats(0.0, 0.41), y=st.floats(-0.05, 0.4), half=st.floats(1e-4, 0.02),
       arms=st.sampled_from(list(sg.SUBSETS.values())), mode=st.sampled_from(WORKING_MODES),
       seed=st.integers(0, 2**31 - 1))
def test_cell_bounds_are_sound(x, y, half, arms, mode, seed):
    p = P.replace(working_mode=mode)
    b = sg.cell_bounds(p, np.array([[x, y]]), half, arms)
    rng = np.random.default_rng(seed)
    pts = np.array([x, y]) + rng.uniform(-half, half, size=(200, 2))
    pts = np.concatenate([pts, np.array([x, y]) + half * np.array([[1, 1], [1, -1], [-1, 1], [-1, -1]])])
    pm = sg.margins_at(p, pts)
    a = list(arms)
    if b.reachable[0]:
        assert pm.reachable.all()
        assert np.all(pm.sin_alpha >= b.sin_lower[0] - 1e-12)
        assert np.all(pm.sin_alpha <= b.sin_upper[0] + 1e-12)
        sig = sg.sigma_min_u_subset(pm.psi, a)
        assert np.all(sig >= b.sigma_lower[0] - 1e-12)
        assert np.all(sig <= b.sigma_upper[0] + 1e-12)
    else:
        assert b.sigma_lower[0] == 0.0


def test_redundancy_removes_parallel_singularities(comparison):
    rows = {r["arms"]: r for r in comparison[0]}
    full = rows["1-2-3"]
    assert full["certified_fraction"] > 0.95
    assert full["certified_fraction"] <= full["sampled_fraction"] + 0.01  # certified ⊂ free, up to grid
    for name in ("1-2", "1-3", "2-3"):
        assert rows[name]["certified_fraction"] < full["certified_fraction"] - 0.05
        assert rows[name]["sampled_fraction"] < full["sampled_fraction"] - 0.03
    # the equilateral geometry makes the three subsets alike
    fr = [rows[n]["certified_fraction"] for n in ("1-2", "1-3", "2-3")]
    assert max(fr) - min(fr) < 0.01
    # the reachable area against the exact intersection of three discs is checked by the midpoint rule
    assert abs(full["reachable_area_m2"] - sg.reachable_area(P, step=2.5e-4)) < 2e-4


def test_region_contains_paper_targets(comparison):
    reg = comparison[1]["1-2-3"]
    assert sg.region_contains(reg, np.array([[0.3, 0.1], [0.3, 0.15]])).all()
    assert reg.area_m2 == pytest.approx(np.sum((reg.cells[:, 2] - reg.cells[:, 0])
                                               * (reg.cells[:, 3] - reg.cells[:, 1])))
    assert "everywhere" in reg.description


def test_bad_inputs_raise_typed_errors():
    with pytest.raises(InvalidInputError):
        sg.certify_region(P, eps_sin=0.0)
    with pytest.raises(InvalidInputError):
        sg.certify_region(P, arms=(0, 0))
    with pytest.raises(InvalidInputError):
        sg.margins_grid(P, np.array([np.nan]), np.array([0.1]))
    with pytest.raises(InvalidInputError):
        sg.certify_region("robot")  # type: ignore[arg-type]
    for bad in ({"h0": 0.0}, {"h0": -0.01}, {"levels": 9}, {"levels": -1}):
        with pytest.raises(InvalidInputError, match="h0 > 0"):
            sg.certify_region(P, **bad)
    with pytest.raises(InvalidInputError, match="non-empty"):
        sg.margins_grid(P, np.array([]), np.array([0.1]))
    one = sg.margins_grid(P, np.array([0.205]), np.array([0.118]))  # a one-point grid is a grid
    assert one.sin_alpha.shape == (1, 1, 3) and one.reachable.all() and one.sigma_min_u[0, 0] > 0
    for half in (0.0, -0.01, np.nan):  # a cell of no size, a negative one, NaN: refused, never bounded
        with pytest.raises(InvalidInputError, match="half > 0"):
            sg.cell_bounds(P, [[0.205, 0.118]], half)


def test_a_region_with_no_certified_cell_is_empty_not_an_error():
    # |sin α| ≥ 0.999 holds nowhere over a whole coarse cell: nothing is kept, at any level
    reg = sg.certify_region(P, eps_sin=0.999, levels=0)
    assert reg.cells.shape == (0, 4) and reg.area_m2 == 0.0
    assert not sg.region_contains(reg, np.array([[0.205, 0.118]])).any()


def test_grid_sharded_over_two_devices(tmp_path):
    lo, hi = sg.workspace_box(P)
    xs, ys = np.linspace(lo[0], hi[0], 37), np.linspace(lo[1], hi[1], 29)
    ref = sg.margins_grid(P, xs, ys)
    assert ref.devices == 1
    script = textwrap.dedent(f"""
        import json, numpy as np, jax
        from redpar.params import RobotParams
        from redpar.verify import singularity as sg
        assert len(jax.devices()) == 2
        g = sg.margins_grid(RobotParams.paper(), np.linspace({lo[0]!r}, {hi[0]!r}, 37),
                            np.linspace({lo[1]!r}, {hi[1]!r}, 29))
        np.savez({str(tmp_path / "g.npz")!r}, s=g.sin_alpha, u=g.sigma_min_u, r=g.reachable)
        print(json.dumps({{"devices": g.devices}}))
    """)
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2", JAX_PLATFORMS="cpu")
    out = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout.strip().splitlines()[-1])["devices"] == 2
    d = np.load(tmp_path / "g.npz")
    np.testing.assert_array_equal(d["r"], ref.reachable)
    m = ref.reachable
    np.testing.assert_allclose(d["s"][m], ref.sin_alpha[m], atol=1e-14)
    np.testing.assert_allclose(d["u"][m], ref.sigma_min_u[m], atol=1e-14)
