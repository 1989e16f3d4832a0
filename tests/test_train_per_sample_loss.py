"""Per-sample losses for ACT and Diffusion: same objective as LeRobot's, but one value per sample."""

import pytest
import torch
from lerobot.configs.types import FeatureType, PolicyFeature
from lerobot.policies.act.configuration_act import ACTConfig
from lerobot.policies.act.modeling_act import ACTPolicy
from lerobot.policies.diffusion.configuration_diffusion import DiffusionConfig
from lerobot.policies.diffusion.modeling_diffusion import DiffusionPolicy

from srpo_lerobot.training.per_sample_loss import (
    PerSampleLossModel,
    get_per_sample_loss,
    masked_mean_per_sample,
)

BATCH, CHUNK = 4, 4
INPUTS = {
    "observation.state": PolicyFeature(type=FeatureType.STATE, shape=(8,)),
    "observation.environment_state": PolicyFeature(type=FeatureType.ENV, shape=(6,)),
}
OUTPUTS = {"action": PolicyFeature(type=FeatureType.ACTION, shape=(8,))}


def tiny_act(dropout: float = 0.1) -> ACTPolicy:
    torch.manual_seed(0)
    config = ACTConfig(
        input_features=INPUTS,
        output_features=OUTPUTS,
        device="cpu",
        pretrained_backbone_weights=None,
        chunk_size=CHUNK,
        n_action_steps=CHUNK,
        dim_model=16,
        dim_feedforward=32,
        n_heads=2,
        n_encoder_layers=1,
        n_decoder_layers=1,
        latent_dim=4,
        dropout=dropout,
    )
    return ACTPolicy(config).train()


def tiny_diffusion() -> DiffusionPolicy:
    torch.manual_seed(0)
    config = DiffusionConfig(
        input_features=INPUTS,
        output_features=OUTPUTS,
        device="cpu",
        n_obs_steps=2,
        horizon=8,
        n_action_steps=4,
        down_dims=(16, 32),
        diffusion_step_embed_dim=16,
        num_train_timesteps=20,
    )
    return DiffusionPolicy(config).train()


def make_batch(n_obs_steps: int | None, horizon: int, pad_last: int = 0) -> dict[str, torch.Tensor]:
    """A random batch whose every sample has its last `pad_last` action steps padded."""
    generator = torch.Generator().manual_seed(1)
    obs_shape = (BATCH,) if n_obs_steps is None else (BATCH, n_obs_steps)
    is_pad = torch.zeros(BATCH, horizon, dtype=torch.bool)
    if pad_last:
        is_pad[:, -pad_last:] = True
    return {
        "observation.state": torch.randn(*obs_shape, 8, generator=generator),
        "observation.environment_state": torch.randn(*obs_shape, 6, generator=generator),
        "action": torch.randn(BATCH, horizon, 8, generator=generator),
        "action_is_pad": is_pad,
    }


def seeded(fn, *args):
    torch.manual_seed(42)
    return fn(*args)


@pytest.mark.parametrize("pad_last", [0, 2])
@pytest.mark.parametrize(
    ("make_policy", "n_obs_steps", "horizon"),
    [(tiny_act, None, CHUNK), (tiny_diffusion, 2, 8)],
    ids=["act", "diffusion"],
)
def test_mean_of_per_sample_losses_is_lerobots_loss(make_policy, n_obs_steps, horizon, pad_last):
    """With equal padding per sample, uniform weights reproduce the policy's own masked loss."""
    policy = make_policy()
    batch = make_batch(n_obs_steps, horizon, pad_last)
    reference, _ = seeded(policy.forward, batch)
    per_sample, _ = seeded(PerSampleLossModel(policy), batch)
    assert per_sample.shape == (BATCH,)
    torch.testing.assert_close(per_sample.mean(), reference)


def test_masked_mean_ignores_padded_steps_of_each_sample():
    error = torch.tensor([[[1.0], [3.0], [100.0]], [[2.0], [2.0], [2.0]]])
    is_pad = torch.tensor([[False, False, True], [False, False, False]])
    torch.testing.assert_close(masked_mean_per_sample(error, is_pad), torch.tensor([2.0, 2.0]))


def test_act_padded_action_targets_do_not_count():
    """Whatever the dataset pads an episode's end with has no effect on that sample's loss."""
    policy = tiny_act().eval()  # no VAE encoder, no dropout: predictions depend on observations
    batch = make_batch(None, CHUNK, pad_last=2)
    changed = {**batch, "action": batch["action"].clone()}
    changed["action"][0, -2:] += 100.0
    loss, _ = PerSampleLossModel(policy)(batch)
    loss_changed, _ = PerSampleLossModel(policy)(changed)
    torch.testing.assert_close(loss_changed, loss)


def test_act_kl_term_is_per_sample():
    """One sample's loss (L1 + KL) does not depend on what the other samples contain."""
    policy = tiny_act(dropout=0.0)
    batch = make_batch(None, CHUNK)
    others_changed = {key: value.clone() for key, value in batch.items()}
    for key in ("observation.state", "observation.environment_state", "action"):
        others_changed[key][1:] = torch.randn_like(others_changed[key][1:])
    loss, metrics = seeded(PerSampleLossModel(policy), batch)
    loss_changed, _ = seeded(PerSampleLossModel(policy), others_changed)
    assert metrics["kld_loss"] > 0
    torch.testing.assert_close(loss_changed[0], loss[0])
    assert not torch.allclose(loss_changed[1:], loss[1:])


def test_unknown_policy_lists_known_ones():
    with pytest.raises(ValueError, match="known policies: act, diffusion"):
        get_per_sample_loss("vqbet")
