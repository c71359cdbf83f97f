"""Flat Q-learning, the baseline: the update by hand, convergence to V*, Taxi optimality and
table size, MAXQ-Q's head start over it, reproducibility and checkpoints."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from taxi_util import (
    CORRIDOR_STATES,
    STARTS,
    corridor_model,
    make_flat,
    make_maxq,
    non_optimal_starts,
    rollout,
    taxi_P,
    train_on_gym,
    train_on_model,
)

from deepmaxq.exact.solver import value_iteration
from deepmaxq.learners.flat_q import FlatQ
from deepmaxq.learners.maxq import EpsilonSchedule
from state_util import state_diff

GREEDY = EpsilonSchedule(0.0, 0.0, 1)


def test_update_by_hand():
    q = FlatQ([10, 20, 30], alpha=0.5, gamma=0.9, epsilon=GREEDY, init=0.0)
    assert q.act("s") == 10  # all equal: the first action
    q.observe(-1.0, "t", False)
    assert q.Q["s"] == [-0.5, 0.0, 0.0]  # 0.5 * 0 + 0.5 * (-1 + 0.9 * max Q(t) = 0)
    q.Q["t"] = [1.0, 4.0, 2.0]
    assert q.act("s") == 20  # greedy: Q(s,20) = Q(s,30) = 0 > Q(s,10) = -0.5; ties -> the first
    q.observe(2.0, "t", False)
    assert q.Q["s"][1] == pytest.approx(0.5 * 0.0 + 0.5 * (2.0 + 0.9 * 4.0))
    q.act("t")  # greedy in t: action 20 (Q = 4)
    q.observe(3.0, "s", True)  # terminal: no bootstrap
    assert q.Q["t"] == [1.0, 0.5 * 4.0 + 0.5 * 3.0, 2.0]
    q.act("s")
    q.observe(0.0, "t", False, discount=0.5)  # an explicit discount replaces gamma
    assert q.Q["s"][1] == pytest.approx(0.5 * 2.8 + 0.5 * (0.0 + 0.5 * 3.5))
    assert q.num_values() == 6 and q.value("t") == 3.5


def test_mask_restricts_both_greedy_and_random_choices():
    q = FlatQ(list(range(4)), epsilon=EpsilonSchedule(1.0, 1.0, 1), rng=np.random.default_rng(0), init=0.0)
    q.Q[0] = [9.0, 0.0, 1.0, 0.0]
    mask = [0, 1, 1, 0]
    chosen = set()
    for _ in range(200):
        chosen.add(q.act(0, mask=mask))
        q.observe(0.0, 1, True)
    assert chosen == {1, 2}
    q.training = False
    assert q.act(0, mask=mask) == 2  # the best legal action, not the illegal 9.0


def test_deterministic_corridor_converges_to_v_star_exactly():
    P = corridor_model(slip=0.0)
    v_star = value_iteration(P, CORRIDOR_STATES, 3, gamma=0.9)
    rng = np.random.default_rng(0)
    q = FlatQ([0, 1, 2], alpha=1.0, gamma=0.9, epsilon=EpsilonSchedule(1.0, 0.0, 3000), rng=rng, init=0.0)
    train_on_model(q, P, list(range(CORRIDOR_STATES)), 3000, rng, cap=50)
    for s in range(CORRIDOR_STATES):
        assert q.value(s) == pytest.approx(v_star[s], abs=1e-9)


@pytest.fixture(scope="module")
def taxi_flat():
    q = make_flat(0)
    train_on_gym(q, 100_000, 0)
    q.training = False
    return q


def test_taxi_flat_q_reaches_the_optimum(taxi_flat):
    assert non_optimal_starts(taxi_flat) == []


def test_taxi_flat_q_stores_six_values_per_state_seen(taxi_flat):
    # 500 states x 6 actions = 3,000 at most; the 100 states with the passenger delivered
    # (passenger at its destination) are terminal and never get a row.
    assert taxi_flat.num_values() == 6 * len(taxi_flat.Q) == 2400
    assert all(len(row) == 6 for row in taxi_flat.Q.values())


def test_maxq_is_optimal_long_before_flat_q():
    """Dietterich's result: at 15k primitive steps MAXQ-Q's greedy policy is optimal from
    every start state, flat Q's (best settings found) from few (measured: 15-28 of 300)."""
    m, f = make_maxq(4), make_flat(4)
    train_on_gym(m, 15_000, 4)
    train_on_gym(f, 15_000, 4)
    assert non_optimal_starts(m) == []
    assert len(non_optimal_starts(f)) > 150
    assert m.num_values() < f.num_values() / 3


def test_seeded_runs_reproduce_bit_for_bit():
    a, b, c = make_flat(5), make_flat(5), make_flat(6)
    ta, tb, tc = train_on_gym(a, 5000, 5), train_on_gym(b, 5000, 5), train_on_gym(c, 5000, 6)
    assert ta == tb and a.Q == b.Q and state_diff(a.state_dict(), b.state_dict()) is None
    assert ta != tc and a.Q != c.Q


def test_checkpoint_round_trip_weights_only(taxi_flat, tmp_path):
    path = tmp_path / "flat.pt"
    torch.save(taxi_flat.state_dict(), path)
    restored = make_flat(99)
    restored.load_state_dict(torch.load(path, weights_only=True))
    assert restored.Q == taxi_flat.Q and restored.decisions == taxi_flat.decisions
    restored.training = False
    for s in sorted(taxi_flat.Q):
        assert restored.act(s) == taxi_flat.act(s)
    P = taxi_P()
    for s in STARTS:
        ta, tb = [], []
        rollout(taxi_flat, P, s, trace=ta)
        rollout(restored, P, s, trace=tb)
        assert ta == tb


# ============================================================================ regressions: bugs found here


def test_greedy_evaluation_does_not_grow_the_table():
    """Was a bug: ``FlatQ.act`` (also with training=False) and ``FlatQ.value`` inserted a row
    of ``init`` values for an unseen state, so evaluating or querying a learner changed
    ``num_values()`` (the "values stored" we report against MAXQ-Q)."""
    q = make_flat(0)
    train_on_gym(q, 300, 0)
    before = q.num_values()
    unseen = next(s for s in range(500) if s not in q.Q)
    q.training = False
    q.value(unseen)
    q.act(unseen)
    assert q.num_values() == before


@pytest.mark.parametrize("learner", ["maxq", "flat"])
def test_checkpoint_with_numpy_rewards_loads_weights_only(learner, tmp_path):
    """Was a bug: rewards that are numpy scalars (np.float64, what numpy-based simulators and
    many gymnasium wrappers return) were stored as-is, the tables filled with np.float64,
    and ``torch.load(weights_only=True)`` rejected the checkpoint ("Unsupported global:
    GLOBAL numpy._core.multiarray.scalar")."""
    agent = make_maxq(0) if learner == "maxq" else make_flat(0)
    P = taxi_P()
    s = STARTS[0]
    agent.reset()
    for _ in range(50):
        a = agent.act(s)
        _, s1, r, done = P[s][a][0]
        agent.observe(np.float64(r), s1, done)
        s = STARTS[0] if done else s1
        if done:
            agent.reset()
    path = tmp_path / "ckpt.pt"
    torch.save(agent.state_dict(), path)
    state = torch.load(path, weights_only=True)
    fresh = make_maxq(1) if learner == "maxq" else make_flat(1)
    fresh.load_state_dict(state)
    assert state_diff(fresh.state_dict(), agent.state_dict()) is None


@pytest.mark.parametrize("learner", ["maxq", "flat"])
def test_checkpoint_with_numpy_integer_observations_round_trips(learner, tmp_path):
    """BUG: table keys are written as ``repr(key)`` and read back with ``ast.literal_eval``;
    for a numpy-typed observation (``np.int64(3)``, what ``observation_space.sample()``,
    vector envs and numpy-based simulators hand out) the repr is ``'np.int64(3)'``, which
    ``literal_eval`` cannot parse, so ``load_state_dict`` raises ValueError on a checkpoint
    that saved fine. (np.int64(3) == 3 and hashes the same, so learning itself works.)
    Fix: in ``TabularValues.state_dict`` and ``FlatQ.state_dict`` dump keys with numpy
    scalars converted to Python ones (``k.item()`` for ``np.generic``, element-wise inside
    tuples) before ``repr``."""
    agent = make_maxq(0) if learner == "maxq" else make_flat(0)
    P = taxi_P()
    s = STARTS[0]
    agent.reset()
    for _ in range(50):
        a = agent.act(np.int64(s))
        _, s1, r, done = P[s][int(a)][0]
        agent.observe(r, np.int64(s1), done)
        s = STARTS[0] if done else s1
        if done:
            agent.reset()
    path = tmp_path / "ckpt.pt"
    torch.save(agent.state_dict(), path)
    fresh = make_maxq(1) if learner == "maxq" else make_flat(1)
    fresh.load_state_dict(torch.load(path, weights_only=True))
    assert state_diff(fresh.state_dict(), agent.state_dict()) is None
