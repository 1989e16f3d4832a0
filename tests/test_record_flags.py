"""srpo-record takes lerobot-record's spellings where the meaning is the same."""

import sys

import draccus
import pytest

from srpo_lerobot.datasets.recording import RecordConfig
from srpo_lerobot.scripts.record import LEROBOT_SPELLINGS, from_lerobot_spellings, main


def parse(args: list[str]) -> RecordConfig:
    return draccus.parse(RecordConfig, args=from_lerobot_spellings(args))


def test_lerobot_spellings_parse_as_the_project_flags():
    lerobot = parse(
        [
            "--dataset.single_task=put_pear,select_card",
            "--dataset.num_episodes",
            "7",
            "--dataset.fps=20",
        ]
    )
    project = parse(["--task=put_pear,select_card", "--num_episodes=7", "--fps=20"])
    assert lerobot == project
    assert (lerobot.task, lerobot.num_episodes, lerobot.fps) == ("put_pear,select_card", 7, 20)
    assert parse(["--dataset.single_task", "all"]).task == "all"


def test_other_flags_pass_through_unchanged():
    args = ["--dataset.root=/tmp/x", "--dataset.repo_id", "local/x", "--seed=3", "--resume=true"]
    assert from_lerobot_spellings(args) == args


def test_an_instruction_as_single_task_explains_the_difference(monkeypatch, tmp_path):
    monkeypatch.setattr(
        sys,
        "argv",
        [
            "srpo-record",
            "--dataset.single_task=Put the apple in the plate",
            f"--dataset.root={tmp_path / 'x'}",
        ],
    )
    with pytest.raises(SystemExit) as error:
        main()
    message = str(error.value)
    assert "single_task is a language instruction" in message
    assert "give a task name" in message and "put_apple" in message
    assert not (tmp_path / "x").exists()


@pytest.mark.parametrize(("lerobot_flag", "flag"), list(LEROBOT_SPELLINGS.items()))
def test_both_spellings_of_one_option_are_refused(lerobot_flag, flag):
    value = "put_apple" if flag == "--task" else "5"
    with pytest.raises(ValueError, match=f"{flag} and {lerobot_flag} are the same option"):
        from_lerobot_spellings([f"{flag}={value}", f"{lerobot_flag}={value}"])
