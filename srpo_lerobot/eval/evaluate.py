"""The library behind srpo-eval (usage and flags: `srpo_lerobot/scripts/eval.py`): a checkpoint
rolled out in the sim on fixed seeds; success rate with a Wilson interval, videos, recordings."""

from __future__ import annotations

import json
import logging
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from lerobot.configs import PreTrainedConfig, parser
from lerobot.envs.utils import env_to_policy_features
from lerobot.utils.constants import (
    ACTION,
    CHECKPOINTS_DIR,
    LAST_CHECKPOINT_LINK,
    PRETRAINED_MODEL_DIR,
)
from tqdm import tqdm

from sim_xarm7.lerobot_env import SimXArm7EnvConfig
from sim_xarm7.model import CAMERAS
from sim_xarm7.recording import dataset_features
from sim_xarm7.tasks import ENV_STATE_DIM, TASKS
from srpo_lerobot.datasets.checkpointed_dataset import CheckpointedDataset
from srpo_lerobot.datasets.recording import ROBOT_TYPE
from srpo_lerobot.eval.policy_decider import JointNoise, make_policy_deciders
from srpo_lerobot.eval.runner import Episode, EpisodeSpec, run_episodes
from srpo_lerobot.eval.sim_pool import SimPool
from srpo_lerobot.eval.statistics import aggregate, lerobot_aggregates
from srpo_lerobot.eval.videos import video_path, write_video_atomically
from srpo_lerobot.training.advantage_conditioning import indicator_target
from srpo_lerobot.utils.atomic_files import write_json_atomically
from srpo_lerobot.utils.stages import KEY_WHEN_SET

logger = logging.getLogger(__name__)

EVAL_INFO_FILENAME = "eval_info.json"
RECORDED_MODE = "policy"  # expert_mode label of recorded rollouts
RECORD_COMMIT_EVERY = 10  # episodes between commits of --record_root
DEFAULT_IMAGE_SIZE = 96  # camera size when the policy reads no images (videos only)


@dataclass
class PolicyPathConfig:
    """Which checkpoint to load, and where to run it."""

    # A checkpoint folder holding config.json, model.safetensors and the processor files,
    # e.g. OUT/checkpoints/last/pretrained_model as srpo-train / lerobot-train write it.
    path: Path | None = None
    # torch device for the policy (cpu, cuda); the sim always runs on the CPU.
    device: str = "cpu"


@dataclass
class SRPOEvalConfig:
    """One evaluation: a checkpoint, a task and how many seeded episodes."""

    policy: PolicyPathConfig = field(default_factory=PolicyPathConfig)
    # One of the registered sim tasks (sim_xarm7.tasks.TASKS).
    task: str = "put_apple"
    num_episodes: int = 10
    # Episode i starts from env seed `seed + i` (lerobot-eval's numbering).
    seed: int = 0
    # Where eval_info.json and videos/ go (created if missing; eval_info.json is replaced).
    output_dir: Path | None = None
    # Simulation processes (0 = simulate in this process); the policy runs in this process.
    num_workers: int = 2
    # Envs stepped together through one batched select_action (lerobot-eval's --eval.batch_size).
    # 1 keeps every episode independent of the others; more is faster for a large policy, and
    # gives the same results for a deterministic one (ACT).
    batch_size: int = 1
    # Episodes 0..num_videos-1 are saved as mp4 (front | wrist camera side by side).
    num_videos: int = 2
    # Step limit per episode; None keeps the task's own limit (its TimeLimit).
    episode_length: int | None = None
    # Control rate; match the dataset the policy was trained on.
    fps: int = 10
    # Swap target and distractor mid-episode (tasks that support it).
    swap_targets: bool = False
    # Also record every rollout into a new LeRobotDataset at this root (must not exist).
    record_root: Path | None = None
    # Exploring rollouts: smoothed Gaussian noise (rad, its stationary std) added to the policy's
    # joint targets, not the gripper, as the sim's `jitter` operator shakes them; 0 = the policy's
    # own actions. A recording stores the executed (noisy) actions. Episode i's noise depends on
    # its env seed alone.
    action_noise: float = field(default=0.0, metadata={KEY_WHEN_SET: True})
    # Step-to-step correlation of that noise (0 = white; the jitter mode uses 0.8).
    action_noise_smoothing: float = field(default=0.8, metadata={KEY_WHEN_SET: True})
    # Tries per layout: episodes i*K .. i*K+K-1 all start from env seed `seed + i`, each try with
    # its own exploration noise (and a stochastic policy's own draws), so a layout the policy
    # fails gets several chances to succeed. 1 = one episode per layout (lerobot-eval's).
    tries_per_layout: int = field(default=1, metadata={KEY_WHEN_SET: True})


@dataclass
class EpisodeResult:
    """One rollout, as stored in eval_info.json's `per_episode` rows."""

    episode_index: int
    seed: int
    success: bool
    length: int
    final_progress: float
    max_progress: float
    final_stage: str
    task_description: str
    video: str | None
    sum_reward: float  # the env's reward (1 on success) summed and maxed, as lerobot-eval reports
    max_reward: float
    attempt: int = 0  # the try on its layout (--tries_per_layout)


def checkpoint_path(path: Path | None) -> Path:
    """The checkpoint folder to load, or an error that says which folder to pass instead."""
    if path is None:
        raise ValueError(
            "--policy.path is required: a checkpoint folder such as "
            f"OUT/{CHECKPOINTS_DIR}/{LAST_CHECKPOINT_LINK}/{PRETRAINED_MODEL_DIR}"
        )
    path = Path(path)
    if (path / "config.json").is_file():
        return path
    for inner in (
        Path(PRETRAINED_MODEL_DIR),
        Path(CHECKPOINTS_DIR) / LAST_CHECKPOINT_LINK / PRETRAINED_MODEL_DIR,
    ):
        if (path / inner / "config.json").is_file():
            raise FileNotFoundError(
                f"{path} is not a policy checkpoint (no config.json); pass --policy.path={path / inner}"
            )
    raise FileNotFoundError(
        f"{path} is not a policy checkpoint (no config.json); pass the pretrained_model folder of a "
        f"training run, e.g. OUT/{CHECKPOINTS_DIR}/{LAST_CHECKPOINT_LINK}/{PRETRAINED_MODEL_DIR}"
    )


def camera_image_size(policy_cfg: PreTrainedConfig) -> int:
    """The sim camera size the policy was trained on (all its images are square and equal)."""
    shapes = {tuple(ft.shape) for ft in policy_cfg.image_features.values()}
    if not shapes:
        return DEFAULT_IMAGE_SIZE
    if len(shapes) > 1 or any(len(s) != 3 or s[0] != 3 or s[1] != s[2] for s in shapes):
        raise ValueError(
            f"the policy's images have shapes {sorted(shapes)}; the sim renders square RGB "
            "cameras of one size, (3, S, S)"
        )
    return shapes.pop()[1]


def make_env_config(cfg: SRPOEvalConfig, policy_cfg: PreTrainedConfig) -> SimXArm7EnvConfig:
    """The registered LeRobot env config (what lerobot-eval would build) for this evaluation."""
    return SimXArm7EnvConfig(
        task=cfg.task,
        fps=cfg.fps,
        image_size=camera_image_size(policy_cfg),
        episode_length=cfg.episode_length,
        swap_targets=cfg.swap_targets,
    )


def check_features(policy_cfg: PreTrainedConfig, env_cfg: SimXArm7EnvConfig) -> None:
    """Every input the policy reads must be an env observation of the same shape (after the
    checkpoint's advantage-indicator step, which appends one dimension), and its action must be
    the env's; otherwise name both sides."""
    env_features = env_to_policy_features(env_cfg)
    env_inputs = {k: tuple(ft.shape) for k, ft in env_features.items() if k != ACTION}
    widened = indicator_target(policy_cfg.pretrained_path) if policy_cfg.pretrained_path else None
    if widened in env_inputs:
        env_inputs[widened] = (env_inputs[widened][0] + 1, *env_inputs[widened][1:])
    policy_inputs = {k: tuple(ft.shape) for k, ft in (policy_cfg.input_features or {}).items()}
    bad = {k: s for k, s in policy_inputs.items() if env_inputs.get(k) != s}
    if bad:
        raise ValueError(
            f"the policy's input features do not match the env: it reads {policy_inputs}, the "
            f"{env_cfg.task} env provides {env_inputs}; mismatched: {bad}. Evaluate a policy "
            "trained on this env's observations (same keys and shapes)."
        )
    policy_action = policy_cfg.action_feature
    env_action = tuple(env_features[ACTION].shape)
    if policy_action is not None and tuple(policy_action.shape) != env_action:
        raise ValueError(
            f"the policy outputs actions of shape {tuple(policy_action.shape)}, the env takes "
            f"{env_action} (7 joint targets + gripper)"
        )


def load_policy_config(cfg: SRPOEvalConfig) -> PreTrainedConfig:
    """The checkpoint's policy config on the requested device, checked against the env."""
    path = checkpoint_path(cfg.policy.path)
    # The project's own policies (srpo_lerobot.policies.*) register with LeRobot on import.
    parser.load_plugin("srpo_lerobot.policies")
    policy_cfg = PreTrainedConfig.from_pretrained(path)
    policy_cfg.pretrained_path = path
    policy_cfg.device = cfg.policy.device
    check_features(policy_cfg, make_env_config(cfg, policy_cfg))
    return policy_cfg


def episode_specs(cfg: SRPOEvalConfig, policy_cfg: PreTrainedConfig) -> list[EpisodeSpec]:
    """Episode i from env seed `seed + i // tries_per_layout` (try `i % tries_per_layout`),
    filmed if i < num_videos; cameras only where needed."""
    record = cfg.record_root is not None
    tries = cfg.tries_per_layout
    return [
        EpisodeSpec(
            task=cfg.task,
            seed=cfg.seed + i // tries,
            render=bool(policy_cfg.image_features) or record,
            video=i < cfg.num_videos,
            record=record,
            attempt=i % tries,
        )
        for i in range(cfg.num_episodes)
    ]


def num_groups(cfg: SRPOEvalConfig) -> int:
    """Lockstep groups of `batch_size` envs run at once: enough to keep every worker busy."""
    wanted = math.ceil(max(1, cfg.num_workers) / cfg.batch_size)
    return min(wanted, math.ceil(cfg.num_episodes / cfg.batch_size))


def episode_result(episode: Episode, video: Path | None) -> EpisodeResult:
    return EpisodeResult(
        episode_index=episode.index,
        seed=episode.spec.seed,
        attempt=episode.spec.attempt,
        success=episode.success,
        length=episode.length,
        final_progress=episode.progresses[-1],
        max_progress=max(episode.progresses),
        final_stage=episode.stage,
        task_description=episode.task_description,
        video=None if video is None else str(video),
        sum_reward=float(sum(episode.rewards)),
        max_reward=float(max(episode.rewards, default=0.0)),
    )


def validate(cfg: SRPOEvalConfig) -> None:
    if cfg.output_dir is None:
        raise ValueError("--output_dir is required (the folder for eval_info.json and videos)")
    lows = (
        ("num_episodes", 1),
        ("num_workers", 0),
        ("batch_size", 1),
        ("num_videos", 0),
        ("fps", 1),
        ("tries_per_layout", 1),
    )
    for name, low in lows:
        if getattr(cfg, name) < low:
            raise ValueError(f"--{name} must be >= {low}, got {getattr(cfg, name)}")
    if cfg.episode_length is not None and cfg.episode_length < 1:
        raise ValueError(f"--episode_length must be >= 1 (or omitted), got {cfg.episode_length}")
    if not cfg.action_noise >= 0 or not 0 <= cfg.action_noise_smoothing < 1:  # NaN too
        raise ValueError(
            f"--action_noise must be >= 0 and --action_noise_smoothing in [0, 1), got "
            f"{cfg.action_noise} and {cfg.action_noise_smoothing}"
        )
    if cfg.tries_per_layout > 1 and not cfg.action_noise:
        logger.warning(
            "--tries_per_layout=%d without --action_noise: a deterministic policy repeats the "
            "same rollout on each try; add --action_noise (e.g. 0.01) to explore",
            cfg.tries_per_layout,
        )
    if cfg.task not in TASKS:
        raise ValueError(f"unknown task {cfg.task!r}; valid tasks: {', '.join(sorted(TASKS))}")
    if cfg.record_root is not None and Path(cfg.record_root).exists():
        raise FileExistsError(
            f"--record_root={cfg.record_root} already exists; choose a new folder (a dataset is "
            "never overwritten)"
        )


def open_recording(cfg: SRPOEvalConfig, policy_cfg: PreTrainedConfig) -> CheckpointedDataset | None:
    """srpo-record's crash-safe writer, so recorded rollouts load like recorded demonstrations."""
    if cfg.record_root is None:
        return None
    image_size = camera_image_size(policy_cfg)
    return CheckpointedDataset.create(
        Path(cfg.record_root),
        f"local/{Path(cfg.record_root).name}",
        fps=cfg.fps,
        features=dataset_features(image_size, ENV_STATE_DIM),
        recipe={
            "policy": str(policy_cfg.pretrained_path),
            "task": cfg.task,
            "seed": cfg.seed,
            "image_size": image_size,
            "fps": cfg.fps,
        },
        robot_type=ROBOT_TYPE,
    )


def evaluate(cfg: SRPOEvalConfig) -> dict[str, Any]:
    """Run the evaluation and write OUTPUT_DIR/eval_info.json; returns its content."""
    validate(cfg)
    policy_cfg = load_policy_config(cfg)
    output_dir = Path(cfg.output_dir)
    output_dir.mkdir(parents=True, exist_ok=True)
    env_cfg = make_env_config(cfg, policy_cfg)
    start = time.perf_counter()
    episodes: list[EpisodeResult] = []
    # Workers start first, before this process renders or runs torch.
    sim = SimPool(
        cfg.num_workers,
        env_cfg.image_size,
        cfg.episode_length,
        CAMERAS,
        fps=cfg.fps,
        swap_targets=cfg.swap_targets,
    )
    recording = None
    progress = tqdm(total=cfg.num_episodes, unit="ep", desc="srpo-eval", dynamic_ncols=True)
    try:
        noise = (
            JointNoise(cfg.action_noise, cfg.action_noise_smoothing) if cfg.action_noise else None
        )
        deciders = make_policy_deciders(policy_cfg, env_cfg, num_groups(cfg), noise)
        recording = open_recording(cfg, policy_cfg)
        specs = episode_specs(cfg, policy_cfg)
        for episode in run_episodes(specs, sim, deciders, cfg.batch_size):
            video = None
            if episode.spec.video:
                video = video_path(cfg.task, episode.index)
                write_video_atomically(output_dir / video, episode.video, cfg.fps)
            result = episode_result(episode, video)
            episodes.append(result)
            if recording is not None:
                labels = {
                    "success": result.success,
                    "expert_mode": RECORDED_MODE,
                    "task_name": cfg.task,
                }
                recording.add_episode(
                    episode.dataset_frames(), task=result.task_description, labels=labels
                )
                if recording.num_episodes - recording.committed_episodes >= RECORD_COMMIT_EVERY:
                    recording.commit()
            progress.set_postfix(success=f"{np.mean([e.success for e in episodes]):.0%}")
            progress.update()
    finally:
        progress.close()
        sim.close()
        if recording is not None:
            recording.commit(reopen=False)  # an interrupted run keeps every saved rollout
    wall = time.perf_counter() - start
    videos = [str(output_dir / e.video) for e in episodes if e.video is not None]
    info = {
        "policy": {"path": str(policy_cfg.pretrained_path), "type": policy_cfg.type},
        "task": cfg.task,
        "config": json.loads(json.dumps(asdict(cfg), default=str)),
        "aggregated": {**aggregate(episodes), "eval_s": wall, "eval_ep_s": wall / len(episodes)},
        "per_episode": [asdict(e) for e in episodes],
        **lerobot_aggregates(cfg.task, episodes, videos, wall),
    }
    write_json_atomically(output_dir / EVAL_INFO_FILENAME, info)
    return info
