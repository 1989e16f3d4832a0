"""The library behind srpo-train (usage and flags: `srpo_lerobot/scripts/train.py`): LeRobot's
training loop with each sample's loss weighted by a registered weighting."""

import errno
import logging
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from lerobot.common.train_utils import (
    get_step_checkpoint_dir,
    load_training_batch_size,
    load_training_num_processes,
    load_training_state,
    save_checkpoint,
    should_save_checkpoint,
)
from lerobot.configs import parser
from lerobot.configs.default import DatasetConfig
from lerobot.configs.policies import PreTrainedConfig
from lerobot.configs.train import TrainPipelineConfig
from lerobot.datasets import (
    EpisodeAwareSampler,
    LeRobotDatasetMetadata,
    compute_sampler_state,
)
from lerobot.datasets.factory import make_dataset
from lerobot.optim.factory import make_optimizer_and_scheduler
from lerobot.policies import make_policy, make_pre_post_processors
from lerobot.scripts.lerobot_train import _dataloader_worker_kwargs
from lerobot.utils.constants import (
    ACTION,
    CHECKPOINTS_DIR,
    LAST_CHECKPOINT_LINK,
    OBS_PREFIX,
    PRETRAINED_MODEL_DIR,
)
from lerobot.utils.feature_utils import dataset_to_policy_features
from lerobot.utils.random_utils import set_seed
from lerobot.utils.utils import cycle, init_logging
from tqdm import tqdm

from srpo_lerobot.datasets.checkpointed_dataset import check_committed
from srpo_lerobot.datasets.progress_file import (
    PROGRESS_FILENAME,
    dataset_frames,
    load_progress,
    scored_episodes,
)
from srpo_lerobot.training.advantage_conditioning import (
    INDICATOR_KEY,
    AdvantageIndicatorStep,
    RECAPConfig,
    conditioned_feature,
    make_indicator,
    with_indicator_dimension,
)
from srpo_lerobot.training.checks import (
    DiskFullError,
    TrainingInterrupted,
    check_checkpoint_files,
    resume_hint,
    warn_on_outlier_frames,
    warn_on_progress_mismatch,
)
from srpo_lerobot.training.per_sample_loss import PerSampleLossModel, get_per_sample_loss
from srpo_lerobot.training.renamed_features import (
    check_rename_map,
    install_frames_reader,
    make_renamed_dataset,
    renamed_metadata,
)
from srpo_lerobot.training.weighting import (
    DEFAULT_WEIGHTING,
    AWRConfig,
    IndexedWeights,
    LayoutBalanceConfig,
    RABCConfig,
    WeightedFrameSampler,
    WeightingContext,
    effective_sample_size,
    get_weighting,
    layout_balanced,
    success_episodes,
)
from srpo_lerobot.utils.atomic_files import atomic_path


@dataclass
class LocalDatasetConfig(DatasetConfig):
    """A LeRobotDataset on local disk: `--dataset.root` is enough, nothing is downloaded."""

    repo_id: str = ""  # defaults to local/<root folder name>
    video_backend: str = "pyav"  # torchcodec cannot load on these machines


@dataclass
class SRPOTrainConfig(TrainPipelineConfig):
    """lerobot-train's config plus the sample weighting and what it reads."""

    dataset: LocalDatasetConfig = field(default_factory=LocalDatasetConfig)
    # Sample weighting, one of srpo_lerobot.training.weighting.WEIGHTINGS: awr, awr_state, awr_prefix, awr_phase,
    # awr_trajectory, path_bc, awr_pace, awr_phase_pace, bc, filtered_bc, rabc, recap (advantage-conditioned,
    # training.advantage_conditioning).
    weighting: str = DEFAULT_WEIGHTING
    # Train on the successful episodes only, with the weighting's weights on their frames
    # (filtered_bc is bc with it): separates what a weighting does among successes from what its
    # failure frames add.
    successes_only: bool = False
    awr: AWRConfig = field(default_factory=AWRConfig)
    rabc: RABCConfig = field(default_factory=RABCConfig)
    recap: RECAPConfig = field(default_factory=RECAPConfig)
    # Per-frame progress / advantages; defaults to <dataset.root>/srpo_progress.parquet.
    progress_path: Path | None = None
    # Draw frames in proportion to their weight (plain mean loss) instead of weighting the loss
    # of uniformly drawn frames: the same objective with full batches (WeightedFrameSampler).
    # Only for weightings with a fixed weight per frame (all but rabc).
    weighted_sampling: bool = False
    # Repeated tries from one start scene count as one episode (LayoutBalanceConfig): for
    # buffers of the policy's own rollouts, several tries per layout.
    layout_balance: LayoutBalanceConfig = field(default_factory=LayoutBalanceConfig)
    # Observation features the policy reads (e.g. state only); None = all of the dataset's.
    input_features: list[str] | None = None
    num_workers: int = 0
    log_freq: int = 100
    save_freq: int = 1000
    env_eval_freq: int = 0

    def unsupported_options(self) -> dict[str, str]:
        """lerobot-train options srpo-train does not implement, each with what to use instead."""
        options = {
            "--sample_weighting": (self.sample_weighting is not None, "use --weighting"),
            "--env": (self.env is not None, "evaluate checkpoints with srpo-eval"),
            "--peft": (self.peft is not None, "train the full policy"),
            "--dataset.streaming": (self.dataset.streaming, "use a local dataset"),
            "--dataset.eval_split / --eval_steps": (
                self.dataset.eval_split > 0 or self.eval_steps > 0,
                "evaluate checkpoints with srpo-eval",
            ),
            "--wandb.enable": (self.wandb.enable, "read the log / progress bar"),
            "--save_checkpoint_to_hub / --policy.push_to_hub": (
                self.save_checkpoint_to_hub
                or (self.policy is not None and self.policy.push_to_hub and self.policy.repo_id),
                "upload OUT/checkpoints/last/pretrained_model yourself",
            ),
        }
        return {name: hint for name, (is_set, hint) in options.items() if is_set}

    def validate(self) -> None:
        weighting = get_weighting(self.weighting)
        if self.weighted_sampling and not weighting.fixed_per_frame:
            raise ValueError(
                f"--weighted_sampling=true needs a fixed weight per frame; --weighting="
                f"{self.weighting} computes its weights per batch: use --weighted_sampling=false"
            )
        if self.layout_balance.enable and not weighting.fixed_per_frame:
            raise ValueError(
                f"--layout_balance.enable=true needs a fixed weight per frame; --weighting="
                f"{self.weighting} computes its weights per batch"
            )
        if self.seed is None:
            raise ValueError("--seed is required: runs must be reproducible")
        if self.steps < 1:
            raise ValueError(f"--steps must be >= 1 (training steps to run), got {self.steps}")
        unsupported = self.unsupported_options()
        if unsupported:
            raise ValueError(
                "srpo-train does not support "
                + "; ".join(f"{name} ({hint})" for name, hint in unsupported.items())
            )
        if self.policy is not None:
            self.policy.push_to_hub = False  # nothing is uploaded (LeRobot's default is True)
        # LeRobot allows --rename_map for pretrained policies only; srpo-train renames the
        # dataset's keys instead (training.renamed_features), which works for fresh ones too
        rename_map, self.rename_map = self.rename_map, {}
        super().validate()
        self.rename_map = rename_map
        if self.dataset.root is None:
            raise ValueError("--dataset.root is required: the folder of a LeRobotDataset (v3)")
        if not (Path(self.dataset.root) / "meta" / "info.json").is_file():
            raise FileNotFoundError(
                f"No LeRobotDataset at --dataset.root={self.dataset.root} (meta/info.json is "
                "missing): record one with srpo-record, or fix the path."
            )
        check_committed(Path(self.dataset.root))
        if not self.dataset.repo_id:
            self.dataset.repo_id = f"local/{Path(self.dataset.root).name}"
        get_per_sample_loss(self.policy.type)
        without_backbone_download(self.policy)
        if self.progress_path is None:
            self.progress_path = Path(self.dataset.root) / PROGRESS_FILENAME


def without_backbone_download(policy: PreTrainedConfig) -> None:
    """ACT/Diffusion default to ImageNet backbone weights, a download: default to none instead.

    Diffusion then uses group norm (its batch norm is meant for pretrained statistics). Any other
    spelling of weights is kept, so `IMAGENET1K_V1` (the same weights) opts in to the download.
    """
    fields = type(policy).__dataclass_fields__
    if "pretrained_backbone_weights" not in fields:
        return
    default = fields["pretrained_backbone_weights"].default
    if default is None or policy.pretrained_backbone_weights != default:
        return
    # A warning: validate() runs before init_logging, and this departs from lerobot-train's default.
    logging.warning(
        f"srpo-train: --policy.pretrained_backbone_weights={default} (the {policy.type} default) -> "
        "null: those ImageNet weights are a download (download.pytorch.org) and runs here are "
        "offline; where it is reachable, pass --policy.pretrained_backbone_weights=IMAGENET1K_V1 "
        "to start from them"
    )
    policy.pretrained_backbone_weights = None
    if "use_group_norm" in fields:
        policy.use_group_norm = True


def observation_features(meta: LeRobotDatasetMetadata) -> dict:
    """The dataset's observation features as LeRobot policy features."""
    return {
        key: feature
        for key, feature in dataset_to_policy_features(meta.features).items()
        if key.startswith(OBS_PREFIX)
    }


def select_input_features(cfg: SRPOTrainConfig, meta: LeRobotDatasetMetadata) -> None:
    """Restrict the policy's inputs to `cfg.input_features` (e.g. state only for fast CPU runs)."""
    if cfg.input_features is None:
        return
    features = observation_features(meta)
    unknown = sorted(set(cfg.input_features) - set(features))
    if unknown:
        raise ValueError(
            f"--input_features {unknown} are not in the dataset; it has: {', '.join(features)}"
        )
    cfg.policy.input_features = {key: features[key] for key in cfg.input_features}


def widen_for_indicator(cfg: SRPOTrainConfig, meta: LeRobotDatasetMetadata) -> str:
    """recap: the policy's state input one dimension wider than the dataset's (the indicator);
    returns that feature. Derived from the dataset each time, so a resumed run agrees."""
    if not cfg.policy.input_features:
        cfg.policy.input_features = observation_features(meta)
    target = conditioned_feature(cfg.policy.input_features)
    base_dim = meta.features[target]["shape"][0]
    cfg.policy.input_features = with_indicator_dimension(
        cfg.policy.input_features, target, base_dim
    )
    return target


def make_processors(cfg: SRPOTrainConfig, dataset, device: torch.device, indicator_target=None):
    """LeRobot's processors: fresh from dataset stats (plus recap's indicator step after
    normalisation), or the checkpoint's own when resuming."""
    if cfg.resume:
        return make_pre_post_processors(
            cfg.policy,
            pretrained_path=str(cfg.policy.pretrained_path),
            preprocessor_overrides={"device_processor": {"device": device.type}},
        )
    preprocessor, postprocessor = make_pre_post_processors(
        cfg.policy, dataset_stats=dataset.meta.stats
    )
    if indicator_target is not None:
        preprocessor.steps.append(AdvantageIndicatorStep(target=indicator_target))
    return preprocessor, postprocessor


def save_checkpoint_atomically(checkpoint_dir: Path, **checkpoint) -> None:
    """LeRobot's `save_checkpoint` into a temp dir, then rename it and repoint `last`."""
    with atomic_path(checkpoint_dir) as tmp_dir:
        save_checkpoint(checkpoint_dir=tmp_dir, **checkpoint)
    with atomic_path(checkpoint_dir.parent / LAST_CHECKPOINT_LINK) as tmp_link:
        tmp_link.symlink_to(checkpoint_dir.name)


class NonFiniteLossError(RuntimeError):
    """The loss became NaN/inf; the run stops and keeps its last good checkpoint."""


@parser.wrap()
def train(cfg: SRPOTrainConfig) -> Path:
    """Train `cfg.policy` with weighted per-sample losses; returns the last checkpoint dir."""
    cfg.validate()
    if cfg.resume:  # before LeRobot loads them: its errors do not name the file
        check_checkpoint_files(Path(cfg.checkpoint_path))
    try:
        return _train(cfg)
    except KeyboardInterrupt:
        raise TrainingInterrupted(resume_hint(cfg.output_dir, "interrupted")) from None
    except OSError as error:
        if error.errno != errno.ENOSPC:
            raise
        raise DiskFullError(
            resume_hint(cfg.output_dir, f"the disk is full ({error}); free some space")
        ) from None


def _train(cfg: SRPOTrainConfig) -> Path:
    from accelerate import Accelerator
    from accelerate.utils import DistributedDataParallelKwargs

    # As lerobot-train: `--policy.use_amp` picks torch.autocast's default dtype for the device.
    autocast_dtype = torch.get_autocast_dtype(torch.device(cfg.policy.device).type)
    accelerator = Accelerator(
        step_scheduler_with_optimizer=False,
        mixed_precision={torch.bfloat16: "bf16", torch.float16: "fp16"}[autocast_dtype]
        if cfg.policy.use_amp
        else None,
        kwargs_handlers=[DistributedDataParallelKwargs(find_unused_parameters=True)],
        cpu=cfg.policy.device == "cpu",
    )
    init_logging(accelerator=accelerator)
    is_main = accelerator.is_main_process
    set_seed(cfg.seed, accelerator=accelerator)
    device = accelerator.device

    meta = LeRobotDatasetMetadata(cfg.dataset.repo_id, root=cfg.dataset.root)
    weighting = get_weighting(cfg.weighting)
    if weighting.successes_only or cfg.successes_only:
        wanted = set(cfg.dataset.episodes or meta.episodes["episode_index"])
        cfg.dataset.episodes = sorted(wanted & set(success_episodes(meta)))
    if weighting.reads_progress:
        scored = scored_episodes(load_progress(Path(cfg.progress_path), meta), meta)
        if scored is not None:  # a progress file for some episodes: train on those
            wanted = set(cfg.dataset.episodes or meta.episodes["episode_index"])
            cfg.dataset.episodes = sorted(wanted & set(scored))
    if cfg.rename_map:
        check_rename_map(cfg.rename_map, meta)
    select_input_features(cfg, renamed_metadata(meta, cfg.rename_map))
    dataset = make_renamed_dataset(cfg, cfg.rename_map) if cfg.rename_map else make_dataset(cfg)
    indicator_target = None
    if weighting.conditions_on_advantage:
        indicator_target = widen_for_indicator(cfg, renamed_metadata(meta, cfg.rename_map))
    policy = make_policy(cfg.policy, ds_meta=dataset.meta)
    install_frames_reader(dataset, policy.config, cfg.rename_map)
    preprocessor, postprocessor = make_processors(cfg, dataset, device, indicator_target)
    optimizer, lr_scheduler = make_optimizer_and_scheduler(cfg, policy)
    ctx = WeightingContext(
        meta=meta,
        progress_path=Path(cfg.progress_path),
        chunk_size=len(policy.config.action_delta_indices),
        device=device,
        awr=cfg.awr,
        rabc=cfg.rabc,
    )
    weighter = weighting.make(ctx)
    if cfg.layout_balance.enable:
        trained = dataset.episodes or list(meta.episodes["episode_index"])
        weighter = layout_balanced(weighter, meta, trained, cfg.layout_balance, device)
    indicator = make_indicator(ctx, cfg.recap, cfg.seed) if indicator_target else None
    if is_main:
        logging.info(f"weighting {cfg.weighting}: {weighter.get_stats()}")
        if indicator is not None:
            logging.info(f"advantage indicator on {indicator_target}: {indicator.get_stats()}")
        warn_on_progress_mismatch(cfg.weighting, Path(cfg.progress_path), meta, policy.config)
        warn_on_outlier_frames(meta, [*policy.config.input_features, ACTION], cfg.rename_map or {})

    step = 0
    sampler_args = dict(
        episode_indices_to_use=dataset.episodes,
        drop_n_last_frames=getattr(cfg.policy, "drop_n_last_frames", 0),
        shuffle=True,
        seed=cfg.seed,
        absolute_to_relative_idx=dataset.absolute_to_relative_idx,
    )
    bounds = dataset.meta.episodes["dataset_from_index"], dataset.meta.episodes["dataset_to_index"]
    # the progress bar's ess: of each batch's loss weights, or, when frames are drawn by weight
    # (every drawn frame then weighs 1), of the weights the draw follows, as a share of the frames
    drawn_ess = None
    if cfg.weighted_sampling:
        drawn_ess = f"{weighter.get_stats()['ess_fraction']:.1%} of frames"
        sampler = WeightedFrameSampler(*bounds, weights_of=weighter.weights_of, **sampler_args)
        frames, _ = dataset_frames(meta)  # the weight is in the draw: every loss counts once
        weighter = IndexedWeights("sampled", frames, np.ones(len(frames)), device)
    else:
        sampler = EpisodeAwareSampler(*bounds, **sampler_args)
    if cfg.resume:
        step, optimizer, lr_scheduler = load_training_state(
            cfg.checkpoint_path, optimizer, lr_scheduler
        )
        sampler.load_state_dict(
            compute_sampler_state(
                step,
                len(sampler),
                load_training_batch_size(cfg.checkpoint_path) or cfg.batch_size,
                load_training_num_processes(cfg.checkpoint_path) or accelerator.num_processes,
            )
        )
    dataloader = torch.utils.data.DataLoader(
        dataset,
        batch_size=cfg.batch_size,
        sampler=sampler,
        num_workers=cfg.num_workers,
        generator=torch.Generator().manual_seed(cfg.seed),
        pin_memory=device.type == "cuda",
        drop_last=False,
        **_dataloader_worker_kwargs(cfg),
    )
    model, optimizer, dataloader, lr_scheduler = accelerator.prepare(
        PerSampleLossModel(policy), optimizer, dataloader, lr_scheduler
    )
    model.train()

    checkpoints = cfg.output_dir / CHECKPOINTS_DIR

    def save(at_step: int) -> None:
        if is_main:
            save_checkpoint_atomically(
                get_step_checkpoint_dir(cfg.output_dir, cfg.steps, at_step),
                step=at_step,
                cfg=cfg,
                policy=accelerator.unwrap_model(model).policy,
                optimizer=optimizer,
                scheduler=lr_scheduler,
                preprocessor=preprocessor,
                postprocessor=postprocessor,
                num_processes=accelerator.num_processes,
                batch_size=cfg.batch_size,
            )
        accelerator.wait_for_everyone()

    progbar = tqdm(total=cfg.steps, initial=step, desc="srpo-train", disable=not is_main)
    dl_iter = cycle(dataloader)
    last_saved = step
    while step < cfg.steps:
        batch = next(dl_iter)
        weights, _ = weighter.compute_batch_weights(batch)
        if indicator is not None:
            batch[INDICATOR_KEY] = indicator.batch_values(batch["index"], step)
        for key in dataset.meta.camera_keys:
            if key in batch and batch[key].dtype == torch.uint8:
                batch[key] = batch[key].to(torch.float32) / 255.0
        batch = preprocessor(batch)

        with accelerator.autocast():
            per_sample_loss, metrics = model(batch)
        # Global weighted mean: DDP averages gradients over ranks, hence the num_processes factor.
        all_weights = accelerator.gather(weights.detach())
        weighted_sum = (weights * per_sample_loss).sum()
        loss = weighted_sum * accelerator.num_processes / all_weights.sum().clamp_min(1e-12)
        all_losses = accelerator.gather(loss.detach().reshape(1))
        if not torch.isfinite(all_losses).all():
            params_ok = all(torch.isfinite(p).all() for p in model.parameters())
            if cfg.save_checkpoint and params_ok and step > last_saved:
                save(step)  # weights after `step` finite updates are still good
                last_saved = step
            raise NonFiniteLossError(
                f"non-finite loss {all_losses.tolist()} at step {step + 1}; stopped. Last good "
                f"checkpoint: {checkpoints / LAST_CHECKPOINT_LINK if last_saved else 'none'}. "
                "Lower --optimizer.lr or check the dataset / progress file."
            )

        accelerator.backward(loss)
        max_norm = cfg.optimizer.grad_clip_norm if cfg.optimizer.grad_clip_norm > 0 else math.inf
        grad_norm = accelerator.clip_grad_norm_(model.parameters(), max_norm)
        optimizer.step()
        optimizer.zero_grad()
        if lr_scheduler is not None:
            lr_scheduler.step()
        step += 1

        progbar.update(1)
        progbar.set_postfix(
            loss=f"{all_losses.mean().item():.4f}",
            ess=drawn_ess or f"{effective_sample_size(all_weights):.1f}/{len(all_weights)}",
        )
        if is_main and cfg.log_freq > 0 and step % cfg.log_freq == 0:
            logging.info(
                f"step {step} loss {all_losses.mean().item():.4f} grad_norm {grad_norm:.3f} "
                f"ess {effective_sample_size(all_weights):.1f}/{len(all_weights)} {metrics}"
            )
        if cfg.save_checkpoint and should_save_checkpoint(step, cfg.save_freq, cfg.steps):
            save(step)
            last_saved = step
    progbar.close()
    accelerator.end_training()
    return checkpoints / LAST_CHECKPOINT_LINK / PRETRAINED_MODEL_DIR
