"""What a benchmark ran on: the torch device it computed on and the machine's CPU and GPU.

Result files keep this beside their figures, so a timing can be read against its hardware.
"""

import os
import platform
from pathlib import Path

import torch
import yaml


def cpu_model() -> str:
    """The CPU's model name (/proc/cpuinfo on Linux), else what `platform` knows."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def device_description(torch_device: str | None = None) -> dict:
    """The run's torch device (given, else "cuda" when torch sees a GPU, else "cpu") and the
    machine: CPU model and count, GPU name (None without CUDA) and torch version."""
    has_cuda = torch.cuda.is_available()
    return {
        "torch_device": torch_device or ("cuda" if has_cuda else "cpu"),
        "cpu": cpu_model(),
        "cpu_count": os.cpu_count(),
        "gpu": torch.cuda.get_device_name() if has_cuda else None,
        "torch": torch.__version__,
    }


def recipe_torch_device(recipe: Path, flags: list[str]) -> str | None:
    """The `policy.device` a training run uses: the last `--policy.device=` flag, else the
    recipe's `policy: device:`, else None (LeRobot then picks the best available device)."""
    for flag in reversed(flags):
        if flag.startswith("--policy.device="):
            return flag.split("=", 1)[1]
    recipe_cfg = yaml.safe_load(Path(recipe).read_text()) or {}
    return (recipe_cfg.get("policy") or {}).get("device")
