"""Damped-least-squares inverse kinematics on the TCP site, on a private copy of the sim state.

Experts call `solve` every control step with the arm's current joints as the seed, so a few
iterations suffice; a null-space pull toward a rest posture keeps the redundant 7th DoF tame.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from sim_xarm7.model import JOINT_LOWER, JOINT_NAMES, JOINT_UPPER, TCP_SITE


@dataclass
class IKConfig:
    """Solver settings; defaults converge to < 1 mm from a seed within ~10 cm of the goal."""

    iterations: int = 30
    damping: float = 1e-3  # DLS lambda^2
    rotation_weight: float = 0.3  # metres per radian in the stacked error
    posture_gain: float = 0.05  # null-space pull toward the rest posture per iteration
    max_step: float = 0.2  # rad per iteration per joint
    tolerance: float = 2e-4  # stop when the weighted error norm is below this


def top_down_rotation(yaw: float) -> np.ndarray:
    """TCP orientation pointing straight down; yaw 0 closes the fingers along world y."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ np.diag([1.0, -1.0, -1.0])


class ArmIK:
    """IK for the arm in a given compiled scene; owns a scratch MjData, never touches the env's."""

    def __init__(self, model: mujoco.MjModel, config: IKConfig | None = None):
        self.model = model
        self.config = config or IKConfig()
        self._data = mujoco.MjData(model)
        self._site = model.site(TCP_SITE).id
        self._qpos_adr = np.array([model.joint(n).qposadr[0] for n in JOINT_NAMES])
        self._dof_adr = np.array([model.joint(n).dofadr[0] for n in JOINT_NAMES])
        self._jacp = np.zeros((3, model.nv))
        self._jacr = np.zeros((3, model.nv))

    def tcp_pose(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """TCP position and rotation matrix for arm joints `q`."""
        self._data.qpos[self._qpos_adr] = q
        mujoco.mj_kinematics(self.model, self._data)
        mujoco.mj_comPos(self.model, self._data)  # the Jacobian needs the com-based dofs
        return self._data.site_xpos[self._site].copy(), self._data.site_xmat[self._site].reshape(
            3, 3
        ).copy()

    def solve(
        self,
        target_pos: np.ndarray,
        target_rot: np.ndarray,
        seed: np.ndarray,
        rest: np.ndarray | None = None,
    ) -> np.ndarray:
        """Joint angles that put the TCP at (target_pos, target_rot), starting from `seed`."""
        cfg = self.config
        q = np.array(seed, dtype=float)
        rest = q.copy() if rest is None else rest
        w = np.array([1.0, 1.0, 1.0, cfg.rotation_weight, cfg.rotation_weight, cfg.rotation_weight])
        err_rot = np.zeros(3)
        quat_now, quat_target, quat_err = np.zeros(4), np.zeros(4), np.zeros(4)
        mujoco.mju_mat2Quat(quat_target, target_rot.reshape(-1))
        for _ in range(cfg.iterations):
            pos, rot = self.tcp_pose(q)
            mujoco.mju_mat2Quat(quat_now, rot.reshape(-1))
            mujoco.mju_negQuat(quat_err, quat_now)
            mujoco.mju_mulQuat(quat_err, quat_target, quat_err)
            mujoco.mju_quat2Vel(err_rot, quat_err, 1.0)
            err = np.concatenate([target_pos - pos, err_rot]) * w
            if np.linalg.norm(err) < cfg.tolerance:
                break
            mujoco.mj_jacSite(self.model, self._data, self._jacp, self._jacr, self._site)
            jac = (
                np.vstack([self._jacp[:, self._dof_adr], self._jacr[:, self._dof_adr]]) * w[:, None]
            )
            jjt = jac @ jac.T + cfg.damping * np.eye(6)
            pinv = jac.T @ np.linalg.inv(jjt)
            dq = pinv @ err + (np.eye(7) - pinv @ jac) @ (cfg.posture_gain * (rest - q))
            q = np.clip(q + np.clip(dq, -cfg.max_step, cfg.max_step), JOINT_LOWER, JOINT_UPPER)
        return q
