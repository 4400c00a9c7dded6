"""Array type aliases (jaxtyping) used in signatures: shapes documented in one place."""

from __future__ import annotations

from typing import TypeAlias

from jaxtyping import Array, Bool, Float

Scalar: TypeAlias = Float[Array, ""]
Vec2: TypeAlias = Float[Array, "2"]
Vec3: TypeAlias = Float[Array, "3"]
Mat2: TypeAlias = Float[Array, "2 2"]
Mat32: TypeAlias = Float[Array, "3 2"]
Mat62: TypeAlias = Float[Array, "6 2"]
Mask: TypeAlias = Bool[Array, ""]

__all__ = ["Array", "Bool", "Float", "Mask", "Mat2", "Mat32", "Mat62", "Scalar", "Vec2", "Vec3"]
