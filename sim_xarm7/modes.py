"""Expert mode names: a leaf module (imports nothing from sim_xarm7) so tasks can declare the modes
they support and experts can plan them without importing each other.

Successes: `clean`; imperfect but successful `pause` (hesitates mid-task), `regrasp` (lets go of
the first grasp and grasps again). Failures: `grasp_miss`, `drop`, `wrong_object`, `stall`,
`timeout`.
"""

SUCCESS_MODES: tuple[str, ...] = ("clean", "pause", "regrasp")
FAILURE_MODES: tuple[str, ...] = ("grasp_miss", "drop", "wrong_object", "stall", "timeout")
MODES: tuple[str, ...] = SUCCESS_MODES + FAILURE_MODES
