"""Task registry: every module in this package is imported, and its `@register_task` classes land
in TASKS (and so become gymnasium envs). Adding a task = adding a module with a Task subclass."""

import importlib
import pkgutil

from sim_xarm7.tasks.base import ENV_STATE_DIM, TASKS, FreeBody, Task, register_task, sample_layout

for _module in pkgutil.iter_modules(__path__):
    if _module.name != "base":
        importlib.import_module(f"{__name__}.{_module.name}")

__all__ = ["ENV_STATE_DIM", "TASKS", "FreeBody", "Task", "register_task", "sample_layout"]
