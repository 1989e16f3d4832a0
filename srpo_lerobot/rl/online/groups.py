"""Which groups of a round enter the update (--filter_groups, --keep_failed_groups).

A group above the success band (e.g. all successes) carries no signal and is skipped. A group
below it (no success, or fewer than --min_group_success) has zero advantages under binary rewards,
but under SRPO its failures are graded against the success clusters of the whole batch (or fixed
references), so their advantages differ: the paper's extra signal, kept with `auto`.
"""

from __future__ import annotations

import numpy as np

# auto: keep a below-band group when its task's failures got graded rewards this round;
# always: keep every below-band group; never: the band alone (the one-group benchmark's rule).
KEEP_FAILED_GROUPS = ("auto", "always", "never")


def check_keep_failed_groups(mode: str) -> None:
    if mode not in KEEP_FAILED_GROUPS:
        raise ValueError(f"--keep_failed_groups={mode!r} is not one of {KEEP_FAILED_GROUPS}")


def groups_to_update(
    success: np.ndarray,
    group_ids: np.ndarray,
    graded: np.ndarray,
    keep_failed_groups: str = "auto",
    low: float = 0.1,
    high: float = 0.9,
) -> np.ndarray:
    """Mask (N,) of the rollouts whose group enters the update.

    `graded` (N,): whether each rollout's reward was graded (its task's failures scored against
    success references, not 0/1). In the band [low, high]: kept; above: skipped; below: kept
    with `always`, with `auto` when the group's rewards are graded, never with `never`.
    """
    check_keep_failed_groups(keep_failed_groups)
    if not 0 <= low <= high <= 1:
        raise ValueError(f"need 0 <= low <= high <= 1 for the success band, got [{low}, {high}]")
    success = np.asarray(success, dtype=np.float64)
    group_ids = np.asarray(group_ids)
    graded = np.asarray(graded, dtype=bool)
    if not len(success) == len(group_ids) == len(graded):
        raise ValueError(
            f"one flag per rollout: {len(success)} successes, {len(group_ids)} groups, "
            f"{len(graded)} graded flags"
        )
    keep = np.zeros(len(success), dtype=bool)
    for group in np.unique(group_ids):
        members = group_ids == group
        rate = success[members].mean()
        if rate > high:
            continue
        if rate >= low:
            keep[members] = True
        elif keep_failed_groups == "always":
            keep[members] = True
        elif keep_failed_groups == "auto":
            keep[members] = bool(graded[members].all())
    return keep
