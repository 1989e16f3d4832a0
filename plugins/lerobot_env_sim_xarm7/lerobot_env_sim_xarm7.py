"""LeRobot plugin: importing it registers the `sim_xarm7` env type and the sim's gymnasium ids.

LeRobot's scripts import it by its distribution name before they parse the command line, so
`lerobot-eval --env.type=sim_xarm7 --env.task=put_apple ...` needs no `--env.discover_packages_path`.
"""

try:
    from sim_xarm7.lerobot_env import ENV_TYPE, SimXArm7EnvConfig
except ModuleNotFoundError as error:
    if (error.name or "").partition(".")[0] != "sim_xarm7":
        raise
    raise ModuleNotFoundError(
        "lerobot_env_sim_xarm7 is installed but the sim_xarm7 package it registers is not "
        "importable: install srpo-lerobot (`make venv` in its clone) or "
        "`pip uninstall lerobot_env_sim_xarm7`",
        name=error.name,
    ) from error

__all__ = ["ENV_TYPE", "SimXArm7EnvConfig"]
