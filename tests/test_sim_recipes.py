"""Every dataset recipe in datasets/ is one the sim's recording planner accepts: known tasks, a
valid mix each task can draw from, and planned modes that follow the mix (checked without
srpo-record, so the sim side of the recipe format is pinned on its own)."""

from pathlib import Path

import pytest
import yaml
from scipy.stats import binomtest

from sim_xarm7.modes import SUCCESS_MODES
from sim_xarm7.recording import plan_episode, resolve_tasks, task_mode_weights, validate_mix

RECIPES = sorted((Path(__file__).parents[1] / "datasets").glob("*.yaml"))


@pytest.mark.parametrize("recipe", RECIPES, ids=lambda p: p.name)
def test_recipe_mix_plans_episodes_that_follow_it(recipe):
    config = yaml.safe_load(recipe.read_text())
    tasks, mix = resolve_tasks(config["task"]), validate_mix(config["mix"])
    n = config["num_episodes"]
    plans = [plan_episode(i, tasks, mix, config["seed"]) for i in range(n)]
    assert [p.task for p in plans] == [tasks[i % len(tasks)] for i in range(n)]
    for task in tasks:
        weights = task_mode_weights(task, mix)
        drawn = [p.mode for p in plans if p.task == task]
        for mode, weight in weights.items():  # each episode draws its mode: a binomial count
            assert binomtest(drawn.count(mode), len(drawn), weight).pvalue > 1e-4, (task, mode)
    success = sum(w for m, w in mix.items() if m in SUCCESS_MODES)
    assert 0 < success < 1  # SRPO needs both successes and failures
