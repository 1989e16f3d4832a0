"""Reference-aligned progress: every episode on one [0, 1] scale set by its task's successes.

The paper's construction measures a success against its own full video and a failure against the
success-cluster centres, so the two scales disagree (on alike start scenes a failure's training
reward starts at ~0.75, a success's at 0). Here every episode, success or failure, is placed along
a bounded set of the task's successful episodes (the references):

- References: at most `K` successes per task, the medoids of a k-medoids partition of their video
  embeddings (deterministic: farthest-first start from the overall medoid, then Voronoi updates).
  A success is never aligned to itself (leave-one-out).
- Per step t and reference r (frames s = 0..L_r - 1, normalised time tau_r(s) = s / (L_r - 1)), a
  forward filter (an HMM over the reference's frames) infers where along r the episode is:
      emission   e_t(s) = exp(-(|x_t - y_{r,s}|^2 - min_s' |x_t - y_{r,s'}|^2) / (2 h^2))
      transition s -> s + k with P(k) ~ exp(-(k - 1)^2 / 2), k in -3..5 (the reference's own pace,
                 +-1 frame), mixed with a uniform jump of probability `jump` anywhere along r
                 (a dropped object sends the episode back to an earlier stage)
      start      alpha_0(s) ~ e_0(s) * exp(-s / (0.05 L_r))  (episodes begin at the task's start)
      alpha_t    ~ e_t * (transition applied to alpha_{t-1}),  p_{t,r} = sum_s alpha_t(s) tau_r(s)
  and progress_t = mean over the references of p_{t,r}. Causal (R_t uses frames 0..t only).
- x_t are per-frame features, optionally with their running mean appended (`context_weight` w:
  x_t = [f_t, w * mean(f_0..f_t)]). Per-frame features follow a dropped object; the running
  mean steadies successes but cannot go back.
- h: median, over the references' frames, of the distance to the nearest frame of another
  reference (how far two successes at the same state typically are).

Cost per episode O(T * K * L) distances plus O(T * K * L) filter updates (one sparse
matrix-vector product per step); memory: the K references' features of one task.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import sparse

from srpo_lerobot.rewards.srpo.progress import running_mean

# Reference pace: a step moves k frames along the reference with P(k) ~ exp(-(k - SPEED)^2 / (2 SPREAD^2)).
SPEED, SPREAD, STEPS = 1.0, 1.0, np.arange(-3, 6)
# The start prior's decay (fraction of the reference's length).
START_SCALE = 0.05


@dataclass
class AlignedReferences:
    """One task's references: their step embeddings, episode indices and the emission bandwidth."""

    embeddings: list[np.ndarray]
    episode_indices: list[int]
    bandwidth: float

    def summary(self) -> dict:
        return {
            "episode_indices": [int(i) for i in self.episode_indices],
            "lengths": [len(e) for e in self.embeddings],
            "bandwidth": self.bandwidth,
        }


def step_embeddings(features: np.ndarray, context_weight: float = 0.0) -> np.ndarray:
    """Per-step features (T, D), with their running mean appended when `context_weight` > 0."""
    features = np.asarray(features, dtype=np.float64)
    if features.ndim != 2 or len(features) == 0:
        raise ValueError(f"features must be a non-empty (T, D) array, got shape {features.shape}")
    if context_weight <= 0:
        return features
    return np.concatenate([features, context_weight * running_mean(features)], axis=1)


def select_references(videos: np.ndarray, k: int, iterations: int = 20) -> list[int]:
    """Indices of at most `k` medoids of `videos` (n, D) (deterministic k-medoids)."""
    videos = np.asarray(videos, dtype=np.float64)
    n = len(videos)
    if k < 1:
        raise ValueError(f"need at least one reference, got k={k}")
    if n <= k:
        return list(range(n))
    diff = videos[:, None, :] - videos[None, :, :]
    dist = np.sqrt(np.einsum("ijd,ijd->ij", diff, diff))
    medoids = [int(dist.sum(axis=1).argmin())]
    nearest = dist[medoids[0]].copy()
    while len(medoids) < k:  # farthest-first start
        j = int(nearest.argmax())
        medoids.append(j)
        nearest = np.minimum(nearest, dist[j])
    for _ in range(iterations):  # Voronoi iteration: each medoid moves to its cluster's medoid
        labels = dist[:, medoids].argmin(axis=1)
        updated = []
        for c, m in enumerate(medoids):
            members = np.flatnonzero(labels == c)
            updated.append(
                int(members[dist[np.ix_(members, members)].sum(axis=1).argmin()])
                if len(members)
                else m
            )
        if updated == medoids:
            break
        medoids = updated
    return sorted(set(medoids))


def squared_distances(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """|a_i - b_j|^2 for rows of a (T, D) and b (N, D)."""
    return np.maximum(
        np.einsum("td,td->t", a, a)[:, None] + np.einsum("nd,nd->n", b, b)[None, :] - 2 * a @ b.T,
        0.0,
    )


def reference_bandwidth(references: list[np.ndarray]) -> float:
    """Median distance from a reference frame to the nearest frame of another reference (one
    reference: to its nearest non-adjacent own frame); floored so that identical references work."""
    scale = max(float(np.abs(np.concatenate(references)).max()), 1.0)
    floor = 1e-6 * scale
    if len(references) == 1:
        ref = references[0]
        if len(ref) < 3:
            return floor
        d2 = squared_distances(ref, ref)
        band = np.abs(np.arange(len(ref))[:, None] - np.arange(len(ref))[None, :]) <= 1
        d2[band] = np.inf
        return max(float(np.median(np.sqrt(d2.min(axis=1)))), floor)
    nearest = []
    for i, ref in enumerate(references):
        others = np.concatenate([r for j, r in enumerate(references) if j != i])
        nearest.append(np.sqrt(squared_distances(ref, others).min(axis=1)))
    return max(float(np.median(np.concatenate(nearest))), floor)


def fit_references(
    embeddings: list[np.ndarray], videos: np.ndarray, episode_indices: list[int], k: int
) -> AlignedReferences:
    """Choose at most `k` references among a task's successes and their bandwidth."""
    chosen = select_references(videos, k)
    refs = [np.asarray(embeddings[i], dtype=np.float64) for i in chosen]
    return AlignedReferences(
        refs, [int(episode_indices[i]) for i in chosen], reference_bandwidth(refs)
    )


def aligned_progress(
    query: np.ndarray, references: list[np.ndarray], bandwidth: float, jump: float = 0.01
) -> np.ndarray:
    """Progress (T,) of an episode's step embeddings `query` along `references` (each (L_r, D)):
    the mean over references of the forward filter's expected normalised reference time."""
    if not references:
        raise ValueError("aligned_progress needs at least one reference")
    if not 0 <= jump < 1:
        raise ValueError(f"jump must be in [0, 1), got {jump}")
    query = np.asarray(query, dtype=np.float64)
    lengths = np.array([len(r) for r in references])
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    ref_of = np.repeat(np.arange(len(references)), lengths)
    position = np.arange(lengths.sum()) - starts[ref_of]
    tau = position / np.maximum(lengths[ref_of] - 1, 1)
    d2 = squared_distances(query, np.concatenate(references))
    nearest = np.minimum.reduceat(d2, starts, axis=1)[:, ref_of]
    emission = np.exp(-(d2 - nearest) / (2 * bandwidth * bandwidth))
    kernel = np.exp(-((STEPS - SPEED) ** 2) / (2 * SPREAD * SPREAD))
    kernel /= kernel.sum()
    # the transition as one sparse matrix: a move by k frames lands at position + k, clamped at
    # the reference's first and last frame (one matrix-vector product per step)
    size = len(position)
    targets = [np.clip(position + k, 0, lengths[ref_of] - 1) + starts[ref_of] for k in STEPS]
    transition = sparse.csr_matrix(
        (np.repeat(kernel, size), (np.concatenate(targets), np.tile(np.arange(size), len(STEPS)))),
        shape=(size, size),
    )
    uniform = 1.0 / lengths[ref_of]

    def normalise(a: np.ndarray, fallback: np.ndarray) -> np.ndarray:
        total = np.add.reduceat(a, starts)[ref_of]
        lost = total <= 0  # no mass left on a reference (jump=0 and no plausible frame): restart
        a = np.where(lost, fallback, a)
        return a / np.where(lost, np.add.reduceat(fallback, starts)[ref_of], total)

    out = np.empty((len(query), len(references)))
    alpha = normalise(
        emission[0] * np.exp(-position / np.maximum(START_SCALE * lengths[ref_of], 1)), emission[0]
    )
    out[0] = np.add.reduceat(alpha * tau, starts)
    for t in range(1, len(query)):
        moved = transition @ alpha
        alpha = normalise(((1 - jump) * moved + jump * uniform) * emission[t], emission[t])
        out[t] = np.add.reduceat(alpha * tau, starts)
    return out.mean(axis=1)
