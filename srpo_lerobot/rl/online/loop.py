"""srpo-online: online SRPO (or plain GRPO) post-training of a token policy in the sim.

    python -m srpo_lerobot.scripts.online --policy.path=CKPT/pretrained_model --task=put_apple \
        --encoder.type=world_model --encoder.path=WM --output_dir=OUT --seed=0
    python -m srpo_lerobot.scripts.online ... --resume=true       # same flags: continue after the last round
    python -m srpo_lerobot.scripts.online ... --reward=binary     # plain GRPO, same loop
    python -m srpo_lerobot.scripts.online ... --reward=sim_progress   # failures ranked by the sim (oracle)

Each round: (1) G rollouts from each of the round's initial states (the policy decides for all
of them in one batch, simulation workers step the envs), each with its own video; (2) rewards:
successes 1.0, failures alpha * sigmoid(z) from their distance to the batch's success clusters
(the progress model's encoder and clustering; binary for a task with no success that round);
(3) advantages standardised within each group, groups outside the success band skipped; (4)
--epochs passes of the clipped surrogate (asymmetric clip) + kl_coef * KL to the frozen starting
policy over the kept rollouts' executed action tokens, each rollout weighing alike
(--loss_mean); (5) a checkpoint and a log entry
(OUT/rounds/round_NNNN, the newest --keep_rounds of them kept; OUT/rounds/last; OUT/log.json).
Round r samples with the policy of round r - 1 and every seed derives from (--seed, round,
group, sample): a resumed run equals an uninterrupted one.
"""

import json
import logging
import os
import shutil
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from lerobot.configs import PreTrainedConfig, parser
from lerobot.utils.constants import ACTION, OBS_IMAGES, OBS_STATE
from tqdm import tqdm

from sim_xarm7.model import CAMERAS
from sim_xarm7.recording import resolve_tasks
from srpo_lerobot.eval.sim_pool import SimPool
from srpo_lerobot.rewards.srpo.clusters import ClusterConfig
from srpo_lerobot.rewards.srpo.encoders import EncoderConfig, make_encoder
from srpo_lerobot.rewards.srpo.encoders.world_model import WorldModelConfig
from srpo_lerobot.rewards.srpo.metrics import spearman
from srpo_lerobot.rewards.srpo.trajectory_rewards import (
    REWARDS,
    check_failure_scale,
    sim_progress_rewards,
    trajectory_rewards,
)
from srpo_lerobot.rl.online.grpo import (
    categorical_kl,
    check_loss_mean_flag,
    clipped_surrogate,
    group_advantages,
    groups_in_success_band,
    token_weights,
)
from srpo_lerobot.rl.online.rollouts import (
    OBS_KEYS,
    Rollout,
    RolloutPlan,
    collect_rollouts,
    load_policy,
    observation_batch,
)
from srpo_lerobot.utils.atomic_files import write_json_atomically

logger = logging.getLogger(__name__)

ROUNDS_DIR = "rounds"
LAST_LINK = "last"
POLICY_DIR = "pretrained_model"
TRAINING_STATE = "training_state.pt"
LOG_FILE = "log.json"
CONFIG_FILE = "online_config.json"
# Flags that may change between a run and its resumption (they do not change the results).
RESUMABLE_CHANGES = ("rounds", "num_workers", "num_threads", "resume", "keep_rounds")


@dataclass
class OnlineConfig:
    # A task name, comma-separated names, or `all`.
    task: str = "put_apple"
    # The starting policy: --policy.path=DIR (a `pretrained_model` folder written by srpo-train).
    policy: PreTrainedConfig | None = None
    output_dir: Path | None = None
    seed: int = 0
    rounds: int = 20
    # Rollouts per initial state (the GRPO group).
    group_size: int = 8
    # Initial states (groups) per task and round, drawn from a pool of `initial_states` per task.
    groups_per_round: int = 4
    initial_states: int = 8
    # Explicit env seeds for the pool (e.g. the demonstration's own layout); overrides the draw.
    env_seeds: list[int] | None = None
    # srpo: failures get alpha * sigmoid(z) from the success clusters; binary: plain GRPO;
    # sim_progress: SRPO's map on the sim's ground-truth progress (privileged; an upper bound).
    reward: str = "srpo"
    alpha: float = 0.8
    # sigma of z: `failures` (the paper: the batch's failures) or `batch` (every rollout's
    # distance, so failures that all fail alike are not spread over the sigmoid; see
    # trajectory_rewards).
    failure_scale: str = "failures"
    # The progress model's video encoder (world_model needs --encoder.path=CHECKPOINT).
    encoder: EncoderConfig = field(default_factory=WorldModelConfig)
    clusters: ClusterConfig = field(default_factory=ClusterConfig)
    # Skip groups whose success rate is outside [min_group_success, max_group_success] (the
    # reference code does; with binary rewards such groups have zero advantage anyway).
    filter_groups: bool = True
    min_group_success: float = 0.1
    max_group_success: float = 0.9
    # Sampling temperature of the rollouts; log-probs and KL use the same temperature.
    temperature: float = 1.6
    clip_low: float = 0.2
    clip_high: float = 0.28
    # Weight of KL(pi || pi_ref) to the frozen starting policy.
    kl_coef: float = 0.01
    # How the loss averages over the kept rollouts' action tokens: `rollout` (each rollout alike,
    # GRPO's per-sequence mean) or `token` (every executed token alike, DAPO), see
    # grpo.token_weights. Token means let the 200-step failures outweigh the short successes: on
    # put_apple GRPO reached 90 percent on 1 of 3 seeds with it, on 3 of 3 with `rollout` (README).
    loss_mean: str = "rollout"
    lr: float = 1e-4
    epochs: int = 1
    # Policy decisions (observation + action chunk) per gradient step.
    minibatch_size: int = 64
    grad_clip_norm: float = 1.0
    # Simulation processes (0 = simulate in this process).
    num_workers: int = 2
    # Episode step limit; None keeps each task's own limit.
    max_episode_steps: int | None = None
    # Camera whose video is embedded for the reward.
    video_camera: str = "front"
    # Camera size when the policy reads no camera (otherwise the policy's image size is used).
    image_size: int = 96
    # torch threads of the main process (more than the free cores slows everything down).
    num_threads: int = 1
    # Round checkpoints kept on disk, newest first (0 keeps all): each holds the policy and its
    # optimizer state (~50 MB for the one-shot token policy, 4 GB over 80 rounds).
    keep_rounds: int = 5
    resume: bool = False

    def __post_init__(self) -> None:
        policy_path = parser.get_path_arg("policy")
        if policy_path:
            cli_overrides = parser.get_cli_overrides("policy") or []
            self.policy = PreTrainedConfig.from_pretrained(policy_path, cli_overrides=cli_overrides)
            self.policy.pretrained_path = Path(policy_path)

    @classmethod
    def __get_path_fields__(cls) -> list[str]:
        return ["policy"]

    def validate(self) -> tuple[str, ...]:
        """Reject bad flags before anything runs; returns the tasks."""
        if self.policy is None or self.policy.pretrained_path is None:
            raise ValueError(
                "--policy.path=DIR is required (a srpo_tokens `pretrained_model` folder)"
            )
        if self.output_dir is None:
            raise ValueError(
                "--output_dir is required (checkpoints and the per-round log go there)"
            )
        if self.reward not in REWARDS:
            raise ValueError(f"--reward={self.reward!r} is not one of {REWARDS}")
        check_loss_mean_flag(self.loss_mean)
        check_failure_scale(self.failure_scale)
        if not 0 <= self.alpha <= 1:
            raise ValueError(f"--alpha={self.alpha} must be in [0, 1]")
        if self.group_size < 2:
            raise ValueError(f"--group_size={self.group_size}: a group needs >= 2 rollouts")
        if self.env_seeds is not None:
            self.initial_states = len(self.env_seeds)
        if not 1 <= self.groups_per_round <= self.initial_states:
            raise ValueError(
                f"need 1 <= --groups_per_round ({self.groups_per_round}) <= the initial states "
                f"per task ({self.initial_states}: --initial_states or len(--env_seeds))"
            )
        if self.temperature <= 0:
            raise ValueError(f"--temperature={self.temperature} must be > 0 (rollouts sample)")
        if self.rounds < 1 or self.epochs < 1 or self.minibatch_size < 1:
            raise ValueError("--rounds, --epochs and --minibatch_size must be >= 1")
        if self.num_workers < 0:
            raise ValueError(f"--num_workers={self.num_workers} must be >= 0")
        if self.keep_rounds < 0:
            raise ValueError(f"--keep_rounds={self.keep_rounds} must be >= 0 (0 keeps every round)")
        if not 0 <= self.min_group_success <= self.max_group_success <= 1:
            raise ValueError(
                "need 0 <= --min_group_success <= --max_group_success <= 1, got "
                f"{self.min_group_success} and {self.max_group_success}"
            )
        return resolve_tasks(self.task)

    def recipe(self) -> dict:
        """Everything that decides the results, to check a resumed run against."""
        out = {
            k: v
            for k, v in vars(self).items()
            if k not in ("policy", "encoder", "clusters", "output_dir")
        }
        out["policy_path"] = str(self.policy.pretrained_path)
        out["encoder"] = {"type": self.encoder.type, **asdict(self.encoder)}
        out["clusters"] = asdict(self.clusters)
        return out


def env_image_size(policy_config: PreTrainedConfig, default: int) -> int:
    """Refuse a policy whose inputs or actions do not fit the sim; returns the camera size."""
    action = policy_config.output_features.get(ACTION)
    env_action = (8,)
    if action is None or tuple(action.shape) != env_action:
        shape = None if action is None else tuple(action.shape)
        raise ValueError(
            f"The checkpoint's action space {shape} does not match the sim's {env_action} "
            "(7 joint targets + gripper); train the policy on a sim_xarm7 dataset."
        )
    state = policy_config.input_features.get(OBS_STATE)
    if state is not None and tuple(state.shape) != (8,):
        raise ValueError(
            f"The checkpoint's observation.state {tuple(state.shape)} does not match the sim's (8,)"
        )
    sizes = set()
    for key, feature in policy_config.image_features.items():
        camera = key.removeprefix(f"{OBS_IMAGES}.")
        if camera not in CAMERAS:
            raise ValueError(f"The checkpoint reads camera {key!r}; the sim has {CAMERAS}")
        _, height, width = feature.shape
        if height != width:
            raise ValueError(f"The sim renders square images; {key} is {height}x{width}")
        sizes.add(height)
    if len(sizes) > 1:
        raise ValueError(f"The sim renders one image size; the checkpoint's cameras use {sizes}")
    return sizes.pop() if sizes else default


def initial_state_pool(seed: int, task_index: int, size: int) -> list[int]:
    """The env seeds (initial layouts) a task's groups start from."""
    rng = np.random.default_rng([seed, task_index, 0x5EED])
    return [int(s) for s in rng.integers(0, 2**31 - 1, size=size)]


def plan_round(cfg: OnlineConfig, tasks: tuple[str, ...], round_index: int) -> list[RolloutPlan]:
    """Group g of the round = one initial state of one task; G rollouts each, own sampling seeds."""
    plans = []
    rng = np.random.default_rng([cfg.seed, round_index])
    for task_index, task in enumerate(tasks):
        pool = cfg.env_seeds or initial_state_pool(cfg.seed, task_index, cfg.initial_states)
        chosen = rng.choice(len(pool), size=cfg.groups_per_round, replace=False)
        for slot, state in enumerate(sorted(chosen)):
            group = task_index * cfg.groups_per_round + slot
            for sample in range(cfg.group_size):
                sample_seed = int(
                    np.random.default_rng([cfg.seed, round_index, group, sample]).integers(2**31)
                )
                plans.append(
                    RolloutPlan(
                        round=round_index,
                        group=group,
                        sample=sample,
                        task=task,
                        env_seed=pool[state],
                        sample_seed=sample_seed,
                    )
                )
    return plans


def score_rollouts(cfg: OnlineConfig, rollouts: list[Rollout], encoder) -> tuple[np.ndarray, dict]:
    """Rewards (N,) per rollout, one video embedding each; clusters and notes per task."""
    rewards = np.zeros(len(rollouts))
    clusters, notes = {}, []
    for task in sorted({r.plan.task for r in rollouts}):
        members = [i for i, r in enumerate(rollouts) if r.plan.task == task]
        success = np.array([rollouts[i].success for i in members])
        if cfg.reward == "sim_progress":
            max_progress = np.array([rollouts[i].max_progress for i in members])
            result = sim_progress_rewards(max_progress, success, cfg.alpha, cfg.failure_scale)
        else:
            if cfg.reward == "srpo":
                videos = [rollouts[i].video for i in members]
                embeddings = np.stack([encoder.clip_embedding(video) for video in videos])
            else:
                embeddings = np.zeros((len(members), 1))
            metric = encoder.metric if encoder else "l2"
            result = trajectory_rewards(
                embeddings, success, cfg.reward, cfg.alpha, metric, cfg.clusters, cfg.failure_scale
            )
        rewards[members] = result.rewards
        clusters[task] = result.n_clusters
        if result.note:
            notes.append(f"{task}: {result.note}")
            logger.warning("Round %d, %s: %s", rollouts[0].plan.round, task, result.note)
    return rewards, {"clusters": clusters, "notes": notes}


@dataclass
class DecisionBatch:
    """Every policy decision of the kept rollouts, flattened, with its rollout's advantage."""

    pixels: dict[str, np.ndarray]
    observations: dict[str, np.ndarray]
    tasks: list[str]
    tokens: torch.Tensor  # (M, chunk, dim)
    old_log_probs: torch.Tensor  # (M, chunk, dim)
    # (M, chunk, dim): weights of the tokens of executed actions (0 for the rest of the chunk)
    mask: torch.Tensor
    advantages: torch.Tensor  # (M, 1, 1)

    def __len__(self) -> int:
        return len(self.tokens)

    @classmethod
    def gather(
        cls, rollouts: list[Rollout], advantages: np.ndarray, loss_mean: str
    ) -> "DecisionBatch":
        tokens = torch.from_numpy(np.concatenate([r.tokens for r in rollouts]))
        chunk, action_dim = tokens.shape[1:]
        executed = torch.from_numpy(np.concatenate([r.executed for r in rollouts]))
        step_mask = torch.arange(chunk)[None, :] < executed[:, None]
        weights = token_weights([r.executed.sum() * action_dim for r in rollouts], loss_mean)

        def per_decision(values) -> np.ndarray:
            return np.concatenate(
                [
                    np.full(len(r.tokens), v, dtype=np.float32)
                    for r, v in zip(rollouts, values, strict=True)
                ]
            )

        return cls(
            pixels={c: np.concatenate([r.pixels[c] for r in rollouts]) for c in CAMERAS},
            observations={
                k: np.concatenate([r.observations[k] for r in rollouts]) for k in OBS_KEYS
            },
            tasks=[r.task_description for r in rollouts for _ in range(len(r.tokens))],
            tokens=tokens,
            old_log_probs=torch.from_numpy(np.concatenate([r.log_probs for r in rollouts])),
            mask=(step_mask[..., None] * torch.from_numpy(per_decision(weights))[:, None, None])
            .expand(tokens.shape)
            .contiguous(),
            advantages=torch.from_numpy(per_decision(advantages))[:, None, None],
        )

    def select(self, index: torch.Tensor) -> tuple[dict, dict[str, torch.Tensor]]:
        """Raw observation batch and the training tensors of the decisions `index`."""
        i = index.numpy()
        observation = observation_batch(
            {c: v[i] for c, v in self.pixels.items()},
            {k: v[i] for k, v in self.observations.items()},
            [self.tasks[j] for j in i],
        )
        tensors = {
            "tokens": self.tokens[index],
            "old_log_probs": self.old_log_probs[index],
            "mask": self.mask[index],
            "advantages": self.advantages[index],
        }
        return observation, tensors


def update_policy(
    cfg: OnlineConfig,
    policy,
    reference,
    preprocessor,
    optimizer: torch.optim.Optimizer,
    decisions: DecisionBatch,
    round_index: int,
) -> dict:
    """Clipped surrogate + kl_coef * KL(pi || pi_ref) over the decisions, minibatched."""
    generator = torch.Generator().manual_seed(
        int(np.random.default_rng([cfg.seed, round_index, 1]).integers(2**31))
    )
    stats = {"policy_loss": [], "kl": [], "clip_fraction": []}
    policy.train()
    for _ in range(cfg.epochs):
        order = torch.randperm(len(decisions), generator=generator)
        for start in range(0, len(order), cfg.minibatch_size):
            observation, t = decisions.select(order[start : start + cfg.minibatch_size])
            batch = preprocessor(observation)
            log_probs, log_dist = policy.token_log_probs(batch, t["tokens"], cfg.temperature)
            with torch.no_grad():
                reference_log_dist = reference.log_distribution(batch, cfg.temperature)
            surrogate, clip_fraction = clipped_surrogate(
                log_probs,
                t["old_log_probs"],
                t["advantages"],
                t["mask"],
                cfg.clip_low,
                cfg.clip_high,
            )
            kl = categorical_kl(log_dist, reference_log_dist, t["mask"])
            loss = surrogate + cfg.kl_coef * kl
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(policy.parameters(), cfg.grad_clip_norm)
            optimizer.step()
            stats["policy_loss"].append(surrogate.item())
            stats["kl"].append(kl.item())
            stats["clip_fraction"].append(clip_fraction.item())
    policy.eval()
    return {k: float(np.mean(v)) for k, v in stats.items()}


def save_round(
    out: Path,
    round_index: int,
    policy,
    preprocessor,
    postprocessor,
    optimizer,
    entry: dict,
    keep_rounds: int = 0,
) -> Path:
    """Write the round's checkpoint into a temp folder, rename it, repoint `last`, then delete
    all but the newest `keep_rounds` round checkpoints (0: none)."""
    rounds = out / ROUNDS_DIR
    final = rounds / f"round_{round_index:04d}"
    tmp = rounds / f".round_{round_index:04d}.tmp"
    shutil.rmtree(tmp, ignore_errors=True)
    (tmp / POLICY_DIR).mkdir(parents=True)
    policy.save_pretrained(tmp / POLICY_DIR)
    preprocessor.save_pretrained(tmp / POLICY_DIR)
    postprocessor.save_pretrained(tmp / POLICY_DIR)
    torch.save({"round": round_index, "optimizer": optimizer.state_dict()}, tmp / TRAINING_STATE)
    write_json_atomically(tmp / "round.json", entry)
    shutil.rmtree(final, ignore_errors=True)
    os.replace(tmp, final)
    link = rounds / f".{LAST_LINK}.tmp"
    link.unlink(missing_ok=True)
    link.symlink_to(final.name)
    os.replace(link, rounds / LAST_LINK)
    if keep_rounds:
        for old in sorted(rounds.glob("round_[0-9]*"))[:-keep_rounds]:
            shutil.rmtree(old)
    return final


def prepare_output(cfg: OnlineConfig) -> tuple[int, list[dict], Path | None]:
    """Fresh run: refuse an existing run. Resume: check the recipe, return where to go on."""
    out = Path(cfg.output_dir)
    stored = out / CONFIG_FILE
    if not cfg.resume:
        if stored.exists():
            raise FileExistsError(
                f"{out} already holds an srpo-online run; pass --resume=true to continue it or "
                "choose a new --output_dir"
            )
        out.mkdir(parents=True, exist_ok=True)
        write_json_atomically(stored, cfg.recipe())
        return 0, [], None
    if not stored.exists():
        raise FileNotFoundError(f"--resume=true but {stored} does not exist: nothing to resume")
    previous = json.loads(stored.read_text())
    current = json.loads(json.dumps(cfg.recipe()))
    changed = sorted(
        k
        for k in set(previous) | set(current)
        if k not in RESUMABLE_CHANGES and previous.get(k) != current.get(k)
    )
    if changed:
        raise ValueError(
            f"--resume=true with different settings than the stored run ({', '.join(changed)}); "
            f"use the same flags as the run in {out}, or a new --output_dir"
        )
    last = out / ROUNDS_DIR / LAST_LINK
    if not last.exists():
        return 0, [], None
    state = torch.load(last.resolve() / TRAINING_STATE, weights_only=False)
    log = json.loads((out / LOG_FILE).read_text())[: state["round"] + 1]
    return state["round"] + 1, log, last.resolve()


def round_entry(rollouts: list[Rollout], rewards: np.ndarray, kept: np.ndarray) -> dict:
    success = np.array([r.success for r in rollouts])
    tasks = sorted({r.plan.task for r in rollouts})
    groups = np.array([r.plan.group for r in rollouts])
    final_progress = np.array([r.final_progress for r in rollouts])
    max_progress = np.array([r.max_progress for r in rollouts])
    failed = ~success
    ranking = {
        "failure_reward_progress_spearman": spearman(rewards[failed], final_progress[failed]),
        "failure_reward_max_progress_spearman": spearman(rewards[failed], max_progress[failed]),
    }
    return {
        "success_rate": float(success.mean()),
        "success_rate_by_task": {
            t: float(np.mean([r.success for r in rollouts if r.plan.task == t])) for t in tasks
        },
        "reward_mean": float(rewards.mean()),
        "reward_std": float(rewards.std()),
        "failure_reward_mean": float(rewards[~success].mean()) if (~success).any() else None,
        "failure_reward_std": float(rewards[~success].std()) if (~success).any() else None,
        "rollouts": len(rollouts),
        "groups": len(np.unique(groups)),
        "groups_kept": len(np.unique(groups[kept])),
        "episode_length_mean": float(np.mean([r.length for r in rollouts])),
        "final_sim_progress_mean": float(final_progress.mean()),
        # Does the reward rank failures as the sim's ground-truth progress does, where they ended
        # and how far they got? Analysis only; null with < 2 failures or constant rewards (GRPO).
        **{k: None if np.isnan(v) else v for k, v in ranking.items()},
    }


def run_round(
    cfg: OnlineConfig,
    tasks,
    round_index: int,
    sim: SimPool,
    policy,
    reference,
    processors,
    optimizer,
    encoder,
) -> dict:
    """One round: rollouts, rewards, advantages, update; returns its log entry (no checkpoint)."""
    preprocessor, postprocessor = processors
    began = time.perf_counter()
    plans = plan_round(cfg, tasks, round_index)
    rollouts = collect_rollouts(
        plans, sim, policy, preprocessor, postprocessor, cfg.temperature, cfg.video_camera
    )
    rollout_s = time.perf_counter() - began

    began = time.perf_counter()
    rewards, found = score_rollouts(cfg, rollouts, encoder)
    success = np.array([r.success for r in rollouts])
    groups = np.array([r.plan.group for r in rollouts])
    advantages = group_advantages(rewards, groups)
    kept = np.ones(len(rollouts), dtype=bool)
    if cfg.filter_groups:
        kept = groups_in_success_band(success, groups, cfg.min_group_success, cfg.max_group_success)
    reward_s = time.perf_counter() - began

    began = time.perf_counter()
    if kept.any():
        decisions = DecisionBatch.gather(
            [r for r, k in zip(rollouts, kept, strict=True) if k], advantages[kept], cfg.loss_mean
        )
        update = update_policy(
            cfg, policy, reference, preprocessor, optimizer, decisions, round_index
        )
        update["decisions"] = len(decisions)
    else:
        update = {"policy_loss": None, "kl": None, "clip_fraction": None, "decisions": 0}
        found["notes"].append("no group inside the success band: no update")
    update_s = time.perf_counter() - began
    return {
        "round": round_index,
        **round_entry(rollouts, rewards, kept),
        **found,
        **update,
        "timings_s": {"rollout": rollout_s, "reward": reward_s, "update": update_s},
    }


def run_online(cfg: OnlineConfig) -> list[dict]:
    """Run (or resume) the rounds; returns the per-round log."""
    tasks = cfg.validate()
    image_size = env_image_size(cfg.policy, cfg.image_size)
    out = Path(cfg.output_dir)
    start_round, log, resume_from = prepare_output(cfg)
    # Workers are forked first, before this process renders or runs torch.
    sim = SimPool(cfg.num_workers, image_size, cfg.max_episode_steps, cfg.video_camera)
    try:
        torch.set_num_threads(cfg.num_threads)
        start_path = Path(cfg.policy.pretrained_path)
        reference, preprocessor, postprocessor = load_policy(start_path)
        if not hasattr(reference, "token_log_probs"):
            raise ValueError(
                "srpo-online needs a policy with exact token log-probabilities (srpo_tokens); "
                f"{start_path} is a {reference.config.type!r} policy"
            )
        reference.requires_grad_(False)
        encoder = make_encoder(cfg.encoder, seed=cfg.seed) if cfg.reward == "srpo" else None
        policy, _, _ = load_policy(resume_from / POLICY_DIR if resume_from else start_path)
        optimizer = torch.optim.AdamW(policy.parameters(), lr=cfg.lr, weight_decay=0.0)
        if resume_from:
            state = torch.load(resume_from / TRAINING_STATE, weights_only=False)
            optimizer.load_state_dict(state["optimizer"])
            logger.info("Resuming %s after round %d", out, start_round - 1)
        bar = tqdm(
            range(start_round, cfg.rounds),
            desc=f"srpo-online ({cfg.reward})",
            unit="round",
            initial=start_round,
            total=cfg.rounds,
        )
        for round_index in bar:
            entry = run_round(
                cfg,
                tasks,
                round_index,
                sim,
                policy,
                reference,
                (preprocessor, postprocessor),
                optimizer,
                encoder,
            )
            began = time.perf_counter()
            save_round(
                out,
                round_index,
                policy,
                preprocessor,
                postprocessor,
                optimizer,
                entry,
                cfg.keep_rounds,
            )
            entry["timings_s"]["checkpoint"] = time.perf_counter() - began
            log.append(entry)
            write_json_atomically(out / LOG_FILE, log)
            bar.set_postfix(success=f"{entry['success_rate']:.2f}", kept=entry["groups_kept"])
    finally:
        sim.close()
    return log
