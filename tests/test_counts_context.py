"""``joint_context="counts"``: the others' subtasks at a joint level as one count per subtask.

Order-free (any order of the others gives the same key and the same values, tabular and
neural), the multiset's information exactly (a tabular run keys bijectively: the same run and
the same number of values as ``multiset``), and a neural input whose width does not grow with
the team.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import torch

from deepmaxq.envs.agv.config import AGVConfig
from deepmaxq.envs.agv.faces import AGVAECEnv
from deepmaxq.envs.agv.hierarchy import agv_hierarchy
from deepmaxq.envs.agv.sim import AGVSim
from deepmaxq.errors import ConfigError
from deepmaxq.experiments.drivers import AECDriver
from deepmaxq.learners.maxq import EpsilonSchedule
from deepmaxq.learners.multi import maxq_team
from deepmaxq.values.features import Counts, Joint, derived_features, joint_context_encoders, subtask_vocab

CONFIG = AGVConfig(n_agvs=4)
H = agv_hierarchy(CONFIG)
VOCAB = subtask_vocab(H, 0)  # DM1..DM4, DA1..DA4, Wait
OTHERS = ("DM1", "DM1", "DA3")  # what agents 1..3 run, in some order


def team(joint_context: str, n: int = 4, **kw):
    kw.setdefault("epsilon", EpsilonSchedule(1.0, 0.05, 100))
    return maxq_team(H, n, kind="coop", alpha=0.5, rng=np.random.default_rng(0), joint_context=joint_context, **kw)


def run(t, horizon: float = 400.0) -> AGVAECEnv:
    env = AGVAECEnv(CONFIG, horizon=horizon, seed=3)
    driver = AECDriver(env, t, clock="sim_time")
    driver.reset()
    while not driver.step(auto_reset=False)[1]:
        pass
    return env


def root_completions(agent, obs) -> list[float]:
    """The agent's joint values C(Root, s, a, a^-j) for every child a, in the context it sees now
    (V(a, s) below Root does not depend on the others)."""
    return [agent.completion("Root", obs, s.label, context=agent._context()) for s in H.nodes[H.root].slots]


def set_others(t, order) -> None:
    for a, name in zip(t.agents[1:], order):
        a.announce(0, name)


def test_count_context_is_the_others_per_subtask_counts_in_any_order():
    t = team("counts")
    keys = set()
    for order in itertools.permutations(OTHERS):
        set_others(t, order)
        keys.add(t.agents[0].context(0))
    expected = tuple(OTHERS.count(v) for v in VOCAB)
    assert keys == {expected} and sum(expected) == 3
    set_others(t, ("DM1", "DA3", "DA3"))  # another multiset, another key
    assert t.agents[0].context(0) != expected
    t.agents[3].announce(0, None)  # an agent that has not started a subtask is not counted
    assert sum(t.agents[0].context(0)) == 2


def test_tabular_counts_is_the_multiset_relabelled():
    """Same seeds: the same run, action for action, and as many values as the multiset's."""
    counts, multiset = team("counts"), team("multiset")
    e1, e2 = run(counts), run(multiset)
    assert e1.sim.delivered == e2.sim.delivered > 0 and e1.sim.get_state() == e2.sim.get_state()
    assert counts.num_values() == multiset.num_values()
    root_keys = [k for tbl in counts.agents[0].values.C[H.root] for k in tbl]
    assert root_keys and all(len(k[1]) == len(VOCAB) and sum(k[1]) <= 3 for k in root_keys)
    # the trained tables read the same values for every order of the others
    obs = AGVSim(CONFIG, seed=0).observe(0)
    reads = set()
    for order in itertools.permutations(("DM2", "DA1", "DA1")):
        set_others(counts, order)
        reads.add(tuple(root_completions(counts.agents[0], obs)))
    assert len(reads) == 1


def test_neural_counts_context_same_values_for_any_order_and_fixed_width():
    from deepmaxq.envs.agv.faces import AGVAECEnv as Env

    space = Env(CONFIG).observation_space("agv_0")
    fm = derived_features(H, space, joint_levels=1, n_others=3, joint_context="counts")
    enc = fm.qnodes[(H.root, 0)]
    assert isinstance(enc, Joint) and isinstance(enc.context, Counts)
    np.testing.assert_allclose(enc.context(tuple(OTHERS.count(v) for v in VOCAB)),
                               [OTHERS.count(v) / 3 for v in VOCAB])
    # the context's width is k = 9 whatever the team's size; one-hots grow by a block per agent
    widths = {n: joint_context_encoders(H, 1, n - 1, "counts")[0].dim for n in (4, 16, 32)}
    assert set(widths.values()) == {len(VOCAB)}
    assert joint_context_encoders(H, 1, 31)[0].dim == 31 * (len(VOCAB) + 1)
    torch.manual_seed(0)
    t = team("counts", mode="neural", features=fm, neural={"hidden": [16], "batch_size": 8, "train_every": 4})
    run(t, horizon=200.0)  # trained a little, so that the context reaches the values
    obs = AGVSim(CONFIG, seed=0).observe(0)
    reads = {tuple(np.round(root_completions(t.agents[0], obs), 6)) for order in itertools.permutations(OTHERS)
             if set_others(t, order) is None}
    assert len(reads) == 1
    set_others(t, ("Wait", "Wait", "Wait"))  # another multiset: the network sees another input
    assert tuple(np.round(root_completions(t.agents[0], obs), 6)) not in reads


def test_a_one_hot_feature_map_is_refused_for_counts_and_a_counts_map_for_the_others():
    space = AGVAECEnv(CONFIG).observation_space("agv_0")
    one_hot = derived_features(H, space, joint_levels=1, n_others=3)
    counts = derived_features(H, space, joint_levels=1, n_others=3, joint_context="counts")
    with pytest.raises(ConfigError, match="joint_context='counts'"):
        team("counts", mode="neural", features=one_hot)
    with pytest.raises(ConfigError, match="joint_context='multiset'"):
        team("multiset", mode="neural", features=counts)
    same = derived_features(H, space, joint_levels=1, n_others=3, joint_context="same")
    with pytest.raises(ConfigError, match="joint_context='same'"):
        team("same", mode="neural", features=one_hot)
    with pytest.raises(ConfigError, match="joint_context='multiset'"):
        team("multiset", mode="neural", features=same)


def test_neural_same_context_is_a_one_hot_of_how_many_others_run_the_subtask():
    """``joint_context="same"`` in neural mode: with the others on OTHERS, in any order, Root's
    Q node for DM1 is keyed by 2 (two others run DM1), DA3's by 1, every other by 0; the
    network's context input is a one-hot of that count (0 .. 3)."""
    space = AGVAECEnv(CONFIG).observation_space("agv_0")
    fm = derived_features(H, space, joint_levels=1, n_others=3, joint_context="same")
    t = team("same", mode="neural", features=fm, neural={"hidden": [16], "batch_size": 8})
    agent, children = t.agents[0], [sl.target for sl in H.nodes[H.root].slots]
    for order in itertools.permutations(OTHERS):
        set_others(t, order)
        ctx = agent._context()
        assert [agent.keys.qkey("s", 0, ctx, c) for c in children] == [("s", OTHERS.count(v)) for v in VOCAB]
    np.testing.assert_array_equal(fm.qnodes[(H.root, 0)].context(2), [0, 0, 1, 0])


def naive_context(t, j: int, kind: str) -> tuple:
    """Agent j's context read afresh from every other agent's ``started`` (what the board keeps)."""
    others = [a.started[0] for k, a in enumerate(t.agents) if k != j]
    if kind == "counts":
        return tuple(others.count(v) for v in VOCAB)
    names = [s or "" for s in others]
    return tuple(names) if kind == "ordered" else tuple(sorted(names))


@pytest.mark.parametrize("kind", ["ordered", "multiset", "same", "counts"])
def test_the_board_gives_each_agent_the_others_subtasks_as_read_afresh(kind):
    """The team's board (updated at each start) against a rebuild from all agents, at every
    turn of a learning run of 6 AGVs, after a reset, and after an episode state is restored."""
    t = team(kind, n=6)
    env = AGVAECEnv(AGVConfig(n_agvs=6), horizon=300.0, seed=1)
    driver = AECDriver(env, t, clock="sim_time")
    driver.reset()
    saved, turns = None, 0
    while not driver.step(auto_reset=False)[1]:
        turns += 1
        assert all(a.context(0) == naive_context(t, j, kind) for j, a in enumerate(t.agents))
        if turns == 200:
            saved = t.episode_state()
    assert turns > 400 and saved is not None
    t.reset()
    assert all(a.context(0) == naive_context(t, j, kind) for j, a in enumerate(t.agents))
    assert all(s is None for a in t.agents for s in a.started)
    t.set_episode_state(saved)
    assert any(a.started[0] for a in t.agents)
    assert all(a.context(0) == naive_context(t, j, kind) for j, a in enumerate(t.agents))
