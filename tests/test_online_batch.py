"""srpo-online in the paper's batch setting: all-failure groups graded against the batch's
successes, held-out layouts disjoint from training, fixed external references, old runs resume."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from test_online import online_config
from test_srpo_tokens import one_torch_thread, save_tiny_checkpoint  # noqa: F401

from srpo_lerobot.datasets.episodes import DatasetError
from srpo_lerobot.datasets.recording import RecordConfig, RecordDatasetConfig, record
from srpo_lerobot.rewards.srpo.clusters import ClusterConfig, fit_success_clusters
from srpo_lerobot.rewards.srpo.encoders import make_encoder
from srpo_lerobot.rewards.srpo.encoders.random_cnn import RandomCNNConfig
from srpo_lerobot.rewards.srpo.trajectory_rewards import trajectory_rewards
from srpo_lerobot.rl.online.configuration import ADDED_SETTINGS
from srpo_lerobot.rl.online.groups import groups_to_update
from srpo_lerobot.rl.online.grpo import group_advantages
from srpo_lerobot.rl.online.heldout import (
    check_disjoint,
    heldout_pool,
    heldout_pools,
    training_pool,
)
from srpo_lerobot.rl.online.loop import CONFIG_FILE, run_online
from srpo_lerobot.rl.online.references import reference_embeddings
from srpo_lerobot.rl.online.run_files import prepare_output


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory) -> Path:
    return save_tiny_checkpoint(tmp_path_factory.mktemp("srpo_tokens") / "pretrained_model")


def batch_of_three_groups(seed: int = 0):
    """Group 0: half successes; group 1: all failures at different distances; group 2: all
    successes. Embeddings (12, 4): successes near 0, failures at increasing distances."""
    rng = np.random.default_rng(seed)
    success = np.array([1, 1, 0, 0, 0, 0, 0, 0, 1, 1, 1, 1], dtype=bool)
    groups = np.repeat([0, 1, 2], 4)
    embeddings = rng.normal(0, 0.05, (12, 4))
    embeddings[~success] += np.array([3.0, 5.0, 1.0, 2.0, 4.0, 8.0])[:, None]
    return embeddings, success, groups


def test_an_all_failure_group_gets_graded_advantages_only_from_the_batchs_successes():
    embeddings, success, groups = batch_of_three_groups()
    srpo = trajectory_rewards(embeddings, success, "srpo")
    binary = trajectory_rewards(embeddings, success, "binary")
    assert srpo.graded and not binary.graded
    failed_group = groups == 1
    assert np.abs(group_advantages(srpo.rewards, groups)[failed_group]).max() > 0.5
    assert np.all(group_advantages(binary.rewards, groups)[failed_group] == 0)
    # nearer failures rank higher within the all-failure group (distances 1, 2, 4, 8)
    assert np.all(np.diff(srpo.rewards[failed_group]) < 0)


@pytest.mark.parametrize(
    ("mode", "graded", "kept_groups"),
    [
        ("auto", True, [0, 1]),  # SRPO, a success of the task in the batch: keep the failed group
        ("auto", False, [0]),  # binary GRPO (or no success anywhere): skip it, as before
        ("never", True, [0]),  # the band alone
        ("always", False, [0, 1]),  # keep every below-band group
    ],
)
def test_group_filter_keeps_below_band_groups_by_mode_and_never_all_successes(
    mode, graded, kept_groups
):
    _, success, groups = batch_of_three_groups()
    keep = groups_to_update(success, groups, np.full(12, graded), mode)
    assert sorted(np.unique(groups[keep])) == kept_groups
    assert not keep[groups == 2].any()


def test_group_filter_reads_graded_per_group_and_refuses_bad_input():
    _, success, groups = batch_of_three_groups()
    graded = groups != 1  # e.g. group 1 is another task with no success in the batch
    assert not groups_to_update(success, groups, graded, "auto")[groups == 1].any()
    with pytest.raises(ValueError, match="--keep_failed_groups='maybe' is not one of"):
        groups_to_update(success, groups, graded, "maybe")
    with pytest.raises(ValueError, match="one flag per rollout"):
        groups_to_update(success, groups, graded[:3], "auto")


def test_fixed_references_grade_a_batch_without_success():
    embeddings, _, _ = batch_of_three_groups()
    success = np.zeros(12, dtype=bool)
    assert not trajectory_rewards(embeddings, success, "srpo").graded
    references = np.random.default_rng(1).normal(0, 0.05, (5, 4))
    result = trajectory_rewards(embeddings, success, "srpo", references=references)
    assert result.graded and result.rewards.std() > 0.1 and result.rewards.max() < 0.8
    expected = fit_success_clusters(references, "l2", ClusterConfig()).n_clusters
    assert result.n_clusters == expected
    with pytest.raises(ValueError, match="reference embeddings of the rollouts' size"):
        trajectory_rewards(embeddings, success, "srpo", references=np.zeros((3, 2)))


def test_cluster_min_samples_is_an_option_and_is_checked():
    rng = np.random.default_rng(0)
    # three pairs of close successes: 3 clusters with min_samples=2; with 3, eps comes from the
    # second neighbour (another pair) and the pairs merge into one strategy
    x = np.concatenate([rng.normal(c, 0.01, (2, 4)) for c in (0.0, 5.0, 10.0)])
    assert fit_success_clusters(x, "l2", ClusterConfig(min_samples=2)).n_clusters == 3
    found = fit_success_clusters(x, "l2", ClusterConfig(min_samples=3))
    assert found.n_clusters == 1 and found.summary()["cluster_sizes"] == [6]
    with pytest.raises(ValueError, match=r"--clusters\.min_samples=0 must be >= 1"):
        fit_success_clusters(x, "l2", ClusterConfig(min_samples=0))


def test_heldout_layouts_are_disjoint_from_training_and_fixed_by_their_seed(checkpoint, tmp_path):
    cfg = online_config(checkpoint, tmp_path, initial_states=40, heldout_layouts=32)
    pools = heldout_pools(cfg, ("put_apple",))
    assert len(set(pools["put_apple"])) == 32
    assert not set(pools["put_apple"]) & set(training_pool(cfg, 0))
    # the held-out draw depends on --heldout_seed, not on the online seed
    fixed = dict(heldout_seed=7)
    a = heldout_pools(replace(cfg, **fixed), ("put_apple",))
    b = heldout_pools(replace(cfg, seed=cfg.seed + 1, **fixed), ("put_apple",))
    assert a == b and a != pools
    # a layout drawn first is skipped when it is a training layout
    first = heldout_pool(0, 0, 3, exclude=[])
    assert heldout_pool(0, 0, 3, exclude=[first[0]]) == [*first[1:], heldout_pool(0, 0, 4, [])[3]]
    with pytest.raises(ValueError, match="also training layouts"):
        check_disjoint([1, 2, 3], [3, 4], "put_apple")


def test_tiny_run_logs_heldout_success_at_round_zero_and_every_k_rounds(checkpoint, tmp_path):
    cfg = online_config(
        checkpoint, tmp_path / "run", rounds=3, eval_every=2, heldout_layouts=2, num_workers=0
    )
    log = run_online(cfg)
    measured = [e["round"] for e in log if "heldout_success" in e]
    assert measured == [0, 2]
    for e in log:
        if e["round"] in measured:
            assert e["heldout_rollouts"] == 2 and 0.0 <= e["heldout_success"] <= 1.0
            assert e["heldout_success_by_task"].keys() == {"put_apple"}
            assert "heldout" in e["timings_s"]
        else:
            assert "heldout" not in e["timings_s"]
    stored = json.loads((tmp_path / "run" / "log.json").read_text())
    assert [("heldout_success" in e) for e in stored] == [True, False, True]


def test_an_old_run_config_resumes_with_the_settings_it_ran_with(checkpoint, tmp_path):
    cfg = online_config(checkpoint, tmp_path / "old", keep_failed_groups="never")
    prepare_output(cfg)
    stored = tmp_path / "old" / CONFIG_FILE
    old = {k: v for k, v in json.loads(stored.read_text()).items() if k not in ADDED_SETTINGS}
    stored.write_text(json.dumps(old))  # as written before these settings existed
    assert prepare_output(replace(cfg, resume=True)) == (0, [], None)
    with pytest.raises(ValueError, match="keep_failed_groups"):
        prepare_output(replace(cfg, resume=True, keep_failed_groups="auto"))


@pytest.fixture(scope="module")
def successes(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("references") / "dataset"
    record(
        RecordConfig(
            task="put_apple",
            num_episodes=2,
            mix={"clean": 1.0},
            image_size=32,
            seed=1,
            num_workers=0,
            dataset=RecordDatasetConfig(root=root),
        )
    )
    return root


def test_references_from_a_recorded_dataset_grade_the_run(checkpoint, successes, tmp_path):
    encoder = make_encoder(RandomCNNConfig(width=4, latent_dim=8), seed=0)
    found = reference_embeddings(successes, ("put_apple",), encoder, "front", 32)
    assert found["put_apple"].shape == (2, 8)
    with pytest.raises(DatasetError, match="no successful episode of \\['put_pear'\\]"):
        reference_embeddings(successes, ("put_apple", "put_pear"), encoder, "front", 32)
    with pytest.raises(DatasetError, match="--image_size=96"):
        reference_embeddings(successes, ("put_apple",), encoder, "front", 96)
    # the tiny policy never succeeds: only the references can grade its failures
    log = run_online(
        online_config(checkpoint, tmp_path / "refs", rounds=1, reference_root=successes)
    )
    assert log[0]["graded_tasks"] == ["put_apple"] and log[0]["reward_std"] > 0
    assert log[0]["groups_kept"] == 1 and log[0]["groups_kept_without_success"] == 1
    assert log[0]["decisions"] > 0
    with pytest.raises(ValueError, match="--reference_root needs --reward=srpo"):
        online_config(
            checkpoint, tmp_path / "x", reward="binary", reference_root=successes
        ).validate()
