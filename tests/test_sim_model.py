"""The xArm7 MJCF matches the published kinematics, limits, masses and servo gains, and tracks."""

import mujoco
import numpy as np
import pytest

from sim_xarm7.ik import ArmIK, top_down_rotation
from sim_xarm7.model import (
    GRIPPER_MAX_OPENING,
    JOINT_LOWER,
    JOINT_NAMES,
    JOINT_UPPER,
    LINK_MASSES,
    SERVO_GAINS,
    TCP_OFFSET,
    dh_forward_kinematics,
    load_model,
)

SERVO_TOLERANCE = 0.005  # rad: every joint within this of a 0.3-0.6 rad step target after 1 s


@pytest.fixture(scope="module")
def model() -> mujoco.MjModel:
    return load_model()


def test_forward_kinematics_matches_dh_table(model):
    data = mujoco.MjData(model)
    rng = np.random.default_rng(0)
    qpos_adr = [model.joint(n).qposadr[0] for n in JOINT_NAMES]
    for _ in range(50):
        q = rng.uniform(np.maximum(JOINT_LOWER, -np.pi), np.minimum(JOINT_UPPER, np.pi))
        data.qpos[qpos_adr] = q
        mujoco.mj_kinematics(model, data)
        flange = dh_forward_kinematics(q)
        tcp = flange[:3, 3] + TCP_OFFSET * flange[:3, 2]
        np.testing.assert_allclose(data.site("flange").xpos, flange[:3, 3], atol=1e-3)
        np.testing.assert_allclose(data.site("tcp").xpos, tcp, atol=1e-3)
        np.testing.assert_allclose(
            data.site("flange").xmat.reshape(3, 3), flange[:3, :3], atol=1e-3
        )


def test_dh_zero_pose_is_the_published_one():
    # xArm7 at q = 0: flange at (206, 0, 120.5) mm pointing down (UFACTORY user manual).
    flange = dh_forward_kinematics(np.zeros(7))
    np.testing.assert_allclose(flange[:3, 3], [0.206, 0.0, 0.1205], atol=1e-6)
    np.testing.assert_allclose(flange[:3, 2], [0.0, 0.0, -1.0], atol=1e-9)


def test_limits_masses_and_gains(model):
    for i, name in enumerate(JOINT_NAMES):
        np.testing.assert_allclose(
            model.joint(name).range, [JOINT_LOWER[i], JOINT_UPPER[i]], atol=1e-3
        )
        np.testing.assert_allclose(model.body(f"link{i + 1}").mass, LINK_MASSES[i])
        actuator = model.actuator(f"act{i + 1}")
        kp, kv = SERVO_GAINS[i]
        assert (
            actuator.gainprm[0] == kp and actuator.biasprm[1] == -kp and actuator.biasprm[2] == -kv
        )
        np.testing.assert_allclose(actuator.ctrlrange, model.joint(name).range)


def test_home_keyframe_points_the_tcp_down_above_the_table(model):
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("home").id)
    mujoco.mj_forward(model, data)
    np.testing.assert_allclose(data.site("tcp").xpos, [0.40, 0.0, 0.30], atol=1e-3)
    np.testing.assert_allclose(
        data.site("tcp").xmat.reshape(3, 3), top_down_rotation(0.0), atol=1e-3
    )


def test_servos_track_a_step_target(model):
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("home").id)
    arm = [model.joint(n).qposadr[0] for n in JOINT_NAMES]
    target = data.qpos[arm] + np.array([0.3, -0.3, 0.4, 0.3, -0.5, 0.3, 0.6])
    data.ctrl[:7] = target
    mujoco.mj_step(model, data, nstep=round(1.0 / model.opt.timestep))
    assert np.max(np.abs(data.qpos[arm] - target)) < SERVO_TOLERANCE


def test_gripper_opens_to_85_mm_and_closes(model):
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("home").id)
    fingers = [model.joint(n).qposadr[0] for n in ("left_finger", "right_finger")]
    gripper = model.actuator("gripper").id
    for command, opening in ((0.0, 0.0), (GRIPPER_MAX_OPENING / 2, GRIPPER_MAX_OPENING)):
        data.ctrl[gripper] = command
        mujoco.mj_step(model, data, nstep=250)
        assert abs(data.qpos[fingers].sum() - opening) < 1e-3


def test_ik_reaches_poses_across_the_workspace(model):
    ik = ArmIK(model)
    home = model.key("home").qpos[:7]
    rng = np.random.default_rng(1)
    for _ in range(10):
        goal = np.array([rng.uniform(0.3, 0.58), rng.uniform(-0.26, 0.26), rng.uniform(0.01, 0.3)])
        rot = top_down_rotation(rng.uniform(-np.pi / 2, np.pi / 2))
        q = home
        for _ in range(5):  # experts approach in steps; five solves cover a 0.3 m jump
            q = ik.solve(goal, rot, q, home)
        pos, got = ik.tcp_pose(q)
        assert np.linalg.norm(pos - goal) < 1e-3
        np.testing.assert_allclose(got, rot, atol=1e-2)
