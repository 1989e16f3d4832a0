"""LeRobot policies of this project, one sub-package per policy (configuration / modeling /
processor modules, LeRobot's layout). Importing a sub-package registers it with LeRobot's
factories. LeRobot's CLIs import them through the plugin distributions `make venv` installs
(plugins/lerobot_policy_*); without those, pass `--policy.discover_packages_path=srpo_lerobot.policies.<name>`.
"""
