"""Progress, increments, advantages, clusters and benchmark metrics: the pure-numpy core."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from srpo_lerobot.rewards.srpo.advantages import (
    AdvantageConfig,
    BinnedDeltaMoments,
    DeltaMoments,
    progress_delta,
    standardise,
    time_bins,
)
from srpo_lerobot.rewards.srpo.clusters import ClusterConfig, fit_success_clusters
from srpo_lerobot.rewards.srpo.metrics import (
    average_metrics,
    jensen_shannon,
    monotonicity,
    rbf_mmd2,
    stage_retrieval_spearman,
    standardised_mean_difference,
    task_metrics,
    temporal_correlation,
)
from srpo_lerobot.rewards.srpo.progress import (
    FailureScale,
    causal_prefix_embeddings,
    distances,
    failure_progress,
    failure_progress_episode_max,
    success_progress,
)

finite = st.floats(-100, 100, allow_nan=False, width=32)


@settings(max_examples=40, deadline=None)
@given(arrays(np.float64, st.tuples(st.integers(1, 30), st.integers(1, 6)), elements=finite))
def test_running_mean_equals_mean_of_each_prefix(features):
    prefix = causal_prefix_embeddings(features, "mean")
    expected = np.stack([features[: t + 1].mean(axis=0) for t in range(len(features))])
    np.testing.assert_allclose(prefix, expected, atol=1e-9)
    np.testing.assert_array_equal(causal_prefix_embeddings(features, "last"), features)


@settings(max_examples=40, deadline=None)
@given(arrays(np.float64, st.tuples(st.integers(2, 40), st.integers(1, 6)), elements=finite))
def test_extremes_make_a_success_progress_never_fall(features):
    """Running max and min approach the full video's monotonically: progress never decreases."""
    prefix = causal_prefix_embeddings(features, "extremes")
    np.testing.assert_array_equal(prefix[-1], np.r_[features.max(axis=0), features.min(axis=0)])
    progress = success_progress(distances(prefix, prefix[-1:]))
    assert progress[-1] == 1.0 and (np.diff(progress) >= -1e-12).all()


def test_mean_extremes_keep_rising_through_a_pause():
    """A pause (the grasp) leaves the extremes level; the mean beside them still moves."""
    features = np.array([[0.0], [1.0], [2.0], [2.0], [2.0], [3.0]])
    prefix = causal_prefix_embeddings(features, "mean_extremes")
    np.testing.assert_allclose(
        prefix,
        np.c_[
            causal_prefix_embeddings(features, "mean"),
            causal_prefix_embeddings(features, "extremes"),
        ],
    )
    extremes = causal_prefix_embeddings(features, "extremes")
    assert (np.diff(success_progress(distances(extremes, extremes[-1:]))) == 0).sum() == 2
    assert (np.diff(success_progress(distances(prefix, prefix[-1:]))) > 0).all()


def test_prefix_embeddings_reject_bad_input():
    with pytest.raises(ValueError, match="non-empty"):
        causal_prefix_embeddings(np.zeros((0, 3)))
    with pytest.raises(ValueError, match="aggregation"):
        causal_prefix_embeddings(np.zeros((2, 3)), "median")


def test_distance_is_to_the_nearest_reference():
    points = np.array([[0.0, 0.0], [10.0, 0.0]])
    refs = np.array([[1.0, 0.0], [10.0, 3.0]])
    np.testing.assert_allclose(distances(points, refs, "l2"), [1.0, 3.0])
    np.testing.assert_allclose(distances(points, refs, "l1"), [0.5, 1.5])


@settings(max_examples=40, deadline=None)
@given(arrays(np.float64, st.integers(2, 40), elements=st.floats(0, 1e3)))
def test_success_progress_spans_zero_to_one(d):
    p = success_progress(d)
    assert p.min() >= 0 and p.max() <= 1
    if np.ptp(d) > 0:
        assert p[np.argmax(d)] == 0 and p[np.argmin(d)] == 1


def test_success_on_a_steady_path_rises_strictly_and_ends_at_one():
    """A trajectory moving steadily through latent space gives a strictly rising curve to 1."""
    t = np.linspace(0, 1, 50)[:, None]
    features = np.hstack([t, np.sin(3 * t)])
    prefix = causal_prefix_embeddings(features)
    p = success_progress(distances(prefix, prefix[-1:]))
    assert p[0] == 0 and p[-1] == 1
    assert np.all(np.diff(p) > 0)


@settings(max_examples=40, deadline=None)
@given(
    arrays(np.float64, st.integers(1, 30), elements=st.floats(0, 100)),
    st.floats(0.05, 1.0),
)
def test_failure_progress_is_bounded_and_decreases_with_distance(d, alpha):
    scale = FailureScale.fit(d)
    grid = np.linspace(0, 2 * d.max() + 1, 20)
    p = failure_progress(grid, scale, alpha)
    assert np.all(p >= 0) and np.all(p <= alpha)
    assert np.all(np.diff(p) <= 0)
    np.testing.assert_allclose(failure_progress(np.array([scale.mean]), scale, alpha), alpha / 2)


def test_failure_scale_with_one_failure_uses_its_distance():
    scale = FailureScale.fit(np.array([4.0]))
    assert scale.std == 4.0
    assert failure_progress(np.array([0.0]), scale, 0.8)[0] == pytest.approx(0.8 / (1 + np.exp(-1)))


def test_one_step_delta_sums_to_total_change_and_chunks_clamp_at_the_end():
    r = np.array([0.0, 0.2, 0.1, 0.5, 1.0])
    d = progress_delta(r)
    assert d[0] == 0 and d.sum() == pytest.approx(r[-1] - r[0])
    np.testing.assert_allclose(progress_delta(r, horizon=2), [0.1, 0.3, 0.9, 0.5, 0.0])
    with pytest.raises(ValueError, match="horizon"):
        progress_delta(r, -1)


@settings(max_examples=40, deadline=None)
@given(st.lists(arrays(np.float64, st.integers(0, 20), elements=finite), min_size=1, max_size=6))
def test_streaming_moments_match_numpy_and_advantages_are_standard(chunks):
    moments = DeltaMoments()
    for c in chunks:
        moments.update(c)
    allv = np.concatenate(chunks)
    if len(allv) == 0:
        assert moments.count == 0
        return
    assert moments.mean == pytest.approx(allv.mean(), abs=1e-6)
    assert moments.std == pytest.approx(allv.std(), abs=1e-6)
    a = standardise(allv, moments)
    if allv.std() > 1e-3:
        assert a.mean() == pytest.approx(0, abs=1e-6) and a.std() == pytest.approx(1, abs=1e-6)


def _blobs(rng, centres, n, spread):
    return np.concatenate([rng.normal(c, spread, size=(n, len(c))) for c in centres])


def test_dbscan_finds_two_strategies_and_reports_them():
    rng = np.random.default_rng(0)
    x = _blobs(rng, [np.zeros(16), np.full(16, 5.0)], 12, 0.3)
    clusters = fit_success_clusters(x, "l2")
    assert clusters.n_clusters == 2
    found = sorted(clusters.centres[:, 0])
    assert found[0] == pytest.approx(0, abs=0.3) and found[1] == pytest.approx(5, abs=0.3)
    summary = clusters.summary()
    assert sum(summary["cluster_sizes"]) + summary["n_noise"] == 24 and summary["eps"] > 0


def test_eps_follows_the_data_scale():
    """eps comes from the data: rescaling the latents rescales eps and keeps the clustering."""
    rng = np.random.default_rng(1)
    x = _blobs(rng, [np.zeros(8), np.full(8, 3.0)], 10, 0.2)
    a, b = fit_success_clusters(x), fit_success_clusters(x * 1000.0)
    assert b.eps == pytest.approx(a.eps * 1000.0)
    np.testing.assert_array_equal(a.labels, b.labels)


def test_one_success_ablations_and_bad_method():
    one = fit_success_clusters(np.ones((1, 4)))
    assert one.n_clusters == 1 and one.centres.shape == (1, 4)
    x = np.random.default_rng(2).normal(size=(5, 4))
    assert fit_success_clusters(x, cfg=ClusterConfig(method="nearest_success")).centres.shape == (
        5,
        4,
    )
    np.testing.assert_allclose(
        fit_success_clusters(x, cfg=ClusterConfig(method="mean")).centres[0], x.mean(0)
    )
    with pytest.raises(ValueError, match="cluster method"):
        fit_success_clusters(x, cfg=ClusterConfig(method="kmeans"))


def test_temporal_metrics():
    rising = np.linspace(0, 1, 10)
    assert temporal_correlation([rising]) == pytest.approx(1.0)
    assert monotonicity([rising]) == 1.0
    assert monotonicity([np.ones(10)]) == 0.0
    assert temporal_correlation([rising[::-1]]) == pytest.approx(-1.0)


def test_separation_metrics():
    same = np.linspace(0, 1, 50)
    assert jensen_shannon(same, same) == pytest.approx(0.0)
    assert jensen_shannon(np.full(10, 0.99), np.full(10, 0.01)) == pytest.approx(np.log(2))
    assert rbf_mmd2(same, same) == pytest.approx(0.0, abs=1e-12)
    assert rbf_mmd2(np.full(10, 1.0), np.linspace(0, 0.3, 10)) > 0.3
    x, y = np.array([1.0, 2.0, 3.0]), np.array([0.0, 1.0])
    pooled = np.sqrt((2 * 1.0 + 1 * 0.5) / 3)
    assert standardised_mean_difference(x, y) == pytest.approx((2.0 - 0.5) / pooled)
    # Successes all end at 1: with a single failure nothing estimates the spread (was ~1e6).
    assert np.isnan(standardised_mean_difference(np.ones(5), np.array([0.3])))
    assert standardised_mean_difference(np.ones(5), np.array([0.3, 0.5])) > 0


def test_task_metrics_and_average_skip_missing_values():
    s = [np.linspace(0, 1, 8), np.linspace(0, 1, 6)]
    f = [np.linspace(0, 0.3, 7), np.linspace(0, 0.5, 5)]
    m = task_metrics(s, f, success_truths=s, failure_truths=[np.zeros(7), np.zeros(5)])
    assert m["SC"] == pytest.approx(1) and m["Mono"] == 1 and m["SMD"] > 0
    assert np.isnan(m["GT_spearman_failure"])  # flat truth: no ranking to compare with
    assert m["GT_mae_failure"] == pytest.approx((0.15 + 0.25) / 2)  # but a distance from it
    assert m["GT_mae_success"] == 0.0
    avg = average_metrics({"a": {"SC": 1.0}, "b": {"SC": float("nan")}, "c": {"SC": 0.5}})
    assert avg["SC"] == 0.75


def test_episode_max_failure_normalisation_follows_appendix_b():
    d = np.array([4.0, 2.0, 1.0, 0.0])
    np.testing.assert_allclose(failure_progress_episode_max(d), [0.0, 0.5, 0.75, 1.0])


def test_time_binned_advantages_compare_steps_at_the_same_point_of_the_task():
    """Two episodes of different lengths, each rising fast early: with one bin the early steps
    get every high advantage; with time bins each half of an episode is judged on its own."""
    fast_start = [np.array([0.5, 0.3, 0.1, 0.1]), np.array([0.4, 0.4, 0.2, 0.0, 0.1, 0.1])]
    one, two = BinnedDeltaMoments(1), BinnedDeltaMoments(2)
    for d in fast_start:
        one.update(d)
        two.update(d)
    flat = np.concatenate(fast_start)
    np.testing.assert_allclose(
        np.concatenate([one.standardise(d) for d in fast_start]), standardise(flat, _moments(flat))
    )
    binned = [two.standardise(d) for d in fast_start]
    late = [time_bins(len(d), 2) == 1 for d in fast_start]
    assert all((one.standardise(d)[h] < 0).all() for d, h in zip(fast_start, late, strict=True))
    late_binned = np.concatenate([a[h] for a, h in zip(binned, late, strict=True)])
    assert late_binned.max() > 0  # late steps that gain more than others do late stand out
    assert late_binned.mean() == pytest.approx(0, abs=1e-9)
    assert late_binned.std() == pytest.approx(1)
    assert time_bins(1, 10).tolist() == [0] and time_bins(11, 10).tolist()[-2:] == [9, 9]
    with pytest.raises(ValueError, match="time_bins"):
        AdvantageConfig(time_bins=0)


def _moments(values):
    moments = DeltaMoments()
    moments.update(values)
    return moments


def test_stage_retrieval_tells_features_that_place_frames_from_ones_that_do_not():
    """Features that are the stage place every frame (successes and a failure that falls back);
    features that do not depend on the stage place none; a task with one success is skipped."""
    rng = np.random.default_rng(0)
    truths = [np.linspace(0, 1, int(n)) for n in rng.integers(40, 60, 6)]
    drop = np.concatenate([np.linspace(0, 0.7, 30), np.linspace(0.7, 0.1, 5), np.full(25, 0.1)])
    placed = [("t", True, g[:, None], g) for g in truths] + [("t", False, drop[:, None], drop)]
    result = stage_retrieval_spearman(placed)
    assert result["success"] > 0.99 and result["failure"] > 0.9
    # features that do not depend on the stage (noise only): retrieved times are unrelated
    noise = [("t", s, rng.normal(size=(len(g), 4)), g) for _, s, _, g in placed]
    blind = stage_retrieval_spearman(noise)
    assert abs(blind["success"]) < 0.3 and abs(blind["failure"]) < 0.5
    alone = stage_retrieval_spearman([("u", True, truths[0][:, None], truths[0])])
    assert np.isnan(alone["success"]) and np.isnan(alone["failure"])
