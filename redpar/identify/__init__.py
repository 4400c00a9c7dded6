"""Identification from the robot's own data: excite → log → identify → re-tune.

- :mod:`~redpar.identify.regressor`: the task-space inverse dynamics linear in the standard parameters,
  its regressor by autodiff, the base parameters.
- :mod:`~redpar.identify.excitation`: optimised periodic Fourier excitation trajectories.
- :mod:`~redpar.identify.tracking`: the per-tick trajectory-tracking controller of ``redpar excite``.
- :mod:`~redpar.identify.data`: deploy logs and the CSV format, filtering and differentiation.
- :mod:`~redpar.identify.estimate`: least squares and the physically consistent (cvxpy) estimate, with the
  Newey–West σ.
- :mod:`~redpar.identify.montecarlo`: noise-only replicas of an excitation, to check σ against their spread.
- :mod:`~redpar.identify.report`: ``identify.json``, ``report.md``, the validation plot, the TOML output.
"""

from __future__ import annotations
