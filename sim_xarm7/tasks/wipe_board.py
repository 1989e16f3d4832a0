"""`wipe_board`: pick up the eraser and wipe the marks off the whiteboard.

The board (assets/wipe_board.xml) carries a 5 x 8 grid of visual-only mark geoms; each episode
draws a rectangle of dirt at one end of the board by making those marks opaque (the two central
columns stay clean, so the mirror-image area at the other end, which the `wrong_object` expert
wipes, is at least two columns away from the dirt). A mark is erased (alpha 0) once the eraser
pad covers it while pressed onto the board: a pad-board normal force above `press_force`, well
above the eraser's own weight, so an eraser merely lying on the board erases nothing. Success: at
least `clean_fraction` of the dirt is gone.

The marks are updated at the start of each control step from the state the last step left (the
task's `before_step` hook), i.e. at 10 Hz; between two samples at which the pad was pressed, the
marks it swept over on the straight line between them are erased too, so fast strokes skip
nothing.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from sim_xarm7.model import ASSETS_DIR
from sim_xarm7.modes import MODES
from sim_xarm7.tasks.base import FreeBody, Task, register_task

BOARD, ERASER, ERASER_PAD, GRASP_SITE, MARK_PREFIX = (
    "whiteboard",
    "eraser",
    "eraser_pad",
    "eraser_grasp",
    "mark",
)


def yaw_rotation(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class WipeBoardConfig:
    """Layout ranges and detector thresholds (metres, radians, newtons)."""

    board_x: tuple[float, float] = (0.42, 0.50)
    board_y: tuple[float, float] = (-0.04, 0.04)
    board_yaw: float = 0.15  # +- around facing the robot
    eraser_offset: tuple[float, float] = (-0.06, 0.06)  # along the board's x, beside it
    eraser_side_distance: float = 0.21  # eraser centre from the board centre, across the board
    eraser_yaw: float = 0.3  # +- relative to the board
    dirt_columns: tuple[int, ...] = (2, 3)  # width of the dirt rectangle
    dirt_rows: tuple[int, ...] = (2, 3, 4)
    dirt_end_columns: int = 3  # the dirt lies within this many columns from either end
    press_force: float = 2.0  # N, pad on board; the eraser weighs 0.7 N, its spring preload 1.2 N
    clean_fraction: float = 0.9  # share of the dirt that must be gone
    reached_distance: float = 0.03  # TCP within this of the eraser grasp point


@register_task
class WipeBoard(Task):
    """Wipe the drawn marks off the whiteboard with the eraser."""

    name = "wipe_board"
    stages = ("reached", "grasped", "wiping", "clean")
    supported_modes = MODES
    episode_seconds = 15.0
    config = WipeBoardConfig()

    def scene_xml(self) -> str:
        return (ASSETS_DIR / "wipe_board.xml").read_text()

    def bind(self, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        super().bind(model, data)
        self.eraser = FreeBody(model, data, ERASER)
        self._board_body = model.body(BOARD).id
        self._board_mocap = model.body_mocapid[self._board_body]
        self._board_geom = model.geom(BOARD).id
        self._pad_geom = model.geom(ERASER_PAD).id
        self._grasp_site = model.site(GRASP_SITE).id
        marks = [
            g
            for g in range(model.ngeom)
            if model.geom_bodyid[g] == self._board_body
            and (model.geom(g).name or "").startswith(MARK_PREFIX)
        ]
        local = model.geom_pos[marks]
        rows, cols = np.unique(local[:, 1].round(6)), np.unique(local[:, 0].round(6))
        if len(rows) * len(cols) != len(marks):
            raise ValueError(f"{BOARD} marks do not form a grid ({len(marks)} marks)")
        # Grid of mark geom ids: grid[r, c], rows along the board's y, columns along its x.
        self.mark_grid = np.zeros((len(rows), len(cols)), dtype=int)
        for geom, (x, y) in zip(marks, local[:, :2].round(6), strict=True):
            self.mark_grid[np.searchsorted(rows, y), np.searchsorted(cols, x)] = geom
        self._mark_alpha = float(model.geom_rgba[marks[0], 3])

    # Layout ------------------------------------------------------------------------------------

    def reset(self, rng: np.random.Generator) -> None:
        cfg = self.config
        board_xy = np.array([rng.uniform(*cfg.board_x), rng.uniform(*cfg.board_y)])
        self.board_yaw = float(rng.uniform(-cfg.board_yaw, cfg.board_yaw))
        board_z = self.model.body_pos[self._board_body][2]
        self.data.mocap_pos[self._board_mocap] = np.append(board_xy, board_z)
        self.data.mocap_quat[self._board_mocap] = [
            np.cos(self.board_yaw / 2),
            0,
            0,
            np.sin(self.board_yaw / 2),
        ]
        side = float(rng.choice([-1.0, 1.0]))
        offset = np.array([rng.uniform(*cfg.eraser_offset), side * cfg.eraser_side_distance, 0.0])
        eraser_xy = board_xy + (yaw_rotation(self.board_yaw) @ offset)[:2]
        rest_z = self.model.body_pos[self.eraser.body_id][2]
        self.eraser.place(
            np.append(eraser_xy, rest_z),
            yaw=self.board_yaw + rng.uniform(-cfg.eraser_yaw, cfg.eraser_yaw),
        )

        rows, cols = self.mark_grid.shape
        width, height = int(rng.choice(cfg.dirt_columns)), int(rng.choice(cfg.dirt_rows))
        col0 = int(rng.integers(0, cfg.dirt_end_columns - width + 1))
        if rng.random() < 0.5:  # the far end instead
            col0 = cols - width - col0
        row0 = int(rng.integers(0, rows - height + 1))
        self.dirt = np.zeros(self.mark_grid.shape, dtype=bool)
        self.dirt[row0 : row0 + height, col0 : col0 + width] = True
        self.erased = np.zeros_like(self.dirt)
        self._pressed_at: np.ndarray | None = None  # pad centre at the last pressed sample
        self._show_marks()
        self.description = "wipe the marks off the whiteboard with the eraser"

        mujoco.mj_kinematics(self.model, self.data)
        self._reach0 = max(float(np.linalg.norm(self.tcp_position() - self.grasp_point())), 1e-6)
        self._carry0 = max(
            float(np.linalg.norm(self._pad_bottom_centre() - self.dirt_centre())), 1e-6
        )

    def _show_marks(self) -> None:
        visible = self.dirt & ~self.erased
        self.model.geom_rgba[self.mark_grid, 3] = np.where(visible, self._mark_alpha, 0.0)

    # Geometry the expert also uses -------------------------------------------------------------

    def board_to_world(self, local_xy: np.ndarray) -> np.ndarray:
        """World xy of points given in the board frame (origin at the board centre)."""
        centre = self.data.mocap_pos[self._board_mocap][:2]
        return centre + np.asarray(local_xy) @ yaw_rotation(self.board_yaw)[:2, :2].T

    def mark_local_xy(self) -> np.ndarray:
        """(rows, cols, 2) mark centres in the board frame."""
        return self.model.geom_pos[self.mark_grid][..., :2]

    def board_top(self) -> float:
        return float(
            self.data.mocap_pos[self._board_mocap][2] + self.model.geom_size[self._board_geom][2]
        )

    def pad_half_size(self) -> np.ndarray:
        """Eraser pad half extents (x, y, z) in the eraser frame."""
        return self.model.geom_size[self._pad_geom].copy()

    def pad_bottom(self) -> float:
        """World z of the pad's underside."""
        return float(
            self.data.geom_xpos[self._pad_geom][2] - self.model.geom_size[self._pad_geom][2]
        )

    def _pad_bottom_centre(self) -> np.ndarray:
        """Centre of the pad's underside (world)."""
        return np.append(self.data.geom_xpos[self._pad_geom][:2], self.pad_bottom())

    def grasp_point(self) -> np.ndarray:
        return self.data.site_xpos[self._grasp_site].copy()

    def dirt_centre(self) -> np.ndarray:
        return np.append(
            self.board_to_world(self.mark_local_xy()[self.dirt].mean(axis=0)), self.board_top()
        )

    # Wiping ------------------------------------------------------------------------------------

    def pad_press_force(self) -> float:
        """Total normal force between the eraser pad and the board (N)."""
        pair = {self._pad_geom, self._board_geom}
        force, total = np.zeros(6), 0.0
        for i, contact in enumerate(self.data.contact[: self.data.ncon]):
            if {contact.geom1, contact.geom2} == pair:
                mujoco.mj_contactForce(self.model, self.data, i, force)
                total += force[0]
        return total

    def marks_under_pad(self, pad_centre: np.ndarray | None = None) -> np.ndarray:
        """(rows, cols) mask of the marks whose centre lies within the pad's footprint (the pad as
        it is now, or moved to `pad_centre` with its current orientation)."""
        centre = self.data.geom_xpos[self._pad_geom] if pad_centre is None else pad_centre
        pad_rot = self.data.geom_xmat[self._pad_geom].reshape(3, 3)
        local = (self.data.geom_xpos[self.mark_grid] - centre) @ pad_rot
        return np.all(np.abs(local[..., :2]) <= self.pad_half_size()[:2], axis=-1)

    def is_pressed(self) -> bool:
        return self.pad_press_force() >= self.config.press_force

    def before_step(self, step: int) -> None:
        """Erase the dirt the pressed pad covers now, and what it swept over since the last step
        if it was pressed then too (a fast stroke must not skip marks between two samples)."""
        if not self.is_pressed():
            self._pressed_at = None
            return
        centre = self.data.geom_xpos[self._pad_geom].copy()
        covered = self.marks_under_pad()
        if self._pressed_at is not None:
            spacing = self.pad_half_size()[:2].min()  # samples closer than the pad's half size
            samples = int(np.ceil(np.linalg.norm(centre - self._pressed_at) / spacing))
            for point in np.linspace(self._pressed_at, centre, samples + 1)[:-1]:
                covered |= self.marks_under_pad(point)
        self._pressed_at = centre
        newly = covered & self.dirt & ~self.erased
        if np.any(newly):
            self.erased |= newly
            self._show_marks()

    def clean_fraction(self) -> float:
        return float(np.count_nonzero(self.erased & self.dirt) / np.count_nonzero(self.dirt))

    # Detector and progress ---------------------------------------------------------------------

    def stage(self) -> int:
        cfg = self.config
        if self.clean_fraction() >= cfg.clean_fraction:
            return 4
        grasped = self.is_grasped(self.eraser.body_id)
        on_dirt = self.is_pressed() and np.any(self.marks_under_pad() & self.dirt)
        if grasped and (on_dirt or self.clean_fraction() > 0):
            return 3
        if grasped:
            return 2
        if np.linalg.norm(self.tcp_position() - self.grasp_point()) < cfg.reached_distance:
            return 1
        return 0

    def stage_fraction(self) -> float:
        stage = self.stage()
        if stage == 0:
            return 1.0 - np.linalg.norm(self.tcp_position() - self.grasp_point()) / self._reach0
        if stage == 2:  # carrying: the pad's way to the dirt, in 3D (hovering above is not there)
            return (
                1.0 - np.linalg.norm(self._pad_bottom_centre() - self.dirt_centre()) / self._carry0
            )
        if stage == 3:
            return self.clean_fraction() / self.config.clean_fraction
        return 0.0

    def object_state(self) -> np.ndarray:
        """Eraser pose (7), board centre (3) and yaw, clean fraction, dirt left per mark (40)."""
        board = np.append(self.data.mocap_pos[self._board_mocap], self.board_yaw)
        remaining = (self.dirt & ~self.erased).astype(float).reshape(-1)
        return np.concatenate([self.eraser.pose, board, [self.clean_fraction()], remaining])

    def keypoints(self) -> np.ndarray:
        return np.stack([self.grasp_point(), self.dirt_centre()])
