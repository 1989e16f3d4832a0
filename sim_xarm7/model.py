"""The xArm7 model: published kinematics, the MJCF scene loader and a reference DH forward kinematics.

The MJCF (assets/xarm7.xml) is built from the modified-DH table below; `dh_forward_kinematics`
recomputes the flange pose from the table alone so a test can check the two agree.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import mujoco
import numpy as np

ASSETS_DIR = Path(__file__).parent / "assets"

# UFACTORY xArm7, modified DH (Craig): T_i = RotX(alpha_i) TransX(a_i) RotZ(q_i) TransZ(d_i).
# Rows: (d, alpha, a) in metres / radians, all joint offsets 0.
DH_TABLE: tuple[tuple[float, float, float], ...] = (
    (0.267, 0.0, 0.0),
    (0.0, -np.pi / 2, 0.0),
    (0.293, np.pi / 2, 0.0),
    (0.0, np.pi / 2, 0.0525),
    (0.3425, np.pi / 2, 0.0775),
    (0.0, np.pi / 2, 0.0),
    (0.097, -np.pi / 2, 0.076),
)
TCP_OFFSET = 0.172  # m along the flange z axis (UFACTORY gripper)
JOINT_NAMES: tuple[str, ...] = tuple(f"joint{i}" for i in range(1, 8))
JOINT_LOWER = np.array([-2 * np.pi, -2.059, -2 * np.pi, -0.192, -2 * np.pi, -1.693, -2 * np.pi])
JOINT_UPPER = np.array([2 * np.pi, 2.094, 2 * np.pi, 3.927, 2 * np.pi, np.pi, 2 * np.pi])
LINK_MASSES = (2.382, 1.869, 1.638, 1.727, 1.32, 1.325, 0.17)
SERVO_GAINS = (
    (1500, 150),
    (1500, 150),
    (1000, 100),
    (1000, 100),
    (1000, 100),
    (800, 80),
    (800, 80),
)
GRIPPER_MAX_OPENING = 0.085  # m between the pads
FINGER_JOINTS = ("left_finger", "right_finger")
GRIPPER_ACTUATOR = "gripper"
TCP_SITE = "tcp"
FLANGE_SITE = "flange"
CAMERAS = ("front", "wrist")


def dh_forward_kinematics(q: np.ndarray) -> np.ndarray:
    """Flange pose (4x4, base frame) from the DH table alone, independent of the MJCF."""
    pose = np.eye(4)
    for (d, alpha, a), qi in zip(DH_TABLE, q, strict=True):
        ca, sa, cq, sq = np.cos(alpha), np.sin(alpha), np.cos(qi), np.sin(qi)
        pose = pose @ np.array(
            [
                [cq, -sq, 0.0, a],
                [sq * ca, cq * ca, -sa, -d * sa],
                [sq * sa, cq * sa, ca, d * ca],
                [0.0, 0.0, 0.0, 1.0],
            ]
        )
    return pose


def _merge_fragment(scene: ET.Element, fragment: ET.Element) -> None:
    """Merge each top-level section of `fragment` into the scene's section of the same tag.

    Children are appended; attributes override (so a task may set e.g. `<option timestep=...>`).
    """
    for section in fragment:
        target = scene.find(section.tag)
        if target is None or section.tag == "include":
            scene.append(section)
        else:
            target.attrib.update(section.attrib)
            target.extend(list(section))


def scene_xml(fragment: str | None = None) -> str:
    """The full scene MJCF: table scene + arm, with a task's `<mujoco>` fragment merged in."""
    scene = ET.fromstring((ASSETS_DIR / "scene.xml").read_text())
    if fragment is not None:
        try:
            fragment_root = ET.fromstring(fragment)
        except ET.ParseError as err:
            raise ValueError(
                f"task scene fragment is not valid XML ({err}); fix the task's scene_xml"
            ) from err
        if fragment_root.tag != "mujoco":
            raise ValueError(
                "task scene fragment must be a <mujoco> element with sections to merge"
            )
        _merge_fragment(scene, fragment_root)
    return ET.tostring(scene, encoding="unicode")


def load_model(fragment: str | None = None) -> mujoco.MjModel:
    """Compile the table scene with the arm, plus an optional task fragment (see `scene_xml`)."""
    assets = {"xarm7.xml": (ASSETS_DIR / "xarm7.xml").read_bytes()}
    return mujoco.MjModel.from_xml_string(scene_xml(fragment), assets)
