"""srpo-demo's stage bookkeeping: reuse finished stages, resume interrupted ones, redo on change."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from srpo_lerobot.pipelines.demo import DemoConfig, Stage, plan, run_stage


def _stage(tmp_path: Path, script: str, **kwargs) -> Stage:
    """A stage running `python -c script` (the venv's python, found like the real commands)."""
    out = tmp_path / "out"
    return Stage("step", ["python", "-c", script, str(out)], out / "done.txt", **kwargs)


WRITE_DONE = "import sys, pathlib; p = pathlib.Path(sys.argv[1]); p.mkdir(exist_ok=True); (p / 'done.txt').write_text(' '.join(sys.argv[2:]))"


def test_finished_stage_is_reused_and_redone_when_its_inputs_changed(tmp_path: Path) -> None:
    stage = _stage(tmp_path, WRITE_DONE)
    state = tmp_path / "state"
    assert run_stage(stage, state, inputs_changed=False) is not None
    assert run_stage(stage, state, inputs_changed=False) is None, "same command, output exists"
    assert run_stage(stage, state, inputs_changed=True) is not None, "an input stage re-ran"


def test_changed_command_clears_the_old_output(tmp_path: Path) -> None:
    state = tmp_path / "state"
    run_stage(_stage(tmp_path, WRITE_DONE, clear=tmp_path / "out"), state, inputs_changed=False)
    (tmp_path / "out" / "stale.txt").write_text("from the old recipe")
    changed = _stage(tmp_path, WRITE_DONE + "  # new recipe", clear=tmp_path / "out")
    assert run_stage(changed, state, inputs_changed=False) is not None
    assert not (tmp_path / "out" / "stale.txt").exists()


def test_edited_recipe_redoes_the_stage(tmp_path: Path) -> None:
    recipe = tmp_path / "recipe.yaml"
    recipe.write_text("steps: 100\n")
    stage = _stage(tmp_path, WRITE_DONE)
    stage.argv.append(f"--config_path={recipe}")
    state = tmp_path / "state"
    assert run_stage(stage, state, inputs_changed=False) is not None
    assert run_stage(stage, state, inputs_changed=False) is None, "same recipe, output exists"
    recipe.write_text("steps: 200\n")
    assert run_stage(stage, state, inputs_changed=False) is not None, "the recipe was edited"


def test_interrupted_stage_resumes_with_its_resume_flag(tmp_path: Path) -> None:
    state = tmp_path / "state"
    partial = tmp_path / "out" / "partial"
    crash = "import sys, pathlib; p = pathlib.Path(sys.argv[1]); p.mkdir(exist_ok=True); (p / 'partial').touch(); sys.exit(0 if sys.argv[2:] else 1)"
    stage = _stage(tmp_path, crash, resume_argv=["--resume=true"], partial=partial)
    with pytest.raises(SystemExit, match="stage 'step' failed"):
        run_stage(stage, state, inputs_changed=False)
    # The re-run gets --resume=true (the script then exits 0) and records the stage as finished.
    stage.done_file = partial
    assert run_stage(stage, state, inputs_changed=False) is not None
    assert run_stage(stage, state, inputs_changed=False) is None


def test_plan_runs_every_command_of_the_pipeline_with_the_seed(tmp_path: Path) -> None:
    stages = plan(DemoConfig(output_dir=tmp_path, seed=7))
    commands = [s.argv[0] for s in stages]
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
    assert all("--seed=7" in s.argv for s in stages)
    weightings = [a for s in stages for a in s.argv if a.startswith("--weighting=")]
    assert weightings == ["--weighting=awr_state", "--weighting=awr", "--weighting=bc"]
    for stage in stages:
        assert all(name in {s.name for s in stages} for name in stage.inputs)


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
