"""srpo_tokens: exact token log-probabilities, per-sample losses, save/load, one-shot fitting."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
import torch.nn.functional as F
from lerobot.configs import FeatureType, PolicyFeature
from lerobot.policies import make_pre_post_processors
from lerobot.utils.constants import ACTION, OBS_STATE

from srpo_lerobot.policies.srpo_tokens import SRPOTokensConfig
from srpo_lerobot.policies.srpo_tokens.modeling_srpo_tokens import (
    SRPOTokensPolicy,
    action_to_tokens,
    tokens_to_action,
)
from srpo_lerobot.rl.online.rollouts import load_policy
from srpo_lerobot.training.per_sample_loss import get_per_sample_loss

FRONT, WRIST = "observation.images.front", "observation.images.wrist"


@pytest.fixture(autouse=True)
def one_torch_thread():
    """Two threads on a shared 2-core machine run ~40x slower than one (oversubscription)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def tiny_config(image_size: int = 32, **overrides) -> SRPOTokensConfig:
    image = PolicyFeature(type=FeatureType.VISUAL, shape=(3, image_size, image_size))
    defaults = dict(
        input_features={
            FRONT: image,
            WRIST: image,
            OBS_STATE: PolicyFeature(type=FeatureType.STATE, shape=(8,)),
        },
        output_features={ACTION: PolicyFeature(type=FeatureType.ACTION, shape=(8,))},
        chunk_size=4,
        n_action_steps=4,
        n_bins=16,
        image_channels=8,
        image_embedding_dim=16,
        hidden_dim=32,
        device="cpu",
    )
    return SRPOTokensConfig(**{**defaults, **overrides})


def tiny_stats(action_low: torch.Tensor, action_high: torch.Tensor) -> dict:
    return {
        OBS_STATE: {"mean": torch.zeros(8), "std": torch.ones(8)},
        ACTION: {"min": action_low, "max": action_high},
    }


def save_tiny_checkpoint(folder: Path, seed: int = 0, **overrides) -> Path:
    """A fresh tiny policy with processors, saved the way srpo-train saves `pretrained_model`."""
    from sim_xarm7.model import JOINT_LOWER, JOINT_UPPER

    torch.manual_seed(seed)
    config = tiny_config(**overrides)
    policy = SRPOTokensPolicy(config)
    low = torch.tensor([*JOINT_LOWER, 0.0], dtype=torch.float32) / 4
    high = torch.tensor([*JOINT_UPPER, 1.0], dtype=torch.float32) / 4
    high[7] = 1.0
    pre, post = make_pre_post_processors(config, dataset_stats=tiny_stats(low, high))
    policy.save_pretrained(folder)
    pre.save_pretrained(folder)
    post.save_pretrained(folder)
    return folder


def random_batch(config: SRPOTokensConfig, size: int, seed: int = 0) -> dict:
    g = torch.Generator().manual_seed(seed)
    h = config.image_features[FRONT].shape[1]
    return {
        FRONT: torch.rand(size, 3, h, h, generator=g),
        WRIST: torch.rand(size, 3, h, h, generator=g),
        OBS_STATE: torch.randn(size, 8, generator=g),
        ACTION: torch.rand(size, config.chunk_size, 8, generator=g) * 2 - 1,
        "action_is_pad": torch.zeros(size, config.chunk_size, dtype=torch.bool),
        "task": ["put the apple into the plate"] * size,
    }


def test_log_prob_of_sampled_tokens_matches_manual_computation():
    torch.manual_seed(0)
    config = tiny_config()
    policy = SRPOTokensPolicy(config).eval()
    batch = random_batch(config, 3)
    temperature = 1.6
    tokens, log_probs = policy.sample_tokens(batch, temperature, torch.Generator().manual_seed(1))
    assert tokens.shape == (3, config.chunk_size, 8)
    logits = policy.logits(batch) / temperature
    manual = torch.distributions.Categorical(logits=logits).log_prob(tokens)
    torch.testing.assert_close(log_probs, manual)
    recomputed, log_dist = policy.token_log_probs(batch, tokens, temperature)
    torch.testing.assert_close(recomputed, manual)
    # the chunk's probability is the product over its tokens, a proper distribution over bins
    torch.testing.assert_close(log_dist.exp().sum(-1), torch.ones(3, config.chunk_size, 8))


def test_sampling_is_seeded_and_greedy_is_argmax():
    torch.manual_seed(0)
    config = tiny_config()
    policy = SRPOTokensPolicy(config).eval()
    batch = random_batch(config, 2)
    a, _ = policy.sample_tokens(batch, 1.0, torch.Generator().manual_seed(5))
    b, _ = policy.sample_tokens(batch, 1.0, torch.Generator().manual_seed(5))
    c, _ = policy.sample_tokens(batch, 1.0, torch.Generator().manual_seed(6))
    assert torch.equal(a, b) and not torch.equal(a, c)
    greedy, _ = policy.sample_tokens(batch, 0.0)
    assert torch.equal(greedy, policy.logits(batch).argmax(-1))


def test_greedy_mean_decoding_is_the_expected_bin_centre_and_argmax_the_likeliest():
    torch.manual_seed(0)
    config = tiny_config()
    policy = SRPOTokensPolicy(config).eval()
    batch = random_batch(config, 2)
    probabilities = policy.logits(batch).softmax(-1)
    centres = tokens_to_action(torch.arange(config.n_bins), config.n_bins)
    argmax = policy.predict_action_chunk(batch)
    torch.testing.assert_close(argmax, tokens_to_action(probabilities.argmax(-1), config.n_bins))
    policy.config.greedy_decoding = "mean"
    mean = policy.predict_action_chunk(batch)
    torch.testing.assert_close(mean, (probabilities * centres).sum(-1))
    assert not torch.allclose(mean, argmax)
    with pytest.raises(ValueError, match="greedy_decoding"):
        tiny_config(greedy_decoding="median")


def test_tokens_round_trip_within_half_a_bin():
    actions = torch.linspace(-1, 1, 101)
    decoded = tokens_to_action(action_to_tokens(actions, 256), 256)
    assert (decoded - actions).abs().max() <= 1 / 256 + 1e-6
    assert action_to_tokens(torch.tensor([-5.0, 5.0]), 256).tolist() == [0, 255]


def test_per_sample_loss_masks_padding_and_matches_manual_cross_entropy():
    torch.manual_seed(0)
    config = tiny_config()
    policy = SRPOTokensPolicy(config)
    batch = random_batch(config, 2)
    batch["action_is_pad"][0, 2:] = True
    per_sample, _ = policy.forward(batch, reduction="none")
    assert per_sample.shape == (2,)
    logits = policy.logits(batch)
    targets = action_to_tokens(batch[ACTION], config.n_bins)
    manual = F.cross_entropy(logits[0, :2].reshape(-1, config.n_bins), targets[0, :2].reshape(-1))
    torch.testing.assert_close(per_sample[0], manual)
    # changing padded actions changes nothing; changing a real one does
    changed = {**batch, ACTION: batch[ACTION].clone()}
    changed[ACTION][0, 3] = -batch[ACTION][0, 3]
    torch.testing.assert_close(policy.forward(changed, reduction="none")[0], per_sample)
    changed[ACTION][0, 0] = -batch[ACTION][0, 0]
    assert not torch.allclose(policy.forward(changed, reduction="none")[0][0], per_sample[0])
    mean_loss, _ = policy.forward(batch)
    torch.testing.assert_close(mean_loss, per_sample.mean())
    # srpo-train finds the per-sample loss through its registry
    registered, _ = get_per_sample_loss("srpo_tokens")(policy, batch)
    torch.testing.assert_close(registered, per_sample)


def test_save_load_round_trip(tmp_path):
    folder = save_tiny_checkpoint(tmp_path / "ckpt")
    policy, pre, post = load_policy(folder)
    fresh = SRPOTokensPolicy.from_pretrained(folder)
    config = policy.config
    assert config.type == "srpo_tokens" and config.n_bins == 16 and config.chunk_size == 4
    batch = random_batch(config, 2)
    batch[OBS_STATE] = batch[OBS_STATE][:1]
    observation = {k: v[:1] for k, v in batch.items() if k not in (ACTION, "action_is_pad", "task")}
    processed = pre({**observation, "task": ["put the apple into the plate"]})
    torch.testing.assert_close(policy.logits(processed), fresh.logits(processed))
    # actions decode into the normalisation range saved with the processors
    chunk = post(policy.predict_action_chunk(processed))
    assert chunk.shape == (1, 4, 8)
    assert bool((chunk[..., 7] >= 0).all() and (chunk[..., 7] <= 1).all())


def test_one_shot_fit_reproduces_the_demonstration():
    """What one-shot SFT relies on: a few hundred steps on one chunk make greedy decoding return it."""
    torch.manual_seed(0)
    config = tiny_config()
    policy = SRPOTokensPolicy(config)
    batch = random_batch(config, 1)
    optimizer = torch.optim.Adam(policy.parameters(), lr=3e-3)
    for _ in range(150):
        loss, _ = policy.forward(batch)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    policy.eval()
    decoded = policy.predict_action_chunk(batch)
    assert (decoded - batch[ACTION]).abs().max() <= 1 / config.n_bins + 1e-6


def test_config_rejects_more_action_steps_than_the_chunk():
    with pytest.raises(ValueError, match="n_action_steps"):
        tiny_config(chunk_size=4, n_action_steps=5)
    with pytest.raises(ValueError, match="task_vocab_size"):
        tiny_config(task_vocab_size=1)
