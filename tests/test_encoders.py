"""Encoder registry, the embedded world model (fit, checkpoint, data fingerprint) and baselines."""

import json
import logging
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import torch
from progress_synthetic import session_dataset

from srpo_lerobot.datasets.episodes import DatasetConfig, EpisodeReader
from srpo_lerobot.rewards.srpo.encoders import ENCODERS, make_encoder
from srpo_lerobot.rewards.srpo.encoders.pixel import PixelEncoderConfig
from srpo_lerobot.rewards.srpo.encoders.random_cnn import RandomCNNConfig
from srpo_lerobot.rewards.srpo.encoders.world_model import (
    FRAMES_FILE,
    FRAMES_WORKDIR,
    WorldModelConfig,
    fit_world_model,
    vicreg_terms,
)


@pytest.fixture(scope="module")
def reader(tmp_path_factory):
    return EpisodeReader(DatasetConfig(root=session_dataset(tmp_path_factory)))


@pytest.fixture(scope="module")
def frames(reader):
    return reader.read(0).frames


def test_registry_has_every_encoder_type():
    assert {"world_model", "vjepa2", "pixel", "random_cnn"} <= set(ENCODERS)


def test_pixel_baseline_keeps_each_frame(frames):
    encoder = make_encoder(PixelEncoderConfig())
    features = encoder.frame_features(frames)
    assert features.shape == (len(frames), frames[0].size)
    assert encoder.aggregation == "last" and encoder.metric == "l1"
    np.testing.assert_allclose(
        encoder.clip_embedding(frames), frames[-1].reshape(-1) / 255.0, rtol=1e-6
    )


def test_random_cnn_is_seeded(frames):
    a = make_encoder(RandomCNNConfig(), seed=3).frame_features(frames)
    b = make_encoder(RandomCNNConfig(), seed=3).frame_features(frames)
    c = make_encoder(RandomCNNConfig(), seed=4).frame_features(frames)
    assert a.shape == (len(frames), 64)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)


def test_vicreg_terms_penalise_collapse():
    collapsed = torch.zeros(32, 8)
    spread = torch.randn(256, 8, generator=torch.Generator().manual_seed(0)) * 3
    assert vicreg_terms(collapsed)[0] > 0.9
    assert vicreg_terms(spread)[0] == pytest.approx(0.0, abs=1e-6)


@pytest.fixture(scope="module")
def checkpoint(reader, tmp_path_factory):
    cfg = WorldModelConfig(steps=40, batch_pairs=16, checkpoint_every=20)
    return fit_world_model(cfg, reader, tmp_path_factory.mktemp("wm"), seed=0)


def test_world_model_checkpoint_is_tied_to_its_data(checkpoint, reader, frames):
    record = json.loads((checkpoint / "config.json").read_text())
    assert (checkpoint / "model.safetensors").is_file()
    assert not (checkpoint / "training_state.pt").exists()
    assert record["episodes"] == len(reader.indices) and record["image_shape"] == [48, 48, 3]
    encoder = make_encoder(WorldModelConfig(path=str(checkpoint)), reader=reader)
    features = encoder.frame_features(frames)
    assert features.shape == (len(frames), 64) and np.isfinite(features).all()
    # the latents are not collapsed: frames of one episode stay distinguishable
    assert features.std(axis=0).mean() > 1e-3


def test_world_model_fit_is_reproducible_per_seed(checkpoint, reader, tmp_path):
    again = fit_world_model(
        WorldModelConfig(steps=40, batch_pairs=16, checkpoint_every=20), reader, tmp_path, seed=0
    )
    assert (again / "model.safetensors").read_bytes() == (
        checkpoint / "model.safetensors"
    ).read_bytes()


def test_world_model_warns_on_other_data_and_refuses_other_image_size(
    checkpoint, tmp_path_factory, caplog
):
    other = EpisodeReader(
        DatasetConfig(root=session_dataset(tmp_path_factory, "blob_seed1", seed=1))
    )
    with caplog.at_level(logging.WARNING):
        make_encoder(WorldModelConfig(path=str(checkpoint)), reader=other)
    assert "fitted on other data" in caplog.text
    small = EpisodeReader(
        DatasetConfig(
            root=session_dataset(
                tmp_path_factory, "blob_32px", size=32, successes_per_task=2, failures_per_task=1
            )
        )
    )
    with pytest.raises(ValueError, match="fit a world model on this data"):
        make_encoder(WorldModelConfig(path=str(checkpoint)), reader=small)


def test_world_model_missing_checkpoint_says_how_to_fit(tmp_path):
    with pytest.raises(FileNotFoundError, match="fit_encoder"):
        make_encoder(WorldModelConfig(path=str(tmp_path)))


def test_interrupted_fit_resumes_to_the_same_weights(checkpoint, reader, tmp_path, monkeypatch):
    from srpo_lerobot.rewards.srpo.encoders import world_model

    cfg = WorldModelConfig(steps=40, batch_pairs=16, checkpoint_every=20)
    real_step = torch.optim.AdamW.step
    steps = []

    def interrupt_after_25(self, *args, **kwargs):
        steps.append(1)
        if len(steps) == 25:
            raise KeyboardInterrupt
        return real_step(self, *args, **kwargs)

    monkeypatch.setattr(torch.optim.AdamW, "step", interrupt_after_25)
    with pytest.raises(KeyboardInterrupt):
        world_model.fit_world_model(cfg, reader, tmp_path, seed=0)
    assert (tmp_path / "training_state.pt").is_file()  # saved at step 20
    monkeypatch.setattr(torch.optim.AdamW, "step", real_step)
    fit_world_model(cfg, reader, tmp_path, seed=0)
    assert (tmp_path / "model.safetensors").read_bytes() == (
        checkpoint / "model.safetensors"
    ).read_bytes()


def test_stacked_cameras_are_encoded_alike_and_concatenated(reader):
    both = EpisodeReader(
        DatasetConfig(root=reader.root, camera="observation.images.front, observation.images.front")
    )
    frames = both.read(0).frames
    assert frames.shape[1:] == (48, 48, 6) and both.frame_shape == (48, 48, 6)
    features = make_encoder(RandomCNNConfig(), seed=0).frame_features(frames)
    assert features.shape == (len(frames), 128)
    np.testing.assert_array_equal(features[:, :64], features[:, 64:])
    np.testing.assert_allclose(
        features[:, :64],
        make_encoder(RandomCNNConfig(), seed=0).frame_features(frames[..., :3]),
        rtol=1e-5,
        atol=1e-6,
    )


def test_a_bare_camera_name_reads_the_lerobot_image_feature(reader):
    short = EpisodeReader(DatasetConfig(root=reader.root, camera="front, observation.images.front"))
    assert short.cfg.cameras == ["observation.images.front"] * 2
    full = EpisodeReader(DatasetConfig(root=reader.root, camera="observation.images.front"))
    np.testing.assert_array_equal(short.read(0).frames[..., :3], full.read(0).frames)


def test_unknown_camera_lists_the_available_ones(reader):
    with pytest.raises(ValueError, match=r"observation\.images\.front"):
        EpisodeReader(DatasetConfig(root=reader.root, camera="observation.images.top"))


def test_refit_with_the_same_recipe_reuses_the_checkpoint(checkpoint, reader, caplog):
    before = (checkpoint / "model.safetensors").stat().st_mtime_ns
    with caplog.at_level(logging.INFO):
        fit_world_model(
            WorldModelConfig(steps=40, batch_pairs=16, checkpoint_every=20),
            reader,
            checkpoint,
            seed=0,
        )
    assert "Reusing the world model" in caplog.text
    assert (checkpoint / "model.safetensors").stat().st_mtime_ns == before


def test_world_model_fits_on_stacked_cameras(reader, tmp_path):
    both = EpisodeReader(
        DatasetConfig(root=reader.root, camera="observation.images.front,observation.images.front")
    )
    path = fit_world_model(WorldModelConfig(steps=3, batch_pairs=8), both, tmp_path, seed=0)
    encoder = make_encoder(WorldModelConfig(path=str(path)), reader=both)
    assert encoder.frame_features(both.read(0).frames).shape[1] == 128


def test_fit_encoder_saves_where_either_flag_says_and_refuses_a_conflict(
    reader, tmp_path, monkeypatch, capsys
):
    from srpo_lerobot.scripts import fit_encoder

    def fit(*flags: str) -> None:
        argv = ["fit_encoder", f"--dataset.root={reader.root}", "--world_model.steps=2"]
        monkeypatch.setattr("sys.argv", [*argv, "--world_model.batch_pairs=4", *flags])
        fit_encoder.main()

    fit(f"--world_model.save_to={tmp_path / 'saved'}")
    assert (tmp_path / "saved" / "model.safetensors").is_file()
    for flags, message in [
        ((f"--output_dir={tmp_path / 'a'}", f"--world_model.save_to={tmp_path / 'b'}"), "pass one"),
        ((f"--world_model.path={tmp_path / 'saved'}",), "fits a new one"),
    ]:
        with pytest.raises(SystemExit):
            fit(*flags)
        assert message in capsys.readouterr().err
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


def test_sigterm_stops_a_fit_like_ctrl_c(reader, tmp_path):
    """`kill PID` during srpo-fit-encoder: the decoded-frame memmap (in the checkpoint folder, not
    TMPDIR) is removed and the last training state stays for the resumed fit."""
    temp, out = tmp_path / "tmp", tmp_path / "world_model"
    temp.mkdir()
    process = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "srpo_lerobot.scripts.fit_encoder",
            f"--dataset.root={reader.root}",
            f"--output_dir={out}",
            "--world_model.steps=100000",
            "--world_model.checkpoint_every=5",
        ],
        env={**os.environ, "TMPDIR": str(temp)},
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.monotonic() + 120
    while not (out / "training_state.pt").is_file():
        assert process.poll() is None, process.stderr.read()
        assert time.monotonic() < deadline, "the fit wrote no training state"
        time.sleep(0.2)
    assert (out / FRAMES_WORKDIR / FRAMES_FILE).is_file()  # the frames being fitted on
    process.send_signal(signal.SIGTERM)
    stderr = process.communicate(timeout=60)[1]
    assert process.returncode != 0 and "KeyboardInterrupt" in stderr
    assert not (out / FRAMES_WORKDIR).exists() and not any(temp.iterdir())
    assert (out / "training_state.pt").is_file()
