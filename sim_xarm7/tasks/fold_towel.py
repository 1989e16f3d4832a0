"""`fold_towel`: fold a cloth corner to corner, bringing the named corner onto the opposite one.

The towel is a 7 x 7 vertex MuJoCo flex (assets/fold_towel.xml) laid out as a diamond with one
corner to the robot's left and one to its right; the instruction names which of the two goes
onto the other, so folding the other one is the `wrong_object` failure. Success is read from
corner distances only: the moved corner lies on the other one, which stayed put, the fold line's
two corners are still a diagonal apart (the cloth is folded, not bunched) and the gripper has let
go.

Simulation simplification: the gripper does not collide with the cloth. A grasp is a pinch: when
the gripper starts to close with a towel vertex between its pads, a connect constraint ties that
vertex to the gripper until the gripper opens (a real thin cloth is pinched between the pad
tips; MuJoCo's flex contacts cannot hold it reliably at this resolution and cost).
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from sim_xarm7.model import ASSETS_DIR, FINGER_JOINTS, GRIPPER_ACTUATOR, GRIPPER_MAX_OPENING
from sim_xarm7.modes import MODES
from sim_xarm7.tasks.base import Task, register_task

TOWEL = "towel"
PINCH = "towel_pinch"
GRID = 7  # vertices per side, as in assets/fold_towel.xml
# Vertex index = ix * GRID + iy. The mesh diagonals run from vertex 0 to GRID**2 - 1, so the
# corner pair folded onto each other is (GRID - 1, GRID * (GRID - 1)): their fold line is a mesh
# edge line. In the canonical layout (yaw -45 deg) corner GRID - 1 is on the robot's left (+y).
LEFT_CORNER, RIGHT_CORNER = GRID - 1, GRID * (GRID - 1)
FOLD_LINE_CORNERS = (0, GRID * GRID - 1)
CANONICAL_YAW = -np.pi / 4


@dataclass(frozen=True)
class FoldTowelConfig:
    """Layout ranges and detector thresholds (metres, radians)."""

    centre_x: tuple[float, float] = (0.42, 0.50)
    centre_y: tuple[float, float] = (-0.05, 0.05)
    yaw_jitter: float = 0.25  # around the diamond layout
    corner_on_corner: float = 0.03  # moved corner within this of the other (xy)
    corner_kept: float = 0.03  # the other corner moved less than this
    fold_line_kept: float = 0.85  # fold-line corners keep this fraction of their distance
    placed_height: float = 0.02  # moved corner below this z counts as laid down
    lift_height: float = 0.03  # held corner above this z counts as lifted
    lower_span: float = 0.10  # height over which lowering the corner counts toward "placed"
    reached_distance: float = 0.03  # TCP within this of the corner counts as reached
    pinch_half_width: float = 0.016  # pinch region across the pads (pad half width + margin)
    pinch_depth: tuple[float, float] = (-0.048, 0.008)  # along the fingers, from the TCP


@register_task
class FoldTowel(Task):
    """Fold the towel diagonally: the instructed side corner onto the opposite side corner."""

    name = "fold_towel"
    stages = ("reached", "grasped", "lifted", "over_corner", "placed")
    # The fold arc is the corner's only path, so the expert plans no `detour`.
    supported_modes = tuple(mode for mode in MODES if mode != "detour")
    episode_seconds = 15.0
    config = FoldTowelConfig()

    def scene_xml(self) -> str:
        return (ASSETS_DIR / "fold_towel.xml").read_text()

    def bind(self, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        super().bind(model, data)
        flex = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_FLEX, TOWEL)
        start, count = model.flex_vertadr[flex], model.flex_vertnum[flex]
        if count != GRID * GRID:
            raise ValueError(f"{TOWEL} flex has {count} vertices, the task expects {GRID}x{GRID}")
        self._vertices = slice(start, start + count)
        self._vertex_bodies = model.flex_vertbodyid[self._vertices].copy()
        # Slide joints of each vertex body: qpos = displacement along the joint axis from rest.
        self._rest = model.body_pos[self._vertex_bodies].copy()
        self._slide_qpos = np.array(
            [model.jnt_qposadr[model.body_jntadr[b] + np.arange(3)] for b in self._vertex_bodies]
        )
        self._slide_qvel = np.array(
            [model.jnt_dofadr[model.body_jntadr[b] + np.arange(3)] for b in self._vertex_bodies]
        )
        self._slide_axes = np.array(
            [model.jnt_axis[model.body_jntadr[b] + np.arange(3)] for b in self._vertex_bodies]
        )
        self._pinch = model.equality(PINCH).id
        self._gripper_body = model.eq_obj1id[self._pinch]
        self._gripper_ctrl = model.actuator(GRIPPER_ACTUATOR).id
        self._finger_qpos = np.array([model.joint(n).qposadr[0] for n in FINGER_JOINTS])
        self._was_closing = False

    # Layout ------------------------------------------------------------------------------------

    def vertices(self) -> np.ndarray:
        """(GRID**2, 3) world positions of the towel vertices."""
        return self.data.flexvert_xpos[self._vertices].copy()

    def set_vertices(self, positions: np.ndarray) -> None:
        """Teleport the towel vertices to `positions` (GRID**2, 3), at rest."""
        displacement = np.asarray(positions) - self._rest
        self.data.qpos[self._slide_qpos] = np.einsum("vja,va->vj", self._slide_axes, displacement)
        self.data.qvel[self._slide_qvel] = 0.0
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_flex(self.model, self.data)

    def _place_towel(self, centre: np.ndarray, yaw: float) -> None:
        """The canonical towel turned by `yaw` about its centre, moved to `centre` (xy)."""
        offsets = self._rest - self._rest.mean(axis=0)
        turned = (offsets[:, 0] + 1j * offsets[:, 1]) * np.exp(1j * yaw)
        self.set_vertices(
            np.column_stack([centre[0] + turned.real, centre[1] + turned.imag, self._rest[:, 2]])
        )

    def reset(self, rng: np.random.Generator) -> None:
        cfg = self.config
        centre = np.array([rng.uniform(*cfg.centre_x), rng.uniform(*cfg.centre_y)])
        self._place_towel(centre, CANONICAL_YAW + rng.uniform(-cfg.yaw_jitter, cfg.yaw_jitter))
        self.data.eq_active[self._pinch] = 0
        self._was_closing = False
        side = str(rng.choice(["left", "right"]))
        other = "right" if side == "left" else "left"
        self.moved_corner, self.target_corner = (
            (LEFT_CORNER, RIGHT_CORNER) if side == "left" else (RIGHT_CORNER, LEFT_CORNER)
        )
        self.description = (
            f"fold the towel in half diagonally: bring its {side} corner onto its {other} corner"
        )
        vertices = self.vertices()
        self.initial_vertices = vertices
        self._fold_line0 = float(np.linalg.norm(np.subtract(*vertices[list(FOLD_LINE_CORNERS)])))
        self._reach0 = max(
            float(np.linalg.norm(self.tcp_position() - vertices[self.moved_corner])), 1e-6
        )
        self._carry0 = float(
            np.linalg.norm(vertices[self.moved_corner, :2] - vertices[self.target_corner, :2])
        )

    # The pinch grasp ---------------------------------------------------------------------------

    def _gripper_commanded_closed(self) -> bool:
        return self.data.ctrl[self._gripper_ctrl] < GRIPPER_MAX_OPENING / 4

    def vertex_between_pads(self) -> int | None:
        """Index of the towel vertex nearest the pad centre line among those between the pads."""
        cfg = self.config
        tcp = self.tcp_position()
        rotation = self.data.site_xmat[self._tcp_site].reshape(3, 3)
        local = (self.vertices() - tcp) @ rotation  # x: across the pads, y: closing, z: along
        half_opening = float(np.sum(self.data.qpos[self._finger_qpos])) / 2
        inside = (
            (np.abs(local[:, 0]) <= cfg.pinch_half_width)
            & (np.abs(local[:, 1]) <= half_opening)
            & (local[:, 2] >= cfg.pinch_depth[0])
            & (local[:, 2] <= cfg.pinch_depth[1])
        )
        if not np.any(inside):
            return None
        candidates = np.flatnonzero(inside)
        return int(candidates[np.argmin(np.abs(local[candidates, 1]))])

    def pinched_vertex(self) -> int | None:
        """The vertex the gripper holds, or None."""
        if not self.data.eq_active[self._pinch]:
            return None
        return int(np.flatnonzero(self._vertex_bodies == self.model.eq_obj2id[self._pinch])[0])

    def before_step(self, step: int) -> None:
        """Engage the pinch as the gripper starts closing over a vertex; release it on opening."""
        closed = self._gripper_commanded_closed()
        if closed and not self._was_closing:
            vertex = self.vertex_between_pads()
            if vertex is not None:
                body = self._vertex_bodies[vertex]
                gripper_pos = self.data.xpos[self._gripper_body]
                gripper_rot = self.data.xmat[self._gripper_body].reshape(3, 3)
                self.model.eq_obj2id[self._pinch] = body
                self.model.eq_data[self._pinch, :3] = gripper_rot.T @ (
                    self.vertices()[vertex] - gripper_pos
                )
                self.model.eq_data[self._pinch, 3:6] = 0.0  # a flex vertex sits at its body origin
                self.data.eq_active[self._pinch] = 1
        elif not closed:
            self.data.eq_active[self._pinch] = 0
        self._was_closing = closed

    # Detector and progress ---------------------------------------------------------------------

    def _corner_gap(self, vertices: np.ndarray) -> float:
        return float(
            np.linalg.norm(vertices[self.moved_corner, :2] - vertices[self.target_corner, :2])
        )

    def is_folded(self) -> bool:
        """Corner distances: moved corner on the (unmoved) target corner, cloth not bunched."""
        cfg = self.config
        v = self.vertices()
        target_shift = np.linalg.norm(
            v[self.target_corner] - self.initial_vertices[self.target_corner]
        )
        fold_line = np.linalg.norm(np.subtract(*v[list(FOLD_LINE_CORNERS)]))
        return bool(
            self._corner_gap(v) < cfg.corner_on_corner
            and target_shift < cfg.corner_kept
            and fold_line > cfg.fold_line_kept * self._fold_line0
            and v[self.moved_corner, 2] < cfg.placed_height
        )

    def stage(self) -> int:
        cfg = self.config
        v = self.vertices()
        holding = self.pinched_vertex() == self.moved_corner
        if self.is_folded() and not holding:
            return 5
        if holding and self._corner_gap(v) < cfg.corner_on_corner:
            return 4
        if holding and v[self.moved_corner, 2] > cfg.lift_height:
            return 3
        if holding:
            return 2
        if np.linalg.norm(self.tcp_position() - v[self.moved_corner]) < cfg.reached_distance:
            return 1
        return 0

    def stage_fraction(self) -> float:
        stage = self.stage()
        cfg = self.config
        v = self.vertices()
        if stage == 0:
            return 1.0 - np.linalg.norm(self.tcp_position() - v[self.moved_corner]) / self._reach0
        if stage == 2:
            return (
                v[self.moved_corner, 2] - self.initial_vertices[self.moved_corner, 2]
            ) / cfg.lift_height
        if stage == 3:
            return 1.0 - self._corner_gap(v) / self._carry0
        if stage == 4:  # lowering is the first half of this stage, letting go the second
            return 0.5 * min(
                1.0, 1.0 - (v[self.moved_corner, 2] - cfg.placed_height) / cfg.lower_span
            )
        return 0.0

    def object_state(self) -> np.ndarray:
        """Moved corner, target corner, fold-line corners, towel centre (xyz each), pinch flag."""
        v = self.vertices()
        order = [self.moved_corner, self.target_corner, *FOLD_LINE_CORNERS, GRID * GRID // 2]
        return np.append(v[order].reshape(-1), float(self.pinched_vertex() is not None))

    def keypoints(self) -> np.ndarray:
        return self.vertices()[[self.moved_corner, self.target_corner]]
