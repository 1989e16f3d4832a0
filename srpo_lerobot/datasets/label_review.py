"""Terminal review for srpo-label: show each unlabelled episode, ask y/n/skip, save every answer.

Saving after each answer makes a long review resumable: run the same command again and it asks
only about the episodes still unlabelled.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from srpo_lerobot.datasets.episodes import EpisodeReader
from srpo_lerobot.datasets.labels import merge_labels, write_labels

ANSWERS = {"y": True, "yes": True, "n": False, "no": False}
SKIP = {"s", "skip", ""}
QUIT = {"q", "quit"}


def write_first_last_frames(reader: EpisodeReader, ep_idx: int, out_dir: Path) -> list[Path]:
    """PNGs of the episode's first and last frame of every camera; returns their paths."""
    from PIL import Image

    episode = reader.read(ep_idx, decode=False)
    times = np.array([0.0, (episode.length - 1) / reader.meta.fps])
    paths = []
    for key in reader.meta.video_keys:
        frames = reader.decode_camera(ep_idx, key, times)
        for name, frame in zip(("first", "last"), frames, strict=True):
            path = out_dir / f"episode_{ep_idx:06d}_{key.replace('.', '_')}_{name}.png"
            path.parent.mkdir(parents=True, exist_ok=True)
            Image.fromarray(frame).save(path)
            paths.append(path)
    return paths


def review(
    reader: EpisodeReader,
    labels_file: Path,
    entries: dict[int, dict],
    out_dir: Path,
    ask: Callable[[str], str] | None = None,
    say: Callable[[str], None] = print,
) -> dict[int, dict]:
    """Ask about every episode without a label in `entries`; saves the file after each answer.

    `reader` is opened with require_labels=False (its own labels are not used); `ask` defaults
    to `input`."""
    ask = ask or input
    todo = [int(ep) for ep in reader.meta.episodes["episode_index"] if int(ep) not in entries]
    say(f"{len(todo)} episodes to review (answers are saved to {labels_file} as you go).")
    for n, ep in enumerate(todo, start=1):
        episode = reader.read(ep, decode=False)
        pngs = write_first_last_frames(reader, ep, out_dir)
        say(
            f"[{n}/{len(todo)}] episode {ep}: {episode.length} frames, task {episode.task!r}\n"
            f"  first/last frames: {', '.join(str(p) for p in pngs)}\n"
            f"  (to watch it: lerobot-dataset-viz --repo-id={reader.cfg.repo_id} "
            f"--root={reader.root} --episode-index={ep})"
        )
        while True:
            try:
                answer = ask("  success? [y]es / [n]o / [s]kip / [q]uit: ").strip().lower()
            except EOFError:  # input ran out: stop, the answers so far are saved
                answer = "q"
            if answer in ANSWERS or answer in SKIP or answer in QUIT:
                break
            say("  please answer y, n, s or q")
        if answer in QUIT:
            break
        if answer in SKIP:
            continue
        entries, _ = merge_labels(reader.meta, entries, {ep: ANSWERS[answer]}, "review")
        write_labels(labels_file, reader.meta, entries)
    return entries
