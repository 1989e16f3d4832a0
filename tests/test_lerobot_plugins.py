"""LeRobot's own parsers find the project's env and policies with no discovery flag (the plugin
distributions in plugins/, installed by `make venv`), and a missing install says what to run."""

import importlib
import importlib.metadata
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from srpo_lerobot.utils import lerobot_plugins
from srpo_lerobot.utils.lerobot_plugins import LEROBOT_PLUGINS, PLUGINS_DIR

# Runs in a fresh interpreter, as lerobot-train / lerobot-eval start: their discovery step, then
# LeRobot's `parser.wrap` on the command line. First with the plugin distributions hidden (the
# types must then be unknown: discovery, not some earlier import, is what registers them).
PARSE_SCRIPT = """
import importlib.metadata, sys
from lerobot.configs import parser
from lerobot.configs.train import TrainPipelineConfig
from lerobot.utils.import_utils import register_third_party_plugins

@parser.wrap()
def parse(cfg: TrainPipelineConfig):
    return cfg

def parse_argv(argv):
    sys.argv = ["lerobot-train", *argv]
    try:
        return parse()
    except SystemExit as exit:
        return f"exit {exit.code}"

every_distribution = importlib.metadata.distributions
importlib.metadata.distributions = lambda: [
    d for d in every_distribution() if not d.metadata["Name"].startswith(("lerobot_env_", "lerobot_policy_"))
]
register_third_party_plugins()
print("HIDDEN", parse_argv(["--dataset.repo_id=local/x", "--env.type=sim_xarm7"]))
importlib.metadata.distributions = every_distribution
register_third_party_plugins()
for policy in ("srpo_tokens", "srpo_flow"):
    cfg = parse_argv(["--dataset.repo_id=local/x", "--env.type=sim_xarm7", "--env.task=select_card",
                      f"--policy.type={policy}", "--policy.push_to_hub=false"])
    print("PARSED", type(cfg.env).__name__, cfg.env.task, type(cfg.policy).__name__)
"""


def test_plugin_table_matches_the_plugin_folders():
    """Every folder in plugins/ is a distribution named as its one module, all in the table."""
    folders = sorted(
        path.name for path in PLUGINS_DIR.iterdir() if (path / "pyproject.toml").is_file()
    )
    assert folders == sorted(LEROBOT_PLUGINS)
    for name in folders:
        project = tomllib.loads((PLUGINS_DIR / name / "pyproject.toml").read_text())
        assert project["project"]["name"] == name
        assert project["tool"]["setuptools"]["py-modules"] == [name]
        assert name.startswith(("lerobot_env_", "lerobot_policy_"))


def test_plugins_are_installed():
    """`make venv` installed them (else LeRobot's commands reject the types); it runs this check."""
    lerobot_plugins.require_lerobot_plugins()
    result = subprocess.run(
        [sys.executable, "-m", "srpo_lerobot.utils.lerobot_plugins"], capture_output=True, text=True
    )
    assert result.returncode == 0 and "lerobot_env_sim_xarm7" in result.stdout, result.stderr


def test_lerobot_parsers_find_env_and_policies_without_a_flag():
    result = subprocess.run(
        [sys.executable, "-c", PARSE_SCRIPT], capture_output=True, text=True, timeout=120
    )
    assert result.returncode == 0, result.stderr[-3000:]
    lines = [line for line in result.stdout.splitlines() if line.startswith(("HIDDEN", "PARSED"))]
    assert lines == [
        "HIDDEN exit 2",
        "PARSED SimXArm7EnvConfig select_card SRPOTokensConfig",
        "PARSED SimXArm7EnvConfig select_card SRPOFlowConfig",
    ], result.stdout + result.stderr[-3000:]
    assert "invalid choice: 'sim_xarm7'" in result.stderr


def test_a_missing_plugin_names_the_fix(monkeypatch):
    real = importlib.metadata.distribution

    def without_env_plugin(name):
        if name == "lerobot_env_sim_xarm7":
            raise importlib.metadata.PackageNotFoundError(name)
        return real(name)

    monkeypatch.setattr(importlib.metadata, "distribution", without_env_plugin)
    assert lerobot_plugins.missing_lerobot_plugins() == ["lerobot_env_sim_xarm7"]
    with pytest.raises(
        RuntimeError, match=r"--env.type=sim_xarm7 needs lerobot_env_sim_xarm7.*make venv"
    ):
        lerobot_plugins.require_lerobot_plugins()


@pytest.mark.parametrize(
    ("plugin", "project_module"),
    [
        ("lerobot_env_sim_xarm7", "sim_xarm7"),
        ("lerobot_policy_srpo_tokens", "srpo_lerobot"),
        ("lerobot_policy_srpo_flow", "srpo_lerobot"),
    ],
)
def test_a_plugin_without_the_project_names_the_fix(monkeypatch, plugin, project_module):
    """A plugin left installed after the project is gone: LeRobot logs this error and goes on."""
    for name in [
        name
        for name in sys.modules
        if name == project_module or name.startswith(f"{project_module}.")
    ]:
        monkeypatch.delitem(sys.modules, name)
    monkeypatch.setitem(sys.modules, project_module, None)
    monkeypatch.delitem(sys.modules, plugin, raising=False)
    monkeypatch.syspath_prepend(str(Path(PLUGINS_DIR / plugin)))
    with pytest.raises(ModuleNotFoundError, match=rf"{plugin} is installed but .*make venv"):
        importlib.import_module(plugin)
