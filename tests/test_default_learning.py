"""The learners' defaults on a two-agent task written for the tests (``couriers.py``): nothing
but the hierarchy and the number of agents is given, and the greedy team is scored against
the task's exact optimum (value iteration over the joint state)."""

from __future__ import annotations

import numpy as np
import pytest

from couriers import couriers_hierarchy, greedy_steps, optimal_steps, train
from deepmaxq.learners.multi import maxq_team

STEPS = 100_000
SEEDS = range(5)


def test_the_exact_optimum_is_what_value_iteration_says():
    assert optimal_steps() == pytest.approx(8.0)


# Selfish couriers see each other's cell and learn the division of labour within 10 % of the
# optimum from every start. Coop keys Root by the other's subtask as well; with the paper's
# tables (joint_init="init") each context's values start optimistic and apart, 12-25 % above
# at this budget; with the default marginal start within 10 % (docs/results.md).
@pytest.mark.parametrize("kind", ["selfish", "coop"])
def test_default_team_learns_the_couriers_task_near_its_optimum(kind):
    best = optimal_steps()
    for seed in SEEDS:
        team = maxq_team(couriers_hierarchy(), 2, kind=kind, rng=np.random.default_rng(seed))
        train(team, STEPS, seed)
        steps, finished = greedy_steps(team)
        assert finished == 1.0, (kind, seed, finished)
        assert steps <= 1.1 * best, (kind, seed, steps, best)


def test_a_config_left_at_its_defaults_is_maxq_team_with_no_arguments():
    """The defaults this file measures are those a user's config gets: every learner key the
    config schema shares with ``maxq_team`` defaults alike, the exploration schedule included."""
    import inspect

    from deepmaxq.experiments.config import CoopConfig, EpsilonConfig
    from deepmaxq.learners.maxq import EpsilonSchedule

    params = inspect.signature(maxq_team).parameters
    shared = [k for k in CoopConfig.model_fields if k in params and k != "epsilon"]
    assert len(shared) >= 10, shared
    for key in shared:
        assert CoopConfig.model_fields[key].default == params[key].default, key
    assert EpsilonSchedule(**EpsilonConfig().model_dump()) == EpsilonSchedule()
