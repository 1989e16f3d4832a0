"""Decode an episode's frames from a LeRobot video with PyAV, resized inside the decoder.

A real camera's 480x640 frames converted to RGB at full size and then shrunk cost more than the
decode itself; libswscale converts straight to the encoder's small size, so only small frames
ever exist in memory (LeRobot's `decode_video_frames_pyav` keeps every full-size frame).
"""

from __future__ import annotations

from pathlib import Path

import av
import numpy as np


class VideoDecodeError(ValueError):
    """A video that has no frame close enough to a requested timestamp."""


def decode_frames(
    path: Path,
    timestamps: np.ndarray,
    tolerance_s: float,
    size: tuple[int, int] | None = None,
) -> np.ndarray:
    """uint8 (T, H, W, 3) frames nearest to `timestamps` (seconds), resized to `size` (H, W)."""
    timestamps = np.asarray(timestamps, dtype=np.float64)
    first, last = float(timestamps.min()), float(timestamps.max())
    frames: list[np.ndarray] = []
    decoded_ts: list[float] = []
    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        stream.thread_type = "AUTO"
        container.seek(
            max(round(first / stream.time_base) - 1, 0),
            backward=True,
            any_frame=False,
            stream=stream,
        )
        for frame in container.decode(stream):
            if frame.pts is None:
                continue
            ts = float(frame.pts * stream.time_base)
            if ts < first - tolerance_s:
                continue  # frames between the keyframe and the episode start
            if size is None:
                frames.append(frame.to_ndarray(format="rgb24"))
            else:
                frames.append(
                    frame.to_ndarray(
                        format="rgb24", height=size[0], width=size[1], interpolation="AREA"
                    )
                )
            decoded_ts.append(ts)
            if ts >= last:
                break
    if not frames:
        raise VideoDecodeError(f"no frame of {path} lies in [{first:.3f}, {last:.3f}] s")
    loaded = np.asarray(decoded_ts)
    right = np.clip(np.searchsorted(loaded, timestamps), 1, len(loaded) - 1)
    left = right - 1
    nearest = np.where(
        np.abs(loaded[left] - timestamps) <= np.abs(loaded[right] - timestamps), left, right
    )
    if len(loaded) == 1:
        nearest = np.zeros(len(timestamps), dtype=np.int64)
    worst = np.abs(loaded[nearest] - timestamps).max()
    if worst >= tolerance_s:
        raise VideoDecodeError(
            f"{path}: a requested frame is {worst:.3f} s from the nearest decoded one "
            f"(tolerance {tolerance_s:.3f} s); the video and the data files disagree on timestamps"
        )
    return np.stack([frames[i] for i in nearest])
