"""LeRobot plugin: importing it registers the `srpo_tokens` policy (config, policy class, processors).

LeRobot's scripts import it by its distribution name before they parse the command line, so
`lerobot-train --policy.type=srpo_tokens ...` and `lerobot-eval --policy.path=CKPT` (a srpo_tokens
checkpoint) need no `--policy.discover_packages_path`.
"""

try:
    from srpo_lerobot.policies.srpo_tokens import SRPOTokensConfig
except ModuleNotFoundError as error:
    if (error.name or "").partition(".")[0] != "srpo_lerobot":
        raise
    raise ModuleNotFoundError(
        "lerobot_policy_srpo_tokens is installed but the srpo_lerobot package it registers is not "
        "importable: install srpo-lerobot (`make venv` in its clone) or "
        "`pip uninstall lerobot_policy_srpo_tokens`",
        name=error.name,
    ) from error

__all__ = ["SRPOTokensConfig"]
