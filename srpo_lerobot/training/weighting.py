"""Per-sample loss weights for offline training, looked up by the dataset's global frame `index`.

Registry `WEIGHTINGS`: `awr` (SRPO advantages, one-step AWR), `awr_state` (the same weights
divided by each state's partition Z(s), estimated from neighbouring episodes), `awr_prefix`
(awr_state on the successes and on each failure up to where it leaves the successes' path,
discounted toward that point), `awr_phase` (awr_prefix with each phase of the success path
trained as much as the successes train it),
`awr_trajectory`
(AWR on each episode's SRPO reward, the online stage's reward used offline), `path_bc` (awr_phase's
kept frames and phase balance without the advantage: the success path alone), `awr_pace` (AWR on
the steps to success each step saves, as the successes show them, on awr_phase's kept frames),
`awr_phase_pace` (awr_pace times awr_state's progress ratio), `awr_episode_pace` (each success
weighted by the steps it saves against a steps-to-success value learnt on the successes' states),
`awr_phase_value` (awr_phase on the chance of success a value learnt from the outcomes gives),
`bc` (all frames,
weight 1), `filtered_bc` (successful episodes only, weight 1) and `rabc` (LeRobot's RA-BC, for
comparison); `recap` weighs every frame 1 and conditions the policy on a binary advantage
instead (training.advantage_conditioning).
Every weighter implements LeRobot's `SampleWeighter` interface, so the trainer treats them alike.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
import torch
from lerobot.datasets import EpisodeAwareSampler, LeRobotDatasetMetadata
from lerobot.utils.sample_weighting import SampleWeighter
from scipy import sparse
from scipy.sparse.csgraph import connected_components

from srpo_lerobot.datasets.episodes import read_frame_columns
from srpo_lerobot.datasets.labels import LABELS_FILENAME, labels_path, read_labels
from srpo_lerobot.datasets.progress_file import dataset_frames, load_progress
from srpo_lerobot.datasets.states import (
    STATE_FEATURES,
    state_features,
    state_keys,
    state_row_index,
)
from srpo_lerobot.utils.stages import KEY_WHEN_SET

logger = logging.getLogger(__name__)


@dataclass
class AWRConfig:
    """Advantage-weighted regression: w = min(exp(A / beta), max_weight) (AWR paper convention)."""

    beta: float = 1.0
    max_weight: float = 20.0
    # Temperature of awr_trajectory, set from the policy benchmark's put_apple training data (not
    # from success rates): 0.3 puts ~1 percent of the weight on failed episodes, 1.0 leaves 17 percent.
    trajectory_beta: float = 0.3
    # awr_state: Z(s_t) averages exp(A / beta) over frame t and the nearest frame of each of the
    # `state_neighbours` episodes closest to s_t (its own excluded), in the standardised space of
    # the dataset's observation.state (+ observation.environment_state when recorded).
    state_neighbours: int = 20
    # awr_prefix: a failure is kept up to the first frame whose success time (the normalised time
    # of its nearest success frame in observation.state, smoothed over `prefix_smoothing` frames)
    # comes within `prefix_tolerance` of the episode's highest; its later frames weigh 0.
    prefix_tolerance: float = 0.05
    prefix_smoothing: int = 5
    # awr_prefix: a kept failure frame k steps before the cut weighs 1 - exp(-k / steps): its
    # mistake lies shortly before it stops (a near miss slows to a halt short of the goal along
    # the successes' own path, which no state distance tells apart). 0: no discount.
    prefix_discount_steps: float = 10.0
    # awr_prefix: a failure's kept frames also weigh its pace along the success path (success time
    # gained per step over the kept prefix, against the successes' median duration), at most 1:
    # a failure crawling along the path at a quarter of the successes' speed then counts, per unit
    # of path, as one pass at their pace instead of four, and does not teach the policy to crawl.
    prefix_pace: bool = True
    # awr_prefix: a failure is also cut where it goes off the success path: its (smoothed)
    # distance to the nearest success frame exceeds this quantile of the successes' own distances
    # to the other successes' nearest frame. A missed grasp closes the gripper on nothing, a state
    # no success shows, while its nearest success frame's time still rises as the arm lifts (on the
    # scarce put_apple recording the time alone cut grasp misses 25 steps after the miss). 0: off.
    prefix_off_path_quantile: float = 0.95
    # awr_phase: awr_prefix's weights rescaled so that each of `phase_bins` equal phases of the
    # success path gets the share of the weight the successes give it (failures crowd the early
    # phases: on the scarce put_apple recording awr_prefix leaves the last two fifths, lowering
    # and release, 21 percent of the weight against filtered BC's 40).
    phase_bins: int = 10
    # awr_pace: a frame's advantage is the steps to success it saves over `pace_horizon` steps
    # minus the steps it spends (0 at the successes' pace, -h / 2 at half their pace), its weight
    # exp(A / pace_beta); steps to success are the median remaining steps of the nearest frames of
    # the `state_neighbours` nearest successful episodes (own excluded).
    pace_horizon: int = field(default=10, metadata={KEY_WHEN_SET: True})
    # 2.5 steps: a frame at half the successes' pace over 10 steps weighs e^-2 of one at their pace
    pace_beta: float = field(default=2.5, metadata={KEY_WHEN_SET: True})
    # awr_episode_pace: a success's frames weigh exp(A / episode_pace_beta), A = (V(s_0) - T) /
    # V(s_0), V the steps to success a small MLP regressed on the successes' states (robot +
    # object state -> steps left) expects from its first frame, T the steps it took; V is
    # cross-fitted over `value_folds` folds of the successful episodes (a success's own V comes
    # from the folds that did not see it). 0.2: a success a fifth slower than expected weighs
    # 1 / e of one on time (chosen from the operator put_apple recording's weighted success
    # duration and effective sample size, before training).
    episode_pace_beta: float = field(default=0.2, metadata={KEY_WHEN_SET: True})
    # awr_episode_pace: where those weights leave fewer than this many effective successful
    # episodes (Kish's count over the episodes' weights; all of them when there are fewer), the
    # temperature is raised until they do. With few successes the learnt V is noisy and its errors
    # alone concentrate the weight (scarce put_apple: 12.7 of 42 successes at 0.2, operator: 65 of
    # 137); 30: this recipe's put_apple needs some 30 layouts (clean demonstrations 20 / 25 / 30 ->
    # 20 / 35 / 58 percent, docs/benchmarks/retrain.md). 0: off.
    episode_pace_min_episodes: int = field(default=30, metadata={KEY_WHEN_SET: True})
    # awr_phase_value: awr_phase's trust and phase shares with exp(A / value_beta), A_t how much
    # the next `value_horizon` steps raise the chance of success that a small MLP classifier of
    # the episodes' outcomes (cross-fitted as above) gives each state.
    value_beta: float = field(default=0.1, metadata={KEY_WHEN_SET: True})
    value_horizon: int = field(default=10, metadata={KEY_WHEN_SET: True})
    value_folds: int = field(default=5, metadata={KEY_WHEN_SET: True})
    value_steps: int = field(default=3000, metadata={KEY_WHEN_SET: True})
    value_seed: int = field(default=0, metadata={KEY_WHEN_SET: True})

    def __post_init__(self) -> None:
        for name, hint in POSITIVE_AWR_FIELDS.items():
            if not getattr(self, name) > 0:
                raise ValueError(f"--awr.{name} must be > 0{hint}, got {getattr(self, name)}")
        for name, (low, hint) in AT_LEAST_AWR_FIELDS.items():
            if getattr(self, name) < low:
                raise ValueError(f"--awr.{name} must be >= {low}{hint}, got {getattr(self, name)}")
        if not 0 <= self.prefix_tolerance < 1:
            raise ValueError(
                f"--awr.prefix_tolerance must be in [0, 1) (a share of a success's duration), "
                f"got {self.prefix_tolerance}"
            )
        if not 0 <= self.prefix_off_path_quantile <= 1:
            raise ValueError(
                f"--awr.prefix_off_path_quantile must be in [0, 1] (0: no off-path cut), got "
                f"{self.prefix_off_path_quantile}"
            )


# AWRConfig's bounds: field -> what its error adds after "must be > 0"
POSITIVE_AWR_FIELDS = {
    "beta": " (an AWR temperature)",
    "trajectory_beta": " (an AWR temperature)",
    "max_weight": " (weight clip)",
    "episode_pace_beta": " (a share of the expected steps)",
    "pace_beta": " steps",
    "value_beta": "",
}
# field -> (its least value, what its error adds after "must be >= least")
AT_LEAST_AWR_FIELDS = {
    "prefix_discount_steps": (0, " (0: no discount)"),
    "pace_horizon": (1, " step"),
    "value_folds": (2, " (a success's value comes from the other folds)"),
    "episode_pace_min_episodes": (0, " (0: no floor)"),
    "value_horizon": (1, " step"),
    "value_steps": (1, ""),
    "phase_bins": (1, " phase"),
    "prefix_smoothing": (1, " frame"),
    "state_neighbours": (1, " (episodes that estimate Z(s))"),
}


@dataclass
class RABCConfig:
    """LeRobot RA-BC: thresholded progress increase over one action chunk."""

    head_mode: str = "sparse"  # reads the `progress_<head_mode>` column
    kappa: float = 0.01

    def __post_init__(self) -> None:
        if self.head_mode not in ("sparse", "dense"):
            raise ValueError(
                f"--rabc.head_mode must be 'sparse' or 'dense', got {self.head_mode!r}"
            )


@dataclass
class LayoutBalanceConfig:
    """srpo-train --layout_balance.*: repeated tries from one start scene count as one episode."""

    # Divide each trained episode's weights by the number of trained episodes with any weight
    # that start from the same scene: a layout the policy tried and solved four times then weighs
    # what one demonstration of a layout does, so a buffer of the policy's own rollouts does not
    # drown its demonstrations in repeats of the layouts it already solves.
    enable: bool = False
    # Two episodes start from the same scene when every dimension of their first frames'
    # observation.state and observation.environment_state differs by at most this much, in the
    # recorded units (rad, m); linked scenes chain (single linkage). Repeated sim tries start
    # identically; a robot's resets differ by more, so there each episode is its own scene.
    tolerance: float = 1e-3

    def __post_init__(self) -> None:
        if not self.tolerance >= 0:
            raise ValueError(
                f"--layout_balance.tolerance must be >= 0 (recorded units), got {self.tolerance}"
            )


@dataclass
class WeightingContext:
    """What a weighting may read: the dataset metadata, its progress file and the policy's chunk."""

    meta: LeRobotDatasetMetadata
    progress_path: Path
    chunk_size: int
    device: torch.device
    awr: AWRConfig
    rabc: RABCConfig


def success_episodes(meta: LeRobotDatasetMetadata, labels: Path | None = None) -> list[int]:
    """Successful episodes: from the srpo-label file (`labels`, default `<root>/srpo_labels.json`)
    when there is one, else the per-episode `success` metadata srpo-record writes."""
    path = labels_path(meta.root, labels)
    if path.is_file():
        entries = read_labels(path, meta)
        episodes = sorted(ep for ep, entry in entries.items() if entry["success"])
    elif "success" not in meta.episodes.column_names:
        raise ValueError(
            f"The dataset at {meta.root} has no per-episode `success` column in meta/episodes "
            f"and no {LABELS_FILENAME}; label it with srpo-label, or use --weighting=bc."
        )
    else:
        episodes = [
            int(ep)
            for ep, ok in zip(meta.episodes["episode_index"], meta.episodes["success"], strict=True)
            if ok
        ]
    if not episodes:
        raise ValueError(
            f"The dataset at {meta.root} has no successful episode, and this weighting learns from "
            f"successes (filtered_bc and the default awr_episode_pace train on them alone); mark "
            f"the successes with srpo-label, or train on every episode with --weighting=bc or awr."
        )
    return episodes


def awr_weights(advantage: np.ndarray, beta: float, max_weight: float) -> np.ndarray:
    """min(exp(A / beta), max_weight); an overflow to inf is clipped like any large weight."""
    with np.errstate(over="ignore"):
        return np.minimum(np.exp(advantage / beta), max_weight)


def effective_sample_size(weights: torch.Tensor | np.ndarray) -> float:
    """Kish's effective sample size (sum w)^2 / sum w^2: how many equally weighted samples."""
    w = torch.as_tensor(weights, dtype=torch.float64)
    return float(w.sum() ** 2 / (w.square().sum()).clamp_min(1e-300))


class IndexedWeights(SampleWeighter):
    """A fixed weight per dataset frame, looked up by the batch's global `index`."""

    def __init__(self, name: str, index: np.ndarray, weights: np.ndarray, device: torch.device):
        self.name = name
        table = torch.full((int(index.max()) + 1,), float("nan"), dtype=torch.float32)
        table[torch.as_tensor(index)] = torch.as_tensor(weights, dtype=torch.float32)
        self.table = table.to(device)
        self.weights = weights

    def compute_batch_weights(self, batch: dict) -> tuple[torch.Tensor, dict]:
        weights = self.table[batch["index"].to(self.table.device, torch.long)]
        if torch.isnan(weights).any():
            raise KeyError(f"{self.name}: batch holds frame indices that have no weight")
        return weights, {"mean_weight": float(weights.mean())}

    def weights_of(self, index: np.ndarray) -> np.ndarray:
        """The weight of each global frame `index` (for a sampler that draws by weight)."""
        return self.table[torch.as_tensor(index, dtype=torch.long)].cpu().numpy()

    def get_stats(self) -> dict:
        return {
            "type": self.name,
            "num_frames": len(self.weights),
            "ess_fraction": effective_sample_size(self.weights) / len(self.weights),
        }


class WeightedFrameSampler(EpisodeAwareSampler):
    """LeRobot's episode-aware sampler, drawing each epoch's frames in proportion to a weight.

    Drawing frame i with probability w_i / sum(w) and averaging the plain losses optimises the
    same objective as sum(w l) / sum(w) over uniform draws, but every sample of a batch counts:
    weighting the loss instead spends most of each batch on near-zero weights (AWR's effective
    sample size is often 20-40 %). Draws are with replacement, a pure function of (seed, epoch)
    like the parent's permutation, so `state_dict` / `compute_sampler_state` resume it exactly.
    Equal weights keep the parent's shuffled order, so bc / filtered_bc runs are unchanged.
    """

    def __init__(self, *args, weights_of: Callable[[np.ndarray], np.ndarray], **kwargs):
        super().__init__(*args, **kwargs)
        lengths = np.diff(self._cum_lengths, prepend=0)
        frames = np.concatenate(
            [np.arange(s, s + n) for s, n in zip(self._starts, lengths, strict=True)]
        )
        weights = np.asarray(weights_of(frames), dtype=np.float64)
        if not (np.isfinite(weights).all() and (weights >= 0).all() and weights.sum() > 0):
            raise ValueError("weighted sampling needs finite, non-negative weights, not all zero")
        self._uniform = bool(np.all(weights == weights[0]))
        self._probabilities = torch.as_tensor(weights / weights.sum())

    def _iter_epoch(self, epoch: int, start: int):
        if self._uniform:
            yield from super()._iter_epoch(epoch, start)
            return
        draws = torch.multinomial(
            self._probabilities, self._num_frames, replacement=True,
            generator=self._epoch_generator(epoch),
        )  # fmt: skip
        for k in range(start, self._num_frames):
            yield self._frame_index(int(draws[k]))


def start_scenes(meta: LeRobotDatasetMetadata, tolerance: float) -> dict[int, int]:
    """episode_index -> start scene id: episodes whose first frames' state (STATE_FEATURES, raw
    units) differ by at most `tolerance` in every dimension share a scene (chained)."""
    keys = state_keys(meta)
    if not keys:
        raise ValueError(
            f"--layout_balance.enable=true compares episodes' first frames in {list(STATE_FEATURES)}"
            f", which the dataset at {meta.root} lacks; train without --layout_balance.enable"
        )
    episodes = np.asarray(meta.episodes["episode_index"], dtype=np.int64)
    first = np.asarray(meta.episodes["dataset_from_index"], dtype=np.int64)
    table = read_frame_columns(meta.root, keys).set_index("index").loc[first]
    x = np.concatenate([np.stack(table[k].to_numpy()) for k in keys], axis=1).astype(np.float64)
    pairs = [
        (i, j)
        for i in range(len(x))
        for j in np.flatnonzero(np.abs(x[i + 1 :] - x[i]).max(axis=1) <= tolerance) + i + 1
    ]
    rows, cols = np.array(pairs, dtype=np.int64).reshape(-1, 2).T
    links = sparse.coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(len(x), len(x)))
    _, scene = connected_components(links, directed=False)
    return dict(zip(episodes.tolist(), scene.tolist(), strict=True))


def layout_balanced(
    weighter: SampleWeighter,
    meta: LeRobotDatasetMetadata,
    episodes: list[int],
    cfg: LayoutBalanceConfig,
    device: torch.device,
) -> IndexedWeights:
    """`weighter`'s fixed per-frame weights with each of the trained `episodes` divided by the
    number of trained episodes with any weight that share its start scene (start_scenes)."""
    if not hasattr(weighter, "weights_of"):
        raise ValueError(
            "--layout_balance.enable=true needs a weighting with a fixed weight per frame "
            "(all but rabc)"
        )
    index, episode_index = dataset_frames(meta)
    weights = np.asarray(weighter.weights_of(index), dtype=np.float64)
    trained = np.isin(episode_index, episodes)
    mass = pd.Series(np.where(trained, weights, 0.0)).groupby(episode_index).sum()
    weighted = [int(e) for e in mass.index[mass.to_numpy() > 0]]
    scene = start_scenes(meta, cfg.tolerance)
    tries = pd.Series([scene[e] for e in weighted]).value_counts()
    factor = {e: 1.0 / tries[scene[e]] for e in weighted}
    scale = pd.Series(episode_index).map(factor).fillna(1.0).to_numpy()
    repeated = int((tries > 1).sum())
    logger.info(
        "layout balance: %d weighted episodes start from %d scenes; %d scenes hold repeated "
        "tries (at most %d), each try weighs 1 / its scene's tries",
        len(weighted), len(tries), repeated, int(tries.max()) if len(tries) else 0,
    )  # fmt: skip
    return IndexedWeights(f"{weighter.name}+layout_balance", index, weights * scale, device)


def step_advantages(progress: pd.DataFrame) -> np.ndarray:
    """The progress file's per-step A_t (standardised progress increments, paper eq. 17)."""
    return progress["advantage"].to_numpy()


def trajectory_advantages(progress: pd.DataFrame) -> np.ndarray:
    """Each frame's episode-level SRPO reward, standardised over all frames like A_t.

    The reward is the episode's final progress: 1 for a success, alpha * sigmoid(z) for a
    failure (its distance to the nearest success cluster), the reward online SRPO uses. Every
    step of an episode shares it, so no phase of a successful episode is starved, where per-step
    increments weight only the steps in which the progress model's value moves.
    """
    final = progress.groupby("episode_index")["progress"].transform("last").to_numpy()
    return (final - final.mean()) / max(float(final.std()), 1e-8)


def episode_bounds(episode_index: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each episode's first row and one past its last, for frames sorted by episode."""
    starts = np.flatnonzero(np.r_[True, episode_index[1:] != episode_index[:-1]])
    return starts, np.r_[starts[1:], len(episode_index)]


def nearest_episode_frames(
    features: np.ndarray,
    episode_index: np.ndarray,
    neighbours: int,
    references: np.ndarray | None = None,
) -> np.ndarray:
    """Each frame's nearest frame in each of the `neighbours` episodes nearest to it (an episode's
    distance: its nearest frame's), its own episode excluded, as rows (frames, k) with
    k = min(neighbours, episodes - 1); only among the episodes whose frames `references` marks
    (default: all). Frames sorted by episode (contiguous episodes); needs k >= 1."""
    starts, ends = episode_bounds(episode_index)
    if references is not None:
        kept = np.asarray(references, dtype=bool)[starts]
        starts, ends = starts[kept], ends[kept]
    k = min(neighbours, len(starts) - 1)
    rows = np.concatenate([np.arange(s, e) for s, e in zip(starts, ends, strict=True)])
    first = np.r_[0, np.cumsum(ends - starts)[:-1]]
    episodes = episode_index[starts]
    x = torch.as_tensor(features, dtype=torch.float32)
    squared = x.square().sum(1)
    chosen = np.empty((len(features), k), dtype=np.int64)
    chunk = max(1, 2**25 // len(rows))  # ~128 MB of float32 distances at a time
    for a in range(0, len(features), chunk):
        b = min(a + chunk, len(features))
        d = (squared[a:b, None] - 2 * x[a:b] @ x[rows].T + squared[rows][None]).numpy()
        nearest_frame = np.stack(
            [f + d[:, f : f + n].argmin(1) for f, n in zip(first, ends - starts, strict=True)],
            axis=1,
        )
        nearest_distance = np.take_along_axis(d, nearest_frame, 1)
        nearest_distance[episode_index[a:b, None] == episodes[None]] = np.inf
        pick = np.argpartition(nearest_distance, k - 1, axis=1)[:, :k]
        chosen[a:b] = rows[np.take_along_axis(nearest_frame, pick, 1)]
    return chosen


def state_partition(
    weights: np.ndarray, features: np.ndarray, episode_index: np.ndarray, neighbours: int
) -> np.ndarray:
    """Z(s_t) of AWR's target policy mu(a|s) exp(A / beta) / Z(s): the mean weight over frame t
    and the nearest frame of each of the `neighbours` other episodes closest to s_t.

    Without it, frame weights also reweight states: the steps where progress moves fast would
    crowd out the rest, and a stalled episode's hundred near-identical frames would set their own
    baseline. Frames must be sorted by episode (contiguous episodes)."""
    weights = np.asarray(weights, dtype=np.float64)
    if len(episode_bounds(episode_index)[0]) < 2:
        return weights.copy()
    frames = nearest_episode_frames(features, episode_index, neighbours)
    return (weights + weights[frames].sum(1)) / (frames.shape[1] + 1)


def require_observation_state(meta: LeRobotDatasetMetadata, who: str) -> None:
    """The state-based weightings' check: `who` (e.g. "awr_prefix needs") the state feature."""
    if STATE_FEATURES[0] not in meta.features:
        raise ValueError(
            f"{who} an `{STATE_FEATURES[0]}` feature, which the dataset at {meta.root} lacks; "
            "use --weighting=awr."
        )


def scored_rows(progress: pd.DataFrame, meta: LeRobotDatasetMetadata) -> np.ndarray:
    """Rows of `state_features(meta)` (all frames, sorted by `index`) for the frames the progress
    file scores (all, or some whole episodes)."""
    return np.searchsorted(state_row_index(meta), progress["index"].to_numpy())


def state_relative_ratio(
    progress: pd.DataFrame, awr: AWRConfig, meta: LeRobotDatasetMetadata
) -> np.ndarray:
    """awr_state's unclipped weight exp(A_t / beta) / Z(s_t): the frame's SRPO advantage against
    what neighbouring episodes do in the same state (`progress` sorted by `index`)."""
    # exp(A / beta) unclipped (clipping before dividing by Z(s) would cap the contrast within
    # a state); the exponent is capped only so that sums of weights stay finite
    unclipped = np.exp(np.minimum(step_advantages(progress) / awr.beta, 50.0))
    require_observation_state(meta, "awr_state and recap need")
    rows = scored_rows(progress, meta)
    partition = state_partition(
        unclipped,
        state_features(meta)[rows],
        progress["episode_index"].to_numpy(),
        awr.state_neighbours,
    )
    return unclipped / partition


def nearest_rows(
    features: np.ndarray,
    references: np.ndarray,
    groups: np.ndarray | None = None,
    reference_groups: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Each row's nearest reference row (Euclidean) and its distance; with `groups`, a row's own
    group's references are skipped (leave-one-episode-out)."""
    x = torch.as_tensor(features, dtype=torch.float32)
    r = torch.as_tensor(references, dtype=torch.float32)
    nearest = np.empty(len(x), dtype=np.int64)
    distance = np.empty(len(x))
    chunk = max(1, 2**25 // max(len(r), 1))  # ~128 MB of float32 distances at a time
    for a in range(0, len(x), chunk):
        d = torch.cdist(x[a : a + chunk], r)
        if groups is not None:
            own = groups[a : a + chunk, None] == reference_groups[None]
            d[torch.as_tensor(own)] = float("inf")
        best = d.min(1)
        nearest[a : a + chunk] = best.indices.numpy()
        distance[a : a + chunk] = best.values.numpy()
    return nearest, distance


def success_path_time(
    features: np.ndarray,
    episode_index: np.ndarray,
    success: np.ndarray,
    smoothing: int,
    success_distances: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """Each frame's place along the task's successful episodes, in [0, 1], and its distance from
    them: a success's own normalised time and its distance to the other successes' nearest frame
    (NaN without `success_distances`, which only the off-path cut reads: it costs the successes'
    frames squared); a failure frame's nearest success frame's time, smoothed over `smoothing`
    frames of its episode, and the distance to that frame. Frames sorted by episode; `success`
    per frame."""
    starts, ends = episode_bounds(episode_index)
    success = success.astype(bool)
    if not success.any():
        raise ValueError(
            "awr_prefix, awr_phase and path_bc need at least one successful episode as the "
            "success path"
        )
    times = np.zeros(len(episode_index))
    for s, e in zip(starts, ends, strict=True):
        if success[s]:
            times[s:e] = np.linspace(0.0, 1.0, e - s)
    failed = ~success
    distance = np.empty(len(episode_index))
    nearest, distance[failed] = nearest_rows(features[failed], features[success])
    times[failed] = times[success][nearest]
    distance[success] = np.nan
    if success_distances:
        own = episode_index[success]
        _, distance[success] = nearest_rows(features[success], features[success], own, own)
    window = np.ones(smoothing) / smoothing
    for s, e in zip(starts, ends, strict=True):
        if not success[s]:
            for values in (times, distance):
                padded = np.pad(values[s:e], smoothing // 2, mode="edge")
                values[s:e] = np.convolve(padded, window, "valid")[: e - s]
    return times, distance


def prefix_trust(
    times: np.ndarray,
    distance: np.ndarray,
    episode_index: np.ndarray,
    success: np.ndarray,
    awr: AWRConfig,
) -> np.ndarray:
    """Each frame's factor in awr_prefix from its success_path_time: 1 for a success; for a
    failure, 1 - exp(-k / d) on its frames up to the first one whose time comes within
    `prefix_tolerance` of its highest, or the last one before it goes off the path (farther from
    the successes than `prefix_off_path_quantile` of their frames are from each other), whichever
    comes first (k: steps before that cut, d: `prefix_discount_steps`; 1 when d = 0), 0 after,
    times its pace along the success path up to the cut (at most 1; `prefix_pace`).

    A failure's later frames show what follows its mistake (the hold of a stall, a near miss's
    idle aftermath): states no success passes through, which per-step advantages cannot discount
    because every neighbour there failed too."""
    starts, ends = episode_bounds(episode_index)
    success = success.astype(bool)
    success_steps = np.median([e - s - 1 for s, e in zip(starts, ends, strict=True) if success[s]])
    q = awr.prefix_off_path_quantile
    off_path = np.quantile(distance[success], q) if q > 0 else np.inf
    trust = success.astype(np.float64)
    for s, e in zip(starts, ends, strict=True):
        if success[s]:
            continue
        smooth = times[s:e]
        last = int(np.argmax(smooth >= smooth.max() - awr.prefix_tolerance))
        off = np.flatnonzero(distance[s:e] > off_path)
        if len(off) and off[0] <= last:
            if off[0] == 0:
                continue  # off the path from its first frame: nothing kept
            last = int(off[0]) - 1
        trust[s : s + last + 1] = 1.0
        if awr.prefix_discount_steps > 0:
            before = last - np.arange(last + 1)
            trust[s : s + last + 1] = 1.0 - np.exp(-before / awr.prefix_discount_steps)
        if awr.prefix_pace and last > 0:
            pace = (smooth[last] - smooth[0]) / last * max(success_steps, 1.0)
            trust[s : s + last + 1] *= float(np.clip(pace, 0.0, 1.0))
    return trust


def success_path_trust(
    features: np.ndarray, episode_index: np.ndarray, success: np.ndarray, awr: AWRConfig
) -> tuple[np.ndarray, np.ndarray]:
    """The frames' success_path_time in `features` (rows sorted by episode) and its
    prefix_trust; the successes' own distances are computed only for the off-path cut."""
    times, distance = success_path_time(
        features, episode_index, success, awr.prefix_smoothing, awr.prefix_off_path_quantile > 0
    )
    return times, prefix_trust(times, distance, episode_index, success, awr)


def robot_success_path(
    meta: LeRobotDatasetMetadata,
    rows: np.ndarray,
    episode_index: np.ndarray,
    success: np.ndarray,
    awr: AWRConfig,
) -> tuple[np.ndarray, np.ndarray]:
    """success_path_trust in the robot's own observation.state of the dataset's `rows`: what any
    robot records (on the scarce recording it places a failure's cut closer to the sim's truth
    than with the object poses added)."""
    x = state_features(meta, [STATE_FEATURES[0]])[rows]
    return success_path_trust(x, episode_index, success, awr)


def failure_prefix_trust(
    features: np.ndarray, episode_index: np.ndarray, success: np.ndarray, awr: AWRConfig
) -> np.ndarray:
    """prefix_trust of the frames' success_path_time in `features` (rows sorted by episode)."""
    return success_path_trust(features, episode_index, success, awr)[1]


def phase_balance(
    weights: np.ndarray, times: np.ndarray, success: np.ndarray, bins: int
) -> np.ndarray:
    """`weights` rescaled so that each of `bins` equal phases of the success path (by
    success_path_time) holds the share of the weight that the successes' frames give it: the
    failures then change what is done in a phase, not how much each phase is trained."""
    phase = np.minimum((np.asarray(times) * bins).astype(np.int64), bins - 1)
    target = np.bincount(phase[success.astype(bool)], minlength=bins).astype(np.float64)
    target /= target.sum()
    current = np.bincount(phase, weights=weights, minlength=bins)
    current /= max(current.sum(), 1e-300)
    scale = np.divide(target, current, out=np.zeros(bins), where=current > 0)
    return weights * scale[phase]


def prefix_weights(
    progress: pd.DataFrame,
    awr: AWRConfig,
    meta: LeRobotDatasetMetadata,
    phases: int = 0,
    contrast: bool = True,
) -> np.ndarray:
    """awr_prefix: awr_state's clipped weights times each frame's prefix_trust (a failure weighs 0
    after it leaves the successes' path, and less the closer it gets to that point); with
    `phases` > 0 (awr_phase), phase-balanced along the success path; without `contrast`
    (path_bc), every kept frame weighs its trust alone (`progress` then needs only `index` and
    `episode_index`)."""
    require_observation_state(meta, "awr_prefix, awr_phase and path_bc need")
    episodes = progress["episode_index"].to_numpy()
    success = np.isin(episodes, success_episodes(meta))
    times, trust = robot_success_path(meta, scored_rows(progress, meta), episodes, success, awr)
    keep = trust > 0
    weights = np.zeros(len(progress))
    if contrast:
        # Z(s) among the kept frames only: a dropped aftermath is no neighbour to compare with
        kept = progress[keep].reset_index(drop=True)
        weights[keep] = np.minimum(state_relative_ratio(kept, awr, meta), awr.max_weight)
    else:
        weights[keep] = 1.0
    weights *= trust
    return phase_balance(weights, times, success, phases) if phases else weights


def steps_left(episode_index: np.ndarray) -> np.ndarray:
    """Each frame's steps left in its episode (frames sorted by episode)."""
    starts, ends = episode_bounds(episode_index)
    return np.concatenate([np.arange(e - s - 1, -1, -1) for s, e in zip(starts, ends, strict=True)])


def steps_to_success(
    features: np.ndarray, episode_index: np.ndarray, success: np.ndarray, neighbours: int
) -> np.ndarray:
    """Each frame's steps to success as the task's successes show it: the median, over the
    `neighbours` successful episodes nearest to the frame's state (its own excluded), of the steps
    left after their nearest frame. Frames sorted by episode; `success` per frame."""
    starts, _ = episode_bounds(episode_index)
    success = success.astype(bool)
    if success[starts].sum() < 2:
        raise ValueError(
            f"awr_pace needs at least two successful episodes (a success's steps to success come "
            f"from the others), got {int(success[starts].sum())}"
        )
    frames = nearest_episode_frames(features, episode_index, neighbours, references=success)
    return np.median(steps_left(episode_index)[frames].astype(float), axis=1)


def fit_state_mlp(
    x: np.ndarray,
    targets: np.ndarray,
    share: np.ndarray,
    train_steps: int,
    seed: int,
    logistic: bool = False,
) -> Callable[[np.ndarray], np.ndarray]:
    """A small MLP from standardised state to a per-frame target, fitted by squared error (steps
    left, >= 0) or, `logistic`, cross-entropy (a probability), with Adam on minibatches of 512
    frames drawn by `share` (each episode counting once, not by its length, or a slow success
    would outweigh a fast one in the states both pass); returns its prediction function."""
    generator = torch.Generator().manual_seed(seed)
    torch.manual_seed(seed)
    scale = 1.0 if logistic else max(float(targets.max()), 1.0)
    net = torch.nn.Sequential(
        torch.nn.Linear(x.shape[1], 256),
        torch.nn.SiLU(),
        torch.nn.Linear(256, 256),
        torch.nn.SiLU(),
        torch.nn.Linear(256, 1),
    )
    optimizer = torch.optim.Adam(net.parameters(), lr=1e-3)
    schedule = torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, train_steps)
    inputs = torch.as_tensor(x, dtype=torch.float32)
    y = torch.as_tensor(targets / scale, dtype=torch.float32)[:, None]
    loss_of = (
        torch.nn.functional.binary_cross_entropy_with_logits
        if logistic
        else torch.nn.functional.mse_loss
    )
    draw = torch.as_tensor(share, dtype=torch.float64)
    for _ in range(train_steps):
        batch = torch.multinomial(draw, 512, replacement=True, generator=generator)
        loss = loss_of(net(inputs[batch]), y[batch])
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        schedule.step()

    def predict(features: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            out = net(torch.as_tensor(features, dtype=torch.float32))[:, 0]
        if logistic:
            return torch.sigmoid(out).numpy().astype(np.float64)
        return np.maximum(out.numpy().astype(np.float64) * scale, 0.0)

    return predict


def cross_fitted(
    features: np.ndarray,
    episode_index: np.ndarray,
    fitted: np.ndarray,
    targets: np.ndarray,
    awr: AWRConfig,
    logistic: bool = False,
) -> np.ndarray:
    """fit_state_mlp's predictions of `targets` from the `fitted` episodes' frames, cross-fitted
    over `awr.value_folds` folds of those episodes (an episode's values come from the models that
    did not see it); the other episodes' frames get the folds' mean. Frames sorted by episode."""
    starts, ends = episode_bounds(episode_index)
    fitted = fitted.astype(bool)
    share = np.repeat(1.0 / (ends - starts), ends - starts)
    fold_of_episode = np.full(len(starts), -1)
    order = np.random.default_rng(awr.value_seed).permutation(np.flatnonzero(fitted[starts]))
    fold_of_episode[order] = np.arange(len(order)) % awr.value_folds
    fold = np.repeat(fold_of_episode, ends - starts)
    values = np.zeros(len(features))
    others = ~fitted
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # a 256-wide MLP on 512 rows: more threads only contend
    try:
        for k in range(awr.value_folds):
            fit = fitted & (fold != k)
            predict = fit_state_mlp(
                features[fit],
                targets[fit],
                share[fit],
                awr.value_steps,
                awr.value_seed + k,
                logistic,
            )
            values[fold == k] = predict(features[fold == k])
            if others.any():
                values[others] += predict(features[others]) / awr.value_folds
    finally:
        torch.set_num_threads(threads)
    return values


def value_steps_to_success(
    features: np.ndarray, episode_index: np.ndarray, success: np.ndarray, awr: AWRConfig
) -> np.ndarray:
    """Each frame's steps to success from a learnt value: an MLP regressed on the successes'
    states (steps left after each frame), cross-fitted over `awr.value_folds` folds of the
    successful episodes; a failure frame's is the folds' mean. Frames sorted by episode."""
    starts, _ = episode_bounds(episode_index)
    success = success.astype(bool)
    if success[starts].sum() < awr.value_folds:
        raise ValueError(
            f"awr_episode_pace needs at least --awr.value_folds={awr.value_folds} successful "
            f"episodes (each fold's values come from the others), got {int(success[starts].sum())}"
        )
    remaining = steps_left(episode_index).astype(np.float64)
    return cross_fitted(features, episode_index, success, remaining, awr)


def success_value(
    features: np.ndarray, episode_index: np.ndarray, success: np.ndarray, awr: AWRConfig
) -> np.ndarray:
    """Each frame's chance of success from its state: an MLP classifier of the episode's outcome
    on every episode's states, cross-fitted over `awr.value_folds` folds of the episodes. Frames
    sorted by episode; `success` per frame."""
    starts, _ = episode_bounds(episode_index)
    success = success.astype(bool)
    if not success[starts].any() or len(starts) < awr.value_folds:
        raise ValueError(
            f"awr_phase_value needs a successful episode and at least --awr.value_folds="
            f"{awr.value_folds} episodes, got {int(success[starts].sum())} of {len(starts)}"
        )
    everyone = np.ones(len(features), dtype=bool)
    return cross_fitted(
        features, episode_index, everyone, success.astype(np.float64), awr, logistic=True
    )


def outcome_advantages(
    value: np.ndarray, episode_index: np.ndarray, success: np.ndarray, horizon: int
) -> np.ndarray:
    """A_t = V(s_t+h) - V(s_t) on the success value, past an episode's end its outcome (1 or 0):
    how much the next `horizon` steps raised the chance of success. A failure's step that ends
    its chances (a grasp closing on nothing) falls, a near miss's good grasp still rises."""
    starts, ends = episode_bounds(episode_index)
    advantage = np.empty(len(value))
    for s, e in zip(starts, ends, strict=True):
        ahead = np.r_[value[s:e], np.full(horizon, float(success[s]))][horizon:]
        advantage[s:e] = ahead - value[s:e]
    return advantage


def success_value_weights(
    frames: pd.DataFrame, awr: AWRConfig, meta: LeRobotDatasetMetadata
) -> np.ndarray:
    """awr_phase_value: awr_phase with the advantage from the learnt success value instead of the
    progress: exp(A_t / value_beta) (outcome_advantages over `value_horizon` steps), times
    awr_prefix's trust (a failure weighs 0 after it leaves the successes' path), phase-balanced
    (`frames`: `index`, `episode_index`).

    Per-step progress cannot see a mistake whose cost comes later (where a grasp aims); a value
    learnt from the episodes' outcomes can, once the grasp has closed."""
    require_observation_state(meta, "awr_phase_value needs")
    rows = scored_rows(frames, meta)
    episodes = frames["episode_index"].to_numpy()
    success = np.isin(episodes, success_episodes(meta))
    value = success_value(state_features(meta)[rows], episodes, success, awr)
    advantage = outcome_advantages(value, episodes, success, awr.value_horizon)
    weights = awr_weights(advantage, awr.value_beta, awr.max_weight)
    times, trust = robot_success_path(meta, rows, episodes, success, awr)
    return phase_balance(weights * trust, times, success, awr.phase_bins)


def episode_pace_weights(
    frames: pd.DataFrame, awr: AWRConfig, meta: LeRobotDatasetMetadata
) -> np.ndarray:
    """awr_episode_pace: every frame of a successful episode weighs exp(A / episode_pace_beta),
    A = (V(s_0) - T) / V(s_0) (the steps to success the learnt value expects from its first state
    minus the steps it took, as a share of the expected: positive for a faster success than its
    layout's usual, negative for a slow, paused or regrasped one; a share, so one temperature
    serves short and long tasks); failures weigh 0 (`frames`: `index`, `episode_index`).

    Per frame the same value's increments are as spiky as the nearest successes' (steps left
    change fast where a phase ends); over a whole episode its errors no longer add up."""
    require_observation_state(meta, "awr_episode_pace needs")
    rows = scored_rows(frames, meta)
    episodes = frames["episode_index"].to_numpy()
    success = np.isin(episodes, success_episodes(meta))
    count = len(np.unique(episodes[success]))
    if count <= awr.episode_pace_min_episodes:
        logger.info(
            "awr_episode_pace: %d successful episodes, no more than --awr.episode_pace_min_episodes"
            "=%d: every one counts alike, as in filtered BC (no value fitted)",
            count, awr.episode_pace_min_episodes,
        )  # fmt: skip
        return success.astype(np.float64)
    steps = value_steps_to_success(state_features(meta)[rows], episodes, success, awr)
    starts, ends = episode_bounds(episodes)
    expected = np.maximum(steps[starts], 1.0)
    advantage = (expected - (ends - starts - 1)) / expected
    won = success[starts]
    beta = episode_pace_temperature(advantage[won], awr)
    weights = np.repeat(awr_weights(advantage, beta, awr.max_weight), ends - starts)
    return np.where(success, weights, 0.0)


def episode_pace_temperature(advantage: np.ndarray, awr: AWRConfig) -> float:
    """awr.episode_pace_beta, raised (bisection on its log) until the successes' weights
    exp(A / beta) leave min(awr.episode_pace_min_episodes, their number) effective episodes:
    few successes must not collapse onto the handful a noisy value happens to favour."""

    def effective(beta: float) -> float:
        return effective_sample_size(awr_weights(advantage, beta, awr.max_weight))

    target = min(awr.episode_pace_min_episodes, len(advantage))
    low = awr.episode_pace_beta
    if not len(advantage) or effective(low) >= target:
        return low
    high = low * 1e6  # weights within 1e-5 of one another: every success alike
    if effective(high) >= target:
        for _ in range(60):
            middle = float(np.sqrt(low * high))
            low, high = (middle, high) if effective(middle) < target else (low, middle)
    logger.info(
        "awr_episode_pace: %.1f effective successful episodes at --awr.episode_pace_beta=%g, "
        "fewer than %d (--awr.episode_pace_min_episodes); temperature raised to %.3g",
        effective(awr.episode_pace_beta), awr.episode_pace_beta, target, high,
    )  # fmt: skip
    return high


def pace_advantages(steps: np.ndarray, episode_index: np.ndarray, horizon: int) -> np.ndarray:
    """A_t = steps to success saved over the next `horizon` steps (fewer at an episode's end)
    minus the steps spent: 0 at the successes' pace, negative when slower, pausing or lost."""
    starts, ends = episode_bounds(episode_index)
    advantage = np.empty(len(steps))
    for s, e in zip(starts, ends, strict=True):
        t = np.arange(e - s)
        ahead = np.minimum(t + horizon, e - s - 1)
        advantage[s:e] = steps[s:e] - steps[s:e][ahead] - (ahead - t)
    return advantage


def pace_weights(
    frames: pd.DataFrame, awr: AWRConfig, meta: LeRobotDatasetMetadata, contrast: bool = False
) -> np.ndarray:
    """awr_pace: exp(A_t / pace_beta) on the pace advantages (steps to success from the robot's
    state and, when recorded, the objects'), times awr_prefix's trust (a failure weighs 0 after it
    leaves the successes' path), phase-balanced as awr_phase (`frames`: `index`, `episode_index`).
    With `contrast` (awr_phase_pace; `frames` the progress file), also times awr_state's clipped
    ratio among the kept frames: the progress tells a step toward the wrong object from a right
    one, which a state-space pace cannot when layouts differ."""
    require_observation_state(meta, "awr_pace needs")
    rows = scored_rows(frames, meta)
    episodes = frames["episode_index"].to_numpy()
    success = np.isin(episodes, success_episodes(meta))
    steps = steps_to_success(state_features(meta)[rows], episodes, success, awr.state_neighbours)
    advantage = pace_advantages(steps, episodes, awr.pace_horizon)
    weights = awr_weights(advantage, awr.pace_beta, awr.max_weight)
    times, trust = robot_success_path(meta, rows, episodes, success, awr)
    if contrast:
        keep = trust > 0
        ratio = np.zeros(len(frames))
        kept = frames[keep].reset_index(drop=True)
        ratio[keep] = np.minimum(state_relative_ratio(kept, awr, meta), awr.max_weight)
        weights = weights * ratio
    return phase_balance(weights * trust, times, success, awr.phase_bins)


AWR_WEIGHTINGS = ("awr", "awr_state", "awr_prefix", "awr_phase", "awr_trajectory")
# The pace weightings: name -> whether the weights also take awr_state's progress ratio
PACE_WEIGHTINGS = {"awr_pace": False, "awr_phase_pace": True}
# The weightings on a value learnt from the episodes' states (no progress file): name -> weights
VALUE_WEIGHTINGS: dict[
    str, Callable[[pd.DataFrame, AWRConfig, LeRobotDatasetMetadata], np.ndarray]
] = {
    "awr_episode_pace": episode_pace_weights,
    "awr_phase_value": success_value_weights,
}
# The weighting srpo-train uses unless told otherwise: awr_episode_pace beats awr_state with
# imperfect operators and scarce successes and ties it on the paper's mix
# (docs/benchmarks/regimes.md, "Which weighting to use, and the default").
DEFAULT_WEIGHTING = "awr_episode_pace"


def awr_frame_weights(
    name: str, progress: pd.DataFrame, awr: AWRConfig, meta: LeRobotDatasetMetadata
) -> np.ndarray:
    """Per-frame weights of the AWR weighting `name` (one of AWR_WEIGHTINGS, PACE_WEIGHTINGS or
    VALUE_WEIGHTINGS; awr_pace and the value weightings read only `index` and `episode_index`);
    `progress` sorted by `index` and matching `meta`'s dataset."""
    if name == "awr_trajectory":
        return awr_weights(trajectory_advantages(progress), awr.trajectory_beta, awr.max_weight)
    if name == "awr_state":
        return np.minimum(state_relative_ratio(progress, awr, meta), awr.max_weight)
    if name == "awr_prefix":
        return prefix_weights(progress, awr, meta)
    if name == "awr_phase":
        return prefix_weights(progress, awr, meta, phases=awr.phase_bins)
    if name in PACE_WEIGHTINGS:
        return pace_weights(progress, awr, meta, contrast=PACE_WEIGHTINGS[name])
    if name in VALUE_WEIGHTINGS:
        return VALUE_WEIGHTINGS[name](progress, awr, meta)
    return awr_weights(step_advantages(progress), awr.beta, awr.max_weight)


def make_awr(ctx: WeightingContext, name: str = "awr") -> SampleWeighter:
    progress = load_progress(ctx.progress_path, ctx.meta)
    weights = awr_frame_weights(name, progress, ctx.awr, ctx.meta)
    return IndexedWeights(name, progress["index"].to_numpy(), weights, ctx.device)


def make_awr_state(ctx: WeightingContext) -> SampleWeighter:
    return make_awr(ctx, "awr_state")


def make_awr_prefix(ctx: WeightingContext) -> SampleWeighter:
    return make_awr(ctx, "awr_prefix")


def make_awr_phase(ctx: WeightingContext) -> SampleWeighter:
    return make_awr(ctx, "awr_phase")


def make_awr_trajectory(ctx: WeightingContext) -> SampleWeighter:
    return make_awr(ctx, "awr_trajectory")


def frames_by_index(meta: LeRobotDatasetMetadata) -> pd.DataFrame:
    """Every frame's `index` and `episode_index`, sorted by `index`: what the weightings that read
    no progress file weigh."""
    index, episode_index = dataset_frames(meta)
    order = np.argsort(index)
    return pd.DataFrame({"index": index[order], "episode_index": episode_index[order]})


def make_path_bc(ctx: WeightingContext) -> SampleWeighter:
    frames = frames_by_index(ctx.meta)
    weights = prefix_weights(frames, ctx.awr, ctx.meta, phases=ctx.awr.phase_bins, contrast=False)
    return IndexedWeights("path_bc", frames["index"].to_numpy(), weights, ctx.device)


def make_frame_only(ctx: WeightingContext, name: str) -> SampleWeighter:
    """A weighting that reads no progress file (awr_pace and the VALUE_WEIGHTINGS)."""
    frames = frames_by_index(ctx.meta)
    weights = awr_frame_weights(name, frames, ctx.awr, ctx.meta)
    return IndexedWeights(name, frames["index"].to_numpy(), weights, ctx.device)


def make_awr_pace(ctx: WeightingContext) -> SampleWeighter:
    return make_frame_only(ctx, "awr_pace")


def make_awr_episode_pace(ctx: WeightingContext) -> SampleWeighter:
    return make_frame_only(ctx, "awr_episode_pace")


def make_awr_phase_value(ctx: WeightingContext) -> SampleWeighter:
    return make_frame_only(ctx, "awr_phase_value")


def make_awr_phase_pace(ctx: WeightingContext) -> SampleWeighter:
    return make_awr(ctx, "awr_phase_pace")


def make_uniform(ctx: WeightingContext) -> SampleWeighter:
    index, _ = dataset_frames(ctx.meta)
    return IndexedWeights("uniform", index, np.ones(len(index)), ctx.device)


def make_rabc(ctx: WeightingContext) -> SampleWeighter:
    from lerobot.rewards.sarm.rabc import RABCWeights

    load_progress(ctx.progress_path, ctx.meta)  # same checks as awr before LeRobot reads it
    return RABCWeights(
        progress_path=ctx.progress_path,
        chunk_size=ctx.chunk_size,
        head_mode=ctx.rabc.head_mode,
        kappa=ctx.rabc.kappa,
        device=ctx.device,
    )


@dataclass(frozen=True)
class Weighting:
    """A registered weighting: how to build its weighter, whether it trains on successes only and
    whether each frame has one fixed weight (what `--weighted_sampling` draws by)."""

    make: Callable[[WeightingContext], SampleWeighter]
    successes_only: bool = False
    fixed_per_frame: bool = True
    # Reads the progress file (then trains on the episodes it scores only).
    reads_progress: bool = True
    # Conditions the policy on a good / not-good advantage input instead of weighting
    # (training.advantage_conditioning, RECAP); its frames all weigh 1.
    conditions_on_advantage: bool = False


WEIGHTINGS: dict[str, Weighting] = {
    "awr": Weighting(make_awr),
    "awr_state": Weighting(make_awr_state),
    "awr_prefix": Weighting(make_awr_prefix),
    "awr_phase": Weighting(make_awr_phase),
    "awr_trajectory": Weighting(make_awr_trajectory),
    # BC on the success path: the successes and each failure up to where it leaves their path
    # (awr_prefix's cut, discount and pace), phase-balanced as awr_phase, without the advantage
    "path_bc": Weighting(make_path_bc, reads_progress=False),
    # AWR on the steps to success the successes show from each state (the pace of the fastest
    # ways to succeed), on awr_phase's kept frames and phase shares; no progress file read
    "awr_pace": Weighting(make_awr_pace, reads_progress=False),
    # awr_pace times awr_state's progress ratio: the pace and the progress's sense of direction
    "awr_phase_pace": Weighting(make_awr_phase_pace),
    # AWR on each success's pace as a whole: the steps a value learnt on the successes' states
    # expects from its first frame minus the steps it took (one weight per episode, no spikes)
    "awr_episode_pace": Weighting(make_awr_episode_pace, successes_only=True, reads_progress=False),
    # awr_phase with the advantage from a value learnt from the episodes' outcomes (the chance
    # of success the next steps add) instead of the progress
    "awr_phase_value": Weighting(make_awr_phase_value, reads_progress=False),
    "bc": Weighting(make_uniform, reads_progress=False),
    "filtered_bc": Weighting(make_uniform, successes_only=True, reads_progress=False),
    "rabc": Weighting(make_rabc, fixed_per_frame=False),  # weights from each batch's chunks
    "recap": Weighting(make_uniform, conditions_on_advantage=True),
}


def get_weighting(name: str) -> Weighting:
    """The registered weighting `name`, or an error listing the known ones."""
    if name not in WEIGHTINGS:
        raise ValueError(f"Unknown --weighting={name!r}; known weightings: {', '.join(WEIGHTINGS)}")
    return WEIGHTINGS[name]
