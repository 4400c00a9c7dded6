"""The lab's task, declared once: where and how the robot moves (docs/tasks.md).

- :mod:`~redpar.task.spec`: the :class:`Task` record, its TOML file (:func:`load_task`), its JSON document
  (:func:`task_to_dict`, :func:`task_from_dict`, :data:`TASK_SCHEMA`) and tuning's :func:`default_task`;
- :mod:`~redpar.task.profiles`: the minimum-jerk move, the periodic paths and their speed ramps, in closed
  form;
- :mod:`~redpar.task.reference`: :func:`sample`, the task at the loop's period as a :class:`Reference`
  (t, q, q̇, q̈ and its segments and stops);
- :mod:`~redpar.task.check`: :func:`check_task` and its reusable pieces (region clearance, speed,
  acceleration, feed-forward torque), each returning the first offending sample;
- :mod:`~redpar.task.plot`: the task drawn over the region.

Importing this package imports NumPy but neither JAX nor redpar's parameters (the checks load them when they
compute the torque), so the command parses a task file before JAX starts.
"""

from __future__ import annotations

from .check import CHECKS as CHECKS
from .check import Peak as Peak
from .check import TaskReport as TaskReport
from .check import TaskViolation as TaskViolation
from .check import certified_region_for as certified_region_for
from .check import check_task as check_task
from .check import declared_region as declared_region
from .check import feedforward_torque as feedforward_torque
from .check import first_above as first_above
from .check import first_outside as first_outside
from .check import region_clearance as region_clearance
from .check import region_label as region_label
from .check import task_regions as task_regions
from .check import task_violations as task_violations
from .check import torque_capacity as torque_capacity
from .reference import Reference as Reference
from .reference import Segment as Segment
from .reference import sample as sample
from .reference import task_duration as task_duration
from .spec import TASK_SCHEMA as TASK_SCHEMA
from .spec import TASK_TABLE_SCHEMA as TASK_TABLE_SCHEMA
from .spec import Approach as Approach
from .spec import CsvSpec as CsvSpec
from .spec import DiscSpec as DiscSpec
from .spec import PathSpec as PathSpec
from .spec import RegionSpec as RegionSpec
from .spec import Target as Target
from .spec import Task as Task
from .spec import default_task as default_task
from .spec import load_task as load_task
from .spec import parse_task as parse_task
from .spec import task_from_dict as task_from_dict
from .spec import task_to_dict as task_to_dict

__all__ = [
    "CHECKS",
    "TASK_SCHEMA",
    "TASK_TABLE_SCHEMA",
    "Approach",
    "CsvSpec",
    "DiscSpec",
    "PathSpec",
    "Peak",
    "Reference",
    "RegionSpec",
    "Segment",
    "Target",
    "Task",
    "TaskReport",
    "TaskViolation",
    "certified_region_for",
    "check_task",
    "declared_region",
    "default_task",
    "feedforward_torque",
    "first_above",
    "first_outside",
    "load_task",
    "parse_task",
    "region_clearance",
    "region_label",
    "sample",
    "task_duration",
    "task_from_dict",
    "task_to_dict",
    "task_regions",
    "task_violations",
    "torque_capacity",
]
