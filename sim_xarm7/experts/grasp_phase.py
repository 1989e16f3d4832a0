"""The grasp phase of every expert mode, for experts whose work after the grasp is their own.

`PickPlaceExpert` plans grasp and carry in one go; tasks that do something else once the object
is held (wipe with it, fold with it) subclass `GraspPhaseExpert` and plan only what follows.
"""

from __future__ import annotations

from sim_xarm7.experts.pick_place import PickPlaceExpert, PickTarget, shifted
from sim_xarm7.experts.waypoints import Segment


class GraspPhaseExpert(PickPlaceExpert):
    """Adds `_grasp_phase`: the mode's grasp (clean, missed, regrasped, slowed, paused before)."""

    def _mode_speed(self, mode: str) -> float:
        """Speed factor of the whole plan: the timeout mode works too slowly to finish."""
        return self.cfg.timeout_slowdown if mode == "timeout" else 1.0

    def _grasp_phase(self, mode: str, target: PickTarget) -> list[Segment]:
        """Segments from the start to the gripper closed on `target` (on air for grasp_miss)."""
        cfg = self.cfg
        if mode not in ("regrasp", "grasp_miss"):
            plan = self._grasp(target, speed=self._mode_speed(mode))
            if mode == "pause":
                plan.insert(1, self._pause(0.0))  # hesitate above the object
            return plan
        offset = self._miss_offset(target)
        plan = self._grasp(target, offset)
        if mode == "regrasp":
            retry = shifted(target.grasp, cfg.approach_height, offset)
            plan += [
                Segment(retry, 1.0, speed=cfg.slow_speed, name="lift"),
                Segment(retry, 0.0, min_steps=1, hold_steps=cfg.open_steps, name="open"),
                *self._grasp(target),
            ]
        return plan
