"""srpo-viz: the saved .rrd holds what a user looks at, and the plots exist."""

from __future__ import annotations

import socket
import subprocess
import sys
import time
import urllib.request
from collections import defaultdict
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from PIL import Image
from progress_synthetic import write_synthetic_dataset
from rerun.experimental import RrdReader

from srpo_lerobot.datasets.episodes import DatasetConfig, DatasetError
from srpo_lerobot.datasets.progress_file import PROGRESS_FILENAME, ProgressFileError
from srpo_lerobot.rewards.srpo.encoders.pixel import PixelEncoderConfig
from srpo_lerobot.rewards.srpo.scoring import ScoreConfig, score_dataset, write_outputs
from srpo_lerobot.viz.rerun_views import VizConfig, visualize


@pytest.fixture(scope="module")
def scored_dataset(tmp_path_factory) -> Path:
    """A small dataset scored by srpo-score itself (pixel encoder: no fitting needed)."""
    root = write_synthetic_dataset(
        tmp_path_factory.mktemp("viz") / "ds",
        successes_per_task=2,
        failures_per_task=2,
        success_in_episode_meta=True,
    )
    cfg = ScoreConfig(
        dataset=DatasetConfig(root=root), encoder=PixelEncoderConfig(), output_dir=root
    )
    write_outputs(score_dataset(cfg), root)
    return root


def _rows_per_entity(rrd: Path) -> dict[str, int]:
    rows: dict[str, int] = defaultdict(int)
    for chunk in RrdReader(rrd).stream().to_chunks():
        if "frame_index" in chunk.timeline_names:
            rows[chunk.entity_path] += chunk.num_rows
    return rows


def test_saved_recording_has_video_and_curves_per_frame(
    scored_dataset: Path, tmp_path: Path
) -> None:
    out = tmp_path / "viz.rrd"
    result = visualize(
        VizConfig(
            dataset=DatasetConfig(root=scored_dataset),
            episodes=[0, 3],
            save=out,
            plots_dir=tmp_path / "plots",
        )
    )
    assert result["rrd"] == str(out) and out.is_file()
    assert not list(tmp_path.glob(".*.tmp")), "the temporary recording must be renamed into place"
    lengths = pd.read_parquet(scored_dataset / PROGRESS_FILENAME).groupby("episode_index").size()
    rows = _rows_per_entity(out)
    for ep in (0, 3):
        base = f"/episodes/ep_{ep:04d}"
        assert rows[f"{base}/camera/front"] == lengths[ep]
        for curve in (
            "progress",
            "delta",
            "advantage",
            "awr_weight",
            "success",
            "ground_truth_progress",
            "centre_distance",
            "centre_cluster",
        ):
            assert rows[f"{base}/curves/{curve}"] == lengths[ep], curve
    assert "/episodes/ep_0001/camera/front" not in rows, (
        "only the asked episodes are shown frame by frame"
    )
    overview = [path for path in rows if path.startswith("/overview/")]
    assert len(overview) == len(lengths), "one overview curve per episode of the dataset"
    assert {p.split("/")[3] for p in overview} == {"success", "failure"}


def test_plots_are_non_empty_images(scored_dataset: Path, tmp_path: Path) -> None:
    result = visualize(
        VizConfig(
            dataset=DatasetConfig(root=scored_dataset),
            save=tmp_path / "a.rrd",
            plots_dir=tmp_path / "plots",
        )
    )
    assert len(result["plots"]) == 3
    for path in result["plots"]:
        image = np.asarray(Image.open(path).convert("L"))
        assert image.shape[0] > 100 and image.shape[1] > 100
        assert image.std() > 5, f"{path} looks blank"


def test_unknown_episode_is_refused_with_the_valid_range(
    scored_dataset: Path, tmp_path: Path
) -> None:
    with pytest.raises(DatasetError, match=r"not in .* \(it has 0\.\."):
        visualize(
            VizConfig(
                dataset=DatasetConfig(root=scored_dataset), episodes=[99], save=tmp_path / "x.rrd"
            )
        )
    assert not (tmp_path / "x.rrd").exists()


def test_missing_progress_file_says_to_run_srpo_score(tmp_path: Path) -> None:
    root = write_synthetic_dataset(
        tmp_path / "raw", successes_per_task=1, failures_per_task=1, success_in_episode_meta=True
    )
    with pytest.raises(ProgressFileError, match="srpo-score"):
        visualize(VizConfig(dataset=DatasetConfig(root=root), save=tmp_path / "x.rrd"))


def _free_ports(count: int) -> list[int]:
    """Distinct free ports: all sockets are held open together, so no two calls share one."""
    sockets = [socket.socket() for _ in range(count)]
    try:
        for sock in sockets:
            sock.bind(("127.0.0.1", 0))
        return [sock.getsockname()[1] for sock in sockets]
    finally:
        for sock in sockets:
            sock.close()


def test_serve_answers_with_the_web_viewer_on_localhost(
    scored_dataset: Path, tmp_path: Path
) -> None:
    web_port, grpc_port = _free_ports(2)
    argv = [str(Path(sys.executable).parent / "srpo-viz"), f"--dataset.root={scored_dataset}",
            "--serve=true", f"--web_port={web_port}", f"--grpc_port={grpc_port}",
            f"--plots_dir={tmp_path / 'plots'}"]  # fmt: skip
    log_path = tmp_path / "srpo-viz.log"
    with log_path.open("wb") as log:
        server = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT)
    try:
        # Start-up (imports, reading the dataset) is slow on a loaded CI machine: wait for the
        # command's own announcement, then the page must answer at once.
        deadline = time.monotonic() + 300
        while "Rerun web viewer on" not in log_path.read_text(errors="replace"):
            log = log_path.read_text(errors="replace")[-3000:]
            assert server.poll() is None, f"srpo-viz --serve exited:\n{log}"
            assert time.monotonic() < deadline, f"srpo-viz --serve not up in 300 s:\n{log}"
            time.sleep(0.5)
        with urllib.request.urlopen(f"http://127.0.0.1:{web_port}/", timeout=10) as page:
            assert page.status == 200 and b"<html" in page.read(4096).lower()
    finally:
        server.terminate()
        server.wait(timeout=30)


def test_serve_on_a_busy_port_names_the_port_and_the_flag(
    scored_dataset: Path, tmp_path: Path
) -> None:
    with socket.socket() as busy:
        busy.bind(("0.0.0.0", 0))
        busy.listen()
        web_port = busy.getsockname()[1]
        (grpc_port,) = _free_ports(1)
        cfg = VizConfig(
            dataset=DatasetConfig(root=scored_dataset), serve=True, web_port=web_port,
            grpc_port=grpc_port, plots_dir=tmp_path / "plots",
        )  # fmt: skip
        with pytest.raises(ValueError, match=rf"{web_port}.*--web_port"):
            visualize(cfg)
