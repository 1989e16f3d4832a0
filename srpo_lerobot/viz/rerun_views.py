"""The library behind srpo-viz (usage and flags: `srpo_lerobot/scripts/viz.py`): a Rerun recording
of episodes beside their progress, weights and ground truth, and PNG plots."""

from __future__ import annotations

import logging
import re
import time
from collections.abc import Callable
from contextlib import ExitStack
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import pandas as pd
import rerun as rr
import rerun.blueprint as rrb
from tqdm import tqdm

from srpo_lerobot.datasets.episodes import (
    DatasetConfig,
    EpisodeReader,
    episode_indices,
)
from srpo_lerobot.datasets.progress_file import PROGRESS_FILENAME, load_progress, scored_episodes
from srpo_lerobot.training.weighting import AWRConfig, awr_weights
from srpo_lerobot.utils.atomic_files import atomic_path
from srpo_lerobot.viz.plots import (
    FAILURE_COLOUR,
    SUCCESS_COLOUR,
    plot_final_progress_histogram,
    plot_progress_curves,
    plot_weight_distribution,
)

logger = logging.getLogger(__name__)

TIMELINE = "frame_index"
# Optional per-frame columns of the progress file, logged when srpo-score wrote them.
CENTRE_COLUMNS = ("centre_distance", "centre_cluster")


@dataclass
class VizConfig:
    dataset: DatasetConfig = field(default_factory=DatasetConfig)
    # Progress file to show (default: <dataset.root>/srpo_progress.parquet; srpo-score
    # --output_dir=OUT writes OUT/srpo_progress.parquet).
    progress_path: Path | None = None
    # Episodes to show frame by frame; default: a seeded sample of successes and failures per task.
    episodes: list[int] | None = None
    # Episodes sampled per task and outcome when --episodes is not given.
    sample_per_class: int = 1
    # Write the recording to this .rrd file instead of showing it (works headless).
    save: Path | None = None
    # Serve a web viewer on localhost instead of spawning the native viewer.
    serve: bool = False
    web_port: int = 9090
    grpc_port: int = 9876
    # Where the PNG plots go (default: outputs/viz/<dataset folder name>).
    plots_dir: Path | None = None
    # AWR weight shown beside the advantage: the same formula srpo-train uses.
    awr: AWRConfig = field(default_factory=AWRConfig)
    # Seed of the episode sample.
    seed: int = 0


def _slug(text: str) -> str:
    return re.sub(r"[^a-z0-9]+", "_", text.lower()).strip("_") or "task"


def episode_table(reader: EpisodeReader, episodes: list[int] | None = None) -> pd.DataFrame:
    """One row per episode (all, or `episodes`): index, task, success, length (no video decoded)."""
    rows = []
    for ep in episode_indices(reader.meta, replace(reader.cfg, episodes=episodes)):
        episode = reader.read(ep, decode=False)
        rows.append(
            {
                "episode_index": ep,
                "task": episode.task,
                "success": episode.success,
                "length": episode.length,
            }
        )
    return pd.DataFrame(rows)


def sample_episodes(episodes: pd.DataFrame, per_class: int, seed: int) -> list[int]:
    """A seeded pick of `per_class` successes and failures per task, in index order."""
    rng = np.random.default_rng(seed)
    chosen: list[int] = []
    for _, group in episodes.groupby(["task", "success"], sort=True):
        pool = group["episode_index"].to_numpy()
        chosen += rng.choice(pool, size=min(per_class, len(pool)), replace=False).tolist()
    return sorted(int(ep) for ep in chosen)


def _episode_path(ep: int) -> str:
    return f"episodes/ep_{ep:04d}"


def _send_series(
    rec: rr.RecordingStream, path: str, frame_index: np.ndarray, values: np.ndarray
) -> None:
    rec.send_columns(
        path,
        indexes=[rr.TimeColumn(TIMELINE, sequence=frame_index)],
        columns=rr.Scalars.columns(scalars=np.asarray(values, dtype=np.float64)),
    )


def log_episode(
    rec: rr.RecordingStream,
    readers: dict[str, EpisodeReader],
    ep: int,
    rows: pd.DataFrame,
    weights: np.ndarray,
) -> None:
    """Both camera streams and every per-step signal of one episode, on the frame_index timeline."""
    base = _episode_path(ep)
    episode = None
    for camera, reader in readers.items():
        episode = reader.read(ep)
        name = camera.rsplit(".", 1)[-1]
        for t, frame in zip(episode.frame_index, episode.frames, strict=True):
            rec.set_time(TIMELINE, sequence=int(t))
            rec.log(f"{base}/camera/{name}", rr.Image(frame).compress(jpeg_quality=90))
    rec.reset_time()
    frame_index = rows["frame_index"].to_numpy()
    outcome = "success" if episode.success else "failure"
    rec.log(base, rr.TextDocument(f"episode {ep}: {episode.task} ({outcome})"), static=True)
    series = {
        "progress": rows["progress"].to_numpy(),
        "delta": rows["delta"].to_numpy(),
        "advantage": rows["advantage"].to_numpy(),
        "awr_weight": weights,
        "success": np.full(len(rows), float(episode.success)),
    }
    if episode.ground_truth is not None:
        series["ground_truth_progress"] = episode.ground_truth
    for column in CENTRE_COLUMNS:
        if column in rows:
            series[column] = rows[column].to_numpy()
    for name, values in series.items():
        _send_series(rec, f"{base}/curves/{name}", frame_index, values)


def log_overview(rec: rr.RecordingStream, progress: pd.DataFrame, episodes: pd.DataFrame) -> None:
    """Every episode's progress curve overlaid per task, green for successes, red for failures."""
    for row in episodes.itertuples():
        outcome = "success" if row.success else "failure"
        path = f"overview/{_slug(row.task)}/{outcome}/ep_{row.episode_index:04d}"
        colour = SUCCESS_COLOUR if row.success else FAILURE_COLOUR
        rgb = [int(colour[i : i + 2], 16) for i in (1, 3, 5)]
        rec.log(path, rr.SeriesLines(colors=[rgb], names=[f"ep {row.episode_index}"]), static=True)
        frames = progress[progress["episode_index"] == row.episode_index]
        _send_series(rec, path, frames["frame_index"].to_numpy(), frames["progress"].to_numpy())


def build_blueprint(
    shown: list[int], episodes: pd.DataFrame, cameras: list[str], has_centres: bool
) -> rrb.Blueprint:
    """Curves beside the video, one tab per shown episode, then the dataset overview."""
    outcome = episodes.set_index("episode_index")
    tabs = []
    for ep in shown:
        base = _episode_path(ep)
        curves = f"{base}/curves"
        plots = [
            rrb.TimeSeriesView(
                name="progress",
                contents=[
                    f"{curves}/progress",
                    f"{curves}/ground_truth_progress",
                    f"{curves}/success",
                ],
            ),
            rrb.TimeSeriesView(
                name="increment and advantage", contents=[f"{curves}/delta", f"{curves}/advantage"]
            ),
            rrb.TimeSeriesView(name="AWR weight", contents=[f"{curves}/awr_weight"]),
        ]
        if has_centres:
            plots.append(
                rrb.TimeSeriesView(
                    name="success centre", contents=[f"{curves}/{c}" for c in CENTRE_COLUMNS]
                )
            )
        videos = [
            rrb.Spatial2DView(
                name=c.rsplit(".", 1)[-1], origin=f"{base}/camera/{c.rsplit('.', 1)[-1]}"
            )
            for c in cameras
        ]
        label = "success" if outcome.at[ep, "success"] else "failure"
        tabs.append(
            rrb.Horizontal(
                rrb.Vertical(*videos),
                rrb.Vertical(*plots),
                column_shares=[1, 2],
                name=f"ep {ep} ({label})",
            )
        )
    overview = [
        rrb.TimeSeriesView(name=task, origin=f"overview/{_slug(task)}")
        for task in sorted(episodes["task"].unique())
    ]
    tabs.append(rrb.Grid(*overview, name="overview"))
    return rrb.Blueprint(rrb.Tabs(*tabs), collapse_panels=True)


def write_plots(
    progress: pd.DataFrame,
    episodes: pd.DataFrame,
    weights: np.ndarray,
    out_dir: Path,
    max_weight: float,
) -> list[Path]:
    """The three report plots: curves by outcome, final-progress histogram, AWR weights."""
    success_by_episode = episodes.set_index("episode_index")["success"]
    frame_success = success_by_episode.loc[progress["episode_index"]].to_numpy(dtype=bool)
    return [
        plot_progress_curves(progress, episodes, out_dir / "progress_curves.png"),
        plot_final_progress_histogram(progress, episodes, out_dir / "final_progress_hist.png"),
        plot_weight_distribution(weights, frame_success, out_dir / "awr_weights.png", max_weight),
    ]


def serve_or_explain[T](start: Callable[[], T], what: str, flag: str) -> T:
    """Start a Rerun server; a port already taken becomes an error that names it and the flag."""
    try:
        return start()
    except RuntimeError as err:
        raise ValueError(
            f"cannot serve on {what}: {err}. Another program (or another srpo-viz) holds it: "
            f"stop it or pass a free port with {flag}=PORT"
        ) from None


def visualize(cfg: VizConfig) -> dict:
    """Build the recording (and plots) for `cfg`; returns where everything went."""
    reader = EpisodeReader(cfg.dataset)
    meta = reader.meta
    progress = load_progress(cfg.progress_path or Path(meta.root) / PROGRESS_FILENAME, meta)
    scored = scored_episodes(progress, meta)
    episodes = episode_table(reader, scored)
    if cfg.episodes is not None:
        shown = episode_indices(meta, replace(cfg.dataset, episodes=cfg.episodes))
        unscored = sorted(set(shown) - set(episodes["episode_index"]))
        if unscored:
            raise ValueError(
                f"--episodes {unscored} are not in the progress file (it scores "
                f"{len(episodes)} of {meta.total_episodes} episodes): score them with srpo-score "
                "or pick scored ones"
            )
    else:
        shown = sample_episodes(episodes, cfg.sample_per_class, cfg.seed)
    weights = awr_weights(progress["advantage"].to_numpy(), cfg.awr.beta, cfg.awr.max_weight)
    cameras = list(meta.video_keys)
    readers = {camera: EpisodeReader(replace(cfg.dataset, camera=camera)) for camera in cameras}
    has_centres = all(c in progress for c in CENTRE_COLUMNS)
    blueprint = build_blueprint(shown, episodes, cameras, has_centres)

    rec = rr.RecordingStream("srpo-viz", recording_id=f"{Path(meta.root).name}-seed{cfg.seed}")
    with ExitStack() as stack:
        if cfg.save is not None:
            tmp_rrd = stack.enter_context(atomic_path(cfg.save))
            rec.save(tmp_rrd, default_blueprint=blueprint)
            stack.callback(rec.disconnect)  # closes the file before it is renamed (or removed)
        elif cfg.serve:
            # The blueprint is sent once the server is up, not passed to serve_grpc: rerun holds
            # the GIL while it installs the sink, and dropping the blueprint's pyarrow-backed data
            # on its server thread needs the GIL, a deadlock that hung `--serve` now and then.
            uri = serve_or_explain(
                lambda: rec.serve_grpc(grpc_port=cfg.grpc_port),
                f"gRPC port {cfg.grpc_port}", "--grpc_port",
            )  # fmt: skip
            rec.send_blueprint(blueprint)
            serve_or_explain(
                lambda: rr.serve_web_viewer(
                    web_port=cfg.web_port, open_browser=False, connect_to=uri
                ),
                f"web port {cfg.web_port}", "--web_port",
            )  # fmt: skip
            logger.info("Rerun web viewer on http://localhost:%d (Ctrl-C to stop)", cfg.web_port)
        else:
            rec.spawn(default_blueprint=blueprint)
        for ep in tqdm(shown, desc="logging episodes", unit="ep"):
            rows = progress[progress["episode_index"] == ep].sort_values("frame_index")
            log_episode(rec, readers, ep, rows, weights[rows.index.to_numpy()])
        log_overview(rec, progress, episodes)
        rec.flush()
        plots_dir = cfg.plots_dir or Path("outputs/viz") / Path(meta.root).name
        plots = write_plots(progress, episodes, weights, plots_dir, cfg.awr.max_weight)
    result = {
        "episodes": shown,
        "plots": [str(p) for p in plots],
        "rrd": None if cfg.save is None else str(cfg.save),
    }
    if cfg.save is None and cfg.serve:
        try:
            while True:
                time.sleep(1)
        except KeyboardInterrupt:
            pass
    return result
