"""The LeRobot plugin distributions in `plugins/`, and a check that they are installed.

LeRobot 0.6.1's scripts (lerobot-train, lerobot-eval, ...) import every installed distribution
whose name starts with `lerobot_env_` / `lerobot_policy_` / ... before they parse the command line
(`lerobot.utils.import_utils.register_third_party_plugins`); `make venv` installs these, so
LeRobot's own commands know the project's env and policies with no `--*.discover_packages_path`.

    python -m srpo_lerobot.utils.lerobot_plugins      # exit 1 with the fix if one is missing
"""

from __future__ import annotations

import importlib.metadata
import importlib.util
import sys

from srpo_lerobot.utils.paths import REPO_ROOT

PLUGINS_DIR = REPO_ROOT / "plugins"

# Distribution (= module) name -> the LeRobot flag it makes work without a discovery flag.
LEROBOT_PLUGINS: dict[str, str] = {
    "lerobot_env_sim_xarm7": "--env.type=sim_xarm7",
    "lerobot_policy_srpo_tokens": "--policy.type=srpo_tokens",
    "lerobot_policy_srpo_flow": "--policy.type=srpo_flow",
}


def missing_lerobot_plugins() -> list[str]:
    """Plugins LeRobot would not import: not installed, or installed from a clone that is gone."""
    missing = []
    for name in LEROBOT_PLUGINS:
        try:
            importlib.metadata.distribution(name)
        except importlib.metadata.PackageNotFoundError:
            missing.append(name)
            continue
        if importlib.util.find_spec(name) is None:
            missing.append(name)
    return missing


def require_lerobot_plugins() -> None:
    """Raise a one-line error naming the missing plugins and the command that installs them."""
    missing = missing_lerobot_plugins()
    if missing:
        needs = ", ".join(f"{LEROBOT_PLUGINS[name]} needs {name}" for name in missing)
        installs = " ".join(f"-e {PLUGINS_DIR / name}" for name in missing)
        raise RuntimeError(
            f"LeRobot's commands will not know this project's env / policies ({needs}): run "
            f"`make venv`, or `pip install --no-deps --no-build-isolation {installs}`"
        )


def main() -> None:
    try:
        require_lerobot_plugins()
    except RuntimeError as error:
        sys.exit(f"error: {error}")
    print("LeRobot plugins installed: " + ", ".join(LEROBOT_PLUGINS))


if __name__ == "__main__":
    main()
