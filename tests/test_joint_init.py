"""``joint_init``: what a joint completion entry C^j(i, s, a, a^-j) never updated holds.

``"marginal"`` (the default): its Q node's value over every context seen, C(i, s, a), which
takes every joint sample of (s, a) with the same update, capped at ``init``; ``"init"``: the
paper's tables.
"""

from __future__ import annotations

import numpy as np
import pytest

from couriers import couriers_hierarchy, train
from deepmaxq.learners.maxq import MaxQQ, TabularBackend
from deepmaxq.learners.backend import StateKeys
from deepmaxq.learners.multi import maxq_team
from deepmaxq.values.tabular import TabularValues
from taxi_util import make_maxq, train_on_gym

H = couriers_hierarchy()
ROOT = H.nodes[H.root]
GO_A = next(s for s in ROOT.slots if s.label == "Go(A)")
S = (5, 9, 0, 0)  # a Root key: my cell, the other's, both parcels waiting


def backend(joint_init: str) -> TabularBackend:
    b = TabularBackend(TabularValues(H, joint_init=joint_init), alpha=0.25)
    b.bind(StateKeys(H, joint_levels=1))
    return b


@pytest.mark.parametrize("joint_init", ["marginal", "init"])
def test_a_new_context_starts_from_the_marginal(joint_init):
    b = backend(joint_init)
    v = b.values
    v.Cm[ROOT.id][GO_A.index][S] = -4.0  # what earlier samples of (S, Go(A)) left, whatever the others ran
    k1, k2 = (S, ("Go(B)",)), (S, ("Pick",))
    # a sample whose target is 0 (the task ended: pseudo given), weight 1
    b.smdp_sample(ROOT.id, GO_A.index, 0, [(k1, 1.0)], None, None, 0.0)
    if joint_init == "init":
        assert v.C[ROOT.id][GO_A.index][k1] == 0.0  # 0.75 * init + 0.25 * 0
        assert v.completion(ROOT.id, GO_A.index, k2) == 0.0 and v.Cm[ROOT.id][GO_A.index][S] == -4.0
        return
    assert v.C[ROOT.id][GO_A.index][k1] == pytest.approx(-3.0)  # 0.75 * (-4) + 0.25 * 0
    assert v.Cm[ROOT.id][GO_A.index][S] == pytest.approx(-3.0)  # the marginal took the sample too
    assert v.completion(ROOT.id, GO_A.index, k2) == pytest.approx(-3.0)  # a context never seen reads it
    b.smdp_sample(ROOT.id, GO_A.index, 0, [(k2, 1.0)], None, None, 0.0)
    assert v.C[ROOT.id][GO_A.index][k2] == pytest.approx(-2.25)  # started from the marginal, not init
    assert v.C[ROOT.id][GO_A.index][k1] == pytest.approx(-3.0)  # the other context's entry is its own
    assert v.counts()["Root/Go(A) marginal"] == 1
    # a marginal above init (rewards, not costs) is capped: the new entry starts at init
    v.Cm[ROOT.id][GO_A.index][S] = 6.0
    k3 = (S, ("Put",))
    assert v.completion(ROOT.id, GO_A.index, k3) == 0.0
    b.smdp_sample(ROOT.id, GO_A.index, 0, [(k3, 1.0)], None, None, 0.0)
    assert v.C[ROOT.id][GO_A.index][k3] == 0.0 and v.Cm[ROOT.id][GO_A.index][S] == pytest.approx(4.5)


def test_the_greedy_choice_reads_the_marginal_of_an_unseen_context():
    b = backend("marginal")
    v = b.values
    for slot in ROOT.slots:  # every child valued -5 in some context, Go(A) best at -1
        v.Cm[ROOT.id][slot.index][S] = -1.0 if slot is GO_A else -5.0
    for slot in ROOT.slots:
        v.C[ROOT.id][slot.index][(S, ("Go(B)",))] = 0.0  # a seen context: its own entries
    # V(child, S) is 0 for every child (untrained), so the completions decide
    best = b.greedy(ROOT.id, S, 0, (("Pick",),))  # an unseen context: the marginals
    assert best[0] == GO_A.index and best[4] == -1.0
    assert b.greedy(ROOT.id, S, 0, (("Go(B)",),))[4] == 0.0  # a seen one: its own entries


def test_with_one_context_the_marginal_is_the_joint_table_and_learning_is_the_papers():
    """A one-agent 'team' on Taxi: the others' subtasks are always () -- every base key has one
    context, so the marginal must equal its joint entry after every update, and the run must
    be the same as with the paper's tables."""
    runs = {}
    for joint_init in ("marginal", "init"):
        agent = make_maxq(3, joint_levels=2, context=lambda depth: (), joint_init=joint_init)
        runs[joint_init] = (train_on_gym(agent, 3000, 3), agent)
    assert runs["marginal"][0] == runs["init"][0]
    m, p = runs["marginal"][1].values, runs["init"][1].values
    n = 0
    for node in m.h.composites:
        if m.h.depth[node.id] >= 2:
            continue
        for slot in node.slots:  # Root's and Get's / Put's Q nodes: joint
            assert m.C[node.id][slot.index] == p.C[node.id][slot.index] and not p.Cm[node.id][slot.index]
            for (base, others), c in m.C[node.id][slot.index].items():
                assert others == () and m.Cm[node.id][slot.index][base] == pytest.approx(c, abs=1e-12)
                n += 1
    assert n > 40
    # checkpoints carry the marginals
    copy = TabularValues(m.h)
    copy.load_state_dict(m.state_dict())
    assert copy.Cm == m.Cm and copy.num_values() == m.num_values()


def test_joint_init_is_checked():
    with pytest.raises(ValueError, match="joint_init"):
        maxq_team(H, 2, joint_init="zero")
    shared = TabularValues(H, joint_init="init")
    with pytest.raises(ValueError, match="joint_init"):
        MaxQQ(H, values=shared)  # the default, marginal, against values that keep none
    team = maxq_team(H, 2, joint_init="init", share_tables=True, rng=np.random.default_rng(0))
    train(team, 500, 0)
    assert all(not t for t in team.agents[0].values.Cm[ROOT.id])
