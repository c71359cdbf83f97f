"""Neural MAXQ-Q learns Taxi: a short smoke run improves the greedy return; the default
budget reaches the optimum 7.93 within 0.15 (slow)."""

from __future__ import annotations

import numpy as np
import pytest

from deepmaxq.envs.taxi.hierarchy import taxi_features, taxi_hierarchy
from deepmaxq.learners.maxq import EpsilonSchedule
from deepmaxq.learners.neural_maxq import NeuralConfig, NeuralMaxQ
from taxi_util import STARTS, rollout, taxi_P, train_on_gym

OPTIMUM = 7.93
# The neural default budget for Taxi: with the default NeuralConfig all of 5 seeds were
# exactly optimal (7.93) from 8,000 primitive steps on (scripts/ablate_tabular_neural.py).
EPSILON = (1.0, 0.05, 100)
BUDGET = 10_000


def make(seed: int, **cfg) -> NeuralMaxQ:
    h = taxi_hierarchy()
    return NeuralMaxQ(h, features=taxi_features(h), config=NeuralConfig(**cfg), alpha=1.0, gamma=1.0,
                      epsilon=EpsilonSchedule(*EPSILON), rng=np.random.default_rng(seed), seed=seed)


def greedy_mean(agent, starts=STARTS) -> float:
    was = agent.training
    agent.training = False
    total = sum(rollout(agent, taxi_P(), s)[0] for s in starts)
    agent.training = was
    return total / len(starts)


def test_short_training_improves_greedy_return():
    agent = make(0, hidden=(32,), batch_size=32)  # smaller than the default, for speed
    starts = STARTS[::5]
    before = greedy_mean(agent, starts)  # all values 0: Get picks Pickup first, illegally, forever
    train_on_gym(agent, 2500, seed=0)
    after = greedy_mean(agent, starts)
    assert before <= -1000
    assert after > before + 500, (before, after)


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_default_budget_within_015_of_optimum(seed):
    agent = make(seed)
    train_on_gym(agent, BUDGET, seed=seed)
    assert greedy_mean(agent) >= OPTIMUM - 0.15
