"""Sim speed: physics steps/s, render fps per camera and control steps/s with both cameras.

`measure_speed` is what bench scripts call (one process, one core); the CLI prints the same
JSON: `python -m sim_xarm7.bench --task put_apple --image_size 96 --steps 100 --seed 0`.
"""

import json
import os
import platform
import time
from dataclasses import dataclass
from pathlib import Path

import draccus
import mujoco
import numpy as np

from sim_xarm7.env import XArm7Env
from sim_xarm7.experts import make_expert
from sim_xarm7.model import CAMERAS
from srpo_lerobot.utils.atomic_files import write_json_atomically


@dataclass
class SimBenchConfig:
    task: str = "put_apple"
    image_size: int = 96
    fps: int = 10
    steps: int = 100  # control steps timed (the clean expert drives the arm; resets when done)
    seed: int = 0
    output: Path | None = None  # also write the JSON here (atomically)


def measure_speed(
    task: str = "put_apple", image_size: int = 96, fps: int = 10, steps: int = 100, seed: int = 0
) -> dict:
    """Time one env on this process: physics, each camera, and full control steps.

    Rates are per wall-clock second and, because the cores are shared, also per CPU second of
    this process (all its threads, so llvmpipe's render threads count): the latter is what the
    same work costs on an otherwise idle core.
    """
    if steps < 1:
        raise ValueError(f"steps must be >= 1, got {steps}")
    env = XArm7Env(task, image_size=image_size, fps=fps)
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    expert = make_expert(env, "clean", rng)
    step_wall = step_cpu = expert_wall = 0.0
    episodes = 1
    render = dict.fromkeys(CAMERAS, 0.0)
    for _ in range(steps):
        start = time.perf_counter()
        action = expert.act(obs)
        expert_wall += time.perf_counter() - start
        start, start_cpu = time.perf_counter(), time.process_time()
        obs, _, terminated, truncated, _ = env.step(action)
        step_wall += time.perf_counter() - start
        step_cpu += time.process_time() - start_cpu
        for camera in CAMERAS:  # each camera once more on its own, for per-camera fps
            start = time.perf_counter()
            env.render_camera(camera)
            render[camera] += time.perf_counter() - start
        if terminated or truncated:
            obs, _ = env.reset(seed=seed + episodes)
            expert = make_expert(env, "clean", rng)
            episodes += 1
    env.close()
    return {
        "task": task,
        "image_size": image_size,
        "fps": fps,
        "control_steps": steps,
        "physics_timestep_s": env.model.opt.timestep,
        "substeps_per_control_step": env.n_substeps,
        "physics_steps_per_s": steps * env.n_substeps / env.physics_seconds,
        "render_fps": {camera: steps / seconds for camera, seconds in render.items()},
        "control_steps_per_s": steps / step_wall,
        "realtime_factor": steps / step_wall / fps,
        "control_steps_per_cpu_s": steps / step_cpu,
        "realtime_factor_per_cpu_s": steps / step_cpu / fps,
        "expert_act_ms": 1000 * expert_wall / steps,
        "seed": seed,
        "machine": {
            "cpu_count": os.cpu_count(),
            "platform": platform.platform(),
            "mujoco": mujoco.__version__,
            "gl": os.environ.get("MUJOCO_GL", ""),
            "load_average_1min": os.getloadavg()[0],  # other processes sharing the cores
        },
    }


@draccus.wrap()
def main(cfg: SimBenchConfig) -> None:
    result = measure_speed(cfg.task, cfg.image_size, cfg.fps, cfg.steps, cfg.seed)
    result["command"] = (
        f"python -m sim_xarm7.bench --task {cfg.task} --image_size {cfg.image_size} --fps {cfg.fps}"
        f" --steps {cfg.steps} --seed {cfg.seed}"
    )
    if cfg.output is not None:
        write_json_atomically(cfg.output, result)
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
