"""srpo-eval: roll a LeRobot policy checkpoint out in a sim task and measure its success rate.

    python -m srpo_lerobot.scripts.eval --policy.path=OUT/checkpoints/last/pretrained_model \
        --task=put_apple --num_episodes=50 --seed=0 --output_dir=EVAL

Episode i starts from env seed `seed + i`, lerobot-eval's numbering, so both tools roll out the
same episodes; every episode also reseeds torch, so a result depends on (seed, i) alone, never on
which worker ran it. The policy is loaded as lerobot-eval loads it (config, weights, its own
pre/post processors, `preprocess_observation` plus the task string), so any LeRobot policy runs.
Writes EVAL/eval_info.json (per-episode rows + aggregates) and EVAL/videos/episode_XXXX.mp4;
`--record_root=DIR` also records every rollout into a new LeRobotDataset with srpo-record's
features and labels (expert_mode "policy"), ready for srpo-score / srpo-retrain.
"""

from __future__ import annotations

import json
import logging
import multiprocessing
import signal
import time
from collections import deque
from collections.abc import Iterator
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from lerobot.configs import PreTrainedConfig, parser
from lerobot.envs import make_env_pre_post_processors, preprocess_observation
from lerobot.envs.utils import env_to_policy_features
from lerobot.policies import PreTrainedPolicy, make_policy, make_pre_post_processors
from lerobot.utils.constants import (
    ACTION,
    CHECKPOINTS_DIR,
    LAST_CHECKPOINT_LINK,
    PRETRAINED_MODEL_DIR,
)
from lerobot.utils.io_utils import write_video
from lerobot.utils.random_utils import set_seed
from scipy.stats import binomtest
from tqdm import tqdm

from sim_xarm7.lerobot_env import SimXArm7EnvConfig, make_task_env
from sim_xarm7.model import CAMERAS
from sim_xarm7.recording import CAMERA_KEYS, FRAME_FEATURES, dataset_features
from sim_xarm7.tasks import ENV_STATE_DIM, TASKS
from srpo_lerobot.datasets.checkpointed_dataset import CheckpointedDataset
from srpo_lerobot.datasets.recording import ROBOT_TYPE
from srpo_lerobot.utils.atomic_files import atomic_path, write_json_atomically

logger = logging.getLogger(__name__)

EVAL_INFO_FILENAME = "eval_info.json"
VIDEOS_DIR = "videos"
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
    # Rollout processes, each loading the policy once (0 = roll out in this process).
    num_workers: int = 2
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


Frames = dict[str, np.ndarray]  # dataset feature name -> (T, ...) array, as srpo-record writes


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
    """Every input the policy reads must be an env observation of the same shape, and its
    action must be the env's; otherwise name both sides."""
    env_features = env_to_policy_features(env_cfg)
    env_inputs = {k: tuple(ft.shape) for k, ft in env_features.items() if k != ACTION}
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
    # The project's own policies (srpo_lerobot.policies.*) register with LeRobot on import; worker
    # processes import them when they unpickle the config.
    parser.load_plugin("srpo_lerobot.policies")
    policy_cfg = PreTrainedConfig.from_pretrained(path)
    policy_cfg.pretrained_path = path
    policy_cfg.device = cfg.policy.device
    check_features(policy_cfg, make_env_config(cfg, policy_cfg))
    return policy_cfg


class EpisodeRunner:
    """Loads the policy once and rolls out episodes by index; one per worker process."""

    def __init__(self, cfg: SRPOEvalConfig, policy_cfg: PreTrainedConfig, output_dir: Path):
        self.cfg = cfg
        self.output_dir = output_dir
        self.env_cfg = make_env_config(cfg, policy_cfg)
        self.policy: PreTrainedPolicy = make_policy(policy_cfg, env_cfg=self.env_cfg)
        self.policy.eval()
        self.preprocessor, self.postprocessor = make_pre_post_processors(
            policy_cfg,
            pretrained_path=str(policy_cfg.pretrained_path),
            preprocessor_overrides={"device_processor": {"device": policy_cfg.device}},
        )
        self.env_preprocessor, self.env_postprocessor = make_env_pre_post_processors(
            self.env_cfg, policy_cfg
        )
        self.needs_cameras = bool(policy_cfg.image_features)
        self._envs: dict[bool, gym.Env] = {}

    def env(self, render: bool) -> gym.Env:
        """The task env, with cameras if `render`; built once each (scene + renderer are slow)."""
        if render not in self._envs:
            kwargs = dict(self.env_cfg.gym_kwargs)
            if not render:
                kwargs["render_mode"] = None
            self._envs[render] = make_task_env(self.cfg.task, **kwargs)
        return self._envs[render]

    def select_action(self, observation: dict[str, Any], task_description: str) -> np.ndarray:
        """lerobot-eval's observation -> action path for one env."""
        batch = preprocess_observation(observation)
        batch["task"] = [task_description]
        batch = self.preprocessor(self.env_preprocessor(batch))
        with torch.inference_mode():
            action = self.policy.select_action(batch)
        action = self.env_postprocessor({ACTION: self.postprocessor(action)})[ACTION]
        return action.to("cpu").numpy()[0]

    def run(self, episode_index: int) -> tuple[EpisodeResult, Frames | None]:
        """Roll out episode `episode_index`; its dataset frames too when recording."""
        seed = self.cfg.seed + episode_index
        record_video = episode_index < self.cfg.num_videos
        record = self.cfg.record_root is not None
        env = self.env(render=self.needs_cameras or record_video or record)
        set_seed(seed)
        self.policy.reset()
        obs, info = env.reset(seed=seed)
        description = env.unwrapped.task_description
        video_frames = [side_by_side(obs)] if record_video else []
        columns: dict[str, list] = {key: [] for key in FRAME_FEATURES}
        progress = [info["progress"]]
        done = False
        while not done:
            action = self.select_action(obs, description)
            next_obs, _, terminated, truncated, info = env.step(action)
            if record:
                append_frame(columns, obs, action, info, progress[-1])
            obs = next_obs
            progress.append(info["progress"])
            if record_video:
                video_frames.append(side_by_side(obs))
            done = terminated or truncated
        video = None
        if record_video:
            video = Path(VIDEOS_DIR) / f"episode_{episode_index:04d}.mp4"
            write_video_atomically(self.output_dir / video, video_frames, self.cfg.fps)
        frames = None
        if record:
            frames = {key: np.asarray(values) for key, values in columns.items()}
            frames["sim.progress"] = frames["sim.progress"].astype(np.float32)
        length = len(progress) - 1
        result = EpisodeResult(
            episode_index=episode_index,
            seed=seed,
            success=bool(info["is_success"]),
            length=length,
            final_progress=float(progress[-1]),
            max_progress=float(max(progress)),
            final_stage=str(info["stage"]),
            task_description=description,
            video=None if video is None else str(video),
        )
        return result, frames

    def close(self) -> None:
        for env in self._envs.values():
            env.close()
        self._envs.clear()


def append_frame(
    columns: dict[str, list], obs: dict[str, Any], action: np.ndarray, info: dict, progress: float
) -> None:
    """Frame t as srpo-record stores it: observation t, the action taken from it, the detector
    after that action, and the ground-truth progress of observation t."""
    for camera, key in CAMERA_KEYS.items():
        columns[key].append(obs["pixels"][camera])
    columns["observation.state"].append(obs["agent_pos"])
    columns["observation.environment_state"].append(obs["environment_state"])
    columns["action"].append(np.asarray(action, dtype=np.float32))
    columns["next.success"].append([bool(info["is_success"])])
    columns["sim.progress"].append([progress])


def side_by_side(obs: dict[str, Any]) -> np.ndarray:
    return np.concatenate([obs["pixels"][camera] for camera in CAMERAS], axis=1)


def write_video_atomically(path: Path, frames: list[np.ndarray], fps: int) -> None:
    with atomic_path(path) as tmp:  # PyAV picks the format by the temp name's suffix
        write_video(tmp, frames, fps)


_worker_runner: EpisodeRunner | None = None


def _init_worker(cfg: SRPOEvalConfig, policy_cfg: PreTrainedConfig, output_dir: Path) -> None:
    # Ctrl-C goes to the whole process group; the main process alone decides how to stop.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    torch.set_num_threads(1)
    global _worker_runner
    _worker_runner = EpisodeRunner(cfg, policy_cfg, output_dir)


def _run_in_worker(episode_index: int) -> tuple[EpisodeResult, Frames | None]:
    return _worker_runner.run(episode_index)


def run_episodes(
    cfg: SRPOEvalConfig, policy_cfg: PreTrainedConfig, output_dir: Path
) -> Iterator[tuple[EpisodeResult, Frames | None]]:
    """Episodes 0..num_episodes-1 on `cfg.num_workers` processes, yielded in index order."""
    if cfg.num_workers == 0:
        runner = EpisodeRunner(cfg, policy_cfg, output_dir)
        try:
            yield from (runner.run(i) for i in range(cfg.num_episodes))
        finally:
            runner.close()
        return
    # Workers fork from a clean server that imported this module once (not from this process,
    # whose torch threads or EGL context must not be inherited), then load the policy.
    context = multiprocessing.get_context("forkserver")
    context.set_forkserver_preload([__name__])
    pool = ProcessPoolExecutor(
        min(cfg.num_workers, cfg.num_episodes),
        mp_context=context,
        initializer=_init_worker,
        initargs=(cfg, policy_cfg, output_dir),
    )
    in_flight: deque[Future[tuple[EpisodeResult, Frames | None]]] = deque()
    try:
        for i in range(cfg.num_episodes):
            in_flight.append(pool.submit(_run_in_worker, i))
            if len(in_flight) >= 2 * cfg.num_workers:
                yield in_flight.popleft().result()
        while in_flight:
            yield in_flight.popleft().result()
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def wilson_interval(successes: int, trials: int) -> tuple[float, float]:
    """95 % Wilson score interval of a success rate (sound at 0 % and 100 %, unlike Wald)."""
    interval = binomtest(successes, trials).proportion_ci(confidence_level=0.95, method="wilson")
    return float(interval.low), float(interval.high)


def aggregate(episodes: list[EpisodeResult]) -> dict[str, Any]:
    successes = sum(e.success for e in episodes)
    return {
        "num_episodes": len(episodes),
        "successes": successes,
        "success_rate": successes / len(episodes),
        "success_rate_ci95": wilson_interval(successes, len(episodes)),
        "mean_final_progress": float(np.mean([e.final_progress for e in episodes])),
        "mean_max_progress": float(np.mean([e.max_progress for e in episodes])),
        "mean_length": float(np.mean([e.length for e in episodes])),
    }


def validate(cfg: SRPOEvalConfig) -> None:
    if cfg.output_dir is None:
        raise ValueError("--output_dir is required (the folder for eval_info.json and videos)")
    for name, low in (("num_episodes", 1), ("num_workers", 0), ("num_videos", 0), ("fps", 1)):
        if getattr(cfg, name) < low:
            raise ValueError(f"--{name} must be >= {low}, got {getattr(cfg, name)}")
    if cfg.episode_length is not None and cfg.episode_length < 1:
        raise ValueError(f"--episode_length must be >= 1 (or omitted), got {cfg.episode_length}")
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
    start = time.perf_counter()
    episodes: list[EpisodeResult] = []
    recording = open_recording(cfg, policy_cfg)
    progress = tqdm(total=cfg.num_episodes, unit="ep", desc="srpo-eval", dynamic_ncols=True)
    try:
        for episode, frames in run_episodes(cfg, policy_cfg, output_dir):
            episodes.append(episode)
            if recording is not None:
                labels = {
                    "success": episode.success,
                    "expert_mode": RECORDED_MODE,
                    "task_name": cfg.task,
                }
                recording.add_episode(frames, task=episode.task_description, labels=labels)
                if recording.num_episodes - recording.committed_episodes >= RECORD_COMMIT_EVERY:
                    recording.commit()
            progress.set_postfix(success=f"{np.mean([e.success for e in episodes]):.0%}")
            progress.update()
    finally:
        progress.close()
        if recording is not None:
            recording.commit(reopen=False)  # an interrupted run keeps every saved rollout
    wall = time.perf_counter() - start
    info = {
        "policy": {"path": str(policy_cfg.pretrained_path), "type": policy_cfg.type},
        "task": cfg.task,
        "config": json.loads(json.dumps(asdict(cfg), default=str)),
        "aggregated": {**aggregate(episodes), "eval_s": wall, "eval_ep_s": wall / len(episodes)},
        "per_episode": [asdict(e) for e in episodes],
    }
    write_json_atomically(output_dir / EVAL_INFO_FILENAME, info)
    return info
