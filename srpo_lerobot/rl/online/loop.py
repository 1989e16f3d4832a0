"""The library behind srpo-online (usage and flags: `srpo_lerobot/scripts/online.py`): online SRPO
rounds: rollouts, trajectory rewards, group advantages, the GRPO update, a checkpoint per round."""

import logging
import time
from pathlib import Path

import numpy as np
import torch
from lerobot.configs import PreTrainedConfig
from lerobot.utils.constants import ACTION, OBS_IMAGES, OBS_STATE
from tqdm import tqdm

from sim_xarm7.model import CAMERAS
from srpo_lerobot.eval.sim_pool import SimPool
from srpo_lerobot.rewards.srpo.encoders import make_encoder
from srpo_lerobot.rewards.srpo.metrics import spearman
from srpo_lerobot.rewards.srpo.trajectory_rewards import (
    sim_progress_rewards,
    trajectory_rewards,
)
from srpo_lerobot.rl.online.configuration import OnlineConfig
from srpo_lerobot.rl.online.groups import groups_to_update
from srpo_lerobot.rl.online.grpo import group_advantages
from srpo_lerobot.rl.online.heldout import (
    evaluate_heldout,
    heldout_pools,
    initial_state_pool,
    is_evaluated,
    training_pool,
)
from srpo_lerobot.rl.online.references import reference_embeddings
from srpo_lerobot.rl.online.rollouts import (
    Rollout,
    RolloutPlan,
    collect_rollouts,
    load_policy,
)
from srpo_lerobot.rl.online.run_files import (
    CONFIG_FILE,
    LOG_FILE,
    POLICY_DIR,
    TRAINING_STATE,
    prepare_output,
    save_round,
)
from srpo_lerobot.rl.online.update import DecisionBatch, update_policy
from srpo_lerobot.utils.atomic_files import write_json_atomically

logger = logging.getLogger(__name__)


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


__all__ = [
    "CONFIG_FILE",
    "LOG_FILE",
    "initial_state_pool",
    "plan_round",
    "run_online",
    "score_rollouts",
]


def plan_round(cfg: OnlineConfig, tasks: tuple[str, ...], round_index: int) -> list[RolloutPlan]:
    """Group g of the round = one initial state of one task; G rollouts each, own sampling seeds."""
    plans = []
    rng = np.random.default_rng([cfg.seed, round_index])
    for task_index, task in enumerate(tasks):
        pool = training_pool(cfg, task_index)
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


def score_rollouts(
    cfg: OnlineConfig, rollouts: list[Rollout], encoder, references: dict | None = None
) -> tuple[np.ndarray, dict]:
    """Rewards (N,) per rollout, one video embedding each; clusters, notes and graded tasks.

    Each task's failures are graded against the success clusters of all its rollouts in the
    round (every group of the batch), or of `references[task]` (fixed external references).
    """
    rewards = np.zeros(len(rollouts))
    clusters, notes, graded = {}, [], []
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
                embeddings,
                success,
                cfg.reward,
                cfg.alpha,
                metric,
                cfg.clusters,
                cfg.failure_scale,
                references=references[task] if references else None,
            )
        rewards[members] = result.rewards
        clusters[task] = result.n_clusters
        if result.graded:
            graded.append(task)
        if result.note:
            notes.append(f"{task}: {result.note}")
            logger.warning("Round %d, %s: %s", rollouts[0].plan.round, task, result.note)
    return rewards, {"clusters": clusters, "notes": notes, "graded_tasks": graded}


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
        # kept groups without a success: graded failures only (the batch setting's extra signal)
        "groups_kept_without_success": int(
            sum(not success[groups == g].any() for g in np.unique(groups[kept]))
        ),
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
    references: dict | None = None,
    heldout: dict | None = None,
) -> dict:
    """One round: the held-out measurement when due, rollouts, rewards, advantages, update;
    returns its log entry (no checkpoint)."""
    preprocessor, postprocessor = processors
    measured = {}
    if heldout and is_evaluated(cfg, round_index):
        measured = evaluate_heldout(
            cfg, heldout, round_index, sim, policy, preprocessor, postprocessor
        )
    began = time.perf_counter()
    plans = plan_round(cfg, tasks, round_index)
    rollouts = collect_rollouts(
        plans, sim, policy, preprocessor, postprocessor, cfg.temperature, cfg.video_camera
    )
    rollout_s = time.perf_counter() - began

    began = time.perf_counter()
    rewards, found = score_rollouts(cfg, rollouts, encoder, references)
    success = np.array([r.success for r in rollouts])
    groups = np.array([r.plan.group for r in rollouts])
    advantages = group_advantages(rewards, groups)
    kept = np.ones(len(rollouts), dtype=bool)
    if cfg.filter_groups:
        graded = np.array([r.plan.task in found["graded_tasks"] for r in rollouts])
        kept = groups_to_update(
            success,
            groups,
            graded,
            cfg.keep_failed_groups,
            cfg.min_group_success,
            cfg.max_group_success,
        )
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
        found["notes"].append("no group kept (success band, --keep_failed_groups): no update")
    update_s = time.perf_counter() - began
    timings = {"rollout": rollout_s, "reward": reward_s, "update": update_s}
    if measured:
        timings["heldout"] = measured.pop("heldout_s")
    return {
        "round": round_index,
        **measured,
        **round_entry(rollouts, rewards, kept),
        **found,
        **update,
        "timings_s": timings,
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
        references = None
        if cfg.reference_root is not None:
            references = reference_embeddings(
                cfg.reference_root, tasks, encoder, cfg.video_camera, image_size
            )
        heldout = heldout_pools(cfg, tasks) if cfg.eval_every else None
        policy, _, _ = load_policy(resume_from / POLICY_DIR if resume_from else start_path)
        # how greedy (held-out) rollouts decode is the run's setting (--policy.greedy_decoding),
        # not only the saved checkpoint's; the round checkpoints keep it
        policy.config.greedy_decoding = cfg.recipe()["greedy_decoding"]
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
                references,
                heldout,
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
