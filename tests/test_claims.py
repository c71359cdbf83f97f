"""``Child(claim=Claim(...))``: a coop team's agents start a claimed child only while a unit of
its resource is left, hold the unit until its release event or the child's end, and keep the
claim through an episode state; selfish teams and single agents ignore claims.

The world of the first tests: ``items`` wait in a shared store; Root runs ``Fetch`` (``walk``
to the store, ``take`` an item: event "taken", ``carry`` it away: "carried", which ends Fetch)
or ``Idle`` (a primitive). ``Fetch`` claims one waiting item while the agent is empty-handed;
an agent observes ``(items, carrying, at the store)``.
"""

from __future__ import annotations

import numpy as np
import pytest

from deepmaxq.errors import ConfigError, HierarchyError
from deepmaxq.hierarchy import Child, Claim, Hierarchy, Primitive, Task
from deepmaxq.learners.maxq import EpsilonSchedule
from deepmaxq.learners.multi import maxq_team

WALK, TAKE, CARRY, IDLE = 0, 1, 2, 3
EMPTY = (1, False, False)  # one item waits, this agent is empty-handed away from the store


def hierarchy(claim: Claim | None = None, idle: bool = True) -> Hierarchy:
    claim = claim or Claim(lambda s: s[0] if not s[1] else None, release="taken")
    root = [Child("Fetch", claim=claim)] + (["Idle"] if idle else [])
    return Hierarchy("Root", [
        Primitive("walk", WALK, available=lambda s: not s[1] and not s[2]),
        Primitive("take", TAKE, available=lambda s: not s[1] and s[2] and s[0] > 0),
        Primitive("carry", CARRY, available=lambda s: s[1]),
        Primitive("Idle", IDLE),
        Task("Fetch", ["walk", "take", "carry"], terminal=lambda s: not s[1] and s[0] == 0, ends_on="carried"),
        Task("Root", root, terminal=lambda s: False),
    ])


def step(action: int, items: int, carrying: bool, at: bool) -> tuple:
    """(items, carrying, at, events) after ``action``."""
    if action == WALK:
        return items, carrying, True, frozenset()
    if action == TAKE:
        return items - 1, True, at, frozenset({"taken"})
    if action == CARRY:
        return items, False, False, frozenset({"carried"})
    return items, carrying, at, frozenset()


def claim_fetch(a) -> None:
    """Let agent ``a`` choose (randomly) until it holds a claim on Fetch."""
    fetch = a.h.by_name["Fetch"].id
    a.act(EMPTY)
    while not a.holds(fetch):
        a.observe(0.0, EMPTY, False)
        a.act(EMPTY)


def team(h: Hierarchy, n: int = 3, kind: str = "coop", **kw):
    return maxq_team(h, n, kind=kind, rng=np.random.default_rng(0), joint_context="same",
                     epsilon=EpsilonSchedule(start=1.0, end=1.0), **kw)


def holders(t, name: str = "Fetch") -> int:
    child = t.agents[0].h.by_name[name].id
    return sum(a.holds(child) for a in t.agents)


def test_no_more_agents_head_for_the_items_than_wait_and_a_pickup_releases_the_claim():
    """Agents act in turn on one store (random choices: epsilon 1); the agents holding a claim
    on Fetch never outnumber the items that wait, and an agent's claim lasts from its choice
    to its ``take``: it walks with it, and carries without it."""
    t = team(hierarchy())
    fetch = t.agents[0].h.by_name["Fetch"].id
    rng = np.random.default_rng(1)
    items, carrying, at = 1, [False] * 3, [False] * 3
    taken = raced = 0
    for k in range(6000):
        j = k % 3
        a = t.agents[j]
        action = a.act((items, carrying[j], at[j]))
        assert holders(t) <= items  # the claims never exceed what waits
        assert a.holds(fetch) == (action in (WALK, TAKE))
        raced += action == WALK and holders(t) > 1
        items, carrying[j], at[j], events = step(action, items, carrying[j], at[j])
        taken += action == TAKE
        items += int(rng.random() < 0.1) if items < 2 else 0
        a.observe(0.0, (items, carrying[j], at[j]), False, events=events)
        assert a.holds(fetch) == (action == WALK)  # walked with it, to take; the take released it
    assert taken > 100 and raced > 0  # two items: two agents may walk for them at once


def second_agent_choices(t) -> set:
    """Agent 0 claims the one item; agent 1 must then Idle, exploring or greedy. With a second
    item waiting: what agent 1 chooses (exploring) over 50 tries."""
    a, b = t.agents
    claim_fetch(a)
    for training in (True, False):
        b.training = training
        for _ in range(50):
            b.reset()
            assert b.act(EMPTY) == IDLE  # the one item is a's
    b.training = True
    seen = set()
    for _ in range(50):
        b.reset()
        seen.add(b.act((2, False, False)))
    return seen


def test_a_claimed_out_child_is_skipped_greedily_and_when_exploring():
    assert second_agent_choices(team(hierarchy(), n=2)) == {WALK, IDLE}  # a second item: b may go for it


def test_where_every_child_is_claimed_out_the_claims_give_way():
    """Claims order the team's choices; an agent whose only child is claimed still gets it."""
    t = team(hierarchy(idle=False), n=2)
    a, b = t.agents
    assert a.act(EMPTY) == WALK and b.act(EMPTY) == WALK


def test_a_start_that_needs_no_unit_holds_no_claim():
    t = team(hierarchy(), n=2)
    a, _ = t.agents
    fetch = a.h.by_name["Fetch"].id
    # carrying already (capacity None): Fetch may run, and claims nothing
    while a.act((0, True, True)) != CARRY:
        a.observe(0.0, (0, True, True), False)
    assert a.current_subtask(0) == "Fetch" and not a.holds(fetch)


def test_the_claim_survives_an_episode_state_and_older_states_load():
    t = team(hierarchy(), n=2)
    a, b = t.agents
    fetch = a.h.by_name["Fetch"].id
    claim_fetch(a)
    a.observe(0.0, (1, False, True), False)  # walked: the claim holds until the take
    saved = a.episode_state()
    a.reset()
    assert not a.holds(fetch)
    a.set_episode_state(saved)
    assert a.holds(fetch)
    b.training = False
    assert b.act(EMPTY) == IDLE
    frames, *rest = saved  # a state saved before claims: four fields per frame, no claim held
    a.set_episode_state(([f[:4] for f in frames], *rest))
    assert a.current_subtask(0) == "Fetch" and not a.holds(fetch)


def test_selfish_teams_ignore_claims():
    t = team(hierarchy(idle=False), n=2, kind="selfish")
    assert all(a.claimants is None for a in t.agents)
    a, b = t.agents
    assert a.act(EMPTY) == WALK and b.act(EMPTY) == WALK


def test_a_neural_coop_team_respects_claims_greedily_and_when_exploring():
    from deepmaxq.values.features import joint_context_encoders, traced_one_hot

    h = hierarchy()
    features = traced_one_hot(h, (3, 2, 2), joint_levels=1, context=joint_context_encoders(h, 1, 1, joint_context="same"))
    t = team(h, n=2, mode="neural", features=features, neural={"hidden": [8]})
    assert second_agent_choices(t) == {WALK, IDLE}


def test_a_bad_claim_is_a_hierarchy_error():
    with pytest.raises(HierarchyError, match="must be a Claim"):
        hierarchy(claim=lambda s: 1)
    with pytest.raises(HierarchyError, match="claim capacity of child 'Fetch'"):
        hierarchy(claim=Claim(lambda s, p, q: 1))


def test_agv_claims_end_the_races_for_one_assembly(tmp_path):
    """On the 16-AGV factory the greedy fleet of a short run with ``env.kwargs.claims=assemblies``
    loses a third as many DAi trips as without (16 % here): an AGV starts one only for an
    assembly nobody else is going for, unless every other choice is claimed out too (the
    claims give way; 5 % here, 1 % after the config's 10,000 s)."""
    from pathlib import Path

    from script_util import load_script

    from deepmaxq.experiments.config import load_config
    from deepmaxq.experiments.run import train

    root = Path(__file__).resolve().parent.parent
    stats = load_script("agv_policy_stats")
    lost = {}
    for claims in ("none", "assemblies"):
        cfg = load_config(root / "configs" / "factory8_n16_congestion_coop.yaml",
                          [f"env.kwargs.claims={claims}", "budget.sim_time=1500", "eval.every=1500",
                           "eval.horizon=200", "logger.tensorboard=false"])
        train(cfg, out=tmp_path / claims, progress=False)
        st = stats.policy_stats(tmp_path / claims, horizon=1500.0)
        started = sum(n for k, n in st["started"].items() if k.startswith("DA"))
        lost[claims] = sum(n for k, n in st["unfinished"].items() if k.startswith("DA")) / started
    assert lost["assemblies"] < 0.07 and lost["none"] > 2.5 * lost["assemblies"], lost


def test_agv_claims_are_validated_and_shape_the_hierarchy():
    from deepmaxq.envs.agv.domain import parse_kwargs
    from deepmaxq.envs.agv.hierarchy import agv_hierarchy

    with pytest.raises(ConfigError, match="env.kwargs.claims"):
        parse_kwargs({"claims": "parts"})
    kw = parse_kwargs({"regime": "slow", "claims": "assemblies"})
    root = lambda claims: agv_hierarchy(kw.config, claims=claims).by_name["Root"]  # noqa: E731
    claimed = lambda claims: {sl.label for sl in root(claims).slots if sl.capacity is not None}  # noqa: E731
    assert claimed("none") == set()
    assert claimed("assemblies") == {"DA1", "DA2", "DA3", "DA4"}
    assert claimed("all") == {f"D{x}{i}" for x in "MA" for i in range(1, 5)}


def test_a_claim_is_on_its_q_node_so_parents_sharing_a_child_do_not_pool_their_claims():
    """``Serve(p)`` for two stores p, each with the one shared ``Fetch`` under its own claim
    (store p's items): an agent holding a claim in ``Serve(0)`` leaves store 1's item free, and
    one in ``Serve(1)`` is held to store 1's capacity. (Counting holders by child node would
    claim store 1's item out for the agent in ``Serve(0)``.)"""
    h = Hierarchy("Root", [
        Primitive("walk", WALK, available=lambda s: not s[2] and not s[3]),
        Primitive("take", TAKE, available=lambda s: not s[2] and s[3]),
        Primitive("carry", CARRY, available=lambda s: s[2]),
        Primitive("Idle", IDLE),
        Task("Fetch", ["walk", "take", "carry"], terminal=lambda s: False, ends_on="carried"),
        Task("Serve", [Child("Fetch", claim=Claim(lambda s, p: s[p] if not s[2] else None, release="taken")), "Idle"],
             terminal=lambda s, p: s[p] == 0 and not s[2], params=[0, 1]),
        Task("Root", [Child("Serve", param=0), Child("Serve", param=1)], terminal=lambda s: False),
    ])
    a, b, c = team(h, n=3).agents
    fetch = h.by_name["Fetch"].id
    only_store_0 = (1, 0, False, False)
    while not a.holds(fetch):  # a: into Serve(0) (Serve(1) has no item) until it runs Fetch
        a.act(only_store_0)
        a.observe(0.0, only_store_0, False)
    assert a.current_subtask(0) == "Serve(0)"
    only_store_1 = (0, 1, False, False)
    seen = set()
    for _ in range(50):
        b.reset()
        seen.add(b.act(only_store_1))
    assert seen == {WALK, IDLE}  # store 1's item is b's to claim
    while not b.holds(fetch):
        b.observe(0.0, only_store_1, False)
        b.act(only_store_1)
    for _ in range(50):  # store 1's one item is now b's: c may only Idle in Serve(1)
        c.reset()
        assert c.act(only_store_1) == IDLE
