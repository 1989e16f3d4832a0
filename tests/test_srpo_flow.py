"""srpo_flow: the compact flow-matching policy, its processors, LeRobot loading and srpo-train.

Behaviour a user relies on: one loss per sample whose mean is the batch loss and which ignores
padded action steps (AWR weights need both), a checkpoint that reloads to the same actions, a
task tokeniser that is deterministic and offline, learning (an overfit drives the loss down and
sampled chunks follow the task string), and `srpo-train --policy.type=srpo_flow` end to end.
"""

import hashlib
import json
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch
from lerobot.configs import FeatureType, PolicyFeature, PreTrainedConfig
from lerobot.datasets import LeRobotDataset
from lerobot.policies import get_policy_class, make_policy, make_pre_post_processors
from lerobot.utils.constants import OBS_LANGUAGE_ATTENTION_MASK, OBS_LANGUAGE_TOKENS

from srpo_lerobot.datasets.progress_file import PROGRESS_COLUMNS, PROGRESS_FILENAME
from srpo_lerobot.policies.srpo_flow import (
    SRPOFlowConfig,
    SRPOFlowPolicy,
    make_srpo_flow_pre_post_processors,
)
from srpo_lerobot.policies.srpo_flow.processor_srpo_flow import HashedWordTokenizer
from srpo_lerobot.scripts import train as train_script

REPO = Path(__file__).resolve().parents[1]
IMAGE_SIZE = 32
CHUNK = 4
VIEWS = ("observation.images.front", "observation.images.wrist")
TASKS = ("put the apple into the plate", "put the pear into the plate")
TINY = {
    "chunk_size": CHUNK,
    "n_action_steps": CHUNK,
    "dim_model": 32,
    "n_heads": 2,
    "dim_feedforward": 64,
    "n_prefix_layers": 1,
    "n_expert_layers": 1,
    "image_encoder_width": 8,
    "image_token_grid": 2,
    "tokenizer_vocab_size": 64,
    "tokenizer_max_length": 8,
}


def tiny_config(**overrides) -> SRPOFlowConfig:
    features = {
        key: PolicyFeature(FeatureType.VISUAL, (3, IMAGE_SIZE, IMAGE_SIZE)) for key in VIEWS
    }
    features["observation.state"] = PolicyFeature(FeatureType.STATE, (8,))
    return SRPOFlowConfig(
        device="cpu",
        input_features=features,
        output_features={"action": PolicyFeature(FeatureType.ACTION, (8,))},
        **{**TINY, **overrides},
    )


def make_batch(tasks: list[str], seed: int = 0) -> dict[str, torch.Tensor]:
    """A normalised batch as the preprocessor hands it to the policy."""
    g = torch.Generator().manual_seed(seed)
    n = len(tasks)
    tokens = HashedWordTokenizer(TINY["tokenizer_vocab_size"])(
        tasks, max_length=TINY["tokenizer_max_length"]
    )
    batch = {key: torch.randn(n, 3, IMAGE_SIZE, IMAGE_SIZE, generator=g) for key in VIEWS}
    batch["observation.state"] = torch.randn(n, 8, generator=g)
    batch["action"] = torch.randn(n, CHUNK, 8, generator=g)
    batch["action_is_pad"] = torch.zeros(n, CHUNK, dtype=torch.bool)
    batch[OBS_LANGUAGE_TOKENS] = tokens["input_ids"]
    batch[OBS_LANGUAGE_ATTENTION_MASK] = tokens["attention_mask"]
    return batch


def seeded_loss(policy: SRPOFlowPolicy, batch, reduction: str, seed: int = 0) -> torch.Tensor:
    torch.manual_seed(seed)
    return policy.forward(batch, reduction=reduction)[0]


@pytest.fixture(scope="module", autouse=True)
def one_torch_thread():
    """Two threads on a shared 2-core machine spin against each other: 20x slower steps."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture
def policy() -> SRPOFlowPolicy:
    torch.manual_seed(0)
    return SRPOFlowPolicy(tiny_config())


def test_forward_backward_reaches_every_parameter(policy):
    loss, metrics = policy.forward(make_batch(list(TASKS) * 2))
    assert loss.ndim == 0 and torch.isfinite(loss)
    assert metrics["flow_matching_loss"] == pytest.approx(loss.item())
    loss.backward()
    no_grad = [n for n, p in policy.named_parameters() if p.grad is None or not p.grad.any()]
    assert no_grad == []


def test_per_sample_loss_averages_to_the_mean_loss(policy):
    batch = make_batch(list(TASKS) * 3)
    per_sample = seeded_loss(policy, batch, "none")
    assert per_sample.shape == (6,)
    torch.testing.assert_close(per_sample.mean(), seeded_loss(policy, batch, "mean"))
    with pytest.raises(ValueError, match="reduction"):
        policy.forward(batch, reduction="sum")


def test_padded_action_steps_do_not_change_the_loss(policy):
    batch = make_batch(list(TASKS) * 2)
    batch["action_is_pad"][0, 2:] = True
    before = seeded_loss(policy, batch, "none")
    batch["action"][0, 2:] += 100.0  # LeRobot pads with copies of the last action; any value
    torch.testing.assert_close(seeded_loss(policy, batch, "none"), before, rtol=1e-6, atol=1e-6)
    batch["action"][0, 1] += 1.0  # a real step of sample 0: its loss, and only its loss, moves
    after = seeded_loss(policy, batch, "none")
    assert not torch.isclose(after[0], before[0])
    torch.testing.assert_close(after[1:], before[1:], rtol=1e-6, atol=1e-6)


def test_hashed_word_tokenizer_is_deterministic_and_case_insensitive():
    tokenizer = HashedWordTokenizer(1024)
    out = tokenizer(["Put the apple into the plate.", "put the pear"], max_length=8)
    ids, mask = out["input_ids"], out["attention_mask"]
    assert ids.shape == mask.shape == (2, 8)
    assert mask.sum(dim=1).tolist() == [6, 3]
    assert ids[0, :2].tolist() == ids[1, :2].tolist()  # "put the", whatever the case
    assert ids[0, 2] != ids[1, 2]  # apple vs pear
    assert (ids[~mask] == 0).all() and (ids[mask] > 0).all()
    # Fixed ids (a checkpoint's embedding rows depend on them): BLAKE2b, not Python's salted hash.
    digest = hashlib.blake2b(b"apple", digest_size=8).digest()
    assert ids[0, 2] == 1 + int.from_bytes(digest, "little") % 1023
    assert tokenizer(["a b c d e"], max_length=3)["input_ids"].shape == (1, 3)


def test_config_rejects_more_executed_steps_than_the_chunk():
    with pytest.raises(ValueError, match="n_action_steps"):
        tiny_config(n_action_steps=CHUNK + 1)
    with pytest.raises(ValueError, match="tokenizer_vocab_size"):
        tiny_config(tokenizer_vocab_size=1)


def test_select_action_pops_the_predicted_chunk_then_samples_anew(policy):
    batch = {k: v[:1] for k, v in make_batch([TASKS[0]]).items()}
    torch.manual_seed(3)
    chunk = policy.predict_action_chunk(batch)
    torch.manual_seed(3)
    popped = [policy.select_action(batch) for _ in range(CHUNK)]
    torch.testing.assert_close(torch.stack(popped, dim=1), chunk)
    assert not torch.equal(policy.select_action(batch), popped[0])  # a new chunk, new noise
    policy.reset()
    torch.manual_seed(3)
    torch.testing.assert_close(policy.select_action(batch), chunk[:, 0])


def test_save_pretrained_round_trip_gives_identical_actions(policy, tmp_path):
    batch = make_batch(list(TASKS))
    policy.save_pretrained(tmp_path)
    loaded = SRPOFlowPolicy.from_pretrained(tmp_path)
    assert json.loads((tmp_path / "config.json").read_text())["type"] == "srpo_flow"
    noise = torch.randn(2, CHUNK, 8, generator=torch.Generator().manual_seed(1))
    expected = policy.predict_action_chunk(batch, noise=noise)
    torch.testing.assert_close(loaded.predict_action_chunk(batch, noise=noise), expected)
    assert get_policy_class("srpo_flow") is SRPOFlowPolicy


def test_overfit_drives_the_loss_down_and_follows_the_task():
    """Memorise 8 chunks; samples 0 and 1 see the same images and state but different tasks."""
    torch.manual_seed(0)
    policy = SRPOFlowPolicy(tiny_config())
    batch = make_batch(list(TASKS) * 4)
    for key in (*VIEWS, "observation.state"):
        batch[key][1] = batch[key][0]

    def eval_loss() -> float:
        with torch.no_grad():
            return float(
                torch.stack([seeded_loss(policy, batch, "mean", s) for s in range(4)]).mean()
            )

    preset = policy.config.get_optimizer_preset()
    optimizer = preset.build(policy.get_optim_params())
    initial = eval_loss()
    for _ in range(500):
        loss, _ = policy.forward(batch)
        optimizer.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(policy.parameters(), preset.grad_clip_norm)
        optimizer.step()
    assert eval_loss() < initial / 5

    torch.manual_seed(0)
    sampled = policy.predict_action_chunk({k: v[:2] for k, v in batch.items()})
    own = (sampled - batch["action"][:2]).square().mean(dim=(1, 2))
    swapped = (sampled - batch["action"][:2].flip(0)).square().mean(dim=(1, 2))
    assert (own < swapped / 4).all()


EPISODE_LENGTH = 8


def write_dataset(root: Path) -> None:
    """Two episodes, one per task: two small video views, state, action chunks, the task string."""
    image = {
        "dtype": "video",
        "shape": (IMAGE_SIZE, IMAGE_SIZE, 3),
        "names": ["height", "width", "channels"],
    }
    features = {key: image for key in VIEWS}
    features["observation.state"] = {"dtype": "float32", "shape": (8,), "names": None}
    features["action"] = {"dtype": "float32", "shape": (8,), "names": None}
    ds = LeRobotDataset.create(
        "local/srpo_flow_tiny", fps=10, features=features, root=root, video_backend="pyav"
    )
    rng = np.random.default_rng(0)
    for task in TASKS:
        for _ in range(EPISODE_LENGTH):
            frame = {key: rng.integers(0, 255, image["shape"], np.uint8) for key in VIEWS}
            frame["observation.state"] = rng.standard_normal(8).astype(np.float32)
            frame["action"] = rng.standard_normal(8).astype(np.float32)
            ds.add_frame({**frame, "task": task})
        ds.save_episode(parallel_encoding=False)
    ds.finalize()


def write_progress(root: Path) -> None:
    """The progress file srpo-score would write; the first episode is the better one."""
    frames = pd.read_parquet(next((root / "data").rglob("*.parquet")))
    frames = frames[["index", "episode_index", "frame_index"]].copy()
    progress = (frames["frame_index"] + 1) / EPISODE_LENGTH
    frames["progress"] = frames["progress_sparse"] = frames["progress_dense"] = progress
    frames["delta"] = 1 / EPISODE_LENGTH
    frames["advantage"] = np.where(frames["episode_index"] == 0, 1.0, -1.0)
    frames[list(PROGRESS_COLUMNS)].to_parquet(root / PROGRESS_FILENAME)


def test_srpo_train_writes_a_checkpoint_lerobot_loads_and_runs(tmp_path, monkeypatch):
    """The recipe + `--policy.type` via LeRobot's plugin flag, AWR-weighted, 3 steps."""
    from srpo_lerobot.policies.srpo_flow.processor_srpo_flow import (
        HashedWordTokenizerProcessorStep,
    )

    root, out = tmp_path / "data", tmp_path / "run"
    write_dataset(root)
    write_progress(root)
    argv = [
        "srpo-train",
        f"--config_path={REPO / 'policies' / 'srpo_flow_small.yaml'}",
        "--policy.discover_packages_path=srpo_lerobot.policies.srpo_flow",
        *(f"--policy.{key}={value}" for key, value in TINY.items()),
        f"--dataset.root={root}",
        "--batch_size=4",
        "--steps=3",
        f"--output_dir={out}",
        "--seed=0",
    ]
    monkeypatch.setattr(sys, "argv", argv)
    train_script.main()

    pretrained = out / "checkpoints" / "last" / "pretrained_model"
    train_config = json.loads((pretrained / "train_config.json").read_text())
    assert train_config["policy"]["type"] == "srpo_flow" and train_config["weighting"] == "awr"
    config = PreTrainedConfig.from_pretrained(pretrained)
    config.pretrained_path = pretrained
    dataset = LeRobotDataset("local/srpo_flow_tiny", root=root, video_backend="pyav")
    policy = make_policy(config, ds_meta=dataset.meta)
    assert isinstance(policy, SRPOFlowPolicy) and set(policy.config.input_features) == {
        *VIEWS,
        "observation.state",
    }
    preprocessor, postprocessor = make_pre_post_processors(config, pretrained_path=str(pretrained))
    (tokenizer,) = [
        s for s in preprocessor.steps if isinstance(s, HashedWordTokenizerProcessorStep)
    ]
    assert tokenizer.vocab_size == TINY["tokenizer_vocab_size"]

    frame = dataset[0]
    observation = {key: frame[key][None] for key in (*VIEWS, "observation.state")}
    observation["task"] = frame["task"]
    batch = preprocessor(observation)
    stats = dataset.meta.stats["observation.state"]
    expected_state = (frame["observation.state"] - torch.as_tensor(stats["mean"])) / (
        torch.as_tensor(stats["std"]) + 1e-8
    )
    torch.testing.assert_close(batch["observation.state"][0], expected_state.float())
    assert batch[OBS_LANGUAGE_ATTENTION_MASK].sum() == len(TASKS[0].split())
    action = postprocessor(policy.select_action(batch))
    assert action.shape == (1, 8) and torch.isfinite(action).all()


def test_fresh_processors_normalise_with_dataset_stats_and_invert_on_actions():
    config = tiny_config()
    stats = {
        "observation.state": {"mean": torch.full((8,), 2.0), "std": torch.full((8,), 4.0)},
        "action": {"mean": torch.arange(8.0), "std": torch.full((8,), 0.5)},
        **{key: {"mean": torch.zeros(3, 1, 1), "std": torch.ones(3, 1, 1)} for key in VIEWS},
    }
    preprocessor, postprocessor = make_srpo_flow_pre_post_processors(config, stats)
    observation = {key: torch.rand(3, IMAGE_SIZE, IMAGE_SIZE) for key in VIEWS}
    observation["observation.state"] = torch.full((8,), 6.0)
    observation["task"] = TASKS[1]
    batch = preprocessor(observation)
    torch.testing.assert_close(batch["observation.state"], torch.ones(1, 8))
    assert batch[OBS_LANGUAGE_TOKENS].shape == (1, TINY["tokenizer_max_length"])
    torch.testing.assert_close(postprocessor(torch.zeros(1, 8)), torch.arange(8.0)[None])
