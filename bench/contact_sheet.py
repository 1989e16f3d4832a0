"""Contact sheet of every sim task -> docs/contact_sheet.png: front and wrist views at the start
and at the end of one clean expert episode, with the instruction and the detector's outcome.

    MUJOCO_GL=egl .venv/bin/python bench/contact_sheet.py --seed=0
"""

import io
import os
from dataclasses import dataclass
from pathlib import Path

import draccus
import matplotlib

from sim_xarm7.recording import CAMERA_KEYS, EpisodePlan, EpisodeSimulator
from sim_xarm7.tasks import TASKS
from srpo_lerobot.utils.atomic_files import write_atomically

matplotlib.use("Agg")  # headless: before pyplot is imported
import matplotlib.pyplot as plt

# (camera, at the start? else after the last action, title)
VIEWS = (
    ("front", True, "front, start"),
    ("wrist", True, "wrist, start"),
    ("front", False, "front, end"),
    ("wrist", False, "wrist, end"),
)


@dataclass
class ContactSheetConfig:
    image_size: int = 192
    fps: int = 10
    seed: int = 0
    output: Path = Path("docs/contact_sheet.png")


@draccus.wrap()
def main(cfg: ContactSheetConfig) -> None:
    os.environ.setdefault("MUJOCO_GL", "egl")
    simulator = EpisodeSimulator(cfg.image_size, cfg.fps)
    tasks = sorted(TASKS)
    figure, axes = plt.subplots(
        len(tasks), len(VIEWS), figsize=(2.4 * len(VIEWS), 2.6 * len(tasks))
    )
    for row, task in enumerate(tasks):
        episode = simulator.run(
            EpisodePlan(row, task, "clean", env_seed=cfg.seed, expert_seed=cfg.seed)
        )
        outcome = "success" if episode.success else "failure"
        for col, (camera, start, title) in enumerate(VIEWS):
            axis = axes[row, col]
            first = episode.frames[CAMERA_KEYS[camera]][0]
            axis.imshow(first if start else episode.final_images[camera])
            axis.set_xticks([])
            axis.set_yticks([])
            axis.set_title(title, fontsize=8)
        axes[row, 0].set_ylabel(f"{task}: {episode.length} steps, {outcome}", fontsize=8)
        axes[row, 1].set_xlabel(f'"{episode.task_description}"', fontsize=7, loc="left")
    simulator.close()
    figure.tight_layout()
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=100)
    cfg.output.parent.mkdir(parents=True, exist_ok=True)
    write_atomically(cfg.output, buffer.getvalue())
    print(f"wrote {cfg.output}")


if __name__ == "__main__":
    main()
