"""V-JEPA 2 loading and embedding on a tiny randomly initialised model saved to a temp folder."""

import numpy as np
import pytest
import torch

from srpo_lerobot.rewards.srpo.encoders import make_encoder
from srpo_lerobot.rewards.srpo.encoders.vjepa2 import VJEPA2Config
from srpo_lerobot.rewards.srpo.episode_cache import prefix_embeddings
from srpo_lerobot.rewards.srpo.progress import causal_prefix_embeddings
from srpo_lerobot.rewards.srpo.progress_methods import ProgressConfig


@pytest.fixture(scope="module")
def tiny_model_dir(tmp_path_factory):
    from transformers import VJEPA2Config as HFConfig
    from transformers import VJEPA2Model

    torch.manual_seed(0)
    config = HFConfig(
        crop_size=32, patch_size=16, frames_per_clip=4, tubelet_size=2, hidden_size=32,
        num_attention_heads=2, num_hidden_layers=1, mlp_ratio=2.0, pred_hidden_size=16,
        pred_num_attention_heads=2, pred_num_hidden_layers=1, num_pooler_layers=1,
    )  # fmt: skip
    folder = tmp_path_factory.mktemp("tiny_vjepa2")
    VJEPA2Model(config).save_pretrained(folder)
    return folder


@pytest.fixture(scope="module")
def encoder(tiny_model_dir):
    return make_encoder(
        VJEPA2Config(path=str(tiny_model_dir), frames_per_clip=4, chunk_frames=4, batch_size=2)
    )


def _frames(n=10, size=40):
    rng = np.random.default_rng(0)
    return rng.integers(0, 255, size=(n, size, size + 8, 3), dtype=np.uint8)


def test_preprocessing_resizes_crops_and_normalises(encoder):
    x = encoder.preprocess(_frames(3))
    assert x.shape == (3, 3, 32, 32)
    assert x.mean().abs() < 3 and torch.isfinite(x).all()


def test_chunked_causal_features_encode_each_chunk_once(encoder):
    frames = _frames(10)
    features = encoder.frame_features(frames)
    assert features.shape == (10, 32)
    # frames 0-3, 4-7, 8-9 form three chunks; each chunk's frames share one embedding
    assert np.allclose(features[0], features[3]) and not np.allclose(features[3], features[4])
    np.testing.assert_allclose(
        features[4], encoder.clip_embedding(frames[4:8]), rtol=1e-4, atol=1e-5
    )


def test_prefix_mode_re_encodes_each_prefix(encoder):
    frames = _frames(6)
    exact = prefix_embeddings(encoder, frames, ProgressConfig(mode="prefix", min_context=2))
    assert exact.shape == (6, 32)
    np.testing.assert_allclose(exact[0], exact[1])  # shorter than min_context: the first window
    np.testing.assert_allclose(exact[-1], encoder.clip_embedding(frames), rtol=1e-5)
    causal = causal_prefix_embeddings(encoder.frame_features(frames))
    assert np.isfinite(causal).all()


def test_missing_model_names_the_path_and_the_fix(tmp_path):
    with pytest.raises(FileNotFoundError, match="local folder"):
        make_encoder(VJEPA2Config(path=str(tmp_path / "nowhere")))
