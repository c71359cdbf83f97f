"""``joint_residual``: the joint completions learn what a child earns in the others' context.

A one-decision task: Root runs A (two steps of ``a``) or ``b`` (one step, 0.5), then the episode
ends. What A pays depends on the other agent's subtask, which only the joint level sees: in
context ``x`` each ``a`` pays 0.5 (A is worth 0.5 + 0.9 * 0.5 = 0.95, gamma 0.9), in context
``y`` nothing. V(A, s) sees no context, so it averages the two (0.475); with the paper's
C^j the Root's bracket is 0 (the episode ends with A), the two contexts' values of A are the
same and ``b`` wins in both. With ``joint_residual`` V(A) + C^j is A's value in each context.
"""

from __future__ import annotations

import numpy as np
import pytest

from deepmaxq.errors import ConfigError
from deepmaxq.hierarchy import Child, Hierarchy, Primitive, Task
from deepmaxq.learners.maxq import EpsilonSchedule, MaxQQ
from deepmaxq.learners.multi import maxq_team

PAYS = {"x": 0.5, "y": 0.0}  # what each step of `a` pays in the other agent's context


def hierarchy() -> Hierarchy:
    return Hierarchy("Root", [
        Primitive("a", 0, abstraction=lambda s: s),
        Primitive("b", 1, abstraction=lambda s: s),
        Task("A", ["a"], terminal=lambda s: s == 2, abstraction=lambda s: s),
        Task("Root", [Child("A", abstraction=lambda s: s), Child("b", abstraction=lambda s: s)],
             terminal=lambda s: s == 2),
    ])


def train(joint_residual: bool, episodes: int = 4000) -> tuple[MaxQQ, list]:
    ctx = ["x"]
    agent = MaxQQ(hierarchy(), alpha=0.1, gamma=0.9, leaf_alpha="mean", joint_levels=1, joint_init="init",
                  joint_residual=joint_residual, context=lambda depth: ctx[0], rng=np.random.default_rng(0),
                  epsilon=EpsilonSchedule(start=1.0, end=1.0))
    for k in range(episodes):
        ctx[0] = "xy"[k % 2]
        s = 0
        while s != 2:
            action = agent.act(s)
            s1, r = (s + 1, PAYS[ctx[0]]) if action == 0 else (2, 0.5)
            agent.observe(r, s1, s1 == 2)
            s = s1
    return agent, ctx


def q_root(agent: MaxQQ, ctx: str) -> dict[str, float]:
    """V(child, 0) + C^j(Root, 0, child, ctx) for both children."""
    root = agent.h.root
    out = {}
    for slot, child, key in agent.keys.children(root, 0):
        k = agent.keys.qkey(key, 0, (ctx,), child)
        out[agent.nodes[child].name] = agent.backend.evaluate(child, 0, 1, (ctx,)) + agent.values.completion(root, slot, k)
    return out


def test_the_joint_value_of_a_child_is_what_it_earns_in_that_context():
    agent, _ = train(joint_residual=True)
    x, y = q_root(agent, "x"), q_root(agent, "y")
    assert agent.backend.evaluate(agent.h.by_name["A"].id, 0, 1, ("x",)) == pytest.approx(0.475, abs=0.02)  # context-free
    assert x["A"] == pytest.approx(0.95, abs=0.03) and y["A"] == pytest.approx(0.0, abs=0.03)
    assert x["b"] == pytest.approx(0.5, abs=1e-9) and y["b"] == pytest.approx(0.5, abs=1e-9)
    agent.training = False
    for ctx, best in (("x", 0), ("y", 1)):  # the greedy choice follows the context
        agent.context = lambda depth, c=ctx: c
        agent.reset()
        assert agent.act(0) == best


def test_the_papers_joint_values_average_the_child_over_contexts():
    agent, _ = train(joint_residual=False)
    x, y = q_root(agent, "x"), q_root(agent, "y")
    assert x["A"] == pytest.approx(y["A"], abs=1e-9) == pytest.approx(0.475, abs=0.02)
    assert x["b"] == pytest.approx(0.5, abs=1e-9)


def test_joint_residual_is_tabular_and_not_with_planning():
    with pytest.raises(ValueError, match="joint_residual"):
        MaxQQ(hierarchy(), joint_levels=1, context=lambda d: "x", joint_residual=True, planning=2)
    with pytest.raises(ConfigError, match="joint_residual"):
        maxq_team(hierarchy(), 2, joint_residual=True, mode="neural")
    # selfish agents have no joint level: nothing to do, nothing refused
    team = maxq_team(hierarchy(), 2, kind="selfish", joint_residual=True)
    assert not any(a.joint_residual for a in team.agents)
