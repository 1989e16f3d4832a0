"""Progress constructions (--progress.method): how one task's episodes get their per-step
progress from the task's successes. `paper` (the SRPO paper's), `aligned` (one scale for
successes and failures) and the benchmark oracle `ground_truth`, registered in PROGRESS_METHODS."""

from __future__ import annotations

import abc
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from srpo_lerobot.datasets.episodes import (
    DatasetError,
    EpisodeReader,
)
from srpo_lerobot.datasets.states import state_features, state_row_index
from srpo_lerobot.rewards.srpo.alignment import (
    AlignedReferences,
    aligned_progress,
    fit_references,
    step_embeddings,
)
from srpo_lerobot.rewards.srpo.encoders import Encoder
from srpo_lerobot.rewards.srpo.progress import (
    FailureScale,
    failure_progress,
    failure_progress_episode_max,
)
from srpo_lerobot.utils.stages import KEY_WHEN_SET

MODES = ("causal", "prefix")


@dataclass
class ProgressConfig:
    # How episodes get their per-step progress (PROGRESS_METHODS): paper (the SRPO paper's
    # construction), aligned (one scale for successes and failures, set by the task's successes) or
    # ground_truth (a benchmark oracle: the sim's sim.progress feature, not a progress model).
    # paper stays the default: on put_apple awr_state trained on aligned progress scored 70 of 100
    # against 95 of 100 on paper progress (bench/results/policy_aligned.json, docs/progress-model.md).
    method: str = "paper"
    # causal: every frame/chunk encoded once and aggregated causally, O(T) encoder work.
    # prefix: the paper's re-encoding of every prefix [0..t], O(T^2); to check fidelity on short episodes.
    mode: str = "causal"
    # prefix mode: shortest window encoded (the paper starts from a 10-frame window).
    min_context: int = 10
    # paper: failures' progress is alpha * sigmoid(z); successes end at 1.
    alpha: float = 0.8
    # paper: failure normalisation, sigmoid (training reward) or episode_max (the paper's benchmark protocol).
    failure_reward: str = "sigmoid"
    # Ablation "fixed external references": take the success references from this dataset instead.
    reference_root: Path | None = None
    # aligned: at most this many successes per task as references (k-medoids of their videos).
    references: int = 16
    # aligned: weight of the running-mean context appended to the per-frame features (0: none).
    context_weight: float = 0.0
    # aligned: probability per step of a jump anywhere along a reference (e.g. an object dropped).
    jump: float = 0.01
    # aligned: weight of the robot's own recorded state (`state_key`, standardised) beside each
    # frame's image features, each block scaled alike over the dataset's successes; 0: images
    # only. The joints place fold_towel's failures along the successes, but across pick-and-place
    # layouts they blur the successes (docs/benchmarks/progress.md, "The robot's own state").
    state_weight: float = field(default=0.0, metadata={KEY_WHEN_SET: True})
    state_key: str = field(default="observation.state", metadata={KEY_WHEN_SET: True})
    # aligned: weight of the state's gripper dimensions (named in `gripper_names`) as a block of
    # their own: whether the gripper holds something, which the images miss and which does not
    # depend on where the object lies (2 doubles the failures' truth Spearman at SC 0.983,
    # progress.md); 0: part of the state block (or unused).
    gripper_weight: float = field(default=0.0, metadata={KEY_WHEN_SET: True})
    gripper_names: list[str] = field(
        default_factory=lambda: ["gripper", "gripper.pos"], metadata={KEY_WHEN_SET: True}
    )

    @property
    def reads_state(self) -> bool:
        return self.state_weight > 0 or self.gripper_weight > 0


def state_dimension_weights(
    names: list[str], state_weight: float, gripper_names: list[str], gripper_weight: float
) -> np.ndarray:
    """Per-dimension factor of the standardised state: each block (the gripper dimensions when
    `gripper_weight` > 0, the rest, or every dimension) its weight over the root of its width."""
    gripper = np.isin(names, gripper_names) if gripper_weight > 0 else np.zeros(len(names), bool)
    if gripper_weight > 0 and not gripper.any():
        raise DatasetError(
            f"--progress.gripper_weight: none of the state's dimensions {list(names)} is named in "
            f"--progress.gripper_names={list(gripper_names)}; name the gripper's dimension there"
        )
    weights = np.zeros(len(names))
    if gripper.any():
        weights[gripper] = gripper_weight / np.sqrt(gripper.sum())
    if (~gripper).any():
        weights[~gripper] = state_weight / np.sqrt((~gripper).sum())
    return weights


def failure_curve(to_success: np.ndarray, scale: FailureScale, cfg: ProgressConfig) -> np.ndarray:
    """A failure's progress from its steps' distances to the nearest success centre."""
    if cfg.failure_reward == "episode_max":
        return failure_progress_episode_max(to_success)
    return failure_progress(to_success, scale, cfg.alpha)


class StepLoader:
    """An episode's cached per-frame features (re-encoded when too wide to cache); with a
    state weight, the robot's standardised state appended (`with_state`)."""

    def __init__(self, reader: EpisodeReader, encoder: Encoder):
        self.reader, self.encoder = reader, encoder
        self.state: np.ndarray | None = None

    def with_state(self, cfg: ProgressConfig, successes: list[dict]) -> None:
        """Append the dataset's standardised `cfg.state_key` to every frame's features. Image
        features and each state block are standardised per dimension over `successes`' frames
        and divided by the root of their width (`state_dimension_weights`), so blocks count alike
        at weight 1 whatever their sizes."""
        key, features = cfg.state_key, self.reader.meta.features
        if key not in features:
            raise DatasetError(
                f"--progress.state_weight / gripper_weight need the frame feature {key!r}, which "
                f"{self.reader.root} does not record; pass --progress.state_key=KEY (one of "
                f"{sorted(k for k in features if 'state' in k) or 'none'}) or set both weights to 0"
            )
        width = int(np.prod(features[key]["shape"]))
        names = features[key].get("names")
        names = [str(n) for n in names] if isinstance(names, list | tuple) else []
        names = names if len(names) == width else [str(i) for i in range(width)]
        weights = state_dimension_weights(
            names, cfg.state_weight, cfg.gripper_names, cfg.gripper_weight
        )
        self._state_index = state_row_index(self.reader.meta)
        state = state_features(self.reader.meta, [key])
        count, total, squares = 0, 0.0, 0.0  # running moments: memory stays one episode's
        for record in successes:
            steps = np.asarray(self.image_steps(record), dtype=np.float64)
            count, total, squares = (
                count + len(steps),
                total + steps.sum(0),
                squares + (steps**2).sum(0),
            )
        mean = total / count
        std = np.sqrt(np.maximum(squares / count - mean**2, 0.0))
        self._image_scale = (mean, np.maximum(std, 1e-6) * np.sqrt(len(mean)))
        rows = state[np.concatenate([self._state_rows(r) for r in successes])]
        self.state = weights * (state - rows.mean(0)) / np.maximum(rows.std(0), 1e-6)

    def _state_rows(self, record: dict) -> np.ndarray:
        return np.searchsorted(self._state_index, np.asarray(record["index"]))

    def image_steps(self, record: dict) -> np.ndarray:
        """The encoder's per-frame features of one episode, as cached in pass 1."""
        with np.load(record["cache_path"], allow_pickle=False) as saved:
            if "steps" in saved.files:
                return saved["steps"]
        episode = self.reader.read(int(record["episode_index"]))
        return self.encoder.frame_features(episode.frames)

    def __call__(self, record: dict) -> np.ndarray:
        steps = self.image_steps(record)
        if self.state is None:
            return steps
        mean, scale = self._image_scale
        return np.concatenate([(steps - mean) / scale, self.state[self._state_rows(record)]], 1)


class ProgressMethod(abc.ABC):
    """How one task's episodes get their per-step progress from the task's successes."""

    def __init__(self, cfg: ProgressConfig):
        self.cfg = cfg

    @classmethod
    def validate(cls, cfg: ProgressConfig) -> None:
        """Raise ValueError for settings the method cannot use (none by default)."""
        return None

    def fit(self, successes: list[dict], load_steps: StepLoader, own_references: bool) -> dict:
        """Prepare the task from its reference successes (records); returns a summary."""
        return {}

    @abc.abstractmethod
    def score(
        self,
        record: dict,
        load_steps: StepLoader,
        to_success: np.ndarray | None,
        scale: FailureScale | None,
    ) -> np.ndarray:
        """Progress (T,) of one episode; `to_success`: its steps' distances to the nearest
        success centre, `scale`: the task's failure scale (paper construction)."""


PROGRESS_METHODS: dict[str, type[ProgressMethod]] = {}


def register_progress_method(name: str):
    def wrap(cls: type[ProgressMethod]) -> type[ProgressMethod]:
        PROGRESS_METHODS[name] = cls
        return cls

    return wrap


@register_progress_method("paper")
class PaperProgress(ProgressMethod):
    """SRPO paper (appendix B): a success's prefix against its own full video (min-max, ends at
    1, computed in pass 1), a failure's against the nearest success-cluster centre
    (`failure_reward`: alpha * sigmoid of the distance standardised over the task's failures, or
    the benchmark's 1 - d / max d)."""

    def score(self, record, load_steps, to_success, scale):
        if record["success"]:
            return record["progress"]
        return failure_curve(to_success, scale, self.cfg)


@register_progress_method("aligned")
class AlignedProgress(ProgressMethod):
    """Every episode along the task's reference successes (`alignment.aligned_progress`): the
    expected normalised reference time of where it is, one scale for successes and failures; a
    success is never aligned to itself."""

    @classmethod
    def validate(cls, cfg: ProgressConfig) -> None:
        if cfg.mode != "causal":
            raise ValueError(
                "--progress.method=aligned needs per-frame features: --progress.mode=causal."
            )
        if cfg.references < 1:
            raise ValueError(f"--progress.references={cfg.references} must be >= 1.")
        if cfg.context_weight < 0:
            raise ValueError(f"--progress.context_weight={cfg.context_weight} must be >= 0.")
        if not 0 <= cfg.jump < 1:
            raise ValueError(f"--progress.jump={cfg.jump} must be in [0, 1).")
        for name in ("state_weight", "gripper_weight"):
            if getattr(cfg, name) < 0:
                raise ValueError(f"--progress.{name}={getattr(cfg, name)} must be >= 0.")
        if cfg.reads_state and cfg.reference_root is not None:
            raise ValueError(
                "--progress.state_weight / gripper_weight scale the state over the scored "
                "dataset's own successes; with --progress.reference_root set both to 0."
            )

    def fit(self, successes, load_steps, own_references):
        videos = np.stack([r["video"] for r in successes])
        indices = [int(r["episode_index"]) for r in successes]
        # only the chosen references' features are loaded: memory is K episodes per task
        chosen = fit_references(
            _LazyList(successes, lambda r: step_embeddings(load_steps(r), self.cfg.context_weight)),
            videos,
            indices,
            self.cfg.references,
        )
        self.references: AlignedReferences = chosen
        self.own_references = own_references
        return chosen.summary()

    def score(self, record, load_steps, to_success, scale):
        refs = self.references
        own = int(record["episode_index"]) if self.own_references else None
        others = [e for e, i in zip(refs.embeddings, refs.episode_indices, strict=True) if i != own]
        # a task's only success has no other success to refer to: it is aligned to itself
        others = others or refs.embeddings
        query = step_embeddings(load_steps(record), self.cfg.context_weight)
        return aligned_progress(query, others, refs.bandwidth, self.cfg.jump)


class _LazyList:
    """A read-only sequence whose items are computed on access (so unchosen ones never load)."""

    def __init__(self, items: list, load):
        self.items, self.load = items, load

    def __getitem__(self, i: int):
        return self.load(self.items[i])

    def __len__(self) -> int:
        return len(self.items)


@register_progress_method("ground_truth")
class GroundTruthProgress(ProgressMethod):
    """The sim's ground-truth stage progress (the dataset's `--dataset.ground_truth_key` frame
    feature) as every episode's progress: a benchmark oracle, not a progress model. It tells
    whether a weighting that loses would win with perfect progress, i.e. whether the progress or
    the weighting is what limits it. Recorded robot data has no such feature."""

    def score(self, record, load_steps, to_success, scale):
        episode = load_steps.reader.read(int(record["episode_index"]), decode=False)
        if episode.ground_truth is None:
            key = load_steps.reader.cfg.ground_truth_key
            raise ValueError(
                f"--progress.method=ground_truth needs the frame feature {key!r} (the sim's "
                f"ground-truth progress), which {load_steps.reader.root} does not have; it is a "
                "benchmark oracle for srpo-record's sim datasets, use paper or aligned on robot data."
            )
        return np.asarray(episode.ground_truth, dtype=np.float64)
