"""The one reuse rule (utils.stages): reuse a finished stage only when its command, recipes and
upstream stages are what they were; continue an interrupted one; start over otherwise."""

from __future__ import annotations

from pathlib import Path

import pytest

from srpo_lerobot.utils import stages as stages_module
from srpo_lerobot.utils.stages import Stage, StageRunner, describe, sim_digest


class Work:
    """A stage body that writes its done file (or fails), counting its runs and their argv."""

    def __init__(self, out: Path, fail: bool = False):
        self.out, self.fail, self.calls = out, fail, []

    def __call__(self, argv: list[str]) -> None:
        self.calls.append(argv)
        self.out.mkdir(parents=True, exist_ok=True)
        (self.out / "partial").touch()
        if self.fail and "--resume=true" not in argv:
            raise RuntimeError("interrupted")
        (self.out / "done.txt").write_text(" ".join(argv))


def stage(tmp_path: Path, name: str = "step", command: list[str] | None = None, **kwargs) -> Stage:
    out = tmp_path / name
    return Stage(name, command or ["cmd", "--a=1"], out / "done.txt", clear=out, **kwargs)


def test_finished_stage_is_reused_only_with_the_same_command(tmp_path: Path) -> None:
    work = Work(tmp_path / "step")
    runner = StageRunner(tmp_path / "state")
    assert not runner.run(stage(tmp_path), work).reused
    assert runner.run(stage(tmp_path), work).reused, "same command, output exists"
    (tmp_path / "step" / "stale.txt").write_text("from the old command")
    assert not runner.run(stage(tmp_path, command=["cmd", "--a=2"]), work).reused
    assert not (tmp_path / "step" / "stale.txt").exists(), "a changed command starts over"
    assert len(work.calls) == 2


def test_a_stage_reruns_when_an_upstream_stage_changed(tmp_path: Path) -> None:
    up, down = Work(tmp_path / "up"), Work(tmp_path / "down")

    def run_both(command: list[str]) -> tuple[bool, bool]:
        runner = StageRunner(tmp_path / "state")  # a fresh process, as a re-run of the command
        first = runner.run(stage(tmp_path, "up", command), up).reused
        return first, runner.run(stage(tmp_path, "down", upstream=["up"]), down).reused

    assert run_both(["record", "--n=1"]) == (False, False)
    assert run_both(["record", "--n=1"]) == (True, True)
    assert run_both(["record", "--n=2"]) == (False, False), "the input it reads changed"
    with pytest.raises(ValueError, match="have not run yet"):
        StageRunner(tmp_path / "state").run(stage(tmp_path, "down", upstream=["up"]), down)


def test_edited_recipe_redoes_the_stage(tmp_path: Path) -> None:
    recipe = tmp_path / "recipe.yaml"
    recipe.write_text("steps: 100\n")
    work = Work(tmp_path / "step")
    command = ["srpo-train", f"--config_path={recipe}"]
    runner = StageRunner(tmp_path / "state")
    assert not runner.run(stage(tmp_path, command=command), work).reused
    assert runner.run(stage(tmp_path, command=command), work).reused
    recipe.write_text("steps: 200\n")
    assert not runner.run(stage(tmp_path, command=command), work).reused, "recipe edited"


def test_a_stage_that_runs_the_sim_redoes_when_the_sim_changes(tmp_path: Path, monkeypatch) -> None:
    sim = tmp_path / "sim"
    (sim / "assets").mkdir(parents=True)
    (sim / "env.py").write_text("STEP = 1\n")
    (sim / "assets" / "scene.xml").write_text("<mujoco/>")
    monkeypatch.setattr(stages_module, "sim_digest", lambda: sim_digest(sim))
    record, train = Work(tmp_path / "record"), Work(tmp_path / "train")

    def run_both() -> tuple[bool, bool]:
        runner = StageRunner(tmp_path / "state")
        first = runner.run(stage(tmp_path, "record", runs_sim=True), record).reused
        return first, runner.run(stage(tmp_path, "train", upstream=["record"]), train).reused

    assert run_both() == (False, False)
    assert run_both() == (True, True)
    (sim / "notes.txt").write_text("not code")  # neither source nor scene: same sim
    assert run_both() == (True, True)
    (sim / "assets" / "scene.xml").write_text("<mujoco><option timestep='0.002'/></mujoco>")
    assert run_both() == (False, False), "the scene changed: the recording and what reads it redo"
    assert run_both() == (True, True)
    key = StageRunner(tmp_path / "state").key(stage(tmp_path, "alone"))
    assert "sim" not in key, "a stage that does not run the sim keeps its key"


def test_the_clones_own_paths_key_a_stage_relative_to_it(tmp_path: Path, monkeypatch) -> None:
    """A recipe of the clone and its venv's python, named with the clone's absolute path, key the
    stage as the same paths in another clone would: moving the clone redoes nothing (the recipe's
    digest still counts)."""
    from srpo_lerobot.utils import paths

    def key_in(clone: Path) -> dict:
        recipe = clone / "policies" / "x.yaml"
        recipe.parent.mkdir(parents=True, exist_ok=True)
        recipe.write_text("steps: 100\n")
        monkeypatch.setattr(paths, "REPO_ROOT", clone)
        command = [f"{clone}/.venv/bin/python", "-m", "train", f"--config_path={recipe}"]
        return StageRunner(tmp_path / "state").key(stage(tmp_path, command=command))

    here, moved = key_in(tmp_path / "clone"), key_in(tmp_path / "moved")
    assert here == moved
    assert here["command"][-1] == "--config_path=policies/x.yaml"
    (tmp_path / "moved" / "policies" / "x.yaml").write_text("steps: 200\n")
    monkeypatch.setattr(paths, "REPO_ROOT", tmp_path / "moved")
    assert (
        StageRunner(tmp_path / "state").key(
            stage(tmp_path, command=[f"--config_path={tmp_path / 'moved' / 'policies' / 'x.yaml'}"])
        )["recipes"]
        != here["recipes"]
    )


def test_interrupted_stage_continues_with_its_resume_arguments(tmp_path: Path) -> None:
    work = Work(tmp_path / "step", fail=True)
    runner = StageRunner(tmp_path / "state")
    resumable = stage(
        tmp_path, resume_argv=["--resume=true"], partial=tmp_path / "step" / "partial"
    )
    with pytest.raises(RuntimeError):
        runner.run(resumable, work)
    result = runner.run(resumable, work)
    assert not result.reused and work.calls[-1] == ["cmd", "--a=1", "--resume=true"]
    assert (tmp_path / "step" / "partial").exists(), "continued, not cleared"
    assert runner.run(resumable, work).reused


def test_force_and_a_missing_output_redo_the_stage(tmp_path: Path) -> None:
    work = Work(tmp_path / "step")
    runner = StageRunner(tmp_path / "state")
    runner.run(stage(tmp_path), work)
    (tmp_path / "step" / "done.txt").unlink()
    assert not runner.run(stage(tmp_path), work).reused, "output gone"
    assert not StageRunner(tmp_path / "state", force=True).run(stage(tmp_path), work).reused
    assert runner.run(stage(tmp_path), work).reused


def test_reused_stage_reports_the_seconds_of_the_run_that_did_the_work(tmp_path: Path) -> None:
    work = Work(tmp_path / "step")
    first = StageRunner(tmp_path / "state").run(stage(tmp_path), work)
    again = StageRunner(tmp_path / "state").run(stage(tmp_path), work)
    assert again.reused and again.seconds == pytest.approx(first.seconds)


def test_in_process_stages_are_described_by_every_argument() -> None:
    assert describe("fit", steps=500, camera="front") == ["fit", "--steps=500", '--camera="front"']
    assert describe("fit", steps=500) != describe("fit", steps=501)


def test_an_option_added_later_keys_a_stage_only_when_set() -> None:
    """A config field marked KEY_WHEN_SET at its default leaves the key the config had before
    the field existed (stored stages stay reusable); set, it changes the key. Unmarked configs
    are described as `asdict` gives them."""
    from dataclasses import asdict, dataclass, field

    from srpo_lerobot.utils.stages import KEY_WHEN_SET

    @dataclass
    class Inner:
        steps: int = 5

    @dataclass
    class Before:
        inner: Inner = field(default_factory=Inner)
        path: Path = Path("out")

    @dataclass
    class After(Before):
        noise: float = field(default=0.0, metadata={KEY_WHEN_SET: True})

    assert describe("eval", config=Before()) == describe("eval", config=asdict(Before()))
    assert describe("eval", config=After()) == describe("eval", config=Before())
    assert describe("eval", config=After(noise=0.01)) != describe("eval", config=Before())
    assert describe("eval", config=After(inner=Inner(6))) != describe("eval", config=After())
