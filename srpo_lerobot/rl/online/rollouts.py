"""Policy rollouts in the sim for online SRPO: batched decisions here, physics in workers.

All of a round's rollouts advance together (the one runner of srpo_lerobot.eval.runner, shared
with srpo-eval): one batched forward pass of the policy decides an action chunk for every
unfinished rollout, then the simulation workers execute the chunks. Each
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
from srpo_lerobot.eval.runner import Episode, EpisodeSpec, run_episodes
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


class _Decisions:
    """What srpo-online keeps of one rollout's decisions: its sampling generator, and at each
    decision the observation, the sampled tokens and their log-probs."""

    def __init__(self, sample_seed: int):
        self.generator = torch.Generator().manual_seed(sample_seed)
        self.pixels: dict[str, list] = {c: [] for c in CAMERAS}
        self.observations: dict[str, list] = {k: [] for k in OBS_KEYS}
        self.tokens, self.log_probs = [], []

    def record(self, observation: dict, tokens: np.ndarray, log_probs: np.ndarray) -> None:
        for c in CAMERAS:
            self.pixels[c].append(observation["pixels"][c])
        for k in OBS_KEYS:
            self.observations[k].append(observation[k])
        self.tokens.append(tokens)
        self.log_probs.append(log_probs)


class TokenSampler:
    """The token policy as a runner Decider: one batched forward pass samples an action chunk
    for every running rollout of the group, each from its own seeded generator (it keeps no
    state between decisions, so ended rollouts simply leave the batch)."""

    def __init__(self, policy, preprocessor, postprocessor, temperature: float, seeds: list[int]):
        self.policy = policy
        self.preprocessor, self.postprocessor = preprocessor, postprocessor
        self.temperature = temperature
        self.seeds = seeds  # sampling seed by episode index

    def start(self, group: list[Episode]) -> None:
        for episode in group:
            episode.decisions = _Decisions(self.seeds[episode.index])

    def decide(self, group: list[Episode]) -> list[np.ndarray | None]:
        active = [e for e in group if not e.done]
        batch = self.preprocessor(
            observation_batch(
                {c: np.stack([e.observation["pixels"][c] for e in active]) for c in CAMERAS},
                {k: np.stack([e.observation[k] for e in active]) for k in OBS_KEYS},
                [e.task_description for e in active],
            )
        )
        config = self.policy.config
        if self.temperature <= 0:  # greedy: executed as config.greedy_decoding says
            tokens, log_probs, normalised = self.policy.greedy_decode(batch)
        else:
            tokens, log_probs = self.policy.sample_tokens(
                batch, self.temperature, [e.decisions.generator for e in active]
            )
            normalised = tokens_to_action(tokens, config.n_bins)
        actions = self.postprocessor(normalised).numpy()
        chunks = {}
        for row, episode in enumerate(active):
            episode.decisions.record(
                episode.observation, tokens[row].numpy(), log_probs[row].numpy()
            )
            chunks[episode.index] = actions[row, : config.n_action_steps]
        return [chunks.get(e.index) for e in group]


def finish(plan: RolloutPlan, episode: Episode) -> Rollout:
    decisions = episode.decisions
    # max_progress is the most progress at the end of a chunk (srpo-online's definition, which
    # its sim_progress reward ablation was measured with), not at every step as in srpo-eval.
    chunk_ends = np.cumsum(episode.executed)
    return Rollout(
        plan=plan,
        task_description=episode.task_description,
        success=episode.success,
        length=episode.length,
        final_progress=episode.progresses[-1],
        max_progress=max(0.0, *(episode.progresses[i] for i in chunk_ends)),
        video=np.stack(episode.video),
        pixels={c: np.stack(v) for c, v in decisions.pixels.items()},
        observations={k: np.stack(v).astype(np.float32) for k, v in decisions.observations.items()},
        tokens=np.stack(decisions.tokens).astype(np.int64),
        log_probs=np.stack(decisions.log_probs).astype(np.float32),
        executed=np.asarray(episode.executed, dtype=np.int64),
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
    """Run every plan to the end of its episode, all at once (one group, one slot per plan);
    rollouts in plan order. The video is the pool's video camera(s); `video_camera` must be it."""
    if sim.settings.video_cameras != (video_camera,):
        raise ValueError(
            f"the sim pool films {sim.settings.video_cameras}, the rollouts want {video_camera!r}; "
            f"build the SimPool with video_cameras={video_camera!r}"
        )
    policy.eval()
    sampler = TokenSampler(
        policy, preprocessor, postprocessor, temperature, [p.sample_seed for p in plans]
    )
    specs = [EpisodeSpec(p.task, p.env_seed, render=True, video=True) for p in plans]
    episodes = run_episodes(specs, sim, [sampler], group_size=max(1, len(plans)))
    return [finish(plan, episode) for plan, episode in zip(plans, episodes, strict=True)]
