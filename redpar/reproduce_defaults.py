"""The reproduction's β choices, JAX- and NumPy-free: shared by :mod:`redpar.reproduce` (which runs the
reproduction) and the ``redpar reproduce`` command (:mod:`redpar.reproduce_cli`, whose ``--help`` shows
them without importing the reproduction)."""

from __future__ import annotations

__all__ = ["MAX_BETA", "REPRO_BETA"]

#: β used for the reproduction [s/m] (see :mod:`redpar.reproduce`'s docstring for the analysis).
REPRO_BETA: float = 40.0
#: Largest ``redpar reproduce --beta`` [s/m]: the boundary layer 1/β is then 0.1 mm/s, far past the
#: 1 kHz stability limit (``beta_limit`` in reproduce.json), so a larger value only asks for divergence.
MAX_BETA: float = 1e4
