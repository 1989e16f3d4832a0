"""Result files record the machine they ran on, not a constant."""

import os
from pathlib import Path

import torch

from srpo_lerobot.utils.machine import device_description, recipe_torch_device
from srpo_lerobot.utils.paths import POLICY_RECIPES, REPO_ROOT, repo_relative, without_repo_root


def test_device_description_names_this_machine():
    info = device_description()
    assert info["torch_device"] == ("cuda" if torch.cuda.is_available() else "cpu")
    assert info["cpu_count"] == os.cpu_count()
    assert isinstance(info["cpu"], str) and info["cpu"]
    assert info["torch"] == torch.__version__
    if torch.cuda.is_available():
        assert info["gpu"] == torch.cuda.get_device_name()
    else:
        assert info["gpu"] is None
    assert device_description("cpu")["torch_device"] == "cpu"


def test_recipe_torch_device_flag_beats_recipe(tmp_path):
    recipe = POLICY_RECIPES / "act_state_bench.yaml"
    assert recipe_torch_device(recipe, []) == "cpu"
    assert recipe_torch_device(recipe, ["--steps=5", "--policy.device=cuda"]) == "cuda"
    bare = tmp_path / "bare.yaml"
    bare.write_text("policy:\n  type: act\n")
    assert recipe_torch_device(bare, []) is None


def test_result_files_name_recipes_relative_to_the_clone(tmp_path, monkeypatch):
    """A recipe given relative to the working directory or absolute is written relative to the
    clone (no machine's paths in result files); one outside the clone is written as given."""
    recipe = POLICY_RECIPES / "act_state_bench.yaml"
    monkeypatch.chdir(REPO_ROOT)
    assert repo_relative(Path("policies/act_state_bench.yaml")) == "policies/act_state_bench.yaml"
    assert repo_relative(recipe) == "policies/act_state_bench.yaml"
    own = tmp_path / "my_recipe.yaml"
    assert repo_relative(own) == str(own)
    command = f"--policy_recipe={recipe} --dataset_recipe={own}"
    assert (
        without_repo_root(command)
        == f"--policy_recipe=policies/act_state_bench.yaml --dataset_recipe={own}"
    )
