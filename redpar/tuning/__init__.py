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

from .baselines import cma_es as cma_es
from .baselines import nelder_mead_restarts as nelder_mead_restarts
from .objective import AGGREGATES as AGGREGATES
from .objective import PARAM_SPACES as PARAM_SPACES
from .objective import LossWeights as LossWeights
from .objective import ParamSpace as ParamSpace
from .objective import ScenarioSet as ScenarioSet
from .objective import ScenarioSpec as ScenarioSpec
from .objective import aggregate as aggregate
from .objective import beta_penalty as beta_penalty
from .objective import chattering_scale as chattering_scale
from .objective import controller_model as controller_model
from .objective import embedding as embedding
from .objective import friction_band as friction_band
from .objective import friction_capacity as friction_capacity
from .objective import loss_components as loss_components
from .objective import make_scenarios as make_scenarios
from .objective import pack as pack
from .objective import param_space as param_space
from .objective import unpack as unpack
from .schedule import GainSchedule as GainSchedule
from .schedule import beta_limit_check as beta_limit_check
from .schedule import schedule_to_dict as schedule_to_dict
from .tuner import METHODS as METHODS
from .tuner import Evaluation as Evaluation
from .tuner import OptimiseResult as OptimiseResult
from .tuner import TuneConfig as TuneConfig
from .tuner import TuneResult as TuneResult
from .tuner import TuningProblem as TuningProblem
from .tuner import evaluate as evaluate
from .tuner import make_objective as make_objective
from .tuner import make_problem as make_problem
from .tuner import optimise as optimise
from .tuner import optimise_lbfgs as optimise_lbfgs
from .tuner import tune as tune
