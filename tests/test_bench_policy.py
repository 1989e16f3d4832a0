"""srpo-bench policy end to end on a tiny recipe: schema, pooled intervals, reuse of finished work."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

from srpo_lerobot.benchmarks import policy as bench_policy
from srpo_lerobot.eval.statistics import wilson_interval


def _run(
    monkeypatch: pytest.MonkeyPatch,
    work: Path,
    output: Path,
    *score_flags: str,
    arms: str = "[awr,bc]",
) -> dict:
    score_args = ["--encoder.type=world_model", "--encoder.steps=20", "--encoder.batch_pairs=8"]
    argv = [
        "srpo-bench-policy",
        "--tasks=[put_apple]",
        f"--arms={arms}",
        "--train_seeds=[0]",
        "--num_episodes=4",
        "--eval_episodes=2",
        f"--score_args=[{','.join([*score_args, *score_flags])}]",
        "--train_args=[--steps=4,--batch_size=4,--save_freq=4,--log_freq=2]",
        f"--work_dir={work}",
        f"--output={output}",
        "--num_workers=0",
    ]
    monkeypatch.setattr(sys, "argv", argv)
    bench_policy.main()
    return json.loads(output.read_text())


def test_policy_bench_writes_the_schema_and_reuses_finished_work(tmp_path, monkeypatch):
    work, output = tmp_path / "work", tmp_path / "results" / "policy.json"
    results = _run(monkeypatch, work, output)
    arms = results["put_apple"]
    assert set(arms) == {"awr", "bc"}
    for arm in arms.values():
        assert arm["n_episodes"] == 2 and arm["seeds"] == [0]
        successes = round(arm["success_rate"] * arm["n_episodes"])
        assert arm["ci95"] == pytest.approx(list(wilson_interval(successes, 2)))
        assert arm["wall_time_s"] > 0
        assert sum(arm["final_stages"].values()) == 2
    for awr in ("awr",):
        shares = results["_meta"]["analysis"]["put_apple"][f"{awr}_weights_by_expert_mode"]
        assert sum(m["weight_share"] for m in shares.values()) == pytest.approx(1.0)
        assert sum(m["frame_share"] for m in shares.values()) == pytest.approx(1.0)
        on_failures = results["_meta"]["analysis"]["put_apple"][
            f"{awr}_weight_share_of_failed_episodes"
        ]
        assert 0.0 <= on_failures <= 1.0
        goals = results["_meta"]["goals"]["put_apple"]
        assert {f"{awr}_above_bc_disjoint_ci", f"{awr}_at_least_90_percent"} <= set(goals)
    table = output.with_suffix(".md").read_text()
    assert all(f"| put_apple | {arm} |" in table for arm in arms)

    checkpoint = work / "put_apple" / "awr_seed0" / "train" / "checkpoints" / "last"
    bc_checkpoint = work / "put_apple" / "bc_seed0" / "train" / "checkpoints" / "last"
    trained_at, bc_trained_at = checkpoint.stat().st_mtime_ns, bc_checkpoint.stat().st_mtime_ns
    again = _run(monkeypatch, work, output)
    assert checkpoint.stat().st_mtime_ns == trained_at, "a finished arm is not retrained"
    assert again["put_apple"] == results["put_apple"]

    # other scoring flags re-score the recording (reused) and retrain the arms that read the
    # progress (bc does not: kept); an output file holding other arms of the old progress file
    # would mix the two: refused
    recorded_at = (work / "put_apple" / "dataset" / "meta" / "info.json").stat().st_mtime_ns
    rescored = _run(monkeypatch, work, tmp_path / "other.json", "--advantage.time_bins=10")
    assert (work / "put_apple" / "dataset" / "meta" / "info.json").stat().st_mtime_ns == recorded_at
    assert checkpoint.stat().st_mtime_ns != trained_at, "trained again on the new progress file"
    assert bc_checkpoint.stat().st_mtime_ns == bc_trained_at, "bc reads no progress"
    assert set(rescored["put_apple"]) == {"awr", "bc"}
    with pytest.raises(ValueError, match="another progress file"):
        _run(monkeypatch, work, output, "--advantage.time_bins=10", arms="[bc]")


def test_unknown_arm_is_refused(tmp_path, monkeypatch):
    monkeypatch.setattr(sys, "argv", ["x", "--arms=[awr,dagger]", f"--work_dir={tmp_path}"])
    with pytest.raises(ValueError, match=r"unknown arm.*dagger"):
        bench_policy.main()


def test_a_rerun_arm_replaces_only_itself_and_only_on_the_same_recording(tmp_path):
    """`--arms=[awr]` after a full run: the other arms stay, each with the command that made it;
    arms of another recording of the task are never mixed in."""
    output = tmp_path / "policy.json"
    earlier = {
        "put_apple": {"awr": {"success_rate": 0.3}, "bc": {"success_rate": 0.6}},
        "select_card": {"bc": {"success_rate": 0.5}},
        "_meta": {
            "command": "first",
            "analysis": {"put_apple": {"dataset_fingerprint": "aa", "record_s": 1.0}},
        },
    }
    output.write_text(json.dumps(earlier))
    new = {"put_apple": {"awr": {"success_rate": 0.9, "command": "second"}}}
    results, analysis = bench_policy.merge_with_earlier(
        output, new, {"put_apple": {"dataset_fingerprint": "aa", "score_s": 2.0}}
    )
    assert results["put_apple"] == {
        "awr": {"success_rate": 0.9, "command": "second"},
        "bc": {"success_rate": 0.6, "command": "first"},
    }
    assert results["select_card"]["bc"]["command"] == "first"
    assert analysis["put_apple"] == {"dataset_fingerprint": "aa", "record_s": 1.0, "score_s": 2.0}
    with pytest.raises(ValueError, match="another recording"):
        bench_policy.merge_with_earlier(output, new, {"put_apple": {"dataset_fingerprint": "bb"}})
    # another progress file: the kept bc arm reads none and stays; a kept awr arm would be refused
    earlier["_meta"]["analysis"]["put_apple"]["score_args"] = ["--advantage.horizon=10"]
    output.write_text(json.dumps(earlier))
    rescored = {"put_apple": {"score_args": ["--advantage.horizon=20"]}}
    results, _ = bench_policy.merge_with_earlier(output, new, rescored)
    assert results["put_apple"]["bc"]["command"] == "first"
    with pytest.raises(ValueError, match="another progress file"):
        bench_policy.merge_with_earlier(output, {"put_apple": {"bc": {}}}, rescored)


def test_failure_weight_by_sim_progress_compares_advancing_with_other_failure_frames():
    import pandas as pd

    # one failed episode of 6 frames whose truth advances at frame 3, one success
    frames = pd.DataFrame(
        {
            "index": range(9),
            "episode_index": [0] * 6 + [1] * 3,
            "success": [False] * 6 + [True] * 3,
            "weight": [2.0, 2.0, 2.0, 1.0, 1.0, 1.0, 5.0, 5.0, 5.0],
        }
    )
    truth = pd.DataFrame(
        {"index": range(9), "sim.progress": [[0.0]] * 3 + [[0.5]] * 3 + [[0.0], [0.5], [1.0]]}
    )
    out = bench_policy.failure_weight_by_sim_progress(frames, truth, horizon=1)
    # frame 2 advances (0 -> 0.5 next step); frames 0, 1, 3, 4, 5 do not
    assert out["advancing_frames"] == 1 and out["other_frames"] == 5
    assert out["mean_weight_advancing"] == 2.0
    assert out["mean_weight_other"] == pytest.approx(7 / 5)
    assert out["ratio"] == pytest.approx(2.0 / 1.4)
    # a weighting that gives failures no weight (filtered BC, awr_episode_pace): no ratio, and
    # nothing JSON cannot hold
    frames["weight"] = frames["weight"].where(frames["success"], 0.0)
    out = bench_policy.failure_weight_by_sim_progress(frames, truth, horizon=1)
    assert out["ratio"] is None and out["mean_weight_other"] == 0.0
    assert "NaN" not in json.dumps(out)


def test_awr_config_of_reads_the_benchmarks_awr_train_flags():
    cfg = bench_policy.awr_config_of(["--steps=10", "--awr.beta=0.5", "--awr.state_neighbours=7"])
    assert (cfg.beta, cfg.state_neighbours, cfg.max_weight) == (0.5, 7, 20.0)


def test_failure_peaks_compare_where_progress_and_truth_peak():
    import pandas as pd

    frames = pd.DataFrame(
        {
            "index": range(8),
            "episode_index": [0] * 4 + [1] * 4,
            "success": [False] * 4 + [True] * 4,
            "expert_mode": ["stall"] * 4 + ["clean"] * 4,
            "progress": [0.1, 0.2, 0.3, 0.4, 0.0, 0.3, 0.6, 1.0],
        }
    )
    truth = pd.DataFrame({"index": range(8), "sim.progress": [[0.0], [0.5], [0.5], [0.5]] * 2})
    peaks = bench_policy.failure_peaks_by_mode(frames, truth)
    assert list(peaks) == ["stall"]  # failures only
    assert peaks["stall"] == {"episodes": 1, "mean_length": 4.0, "progress_peak_step": 3.0,
                              "truth_peak_step": 1.0}  # fmt: skip


def test_weight_after_failure_peak_is_the_share_on_what_follows_a_failures_peak():
    import pandas as pd

    # a drop: truth peaks at frame 1, falls after; a success whose frames never count
    frames = pd.DataFrame(
        {
            "index": range(8),
            "episode_index": [0] * 5 + [1] * 3,
            "success": [False] * 5 + [True] * 3,
            "expert_mode": ["drop"] * 5 + ["clean"] * 3,
            "weight": [1.0, 1.0, 2.0, 2.0, 2.0, 1.0, 1.0, 0.0],
        }
    )
    truth = pd.DataFrame(
        {
            "index": range(8),
            "sim.progress": [[0.0], [0.5], [0.51], [0.2], [0.2], [0.0], [0.5], [1.0]],
        }
    )
    out = bench_policy.weight_after_failure_peak(frames, truth)
    # frames 2-4 follow the first frame within 0.02 of the drop's highest (frame 1)
    assert out == {"total": pytest.approx(6 / 10), "drop": pytest.approx(6 / 10)}
