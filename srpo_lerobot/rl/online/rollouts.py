"""Policy rollouts in the sim for online SRPO: batched decisions here, physics in workers.

All of a round's rollouts advance together: one batched forward pass of the policy decides an
action chunk for every unfinished rollout, then the simulation workers execute the chunks. Each
rollout keeps its own video (the video camera after every step), so every rollout gets its own
embedding: the reference code merged a group's videos into one and collapsed SRPO to GRPO. A
rollout also keeps what the update needs: the observation, sampled tokens and their log-probs at
each decision, and how many of the chunk's actions were executed. Each rollout samples from its
own seeded generator; results do not depend on the number of workers.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from lerobot.configs import PreTrainedConfig
from lerobot.envs.utils import preprocess_observation
from lerobot.policies import make_pre_post_processors
from lerobot.policies.factory import get_policy_class

import srpo_lerobot.policies.srpo_tokens  # noqa: F401  registers --policy.type=srpo_tokens
from sim_xarm7.model import CAMERAS
from srpo_lerobot.eval.sim_pool import SimPool
from srpo_lerobot.policies.srpo_tokens.modeling_srpo_tokens import tokens_to_action

OBS_KEYS = ("agent_pos", "environment_state")


@dataclass(frozen=True)
class RolloutPlan:
    """One rollout: which group it belongs to and the seeds that fix its outcome."""

    round: int
    group: int
    sample: int
    task: str
    env_seed: int  # the group's initial state
    sample_seed: int  # this rollout's token sampling


@dataclass
class Rollout:
    plan: RolloutPlan
    task_description: str
    success: bool
    length: int
    # Ground-truth sim progress at the end and the most reached (analysis, and the privileged
    # --reward=sim_progress ablation only).
    final_progress: float
    max_progress: float
    video: np.ndarray  # (length + 1, H, W, 3) uint8: the video camera, initial frame first
    # Per decision (K of them): the env observation, tokens, their log-probs, actions executed.
    pixels: dict[str, np.ndarray]  # camera -> (K, H, W, 3) uint8
    observations: dict[str, np.ndarray]  # agent_pos (K, 8), environment_state (K, E)
    tokens: np.ndarray  # (K, chunk, action_dim) int64
    log_probs: np.ndarray  # (K, chunk, action_dim) float32
    executed: np.ndarray  # (K,) int64


def load_policy(policy_dir: str | Path, device: str = "cpu"):
    """A saved policy and its pre/post processors, in eval mode."""
    config = PreTrainedConfig.from_pretrained(policy_dir)
    config.device = device
    policy = get_policy_class(config.type).from_pretrained(policy_dir, config=config)
    policy.eval()
    preprocessor, postprocessor = make_pre_post_processors(
        config,
        pretrained_path=str(policy_dir),
        preprocessor_overrides={"device_processor": {"device": device}},
    )
    return policy, preprocessor, postprocessor


def observation_batch(
    pixels: dict[str, np.ndarray], observations: dict[str, np.ndarray], tasks: list[str]
) -> dict:
    """Raw env observations stacked over a batch -> LeRobot's observation batch (+ task)."""
    batch = preprocess_observation({"pixels": pixels, **observations})
    batch["task"] = tasks
    return batch


class _InProgress:
    """A rollout being collected."""

    def __init__(self, plan: RolloutPlan, observation: dict, description: str, camera: str):
        self.plan = plan
        self.description = description
        self.observation = observation
        self.generator = torch.Generator().manual_seed(plan.sample_seed)
        self.video = [observation["pixels"][camera]]
        self.pixels: dict[str, list] = {c: [] for c in CAMERAS}
        self.observations: dict[str, list] = {k: [] for k in OBS_KEYS}
        self.tokens, self.log_probs, self.executed = [], [], []
        self.success, self.progress, self.done = False, 0.0, False
        self.max_progress = 0.0

    def record_decision(self, tokens: np.ndarray, log_probs: np.ndarray) -> None:
        for c in CAMERAS:
            self.pixels[c].append(self.observation["pixels"][c])
        for k in OBS_KEYS:
            self.observations[k].append(self.observation[k])
        self.tokens.append(tokens)
        self.log_probs.append(log_probs)

    def finish(self) -> Rollout:
        return Rollout(
            plan=self.plan,
            task_description=self.description,
            success=self.success,
            length=len(self.video) - 1,
            final_progress=self.progress,
            max_progress=self.max_progress,
            video=np.stack(self.video),
            pixels={c: np.stack(v) for c, v in self.pixels.items()},
            observations={k: np.stack(v).astype(np.float32) for k, v in self.observations.items()},
            tokens=np.stack(self.tokens).astype(np.int64),
            log_probs=np.stack(self.log_probs).astype(np.float32),
            executed=np.asarray(self.executed, dtype=np.int64),
        )


@torch.no_grad()
def collect_rollouts(
    plans: list[RolloutPlan],
    sim: SimPool,
    policy,
    preprocessor,
    postprocessor,
    temperature: float,
    video_camera: str = "front",
) -> list[Rollout]:
    """Run every plan to the end of its episode; rollouts in plan order."""
    policy.eval()
    config = policy.config
    starts = sim.reset([(slot, p.task, p.env_seed) for slot, p in enumerate(plans)])
    running = [
        _InProgress(plan, obs, description, video_camera)
        for plan, (obs, description) in zip(plans, starts, strict=True)
    ]
    while active := [slot for slot, r in enumerate(running) if not r.done]:
        batch = preprocessor(
            observation_batch(
                {
                    c: np.stack([running[s].observation["pixels"][c] for s in active])
                    for c in CAMERAS
                },
                {k: np.stack([running[s].observation[k] for s in active]) for k in OBS_KEYS},
                [running[s].description for s in active],
            )
        )
        tokens, log_probs = policy.sample_tokens(
            batch, temperature, [running[s].generator for s in active]
        )
        actions = postprocessor(tokens_to_action(tokens, config.n_bins)).numpy()
        for row, slot in enumerate(active):
            running[slot].record_decision(tokens[row].numpy(), log_probs[row].numpy())
        results = sim.step(
            [(slot, actions[row, : config.n_action_steps]) for row, slot in enumerate(active)]
        )
        for slot, result in zip(active, results, strict=True):
            r = running[slot]
            r.observation = result.observation
            r.video.extend(result.frames)
            r.executed.append(result.executed)
            r.done, r.success, r.progress = result.done, result.success, result.progress
            r.max_progress = max(r.max_progress, result.progress)
    return [r.finish() for r in running]
