"""Reference-aligned progress on synthetic per-frame features: one scale for successes and failures."""

import numpy as np
import pytest

from srpo_lerobot.rewards.srpo.alignment import (
    aligned_progress,
    fit_references,
    reference_bandwidth,
    select_references,
    step_embeddings,
)
from srpo_lerobot.rewards.srpo.metrics import start_gap
from srpo_lerobot.rewards.srpo.progress_methods import (
    PROGRESS_METHODS,
    AlignedProgress,
    ProgressConfig,
)


def _route(fraction: np.ndarray, rng: np.random.Generator, noise: float = 0.01) -> np.ndarray:
    """A 2-D state travelling along a bent route; `fraction` in [0, 1] is how far along it is."""
    xy = np.stack([fraction, np.sin(np.pi * fraction) * 0.3], axis=1)
    return xy + rng.normal(0, noise, size=xy.shape)


def _successes(rng, n=6):
    return [_route(np.linspace(0, 1, int(rng.integers(40, 60))), rng) for _ in range(n)]


def _fitted(successes):
    videos = np.stack([s.mean(axis=0) for s in successes])
    return fit_references(successes, videos, list(range(len(successes))), k=16)


def test_failure_that_stops_halfway_reaches_half():
    rng = np.random.default_rng(0)
    refs = _fitted(_successes(rng))
    stall = _route(np.minimum(np.linspace(0, 1, 80), 0.5), rng)  # halfway, then stands still
    p = aligned_progress(stall, refs.embeddings, refs.bandwidth)
    assert p[-1] == pytest.approx(0.5, abs=0.08)
    assert p[-30:].max() < 0.62  # standing still is not progress


def test_success_rises_from_zero_to_one_and_failure_can_fall_back():
    rng = np.random.default_rng(1)
    refs = _fitted(_successes(rng))
    success = _route(np.linspace(0, 1, 50), rng)
    p = aligned_progress(success, refs.embeddings, refs.bandwidth)
    assert p[0] < 0.1 and p[-1] > 0.9
    assert np.corrcoef(np.arange(len(p)), p)[0, 1] > 0.98
    # an object dropped at 70 %: the state goes back to 20 % of the route, and so does progress
    fraction = np.concatenate([np.linspace(0, 0.7, 40), np.full(40, 0.2)])
    drop = aligned_progress(_route(fraction, rng), refs.embeddings, refs.bandwidth)
    assert drop[39] == pytest.approx(0.7, abs=0.1) and drop[-1] == pytest.approx(0.2, abs=0.1)


def test_alike_starts_start_alike():
    rng = np.random.default_rng(2)
    successes = _successes(rng, 8)
    refs = _fitted(successes[:5])
    held_out = [aligned_progress(s, refs.embeddings, refs.bandwidth) for s in successes[5:]]
    failures = [
        aligned_progress(
            _route(np.minimum(np.linspace(0, 1, 60), c), rng), refs.embeddings, refs.bandwidth
        )
        for c in (0.2, 0.4, 0.6)
    ]
    assert start_gap(held_out, failures) < 0.05


def test_a_success_is_not_aligned_to_itself():
    rng = np.random.default_rng(3)
    successes = _successes(rng, 4)
    records = [
        {"episode_index": 10 + i, "task": "t", "success": True, "video": s.mean(axis=0)}
        for i, s in enumerate(successes)
    ]
    steps = {r["episode_index"]: s for r, s in zip(records, successes, strict=True)}
    method = PROGRESS_METHODS["aligned"](ProgressConfig(method="aligned"))
    assert isinstance(method, AlignedProgress)
    method.fit(records, lambda r: steps[r["episode_index"]], own_references=True)
    assert method.references.episode_indices == [10, 11, 12, 13]
    own = records[1]
    scored = method.score(own, lambda r: steps[r["episode_index"]], None, None)
    others = [successes[i] for i in (0, 2, 3)]
    expected = aligned_progress(successes[1], others, method.references.bandwidth)
    np.testing.assert_allclose(scored, expected)
    with_itself = aligned_progress(successes[1], successes, method.references.bandwidth)
    assert not np.allclose(scored, with_itself)
    # references from another dataset: nothing is left out
    method.fit(records, lambda r: steps[r["episode_index"]], own_references=False)
    np.testing.assert_allclose(
        method.score(own, lambda r: steps[r["episode_index"]], None, None), with_itself
    )


def test_reference_selection_is_bounded_and_deterministic():
    rng = np.random.default_rng(4)
    videos = np.concatenate([rng.normal(0, 0.1, (20, 3)), rng.normal(5, 0.1, (20, 3))])
    chosen = select_references(videos, 2)
    assert chosen == select_references(videos, 2) and len(chosen) == 2
    assert {int(i >= 20) for i in chosen} == {0, 1}  # one medoid per strategy
    assert select_references(videos[:3], 16) == [0, 1, 2]
    with pytest.raises(ValueError):
        select_references(videos, 0)


def test_bandwidth_and_context_are_defined_for_degenerate_inputs():
    same = [np.zeros((5, 2)), np.zeros((5, 2))]
    assert reference_bandwidth(same) > 0
    assert reference_bandwidth([np.arange(10.0)[:, None]]) == pytest.approx(2.0)
    p = aligned_progress(np.zeros((4, 2)), same, reference_bandwidth(same))
    assert np.isfinite(p).all() and (0 <= p).all() and (p <= 1).all()
    x = np.arange(6.0).reshape(3, 2)
    np.testing.assert_array_equal(step_embeddings(x), x)
    np.testing.assert_allclose(
        step_embeddings(x, 0.5)[:, 2:], 0.5 * np.array([[0, 1], [1, 2], [2, 3]])
    )
