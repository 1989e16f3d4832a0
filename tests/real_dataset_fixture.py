"""A "real-looking" robot dataset, written with LeRobot's own writer, for the own-dataset path.

Not what srpo-record writes: 30 fps, 480x640 h264 video under the bare key `image`, `state` /
`actions` float vectors, no environment state, no success labels (optionally a `next.reward`
column), and a LeRobot v2.1 variant (the layout of older hub datasets). The picture is a rendered
blob that moves to a goal in successful episodes and stalls halfway in failed ones, so encoders
have something to tell apart.

    python tests/real_dataset_fixture.py OUT_DIR --episodes=50 --frames=400     # benchmark data
"""

from __future__ import annotations

import argparse
import functools
import json
import shutil
from pathlib import Path

import numpy as np
import pandas as pd

FPS = 30
HEIGHT, WIDTH = 480, 640
STATE_DIM = 14
CAMERA = "image"
TASK = "fold the towel"


def is_success(episode: int) -> bool:
    """The fixture's ground truth (never written into the dataset): even episodes succeed."""
    return episode % 2 == 0


@functools.lru_cache(maxsize=4)
def _background(height: int, width: int) -> np.ndarray:
    ys = np.arange(height, dtype=np.float32)[:, None]
    xs = np.arange(width, dtype=np.float32)[None, :]
    frame = np.empty((height, width, 3), dtype=np.uint8)
    frame[..., 0] = (60 + 40 * np.sin(xs / 37.0) + 0 * ys).astype(np.uint8)
    frame[..., 1] = (80 + 30 * np.cos(ys / 23.0) + 0 * xs).astype(np.uint8)
    frame[..., 2] = 90
    _disk(frame, 0.75 * height, 0.8 * width, 0.03 * height, (40, 220, 90))  # the goal
    return frame


def _disk(frame: np.ndarray, cy: float, cx: float, radius: float, colour) -> None:
    """Paint a disk in place, touching only its bounding box."""
    height, width = frame.shape[:2]
    y0, y1 = max(int(cy - radius), 0), min(int(cy + radius) + 1, height)
    x0, x1 = max(int(cx - radius), 0), min(int(cx + radius) + 1, width)
    ys = np.arange(y0, y1, dtype=np.float32)[:, None]
    xs = np.arange(x0, x1, dtype=np.float32)[None, :]
    frame[y0:y1, x0:x1][(ys - cy) ** 2 + (xs - cx) ** 2 < radius**2] = colour


def render_frame(episode: int, t: int, length: int, height: int = HEIGHT, width: int = WIDTH):
    """uint8 (H, W, 3): a textured background and a disk on its way to the goal."""
    rng = np.random.default_rng(episode)
    reach = 1.0 if is_success(episode) else 0.45 + 0.1 * rng.random()
    s = min(t / max(length - 1, 1), 1.0) * reach
    y0, x0 = 0.2 + 0.1 * rng.random(), 0.15 + 0.1 * rng.random()
    cy, cx = (y0 + s * (0.75 - y0)) * height, (x0 + s * (0.8 - x0)) * width
    frame = _background(height, width).copy()
    _disk(frame, cy, cx, 0.08 * height, (230, 200, 40))
    return frame


def _state(episode: int, t: int) -> np.ndarray:
    phase = np.arange(STATE_DIM, dtype=np.float32)
    return np.sin(0.05 * t + phase + episode).astype(np.float32)


def features(with_reward: bool, height: int, width: int) -> dict:
    feats = {
        CAMERA: {
            "dtype": "video",
            "shape": (height, width, 3),
            "names": ["height", "width", "channels"],
        },
        "state": {
            "dtype": "float32",
            "shape": (STATE_DIM,),
            "names": [f"{arm}_joint{j}" for arm in ("left", "right") for j in range(7)],
        },
        "actions": {
            "dtype": "float32",
            "shape": (STATE_DIM,),
            "names": [f"{arm}_joint{j}" for arm in ("left", "right") for j in range(7)],
        },
    }
    if with_reward:
        feats["next.reward"] = {"dtype": "float32", "shape": (1,), "names": None}
    return feats


def write_real_dataset(
    root: Path,
    episodes: int = 4,
    frames: int = 20,
    with_reward: bool = False,
    height: int = HEIGHT,
    width: int = WIDTH,
) -> Path:
    """Write a v3.0 dataset at `root` (must not exist) with LeRobot's writer; returns `root`."""
    from lerobot.configs.video import RGBEncoderConfig
    from lerobot.datasets import LeRobotDataset

    dataset = LeRobotDataset.create(
        repo_id=f"local/{Path(root).name}",
        fps=FPS,
        features=features(with_reward, height, width),
        root=root,
        robot_type="bimanual_arm",
        use_videos=True,
        video_backend="pyav",
        rgb_encoder=RGBEncoderConfig(vcodec="h264", g=2, crf=30),
        streaming_encoding=True,  # frames go straight to the encoder (no PNG per frame)
        encoder_queue_maxsize=0,  # unbounded: a bounded queue drops frames on busy cores
    )
    for ep in range(episodes):
        for t in range(frames):
            frame = {
                CAMERA: render_frame(ep, t, frames, height, width),
                "state": _state(ep, t),
                "actions": _state(ep, t + 1),
                "task": TASK,
            }
            if with_reward:
                last = t == frames - 1
                frame["next.reward"] = np.array([float(last and is_success(ep))], np.float32)
            dataset.add_frame(frame)
        dataset.save_episode()
    dataset.finalize()
    return Path(root)


def _stats(values: np.ndarray) -> dict:
    values = np.asarray(values, dtype=np.float64).reshape(len(values), -1)
    return {
        "min": values.min(0).tolist(),
        "max": values.max(0).tolist(),
        "mean": values.mean(0).tolist(),
        "std": values.std(0).tolist(),
        "count": [len(values)],
    }


def _encode_mp4(path: Path, frames: list[np.ndarray]) -> None:
    import av

    path.parent.mkdir(parents=True, exist_ok=True)
    with av.open(str(path), "w") as container:
        stream = container.add_stream("h264", rate=FPS)
        stream.height, stream.width = frames[0].shape[:2]
        stream.pix_fmt = "yuv420p"
        stream.options = {"g": "2", "crf": "30"}
        for image in frames:
            for packet in stream.encode(av.VideoFrame.from_ndarray(image, format="rgb24")):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)


def write_v21_dataset(
    root: Path, episodes: int = 3, frames: int = 10, height: int = 96, width: int = 128
) -> Path:
    """Write the same kind of data in LeRobot's v2.1 layout (one parquet and mp4 per episode,
    meta/*.jsonl), by hand: LeRobot 0.6.1 only writes v3.0."""
    root = Path(root)
    (root / "meta").mkdir(parents=True)
    feats = {k: {**v, "shape": list(v["shape"])} for k, v in features(False, height, width).items()}
    feats[CAMERA]["info"] = {
        "video.height": height,
        "video.width": width,
        "video.codec": "h264",
        "video.pix_fmt": "yuv420p",
        "video.is_depth_map": False,
        "video.fps": FPS,
        "video.channels": 3,
        "has_audio": False,
    }
    for name in ("timestamp", "frame_index", "episode_index", "index", "task_index"):
        dtype = "float32" if name == "timestamp" else "int64"
        feats[name] = {"dtype": dtype, "shape": [1], "names": None}
    info = {
        "codebase_version": "v2.1",
        "robot_type": "bimanual_arm",
        "total_episodes": episodes,
        "total_frames": episodes * frames,
        "total_tasks": 1,
        "total_videos": episodes,
        "total_chunks": 1,
        "chunks_size": 1000,
        "fps": FPS,
        "splits": {"train": f"0:{episodes}"},
        "data_path": "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet",
        "video_path": "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4",
        "features": feats,
    }
    (root / "meta" / "info.json").write_text(json.dumps(info, indent=2))
    (root / "meta" / "tasks.jsonl").write_text(json.dumps({"task_index": 0, "task": TASK}) + "\n")
    episode_lines, stats_lines = [], []
    for ep in range(episodes):
        t = np.arange(frames)
        state = np.stack([_state(ep, i) for i in t])
        actions = np.stack([_state(ep, i + 1) for i in t])
        table = pd.DataFrame(
            {
                "state": list(state),
                "actions": list(actions),
                "timestamp": (t / FPS).astype(np.float32),
                "frame_index": t,
                "episode_index": np.full(frames, ep),
                "index": ep * frames + t,
                "task_index": np.zeros(frames, dtype=np.int64),
            }
        )
        path = root / f"data/chunk-000/episode_{ep:06d}.parquet"
        path.parent.mkdir(parents=True, exist_ok=True)
        table.to_parquet(path, index=False)
        images = [render_frame(ep, i, frames, height, width) for i in t]
        _encode_mp4(root / f"videos/chunk-000/{CAMERA}/episode_{ep:06d}.mp4", images)
        pixels = np.stack(images).astype(np.float64) / 255.0
        stats = {
            CAMERA: {
                k: (np.asarray(v).reshape(3, 1, 1).tolist() if k != "count" else v)
                for k, v in _stats(pixels.reshape(-1, 3)).items()
            },
            "state": _stats(state),
            "actions": _stats(actions),
            **{name: _stats(table[name].to_numpy()) for name in table.columns[2:]},
        }
        stats[CAMERA]["count"] = [frames]
        episode_lines.append(json.dumps({"episode_index": ep, "tasks": [TASK], "length": frames}))
        stats_lines.append(json.dumps({"episode_index": ep, "stats": stats}))
    (root / "meta" / "episodes.jsonl").write_text("\n".join(episode_lines) + "\n")
    (root / "meta" / "episodes_stats.jsonl").write_text("\n".join(stats_lines) + "\n")
    return root


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("root", type=Path)
    parser.add_argument("--episodes", type=int, default=4)
    parser.add_argument("--frames", type=int, default=20)
    parser.add_argument("--with_reward", action="store_true")
    parser.add_argument("--v21", action="store_true", help="write the v2.1 layout instead")
    parser.add_argument("--overwrite", action="store_true")
    args = parser.parse_args()
    if args.overwrite and args.root.exists():
        shutil.rmtree(args.root)
    if args.v21:
        write_v21_dataset(args.root, args.episodes, args.frames)
    else:
        write_real_dataset(args.root, args.episodes, args.frames, args.with_reward)
    print(f"wrote {args.root}")


if __name__ == "__main__":
    main()
