"""rl/online."""
