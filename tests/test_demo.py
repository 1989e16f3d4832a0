"""srpo-demo's plan: the real commands, the seed, the arms against both baselines (the reuse
rule itself is tested in test_stages.py)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from srpo_lerobot.pipelines.demo import DemoConfig, plan
from srpo_lerobot.training.weighting import DEFAULT_WEIGHTING


def test_plan_runs_every_command_of_the_pipeline_with_the_seed(tmp_path: Path) -> None:
    stages = plan(DemoConfig(output_dir=tmp_path, seed=7))
    commands = [s.command[0] for s in stages]
    assert commands == [
        "srpo-record",
        "srpo-score",
        "srpo-train",
        "srpo-eval",
        "srpo-train",
        "srpo-eval",
        "srpo-train",
        "srpo-eval",
        "srpo-viz",
    ]
    assert all("--seed=7" in s.command for s in stages)
    weightings = [a for s in stages for a in s.command if a.startswith("--weighting=")]
    assert weightings == [
        f"--weighting={DEFAULT_WEIGHTING}",
        "--weighting=filtered_bc",
        "--weighting=bc",
    ]
    for stage in stages:
        assert all(name in {s.name for s in stages} for name in stage.upstream)


def test_missing_recipe_is_refused_before_force_clears_the_outputs(tmp_path: Path) -> None:
    out = tmp_path / "out"
    out.mkdir()
    (out / "report.md").write_text("an earlier run")
    result = subprocess.run(
        [sys.executable, "-m", "srpo_lerobot.scripts.demo", f"--output_dir={out}", "--force=true",
         f"--policy_recipe={tmp_path / 'missing.yaml'}"],
        capture_output=True, text=True, check=False,
    )  # fmt: skip
    assert result.returncode != 0
    assert "recipe not found" in result.stderr and "missing.yaml" in result.stderr
    assert (out / "report.md").read_text() == "an earlier run"
