"""Task types a scenario can name (``[[task]] type = "..."``).

Each type is a :class:`rtctl.tasklib.common.TaskType`: a typed config dataclass (parsed from
the TOML table, unknown keys rejected) and a ``build(config) -> Task`` factory. Factories run
inside the process that executes the task's rate group, so solvers are set up there
(ros2_control's configure step). This package holds the generic types; an application adds its
own through its registry (:mod:`rtctl.registry`), and a type's module is imported only when a
scenario names it.
"""

from __future__ import annotations

from rtctl.registry import NameTable
from rtctl.tasklib.common import TaskType

__all__ = ["TASK_TYPES", "TaskType"]

TASK_TYPES: NameTable = NameTable("task type", {
    "epsac": "rtctl.tasklib.epsac_task:TASK_TYPE",
    "profile": "rtctl.tasklib.profile:TASK_TYPE",
    "burn": "rtctl.tasklib.burn:TASK_TYPE",
    "link": "rtctl.tasklib.link:TASK_TYPE",
}, "TASK_TYPES")
