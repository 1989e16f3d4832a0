"""Which policy recipes lerobot-train's own parser accepts: policies/README.md's table, measured."""

import re
import sys
from pathlib import Path

import pytest
import yaml
from lerobot.configs import parser
from lerobot.configs.train import TrainPipelineConfig
from lerobot.utils.import_utils import register_third_party_plugins

from srpo_lerobot.utils.paths import POLICY_RECIPES

register_third_party_plugins()  # as lerobot-train starts: the srpo_* policy types


@parser.wrap()
def parse_train_config(cfg: TrainPipelineConfig) -> TrainPipelineConfig:
    return cfg


def lerobot_train_refuses(recipe: Path, monkeypatch, capsys) -> set[str]:
    """The fields lerobot-train's parser refuses in `recipe` (empty: it parses)."""
    monkeypatch.setattr(
        sys, "argv", ["lerobot-train", f"--config_path={recipe}", "--dataset.repo_id=local/x"]
    )
    capsys.readouterr()
    try:
        cfg = parse_train_config()
    except SystemExit:
        error = capsys.readouterr().err
        match = re.search(r"The fields (.*) are not valid for TrainPipelineConfig", error)
        assert match, error[-2000:]
        return set(re.findall(r"`([^`]+)`", match[1]))
    assert isinstance(cfg, TrainPipelineConfig)
    return set()


def readme_table() -> dict[str, tuple[str, set[str]]]:
    rows = {}
    for line in (POLICY_RECIPES / "README.md").read_text().splitlines():
        cells = [cell.strip() for cell in line.strip().strip("|").split("|")]
        if len(cells) == 3 and cells[0].endswith(".yaml"):
            fields = {
                field.strip() for field in cells[2].split(",") if field.strip() not in ("", "-")
            }
            rows[cells[0]] = (cells[1], fields)
    return rows


RECIPES = sorted(POLICY_RECIPES.glob("*.yaml"))


def test_the_table_lists_every_recipe():
    assert sorted(readme_table()) == [recipe.name for recipe in RECIPES]


@pytest.mark.parametrize("recipe", RECIPES, ids=lambda path: path.stem)
def test_readme_says_what_lerobot_train_makes_of_the_recipe(recipe, monkeypatch, capsys, tmp_path):
    verdict, fields = readme_table()[recipe.name]
    refused = lerobot_train_refuses(recipe, monkeypatch, capsys)
    assert (verdict, fields) == ("no" if refused else "yes", refused)
    # Without the srpo-train-only fields the rest is lerobot-train's.
    lerobot_part = {
        key: value
        for key, value in yaml.safe_load(recipe.read_text()).items()
        if key not in refused
    }
    copy = tmp_path / recipe.name
    copy.write_text(yaml.safe_dump(lerobot_part))
    assert lerobot_train_refuses(copy, monkeypatch, capsys) == set()
