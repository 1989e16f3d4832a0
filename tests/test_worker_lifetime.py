"""Workers die with their parent: `kill -9` of srpo-record or srpo-eval, after their simulation
workers started, leaves no process of theirs behind (issue 29: a blocked record worker stayed at
~300 MB, eval's forkserver and workers at 1.2 GB)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import psutil
from test_eval import STATE_INPUTS, save_tiny_act

REPO = Path(__file__).resolve().parents[1]


def start(module: str, *args: str) -> subprocess.Popen:
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]),
        "OMP_NUM_THREADS": "1",
    }
    return subprocess.Popen(
        [sys.executable, "-m", module, *args],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )


def alive(processes: list[psutil.Process]) -> list[psutil.Process]:
    """Those still running; a zombie (dead, waiting for a reaper) counts as gone."""
    running = []
    for process in processes:
        try:
            if process.status() != psutil.STATUS_ZOMBIE:
                running.append(process)
        except psutil.NoSuchProcess:
            pass
    return running


def kill_once_workers_run(parent: subprocess.Popen, workers: int, timeout: float = 90.0) -> None:
    """Wait for `workers` descendants (the sim workers) to be up and busy, then `kill -9` the
    parent and require every descendant gone within five seconds."""
    me = psutil.Process(parent.pid)
    deadline = time.monotonic() + timeout
    descendants: list[psutil.Process] = []
    while time.monotonic() < deadline and parent.poll() is None:
        descendants = alive(me.children(recursive=True))
        if len(descendants) >= workers:
            break
        time.sleep(0.2)
    assert parent.poll() is None, f"the command exited early (rc {parent.returncode})"
    assert len(descendants) >= workers, f"only {len(descendants)} workers started"
    time.sleep(3.0)  # the workers import the sim and start working
    descendants = alive(me.children(recursive=True))
    assert len(descendants) >= workers and parent.poll() is None
    parent.send_signal(signal.SIGKILL)
    parent.wait()
    deadline = time.monotonic() + 5.0
    while alive(descendants) and time.monotonic() < deadline:
        time.sleep(0.1)
    survivors = alive(descendants)
    for process in survivors:  # do not leak them into the rest of the test run
        process.kill()
    assert not survivors, f"orphans survived the parent's kill -9: {survivors}"


def test_srpo_record_workers_exit_with_it(tmp_path):
    record = start(
        "srpo_lerobot.scripts.record",
        f"--dataset.root={tmp_path / 'data'}",
        "--task=put_apple",
        "--num_episodes=200",
        "--image_size=32",
        "--num_workers=1",
    )
    kill_once_workers_run(record, workers=1)


def test_srpo_eval_workers_exit_with_it(tmp_path):
    checkpoint = save_tiny_act(tmp_path / "pretrained_model", STATE_INPUTS)
    evaluation = start(
        "srpo_lerobot.scripts.eval",
        f"--policy.path={checkpoint}",
        f"--output_dir={tmp_path / 'eval'}",
        "--num_episodes=200",
        "--num_workers=2",
        "--num_videos=0",
    )
    kill_once_workers_run(evaluation, workers=2)
