"""LeRobot plugin: importing it registers the `srpo_flow` policy (config, policy class, processors).

LeRobot's scripts import it by its distribution name before they parse the command line, so
`lerobot-train --policy.type=srpo_flow ...` and `lerobot-eval --policy.path=CKPT` (a srpo_flow
checkpoint) need no `--policy.discover_packages_path`.
"""

try:
    from srpo_lerobot.policies.srpo_flow import SRPOFlowConfig
except ModuleNotFoundError as error:
    if (error.name or "").partition(".")[0] != "srpo_lerobot":
        raise
    raise ModuleNotFoundError(
        "lerobot_policy_srpo_flow is installed but the srpo_lerobot package it registers is not "
        "importable: install srpo-lerobot (`make venv` in its clone) or "
        "`pip uninstall lerobot_policy_srpo_flow`",
        name=error.name,
    ) from error

__all__ = ["SRPOFlowConfig"]
