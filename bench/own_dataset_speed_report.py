"""Collect the own-dataset speed run (bench/own_dataset_speed.sh) into one JSON on stdout.

python bench/own_dataset_speed_report.py outputs/own_bench > bench/results/own_dataset_speed.json
"""

import json
import re
import sys
from pathlib import Path


def wall_seconds(time_log: Path) -> float:
    """Elapsed wall time from GNU time -v output."""
    text = time_log.read_text()
    clock = re.search(r"Elapsed \(wall clock\) time.*: (\S+)", text).group(1).split(":")
    return sum(float(v) * 60**i for i, v in enumerate(reversed(clock)))


def peak_rss_mb(time_log: Path) -> float:
    return (
        int(
            re.search(r"Maximum resident set size \(kbytes\): (\d+)", time_log.read_text()).group(1)
        )
        / 1024
    )


def main() -> None:
    run = Path(sys.argv[1])
    decode = json.loads((run / "decode.json").read_text())
    summary = json.loads((run / "out" / "srpo_progress.json").read_text())
    world_model = json.loads((run / "out" / "srpo_world_model" / "config.json").read_text())
    frames = summary["counts"]["frames"]
    timings = summary["timings"]
    limit = decode["native_rgb_thread_auto"]["fps"]
    score_fps = timings["frames_per_s_scoring"]
    uptimes = {p.stem: p.read_text().strip().splitlines() for p in sorted(run.glob("uptime_*.txt"))}
    print(
        json.dumps(
            {
                "what": "srpo-score fit + score on a 50-episode 480x640 30 fps h264 dataset (tests/real_dataset_fixture.py), 2 shared CPU cores",
                "commands": Path("bench/own_dataset_speed.sh").read_text().splitlines(),
                "omp_num_threads": 2,
                "episodes": summary["counts"]["episodes"],
                "frames": frames,
                "image_size": summary["dataset"]["image_size"],
                "decode_limit_fps": {k: v["fps"] for k, v in decode.items()},
                "decode_limit_frames": decode["native_rgb_thread_auto"]["frames"],
                "score_fps": score_fps,
                "score_over_decode_ratio": score_fps / limit,
                "world_model_fit_s": timings["encoder_build_s"],
                "world_model_steps": world_model["config"]["steps"],
                "encode_and_score_s": timings["encode_and_score_s"],
                "srpo_score_wall_s": wall_seconds(run / "score.err"),
                "srpo_score_peak_rss_mb": peak_rss_mb(run / "score.err"),
                "dataset_generation_wall_s": wall_seconds(run / "gen.err"),
                "temp_frames_file_bytes": world_model["frames_file_bytes"],
                "uptime": uptimes,
            },
            indent=2,
        )
    )


if __name__ == "__main__":
    main()
