"""The workspace region the deployed controller may operate in, and a fast membership test for the loop.

A region is stored in the artifact under a general schema — ``{"shape": ..., "description": ..., "params":
{...}, "margins": {...}, "source": ...}`` — with four shapes: ``disc`` (``centre_m`` (2,), ``radius_m``),
``box`` (``lo_m`` (2,), ``hi_m`` (2,)), ``polygon`` (``vertices_m`` (n, 2), a simple polygon) and ``cells``
(``cells_m`` (n, 4) rows x0, y0, x1, y1 of closed axis-aligned cells on a common grid of side ``grid_m`` —
the output of :func:`redpar.verify.singularity.certify_region`; membership is a lookup in a bitmap of the
grid, O(1) per tick).  ``margins`` says what the region certifies (for example min_i |sin α_i| ≥ 0.3 and
σ_min(U) ≥ 0.3 everywhere inside it).

:func:`conservative_disc` computes the default region when no certified region from :mod:`redpar.verify` is
available: the largest disc about the base centroid on which the singularity margins of
:func:`redpar.model_jax.singularity_margins` stay above the thresholds, checked on a dense polar grid and
then shrunk by one grid step (the margins are Lipschitz in q, so a grid step of the order of a millimetre
is conservative by construction for thresholds well above 0).  This runs at export time (JAX allowed); the
loop only calls the closed-form :meth:`Region.contains`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..errors import ArtifactError, InvalidInputError
from ..params import RobotParams

__all__ = ["Region", "certified_cells", "conservative_disc"]

_SHAPES = ("disc", "box", "polygon", "cells")


@dataclass(frozen=True)
class Region:
    """A planar region of the end point C (world frame, metres) with what it certifies.

    Attributes:
        shape: ``"disc"``, ``"box"`` or ``"polygon"``.
        params: shape parameters (see the module docstring).
        description: one line for people.
        margins: the guarantees inside the region (name → value), e.g. ``{"min_sin_alpha": 0.3}``.
        source: the function (and module) that produced it.
    """

    shape: str
    params: Mapping[str, Any]
    description: str = ""
    margins: Mapping[str, float] = field(default_factory=dict)
    source: str = ""

    def __post_init__(self) -> None:
        if self.shape not in _SHAPES:
            raise ArtifactError(f"region shape {self.shape!r} is not one of {_SHAPES}")
        try:
            if self.shape == "disc":
                c = [float(v) for v in self.params["centre_m"]]
                r = float(self.params["radius_m"])
                ok = len(c) == 2 and r > 0 and all(map(math.isfinite, (*c, r)))
                fast = (c[0], c[1], r * r)
            elif self.shape == "box":
                lo = [float(v) for v in self.params["lo_m"]]
                hi = [float(v) for v in self.params["hi_m"]]
                ok = len(lo) == 2 and len(hi) == 2 and lo[0] < hi[0] and lo[1] < hi[1]
                fast = (lo[0], lo[1], hi[0], hi[1])
            elif self.shape == "cells":
                fast, ok = _cells_bitmap(
                    np.asarray(self.params["cells_m"], dtype=float), float(self.params["grid_m"])
                )
            else:
                vs = np.asarray(self.params["vertices_m"], dtype=float)
                ok = vs.ndim == 2 and vs.shape[1] == 2 and vs.shape[0] >= 3 and bool(np.all(np.isfinite(vs)))
                fast = tuple((float(a), float(b)) for a, b in vs) if ok else ()
        except (KeyError, TypeError, ValueError) as exc:
            raise ArtifactError(
                f"region {self.shape!r}: bad parameters {dict(self.params)!r} ({exc})"
            ) from exc
        if not ok:
            raise ArtifactError(f"region {self.shape!r}: invalid parameters {dict(self.params)!r}")
        object.__setattr__(self, "_fast", fast)

    def contains(self, x: float, y: float) -> bool:
        """Whether (x, y) [m] lies in the region (closed form, no allocation)."""
        f = self._fast  # type: ignore[attr-defined]
        if self.shape == "disc":
            dx = x - f[0]
            dy = y - f[1]
            return dx * dx + dy * dy <= f[2]
        if self.shape == "box":
            return f[0] <= x <= f[2] and f[1] <= y <= f[3]
        if self.shape == "cells":
            ox, oy, inv_h, nx, ny, bits = f
            u = (x - ox) * inv_h
            v = (y - oy) * inv_h
            if 0.0 <= u < nx and 0.0 <= v < ny:
                return bits[int(v) * nx + int(u)] == 1
            return False
        inside = False  # even–odd rule
        n = len(f)
        x0, y0 = f[n - 1]
        for x1, y1 in f:
            if (y1 > y) != (y0 > y) and x < (x0 - x1) * (y - y1) / (y0 - y1) + x1:
                inside = not inside
            x0, y0 = x1, y1
        return inside

    def bounds(self) -> tuple[float, float, float, float]:
        """The bounding box (x_min, y_min, x_max, y_max) [m] of the region."""
        f = self._fast  # type: ignore[attr-defined]
        if self.shape == "disc":
            r = math.sqrt(f[2])
            return (f[0] - r, f[1] - r, f[0] + r, f[1] + r)
        if self.shape == "box":
            return (f[0], f[1], f[2], f[3])
        if self.shape == "cells":
            ox, oy, inv_h, nx, ny, _ = f
            return (ox, oy, ox + nx / inv_h, oy + ny / inv_h)
        xs = [v[0] for v in f]
        ys = [v[1] for v in f]
        return (min(xs), min(ys), max(xs), max(ys))

    def contains_many(self, points: Any) -> np.ndarray:
        """:meth:`contains` for many points (n, 2) [m] at once (NumPy, for export/load time); returns (n,)
        bool."""
        pts = np.asarray(points, dtype=float).reshape(-1, 2)
        x, y = pts[:, 0], pts[:, 1]
        f = self._fast  # type: ignore[attr-defined]
        if self.shape == "disc":
            return (x - f[0]) ** 2 + (y - f[1]) ** 2 <= f[2]
        if self.shape == "box":
            return (f[0] <= x) & (x <= f[2]) & (f[1] <= y) & (y <= f[3])
        if self.shape == "cells":
            ox, oy, inv_h, nx, ny, bits = f
            u = (x - ox) * inv_h
            v = (y - oy) * inv_h
            ok = (u >= 0.0) & (u < nx) & (v >= 0.0) & (v < ny)
            idx = np.where(ok, np.floor(v).clip(0, ny - 1) * nx + np.floor(u).clip(0, nx - 1), 0).astype(
                np.int64
            )
            return ok & (np.frombuffer(bits, dtype=np.uint8)[idx] == 1)
        inside = np.zeros(len(pts), dtype=bool)  # even–odd rule, as contains()
        n = len(f)
        x0, y0 = f[n - 1]
        for x1, y1 in f:
            with np.errstate(divide="ignore", invalid="ignore"):
                cross = (y1 > y) != (y0 > y)
                xi = (x0 - x1) * (y - y1) / (y0 - y1) + x1 if y0 != y1 else np.full_like(x, np.inf)
            inside ^= cross & (x < xi)
            x0, y0 = x1, y1
        return inside

    def sample_points(self, step: float, boundary: bool = True) -> np.ndarray:
        """Points (n, 2) [m] covering the region: the nodes of a grid of side ``step`` that lie inside,
        and (``boundary``) points every ``step`` along the boundary (disc: the circle; box and polygon: the
        edges, moved 1 nm along the inward normal; cells: every cell's corners, 1 nm inside, and centre),
        so that each belongs to the closed region.  Used at export/load time to check the region against
        bounds that hold pointwise (the certified region, the torque reserve)."""
        if not (step > 0 and math.isfinite(step)):
            raise InvalidInputError(f"sample step must be > 0, got {step}")
        x0, y0, x1, y1 = self.bounds()
        nx = int(math.floor((x1 - x0) / step)) + 1
        ny = int(math.floor((y1 - y0) / step)) + 1
        if nx * ny > 4_000_000:
            raise InvalidInputError(
                f"region {self.shape!r} spans {x1 - x0:.3g} × {y1 - y0:.3g} m: too large to sample "
                f"at {step} m"
            )
        gx, gy = np.meshgrid(x0 + step * np.arange(nx), y0 + step * np.arange(ny))
        grid = np.stack([gx.ravel(), gy.ravel()], axis=-1)
        grid = grid[self.contains_many(grid)]
        if not boundary:
            return grid
        f = self._fast  # type: ignore[attr-defined]
        eps = 1e-9
        if self.shape == "disc":
            r = math.sqrt(f[2])
            n = max(8, int(math.ceil(2 * math.pi * r / step)))
            a = np.linspace(0.0, 2 * math.pi, n, endpoint=False)
            edge = np.stack([f[0] + (r - eps) * np.cos(a), f[1] + (r - eps) * np.sin(a)], axis=-1)
        elif self.shape == "cells":
            c = np.asarray(self.params["cells_m"], dtype=float)
            edge = np.concatenate(
                [
                    np.stack([c[:, 0] + eps, c[:, 1] + eps], -1),
                    np.stack([c[:, 2] - eps, c[:, 1] + eps], -1),
                    np.stack([c[:, 0] + eps, c[:, 3] - eps], -1),
                    np.stack([c[:, 2] - eps, c[:, 3] - eps], -1),
                    0.5 * (c[:, :2] + c[:, 2:]),
                ]
            )
        else:
            if self.shape == "box":
                verts = np.array([[f[0], f[1]], [f[2], f[1]], [f[2], f[3]], [f[0], f[3]]])
            else:
                verts = np.asarray(f, dtype=float)
            pieces = []
            for a, b in zip(verts, np.roll(verts, -1, axis=0), strict=True):
                length = float(np.hypot(*(b - a)))
                if length == 0.0:
                    continue
                normal = np.array([a[1] - b[1], b[0] - a[0]]) / length  # turned left; flipped if outside
                mid = 0.5 * (a + b)
                if not self.contains(*(mid + 1e-7 * normal)):
                    normal = -normal
                n = max(2, int(math.ceil(length / step)) + 1)
                t = np.linspace(1e-6, 1.0 - 1e-6, n)[:, None]  # off the vertices by a µm-fraction
                pieces.append(a + t * (b - a) + eps * normal)
            edge = np.concatenate(pieces) if pieces else np.zeros((0, 2))
            edge = edge[self.contains_many(edge)]  # a sharp corner may still put a point outside
        return np.concatenate([grid, edge]) if len(edge) else grid

    def to_dict(self) -> dict[str, Any]:
        return {
            "shape": self.shape,
            "description": self.description,
            "params": _plain(self.params),
            "margins": {k: float(v) for k, v in self.margins.items()},
            "source": self.source,
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Region:
        return cls(
            shape=d["shape"],
            params=dict(d["params"]),
            description=d.get("description", ""),
            margins=dict(d.get("margins", {})),
            source=d.get("source", ""),
        )


def _cells_bitmap(cells: np.ndarray, h: float) -> tuple[tuple, bool]:
    """(origin x, origin y, 1/h, nx, ny, bitmap) for a union of grid-aligned cells, and whether it is
    valid."""
    if (
        cells.ndim != 2
        or cells.shape[1] != 4
        or cells.shape[0] < 1
        or not (h > 0)
        or not bool(np.all(np.isfinite(cells)))
    ):
        return (), False
    ox, oy = float(cells[:, 0].min()), float(cells[:, 1].min())
    idx = np.rint((cells - np.array([ox, oy, ox, oy])) / h).astype(np.int64)
    if (
        not np.allclose(idx * h, cells - np.array([ox, oy, ox, oy]), atol=1e-6 * h + 1e-12)
        or np.any(idx[:, 2] <= idx[:, 0])
        or np.any(idx[:, 3] <= idx[:, 1])
    ):
        return (), False  # not on the grid, or empty cells
    nx, ny = int(idx[:, 2].max()), int(idx[:, 3].max())
    bits = np.zeros((ny, nx), dtype=np.uint8)
    for i0, j0, i1, j1 in idx:
        bits[j0:j1, i0:i1] = 1
    return (ox, oy, 1.0 / h, nx, ny, bytes(bits.ravel())), True


def certified_cells(robot: RobotParams, eps_sin: float = 0.3, eps_u: float = 0.3) -> Region:
    """The certified singularity-free region of :func:`redpar.verify.singularity.certify_region` at margins
    (ε₁, ε₂) as a ``cells`` region."""
    from ..verify.singularity import certify_region

    reg = certify_region(robot, eps_sin, eps_u)
    return Region(
        shape="cells",
        params={"cells_m": reg.cells.tolist(), "grid_m": float(reg.finest_cell_m)},
        description=reg.description,
        margins={
            "min_sin_alpha": float(eps_sin),
            "min_sigma_min_u": float(eps_u),
            "area_m2": float(reg.area_m2),
        },
        source="redpar.verify.singularity.certify_region",
    )


def _plain(obj: Any) -> Any:
    if isinstance(obj, Mapping):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple | np.ndarray):
        return [_plain(v) for v in obj]
    if isinstance(obj, bool | int | str):
        return obj
    return float(obj)


def conservative_disc(
    robot: RobotParams,
    min_sin_alpha: float = 0.3,
    min_sigma_u: float = 0.3,
    centre: tuple[float, float] | None = None,
    n_radii: int = 200,
    n_angles: int = 256,
) -> Region:
    """The largest disc about ``centre`` (default: the base centroid) on which every grid pose is reachable
    with min_i |sin α_i| ≥ ``min_sin_alpha`` and σ_min(U) ≥ ``min_sigma_u`` (docs/model.md §3), shrunk by one
    radial step.

    Uses :func:`redpar.model_jax.singularity_margins` (vmapped once, at export).  Raises
    :class:`~redpar.errors.InvalidInputError` when not even the centre passes.
    """
    import jax
    import jax.numpy as jnp

    from .. import model_jax as mj

    c = np.asarray(robot.base_positions, float).mean(axis=0) if centre is None else np.asarray(centre, float)
    r_max = float(robot.proximal_length + robot.distal_length)
    radii = np.linspace(0.0, r_max, n_radii + 1)[1:]
    ang = np.linspace(0.0, 2 * np.pi, n_angles, endpoint=False)
    pts = c[None, None, :] + radii[:, None, None] * np.stack([np.cos(ang), np.sin(ang)], -1)[None, :, :]

    def ok(q: Any) -> Any:
        m = mj.singularity_margins(robot, q)
        return (
            mj.reachable(robot, q) & (jnp.min(m.sin_alpha) >= min_sin_alpha) & (m.sigma_min_u >= min_sigma_u)
        )

    good = np.asarray(jax.jit(jax.vmap(jax.vmap(ok)))(jnp.asarray(pts))).all(axis=1)
    if not bool(ok(jnp.asarray(c))) or not good[0]:
        raise InvalidInputError(
            f"no disc about {c.tolist()} satisfies |sin α| >= {min_sin_alpha}, σ_min(U) >= {min_sigma_u}"
        )
    n_ok = int(np.argmin(good)) if not good.all() else len(good)
    step = radii[0]
    radius = float(radii[n_ok - 1] - step) if n_ok > 1 else float(0.5 * step)
    return Region(
        shape="disc",
        params={"centre_m": [float(c[0]), float(c[1])], "radius_m": radius},
        description=(
            f"conservative workspace disc about the base centroid: every pose within it is reachable "
            f"with min|sin α_i| >= {min_sin_alpha} and σ_min(U) >= {min_sigma_u} "
            f"(polar grid {n_radii}×{n_angles}, shrunk by one radial step {step:.2e} m)"
        ),
        margins={"min_sin_alpha": float(min_sin_alpha), "min_sigma_min_u": float(min_sigma_u)},
        source="redpar.deploy.region.conservative_disc (model_jax.singularity_margins)",
    )
