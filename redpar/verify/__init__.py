"""Verification of the model and the controllers.

- :mod:`~redpar.verify.strategies`: hypothesis strategies (poses with margins, velocities,
  targets, parameter perturbations).
- :mod:`~redpar.verify.properties`: property checks returning residuals (:class:`CheckResult`).
- :mod:`~redpar.verify.claims`: a certificate's steps as evaluated inequalities (:class:`Claim`).
- :mod:`~redpar.verify.singularity`: margins on grids (sharded over devices), certified
  singularity-free regions, redundancy comparison.
- :mod:`~redpar.verify.torque`: torque-feasible workspace (cvxpy, closed-form cross-check).
- :mod:`~redpar.verify.linear`: sampled-loop linear analysis (python-control) and β_max.
- :mod:`~redpar.verify.report`: ``redpar verify``'s report.
"""

from __future__ import annotations

from .._lazy import lazy_attributes

#: The public API: name -> submodule.  Loaded lazily (PEP 562) so that ``redpar --help`` and the
#: other subcommands do not pay for importing cvxpy, python-control and matplotlib.
_EXPORTS: dict[str, str] = {
    "LoopAnalysis": "linear",
    "analyse_loop": "linear",
    "beta_max": "linear",
    "beta_max_map": "linear",
    "linearise_loop": "linear",
    "Claim": "claims",
    "CheckResult": "properties",
    "check_energy_balance": "properties",
    "check_friction_gain": "properties",
    "check_lyapunov": "properties",
    "check_mass_matrix": "properties",
    "check_skew_symmetry": "properties",
    "energy_balance_residuals": "properties",
    "friction_gain_bound": "properties",
    "friction_gain_certified": "properties",
    "friction_gain_claims": "properties",
    "friction_gain_needed": "properties",
    "lyapunov_residuals": "properties",
    "mass_bound_claims": "properties",
    "mass_matrix_lower_bound": "properties",
    "skew_symmetry_residuals": "properties",
    "VerifySettings": "report",
    "run_verification": "report",
    "write_report": "report",
    "CertifiedRegion": "singularity",
    "GridMargins": "singularity",
    "cell_claims": "singularity",
    "certify_region": "singularity",
    "margins_grid": "singularity",
    "redundancy_comparison": "singularity",
    "region_contains": "singularity",
    "force_claims": "torque",
    "force_inradius": "torque",
    "force_map": "torque",
    "make_force_lp": "torque",
    "solve_force_lp": "torque",
}

__all__ = sorted(_EXPORTS)

__getattr__, __dir__ = lazy_attributes(__name__, _EXPORTS, globals())
