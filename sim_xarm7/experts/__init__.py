"""Scripted experts: `make_expert(env, mode, rng)` looks the task's expert up in `EXPERTS`.

Every module in this package is imported, so an expert module that decorates its factory with
`@register_expert(task_name)` is all a new task's expert needs. Mode names live in
`sim_xarm7.modes` (re-exported here). The reusable machinery: `sim_xarm7.experts.waypoints`
(IK-driven Cartesian waypoint follower) and `sim_xarm7.experts.pick_place` (pick-and-place plans
for every mode).
"""

import importlib
import pkgutil

from sim_xarm7.experts.registry import EXPERTS, Expert, make_expert, register_expert
from sim_xarm7.modes import FAILURE_MODES, MODES, SUCCESS_MODES

for _module in pkgutil.iter_modules(__path__):
    importlib.import_module(f"{__name__}.{_module.name}")

__all__ = [
    "EXPERTS",
    "FAILURE_MODES",
    "MODES",
    "SUCCESS_MODES",
    "Expert",
    "make_expert",
    "register_expert",
]
