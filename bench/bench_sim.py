"""Sim benchmark -> bench/results/sim.json.

Measures, on this machine: physics steps/s and rendered frames/s per camera for every task at
the dataset resolution (one process), srpo-record's throughput with its worker processes as a
multiple of real time (both cameras, paper failure mix, all tasks), and the scripted experts'
success rate per task and mode (the env's detector, no rendering).

    MUJOCO_GL=egl HF_HUB_OFFLINE=1 .venv/bin/python bench/bench_sim.py --seed=0
"""

import multiprocessing
import os
import platform
import resource
import shlex
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path

import draccus
import mujoco
import numpy as np

from sim_xarm7.bench import measure_speed
from sim_xarm7.env import XArm7Env
from sim_xarm7.experts import MODES, make_expert
from sim_xarm7.tasks import TASKS
from srpo_lerobot.datasets.recording import RecordConfig, RecordDatasetConfig, record
from srpo_lerobot.utils.atomic_files import write_json_atomically
from srpo_lerobot.utils.machine import device_description

RECORD_GOAL_REALTIME_FACTOR = 3.0  # issue 3: recording at least 3x real time with both cameras


@dataclass
class BenchSimConfig:
    image_size: int = 96
    fps: int = 10
    # Control steps timed per task for physics / render speed.
    speed_steps: int = 100
    # Episodes recorded (all tasks, round-robin) for the recording throughput.
    record_episodes: int = 20
    num_workers: int = 2
    # Expert episodes per (task, mode) for the success rates.
    expert_episodes: int = 4
    seed: int = 0
    output: Path = Path("bench/results/sim.json")


def expert_outcome(task: str, mode: str, seed: int, fps: int) -> tuple[bool, int]:
    """Run one scripted episode without cameras; (detector success at the end, control steps)."""
    env = XArm7Env(task, fps=fps, render_mode=None)
    obs, _ = env.reset(seed=seed)
    expert = make_expert(env, mode, np.random.default_rng(seed))
    success, steps, done = False, 0, False
    while not done and steps < TASKS[task].max_episode_steps(fps):
        obs, _, done, _, info = env.step(expert.act(obs))
        success, steps = bool(info["is_success"]), steps + 1
    env.close()
    return success, steps


def expert_success_rates(cfg: BenchSimConfig) -> dict[str, dict[str, dict]]:
    """Success rate of each task's expert in each mode it supports, over cfg.expert_episodes seeds."""
    cells = [(t, m) for t in sorted(TASKS) for m in MODES if m in TASKS[t].supported_modes]
    jobs = [
        (task, mode, int(np.random.default_rng([cfg.seed, i, k]).integers(2**31 - 1)), cfg.fps)
        for i, (task, mode) in enumerate(cells)
        for k in range(cfg.expert_episodes)
    ]
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max(1, cfg.num_workers), mp_context=context) as pool:
        outcomes = list(pool.map(expert_outcome, *zip(*jobs, strict=True)))
    rates: dict[str, dict[str, dict]] = {}
    for (task, mode, _, _), (success, steps) in zip(jobs, outcomes, strict=True):
        cell = rates.setdefault(task, {}).setdefault(
            mode, {"episodes": 0, "successes": 0, "steps": []}
        )
        cell["episodes"] += 1
        cell["successes"] += int(success)
        cell["steps"].append(steps)
    for modes in rates.values():
        for cell in modes.values():
            cell["success_rate"] = cell["successes"] / cell["episodes"]
            cell["mean_steps"] = float(np.mean(cell.pop("steps")))
    return rates


def cpu_seconds() -> float:
    """CPU time of this process and its reaped children (the finished simulation workers)."""
    usage = [resource.getrusage(who) for who in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN)]
    return sum(u.ru_utime + u.ru_stime for u in usage)


def recording_throughput(cfg: BenchSimConfig) -> dict:
    """srpo-record on all tasks with the paper mix into a throwaway dataset.

    Besides wall time (what this machine gave us, other users included), reports the CPU time it
    took: simulated seconds per (CPU seconds / cores) is the rate on that many otherwise idle cores.
    """
    import srpo_lerobot.datasets.checkpointed_dataset  # noqa: F401  (LeRobot's import is not recording work)

    cores = min(os.cpu_count() or 1, max(1, cfg.num_workers))
    with tempfile.TemporaryDirectory(prefix="bench_sim_") as tmp:
        record_cfg = RecordConfig(
            task="all",
            num_episodes=cfg.record_episodes,
            dataset=RecordDatasetConfig(root=Path(tmp) / "dataset"),
            image_size=cfg.image_size,
            fps=cfg.fps,
            seed=cfg.seed,
            num_workers=cfg.num_workers,
        )
        cpu_before = cpu_seconds()
        summary = record(record_cfg)
        cpu = cpu_seconds() - cpu_before
    simulated_s = summary["frames_recorded"] / cfg.fps
    return summary | {
        "cpu_s": cpu,
        "cores": cores,
        "realtime_factor_on_idle_cores": simulated_s / (cpu / cores),
    }


@draccus.wrap()
def main(cfg: BenchSimConfig) -> None:
    os.environ.setdefault("MUJOCO_GL", "egl")
    os.environ.setdefault("SVT_LOG", "1")
    start, load_at_start = time.perf_counter(), os.getloadavg()[0]
    speed = {
        task: measure_speed(task, cfg.image_size, cfg.fps, cfg.speed_steps, cfg.seed)
        for task in sorted(TASKS)
    }
    recording = recording_throughput(cfg)
    experts = expert_success_rates(cfg)
    result = {
        "command": "MUJOCO_GL=egl HF_HUB_OFFLINE=1 .venv/bin/python bench/bench_sim.py "
        + " ".join(shlex.quote(arg) for arg in sys.argv[1:]),
        "config": {k: str(v) if isinstance(v, Path) else v for k, v in asdict(cfg).items()},
        "machine": {
            "cpu_count": os.cpu_count(),
            # Other work on the machine slows every figure here; these say how busy it was.
            "load_average_1min_at_start": load_at_start,
            "load_average_1min_at_end": os.getloadavg()[0],
            "platform": platform.platform(),
            "mujoco": mujoco.__version__,
            "gl": os.environ.get("MUJOCO_GL", ""),
            "device": device_description("cpu"),
        },
        "record_realtime_factor": recording["realtime_factor"],
        "record_goal_realtime_factor": RECORD_GOAL_REALTIME_FACTOR,
        "record_meets_goal": recording["realtime_factor"] >= RECORD_GOAL_REALTIME_FACTOR,
        # The same run from its CPU time: the rate on idle cores (an upper bound: assumes the
        # work spreads evenly over them).
        "record_realtime_factor_on_idle_cores": recording["realtime_factor_on_idle_cores"],
        "record": {k: v for k, v in recording.items() if k != "root"},
        "physics_steps_per_s": {task: s["physics_steps_per_s"] for task, s in speed.items()},
        "render_fps_per_camera": {task: s["render_fps"] for task, s in speed.items()},
        "speed": speed,
        "expert_success": experts,
        "bench_wall_s": time.perf_counter() - start,
    }
    write_json_atomically(cfg.output, result)
    print(f"wrote {cfg.output}: record_realtime_factor={result['record_realtime_factor']:.2f}")


if __name__ == "__main__":
    main()
