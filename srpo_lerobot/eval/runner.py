"""The one rollout runner of srpo-eval and srpo-online: the policy decides here, the sim steps in a
SimPool, and many rollouts advance together, each finishing when its episode ends.

Rollouts run in *groups*. A group is a set of slots one `Decider` (a policy and its per-rollout
state) decides for in one batched forward pass; all groups step in one SimPool call, so the
workers simulate every group's envs at once. When every rollout of a group has ended, the group's
slots start the next episodes. How a decider batches is its own: a LeRobot policy with an action
queue (ACT's `n_action_steps`, Diffusion's observation queue) keeps one queue per batch, so its
group steps in lockstep and an ended rollout stays in the batch, masked (its last observation
again, its action dropped), as lerobot-eval does with its vector envs; srpo-online's token policy
keeps no state between decisions and batches only the running rollouts.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from sim_xarm7.recording import CAMERA_KEYS, FRAME_FEATURES
from srpo_lerobot.eval.sim_pool import ChunkResult, SimPool, video_frame


@dataclass(frozen=True)
class EpisodeSpec:
    """One rollout to run: the task, its env seed, and what to keep of it."""

    task: str
    seed: int
    render: bool = True  # cameras on (the policy reads images)
    video: bool = False  # keep the video cameras after every step
    record: bool = False  # keep srpo-record's dataset frames (one action per decision)
    attempt: int = 0  # the try on this layout (srpo-eval --tries_per_layout): its own randomness


class Episode:
    """A rollout as it runs, then as it ended. `decisions` belongs to the decider (srpo-online
    keeps its sampled tokens and log-probs there)."""

    def __init__(self, index: int, spec: EpisodeSpec, slot: int, start, cameras: tuple[str, ...]):
        self.index = index
        self.spec = spec
        self.slot = slot
        self.observation: dict[str, Any] = start.observation
        self.task_description: str = start.task_description
        self.progresses: list[float] = [start.progress]  # the first observation's, then per step
        self.rewards: list[float] = []
        self.executed: list[int] = []  # actions executed per decision
        self.done = False
        self.success = False
        self.stage = ""
        self.video: list[np.ndarray] = (
            [video_frame(start.observation, cameras)] if spec.video else []
        )
        self.frames: dict[str, list] | None = (
            {key: [] for key in FRAME_FEATURES} if spec.record else None
        )
        self.decisions: Any = None

    @property
    def length(self) -> int:
        return len(self.progresses) - 1

    def apply(self, actions: np.ndarray, result: ChunkResult) -> None:
        """The sim executed (a prefix of) `actions` from the current observation."""
        if self.frames is not None:
            if len(actions) != 1:
                raise ValueError("recording dataset frames needs one action per decision")
            append_frame(self.frames, self.observation, actions[0], result, self.progresses[-1])
        self.observation = result.observation
        self.progresses.extend(result.progresses)
        self.rewards.extend(result.rewards)
        self.executed.append(result.executed)
        self.video.extend(result.frames)
        self.done, self.success, self.stage = result.done, result.success, result.stage

    def dataset_frames(self) -> dict[str, np.ndarray]:
        """The recorded frames as srpo-record writes them: feature name -> (T, ...) array."""
        frames = {key: np.asarray(values) for key, values in self.frames.items()}
        frames["sim.progress"] = frames["sim.progress"].astype(np.float32)
        return frames


def append_frame(
    columns: dict[str, list], obs: dict[str, Any], action: np.ndarray, result: ChunkResult, progress
) -> None:
    """Frame t as srpo-record stores it: observation t, the action taken from it, the detector
    after that action, and the ground-truth progress of observation t."""
    for camera, key in CAMERA_KEYS.items():
        columns[key].append(obs["pixels"][camera])
    columns["observation.state"].append(obs["agent_pos"])
    columns["observation.environment_state"].append(obs["environment_state"])
    columns["action"].append(np.asarray(action, dtype=np.float32))
    columns["next.success"].append([result.success])
    columns["sim.progress"].append([progress])


class Decider(Protocol):
    """A policy deciding for one group of rollouts."""

    def start(self, group: list[Episode]) -> None:
        """New episodes begin in the group's slots (reset per-episode state here)."""

    def decide(self, group: list[Episode]) -> list[np.ndarray | None]:
        """Actions (n, 8) for each rollout of the group that has not ended (None for ended)."""


def run_episodes(
    specs: list[EpisodeSpec], sim: SimPool, deciders: list[Decider], group_size: int
) -> Iterator[Episode]:
    """Roll out every spec, yielding episodes in spec order as they end. Group g of
    `len(deciders)` owns slots g * group_size ... (g + 1) * group_size - 1."""
    if group_size < 1 or not deciders:
        raise ValueError(f"need group_size >= 1 and a decider, got {group_size}, {len(deciders)}")
    cameras = sim.settings.video_cameras
    pending = iter(enumerate(specs))
    groups: list[list[Episode]] = [[] for _ in deciders]
    ended: dict[int, Episode] = {}
    next_index = 0

    def start_groups(which: list[int]) -> None:
        taken = []
        for g in which:
            for row, (index, spec) in zip(range(group_size), pending, strict=False):
                taken.append((g, g * group_size + row, index, spec))
        starts = sim.reset([(slot, s.task, s.seed, s.render, s.video) for _, slot, _, s in taken])
        for g in which:
            groups[g] = []
        for (g, slot, index, spec), start in zip(taken, starts, strict=True):
            groups[g].append(Episode(index, spec, slot, start, cameras))
        for g in which:
            if groups[g]:
                deciders[g].start(groups[g])

    start_groups(list(range(len(deciders))))
    while any(groups):
        stepped: list[tuple[Episode, np.ndarray]] = []
        for decider, group in zip(deciders, groups, strict=True):
            if group:
                actions = decider.decide(group)
                stepped += [(e, a) for e, a in zip(group, actions, strict=True) if not e.done]
        results = sim.step([(e.slot, a) for e, a in stepped])
        for (episode, actions), result in zip(stepped, results, strict=True):
            episode.apply(actions, result)
        finished = [g for g, group in enumerate(groups) if group and all(e.done for e in group)]
        for g in finished:
            ended.update((e.index, e) for e in groups[g])
        if finished:
            start_groups(finished)
        while next_index in ended:
            yield ended.pop(next_index)
            next_index += 1
