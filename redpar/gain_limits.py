"""The deploy envelope's bounds on the sliding surface, shared by the tuner (which keeps its gains inside
them) and the artifact (which refuses gains outside them): one definition of the numbers, imported by both
layers (neither may import the other).  Plain numbers, no JAX.
"""

from __future__ import annotations

__all__ = ["LAM_CUTOFF_FRACTION", "LAM_T_MAX"]

#: Λ·T at most this: the sliding surface's time constant 1/Λ spans at least ten samples.
LAM_T_MAX: float = 0.1
#: Λ at most this fraction of the velocity estimator's bandwidth 2π·f_c (≤ 27° of filter lag at Λ).
LAM_CUTOFF_FRACTION: float = 0.5
