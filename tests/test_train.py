"""srpo-train end to end on a small synthetic LeRobotDataset v3 and its progress file.

The dataset has the contract's features (two small videos, state, environment state, action,
next.success, per-episode success); actions follow a fixed linear map of the state in successful
episodes and are noise in failed ones. The progress file's advantages are +1 on success frames and
-1 on failure frames (a known rule), so AWR should learn the successful map.
"""

import json
import math
import pickle
import shutil
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest
import torch
from lerobot.configs.parser import load_plugin
from lerobot.datasets import LeRobotDataset
from lerobot.policies import make_pre_post_processors
from lerobot.policies.act.modeling_act import ACTPolicy
from lerobot.policies.diffusion.modeling_diffusion import DiffusionPolicy
from lerobot.processor import PolicyProcessorPipeline
from safetensors.torch import load_file

from srpo_lerobot.datasets.frames import FramesInMemory, use_policy_frames_reader
from srpo_lerobot.datasets.progress_file import PROGRESS_FILENAME
from srpo_lerobot.scripts import train as train_script
from srpo_lerobot.training import trainer as train_module
from srpo_lerobot.training.per_sample_loss import PER_SAMPLE_LOSSES
from srpo_lerobot.training.weighting import WEIGHTINGS

REPO = Path(__file__).resolve().parents[1]
ENV_STATE_DIM = 6
IMAGE_SIZE = 32
EPISODE_LENGTH = 12
SUCCESS = (True, False, True, False)
TINY_ACT = [
    "--policy.type=act",
    "--policy.device=cpu",
    "--policy.chunk_size=4",
    "--policy.n_action_steps=4",
    "--policy.dim_model=32",
    "--policy.dim_feedforward=64",
    "--policy.n_heads=2",
    "--policy.n_encoder_layers=1",
    "--policy.n_decoder_layers=1",
    "--policy.n_vae_encoder_layers=1",
    "--policy.latent_dim=4",
    "--input_features=[observation.state,observation.environment_state]",
    "--batch_size=4",
]
TINY_DIFFUSION = [
    "--policy.type=diffusion",
    "--policy.device=cpu",
    "--policy.crop_shape=null",
    "--policy.n_obs_steps=2",
    "--policy.horizon=8",
    "--policy.n_action_steps=4",
    "--policy.down_dims=[16,32]",
    "--policy.diffusion_step_embed_dim=16",
    "--policy.spatial_softmax_num_keypoints=8",
    "--policy.num_train_timesteps=20",
    "--batch_size=2",
]
TINY_ACT_IMAGES = [a for a in TINY_ACT if not a.startswith(("--input_features", "--batch_size"))]
STATE_ONLY = "--input_features=[observation.state,observation.environment_state]"
STATE_TO_ACTION = np.random.default_rng(123).standard_normal((8, 8)).astype(np.float32) / 3


def write_dataset(root: Path) -> None:
    """A LeRobotDataset v3 with the recorder's features and per-episode `success` metadata."""
    image = {
        "dtype": "video",
        "shape": (IMAGE_SIZE, IMAGE_SIZE, 3),
        "names": ["height", "width", "channels"],
    }
    features = {
        "observation.images.front": image,
        "observation.images.wrist": image,
        "observation.state": {"dtype": "float32", "shape": (8,), "names": None},
        "observation.environment_state": {
            "dtype": "float32",
            "shape": (ENV_STATE_DIM,),
            "names": None,
        },
        "action": {"dtype": "float32", "shape": (8,), "names": None},
        "next.success": {"dtype": "bool", "shape": (1,), "names": None},
    }
    ds = LeRobotDataset.create(
        "local/synthetic", fps=10, features=features, root=root, video_backend="pyav"
    )
    rng = np.random.default_rng(0)
    for success in SUCCESS:
        state = rng.standard_normal(8).astype(np.float32)
        for t in range(EPISODE_LENGTH):
            noise = rng.standard_normal(8).astype(np.float32)
            action = state @ STATE_TO_ACTION if success else noise
            ds.add_frame(
                {
                    "observation.images.front": rng.integers(0, 255, image["shape"], np.uint8),
                    "observation.images.wrist": rng.integers(0, 255, image["shape"], np.uint8),
                    "observation.state": state,
                    "observation.environment_state": np.tile(state[:3], 2),
                    "action": action.astype(np.float32),
                    "next.success": np.array([success and t == EPISODE_LENGTH - 1]),
                    "task": "put the apple in the bowl",
                }
            )
            state = (0.8 * state + 0.3 * noise).astype(np.float32)
        ds.save_episode(parallel_encoding=False)
    ds.finalize()
    # srpo-record stores per-episode success in the episode table; do the same here.
    for path in (root / "meta" / "episodes").rglob("*.parquet"):
        episodes = pd.read_parquet(path)
        episodes["success"] = [SUCCESS[i] for i in episodes["episode_index"]]
        episodes["expert_mode"] = [
            "clean" if SUCCESS[i] else "drop" for i in episodes["episode_index"]
        ]
        episodes.to_parquet(path)


def write_progress(root: Path, num_frames: int | None = None) -> None:
    """The progress file srpo-score would write, from a known rule (success: +1, failure: -1)."""
    frames = pd.read_parquet(next((root / "data").rglob("*.parquet")))
    frames = frames[["index", "episode_index", "frame_index"]].head(num_frames)
    success = np.array([SUCCESS[e] for e in frames["episode_index"]])
    progress = np.where(success, (frames["frame_index"] + 1) / EPISODE_LENGTH, 0.2)
    delta = np.diff(progress, prepend=0.0)
    frames["progress"] = progress
    frames["delta"] = delta
    frames["advantage"] = np.where(success, 1.0, -1.0)
    frames["progress_sparse"] = progress
    frames["progress_dense"] = progress
    frames.to_parquet(root / PROGRESS_FILENAME)


@pytest.fixture(scope="module")
def dataset_root(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("data") / "synthetic"
    write_dataset(root)
    write_progress(root)
    return root


def run_train(monkeypatch, *args: str) -> None:
    """Run the srpo-train CLI in this process with `args`."""
    monkeypatch.setattr(sys, "argv", ["srpo-train", *args])
    train_script.main()


def train_error(monkeypatch, *args: str) -> str:
    """The one-line error srpo-train exits with."""
    with pytest.raises(SystemExit) as exit_info:
        run_train(monkeypatch, *args)
    assert exit_info.value.code != 0
    return str(exit_info.value)


def checkpoint_weights(out: Path, step: str = "last") -> dict[str, torch.Tensor]:
    return load_file(out / "checkpoints" / step / "pretrained_model" / "model.safetensors")


def assert_same_weights(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> None:
    assert a.keys() == b.keys()
    for key in a:
        torch.testing.assert_close(a[key], b[key], rtol=0, atol=0, msg=key)


def record_trained_frames(monkeypatch, policy_type: str = "act") -> list[torch.Tensor]:
    """Make the policy's loss record the dataset `index` of every frame it trains on."""
    loss_fn = PER_SAMPLE_LOSSES[policy_type]
    seen = []

    def recording_loss(policy, batch):
        seen.append(batch["index"].clone())
        if not policy.config.image_features:  # state-only runs do not decode the videos
            assert not {"observation.images.front", "observation.images.wrist"} & set(batch)
        return loss_fn(policy, batch)

    monkeypatch.setitem(PER_SAMPLE_LOSSES, policy_type, recording_loss)
    return seen


def test_checkpoint_is_lerobot_loadable(dataset_root, tmp_path, monkeypatch):
    """The default command leaves a policy + processors that LeRobot's own loaders accept."""
    out = tmp_path / "run"
    args = [f"--dataset.root={dataset_root}", *TINY_ACT, "--weighting=awr", "--steps=3"]
    run_train(monkeypatch, *args, f"--output_dir={out}", "--seed=1")
    pretrained = out / "checkpoints" / "last" / "pretrained_model"
    assert (out / "checkpoints" / "last").resolve() == out / "checkpoints" / "000003"
    assert (
        json.loads((out / "checkpoints/last/training_state/training_step.json").read_text())["step"]
        == 3
    )

    policy = ACTPolicy.from_pretrained(pretrained).eval()
    assert set(policy.config.input_features) == {
        "observation.state",
        "observation.environment_state",
    }
    preprocessor = PolicyProcessorPipeline.from_pretrained(
        pretrained, config_filename="policy_preprocessor.json"
    )
    _, postprocessor = make_pre_post_processors(policy.config, pretrained_path=str(pretrained))
    frame = LeRobotDataset("local/synthetic", root=dataset_root, video_backend="pyav")[0]
    observation = {
        key: frame[key][None] for key in ("observation.state", "observation.environment_state")
    }
    with torch.no_grad():
        action = postprocessor(policy.select_action(preprocessor(observation)))
    assert action.shape == (1, 8) and torch.isfinite(action).all()


def rewind_to_step_3(out: Path) -> None:
    """Leave run `out` as if killed after its step-3 checkpoint, before step 6 was written."""
    shutil.rmtree(out / "checkpoints" / "000006")
    (out / "checkpoints" / "last").unlink()
    (out / "checkpoints" / "last").symlink_to("000003")


@pytest.mark.parametrize(
    "policy_args",
    [TINY_ACT, [*TINY_DIFFUSION, STATE_ONLY], [*TINY_ACT, "--weighting=recap"]],
    ids=["act", "diffusion", "act_recap"],  # recap: its indicator dropout is drawn per step too
)
def test_same_seed_same_weights_and_resume_is_exact(
    dataset_root, tmp_path, monkeypatch, policy_args
):
    """A run resumed from its step-3 checkpoint ends with the uninterrupted run's weights."""
    args = [f"--dataset.root={dataset_root}", *policy_args, "--steps=6", "--save_freq=3"]
    first, second, other_seed = tmp_path / "first", tmp_path / "second", tmp_path / "other"
    run_train(monkeypatch, *args, f"--output_dir={first}", "--seed=7")
    run_train(monkeypatch, *args, f"--output_dir={second}", "--seed=7")
    assert_same_weights(checkpoint_weights(first), checkpoint_weights(second))
    run_train(monkeypatch, *args, f"--output_dir={other_seed}", "--seed=8")
    first_weights, other_weights = checkpoint_weights(first), checkpoint_weights(other_seed)
    assert any(not torch.equal(first_weights[k], other_weights[k]) for k in first_weights)

    rewind_to_step_3(second)
    seen = record_trained_frames(monkeypatch, policy_args[0].removeprefix("--policy.type="))
    run_train(monkeypatch, "--resume=true", f"--output_dir={second}")
    assert len(seen) == 3  # only steps 4..6 ran
    assert (second / "checkpoints" / "last").resolve().name == "000006"
    assert_same_weights(checkpoint_weights(first), checkpoint_weights(second))


def test_nan_loss_stops_and_keeps_last_good_checkpoint(dataset_root, tmp_path, monkeypatch):
    act_loss = PER_SAMPLE_LOSSES["act"]
    calls = []

    def loss_that_turns_nan(policy, batch):
        calls.append(1)
        loss, metrics = act_loss(policy, batch)
        return (loss * math.nan if len(calls) > 4 else loss), metrics

    monkeypatch.setitem(PER_SAMPLE_LOSSES, "act", loss_that_turns_nan)
    out = tmp_path / "run"
    args = [f"--dataset.root={dataset_root}", *TINY_ACT, "--steps=10", "--save_freq=3"]
    message = train_error(monkeypatch, *args, f"--output_dir={out}", "--seed=1")
    assert message.startswith("srpo-train: error: non-finite loss") and "step 5" in message
    last = (out / "checkpoints" / "last").resolve()
    assert last.name == "000004"  # the 4 finite updates are kept
    assert all(torch.isfinite(w).all() for w in checkpoint_weights(out).values())
    assert sorted(p.name for p in (out / "checkpoints").iterdir()) == ["000003", "000004", "last"]


@pytest.mark.parametrize(
    "flags", [["--weighting=filtered_bc"], ["--weighting=awr", "--successes_only=true"]]
)
def test_filtered_bc_trains_on_successful_episodes_only(dataset_root, tmp_path, monkeypatch, flags):
    seen = record_trained_frames(monkeypatch)
    out = tmp_path / "run"
    args = [f"--dataset.root={dataset_root}", *TINY_ACT, *flags, "--steps=6"]
    run_train(monkeypatch, *args, f"--output_dir={out}", "--seed=1")
    episodes = torch.cat(seen) // EPISODE_LENGTH
    assert len(episodes) == 6 * 4 and all(SUCCESS[e] for e in episodes.tolist())


@pytest.mark.parametrize(
    ("setup", "message"),
    [
        (lambda root: (root / PROGRESS_FILENAME).unlink(), "srpo-score"),
        (lambda root: write_progress(root, num_frames=EPISODE_LENGTH + 1), "srpo-score"),
    ],
    ids=["missing", "other-dataset"],
)
def test_bad_progress_file_says_to_run_srpo_score(
    dataset_root, tmp_path, monkeypatch, setup, message
):
    root = tmp_path / "copy"
    shutil.copytree(dataset_root, root)
    setup(root)
    args = [f"--dataset.root={root}", *TINY_ACT, "--weighting=awr_state", "--steps=1"]
    args.append(f"--output_dir={tmp_path / 'o'}")
    assert message in train_error(monkeypatch, *args)


def test_missing_dataset_is_a_clear_error(tmp_path, monkeypatch):
    args = [f"--dataset.root={tmp_path / 'nowhere'}", *TINY_ACT, f"--output_dir={tmp_path}/o"]
    assert "No LeRobotDataset at" in train_error(monkeypatch, *args)


def test_lerobot_options_srpo_train_does_not_implement_are_refused(tmp_path, monkeypatch):
    args = [f"--dataset.root={tmp_path}", *TINY_ACT, "--sample_weighting.type=rabc"]
    message = train_error(monkeypatch, *args, f"--output_dir={tmp_path}/o")
    assert "--sample_weighting (use --weighting)" in message


def test_unknown_policy_lists_known_ones(dataset_root, tmp_path, monkeypatch):
    args = [f"--dataset.root={dataset_root}", "--policy.type=vqbet", "--policy.device=cpu"]
    assert "known policies: act, diffusion" in train_error(
        monkeypatch, *args, f"--output_dir={tmp_path}/o"
    )


@pytest.mark.parametrize(
    ("policy_args", "policy_class"),
    [([*TINY_ACT_IMAGES, "--batch_size=2"], ACTPolicy), (TINY_DIFFUSION, DiffusionPolicy)],
    ids=["act", "diffusion"],
)
def test_trains_from_images(dataset_root, tmp_path, monkeypatch, policy_args, policy_class):
    """Both policies train from the two cameras with defaults that download nothing."""
    out = tmp_path / "run"
    args = [f"--dataset.root={dataset_root}", *policy_args, "--weighting=awr", "--steps=2"]
    run_train(monkeypatch, *args, f"--output_dir={out}", "--seed=1")
    policy = policy_class.from_pretrained(out / "checkpoints" / "last" / "pretrained_model")
    assert {"observation.images.front", "observation.images.wrist"} <= set(
        policy.config.image_features
    )
    assert policy.config.pretrained_backbone_weights is None
    assert getattr(policy.config, "use_group_norm", True)
    assert all(torch.isfinite(w).all() for w in checkpoint_weights(out).values())


def test_accelerate_two_processes_write_the_single_process_checkpoint_format(
    dataset_root, tmp_path, monkeypatch
):
    """`accelerate launch` with 2 CPU processes trains one model in LeRobot's checkpoint layout."""
    args = [f"--dataset.root={dataset_root}", *TINY_ACT, "--steps=2", "--seed=3"]
    single, multi = tmp_path / "single", tmp_path / "multi"
    run_train(monkeypatch, *args, f"--output_dir={single}")
    launch = [sys.executable, "-m", "accelerate.commands.launch", "--multi_gpu"]
    launch += ["--num_processes=2", "--num_machines=1", "--mixed_precision=no"]
    launch += ["--dynamo_backend=no", "-m", "srpo_lerobot.scripts.train"]
    done = subprocess.run(
        [*launch, *args, f"--output_dir={multi}"], cwd=REPO, capture_output=True, text=True
    )
    assert done.returncode == 0, done.stderr[-3000:]

    def layout(out: Path) -> list[str]:
        last = out / "checkpoints" / "last"
        return sorted(str(p.relative_to(last)) for p in last.rglob("*"))

    assert layout(multi) == layout(single)
    step = json.loads((multi / "checkpoints/last/training_state/training_step.json").read_text())
    assert step == {"step": 2, "num_processes": 2, "batch_size": 4}
    config = "checkpoints/last/pretrained_model/config.json"
    assert json.loads((multi / config).read_text()) == json.loads((single / config).read_text())
    multi_weights, single_weights = checkpoint_weights(multi), checkpoint_weights(single)
    assert {k: v.shape for k, v in multi_weights.items()} == {
        k: v.shape for k, v in single_weights.items()
    }
    ACTPolicy.from_pretrained(multi / "checkpoints" / "last" / "pretrained_model")


@pytest.mark.parametrize("recipe", sorted((REPO / "policies").glob("*.yaml")), ids=lambda p: p.stem)
def test_policy_recipes_parse_into_trainable_configs(recipe, dataset_root, tmp_path, monkeypatch):
    load_plugin("srpo_lerobot.policies")  # as srpo-train's main does, for the project's policies
    args = [f"--dataset.root={dataset_root}", f"--output_dir={tmp_path / 'o'}", "--seed=0"]
    monkeypatch.setattr(sys, "argv", ["srpo-train", *args])
    cfg = train_module.SRPOTrainConfig.from_pretrained(recipe, cli_args=args)
    cfg.validate()
    assert cfg.policy.type in PER_SAMPLE_LOSSES and cfg.weighting in WEIGHTINGS
    assert getattr(cfg.policy, "pretrained_backbone_weights", None) is None


def test_every_weighting_trains_under_the_policy_benchmarks_recipe(
    dataset_root, tmp_path, monkeypatch
):
    """srpo-bench policy (and regimes) train every arm with act_state_bench.yaml, which draws
    frames by weight; a per-batch weighting (rabc) gets --weighted_sampling=false from it."""
    from srpo_lerobot.benchmarks.policy import per_batch_weighting_args

    load_plugin("srpo_lerobot.policies")
    recipe = REPO / "policies" / "act_state_bench.yaml"
    for weighting in WEIGHTINGS:
        args = [f"--dataset.root={dataset_root}", f"--output_dir={tmp_path / 'o'}", "--seed=0",
                f"--weighting={weighting}", *per_batch_weighting_args(weighting)]  # fmt: skip
        monkeypatch.setattr(sys, "argv", ["srpo-train", *args])
        cfg = train_module.SRPOTrainConfig.from_pretrained(recipe, cli_args=args)
        cfg.validate()
        assert cfg.weighted_sampling == WEIGHTINGS[weighting].fixed_per_frame


def test_state_recipe_runs(dataset_root, tmp_path, monkeypatch):
    out = tmp_path / "run"
    recipe = REPO / "policies" / "act_state_small.yaml"
    args = [f"--config_path={recipe}", f"--dataset.root={dataset_root}", "--steps=2"]
    run_train(monkeypatch, *args, "--batch_size=4", f"--output_dir={out}", "--seed=0")
    assert (
        ACTPolicy.from_pretrained(out / "checkpoints/last/pretrained_model").config.chunk_size == 10
    )


def test_the_runs_own_command_with_resume_continues_it(dataset_root, tmp_path, monkeypatch):
    """A run started from a recipe (--config_path) resumes when its own command is given again
    with --resume=true, as srpo-bench's interrupted stages do: the checkpoint's saved config
    replaces the recipe, and the run ends as the uninterrupted one."""
    recipe = REPO / "policies" / "act_state_small.yaml"
    args = [f"--config_path={recipe}", f"--dataset.root={dataset_root}", "--steps=6",
            "--save_freq=3", "--batch_size=4", "--seed=0"]  # fmt: skip
    first, second = tmp_path / "first", tmp_path / "second"
    run_train(monkeypatch, *args, f"--output_dir={first}")
    run_train(monkeypatch, *args, f"--output_dir={second}")
    rewind_to_step_3(second)
    seen = record_trained_frames(monkeypatch)
    run_train(monkeypatch, *args, f"--output_dir={second}", "--resume=true")
    assert len(seen) == 3  # only steps 4..6 ran
    assert_same_weights(checkpoint_weights(first), checkpoint_weights(second))


def test_weighted_sampling_run_resumes_exactly(dataset_root, tmp_path, monkeypatch):
    """With frames drawn by AWR weight, an interrupted run still ends with the uninterrupted
    run's weights (the draws are a function of seed and epoch, like LeRobot's shuffle)."""
    seen = record_trained_frames(monkeypatch)
    args = [f"--dataset.root={dataset_root}", *TINY_ACT, "--weighting=awr",
            "--weighted_sampling=true", "--steps=6", "--save_freq=3", "--seed=3"]  # fmt: skip
    first, second = tmp_path / "first", tmp_path / "second"
    run_train(monkeypatch, *args, f"--output_dir={first}")
    run_train(monkeypatch, *args, f"--output_dir={second}")
    rewind_to_step_3(second)
    del seen[:]
    run_train(monkeypatch, "--resume=true", f"--output_dir={second}")
    assert len(seen) == 3
    assert_same_weights(checkpoint_weights(first), checkpoint_weights(second))


def test_weighted_frame_sampler_follows_the_weights_and_its_state() -> None:
    from srpo_lerobot.training.weighting import WeightedFrameSampler

    starts, ends = [0, 100], [100, 300]  # episode 1's frames weigh 4x episode 0's
    weights = lambda frames: np.where(frames < 100, 1.0, 4.0)  # noqa: E731
    sampler = WeightedFrameSampler(starts, ends, shuffle=True, seed=5, weights_of=weights)
    draws = np.array([i for _ in range(20) for i in sampler])
    assert len(draws) == 20 * 300
    assert abs((draws >= 100).mean() - 800 / 900) < 0.02  # 200 frames x 4 vs 100 frames x 1

    again = WeightedFrameSampler(starts, ends, shuffle=True, seed=5, weights_of=weights)
    again.load_state_dict({"epoch": 1, "start_index": 120})
    assert list(again) == draws[300 + 120 : 600].tolist()  # resume mid-epoch: same draws

    from lerobot.datasets import EpisodeAwareSampler

    uniform = WeightedFrameSampler(starts, ends, shuffle=True, seed=5, weights_of=np.ones_like)
    assert list(uniform) == list(EpisodeAwareSampler(starts, ends, shuffle=True, seed=5))


def test_weighted_sampling_with_per_batch_weights_is_refused(dataset_root, tmp_path, monkeypatch):
    args = [f"--dataset.root={dataset_root}", *TINY_ACT, "--weighting=rabc",
            "--weighted_sampling=true", "--steps=2", f"--output_dir={tmp_path / 'r'}", "--seed=1"]  # fmt: skip
    assert "--weighted_sampling=false" in train_error(monkeypatch, *args)


def test_layout_balance_trains_on_the_weightings_episodes_and_refuses_per_batch_weights(
    dataset_root, tmp_path, monkeypatch
):
    seen = record_trained_frames(monkeypatch)
    args = [f"--dataset.root={dataset_root}", *TINY_ACT, "--weighting=filtered_bc",
            "--layout_balance.enable=true", "--weighted_sampling=true", "--steps=3",
            f"--output_dir={tmp_path / 'run'}", "--seed=1"]  # fmt: skip
    run_train(monkeypatch, *args)
    episodes = torch.cat(seen) // EPISODE_LENGTH
    assert len(episodes) == 3 * 4 and all(SUCCESS[e] for e in episodes.tolist())
    refused = [f"--dataset.root={dataset_root}", *TINY_ACT, "--weighting=rabc",
               "--layout_balance.enable=true", "--steps=2", f"--output_dir={tmp_path / 'r'}",
               "--seed=1"]  # fmt: skip
    assert "--layout_balance.enable=true needs a fixed weight per frame" in train_error(
        monkeypatch, *refused
    )


@pytest.mark.parametrize("episodes", [None, [1, 3]])
def test_policy_frames_reader_gives_lerobots_items(dataset_root, episodes):
    """Rows and action chunks served from memory equal LeRobot's own reads, padding included."""
    args = dict(
        root=dataset_root,
        episodes=episodes,
        delta_timestamps={"action": [i / 10 for i in range(4)]},
        video_backend="pyav",
    )
    stock = LeRobotDataset("local/synthetic", **args)
    fast = LeRobotDataset("local/synthetic", **args)
    # The reader only asks which cameras the policy reads: the front one here.
    policy = SimpleNamespace(image_features={"observation.images.front": None})
    use_policy_frames_reader(fast, policy)
    assert isinstance(fast.reader.hf_dataset, FramesInMemory)
    fast = pickle.loads(pickle.dumps(fast))  # as DataLoader workers (--num_workers > 0) get it
    assert len(fast) == len(stock)
    for i in range(len(stock)):
        want, got = stock[i], fast[i]
        assert set(got) == set(want) - {"observation.images.wrist"}
        for key, value in got.items():
            if isinstance(value, torch.Tensor):
                assert value.dtype == want[key].dtype, key
                torch.testing.assert_close(value, want[key], rtol=0, atol=0, msg=key)
            else:
                assert value == want[key], key


@pytest.mark.parametrize("config_name", ["act", "diffusion"])
def test_backbone_download_is_turned_off_with_one_warning_and_can_be_kept(config_name, caplog):
    from lerobot.configs.policies import PreTrainedConfig

    config_class = PreTrainedConfig.get_choice_class(config_name)
    policy = config_class()
    with caplog.at_level("WARNING"):
        train_module.without_backbone_download(policy)
    assert policy.pretrained_backbone_weights is None
    warnings = [
        r.getMessage() for r in caplog.records if "pretrained_backbone_weights" in r.getMessage()
    ]
    assert len(warnings) == 1, warnings
    assert "download" in warnings[0] and "offline" in warnings[0]
    assert "--policy.pretrained_backbone_weights=IMAGENET1K_V1" in warnings[0]

    kept = config_class(pretrained_backbone_weights="IMAGENET1K_V1")
    caplog.clear()
    train_module.without_backbone_download(kept)
    assert kept.pretrained_backbone_weights == "IMAGENET1K_V1"
    assert not caplog.records
