"""srpo-bench online_layouts: held-out summaries, the training pool, bad flags, run reuse; and the
one-group `srpo-bench online` keeping its stage keys."""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import pytest

from srpo_lerobot.benchmarks import online as bench_online
from srpo_lerobot.benchmarks import online_layouts as bench
from srpo_lerobot.rl.online.configuration import ADDED_SETTINGS, OnlineConfig
from srpo_lerobot.utils.stages import StageRunner

TIMINGS = {"rollout": 2.0, "reward": 0.5, "update": 1.0, "checkpoint": 0.5}


def fake_log(heldout: dict[int, float], rounds: int) -> list[dict]:
    log = []
    for r in range(rounds):
        entry = {
            "round": r,
            "success_rate": 0.5,
            "groups_kept": 3,
            "groups_kept_without_success": 1,
            "clusters": {"put_apple": 2},
            "timings_s": dict(TIMINGS),
        }
        if r in heldout:
            entry["heldout_success"] = heldout[r]
            entry["timings_s"]["heldout"] = 4.0
        log.append(entry)
    return log


def test_summary_reads_heldout_success_at_the_measured_rounds(tmp_path):
    logs = {
        0: fake_log({0: 0.25, 5: 0.75, 10: 0.875}, 11),
        1: fake_log({0: 0.25, 5: 0.875, 10: 0.9375}, 11),
    }
    summary = bench.summarise_layouts(logs)
    assert summary["rounds"] == [0, 5, 10]
    assert summary["heldout_success_by_round"] == [0.25, 0.8125, 0.90625]
    assert summary["rounds_to_80"] == 5 and summary["rounds_to_90"] == 10
    assert summary["by_seed_rounds_to_80"] == [10, 5]
    assert summary["by_seed_rounds_to_90"] == [None, 10]
    assert summary["seconds_per_round"] == {**TIMINGS, "heldout": 4.0}
    assert summary["wall_time_s"] == pytest.approx(2 * (11 * 4.0 + 3 * 4.0))
    results = {"put_apple": {"srpo": summary}, "_meta": {}}
    assert bench.plot_heldout_by_round(results, tmp_path / "p.png", (0.8,)).stat().st_size > 0


def test_training_pool_starts_with_the_demonstrations_layouts():
    pool = bench.training_layouts("put_apple", 0, 3, 10)
    assert pool[:3] == bench.demo_layouts("put_apple", 0, 3) and len(set(pool)) == 10


@pytest.mark.parametrize(
    ("flag", "message"),
    [
        ("--methods=[srpo,ppo]", "unknown \\['ppo'\\]"),
        ("--heldout_layouts=8", ">= 32 held-out layouts"),
        ("--demos=9", "--demos \\(9\\) <= --initial_states \\(8\\)"),
        ("--keep_failed_groups=true", "--keep_failed_groups=.True. is not one of"),
        ("--sft_recipe=policies/nope.yaml", "--sft_recipe=policies/nope.yaml does not exist"),
        ("--heldout_decoding=median", "--heldout_decoding must be one of"),
    ],
)
def test_bad_flags_are_refused_before_anything_runs(monkeypatch, tmp_path, flag, message):
    argv = ["bench", flag, f"--work_dir={tmp_path}"]
    if flag.startswith("--demos"):
        argv.append("--initial_states=8")
    monkeypatch.setattr("sys.argv", argv)
    with pytest.raises(ValueError, match=message):
        bench.main()
    assert not any(tmp_path.iterdir())


def test_a_finished_run_is_reused_only_with_the_same_settings(monkeypatch, tmp_path):
    calls = []

    def fake_run_online(online: OnlineConfig):
        calls.append((online.keep_failed_groups, online.reference_root, online.heldout_seed))
        out = Path(online.output_dir)
        out.mkdir(parents=True, exist_ok=True)
        (out / bench_online.CONFIG_FILE).write_text("{}")
        (out / bench_online.LOG_FILE).write_text(json.dumps(fake_log({0: 0.5}, 1)))

    policy = SimpleNamespace(pretrained_path=tmp_path / "policy")
    monkeypatch.setattr(bench_online, "run_online", fake_run_online)  # the one online stage
    monkeypatch.setattr(bench.PreTrainedConfig, "from_pretrained", lambda path: policy)
    monkeypatch.setattr(bench.OnlineConfig, "__post_init__", lambda self: None)

    def run(name: str, **overrides) -> None:
        runner = StageRunner(tmp_path / "put_apple" / ".stages")
        runner.keys.update({"few_shot": "policy", "demos": "demos", "world_model_front": "wm"})
        cfg = bench.OnlineLayoutsBenchConfig(rounds=1, **overrides)
        refs = tmp_path / "demos" if bench.METHODS[name].fixed_references else None
        bench.run_layouts_method(
            cfg,
            "put_apple",
            policy.pretrained_path,
            tmp_path / "wm",
            refs,
            [1, 2, 3, 4, 5, 6, 7, 8],
            bench.METHODS[name],
            0,
            runner,
            name,
        )

    run("srpo")
    run("srpo")
    assert calls == [("auto", None, 0)]
    run("srpo", keep_failed_groups="never")
    assert calls[-1] == ("never", None, 0) and len(calls) == 2
    run("srpo_fixed_refs")
    assert calls[-1] == ("auto", tmp_path / "demos", 0)
    run("srpo", heldout_decoding="mean")  # the held-out rollouts decode otherwise: redone
    assert calls[-1] == ("auto", None, 0) and len(calls) == 4
    assert policy.greedy_decoding == "mean"


def test_the_one_group_benchmark_keeps_its_stage_keys(monkeypatch):
    """`srpo-bench online` runs with the band alone; the settings added for the batch setting
    are left out of its stage key at those values, so its finished runs are still reused."""
    monkeypatch.setattr(OnlineConfig, "__post_init__", lambda self: None)
    policy = SimpleNamespace(pretrained_path=Path("policy"))
    online = OnlineConfig(policy=policy, keep_failed_groups="never")
    assert not set(bench_online.run_settings(online)) & set(ADDED_SETTINGS)
    online.keep_failed_groups = "auto"
    assert bench_online.run_settings(online)["keep_failed_groups"] == "auto"
