"""srpo-bench progress on the synthetic dataset: the 7:3 selection and the files it writes."""

import json

import pytest
from progress_synthetic import session_dataset

from srpo_lerobot.benchmarks.progress import ProgressBenchConfig, balanced_episodes, run_benchmark
from srpo_lerobot.datasets.episodes import DatasetConfig, EpisodeReader
from srpo_lerobot.rewards.srpo.encoders.world_model import WorldModelConfig


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    return session_dataset(tmp_path_factory)


def test_selection_keeps_the_paper_ratio_per_task(root):
    reader = EpisodeReader(DatasetConfig(root=root))
    episodes, counts = balanced_episodes(reader, seed=0)
    for (
        c
    ) in counts.values():  # 6 successes and 3 failures per task -> 6 : 2 is the closest to 7 : 3
        assert (c["successes"], c["failures"]) == (5, 2)
    assert len(episodes) == sum(c["successes"] + c["failures"] for c in counts.values())
    assert balanced_episodes(reader, seed=0)[0] == episodes


def test_benchmark_writes_results_for_every_encoder(root, tmp_path):
    cfg = ProgressBenchConfig(
        dataset=DatasetConfig(root=root),
        world_model=WorldModelConfig(steps=20, batch_pairs=8),
        output_dir=tmp_path / "results",
        work_dir=tmp_path / "work",
        measure_memory=False,
    )
    report = run_benchmark(cfg)
    saved = json.loads((tmp_path / "results" / "progress.json").read_text())
    assert set(saved["encoders"]) == {
        "world_model",
        "world_model:extremes",
        "world_model:mean_extremes",
        "random_cnn",
        "pixel",
        "world_model@aligned",
        "random_cnn@aligned",
        "pixel@aligned",
    }
    for entry in saved["encoders"].values():
        avg = entry["metrics"]["average"]
        assert set(avg) >= {
            "SC",
            "Mono",
            "MMD",
            "JSD",
            "SMD",
            "GT_spearman_success",
            "GT_spearman_failure",
            "start_gap",
        }
        assert -1 <= avg["SC"] <= 1 and 0 <= avg["JSD"] <= 0.6932 and 0 <= avg["start_gap"] <= 1
    assert set(report["goals_met"]) == {"world_model", "world_model@aligned"}
    assert "start_gap<=0.05" in report["goals_met"]["world_model@aligned"]
    # the aligned entries name their references: at most `references` successes per task
    for refs in saved["encoders"]["world_model@aligned"]["progress_references"].values():
        assert 1 <= len(refs["episode_indices"]) <= 16 and refs["bandwidth"] > 0
    perfect = saved["perfect_features"]
    assert perfect["state"]["features"] == ["observation.state"]
    assert perfect["state"]["mean"]["SC"] > 0.9
    # failures are scored by the same construction: 2 per task, compared with sim.progress
    assert perfect["state"]["mean"]["n_failure"] == 2
    assert -1 <= perfect["state"]["mean"]["GT_spearman_failure"] <= 1
    # with the truth itself as the feature, a success's curve follows the truth
    assert perfect["ground_truth"]["mean"]["GT_spearman_success"] > 0.95
    assert set(perfect["ground_truth"]) == {
        "features",
        "mean",
        "extremes",
        "mean_extremes",
        "aligned",
        "stage_retrieval",
    }
    # the truth as the feature places every success frame; every encoder gets a retrieval entry
    assert perfect["ground_truth"]["stage_retrieval"]["success"] > 0.95
    assert set(saved["stage_retrieval"]) == {
        n for n in saved["encoders"] if ":" not in n and "@" not in n
    }
    for value in saved["stage_retrieval"].values():
        assert -1 <= value["success"] <= 1
    # aligned along the successes, the truth as the feature ranks the failures' steps like the truth
    assert perfect["ground_truth"]["aligned"]["GT_spearman_failure"] > 0.8
    assert perfect["ground_truth"]["aligned"]["start_gap"] < 0.05
    assert (
        "| perfect features: ground_truth:mean |"
        in (tmp_path / "results" / "progress.md").read_text()
    )
    assert (tmp_path / "results" / "progress_curves.png").stat().st_size > 1000
    markdown = (tmp_path / "results" / "progress.md").read_text()
    assert "| world_model |" in markdown and "| world_model@aligned |" in markdown
    assert "| perfect features: ground_truth@aligned |" in markdown and "start_gap" in markdown
    assert "| perfect features: ground_truth | 1.000 |" in markdown  # the stage retrieval table


def test_scoring_is_measured_in_a_fresh_process(root, tmp_path):
    from srpo_lerobot.benchmarks.progress import measure_scoring
    from srpo_lerobot.rewards.srpo.encoders.random_cnn import RandomCNNConfig
    from srpo_lerobot.rewards.srpo.scoring import ScoreConfig

    cfg = ScoreConfig(
        dataset=DatasetConfig(root=root, camera="observation.images.front"),
        encoder=RandomCNNConfig(),
    )
    measured = measure_scoring(cfg, [0, 1, 6], tmp_path)
    assert measured["episodes"] == 3 and measured["frames"] > 0
    assert measured["peak_rss_mb"] > 50 and measured["frames_per_s"] > 0
