"""Sample weightings: formulas, lookup by dataset index, and checks of the progress file."""

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st

from srpo_lerobot.datasets.progress_file import ProgressFileError, load_progress
from srpo_lerobot.training.weighting import (
    AWRConfig,
    RABCConfig,
    WeightingContext,
    awr_weights,
    effective_sample_size,
    failure_prefix_trust,
    get_weighting,
    state_features,
    state_partition,
)

LENGTHS = (5, 7)  # two episodes


def fake_meta(root: Path) -> SimpleNamespace:
    """The parts of LeRobotDatasetMetadata the weightings read: root and the episode table."""
    ends = np.cumsum(LENGTHS)
    return SimpleNamespace(
        root=root,
        episodes={
            "episode_index": [0, 1],
            "dataset_from_index": [0, int(ends[0])],
            "dataset_to_index": [int(e) for e in ends],
        },
    )


def progress_table(advantage: np.ndarray, progress: np.ndarray | None = None) -> pd.DataFrame:
    episode_index = np.repeat([0, 1], LENGTHS)
    frame_index = np.concatenate([np.arange(n) for n in LENGTHS])
    progress = np.linspace(0, 1, len(advantage)) if progress is None else progress
    return pd.DataFrame(
        {
            "index": np.arange(len(advantage)),
            "episode_index": episode_index,
            "frame_index": frame_index,
            "progress": progress,
            "delta": np.diff(progress, prepend=0.0),
            "advantage": advantage,
            "progress_sparse": progress,
            "progress_dense": progress,
        }
    )


def context(root: Path, **overrides) -> WeightingContext:
    fields = {
        "meta": fake_meta(root),
        "progress_path": root / "srpo_progress.parquet",
        "chunk_size": 2,
        "device": torch.device("cpu"),
        "awr": AWRConfig(),
        "rabc": RABCConfig(),
    }
    return WeightingContext(**{**fields, **overrides})


@given(st.lists(st.floats(-50, 50), min_size=1, max_size=20), st.floats(0.05, 10))
def test_awr_weight_is_clipped_exponentiated_advantage(advantages, beta):
    a = np.array(advantages)
    w = awr_weights(a, beta=beta, max_weight=20.0)
    with np.errstate(over="ignore"):
        np.testing.assert_allclose(w, np.minimum(np.exp(a / beta), 20.0), rtol=1e-12)


def test_awr_weights_do_not_overflow():
    assert awr_weights(np.array([1e6, -1e6]), beta=1.0, max_weight=20.0).tolist() == [20.0, 0.0]


def test_effective_sample_size():
    assert effective_sample_size(torch.ones(8)) == pytest.approx(8.0)
    assert effective_sample_size(torch.tensor([1.0, 0.0, 0.0])) == pytest.approx(1.0)
    assert effective_sample_size(torch.tensor([2.0, 1.0])) == pytest.approx(9 / 5)


def test_awr_looks_weights_up_by_dataset_index(tmp_path):
    """Row order in the file does not matter; the batch's `index` selects each weight."""
    advantage = np.linspace(-2, 2, sum(LENGTHS))
    progress_table(advantage).sample(frac=1.0, random_state=0).to_parquet(
        tmp_path / "srpo_progress.parquet"
    )
    weighter = get_weighting("awr").make(context(tmp_path, awr=AWRConfig(beta=0.5)))
    index = torch.tensor([11, 0, 5, 5])
    weights, _ = weighter.compute_batch_weights({"index": index})
    expected = np.minimum(np.exp(advantage[index.numpy()] / 0.5), 20.0)
    np.testing.assert_allclose(weights.numpy(), expected, rtol=1e-6)


def test_awr_trajectory_gives_every_step_its_episodes_standardised_final_progress(tmp_path):
    """A success (final progress 1) outweighs a failure (final 0.4) on every step, including the
    steps where its progress does not move; the per-step advantages are not used."""
    progress = np.concatenate([[0.0, 0.5, 0.5, 0.5, 1.0], np.linspace(0.0, 0.4, LENGTHS[1])])
    table = progress_table(np.random.default_rng(0).normal(size=sum(LENGTHS)), progress)
    table.sample(frac=1.0, random_state=1).to_parquet(tmp_path / "srpo_progress.parquet")
    weighter = get_weighting("awr_trajectory").make(context(tmp_path))
    weights, _ = weighter.compute_batch_weights({"index": torch.arange(sum(LENGTHS))})
    final = np.repeat([1.0, 0.4], LENGTHS)
    z = (final - final.mean()) / final.std()
    expected = np.minimum(np.exp(z / AWRConfig().trajectory_beta), 20.0)
    np.testing.assert_allclose(weights.numpy(), expected, rtol=1e-6)


def test_state_partition_is_each_states_mean_weight_over_neighbouring_episodes():
    """Two episodes pass through states 0..1 with weight 4; a third stalls at state 0.5 for ten
    frames with weight 0.5. Its own frames never set its baseline (own episode excluded), so the
    stall is divided by the successes' weight there and the passing frames rise above 1."""
    passing = np.linspace(0.0, 1.0, 5)
    features = np.concatenate([passing, passing, np.full(10, 0.5)])[:, None]
    episode_index = np.repeat([0, 1, 2], [5, 5, 10])
    weights = np.where(episode_index == 2, 0.5, 4.0)
    partition = state_partition(weights, features, episode_index, neighbours=2)
    z_at_half = (4.0 + 4.0 + 0.5) / 3  # every frame at state 0.5: own weight + the two others'
    np.testing.assert_allclose(partition[episode_index == 2], z_at_half)
    np.testing.assert_allclose(partition[[2, 7]], z_at_half)
    normalised = weights / partition
    assert normalised[episode_index == 2].max() < 0.2 < 1.4 < normalised[[2, 7]].min()


@given(
    st.lists(st.integers(1, 6), min_size=1, max_size=5),
    st.floats(0.1, 10),
    st.integers(1, 4),
)
def test_state_partition_of_equal_weights_leaves_bc(lengths, weight, neighbours):
    """No contrast between actions (equal weights) -> awr_state weights are all 1, as in BC."""
    episode_index = np.repeat(np.arange(len(lengths)), lengths)
    features = np.random.default_rng(len(lengths)).normal(size=(len(episode_index), 3))
    weights = np.full(len(episode_index), weight)
    partition = state_partition(weights, features, episode_index, neighbours)
    np.testing.assert_allclose(weights / partition, 1.0, rtol=1e-9)


def write_state_data(root: Path, states: np.ndarray) -> None:
    """A data parquet file with `index` and `observation.state`, rows out of index order."""
    folder = root / "data" / "chunk-000"
    folder.mkdir(parents=True)
    table = pd.DataFrame({"index": np.arange(len(states)), "observation.state": list(states)})
    table.iloc[::-1].to_parquet(folder / "file-000.parquet")


def state_meta(root: Path, lengths, success, state_dim: int) -> SimpleNamespace:
    """Metadata of a dataset whose consecutive episodes have these `lengths` and outcomes, with an
    `observation.state` of `state_dim` dimensions (write its frames with write_state_data)."""
    from datasets import Dataset

    ends = np.cumsum(lengths)
    return SimpleNamespace(
        root=root,
        features={"observation.state": {"shape": [state_dim]}},
        episodes=Dataset.from_dict(
            {
                "episode_index": list(range(len(lengths))),
                "dataset_from_index": [int(e - n) for e, n in zip(ends, lengths, strict=True)],
                "dataset_to_index": [int(e) for e in ends],
                "success": [bool(x) for x in success],
            }
        ),
    )


def test_awr_state_divides_awr_weights_by_the_state_partition(tmp_path):
    advantage = np.linspace(-2, 2, sum(LENGTHS))
    progress_table(advantage).to_parquet(tmp_path / "srpo_progress.parquet")
    states = np.random.default_rng(0).normal(size=(sum(LENGTHS), 2)).astype(np.float32)
    write_state_data(tmp_path, states)
    meta = fake_meta(tmp_path)
    meta.features = {"observation.state": {"shape": [2]}}
    weighter = get_weighting("awr_state").make(context(tmp_path, meta=meta))
    weights, _ = weighter.compute_batch_weights({"index": torch.arange(sum(LENGTHS))})
    unclipped = np.exp(advantage)
    standardised = (states - states.mean(0)) / states.std(0)
    partition = state_partition(unclipped, standardised, np.repeat([0, 1], LENGTHS), 20)
    np.testing.assert_allclose(weights.numpy(), np.minimum(unclipped / partition, 20), rtol=1e-5)


def test_awr_state_refuses_non_finite_states_naming_the_frame(tmp_path):
    progress_table(np.zeros(sum(LENGTHS))).to_parquet(tmp_path / "srpo_progress.parquet")
    states = np.zeros((sum(LENGTHS), 2), dtype=np.float32)
    states[7, 1] = np.nan
    write_state_data(tmp_path, states)
    meta = fake_meta(tmp_path)
    meta.features = {"observation.state": {"shape": [2]}}
    with pytest.raises(ValueError, match=r"1 frames .* non-finite .*index 7"):
        get_weighting("awr_state").make(context(tmp_path, meta=meta))


def test_state_features_refuse_data_files_that_disagree_with_the_episode_table(tmp_path):
    write_state_data(tmp_path, np.zeros((sum(LENGTHS) - 1, 2), dtype=np.float32))
    meta = fake_meta(tmp_path)
    meta.features = {"observation.state": {"shape": [2]}}
    with pytest.raises(ValueError, match=rf"hold {sum(LENGTHS) - 1} frames, the episode table"):
        state_features(meta)
    meta.features = {}
    with pytest.raises(ValueError, match="records none of"):
        state_features(meta)


def test_awr_state_without_observation_state_says_to_use_awr(tmp_path):
    progress_table(np.zeros(sum(LENGTHS))).to_parquet(tmp_path / "srpo_progress.parquet")
    meta = fake_meta(tmp_path)
    meta.features = {"observation.images.front": {"shape": [3, 8, 8]}}
    with pytest.raises(ValueError, match=r"observation\.state.*--weighting=awr"):
        get_weighting("awr_state").make(context(tmp_path, meta=meta))


def test_bc_weights_every_frame_equally_without_a_progress_file(tmp_path):
    weighter = get_weighting("bc").make(context(tmp_path))
    weights, _ = weighter.compute_batch_weights({"index": torch.arange(12)})
    assert weights.tolist() == [1.0] * 12
    assert get_weighting("filtered_bc").successes_only and not get_weighting("bc").successes_only


def test_rabc_is_lerobots_thresholded_progress_delta(tmp_path):
    """Frames whose progress rises over the next chunk weigh 1, falling ones 0 (LeRobot RA-BC)."""
    progress = np.concatenate([np.linspace(0, 1, LENGTHS[0]), np.linspace(1, 0, LENGTHS[1])])
    progress_table(np.zeros(sum(LENGTHS)), progress).to_parquet(tmp_path / "srpo_progress.parquet")
    weighter = get_weighting("rabc").make(context(tmp_path))
    weights, _ = weighter.compute_batch_weights({"index": torch.tensor([0, 1, 5, 6])})
    assert weights[:2].min() > 0 and weights[2:].max() == 0


def test_missing_progress_file_says_to_run_srpo_score(tmp_path):
    for name in ("awr", "awr_state", "awr_trajectory", "rabc"):
        with pytest.raises(ProgressFileError, match="srpo-score"):
            get_weighting(name).make(context(tmp_path))


@pytest.mark.parametrize(
    "corrupt",
    [
        lambda t: t.iloc[:-1],  # another dataset: fewer frames
        lambda t: t.assign(index=t["index"] + 1),  # another dataset: shifted indices
        lambda t: t.assign(episode_index=0),  # another dataset: other episodes
        lambda t: t.drop(columns="advantage"),
        lambda t: t.assign(advantage=np.nan),
    ],
    ids=["length", "index", "episode", "column", "nan"],
)
def test_progress_file_from_another_dataset_is_refused(tmp_path, corrupt):
    corrupt(progress_table(np.zeros(sum(LENGTHS)))).to_parquet(tmp_path / "srpo_progress.parquet")
    with pytest.raises(ProgressFileError, match="srpo-score"):
        load_progress(tmp_path / "srpo_progress.parquet", fake_meta(tmp_path))


def test_unknown_weighting_lists_known_ones():
    with pytest.raises(
        ValueError,
        match="path_bc, awr_pace, awr_phase_pace, awr_episode_pace, awr_phase_value, bc, filtered_bc, rabc",
    ):
        get_weighting("ppo")


def test_awr_config_rejects_non_positive_temperature():
    with pytest.raises(ValueError, match=r"--awr\.beta must be > 0"):
        AWRConfig(beta=0.0)
    with pytest.raises(ValueError, match=r"--awr\.trajectory_beta must be > 0"):
        AWRConfig(trajectory_beta=-1.0)
    with pytest.raises(ValueError, match=r"--awr\.state_neighbours must be >= 1"):
        AWRConfig(state_neighbours=0)


def test_srpo_weights_file_holds_the_weights_srpo_train_uses(tmp_path):
    """srpo-weights' per-frame table: awr's clipped exp(A), bc's ones, filtered_bc's zeros on the
    failed episode, rabc finite; written with the documented columns."""
    import datasets as hf_datasets

    from srpo_lerobot.training.weights_file import (
        WEIGHT_COLUMNS,
        frame_weights,
        summarise,
        write_weights,
    )

    advantage = np.linspace(-2, 3, sum(LENGTHS))
    progress_table(advantage).to_parquet(tmp_path / "srpo_progress.parquet")
    meta = fake_meta(tmp_path)
    meta.episodes = hf_datasets.Dataset.from_dict({**meta.episodes, "success": [True, False]})
    ctx = context(tmp_path, meta=meta)
    awr = frame_weights("awr", ctx)
    assert list(awr.columns) == list(WEIGHT_COLUMNS)
    assert awr["frame_index"].tolist() == [*range(LENGTHS[0]), *range(LENGTHS[1])]
    np.testing.assert_allclose(awr["weight"], awr_weights(advantage, 1.0, 20.0), rtol=1e-6)
    assert (frame_weights("bc", ctx)["weight"] == 1).all()
    filtered = frame_weights("filtered_bc", ctx)
    assert (filtered["weight"][: LENGTHS[0]] == 1).all() and (
        filtered["weight"][LENGTHS[0] :] == 0
    ).all()
    summary = summarise(filtered, meta)
    assert summary["weight_share_of_failed_episodes"] == 0.0
    assert summary["weighted_success_steps"] == summary["filtered_bc_success_steps"] == LENGTHS[0]
    awr_on_successes = frame_weights("awr", ctx, successes_only=True)["weight"].to_numpy()
    np.testing.assert_array_equal(awr_on_successes[LENGTHS[0] :], 0.0)
    np.testing.assert_allclose(awr_on_successes[: LENGTHS[0]], awr["weight"][: LENGTHS[0]])
    rabc = frame_weights("rabc", ctx)["weight"]
    assert np.isfinite(rabc).all() and len(rabc) == sum(LENGTHS)
    path = write_weights(awr, tmp_path / "out" / "weights.parquet")
    assert pd.read_parquet(path).equals(awr)


def test_success_pace_counts_a_successful_episode_by_its_weight():
    from srpo_lerobot.training.weights_file import success_pace

    # successes of 4 and 8 steps and a failure; the fast success's frames weigh 3, the slow's 1
    episode_index = np.repeat([0, 1, 2], [4, 8, 5])
    frames = pd.DataFrame({"index": np.arange(17), "episode_index": episode_index,
                           "weight": np.r_[np.full(4, 3.0), np.ones(8), np.full(5, 9.0)]})  # fmt: skip
    pace = success_pace(frames, episode_index < 2)
    assert pace["filtered_bc_success_steps"] == pytest.approx((4 * 4 + 8 * 8) / 12)
    assert pace["weighted_success_steps"] == pytest.approx((12 * 4 + 8 * 8) / 20)
    assert success_pace(frames.assign(weight=0.0), episode_index < 2) == {}


def test_failure_prefix_keeps_a_failure_until_it_leaves_the_success_path():
    success = np.linspace(0, 1, 11)  # the success path: state = normalised time
    stall = np.r_[np.linspace(0, 0.5, 6), np.full(10, 0.5)]  # gets half way, then holds
    back = np.r_[np.linspace(0, 0.6, 7), np.linspace(0.5, 0.0, 6)]  # gets 0.6, then turns back
    features = np.r_[success, stall, back][:, None]
    episode_index = np.repeat([0, 1, 2], [11, 16, 13])
    is_success = episode_index == 0

    def trust(**kwargs):
        awr = AWRConfig(prefix_smoothing=1, prefix_discount_steps=0, **kwargs)
        return failure_prefix_trust(features, episode_index, is_success, awr)

    expected = np.r_[np.ones(11), np.ones(6), np.zeros(10), np.ones(7), np.zeros(6)]
    np.testing.assert_array_equal(trust(prefix_tolerance=0.05), expected)
    # a wider tolerance cuts earlier: the first frame within 0.25 of the stall's 0.5 is 0.3
    assert trust(prefix_tolerance=0.25)[11:27].sum() == 4
    # the discount: k steps before the cut, 1 - exp(-k / d); the cut frame itself 0
    discounted = failure_prefix_trust(
        features, episode_index, is_success, AWRConfig(prefix_smoothing=1, prefix_discount_steps=2)
    )
    np.testing.assert_allclose(discounted[11:17], 1 - np.exp(-np.arange(5, -1, -1) / 2))
    np.testing.assert_array_equal(discounted[:11], 1.0)
    np.testing.assert_array_equal(discounted[17:27], 0.0)
    with pytest.raises(ValueError, match="at least one successful episode"):
        failure_prefix_trust(features, episode_index, np.zeros(40, bool), AWRConfig())


def test_failure_prefix_is_cut_where_it_goes_off_the_success_path():
    # two successes along dim 0 (dim 1: the gripper, 0.1 apart); a miss follows the same arm path
    # but from frame 4 its gripper reads 1 (closed on nothing): its success time still rises
    path = np.linspace(0, 1, 11)
    successes = [np.c_[path, np.full(11, g)] for g in (0.0, 0.1)]
    miss = np.c_[path, np.r_[np.zeros(4), np.ones(7)]]
    features = np.concatenate([*successes, miss])
    episode_index = np.repeat([0, 1, 2], 11)
    is_success = episode_index < 2

    def trust(quantile):
        awr = AWRConfig(
            prefix_smoothing=1, prefix_discount_steps=0, prefix_pace=False,
            prefix_off_path_quantile=quantile,
        )  # fmt: skip
        return failure_prefix_trust(features, episode_index, is_success, awr)[22:]

    np.testing.assert_array_equal(trust(0.0), 1.0)  # time alone keeps all of it
    np.testing.assert_array_equal(trust(0.95), np.r_[np.ones(4), np.zeros(7)])
    np.testing.assert_array_equal(trust(1.0), np.r_[np.ones(4), np.zeros(7)])
    gone = np.c_[path, np.ones(11)]  # off the path from its first frame: nothing kept
    features[22:] = gone
    np.testing.assert_array_equal(trust(0.95), 0.0)
    with pytest.raises(ValueError, match="prefix_off_path_quantile"):
        AWRConfig(prefix_off_path_quantile=1.5)


def test_failure_prefix_weighs_a_crawl_by_its_pace_along_the_success_path():
    success = np.linspace(0, 1, 11)  # 0.1 of the path per step
    crawl = np.r_[np.repeat(success[:7], 4)[:25], np.full(5, 0.6)]  # a quarter pace, then holds
    brisk = np.r_[success[:7], np.full(5, 0.6)]  # the successes' pace, then holds
    features = np.r_[success, crawl, brisk][:, None]
    episode_index = np.repeat([0, 1, 2], [11, 30, 12])

    def trust(pace):
        awr = AWRConfig(prefix_smoothing=1, prefix_discount_steps=0, prefix_pace=pace)
        return failure_prefix_trust(features, episode_index, episode_index == 0, awr)

    paced, unpaced = trust(True), trust(False)
    np.testing.assert_array_equal(unpaced[11:36], 1.0)
    # per unit of path, the crawl counts as one pass at the successes' pace
    np.testing.assert_allclose(paced[11:36], 0.25)
    np.testing.assert_array_equal(paced[36:41], 0.0)
    np.testing.assert_array_equal(paced[41:48], 1.0)  # full pace is never raised above 1
    np.testing.assert_array_equal(paced[:11], 1.0)


def test_awr_prefix_is_awr_state_on_successes_and_failure_prefixes(tmp_path):

    from srpo_lerobot.training.weighting import state_relative_ratio

    lengths = (6, 8, 6)
    states = np.r_[np.linspace(0, 1, 6), np.r_[np.linspace(0, 0.4, 3), np.full(5, 0.4)],
                   np.linspace(0, 1, 6)][:, None].astype(np.float32)  # fmt: skip
    meta = state_meta(tmp_path, lengths, [True, False, True], state_dim=1)
    advantage = np.random.default_rng(1).normal(size=sum(lengths))
    table = pd.DataFrame(
        {
            "index": np.arange(sum(lengths)),
            "episode_index": np.repeat([0, 1, 2], lengths),
            "frame_index": np.concatenate([np.arange(n) for n in lengths]),
            "progress": 0.5,
            "delta": 0.0,
            "advantage": advantage,
            "progress_sparse": 0.5,
            "progress_dense": 0.5,
        }
    )
    table.to_parquet(tmp_path / "srpo_progress.parquet")
    write_state_data(tmp_path, states)
    awr = AWRConfig(prefix_smoothing=1, prefix_discount_steps=0)
    weighter = get_weighting("awr_prefix").make(context(tmp_path, meta=meta, awr=awr))
    weights = weighter.compute_batch_weights({"index": torch.arange(sum(lengths))})[0].numpy()
    kept = np.ones(sum(lengths), bool)
    kept[6 + 3 :] = False  # the failure after it reaches 0.4 and holds
    kept[14:] = True  # the second success
    assert (weights[~kept] == 0).all() and (weights[kept] > 0).all()
    expected = np.minimum(state_relative_ratio(table[kept].reset_index(drop=True), awr, meta), 20)
    np.testing.assert_allclose(weights[kept], expected, rtol=1e-5)
    # with the discount, each failure frame's weight scales by its trust (cut at frame 2 of 8)
    awr = AWRConfig(prefix_smoothing=1, prefix_discount_steps=3)
    discounted = get_weighting("awr_prefix").make(context(tmp_path, meta=meta, awr=awr))
    discounted = discounted.compute_batch_weights({"index": torch.arange(sum(lengths))})[0]
    trust = np.ones(sum(lengths))
    trust[6:14] = np.r_[1 - np.exp(-np.array([2, 1, 0]) / 3), np.zeros(5)]
    kept_now = trust > 0
    ratio = state_relative_ratio(table[kept_now].reset_index(drop=True), awr, meta)
    np.testing.assert_allclose(
        discounted.numpy()[kept_now], np.minimum(ratio, 20) * trust[kept_now], rtol=1e-5
    )
    # awr_phase: the same weights, rescaled per phase of the success path to the successes' shares
    phased = get_weighting("awr_phase").make(context(tmp_path, meta=meta, awr=awr))
    phased = phased.compute_batch_weights({"index": torch.arange(sum(lengths))})[0].numpy()
    times = np.r_[np.linspace(0, 1, 6), 0.0, 0.2, 0.4, np.full(5, 0.4), np.linspace(0, 1, 6)]
    phase = np.minimum((times * 10).astype(int), 9)
    success_share = np.bincount(phase[np.r_[:6, 14:20]], minlength=10) / 12
    np.testing.assert_allclose(np.bincount(phase, phased, 10) / phased.sum(), success_share)
    for p in np.flatnonzero(success_share):  # within a phase, awr_prefix's ratios stay
        ours, theirs = phased[phase == p], discounted.numpy()[phase == p]
        np.testing.assert_allclose(ours * theirs.sum(), theirs * ours.sum(), rtol=1e-5)
    # path_bc: the same kept frames and phase shares with no advantage, and no progress file read
    (tmp_path / "srpo_progress.parquet").unlink()
    path = get_weighting("path_bc").make(context(tmp_path, meta=meta, awr=awr))
    path = path.compute_batch_weights({"index": torch.arange(sum(lengths))})[0].numpy()
    np.testing.assert_allclose(np.bincount(phase, path, 10) / path.sum(), success_share)
    for p in np.flatnonzero(success_share):  # within a phase, weights follow the trust alone
        ours, theirs = path[phase == p], trust[phase == p]
        np.testing.assert_allclose(ours * theirs.sum(), theirs * ours.sum(), rtol=1e-5)
    assert not get_weighting("path_bc").reads_progress
    meta.features = {}
    needs_state = r"awr_prefix, awr_phase and path_bc need an `observation\.state`"
    with pytest.raises(ValueError, match=needs_state):
        get_weighting("path_bc").make(context(tmp_path, meta=meta))


def pace_dataset() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """States (position along a 1-D path, an episode offset) of three 10-step successes, a 20-step
    success (shifted off the fast ones' midpoints: no ties) and a failure that reaches 0.3 and
    holds there; episode index and success per frame."""
    fast = np.linspace(0, 1, 11)
    paths = [
        fast,
        fast,
        fast,
        np.linspace(0, 1, 21) + 0.01,
        np.r_[np.linspace(0, 0.3, 4), np.full(6, 0.3)],
    ]
    offsets = [0.0, 0.001, 0.002, 0.01, 0.01]
    states = np.concatenate(
        [np.c_[p, np.full(len(p), o)] for p, o in zip(paths, offsets, strict=True)]
    )
    episode_index = np.repeat(np.arange(5), [len(p) for p in paths])
    return states, episode_index, episode_index < 4


def test_pace_advantage_is_the_steps_to_success_saved_minus_the_steps_spent():
    from srpo_lerobot.training.weighting import pace_advantages, steps_to_success

    states, episode_index, success = pace_dataset()
    steps = steps_to_success(states, episode_index, success, neighbours=2)
    np.testing.assert_array_equal(steps[:11], np.arange(10, -1, -1))  # from the other two fast
    advantage = pace_advantages(steps, episode_index, horizon=4)
    np.testing.assert_array_equal(advantage[:33], 0.0)  # the fast successes keep the pace
    slow = advantage[episode_index == 3]
    np.testing.assert_array_equal(slow[:17], -2.0)  # half the pace: half the 4 steps saved
    stall = advantage[episode_index == 4]
    np.testing.assert_array_equal(stall[3:6], -4.0)  # holding: every step spent, none saved
    with pytest.raises(ValueError, match="at least two successful episodes"):
        steps_to_success(states, episode_index, episode_index == 0, neighbours=2)


def test_awr_pace_weighs_the_successes_pace_and_drops_a_failures_hold(tmp_path):

    from srpo_lerobot.training.weighting import state_relative_ratio

    states, episode_index, success = pace_dataset()
    starts = np.flatnonzero(np.r_[True, np.diff(episode_index) != 0])
    ends = np.r_[starts[1:], len(episode_index)]
    meta = state_meta(tmp_path, ends - starts, success[starts], state_dim=2)
    write_state_data(tmp_path, states.astype(np.float32))
    awr = AWRConfig(prefix_smoothing=1, pace_horizon=4, state_neighbours=2, phase_bins=1)
    weighting = get_weighting("awr_pace")
    assert not weighting.reads_progress  # no progress file in tmp_path
    weights = weighting.make(context(tmp_path, meta=meta, awr=awr))
    weights = weights.compute_batch_weights({"index": torch.arange(len(states))})[0].numpy()
    fast, slow = weights[episode_index < 3], weights[episode_index == 3]
    assert slow[:17].mean() == pytest.approx(fast[:6].mean() * np.exp(-2 / 2.5), rel=1e-5)
    assert (weights[episode_index == 4][4:] == 0).all()  # the hold is off the path: cut
    # awr_phase_pace: the same kept frames, each also weighing awr_state's ratio on the progress
    advantage = np.random.default_rng(0).normal(size=len(states))
    table = pd.DataFrame({"index": np.arange(len(states)), "episode_index": episode_index,
                          "frame_index": np.concatenate([np.arange(e - s) for s, e in zip(starts, ends, strict=True)]),
                          "progress": 0.5, "delta": 0.0, "advantage": advantage,
                          "progress_sparse": 0.5, "progress_dense": 0.5})  # fmt: skip
    table.to_parquet(tmp_path / "srpo_progress.parquet")
    both = get_weighting("awr_phase_pace").make(context(tmp_path, meta=meta, awr=awr))
    both = both.compute_batch_weights({"index": torch.arange(len(states))})[0].numpy()
    kept = weights > 0
    assert ((both > 0) == kept).all()
    ratio = np.minimum(state_relative_ratio(table[kept].reset_index(drop=True), awr, meta), 20)
    np.testing.assert_allclose(
        both[kept] / both.sum(), weights[kept] * ratio / (weights[kept] * ratio).sum(), rtol=1e-5
    )


def test_value_steps_to_success_is_smooth_and_ranks_the_faster_successes_first():
    from srpo_lerobot.training.weighting import pace_advantages, value_steps_to_success

    # six 10-step and six 20-step successes along one path, and a failure that reaches 0.3 and
    # holds: the value averages their steps left (~15 (1 - x))
    paths = [np.linspace(0, 1, 11)] * 6 + [np.linspace(0, 1, 21)] * 6
    paths.append(np.r_[np.linspace(0, 0.3, 4), np.full(8, 0.3)])
    states = np.concatenate(paths)[:, None]
    states = (states - states.mean()) / states.std()
    episode_index = np.repeat(np.arange(len(paths)), [len(p) for p in paths])
    success = episode_index < 12
    awr = AWRConfig(value_folds=3, value_steps=600)
    steps = value_steps_to_success(states, episode_index, success, awr)
    again = value_steps_to_success(states, episode_index, success, awr)
    np.testing.assert_array_equal(steps, again)  # same seed, same value
    fast = steps[episode_index == 0]
    assert fast[0] == pytest.approx(15, abs=2.5) and fast[-1] == pytest.approx(0, abs=2.5)
    assert (np.diff(fast) < 0).all()  # falls along the path, no jumps back
    advantage = pace_advantages(steps, episode_index, horizon=4)
    # 15 (1 - x) falls 6 steps over a fast success's 4 (A ~ +2), 3 over a slow one's (A ~ -1)
    assert np.median(advantage[episode_index < 6]) == pytest.approx(2, abs=1)
    assert np.median(advantage[(episode_index >= 6) & success]) == pytest.approx(-1, abs=1)
    assert advantage[episode_index == 12][4:8].max() < -3  # holding: every step spent
    with pytest.raises(
        ValueError,
        match=r"awr_episode_pace needs at least --awr\.value_folds=3 successful episodes",
    ):
        value_steps_to_success(states, episode_index, episode_index < 2, awr)
    with pytest.raises(ValueError, match="value_folds must be >= 2"):
        AWRConfig(value_folds=1)


def test_awr_episode_pace_weighs_each_success_by_the_share_of_expected_steps_it_saves(tmp_path):

    from srpo_lerobot.training.weighting import value_steps_to_success

    # four 10-step and four 20-step successes along one path, then a failure
    paths = [np.linspace(0, 1, 11)] * 4 + [np.linspace(0, 1, 21)] * 4 + [np.full(6, 0.2)]
    states = np.concatenate(paths)[:, None]
    lengths = [len(p) for p in paths]
    ends = np.cumsum(lengths)
    starts = ends - lengths
    episode_index = np.repeat(np.arange(len(paths)), lengths)
    meta = state_meta(tmp_path, lengths, [True] * 8 + [False], state_dim=1)
    write_state_data(tmp_path, states.astype(np.float32))
    awr = AWRConfig(
        value_folds=2, value_steps=400, episode_pace_beta=0.2, episode_pace_min_episodes=0
    )
    weighting = get_weighting("awr_episode_pace")
    assert weighting.successes_only and not weighting.reads_progress  # no progress file here
    weights = weighting.make(context(tmp_path, meta=meta, awr=awr))
    weights = weights.compute_batch_weights({"index": torch.arange(len(states))})[0].numpy()
    standard = (states - states.mean()) / states.std()
    value = value_steps_to_success(standard, episode_index, episode_index < 8, awr)
    for e, (s, n) in enumerate(zip(starts, lengths, strict=True)):
        np.testing.assert_allclose(weights[s : s + n], weights[s])  # one weight per episode
        if e < 8:
            expected = value[s]
            assert weights[s] == pytest.approx(
                np.exp((expected - (n - 1)) / expected / 0.2), rel=1e-4
            )
    assert (
        weights[episode_index < 4].min()
        > 3 * weights[(episode_index >= 4) & (episode_index < 8)].max()
    )
    assert (weights[episode_index == 8] == 0).all()  # a failure is not a way to succeed


def test_awr_episode_pace_raises_its_temperature_until_enough_successes_count():

    from srpo_lerobot.training.weighting import effective_sample_size, episode_pace_temperature

    # 40 successes whose advantages spread widely (a value fitted on few of them): at 0.2 a
    # handful carry the weight; the floor raises the temperature until 30 count, no further
    advantage = np.random.default_rng(0).normal(0.0, 0.5, 40)
    count = lambda beta: effective_sample_size(np.exp(advantage / beta))  # noqa: E731
    assert count(0.2) < 15
    beta = episode_pace_temperature(advantage, AWRConfig(max_weight=1e9))
    assert beta > 0.2 and count(beta) == pytest.approx(30, abs=0.01)
    assert episode_pace_temperature(advantage, AWRConfig(episode_pace_min_episodes=0)) == 0.2
    # many successes that already spread their weight: the temperature stays
    assert episode_pace_temperature(advantage / 100, AWRConfig()) == 0.2
    # fewer successes than the floor: every one counts (the weights all but equal)
    few = episode_pace_temperature(advantage[:10], AWRConfig(max_weight=1e9))
    assert count(few) > 39.9 and effective_sample_size(np.exp(advantage[:10] / few)) > 9.99


def test_awr_phase_value_raises_a_grasp_that_holds_and_cuts_one_that_closes_on_nothing(tmp_path):

    from srpo_lerobot.training.weighting import outcome_advantages, success_value

    # six successes and six misses along one path: the gripper (2nd dim) closes at 0.5, on the
    # object (reads 0.2) or on nothing (1.0); the value learns which grasp keeps success ahead
    x = np.linspace(0, 1, 11)
    holding = np.c_[x, np.where(x < 0.5, 0.0, 0.2)]
    missed = np.c_[x, np.where(x < 0.5, 0.0, 1.0)]
    states = np.concatenate([holding] * 6 + [missed] * 6)
    episode_index = np.repeat(np.arange(12), 11)
    success = episode_index < 6
    standard = (states - states.mean(0)) / states.std(0)
    awr = AWRConfig(value_folds=3, value_steps=300, value_horizon=2, phase_bins=1)
    value = success_value(standard, episode_index, success, awr)
    assert value[success & (states[:, 1] > 0.1)].min() > 0.8  # holding: success ahead
    assert value[~success & (states[:, 1] > 0.5)].max() < 0.2  # closed on nothing: none
    assert value[states[:, 1] == 0].mean() == pytest.approx(0.5, abs=0.15)  # half succeed
    advantage = outcome_advantages(value, episode_index, success, horizon=2)
    grasp = np.arange(12) * 11 + 4  # two steps before the gripper closes
    assert advantage[grasp[:6]].min() > 0.2 and advantage[grasp[6:]].max() < -0.2
    np.testing.assert_allclose(advantage[10], 1 - value[10])  # past the end: the outcome
    # the weighting: a miss weighs 0 from where it goes off the successes' path
    meta = state_meta(tmp_path, [11] * 12, [True] * 6 + [False] * 6, state_dim=2)
    write_state_data(tmp_path, states.astype(np.float32))
    weighting = get_weighting("awr_phase_value")
    assert not weighting.reads_progress  # no progress file in tmp_path
    weights = weighting.make(context(tmp_path, meta=meta, awr=awr))
    weights = weights.compute_batch_weights({"index": torch.arange(len(states))})[0].numpy()
    assert (weights[~success & (states[:, 1] > 0.5)] == 0).all()
    assert weights[grasp[:6]].min() > weights[grasp[6:]].max()


def test_layout_balance_counts_repeated_tries_from_one_start_scene_once(tmp_path):
    """Episodes 0-2 start from one scene (2 within the tolerance of 1, which chains), 3 and 4
    from another (4 failed), 5 from a scene 2 mm away from 3: filtered_bc's tries of the first
    scene weigh a third each, the lone successes 1, the failure 0; bc splits 3 and 4 in halves."""
    from srpo_lerobot.training.weighting import LayoutBalanceConfig, start_scenes
    from srpo_lerobot.training.weights_file import frame_weights

    lengths = (4, 5, 3, 6, 4, 5)
    first = [[0.0, 0.0], [0.0, 0.0], [0.0005, 0.0], [1.0, 0.5], [1.0, 0.5], [1.002, 0.5]]
    rng = np.random.default_rng(0)
    states = np.concatenate(
        [np.r_[[f], rng.normal(size=(n - 1, 2))] for f, n in zip(first, lengths, strict=True)]
    ).astype(np.float32)
    write_state_data(tmp_path, states)
    meta = state_meta(tmp_path, lengths, [1, 1, 1, 1, 0, 1], state_dim=2)
    assert start_scenes(meta, 1e-3) == {0: 0, 1: 0, 2: 0, 3: 1, 4: 1, 5: 2}
    assert start_scenes(meta, 0.0) == {0: 0, 1: 0, 2: 1, 3: 2, 4: 2, 5: 3}  # only identical
    ctx = context(tmp_path, meta=meta)
    balance = LayoutBalanceConfig(enable=True)
    episode = np.repeat(np.arange(len(lengths)), lengths)

    def per_episode(name):
        weights = frame_weights(name, ctx, layout_balance=balance)["weight"].to_numpy()
        return [float(np.unique(weights[episode == e]).item()) for e in range(len(lengths))]

    np.testing.assert_allclose(per_episode("filtered_bc"), [1 / 3, 1 / 3, 1 / 3, 1, 0, 1])
    np.testing.assert_allclose(per_episode("bc"), [1 / 3, 1 / 3, 1 / 3, 1 / 2, 1 / 2, 1])
    unbalanced = frame_weights("filtered_bc", ctx)["weight"].to_numpy()
    np.testing.assert_array_equal(unbalanced, np.repeat([1, 1, 1, 1, 0, 1], lengths))
    with pytest.raises(ValueError, match="tolerance must be >= 0"):
        LayoutBalanceConfig(enable=True, tolerance=-1.0)


def test_layout_balance_refuses_a_weighting_computed_per_batch(tmp_path):
    from srpo_lerobot.training.weighting import LayoutBalanceConfig
    from srpo_lerobot.training.weights_file import frame_weights

    progress_table(np.linspace(-1, 1, sum(LENGTHS))).to_parquet(tmp_path / "srpo_progress.parquet")
    with pytest.raises(ValueError, match="fixed weight per frame"):
        frame_weights("rabc", context(tmp_path), layout_balance=LayoutBalanceConfig(enable=True))
