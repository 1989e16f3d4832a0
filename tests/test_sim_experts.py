"""The reusable expert machinery: waypoint following and mode validation."""

import numpy as np
import pytest

from sim_xarm7.env import XArm7Env
from sim_xarm7.experts import make_expert
from sim_xarm7.experts.waypoints import Segment, WaypointFollower


def test_waypoint_follower_reaches_each_goal_and_gripper_command():
    env = XArm7Env("put_apple", render_mode=None)
    obs, _ = env.reset(seed=0)
    goals = [np.array([0.45, 0.15, 0.15]), np.array([0.35, -0.2, 0.08])]
    follower = WaypointFollower(
        env,
        [
            Segment(goals[0], gripper=1.0, yaw=0.5, hold_steps=5, name="a"),
            Segment(goals[1], gripper=0.0, yaw=-0.5, hold_steps=5, name="b"),
        ],
    )
    reached, name = {}, None
    while not follower.done:
        obs, *_ = env.step(follower.act(obs))
        name = follower.segment_name or name  # "" right after a segment's last step
        reached[name] = (env.task.tcp_position(), env.gripper_closure())
    for (tcp, gripper), goal, closed in zip(reached.values(), goals, (1.0, 0.0), strict=True):
        assert np.linalg.norm(tcp - goal) < 0.005
        assert gripper == pytest.approx(closed, abs=0.05)


def test_make_expert_rejects_unknown_modes():
    env = XArm7Env("select_card", render_mode=None)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="unknown expert mode"):
        make_expert(env, "sloppy", np.random.default_rng(0))
