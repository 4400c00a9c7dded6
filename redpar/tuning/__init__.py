"""Gradient-based tuning of the sliding-mode controller through the differentiable closed loop.

- :mod:`~redpar.tuning.objective`: the seeded scenario batch, the loss and its weights, the
  parameter spaces (log gains), the robust (CVaR / worst-case) aggregation.
- :mod:`~redpar.tuning.tune`: the optax loop (step rejection, early stopping, sharding), and
  the held-out evaluation.
- :mod:`~redpar.tuning.baselines`: Nelder–Mead on the same objective, and a grid over β.
- :mod:`~redpar.tuning.report`: ``tuned.json`` / ``tuning.json`` and the figures.
"""

from __future__ import annotations

from .objective import AGGREGATES as AGGREGATES
from .objective import PARAM_SPACES as PARAM_SPACES
from .objective import LossWeights as LossWeights
from .objective import ParamSpace as ParamSpace
from .objective import ScenarioSet as ScenarioSet
from .objective import ScenarioSpec as ScenarioSpec
from .objective import aggregate as aggregate
from .objective import beta_limit_constants as beta_limit_constants
from .objective import beta_penalty as beta_penalty
from .objective import chattering_limit as chattering_limit
from .objective import controller_model as controller_model
from .objective import embedding as embedding
from .objective import friction_band as friction_band
from .objective import friction_capacity as friction_capacity
from .objective import loss_components as loss_components
from .objective import make_scenarios as make_scenarios
from .objective import pack as pack
from .objective import param_space as param_space
from .objective import unpack as unpack
from .tune import METHODS as METHODS
from .tune import Evaluation as Evaluation
from .tune import OptimiseResult as OptimiseResult
from .tune import TuneConfig as TuneConfig
from .tune import TuneResult as TuneResult
from .tune import TuningProblem as TuningProblem
from .tune import chattering_scale as chattering_scale
from .tune import evaluate as evaluate
from .tune import make_objective as make_objective
from .tune import make_problem as make_problem
from .tune import optimise as optimise
from .tune import optimise_lbfgs as optimise_lbfgs
from .tune import tune as tune
