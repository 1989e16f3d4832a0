"""Online SRPO math: trajectory rewards from the shared clustering, group advantages, group
filter, asymmetric clipped surrogate and exact KL."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from srpo_lerobot.rewards.srpo.clusters import ClusterConfig, fit_success_clusters
from srpo_lerobot.rewards.srpo.progress import FailureScale, distances, failure_progress
from srpo_lerobot.rewards.srpo.trajectory_rewards import sim_progress_rewards, trajectory_rewards
from srpo_lerobot.rl.online.grpo import (
    categorical_kl,
    clipped_surrogate,
    group_advantages,
    groups_in_success_band,
    token_weights,
)


def one_group(seed: int = 0):
    """Two success strategies, a near-miss failure and a far-off failure, in 4-D."""
    rng = np.random.default_rng(seed)
    successes = np.concatenate([rng.normal(0, 0.05, (3, 4)), rng.normal(5, 0.05, (3, 4))])
    near, far = np.full((1, 4), 0.5), np.full((1, 4), 20.0)
    embeddings = np.concatenate([successes, near, far])
    success = np.array([True] * 6 + [False, False])
    return embeddings, success


def test_two_different_failures_in_one_group_get_different_rewards():
    embeddings, success = one_group()
    result = trajectory_rewards(embeddings, success, "srpo", alpha=0.8)
    r = result.rewards
    assert np.all(r[success] == 1.0)
    assert r[6] > r[7] and 0 < r[7] < r[6] < 0.8
    assert result.n_clusters == 2 and result.note == ""


def test_srpo_rewards_are_the_progress_models_alpha_sigmoid():
    embeddings, success = one_group(1)
    r = trajectory_rewards(embeddings, success, "srpo", alpha=0.5).rewards
    centres = fit_success_clusters(embeddings[success], "l2", ClusterConfig()).centres
    d = distances(embeddings[~success], centres, "l2")
    np.testing.assert_allclose(r[~success], failure_progress(d, FailureScale.fit(d), 0.5))


def test_batch_failure_scale_keeps_alike_failures_together_and_their_order():
    """Failures that all fail alike (tiny differences next to the success gap): the paper's sigma
    stretches them over the sigmoid; the batch sigma leaves them near alpha / 2, same order."""
    rng = np.random.default_rng(2)
    successes = rng.normal(0, 0.05, (4, 4))
    failures = 10.0 + rng.normal(0, 0.05, (6, 4))
    embeddings = np.concatenate([successes, failures])
    success = np.array([True] * 4 + [False] * 6)
    paper = trajectory_rewards(embeddings, success, "srpo").rewards[~success]
    batch = trajectory_rewards(embeddings, success, "srpo", failure_scale="batch").rewards
    assert np.all(batch[success] == 1.0)
    batch = batch[~success]
    np.testing.assert_array_equal(np.argsort(paper), np.argsort(batch))
    assert paper.std() > 0.15 and batch.std() < 0.02
    np.testing.assert_allclose(batch.mean(), 0.4, atol=0.01)
    # Failures that do differ on that scale keep most of their spread.
    embeddings, success = one_group()
    spread = trajectory_rewards(embeddings, success, "srpo", failure_scale="batch").rewards
    assert spread[6] - spread[7] > 0.3
    with pytest.raises(ValueError, match="Unknown failure_scale"):
        trajectory_rewards(embeddings, success, "srpo", failure_scale="successes")


def test_binary_reward_and_no_success_stay_zero_one():
    embeddings, success = one_group()
    np.testing.assert_array_equal(
        trajectory_rewards(embeddings, success, "binary").rewards, success.astype(float)
    )
    none = trajectory_rewards(embeddings, np.zeros(8, bool), "srpo")
    np.testing.assert_array_equal(none.rewards, np.zeros(8))
    assert "no success" in none.note
    with pytest.raises(ValueError, match="one embedding per rollout"):
        trajectory_rewards(embeddings[:3], success, "srpo")
    with pytest.raises(ValueError, match="Unknown reward"):
        trajectory_rewards(embeddings, success, "dense")


def test_sim_progress_rewards_rank_failures_by_the_sims_progress_on_srpos_scale():
    """The privileged ablation: the failure that got farthest scores highest, with the same
    alpha * sigmoid(z) standardisation as SRPO's distances; successes 1; no success: binary."""
    max_progress = np.array([1.0, 0.60, 0.62, 0.80, 1.0, 0.70])
    success = np.array([True, False, False, False, True, False])
    r = sim_progress_rewards(max_progress, success, alpha=0.8).rewards
    assert np.all(r[success] == 1.0)
    np.testing.assert_array_equal(np.argsort(r[~success]), np.argsort(max_progress[~success]))
    shortfall = -max_progress[~success]
    np.testing.assert_allclose(
        r[~success], failure_progress(shortfall, FailureScale.fit(shortfall))
    )
    none = sim_progress_rewards(max_progress, np.zeros(6, bool))
    np.testing.assert_array_equal(none.rewards, np.zeros(6))
    assert "no success" in none.note
    with pytest.raises(ValueError, match="one progress per rollout"):
        sim_progress_rewards(max_progress[:3], success)


def test_group_advantages_are_standardised_within_each_group():
    rewards = np.array([1.0, 0.0, 0.0, 0.0, 1.0, 0.4, 0.2, 1.0])
    groups = np.array([0, 0, 0, 0, 1, 1, 1, 1])
    adv = group_advantages(rewards, groups)
    for g in (0, 1):
        a = adv[groups == g]
        assert abs(a.mean()) < 1e-9 and abs(a.std(ddof=1) - 1) < 1e-4
    # shaping changes the advantage of failures only through their reward order
    assert adv[5] > adv[6]
    assert np.all(group_advantages(np.ones(4), np.zeros(4)) == 0)


def test_group_filter_keeps_groups_inside_the_success_band():
    success = np.array([1, 1, 1, 1, 0, 0, 0, 0, 1, 0, 0, 0, 1, 1, 1, 0], dtype=bool)
    groups = np.repeat([0, 1, 2, 3], 4)
    keep = groups_in_success_band(success, groups, 0.1, 0.9)
    np.testing.assert_array_equal(keep, np.repeat([False, False, True, True], 4))
    assert groups_in_success_band(success, groups, 0.0, 1.0).all()
    with pytest.raises(ValueError, match="success band"):
        groups_in_success_band(success, groups, 0.9, 0.1)


def test_clipped_surrogate_clips_asymmetrically():
    old = torch.zeros(4)
    # ratios 0.5, 0.9, 1.2, 1.5; positive advantage: only ratios above 1.28 are clipped
    new = torch.log(torch.tensor([0.5, 0.9, 1.2, 1.5]))
    mask = torch.ones(4, dtype=torch.bool)
    loss, clip_fraction = clipped_surrogate(new, old, torch.ones(4), mask, 0.2, 0.28)
    expected = -torch.tensor([0.5, 0.9, 1.2, 1.28]).mean()
    torch.testing.assert_close(loss, expected)
    assert clip_fraction.item() == pytest.approx(0.25)
    # negative advantage: ratios below 0.8 are clipped
    loss, clip_fraction = clipped_surrogate(new, old, -torch.ones(4), mask, 0.2, 0.28)
    torch.testing.assert_close(loss, torch.tensor([0.8, 0.9, 1.2, 1.5]).mean())
    assert clip_fraction.item() == pytest.approx(0.25)
    # masked tokens do not count; gradient flows only through unclipped tokens
    new = new.clone().requires_grad_(True)
    loss, _ = clipped_surrogate(new, old, torch.ones(4), torch.tensor([1, 1, 1, 0]).bool())
    loss.backward()
    assert new.grad[3] == 0 and new.grad[0] != 0


def test_rollout_loss_mean_weighs_a_long_failure_like_a_short_success():
    """One 1-token success (A = +1) and one 4-token failure (A = -1) at ratio 1: the token mean is
    dominated by the failure; the rollout mean weighs the two alike and cancels to 0."""
    lengths = np.array([1, 4])
    advantages = torch.tensor([1.0, -1.0, -1.0, -1.0, -1.0])
    zeros = torch.zeros(5)

    def loss(loss_mean: str) -> float:
        w = torch.from_numpy(np.repeat(token_weights(lengths, loss_mean), lengths))
        return clipped_surrogate(zeros, zeros, advantages, w)[0].item()

    assert loss("token") == pytest.approx(0.6)  # -(1 - 4) / 5
    assert loss("rollout") == pytest.approx(0.0)
    np.testing.assert_allclose(token_weights(lengths, "rollout"), [1.0, 0.25])
    with pytest.raises(ValueError, match="Unknown loss mean"):
        token_weights(lengths, "sequence")
    with pytest.raises(ValueError, match="at least one executed token"):
        token_weights(np.array([3, 0]), "rollout")


def test_categorical_kl_is_exact_and_zero_for_identical_policies():
    p = torch.log_softmax(torch.tensor([[2.0, 0.0, -1.0]]), -1)
    q = torch.log_softmax(torch.tensor([[0.0, 0.0, 0.0]]), -1)
    mask = torch.ones(1, dtype=torch.bool)
    expected = (p.exp() * (p - q)).sum()
    torch.testing.assert_close(categorical_kl(p, q, mask), expected)
    assert categorical_kl(p, p, mask).item() == 0.0
    assert categorical_kl(p, q, mask).item() > 0


def test_benchmark_counts_rounds_to_a_success_rate():
    from srpo_lerobot.benchmarks.online import rounds_to

    assert rounds_to([0.2, 0.5, 0.85, 0.95], 0.8) == 2
    assert rounds_to([0.2, 0.5, 0.85, 0.95], 0.9) == 3
    assert rounds_to([0.9], 0.9) == 0
    assert rounds_to([0.2, 0.5], 0.8) is None
    # over a window, one lucky round is not enough: the trailing mean must reach the threshold
    assert rounds_to([0.5, 1.0, 0.5, 0.9, 0.9, 0.9], 0.9, window=3) == 5
    assert rounds_to([0.9, 0.9], 0.9, window=3) is None


def test_benchmark_summary_and_plot_from_a_round_log(tmp_path):
    from srpo_lerobot.benchmarks.online import THRESHOLDS, summarise, summarise_seeds
    from srpo_lerobot.viz.plots import plot_success_by_round

    timings = {"rollout": 2.0, "reward": 0.5, "update": 1.0, "checkpoint": 0.5}
    log = [
        {
            "success_rate": s,
            "timings_s": timings,
            "clusters": {},
            "reward_std": 0.1,
            "groups_kept": 1,
        }
        for s in (0.5, 0.9, 0.5, 0.9, 0.9)
    ]
    summary = summarise(log, window=2)
    assert summary["success_trailing_mean"] == [0.5, 0.7, 0.7, 0.7, 0.9]
    assert summary["rounds_to_90"] == 4 and summary["rounds_to_80"] == 4
    assert summary["wall_time_s"] == 20.0
    # Two online seeds: the methods are ranked on the mean success per round over the seeds.
    late_success = (0.5, 0.5, 0.7, 0.9, 1.0)
    late = [dict(e, success_rate=s) for e, s in zip(log, late_success, strict=True)]
    both = summarise_seeds({0: log, 3: late}, window=2)
    assert both["success_by_round"] == [0.5, 0.7, 0.6, 0.9, 0.95]
    assert both["rounds_to_90"] == 4 and both["rounds_to_80"] == 4
    assert both["rounds_to_90_by_seed"] == [4, 4] and both["rounds_to_80_by_seed"] == [4, 3]
    assert both["seeds"] == [0, 3] and both["wall_time_s"] == 40.0
    assert both["runs"]["3"]["success_by_round"] == [0.5, 0.5, 0.7, 0.9, 1.0]
    path = plot_success_by_round(
        {"put_apple": {"srpo": summary, "grpo": both}}, tmp_path / "o.png", THRESHOLDS
    )
    assert path.read_bytes()[:4] == b"\x89PNG"


@pytest.mark.parametrize(
    "flag, message",
    [
        ("--online_seeds=[0,0]", "distinct seeds"),
        ("--methods=[ppo]", "unknown"),
        ("--loss_mean=sequence", "--loss_mean='sequence' is not one of"),
    ],
)
def test_benchmark_refuses_bad_methods_and_seeds_before_running(
    monkeypatch, tmp_path, flag, message
):
    from srpo_lerobot.benchmarks import online as bench_online

    monkeypatch.setattr("sys.argv", ["bench_online", flag, f"--work_dir={tmp_path}"])
    with pytest.raises(ValueError, match=message):
        bench_online.main()
    assert not any(tmp_path.iterdir())  # nothing recorded or trained


def test_benchmark_reuses_an_online_run_only_with_the_same_settings(monkeypatch, tmp_path):
    """srpo-bench online's runs follow the project's reuse rule: a finished run with every
    result-deciding setting equal is reused, another temperature starts over, an interrupted run
    with the same settings resumes."""
    from types import SimpleNamespace

    from srpo_lerobot.benchmarks import online as bench_online
    from srpo_lerobot.utils.stages import StageRunner

    calls = []

    def fake_run_online(online):
        calls.append((online.temperature, online.resume))
        out = Path(online.output_dir)
        out.mkdir(parents=True, exist_ok=True)
        (out / bench_online.CONFIG_FILE).write_text("{}")
        if online.temperature == 0.9 and not online.resume:
            raise KeyboardInterrupt  # interrupted before its log was complete
        (out / bench_online.LOG_FILE).write_text(json.dumps([{"round": 0}]))

    policy = SimpleNamespace(pretrained_path=tmp_path / "policy")
    monkeypatch.setattr(bench_online, "run_online", fake_run_online)
    monkeypatch.setattr(bench_online.PreTrainedConfig, "from_pretrained", lambda path: policy)
    monkeypatch.setattr(bench_online.OnlineConfig, "__post_init__", lambda self: None)

    def run(temperature: float) -> None:
        runner = StageRunner(tmp_path / "put_apple" / ".stages")
        runner.keys["one_shot"] = "policy-key"  # as after the one-shot stage
        cfg = bench_online.OnlineBenchConfig(rounds=1, temperature=temperature)
        method = bench_online.METHODS["grpo"]
        bench_online.run_method(
            cfg, "put_apple", policy.pretrained_path, None, method, 0, runner, "grpo"
        )

    run(0.4)
    run(0.4)
    assert calls == [(0.4, False)], "same settings: the finished run is reused"
    run(0.7)
    assert calls[-1] == (0.7, False), "another temperature starts over, not resumed"
    with pytest.raises(KeyboardInterrupt):
        run(0.9)
    run(0.9)
    assert calls[-1] == (0.9, True), "same settings after an interruption: resumed"
