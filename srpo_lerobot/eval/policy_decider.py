"""Any LeRobot policy as a runner Decider: lerobot-eval's observation -> action path, one group of
envs stepped in lockstep through `select_action`.

Each group has its own policy instance (its own action queue) and its own random state: a group
is seeded with its first episode's seed when its episodes start (`set_seed`, as srpo-eval always
did per episode), and its random state is swapped in around each of its forward passes. So with
one env per group (`--batch_size=1`) episode i depends on (seed, i) alone, for stochastic policies
(Diffusion's noise) too, whatever the number of groups or workers; with larger groups a stochastic
policy's draws depend on the group's episodes, as in lerobot-eval.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from lerobot.configs import PreTrainedConfig
from lerobot.envs import make_env_pre_post_processors, preprocess_observation
from lerobot.envs.configs import EnvConfig
from lerobot.policies import PreTrainedPolicy, make_policy, make_pre_post_processors
from lerobot.utils.constants import ACTION
from lerobot.utils.random_utils import get_rng_state, set_rng_state, set_seed

from srpo_lerobot.eval.runner import Episode

JOINTS = 7  # the action's joint targets; the eighth entry is the gripper
NOISE_STREAM = 7_001  # keeps an episode's noise apart from anything else seeded by its env seed


@dataclass(frozen=True)
class JointNoise:
    """Exploring rollouts: an AR(1) process per episode on the joint targets,
    n_t = rho n_{t-1} + sqrt(1 - rho^2) std eps_t, stationary from the first step (n_0 ~ N(0, std)),
    drawn from the episode's env seed (and its try on that layout) alone, so a rollout is
    reproducible in any group or worker."""

    std: float
    smoothing: float

    def start(self, seed: int, attempt: int = 0) -> dict[str, Any]:
        rng = np.random.default_rng(attempt_seed_words(seed, attempt))
        return {"rng": rng, "noise": None}

    def add(self, state: dict[str, Any], action: np.ndarray) -> np.ndarray:
        draw = state["rng"].normal(0.0, self.std, JOINTS)
        rho = self.smoothing
        state["noise"] = (
            draw
            if state["noise"] is None
            else (rho * state["noise"] + np.sqrt(1.0 - rho**2) * draw)
        )
        noisy = action.copy()
        noisy[..., :JOINTS] += state["noise"].astype(action.dtype)
        return noisy


def attempt_seed_words(seed: int, attempt: int) -> list[int]:
    """The noise stream of try `attempt` on the layout of env seed `seed`; the first try's is the
    stream every rollout had before tries existed."""
    return [seed, NOISE_STREAM] if attempt == 0 else [seed, NOISE_STREAM, attempt]


def policy_seed(seed: int, attempt: int) -> int:
    """The torch seed of a group starting with try `attempt` on env seed `seed`: the env seed for
    the first try (as before tries existed), a draw from the try's stream for the later ones, so
    a stochastic policy's noise differs between tries."""
    if attempt == 0:
        return seed
    return int(np.random.default_rng(attempt_seed_words(seed, attempt)).integers(2**31))


def stack_observations(observations: list[dict[str, Any]]) -> dict[str, Any]:
    """Env observations -> one batch, as a vector env returns them (pixels per camera)."""
    batch: dict[str, Any] = {
        key: np.stack([o[key] for o in observations]) for key in observations[0] if key != "pixels"
    }
    if "pixels" in observations[0]:
        batch["pixels"] = {
            camera: np.stack([o["pixels"][camera] for o in observations])
            for camera in observations[0]["pixels"]
        }
    return batch


class PolicyDecider:
    """One policy instance deciding one action per step for a lockstep group of envs; an ended
    env stays in the batch with its last observation (its action dropped), so the policy's
    queues keep their batch shape, as lerobot-eval's vector envs keep stepping."""

    def __init__(
        self, policy: PreTrainedPolicy, processors: tuple, noise: JointNoise | None = None
    ):
        self.policy = policy
        self.noise = noise
        self.preprocessor, self.postprocessor, self.env_preprocessor, self.env_postprocessor = (
            processors
        )
        self._random_state: dict[str, Any] | None = None

    def start(self, group: list[Episode]) -> None:
        set_seed(policy_seed(group[0].spec.seed, group[0].spec.attempt))
        self.policy.reset()
        self._random_state = get_rng_state()
        if self.noise is not None:
            for episode in group:
                episode.decisions = self.noise.start(episode.spec.seed, episode.spec.attempt)

    def decide(self, group: list[Episode]) -> list[np.ndarray | None]:
        set_rng_state(self._random_state)
        batch = preprocess_observation(stack_observations([e.observation for e in group]))
        batch["task"] = [e.task_description for e in group]
        batch = self.preprocessor(self.env_preprocessor(batch))
        with torch.inference_mode():
            action = self.policy.select_action(batch)
        action = self.env_postprocessor({ACTION: self.postprocessor(action)})[ACTION]
        self._random_state = get_rng_state()
        actions = action.to("cpu").numpy()
        chosen = [None if e.done else actions[row : row + 1] for row, e in enumerate(group)]
        if self.noise is None:
            return chosen
        return [
            a if a is None else self.noise.add(e.decisions, a)
            for e, a in zip(group, chosen, strict=True)
        ]


def make_policy_deciders(
    policy_cfg: PreTrainedConfig, env_cfg: EnvConfig, count: int, noise: JointNoise | None = None
) -> list[PolicyDecider]:
    """`count` deciders over copies of one loaded policy (weights loaded once, as lerobot-eval
    loads them: config, weights, the checkpoint's processors and the env's), each adding
    `noise` to its actions when given."""
    policy = make_policy(policy_cfg, env_cfg=env_cfg)
    policy.eval()
    processors = (
        *make_pre_post_processors(
            policy_cfg,
            pretrained_path=str(policy_cfg.pretrained_path),
            preprocessor_overrides={"device_processor": {"device": policy_cfg.device}},
        ),
        *make_env_pre_post_processors(env_cfg, policy_cfg),
    )
    deciders = [PolicyDecider(policy, processors, noise)]
    for _ in range(count - 1):
        deciders.append(PolicyDecider(copy.deepcopy(policy), copy.deepcopy(processors), noise))
    return deciders
