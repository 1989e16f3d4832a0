"""srpo-bench retrain end to end on tiny settings (two clean demonstrations, a few training steps,
10-step episodes): the result schema, the pooled intervals, rollout layouts apart from the held-out
ones, a re-run that reuses every stage, a changed flag that redoes only what reads it, and rounds
whose rollouts hold no success (a 10-step put_apple cannot succeed) that still train."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

from srpo_lerobot.benchmarks import retrain as bench_retrain
from srpo_lerobot.eval.statistics import wilson_interval
from srpo_lerobot.training.weighting import DEFAULT_WEIGHTING

ARMS = ["awr_state", "filtered_bc"]  # a progress arm (scores every round) and one that does not
TINY = [
    "--tasks=[put_apple]",
    "--train_seeds=[0]",
    "--demos=2",
    "--start_steps=4",
    "--round_steps=3",
    "--eval_episodes=2",
    "--eval_seed=200000",
    "--rollout_seed=300000",
    "--episode_length=10",
    "--num_videos=0",
    "--num_workers=0",
    "--score_args=[--encoder.type=random_cnn,--advantage.horizon=10]",
    "--train_args=[--batch_size=4,--save_freq=2,--log_freq=0]",
]


def _run(monkeypatch, work: Path, output: Path, *flags: str) -> dict:
    argv = ["srpo-bench-retrain", *TINY, f"--work_dir={work}", f"--output={output}", *flags]
    monkeypatch.setattr(sys, "argv", argv)
    bench_retrain.main()
    return json.loads(output.read_text())


def stamps(work: Path) -> dict[str, int]:
    """Each stage's stamp and when it was written (a stage that runs rewrites it)."""
    return {p.stem: p.stat().st_mtime_ns for p in (work / "put_apple" / ".stages").glob("*.json")}


def eval_seeds_of(eval_dir: Path) -> list[int]:
    info = json.loads((eval_dir / "eval_info.json").read_text())
    return [e["seed"] for e in info["per_episode"]]


def test_retrain_bench_schema_reuse_and_rounds_without_success(tmp_path, monkeypatch, capfd):
    work, output = tmp_path / "work", tmp_path / "results" / "retrain.json"
    results = _run(monkeypatch, work, output, f"--arms=[{','.join(ARMS)}]", "--rounds=2",
                   "--rollouts_per_round=2")  # fmt: skip
    log = capfd.readouterr().err
    arms = results["put_apple"]
    assert list(arms) == ARMS
    starts = set()
    for arm, entry in arms.items():
        assert entry["seeds"] == [0] and entry["n_episodes"] == 2
        assert entry["buffer_episodes_by_round"] == [2, 4, 6]  # demos + 2 rollouts a round
        assert len(entry["success_by_round"]) == len(entry["ci95_by_round"]) == 3
        assert len(entry["mean_steps_to_success_by_round"]) == 3
        for rate, ci in zip(entry["success_by_round"], entry["ci95_by_round"], strict=True):
            assert ci == pytest.approx(list(wilson_interval(round(rate * 2), 2)))
        assert entry["wall_time_s"] > 0 and entry["command"].startswith("srpo-bench retrain ")
        # 10 steps cannot put the apple: no round adds a success, and every round still trained
        assert entry["rollout_success_by_round"] == [None, 0.0, 0.0]
        assert entry["by_seed"]["0"]["rounds_without_new_success"] == [1, 2]
        assert entry["by_seed"]["0"]["buffer_successes_by_round"] == [2, 2, 2]
        # why the rounds move: where held-out failures end, what the rollouts added
        diagnosed = entry["by_seed"]["0"]
        stages = diagnosed["heldout_failure_stages_by_round"]
        assert len(stages) == 3 and all(sum(s.values()) == 2 for s in stages)  # 2 failures each
        assert diagnosed["start_layouts_still_solved_by_round"] == [0, 0, 0]
        assert diagnosed["rollout_layouts_with_success_by_round"] == [None, 0, 0]
        assert diagnosed["rollout_success_steps_by_round"] == [None, None, None]
        history = json.loads(
            (work / "put_apple" / f"{arm}_seed0" / "retrain_history.json").read_text()
        )
        history = history["rounds"]
        assert [row["round"] for row in history] == [0, 1, 2]
        for row in history[1:]:
            assert row["weighting"] == arm and row["init"] == "finetune"
            assert row["train_step"] == 3  # a fresh run of --round_steps each round
            config = json.loads((Path(row["checkpoint"]) / "train_config.json").read_text())
            assert config["policy"]["pretrained_path"] == history[row["round"] - 1]["checkpoint"]
            # filtered BC trains on the buffer's successes (the demos), awr_state on all of it
            expected = [0, 1] if arm == "filtered_bc" else None
            assert config["dataset"]["episodes"] == expected
        assert ("score" in history[1]["seconds"]) is (arm != "filtered_bc")  # reads no progress
        starts.add((entry["success_by_round"][0], history[0]["checkpoint"]))
    assert len(starts) == 1, "every arm starts from the same policy"
    scored = work / "put_apple" / f"{ARMS[0]}_seed0" / "round_001" / "dataset"
    summary = json.loads((scored / "srpo_progress.json").read_text())  # --score_args reached it
    assert summary["encoder"]["type"] == "random_cnn" and summary["advantage"]["horizon"] == 10
    assert log.count("the new episodes hold no success; the round trains on anyway") == 4

    # rollouts: fresh layouts each round, the same for both arms, never a held-out one
    rounds_dir = work / "put_apple" / f"{ARMS[0]}_seed0"
    rollouts = [eval_seeds_of(rounds_dir / f"round_00{r}" / "rollouts" / "eval") for r in (1, 2)]
    assert rollouts == [[300000, 300001], [300002, 300003]]
    other = work / "put_apple" / "filtered_bc_seed0" / "round_001" / "rollouts" / "eval"
    assert eval_seeds_of(other) == rollouts[0]
    held_out = eval_seeds_of(rounds_dir / "round_002" / "eval")
    assert (
        held_out == [200000, 200001] == eval_seeds_of(work / "put_apple" / "start_seed0" / "eval")
    )
    assert results["_meta"]["eval_seeds"]["put_apple"] == [200000, 200001]
    assert results["_meta"]["default_weighting"] == DEFAULT_WEIGHTING
    assert set(results["_meta"]["stage_seconds"]["put_apple"]) >= {
        "record", "start_train", "start_eval", "rollouts", "merge", "score", "train", "eval"
    }  # fmt: skip
    table = output.with_suffix(".md").read_text()
    assert all(f"| put_apple | {arm} | 2 |" in table for arm in ARMS)
    assert output.with_suffix(".png").stat().st_size > 0

    # the same command again: every stage reused, nothing rewritten
    before = stamps(work)
    again = _run(monkeypatch, work, output, f"--arms=[{','.join(ARMS)}]", "--rounds=2",
                 "--rollouts_per_round=2")  # fmt: skip
    assert stamps(work) == before
    assert again["put_apple"] == results["put_apple"]

    # more rollouts per round, one arm, one round: the start is reused, that arm's round redone;
    # its results cannot go beside the other protocol's arms
    changed = ["--arms=[filtered_bc]", "--rounds=1", "--rollouts_per_round=3"]
    with pytest.raises(ValueError, match=r"another protocol.*rollouts_per_round"):
        _run(monkeypatch, work, output, *changed)
    assert stamps(work) == before, "refused before any work"
    fewer = _run(monkeypatch, work, tmp_path / "other.json", *changed)
    after = stamps(work)
    rerun = {name for name in before if after[name] != before[name]}
    assert rerun == {f"filtered_bc_seed0_r1_{s}" for s in ("rollouts", "merge", "train", "eval")}
    assert fewer["put_apple"]["filtered_bc"]["buffer_episodes_by_round"] == [2, 5]

    # exploring rollouts: the start reused, the round in its own folder with noisy rollouts and
    # a noise-free held-out evaluation; no earlier stage rewritten
    noisy = ["--arms=[filtered_bc]", "--rounds=1", "--rollouts_per_round=2", "--rollout_noise=0.05"]
    explored = _run(monkeypatch, work, tmp_path / "noisy.json", *noisy)
    stamped = stamps(work)
    assert {name for name in after if stamped[name] != after[name]} == set()
    arm_dir = work / "put_apple" / "filtered_bc_noise0.05_seed0" / "round_001"
    configs = [json.loads((arm_dir / d / "eval_info.json").read_text())["config"]
               for d in ("rollouts/eval", "eval")]  # fmt: skip
    assert [c["action_noise"] for c in configs] == [0.05, 0.0]
    assert explored["_meta"]["protocol"]["put_apple"]["rollout_noise"] == 0.05


def test_rollout_layouts_must_not_be_held_out_ones(tmp_path, monkeypatch):
    """Rounds 1-3 of 100 rollouts from 199,950 would train on evaluation layouts: refused."""
    flags = ["--rollout_seed=199950", "--rounds=3", "--rollouts_per_round=100"]
    with pytest.raises(ValueError, match=r"rollouts' env seeds 199950-200249 .* overlap"):
        _run(monkeypatch, tmp_path, tmp_path / "r.json", *flags)
    assert not (tmp_path / "put_apple").exists()
    with pytest.raises(ValueError, match="Unknown --weighting='dagger'"):
        _run(monkeypatch, tmp_path, tmp_path / "r.json", "--arms=[bc,dagger]")


def test_goals_compare_the_default_with_each_arm_at_their_last_common_round():
    ours = {"ci95_by_round": [[0.2, 0.4], [0.3, 0.5], [0.6, 0.8]]}
    fbc = {"ci95_by_round": [[0.2, 0.4], [0.4, 0.55]]}
    verdict = bench_retrain.goals({DEFAULT_WEIGHTING: ours, "filtered_bc": fbc})
    assert verdict == {
        f"{DEFAULT_WEIGHTING}_last_round_above_round_0_disjoint_ci": True,
        f"{DEFAULT_WEIGHTING}_above_filtered_bc_at_round_1_disjoint_ci": False,
    }
    assert bench_retrain.goals({"bc": fbc}) == {}


def test_help_lists_the_flags(monkeypatch, capsys):
    monkeypatch.setattr(sys, "argv", ["srpo-bench-retrain", "--help"])
    with pytest.raises(SystemExit) as exit_info:
        bench_retrain.main()
    assert exit_info.value.code == 0
    text = capsys.readouterr().out
    assert all(f"--{flag}" in text for flag in ("rollouts_per_round", "round_init", "demos"))


def test_rounds_trained_another_way_keep_their_own_folders():
    config = bench_retrain.RetrainBenchConfig
    assert bench_retrain.arm_folder(config(), "filtered_bc") == "filtered_bc"
    assert bench_retrain.arm_folder(config(round_steps=50), "bc") == "bc"  # redone in place
    scratch = config(round_init="scratch", round_steps=8000)
    assert bench_retrain.arm_folder(scratch, "filtered_bc") == "filtered_bc_scratch"
    explore = config(rollout_noise=0.01)
    assert bench_retrain.arm_folder(explore, "awr_state") == "awr_state_noise0.01"


def test_round_train_args_reach_the_rounds_only_in_their_own_folders_and_protocol(tmp_path):
    """--round_train_args change the rounds' srpo-train flags, not the start's (which the runs
    share), and keep their rounds apart from the same arm's without them."""
    flags = ["--layout_balance.enable=true"]
    cfg = bench_retrain.RetrainBenchConfig(round_train_args=flags, train_args=["--batch_size=8"])
    plain = bench_retrain.RetrainBenchConfig(train_args=["--batch_size=8"])
    folder = bench_retrain.arm_folder(cfg, "filtered_bc")
    assert folder.startswith("filtered_bc_r") and folder != bench_retrain.arm_folder(plain, "bc")
    arm = bench_retrain.retrain_config(cfg, "put_apple", 0, "filtered_bc", tmp_path)
    start = bench_retrain.retrain_config(cfg, "put_apple", 0, None, tmp_path)
    assert arm.train_args == ["--batch_size=8", *flags]
    assert start.train_args == ["--batch_size=8"]
    assert bench_retrain.protocol(cfg)["round_train_args"] == flags
    assert "round_train_args" not in bench_retrain.protocol(plain)
    with pytest.raises(ValueError, match="--round_steps"):
        bench_retrain.validate(bench_retrain.RetrainBenchConfig(round_train_args=["--steps=5"]))


def test_bad_rollout_noise_is_refused_before_any_work():
    for noise in (-0.01, float("nan")):
        with pytest.raises(ValueError, match="--rollout_noise must be >= 0"):
            bench_retrain.validate(bench_retrain.RetrainBenchConfig(rollout_noise=noise))


def test_tries_per_layout_cover_fewer_fresh_layouts_each_round_several_times():
    """--rollout_tries=4: a round's 100 rollouts are 25 fresh layouts tried 4 times (srpo-eval's
    --tries_per_layout), no layout reused across rounds, in their own folders and protocol."""
    cfg = bench_retrain.RetrainBenchConfig(rollout_noise=0.01, rollout_tries=4)
    bench_retrain.validate(cfg)
    assert bench_retrain.rollout_seeds(cfg, 1) == range(300_000, 300_025)
    assert bench_retrain.rollout_seeds(cfg, 2) == range(300_025, 300_050)
    assert bench_retrain.arm_folder(cfg, "filtered_bc") == "filtered_bc_noise0.01_tries4"
    assert bench_retrain.protocol(cfg)["rollout_tries"] == 4
    assert "rollout_tries" not in bench_retrain.protocol(bench_retrain.RetrainBenchConfig())
    bad = [({"rollout_tries": 3}, "not a multiple of --rollout_tries=3"),
           ({"rollout_tries": 0}, "--rollout_tries must be >= 1")]  # fmt: skip
    for overrides, message in bad:
        with pytest.raises(ValueError, match=message):
            bench_retrain.validate(
                bench_retrain.RetrainBenchConfig(**{"rollout_noise": 0.01, **overrides})
            )
    with pytest.raises(ValueError, match="--rollout_tries=4 needs --rollout_noise"):
        bench_retrain.validate(bench_retrain.RetrainBenchConfig(rollout_tries=4))


def test_round_diagnostics_say_what_each_round_kept_and_added(tmp_path):
    def eval_info(name: str, episodes: list[tuple[int, bool, int, str]]) -> str:
        path = tmp_path / name / "eval" / "eval_info.json"
        path.parent.mkdir(parents=True)
        rows = [{"seed": s, "success": ok, "length": n, "final_stage": stage}
                for s, ok, n, stage in episodes]  # fmt: skip
        path.write_text(json.dumps({"per_episode": rows}))
        return str(path)

    start = eval_info(
        "start", [(1, True, 60, "placed"), (2, True, 70, "placed"), (3, False, 200, "start")]
    )
    held_out = eval_info(
        "round1", [(1, False, 200, "lifted"), (2, True, 90, "placed"), (3, True, 80, "placed")]
    )
    rolled = [(7, True, 100, "placed"), (7, True, 120, "placed"), (8, False, 200, "start")]
    eval_info("rollouts", [*rolled, (9, True, 110, "placed")])
    rounds = [
        {"eval": {"eval_info": start}, "sources": []},
        {"eval": {"eval_info": held_out}, "sources": [str(tmp_path / "rollouts" / "dataset")]},
    ]
    heldout = [bench_retrain.read_eval_info(row["eval"]["eval_info"]) for row in rounds]
    d = bench_retrain.round_diagnostics(rounds, heldout)
    assert d["start_layouts_still_solved_by_round"] == [2, 1]  # layout 2 kept, 1 lost
    assert d["heldout_failure_stages_by_round"] == [{"start": 1}, {"lifted": 1}]
    assert d["rollout_layouts_with_success_by_round"] == [None, 2]  # layouts 7 and 9
    assert d["rollout_success_steps_by_round"] == [None, pytest.approx(110.0)]
