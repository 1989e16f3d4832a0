"""`--weighting=recap` (advantage-conditioned training, RECAP style) on test_train's synthetic
dataset: which frames are told "good", the indicator in the trained batches, the checkpoint that
LeRobot's loaders run told "good" (exact resume: test_train's resume test, `act_recap`)."""

import numpy as np
import pytest
import torch
from lerobot.datasets import LeRobotDataset, LeRobotDatasetMetadata
from lerobot.policies.act.modeling_act import ACTPolicy
from lerobot.processor import PolicyProcessorPipeline
from test_train import (
    ENV_STATE_DIM,
    EPISODE_LENGTH,
    SUCCESS,
    TINY_ACT,
    run_train,
    train_error,
    write_dataset,
    write_progress,
)

from srpo_lerobot.datasets.progress_file import PROGRESS_FILENAME
from srpo_lerobot.training.advantage_conditioning import (
    INDICATOR_KEY,
    AdvantageIndicatorStep,
    RECAPConfig,
    make_indicator,
)
from srpo_lerobot.training.per_sample_loss import PER_SAMPLE_LOSSES
from srpo_lerobot.training.weighting import AWRConfig, RABCConfig, WeightingContext


@pytest.fixture(scope="module")
def dataset_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("data") / "synthetic"
    write_dataset(root)
    write_progress(root)
    return root


def indicator_for(root, cfg: RECAPConfig, seed: int = 0):
    meta = LeRobotDatasetMetadata("local/synthetic", root=root)
    ctx = WeightingContext(meta, root / PROGRESS_FILENAME, 4, torch.device("cpu"), AWRConfig(),
                           RABCConfig())  # fmt: skip
    return make_indicator(ctx, cfg, seed)


def test_good_frames_are_those_above_the_quantile_of_state_relative_advantage(dataset_root):
    """The synthetic progress file gives success frames A = +1 and failure frames A = -1, half the
    frames each: at the median, exactly the successful episodes' frames are good."""
    indicator = indicator_for(dataset_root, RECAPConfig(quantile=0.5, dropout=0.0))
    values = indicator.batch_values(torch.arange(len(SUCCESS) * EPISODE_LENGTH), step=0)
    expected = np.repeat([1.0 if ok else -1.0 for ok in SUCCESS], EPISODE_LENGTH)
    np.testing.assert_array_equal(values.numpy(), expected)
    assert indicator.get_stats()["good_share"] == pytest.approx(0.5)


def test_dropout_hides_the_configured_share_and_depends_on_seed_and_step(dataset_root):
    indicator = indicator_for(dataset_root, RECAPConfig(quantile=0.5, dropout=0.3))
    index = torch.arange(len(SUCCESS) * EPISODE_LENGTH).repeat(200)
    draws = indicator.batch_values(index, step=5)
    assert (draws == 0).float().mean().item() == pytest.approx(0.3, abs=0.02)
    assert torch.equal(draws, indicator.batch_values(index, step=5))
    assert not torch.equal(draws, indicator.batch_values(index, step=6))


def test_step_appends_the_batch_indicator_in_training_and_good_at_inference():
    step = AdvantageIndicatorStep(target="observation.environment_state")
    state = torch.zeros(3, 4)
    trained = step.observation({"observation.environment_state": state,
                                INDICATOR_KEY: torch.tensor([1.0, -1.0, 0.0])})  # fmt: skip
    assert INDICATOR_KEY not in trained
    assert trained["observation.environment_state"][:, -1].tolist() == [1.0, -1.0, 0.0]
    deployed = step.observation({"observation.environment_state": state})
    assert deployed["observation.environment_state"].shape == (3, 5)
    assert deployed["observation.environment_state"][:, -1].tolist() == [1.0, 1.0, 1.0]
    # with observation time steps (Diffusion's n_obs_steps), one value per sample
    stacked = step.observation({"observation.environment_state": torch.zeros(2, 3, 4),
                                INDICATOR_KEY: torch.tensor([1.0, -1.0])})  # fmt: skip
    assert stacked["observation.environment_state"][..., -1].tolist() == [[1.0] * 3, [-1.0] * 3]


def test_recap_trains_on_the_indicator_and_the_checkpoint_runs_told_good(
    dataset_root, tmp_path, monkeypatch
):
    seen = []
    act_loss = PER_SAMPLE_LOSSES["act"]

    def recording_loss(policy, batch):
        seen.append((batch["index"].clone(), batch["observation.environment_state"][:, -1].clone()))
        return act_loss(policy, batch)

    monkeypatch.setitem(PER_SAMPLE_LOSSES, "act", recording_loss)
    out = tmp_path / "run"
    run_train(monkeypatch, f"--dataset.root={dataset_root}", *TINY_ACT, "--weighting=recap",
              "--recap.quantile=0.5", "--steps=4", f"--output_dir={out}", "--seed=2")  # fmt: skip
    index = torch.cat([i for i, _ in seen])
    indicator = torch.cat([v for _, v in seen])
    success_frame = torch.as_tensor(np.repeat(SUCCESS, EPISODE_LENGTH))[index]
    assert set(indicator.tolist()) <= {-1.0, 0.0, 1.0}
    assert (indicator[success_frame] >= 0).all() and (indicator[~success_frame] <= 0).all()
    assert (indicator == 0).any() and (indicator != 0).any()  # dropout, and values kept

    pretrained = out / "checkpoints" / "last" / "pretrained_model"
    policy = ACTPolicy.from_pretrained(pretrained).eval()
    assert policy.config.input_features["observation.environment_state"].shape == (
        ENV_STATE_DIM + 1,
    )
    # LeRobot's own loader rebuilds the indicator step from the checkpoint (by class path)
    preprocessor = PolicyProcessorPipeline.from_pretrained(
        pretrained, config_filename="policy_preprocessor.json"
    )
    assert isinstance(preprocessor.steps[-1], AdvantageIndicatorStep)
    frame = LeRobotDataset("local/synthetic", root=dataset_root, video_backend="pyav")[0]
    observation = {
        key: frame[key][None] for key in ("observation.state", "observation.environment_state")
    }
    batch = preprocessor(observation)
    assert batch["observation.environment_state"].shape == (1, ENV_STATE_DIM + 1)
    assert batch["observation.environment_state"][0, -1].item() == 1.0
    with torch.no_grad():
        assert torch.isfinite(policy.select_action(batch)).all()


def test_bad_recap_options_are_clear_errors(dataset_root, tmp_path, monkeypatch):
    args = [f"--dataset.root={dataset_root}", *TINY_ACT, "--weighting=recap", "--steps=1",
            f"--output_dir={tmp_path / 'run'}", "--seed=0"]  # fmt: skip
    assert "--recap.quantile must be in (0, 1)" in train_error(
        monkeypatch, *args, "--recap.quantile=1.5"
    )
    assert "appends its indicator" in train_error(
        monkeypatch, *[a for a in args if not a.startswith("--input_features")],
        "--input_features=[observation.images.front]",
    )  # fmt: skip


def test_srpo_eval_runs_a_recap_checkpoint_and_refuses_one_without_its_step(tmp_path):
    """The env gives the state without the indicator; srpo-eval accepts the one-wider policy
    input only when the checkpoint's preprocessor appends it."""
    from lerobot.configs.types import FeatureType, PolicyFeature
    from test_eval import ENV_STATE_DIM as SIM_ENV_DIM
    from test_eval import STATE_INPUTS, eval_config, save_tiny_act

    from srpo_lerobot.eval.evaluate import evaluate

    wider = {**STATE_INPUTS, "observation.environment_state": PolicyFeature(
        type=FeatureType.ENV, shape=(SIM_ENV_DIM + 1,))}  # fmt: skip
    checkpoint = save_tiny_act(tmp_path / "plain", wider)
    with pytest.raises(ValueError, match="do not match the env"):
        evaluate(eval_config(checkpoint, tmp_path / "eval_plain", num_episodes=1))
    preprocessor = PolicyProcessorPipeline.from_pretrained(
        checkpoint, config_filename="policy_preprocessor.json"
    )
    preprocessor.steps.append(AdvantageIndicatorStep(target="observation.environment_state"))
    preprocessor.save_pretrained(checkpoint)
    info = evaluate(eval_config(checkpoint, tmp_path / "eval_recap", num_episodes=1))
    assert info["aggregated"]["num_episodes"] == 1


def test_srpo_weights_shows_recaps_indicator_beside_the_unit_weights(dataset_root):
    from srpo_lerobot.training.weights_file import INDICATOR_COLUMN, frame_weights, summarise

    meta = LeRobotDatasetMetadata("local/synthetic", root=dataset_root)
    ctx = WeightingContext(meta, dataset_root / PROGRESS_FILENAME, 4, torch.device("cpu"),
                           AWRConfig(), RABCConfig())  # fmt: skip
    frames = frame_weights("recap", ctx, RECAPConfig(quantile=0.5))
    assert (frames["weight"] == 1.0).all()
    expected = np.repeat([1.0 if ok else -1.0 for ok in SUCCESS], EPISODE_LENGTH)
    np.testing.assert_array_equal(frames[INDICATOR_COLUMN].to_numpy(), expected)
    summary = summarise(frames, meta)
    assert summary["good_share_of_failed_frames"] == 0.0
    assert summary["good_share_of_successful_frames"] == 1.0
