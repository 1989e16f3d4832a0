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

    def __init__(self, policy: PreTrainedPolicy, processors: tuple):
        self.policy = policy
        self.preprocessor, self.postprocessor, self.env_preprocessor, self.env_postprocessor = (
            processors
        )
        self._random_state: dict[str, Any] | None = None

    def start(self, group: list[Episode]) -> None:
        set_seed(group[0].spec.seed)
        self.policy.reset()
        self._random_state = get_rng_state()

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
        return [None if e.done else actions[row : row + 1] for row, e in enumerate(group)]


def make_policy_deciders(
    policy_cfg: PreTrainedConfig, env_cfg: EnvConfig, count: int
) -> list[PolicyDecider]:
    """`count` deciders over copies of one loaded policy (weights loaded once, as lerobot-eval
    loads them: config, weights, the checkpoint's processors and the env's)."""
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
    deciders = [PolicyDecider(policy, processors)]
    for _ in range(count - 1):
        deciders.append(PolicyDecider(copy.deepcopy(policy), copy.deepcopy(processors)))
    return deciders
