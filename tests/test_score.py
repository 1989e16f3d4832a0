"""srpo-score end to end on a synthetic LeRobot v3 dataset: outputs, RA-BC compatibility, errors."""

import hashlib
import json
import logging
import shutil
import sys

import draccus
import numpy as np
import pandas as pd
import pytest
from progress_synthetic import session_dataset

from srpo_lerobot.datasets.episodes import DatasetConfig, DatasetError, EpisodeReader
from srpo_lerobot.rewards.srpo import episode_cache
from srpo_lerobot.rewards.srpo.encoders.pixel import PixelEncoderConfig
from srpo_lerobot.rewards.srpo.encoders.random_cnn import RandomCNNConfig
from srpo_lerobot.rewards.srpo.encoders.world_model import WorldModelConfig
from srpo_lerobot.rewards.srpo.progress_methods import ProgressConfig
from srpo_lerobot.rewards.srpo.scoring import ScoreConfig, score_dataset, write_outputs
from srpo_lerobot.scripts import score as score_script

COLUMNS = [
    "index",
    "episode_index",
    "frame_index",
    "progress",
    "delta",
    "advantage",
    "centre_distance",
    "centre_cluster",
    "progress_sparse",
    "progress_dense",
]


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    return session_dataset(tmp_path_factory)


def _tree_digest(folder):
    digest = hashlib.sha256()
    for path in sorted(p for p in folder.rglob("*") if p.is_file()):
        digest.update(str(path.relative_to(folder)).encode() + path.read_bytes())
    return digest.hexdigest()


def _config(root, tmp_path, encoder=None, **progress):
    """The paper's construction unless `method` is given (most tests here check its rules)."""
    progress.setdefault("method", "paper")
    return ScoreConfig(
        dataset=DatasetConfig(root=root),
        encoder=encoder or PixelEncoderConfig(),
        progress=ProgressConfig(**progress),
        output_dir=tmp_path,
    )


def test_cli_writes_progress_files_without_touching_the_dataset(root, tmp_path, monkeypatch):
    before = _tree_digest(root)
    monkeypatch.setattr(sys, "argv", ["srpo-score", f"--dataset.root={root}", "--encoder.type=world_model",
                                      "--encoder.steps=30", "--encoder.batch_pairs=16", f"--encoder.save_to={tmp_path / 'wm'}",
                                      f"--output_dir={tmp_path}", "--seed=0"])  # fmt: skip
    score_script.main()
    assert _tree_digest(root) == before
    df = pd.read_parquet(tmp_path / "srpo_progress.parquet")
    summary = json.loads((tmp_path / "srpo_progress.json").read_text())
    assert list(df.columns) == COLUMNS
    data = pd.read_parquet(root / "data")
    assert sorted(df["index"]) == sorted(data["index"])  # every frame scored once
    assert summary["encoder"]["type"] == "world_model" and summary["counts"]["frames"] == len(df)
    for task in summary["tasks"].values():
        refs = task["references"]
        assert refs["n_clusters"] >= 1 and refs["eps"] > 0 and "n_noise" in refs
    assert not (tmp_path / ".srpo_cache").exists()


def test_progress_follows_srpo_rules(root, tmp_path):
    result = score_dataset(_config(root, tmp_path, RandomCNNConfig(), alpha=0.8))
    table = result.table
    for ep in result.episodes:
        p = table["progress"][slice(*ep["rows"])]
        if ep["success"]:
            assert p[-1] == pytest.approx(1.0) and p.min() >= 0
        else:
            assert 0 <= p.min() and p.max() < 0.8
    np.testing.assert_array_equal(table["progress_sparse"], table["progress"])
    np.testing.assert_array_equal(table["progress_dense"], table["progress"])
    a = table["advantage"].astype(np.float64)
    assert a.mean() == pytest.approx(0, abs=1e-5) and a.std() == pytest.approx(1, abs=1e-4)
    # increments of each episode add up to its change in progress
    for ep in result.episodes:
        rows = slice(*ep["rows"])
        assert table["delta"][rows].sum() == pytest.approx(
            table["progress"][rows][-1] - table["progress"][rows][0], abs=1e-5
        )


def test_lerobot_rabc_reads_the_parquet(root, tmp_path):
    from lerobot.rewards.sarm.rabc import RABCWeights

    write_outputs(score_dataset(_config(root, tmp_path)), tmp_path)
    for head in ("sparse", "dense"):
        weighter = RABCWeights(
            tmp_path / "srpo_progress.parquet", chunk_size=4, head_mode=head, device="cpu"
        )
        weights, _stats = weighter.compute_batch_weights({"index": np.arange(0, 40)})
        assert weights.shape == (40,) and weights.sum().item() == pytest.approx(40, rel=1e-4)
        assert weighter.get_stats()["num_frames"] == len(
            pd.read_parquet(tmp_path / "srpo_progress.parquet")
        )


def test_causal_mode_matches_prefix_re_encoding_for_frame_encoders(root, tmp_path):
    causal = score_dataset(_config(root, tmp_path, RandomCNNConfig(), mode="causal"))
    exact = score_dataset(_config(root, tmp_path, RandomCNNConfig(), mode="prefix", min_context=1))
    np.testing.assert_allclose(causal.table["progress"], exact.table["progress"], atol=1e-5)


def test_same_seed_same_result(root, tmp_path):
    runs = [
        score_dataset(
            _config(
                root,
                tmp_path / str(i),
                WorldModelConfig(steps=20, batch_pairs=8, save_to=str(tmp_path / f"wm{i}")),
            )
        )
        for i in range(2)
    ]
    np.testing.assert_array_equal(runs[0].table["progress"], runs[1].table["progress"])


def test_success_label_from_frames_or_episode_metadata_agree(root, tmp_path):
    a = score_dataset(_config(root, tmp_path))
    cfg = _config(root, tmp_path)
    cfg.dataset.success_key = "next.success"
    b = score_dataset(cfg)
    assert [e["success"] for e in a.episodes] == [e["success"] for e in b.episodes]


def test_missing_success_label_names_the_key_and_the_option(tmp_path_factory, tmp_path):
    unlabelled = session_dataset(
        tmp_path_factory,
        "unlabelled",
        with_labels=False,
        success_in_episode_meta=False,
        successes_per_task=1,
        failures_per_task=1,
    )
    with pytest.raises(DatasetError, match=r"'success'.*--dataset.success_key"):
        score_dataset(_config(unlabelled, tmp_path))


def test_missing_video_names_the_episode(root, tmp_path):
    broken = tmp_path / "broken"
    shutil.copytree(root, broken)
    for video in (broken / "videos").rglob("*.mp4"):
        video.unlink()
    with pytest.raises(DatasetError, match="Episode 0"):
        score_dataset(_config(broken, tmp_path / "out"))


def test_nan_episodes_are_refused_with_the_episode_named(root, tmp_path, monkeypatch):
    """One rule for episodes that cannot be scored (also a truncated video, test_faults): refuse,
    naming each and the fix, rather than write a file that fits no dataset."""
    original = episode_cache.prefix_embeddings

    def nan_for_episode_two(encoder, frames, cfg, steps=None):
        out = original(encoder, frames, cfg, steps)
        return out * np.nan if len(frames) == len_two else out

    len_two = len(pd.read_parquet(root / "data").query("episode_index == 2"))
    monkeypatch.setattr(episode_cache, "prefix_embeddings", nan_for_episode_two)
    with pytest.raises(DatasetError, match="episode 2: non-finite embedding") as error:
        score_dataset(_config(root, tmp_path))
    assert "delete_episodes" in str(error.value)


def test_task_without_success_leaves_failures_unshaped(root, tmp_path, caplog):
    cfg = _config(root, tmp_path)
    data = pd.read_parquet(root / "meta" / "episodes")
    red_failures = [6, 7, 8]  # the red task's failures, without its successes
    cfg.dataset.episodes = red_failures + list(range(9, 18))
    assert not data.loc[data.episode_index.isin(red_failures), "success"].any()
    with caplog.at_level(logging.WARNING):
        result = score_dataset(cfg)
    assert "left unshaped" in caplog.text and len(result.summary["unshaped_tasks"]) == 1
    for ep in result.episodes:
        if ep["episode_index"] in red_failures:
            assert not result.table["progress"][slice(*ep["rows"])].any()


def test_external_references_ablation(root, tmp_path_factory, tmp_path):
    other = session_dataset(tmp_path_factory, "blob_seed1", seed=1)
    self_ref = score_dataset(_config(root, tmp_path))
    external = score_dataset(_config(root, tmp_path, reference_root=other))
    assert external.summary["progress"]["reference_root"] == str(other)
    success_rows = np.concatenate(
        [np.arange(*e["rows"]) for e in self_ref.episodes if e["success"]]
    )
    # successes still refer to themselves; failures are measured against the other data's successes
    np.testing.assert_array_equal(
        self_ref.table["progress"][success_rows], external.table["progress"][success_rows]
    )
    assert not np.allclose(self_ref.table["progress"], external.table["progress"])


def test_interrupted_run_resumes_from_its_cache(root, tmp_path, monkeypatch):
    original = episode_cache.prefix_embeddings
    calls = []

    def interrupt_on_fifth(encoder, frames, cfg, steps=None):
        calls.append(len(frames))
        if len(calls) == 5:
            raise KeyboardInterrupt
        return original(encoder, frames, cfg, steps)

    monkeypatch.setattr(episode_cache, "prefix_embeddings", interrupt_on_fifth)
    with pytest.raises(KeyboardInterrupt):
        score_dataset(_config(root, tmp_path, RandomCNNConfig()))
    assert len(list((tmp_path / ".srpo_cache").rglob("ep_*.npz"))) == 4
    calls.clear()
    monkeypatch.setattr(
        episode_cache, "prefix_embeddings", lambda *a: calls.append(1) or original(*a)
    )
    resumed = score_dataset(_config(root, tmp_path, RandomCNNConfig()))
    assert len(calls) == len(resumed.episodes) - 4  # the four cached episodes are not re-encoded
    fresh = score_dataset(_config(root, tmp_path / "fresh", RandomCNNConfig()))
    np.testing.assert_array_equal(resumed.table["progress"], fresh.table["progress"])


def test_every_step_names_its_nearest_success_centre(root, tmp_path):
    """centre_distance / centre_cluster: what scores a failure, and what srpo-viz shows."""
    result = score_dataset(_config(root, tmp_path, RandomCNNConfig(), alpha=0.8))
    table = result.table
    n_clusters = {t: v["references"]["n_clusters"] for t, v in result.summary["tasks"].items()}
    for ep in result.episodes:
        rows = slice(*ep["rows"])
        distance, cluster = table["centre_distance"][rows], table["centre_cluster"][rows]
        assert np.isfinite(distance).all() and (distance >= 0).all()
        assert ((cluster >= 0) & (cluster < max(n_clusters[ep["task"]], 1))).all()  # noise-only: 1
        if not ep["success"]:
            # failures: closer to the success centre means more progress
            progress = table["progress"][rows]
            order = np.argsort(distance)
            assert (np.diff(progress[order]) <= 1e-6).all()


def test_unknown_aggregation_lists_the_known_ones(root, tmp_path):
    cfg = _config(root, tmp_path, encoder=PixelEncoderConfig(aggregation="median"))
    with pytest.raises(ValueError, match=r"--encoder.aggregation='median'.*extremes"):
        cfg.validate()


def test_aggregation_option_changes_the_prefix_embeddings(root, tmp_path):
    """`--encoder.aggregation=extremes`: every success's progress is non-decreasing."""
    result = score_dataset(
        _config(root, tmp_path, encoder=PixelEncoderConfig(aggregation="extremes"))
    )
    assert result.summary["encoder"]["aggregation"] == "extremes"
    for episode in result.episodes:
        if episode["success"]:
            curve = result.table["progress"][slice(*episode["rows"])]
            assert (np.diff(curve) >= -1e-9).all() and curve[-1] == pytest.approx(1.0)


def test_encoder_flags_without_a_type_mean_the_world_model(tmp_path):
    """`srpo-score --encoder.path=CKPT` (no --encoder.type) configures the embedded default."""
    cfg = draccus.parse(
        ScoreConfig,
        args=[
            f"--dataset.root={tmp_path}",
            "--encoder.path=ckpt",
            "--encoder.aggregation=extremes",
        ],
    )
    assert isinstance(cfg.encoder, WorldModelConfig)
    assert (cfg.encoder.path, cfg.encoder.aggregation) == ("ckpt", "extremes")
    cfg = draccus.parse(ScoreConfig, args=[f"--dataset.root={tmp_path}", "--encoder.type=pixel"])
    assert isinstance(cfg.encoder, PixelEncoderConfig)


def test_aligned_progress_puts_every_episode_on_one_scale(root, tmp_path):
    """The aligned construction: successes and failures along the task's successes (an option;
    the paper's construction stays the default, see progress_methods.ProgressConfig)."""
    assert ProgressConfig().method == "paper"
    result = score_dataset(_config(root, tmp_path, RandomCNNConfig(), method="aligned"))
    firsts = {True: [], False: []}
    for ep in result.episodes:
        p = result.table["progress"][slice(*ep["rows"])]
        assert np.isfinite(p).all() and (p >= 0).all() and (p <= 1 + 1e-6).all()
        firsts[ep["success"]].append(p[0])
    assert abs(np.mean(firsts[True]) - np.mean(firsts[False])) < 0.1  # alike starts
    for task in result.summary["tasks"].values():
        refs = task["progress_references"]
        successes = {e["episode_index"] for e in result.episodes if e["success"]}
        assert set(refs["episode_indices"]) <= successes and refs["bandwidth"] > 0
    assert result.summary["progress"]["method"] == "aligned"


def test_aligned_progress_can_read_the_robots_state_beside_the_images(root, tmp_path):
    """--progress.state_weight: each frame's image features and the robot's observation.state,
    each block standardised over the successes' frames and divided by the root of its width,
    the state times the weight; the paper's construction and a missing key are refused."""
    from srpo_lerobot.rewards.srpo.encoders import make_encoder
    from srpo_lerobot.rewards.srpo.episode_cache import _encode_pass
    from srpo_lerobot.rewards.srpo.progress_methods import StepLoader

    cfg = _config(root, tmp_path, RandomCNNConfig(), method="aligned", state_weight=2.0)
    with_state = score_dataset(cfg)
    images_only = score_dataset(_config(root, tmp_path, RandomCNNConfig(), method="aligned"))
    assert with_state.summary["progress"]["state_weight"] == 2.0
    assert not np.allclose(with_state.table["progress"], images_only.table["progress"])

    reader = EpisodeReader(DatasetConfig(root=root))
    encoder = make_encoder(RandomCNNConfig(), reader=reader, seed=0)
    records = _encode_pass(reader, encoder, cfg.progress, tmp_path / "cache")
    successes = [r for r in records if r["success"]]
    loader = StepLoader(reader, encoder)
    raw = {int(r["episode_index"]): loader(r) for r in records}
    loader.with_state(cfg.progress, successes)
    data = pd.read_parquet(root / "data").set_index("index")
    state = np.stack(data["observation.state"].to_numpy())
    success_rows = np.concatenate([r["index"] for r in successes])
    images = np.concatenate([raw[int(r["episode_index"])] for r in successes])
    for r in records:
        features = loader(r)
        width = raw[int(r["episode_index"])].shape[1]
        assert features.shape[1] == width + 2
        expected = (state[r["index"]] - state[success_rows].mean(0)) / (
            state[success_rows].std(0) * np.sqrt(2)
        )
        np.testing.assert_allclose(features[:, width:], 2.0 * expected, rtol=1e-4, atol=1e-5)
        np.testing.assert_allclose(
            features[:, :width],
            (raw[int(r["episode_index"])] - images.mean(0))
            / (np.maximum(images.std(0), 1e-6) * np.sqrt(width)),
            rtol=1e-4,
            atol=1e-5,
        )
    with pytest.raises(ValueError, match="method=aligned"):
        score_dataset(_config(root, tmp_path, state_weight=1.0))
    with pytest.raises(DatasetError, match="state_key"):
        score_dataset(_config(root, tmp_path, method="aligned", state_weight=1.0, state_key="nope"))
    # the synthetic state's dimensions have no names: they are called "0" and "1"
    with pytest.raises(DatasetError, match="gripper_names"):
        score_dataset(_config(root, tmp_path, method="aligned", gripper_weight=1.0))
    gripper = _config(root, tmp_path, RandomCNNConfig(), method="aligned", gripper_weight=3.0,
                      gripper_names=["1"])  # fmt: skip
    loader = StepLoader(reader, encoder)
    loader.with_state(gripper.progress, successes)
    r = records[0]
    standardised = (state[r["index"]] - state[success_rows].mean(0)) / state[success_rows].std(0)
    np.testing.assert_allclose(loader(r)[:, -2:], [0.0, 3.0] * standardised, rtol=1e-4, atol=1e-5)


def test_state_blocks_weigh_their_weight_over_the_root_of_their_width():
    from srpo_lerobot.rewards.srpo.progress_methods import state_dimension_weights

    names = ["joint1", "joint2", "joint3", "joint4", "gripper"]
    np.testing.assert_allclose(
        state_dimension_weights(names, 1.0, ["gripper"], 0.0), [1 / np.sqrt(5)] * 5
    )
    np.testing.assert_allclose(
        state_dimension_weights(names, 1.0, ["gripper"], 2.0), [0.5, 0.5, 0.5, 0.5, 2.0]
    )
    np.testing.assert_allclose(
        state_dimension_weights(names, 0.0, ["gripper"], 2.0), [0, 0, 0, 0, 2]
    )


def test_ground_truth_oracle_is_the_sims_progress_and_needs_it(root, tmp_path):
    """The benchmark oracle: every episode's progress is its sim.progress frame feature, and a
    dataset without that feature is refused with what to use instead."""
    result = score_dataset(_config(root, tmp_path, method="ground_truth"))
    reader = EpisodeReader(DatasetConfig(root=root))
    for ep in result.episodes:
        truth = reader.read(ep["episode_index"], decode=False).ground_truth
        np.testing.assert_allclose(result.table["progress"][slice(*ep["rows"])], truth, atol=1e-6)
    cfg = _config(root, tmp_path / "no_truth", method="ground_truth")
    cfg.dataset.ground_truth_key = "not.a.feature"
    with pytest.raises(ValueError, match=r"ground-truth progress.*paper or aligned"):
        score_dataset(cfg)


def test_unknown_or_unusable_progress_method_is_refused(root, tmp_path):
    with pytest.raises(ValueError, match=r"progress\.method"):
        score_dataset(_config(root, tmp_path, method="nope"))
    with pytest.raises(ValueError, match="causal"):
        score_dataset(_config(root, tmp_path, method="aligned", mode="prefix"))
