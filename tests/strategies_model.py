"""Hypothesis strategies for the model tests: reachable poses with a margin, in any mode."""

from __future__ import annotations

import itertools

import jax
import numpy as np
from hypothesis import reject
from hypothesis import strategies as st

from redpar import RobotParams
from redpar import model_jax as mj

MODES = list(itertools.product((1, -1), repeat=3))
PAPER = {m: RobotParams.paper(m) for m in MODES}


@jax.jit
def _pose_quality(p, q):
    mg = mj.singularity_margins(p, q)
    return mj.reachable(p, q, margin=1e-3), mg.sin_alpha.min(), mg.sigma_min_u


@st.composite
def poses(draw, mode=None, min_sin=0.05, min_sigma_u=0.05):
    """(params, q) with q reachable and at least ``min_sin``/``min_sigma_u`` from singularities."""
    m = draw(st.sampled_from(MODES)) if mode is None else mode
    p = PAPER[m]
    for _ in range(200):
        x = draw(st.floats(0.0, 0.41, allow_nan=False))
        y = draw(st.floats(-0.05, 0.40, allow_nan=False))
        q = np.array([x, y])
        ok, s_min, sig_u = _pose_quality(p, q)
        if bool(ok) and float(s_min) >= min_sin and float(sig_u) >= min_sigma_u:
            return p, q
    reject()


velocities = st.tuples(st.floats(-1.0, 1.0), st.floats(-1.0, 1.0)).map(np.array)
