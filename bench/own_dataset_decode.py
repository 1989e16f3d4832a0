"""The limit for srpo-score's speed on a real camera: PyAV's own decode rate of a dataset's videos.

    python bench/own_dataset_decode.py DATASET_ROOT > decode.json

Decodes every video file under DATASET_ROOT/videos once to RGB at native size (what any reader
of the dataset pays), then once more resized in the decoder to 96x96 (what srpo-score does).
"""

import json
import sys
import time
from pathlib import Path

import av


def decode_all(paths, size=None, threads="AUTO") -> tuple[int, float]:
    frames, began = 0, time.perf_counter()
    for path in paths:
        with av.open(str(path)) as container:
            stream = container.streams.video[0]
            stream.thread_type = threads
            for frame in container.decode(stream):
                if size is None:
                    frame.to_ndarray(format="rgb24")
                else:
                    frame.to_ndarray(format="rgb24", height=size, width=size, interpolation="AREA")
                frames += 1
    return frames, time.perf_counter() - began


def main() -> None:
    paths = sorted(Path(sys.argv[1]).glob("videos/**/*.mp4"))
    result = {}
    for name, size, threads in (
        ("native_rgb_thread_auto", None, "AUTO"),
        ("native_rgb_thread_slice", None, "SLICE"),
        ("resized96_thread_auto", 96, "AUTO"),
    ):
        frames, seconds = decode_all(paths, size, threads)
        result[name] = {"frames": frames, "seconds": seconds, "fps": frames / seconds}
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
