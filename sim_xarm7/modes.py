"""Expert mode names: a leaf module (imports nothing from sim_xarm7) so tasks can declare the modes
they support and experts can plan them without importing each other.

Successes: `clean`; imperfect but successful `pause` (hesitates mid-task), `regrasp` (lets go of
the first grasp and grasps again), `jitter` (a shaky operator: smoothed noise on the joint
targets), `detour` (a curved, longer transport path), `slow` (every move and hold takes twice the
steps). Failures: `grasp_miss`, `drop`, `wrong_object`, `stall`, `timeout`, and `near_miss` (the
whole task but the last step: the object ends beside the goal or short of it).
"""

SUCCESS_MODES: tuple[str, ...] = ("clean", "pause", "regrasp", "jitter", "detour", "slow")
FAILURE_MODES: tuple[str, ...] = (
    "grasp_miss",
    "drop",
    "wrong_object",
    "stall",
    "timeout",
    "near_miss",
)
MODES: tuple[str, ...] = SUCCESS_MODES + FAILURE_MODES
