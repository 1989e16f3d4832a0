"""srpo-lerobot: offline Self-Referential Policy Optimization on LeRobot."""

__version__ = "0.1.0"
