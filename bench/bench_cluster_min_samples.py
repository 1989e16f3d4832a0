"""How many success clusters DBSCAN finds per task for each --clusters.min_samples, on a recorded
dataset's successful episodes (one whole-episode video embedding each, the online reward's view).

    python bench/bench_cluster_min_samples.py --root=DATASET --encoder_path=WORLD_MODEL \
        [--min_samples=2,3,4,5] [--camera=front] [--output=bench/results/cluster_min_samples.json]

Cheap (one pass of the encoder over the successes); it counts clusters, it does not say which
count grades failures better: that is the progress benchmark's and the online runs' job.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from srpo_lerobot.datasets.episodes import DatasetConfig, EpisodeReader
from srpo_lerobot.rewards.srpo.clusters import ClusterConfig, fit_success_clusters
from srpo_lerobot.rewards.srpo.encoders import make_encoder
from srpo_lerobot.rewards.srpo.encoders.world_model import WorldModelConfig
from srpo_lerobot.utils.atomic_files import write_json_atomically


def main() -> None:
    args = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    args.add_argument("--root", type=Path, required=True)
    args.add_argument("--encoder_path", type=Path, required=True)
    args.add_argument("--camera", default="front")
    args.add_argument("--min_samples", default="2,3,4,5")
    args.add_argument("--seed", type=int, default=0)
    args.add_argument("--output", type=Path, default=Path("bench/results/cluster_min_samples.json"))
    a = args.parse_args()
    encoder = make_encoder(WorldModelConfig(path=str(a.encoder_path)), seed=a.seed)
    reader = EpisodeReader(DatasetConfig(root=a.root, camera=a.camera))
    names = [str(n) for n in reader.meta.episodes["task_name"]]
    by_task: dict[str, list[np.ndarray]] = {}
    for ep_idx in reader.indices:
        if reader.read(ep_idx, decode=False).success:
            frames = reader.read(ep_idx).frames
            by_task.setdefault(names[ep_idx], []).append(encoder.clip_embedding(frames))
    results = {}
    for task, found in sorted(by_task.items()):
        x = np.stack(found)
        results[task] = {"successes": len(x)}
        for m in (int(v) for v in a.min_samples.split(",")):
            summary = fit_success_clusters(
                x, encoder.metric, ClusterConfig(min_samples=m)
            ).summary()
            results[task][f"min_samples_{m}"] = {
                k: summary[k] for k in ("n_clusters", "n_noise", "cluster_sizes", "eps")
            }
            print(task, m, summary["n_clusters"], summary["cluster_sizes"], summary["n_noise"])
    results["_meta"] = {"root": str(a.root), "encoder": str(a.encoder_path), "camera": a.camera}
    write_json_atomically(a.output, results)
    print(json.dumps(results, indent=1)[:2000])


if __name__ == "__main__":
    main()
