"""Gradient-based tuning of the sliding-mode controller through the differentiable closed loop.

- :mod:`~redpar.tuning.objective`: the seeded scenario batch, the loss and its weights, the
  parameter spaces (log gains), the robust (CVaR / worst-case) aggregation.
- :mod:`~redpar.tuning.tuner`: the optax loop (step rejection, early stopping, sharding), and
  the held-out evaluation.
- :mod:`~redpar.tuning.baselines`: Nelder–Mead (with restarts), CMA-ES with IPOP restarts on the same
  objective and budget, and a grid over β.
- :mod:`~redpar.tuning.schedule`: gains scheduled over the region (``GainSchedule``), their evaluation at a
  target and the chattering limit per target.
- :mod:`~redpar.tuning.report`: ``tuned.json`` / ``tuning.json`` and the figures.
"""

from __future__ import annotations

from .._lazy import lazy_attributes

#: The public API: name -> submodule.  Loaded lazily (PEP 562), so that importing one submodule (e.g. the
#: ``redpar`` command's ``redpar.tuning.cli``) does not import every other one (JAX, NumPy, matplotlib).
_EXPORTS: dict[str, str] = {
    "cma_es": "baselines",
    "nelder_mead_restarts": "baselines",
    "AGGREGATES": "objective",
    "PARAM_SPACES": "objective",
    "LossWeights": "objective",
    "ParamSpace": "objective",
    "ScenarioSet": "objective",
    "ScenarioSpec": "objective",
    "aggregate": "objective",
    "beta_penalty": "objective",
    "beta_term": "objective",
    "chattering_scale": "objective",
    "controller_model": "objective",
    "embedding": "objective",
    "friction_band": "objective",
    "friction_capacity": "objective",
    "loss_components": "objective",
    "make_scenarios": "objective",
    "pack": "objective",
    "param_space": "objective",
    "unpack": "objective",
    "GainSchedule": "schedule",
    "beta_limit_check": "schedule",
    "schedule_to_dict": "schedule",
    "METHODS": "tuner",
    "Evaluation": "tuner",
    "OptimiseResult": "tuner",
    "TuneConfig": "tuner",
    "TuneResult": "tuner",
    "TuningProblem": "tuner",
    "evaluate": "tuner",
    "make_objective": "tuner",
    "make_problem": "tuner",
    "optimise": "tuner",
    "optimise_lbfgs": "tuner",
    "tune": "tuner",
}

__all__ = sorted(_EXPORTS)

__getattr__, __dir__ = lazy_attributes(__name__, _EXPORTS, globals())
