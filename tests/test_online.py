"""srpo-online: rollouts with their own videos, the policy update, checkpoints and resume."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from lerobot.configs import FeatureType, PolicyFeature, PreTrainedConfig
from safetensors.torch import load_file
from test_srpo_tokens import one_torch_thread, save_tiny_checkpoint, tiny_config  # noqa: F401

from srpo_lerobot.eval.sim_pool import SimPool
from srpo_lerobot.rewards.srpo.encoders import make_encoder
from srpo_lerobot.rewards.srpo.encoders.random_cnn import RandomCNNConfig
from srpo_lerobot.rewards.srpo.trajectory_rewards import trajectory_rewards
from srpo_lerobot.rl.online.configuration import OnlineConfig
from srpo_lerobot.rl.online.loop import env_image_size, run_online, score_rollouts
from srpo_lerobot.rl.online.rollouts import RolloutPlan, collect_rollouts, load_policy
from srpo_lerobot.rl.online.update import DecisionBatch, update_policy


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory) -> Path:
    return save_tiny_checkpoint(tmp_path_factory.mktemp("srpo_tokens") / "pretrained_model")


def online_config(checkpoint: Path, output_dir: Path, **overrides) -> OnlineConfig:
    policy = PreTrainedConfig.from_pretrained(checkpoint)
    policy.pretrained_path = checkpoint
    defaults = dict(
        policy=policy,
        output_dir=output_dir,
        seed=3,
        rounds=2,
        group_size=2,
        groups_per_round=1,
        initial_states=2,
        max_episode_steps=6,
        encoder=RandomCNNConfig(width=4, latent_dim=8),
        num_workers=0,
    )
    return OnlineConfig(**{**defaults, **overrides})


def group_plans(n: int) -> list[RolloutPlan]:
    return [RolloutPlan(0, 0, k, "put_apple", env_seed=7, sample_seed=100 + k) for k in range(n)]


def run_plans(checkpoint: Path, plans, num_workers: int = 0, steps: int = 6):
    policy, pre, post = load_policy(checkpoint)
    sim = SimPool(num_workers, image_size=32, max_episode_steps=steps)
    try:
        return policy, pre, collect_rollouts(plans, sim, policy, pre, post, temperature=1.6)
    finally:
        sim.close()


def without_timings(log: list[dict]) -> list[dict]:
    return [{k: v for k, v in entry.items() if k != "timings_s"} for entry in log]


def test_each_rollout_keeps_its_own_video_and_gets_its_own_reward(checkpoint):
    _, _, rollouts = run_plans(checkpoint, group_plans(3))
    for r in rollouts:
        assert r.video.shape == (r.length + 1, 32, 32, 3)
        assert r.executed.sum() == r.length == 6
        assert r.tokens.shape == (len(r.executed), 4, 8)
        assert 0.0 <= r.final_progress <= r.max_progress <= 1.0
    # same initial state, different sampling seeds: different behaviour, different videos
    assert np.array_equal(rollouts[0].video[0], rollouts[1].video[0])
    assert not np.array_equal(rollouts[0].video, rollouts[1].video)
    encoder = make_encoder(RandomCNNConfig(width=4, latent_dim=8), seed=0)
    embeddings = np.stack([encoder.clip_embedding(r.video) for r in rollouts])
    # label the first as the group's success (the tiny policy never succeeds in 6 steps)
    rewards = trajectory_rewards(embeddings, np.array([True, False, False]), "srpo").rewards
    assert rewards[0] == 1.0 and rewards[1] != rewards[2]


def test_rollouts_do_not_depend_on_the_number_of_workers(checkpoint):
    _, _, local = run_plans(checkpoint, group_plans(2), num_workers=0)
    _, _, forked = run_plans(checkpoint, group_plans(2), num_workers=2)
    for a, b in zip(local, forked, strict=True):
        assert np.array_equal(a.tokens, b.tokens) and np.array_equal(a.video, b.video)


def test_rollout_loss_mean_gives_each_rollout_the_same_total_weight(checkpoint):
    _, _, rollouts = run_plans(checkpoint, group_plans(2))
    rollouts[1] = replace(
        rollouts[1], executed=np.minimum(rollouts[1].executed, 1)
    )  # a shorter second rollout: 1 action executed per decision
    first = len(rollouts[0].tokens)
    by_token = DecisionBatch.gather(rollouts, np.array([1.0, -1.0]), loss_mean="token")
    by_rollout = DecisionBatch.gather(rollouts, np.array([1.0, -1.0]), loss_mean="rollout")
    assert by_token.mask[:first].sum() > by_token.mask[first:].sum()
    torch.testing.assert_close(by_rollout.mask[:first].sum(), torch.tensor(1.0))
    torch.testing.assert_close(by_rollout.mask[first:].sum(), torch.tensor(1.0))
    # the same tokens count (executed actions only), only their weights differ
    torch.testing.assert_close(by_token.mask > 0, by_rollout.mask > 0)


def test_update_moves_log_probs_along_the_advantages(checkpoint, tmp_path):
    policy, pre, rollouts = run_plans(checkpoint, group_plans(2))
    reference, _, _ = load_policy(checkpoint)
    cfg = online_config(checkpoint, tmp_path, lr=1e-3, epochs=5, kl_coef=0.0)
    decisions = DecisionBatch.gather(rollouts, np.array([1.0, -1.0]), cfg.loss_mean)

    def chunk_log_prob(rollout_index: int) -> float:
        rows = torch.arange(len(decisions))
        first = len(rollouts[0].tokens)
        rows = rows[:first] if rollout_index == 0 else rows[first:]
        observation, t = decisions.select(rows)
        with torch.no_grad():
            log_probs, _ = policy.token_log_probs(pre(observation), t["tokens"], cfg.temperature)
        return float((log_probs * t["mask"]).sum())

    before = chunk_log_prob(0), chunk_log_prob(1)
    optimizer = torch.optim.AdamW(policy.parameters(), lr=cfg.lr, weight_decay=0.0)
    stats = update_policy(cfg, policy, reference, pre, optimizer, decisions, round_index=0)
    after = chunk_log_prob(0), chunk_log_prob(1)
    assert after[0] > before[0] and after[1] < before[1]
    assert stats["kl"] > 0 and 0 <= stats["clip_fraction"] <= 1


def test_tiny_run_checkpoints_every_round_and_resume_matches(checkpoint, tmp_path):
    straight = run_online(online_config(checkpoint, tmp_path / "straight", num_workers=2))
    assert [e["round"] for e in straight] == [0, 1]
    entry = straight[0]
    for key in ("success_rate", "reward_mean", "reward_std", "clusters", "kl", "clip_fraction"):
        assert key in entry
    assert set(entry["timings_s"]) == {"rollout", "reward", "update", "checkpoint"}
    # no success in the batch: logged, rewards binary, every group outside the success band
    assert any("no success" in note for note in entry["notes"])
    assert entry["groups_kept"] == 0 and entry["decisions"] == 0
    rounds = tmp_path / "straight" / "rounds"
    assert (rounds / "last").resolve().name == "round_0001"
    assert (rounds / "round_0000" / "pretrained_model" / "model.safetensors").is_file()

    resumed_dir = tmp_path / "resumed"
    run_online(online_config(checkpoint, resumed_dir, rounds=1))
    # --keep_rounds may change on resume (it changes no result): only the newest round stays
    resumed = run_online(
        online_config(checkpoint, resumed_dir, rounds=2, resume=True, keep_rounds=1)
    )
    assert without_timings(resumed) == without_timings(straight)
    assert sorted(p.name for p in (resumed_dir / "rounds").iterdir()) == ["last", "round_0001"]
    assert json.loads((resumed_dir / "log.json").read_text())[1]["round"] == 1
    a = load_file(rounds / "last" / "pretrained_model" / "model.safetensors")
    b = load_file(resumed_dir / "rounds" / "last" / "pretrained_model" / "model.safetensors")
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_unfiltered_groups_update_and_grpo_uses_binary_rewards(checkpoint, tmp_path):
    log = run_online(
        online_config(checkpoint, tmp_path / "grpo", rounds=1, reward="binary", filter_groups=False)
    )
    assert log[0]["groups_kept"] == 1 and log[0]["decisions"] > 0
    assert log[0]["clusters"] == {"put_apple": 0} and log[0]["reward_mean"] == 0.0
    # binary rewards cannot rank failures: no correlation with the sim's progress is reported
    assert log[0]["failure_reward_progress_spearman"] is None
    assert log[0]["failure_reward_max_progress_spearman"] is None


def test_sim_progress_reward_needs_no_encoder_and_ranks_failures_by_the_sim(checkpoint, tmp_path):
    _, _, rollouts = run_plans(checkpoint, group_plans(4))
    # one success, failures that got different distances (the sim's own figures, reassigned)
    graded = [
        replace(r, success=k == 0, max_progress=p)
        for k, (r, p) in enumerate(zip(rollouts, [1.0, 0.2, 0.7, 0.4], strict=True))
    ]
    cfg = online_config(checkpoint, tmp_path / "oracle", reward="sim_progress")
    rewards, found = score_rollouts(cfg, graded, encoder=None)
    assert rewards[0] == 1.0 and rewards[2] > rewards[3] > rewards[1] > 0
    assert found == {"clusters": {"put_apple": 0}, "notes": [], "graded_tasks": ["put_apple"]}


def test_bad_input_is_refused_with_a_clear_error(checkpoint, tmp_path):
    wrong = tiny_config()
    wrong.output_features = {"action": PolicyFeature(type=FeatureType.ACTION, shape=(7,))}
    with pytest.raises(ValueError, match=r"action space \(7,\) does not match the sim's \(8,\)"):
        env_image_size(wrong, 96)
    cfg = online_config(checkpoint, tmp_path / "run", rounds=1)
    run_online(cfg)
    with pytest.raises(FileExistsError, match="--resume=true"):
        run_online(cfg)
    with pytest.raises(ValueError, match="group_size"):
        run_online(replace(cfg, resume=True, rounds=2, group_size=3))
    with pytest.raises(ValueError, match="reward"):
        online_config(checkpoint, tmp_path / "x", reward="dense").validate()
    with pytest.raises(ValueError, match=r"'successes' \(--failure_scale\)"):
        online_config(checkpoint, tmp_path / "x", failure_scale="successes").validate()
    with pytest.raises(ValueError, match=r"--loss_mean='sequence' is not one of"):
        online_config(checkpoint, tmp_path / "x", loss_mean="sequence").validate()


def test_greedy_rollouts_execute_the_policys_greedy_decoding(checkpoint, tmp_path):
    """Temperature 0 (the held-out rollouts): argmax tokens are recorded either way; a policy
    saved with greedy_decoding="mean" executes the expected actions instead of the bins'."""
    mean_checkpoint = save_tiny_checkpoint(tmp_path / "mean", greedy_decoding="mean")
    runs = {}
    for name, folder in (("argmax", checkpoint), ("mean", mean_checkpoint)):
        policy, pre, post = load_policy(folder)
        sim = SimPool(0, image_size=32, max_episode_steps=6)
        try:
            runs[name] = collect_rollouts(group_plans(1), sim, policy, pre, post, temperature=0.0)
        finally:
            sim.close()
    argmax, mean = runs["argmax"][0], runs["mean"][0]
    assert np.array_equal(argmax.tokens[0], mean.tokens[0])  # same weights, same first state
    assert np.array_equal(argmax.video[0], mean.video[0])
    assert not np.array_equal(argmax.video, mean.video)  # different actions executed
