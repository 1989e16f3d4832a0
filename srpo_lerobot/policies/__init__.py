"""LeRobot policies of this project, one sub-package per policy (configuration / modeling /
processor modules, LeRobot's layout). Importing a sub-package registers it with LeRobot's
factories; from LeRobot's CLIs pass `--policy.discover_packages_path=srpo_lerobot.policies.<name>`.
"""
