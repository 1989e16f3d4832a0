"""A MuJoCo xArm7 that stands in for the real arm: model, tasks, scripted experts, envs."""
