"""srpo-bench regimes: one srpo-bench policy run per regime recipe, collected into one schema."""

from __future__ import annotations

import json
import sys

import pytest

from srpo_lerobot.benchmarks import regimes


def test_each_regime_runs_the_policy_bench_on_its_recipe_in_its_own_work_dir(tmp_path):
    cfg = regimes.RegimesBenchConfig(work_dir=tmp_path, tasks=["put_apple"], arms=["bc", "awr"])
    scarce = regimes.policy_bench_args(cfg, "scarce")
    assert scarce[0] == "policy"
    assert f"--dataset_recipe={regimes.REGIMES['scarce']}" in scarce
    assert f"--work_dir={tmp_path / 'scarce'}" in scarce
    assert "--tasks=[put_apple]" in scarce and "--arms=[bc,awr]" in scarce
    paper = regimes.policy_bench_args(cfg, "paper_mix")
    assert not any(a.startswith("--dataset_recipe=") for a in paper), "srpo-record's default mix"
    assert all(recipe is None or recipe.is_file() for recipe in regimes.REGIMES.values())


def test_results_keep_the_schema_and_make_a_table_and_a_plot(tmp_path):
    arm = {
        "success_rate": 0.5,
        "ci95": [0.3, 0.7],
        "n_episodes": 20,
        "seeds": [0, 1],
        "mean_steps_to_success": 61.5,
        "wall_time_s": 9.0,
        "command": "srpo-bench policy ...",
    }
    policy_file = {
        "put_apple": {"bc": arm, "awr": {**arm, "mean_steps_to_success": None}},
        "_meta": {},
    }
    results = {"scarce": regimes.collect(policy_file, ["bc", "awr", "rabc"])}
    assert set(results["scarce"]["put_apple"]) == {"bc", "awr"}
    assert set(results["scarce"]["put_apple"]["bc"]) == set(regimes.ARM_KEYS)
    table = regimes.markdown(results)
    assert "| scarce | put_apple | bc | 50.0% [30.0%, 70.0%] | 20 | 61.5 |" in table
    assert "| scarce | put_apple | awr | 50.0% [30.0%, 70.0%] | 20 | - |" in table
    png = regimes.plot_regimes(results, tmp_path / "regimes.png")
    assert png.read_bytes()[:4] == b"\x89PNG"


def test_unknown_regime_is_refused(tmp_path, monkeypatch):
    monkeypatch.setattr(sys, "argv", ["x", "--regimes=[clean_only]", f"--work_dir={tmp_path}"])
    with pytest.raises(ValueError, match="clean_only"):
        regimes.main()
    assert not any(tmp_path.iterdir())


def test_goals_compare_the_default_with_filtered_bc_per_regime():
    def arm(rate, lo, hi, steps):
        return {"success_rate": rate, "ci95": [lo, hi], "mean_steps_to_success": steps}

    default = regimes.DEFAULT_WEIGHTING
    results = {
        "scarce": {
            "put_apple": {default: arm(0.8, 0.7, 0.9, 90), "filtered_bc": arm(0.5, 0.4, 0.6, 90)},
            "select_card": {default: arm(0.6, 0.5, 0.7, 90), "filtered_bc": arm(0.5, 0.4, 0.6, 90)},
        },
        "operator": {
            "put_apple": {
                default: arm(0.8, 0.7, 0.9, 80),
                "filtered_bc": arm(0.85, 0.75, 0.9, 100),
            },
            "select_card": {
                default: arm(0.7, 0.6, 0.8, 79),
                "filtered_bc": arm(0.9, 0.8, 0.95, 100),
            },
        },
        "paper_mix": {"put_apple": {default: arm(0.9, 0.8, 0.95, 80)}},
    }
    verdict = regimes.goals(results)
    assert verdict["scarce"]["put_apple"] == {f"{default}_above_filtered_bc_disjoint_ci": True}
    assert verdict["scarce"]["select_card"] == {f"{default}_above_filtered_bc_disjoint_ci": False}
    name = f"{default}_steps_at_most_0.8x_filtered_bc_and_success_not_below"
    assert verdict["operator"]["put_apple"] == {name: True}
    assert verdict["operator"]["select_card"] == {name: False}  # faster, but less sure
    assert "paper_mix" not in verdict
    # another weighting beside the default is judged by the same goals, under its own name
    results["scarce"]["put_apple"]["awr_prefix"] = arm(0.7, 0.65, 0.75, 60)
    results["operator"]["put_apple"]["awr_pace"] = arm(0.8, 0.7, 0.9, 81)
    verdict = regimes.goals(results)
    assert verdict["scarce"]["put_apple"] == {
        f"{default}_above_filtered_bc_disjoint_ci": True,
        "awr_prefix_above_filtered_bc_disjoint_ci": True,
    }
    pace = "awr_pace_steps_at_most_0.8x_filtered_bc_and_success_not_below"
    assert verdict["operator"]["put_apple"] == {name: True, pace: False}  # 81 > 0.8 x 100


def test_a_later_run_keeps_the_other_regimes_with_their_commands(tmp_path):
    output = tmp_path / "regimes.json"
    first, _, _ = regimes.merge_with_earlier(output, {"scarce": {"put_apple": {}}}, "cmd scarce")
    meta = {"commands": {"scarce": "cmd scarce"}, "analysis": {"scarce": {"a": 1}}}
    output.write_text(json.dumps({**first, "_meta": meta}))
    merged, commands, analysis = regimes.merge_with_earlier(
        output, {"operator": {"put_apple": {}}}, "cmd op", {"operator": {"b": 2}}
    )
    assert set(merged) == {"scarce", "operator"}
    assert commands == {"scarce": "cmd scarce", "operator": "cmd op"}
    assert analysis == {"scarce": {"a": 1}, "operator": {"b": 2}}
