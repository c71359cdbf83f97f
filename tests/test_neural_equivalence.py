"""The neural mode computes the same equations as the tabular mode.

Setting (issue 5, item 3): one-hot features of each Q node's full abstracted key
(``exact_one_hot``), bias-free linear layers initialised to the tabular init (0), plain SGD
with ``lr = alpha``, loss ``0.5 (y - w)^2``, batch size 1, no target network, no replay
(each transition used once, in order, when the tabular learner would update). Then
``w <- w - alpha (w - y) = (1 - alpha) w + alpha y`` is the tabular update, so both learners,
driven by the same environment seed and the same exploration rng, must choose the same
actions at every step and end with the same C, C~ and V (to 1e-5).

Three domains cover the three code paths: Taxi (parameterised children, abstractions that
differ between the Q nodes of one task), the stochastic corridor (a pseudo-reward: C~ != C),
and two trash robots with a joint level (the Q-node key carries the other robot's subtask).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from deepmaxq.envs.taxi.hierarchy import N_STATES, taxi_hierarchy
from deepmaxq.envs.trash.env import TrashWorld
from deepmaxq.envs.trash.hierarchy import trash_hierarchy
from deepmaxq.learners.maxq import EpsilonSchedule, MaxQQ
from deepmaxq.learners.multi import Team, maxq_team, same_subtask
from deepmaxq.learners.neural_maxq import NeuralConfig, NeuralMaxQ
from deepmaxq.values.features import context_vocab, exact_one_hot, joint_context_encoders, traced_one_hot
from taxi_util import CORRIDOR_STATES, corridor_hierarchy, corridor_model

TABULAR_EQUIVALENT = NeuralConfig(
    hidden=(),
    leaf_hidden=(),
    bias=False,
    output_init=0.0,
    dtype="float64",
    optimizer="sgd",
    lr=None,  # = alpha
    loss="mse",
    max_grad_norm=None,
    replay=False,
    target_every=0,
)
TOL = 1e-5

# A 7-cell trash world (cans T1, T2 at the ends of a hall, the Dump below its middle), so
# that random exploration completes Root's subtasks often within a short test.
TINY_MAP = """\
#######
#1a:b2#
###:###
  #D#
  ###"""


def assert_same_values(tab: MaxQQ, neu: NeuralMaxQ) -> int:
    """Every C, C~ and V the tabular learner stored equals the neural one; returns how many."""
    n = 0
    tv, nv = tab.values, neu.values
    for node in tab.h.composites:
        for slot in node.slots:
            for key, c in tv.C[node.id][slot.index].items():
                assert nv.completion(node.id, slot.index, key) == pytest.approx(c, abs=TOL), (node.name, slot.label, key)
                n += 1
            if node.has_pseudo_reward:
                for key, ct in tv.Ct[node.id][slot.index].items():
                    got = nv.completion_tilde(node.id, slot.index, key)
                    assert got == pytest.approx(ct, abs=TOL), (node.name, slot.label, key, "C~")
                    n += 1
    for node in tab.h.primitives:
        for key, v in tv.V[node.id].items():
            assert nv.leaf(node.id, key) == pytest.approx(v, abs=TOL), (node.name, key)
            n += 1
    return n


def run_lockstep(world, tab_team, neu_team, episodes: int) -> int:
    """Drive a tabular and a neural team through the same episodes of ``world``, asserting at
    every step that they choose the same joint action; returns the number of steps."""
    steps = 0
    for ep in range(episodes):
        obs, _ = world.reset(seed=ep)
        tab_team.reset(), neu_team.reset()
        while True:
            acts = tab_team.act(obs)
            assert neu_team.act(obs) == acts, f"teams diverged at step {steps}"
            obs, r, term, trunc, info = world.step(acts)
            tab_team.observe(r, obs, term, trunc, events=info["events"])
            neu_team.observe(r, obs, term, trunc, events=info["events"])
            steps += 1
            if term or trunc:
                break
    return steps


def test_taxi_lockstep_and_equal_values():
    h = taxi_hierarchy()
    features = exact_one_hot(h, range(N_STATES))
    eps = EpsilonSchedule(1.0, 0.05, 200)
    tab = MaxQQ(h, alpha=0.25, gamma=1.0, epsilon=eps, rng=np.random.default_rng(3))
    neu = NeuralMaxQ(h, features=features, config=TABULAR_EQUIVALENT, all_goals=True, alpha=0.25, gamma=1.0, epsilon=eps,
                     rng=np.random.default_rng(3))
    env = gym.make("Taxi-v4")
    steps = 0
    for ep in range(8):
        s, _ = env.reset(seed=100 + ep)
        tab.reset(), neu.reset()
        while True:
            a = tab.act(s)
            assert neu.act(s) == a, f"learners diverged at step {steps}"
            s1, r, term, trunc, _ = env.step(a)
            tab.observe(r, s1, term, trunc)
            neu.observe(r, s1, term, trunc)
            steps += 1
            s = s1
            if term or trunc:
                break
    assert steps > 700
    assert assert_same_values(tab, neu) > 150
    # the projected value function through the graph agrees too, at every node: composites
    # (0 where the task has ended) and primitives (V(a, s) at the primitive's key)
    for s in range(0, N_STATES, 7):
        for node in h.nodes:
            assert neu.value(node.name, s) == pytest.approx(tab.value(node.name, s), abs=TOL), (node.name, s)
    assert any(tab.value(p.name, s) != 0.0 for p in h.primitives for s in range(0, N_STATES, 7))


def test_corridor_pseudo_reward_c_tilde_equal():
    h = corridor_hierarchy(pseudo=-10.0)
    P = corridor_model(slip=0.2)
    features = exact_one_hot(h, range(CORRIDOR_STATES))
    eps = EpsilonSchedule(1.0, 0.1, 100)
    tab = MaxQQ(h, alpha=0.5, gamma=0.95, epsilon=eps, rng=np.random.default_rng(0))
    neu = NeuralMaxQ(h, features=features, config=TABULAR_EQUIVALENT, all_goals=True, alpha=0.5, gamma=0.95, epsilon=eps,
                     rng=np.random.default_rng(0))
    env_rng = np.random.default_rng(1)
    for ep in range(40):
        s = int(env_rng.integers(5))
        tab.reset(), neu.reset()
        for t in range(60):
            a = tab.act(s)
            assert neu.act(s) == a
            outcomes = P[s][a]
            _, s1, r, done = outcomes[int(env_rng.choice(len(outcomes), p=[o[0] for o in outcomes]))]
            trunc = t == 59 and not done
            tab.observe(r, s1, done, trunc)
            neu.observe(r, s1, done, trunc)
            s = s1
            if done:
                break
    fetch = h.by_name["Fetch"]
    assert any(
        abs(tab.values.Ct[fetch.id][sl.index].get(k, 0.0) - c) > 1e-3
        for sl in fetch.slots
        for k, c in tab.values.C[fetch.id][sl.index].items()
    ), "the run should make C~ differ from C"
    assert assert_same_values(tab, neu) > 20


@pytest.mark.parametrize("joint_context,inputs", [("multiset", "exact"), ("same", "crossed")])
def test_trash_joint_level_context_equal(joint_context, inputs):
    """Two cooperative robots, joint Q nodes at Root: keys carry the other's subtask
    (``multiset``), or whether the other runs the Q node's own subtask (``same``). Inputs:
    one-hots of the enumerated keys, or the crossed one-hots derived from the observation's
    cardinalities (``neural.features: crossed``): both make a linear layer a table."""
    world = TrashWorld(n_robots=2, seed=0, max_steps=200, layout=TINY_MAP)
    h = trash_hierarchy(world)
    same = joint_context == "same"
    if inputs == "crossed":
        features = traced_one_hot(h, (world.n_cells, 4, 4), joint_levels=1, crossed=True,
                                  context=joint_context_encoders(h, 1, 1, joint_context))
    else:
        states = [(c, a, b) for c in range(world.n_cells) for a in range(4) for b in range(4)]
        contexts = [0, 1] if same else [(x,) for x in context_vocab(h, 0)]
        features = exact_one_hot(h, states, joint_levels=1, contexts=contexts)
    eps = EpsilonSchedule(1.0, 0.1, 150)
    tab_team = maxq_team(h, 2, kind="coop", joint_levels=1, alpha=0.5, gamma=1.0, epsilon=eps,
                         rng=np.random.default_rng(7), joint_context=joint_context,
                         joint_init="init")  # an untrained one-hot row holds init, as the paper's tables do
    rngs = np.random.default_rng(7).spawn(2)  # as maxq_team spawns them
    agents: list[NeuralMaxQ] = []

    def context_of(j):  # as maxq_team's: the others' last-started subtasks, as a multiset
        return lambda depth: tuple(sorted(a.started[depth] or "" for k, a in enumerate(agents) if k != j))

    for j in range(2):
        agents.append(NeuralMaxQ(h, features=features, config=TABULAR_EQUIVALENT, all_goals=True, alpha=0.5, gamma=1.0, epsilon=eps,
                                 rng=rngs[j], joint_levels=1, context=context_of(j),
                                 joint_key=same_subtask if same else None))
    neu_team = Team(agents)
    steps = run_lockstep(world, tab_team, neu_team, episodes=15)
    assert steps > 200
    joint = 0
    for tab, neu in zip(tab_team.agents, agents):
        assert_same_values(tab, neu)
        root = h.by_name["Root"]
        joint += sum(len(t) for t in tab.values.C[root.id])
    assert joint > 20  # joint-level keys ((key, (other's subtask,))) were learned and compared
