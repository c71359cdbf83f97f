"""Cooperative and selfish multi-agent MAXQ (the paper's Sec. 3, Eq. 2) on small trash worlds.

* coop: the completion function at Root is over joint subtasks, C^j(Root, s, a^j, a^-j): its
  keys are ``(own abstract key, (the other agent's subtask,))``; the other's subtask picks the
  entry that is read, the start-time subtask keys the updated entry, the end-time subtask the
  bootstrap (Eq. 2);
* selfish: no joint level, no context; its learning does not depend on the other agent at all;
* ``share_tables``: one table set for the team, counted once;
* checkpoints: ``state_dict`` survives ``torch.save`` / ``torch.load(weights_only=True)``;
* a two-robot task where only coordination is optimal, solved by coop and not by selfish nor
  by coop with its context blinded.
"""

from __future__ import annotations

import io

import numpy as np
import pytest
import torch

from deepmaxq.envs.trash import NORTH, WEST, TrashParallelEnv, TrashWorld, trash_hierarchy
from deepmaxq.experiments.drivers import ParallelDriver
from deepmaxq.learners.maxq import EpsilonSchedule, MaxQQ
from deepmaxq.learners.multi import Team, maxq_team

# A corridor: can T1 at the west end, T2 at the east end, the Dump in the middle.
#   col: 0123456789012
LINE = "#############\n#1a...D...b2#\n#############"
ROOT_CHILDREN = {"Nav(T1)", "Nav(T2)", "Nav(Dump)", "Pick", "Put"}


def line_world(**kw) -> TrashParallelEnv:
    return TrashParallelEnv(n_robots=2, layout=LINE, **kw)


WORLD = TrashWorld(n_robots=2, layout=LINE)
H = trash_hierarchy(WORLD)
ROOT = H.root
ROOT_SLOTS = {s.label: s.index for s in H.nodes[ROOT].slots}
NAV_T1 = H.by_name["Nav(T1)"].id
NAV_SLOTS = {H.nodes[s.target].name: s.index for s in H.nodes[NAV_T1].slots}

# The coordination task. Robot 1 always starts on the Dump, in the middle; robot 0 starts next
# to T1 or next to T2 (a coin flip per episode). Optimal: robot 0 takes the can beside it and
# robot 1 the other one, 12 steps. If robot 1 heads for robot 0's can it walks 5 cells for
# nothing and 10 more to the other can: 20 steps. Robot 1 observes the same thing in both
# starts, so a selfish robot 1 can only guess; a cooperative one sees which subtask robot 0
# started (robot 0 decides first within a step) and takes the other can.
STARTS = ((WORLD.cell_index(1, 2), WORLD.dump, 0, 0), (WORLD.cell_index(1, 10), WORLD.dump, 0, 0))
OPTIMAL, COLLIDE = 12, 20


def team_of(kind: str, seed: int = 0, **kw) -> Team:
    kw.setdefault("alpha", 0.5)
    kw.setdefault("epsilon", EpsilonSchedule(1.0, 0.0, 200))
    return maxq_team(H, 2, kind=kind, rng=np.random.default_rng(seed), **kw)


def blind(team: Team) -> Team:
    """Coop with its context replaced by a constant: joint-shaped keys, no information."""
    for a in team.agents:
        a.context = lambda depth: (None,)
    return team


def train(team: Team, seed: int, steps: int) -> Team:
    world = line_world(seed=seed, max_steps=60)
    coin = np.random.default_rng(1000 + seed)
    driver = ParallelDriver(world, team)
    driver.reset(options={"start": STARTS[coin.integers(2)]})
    for _ in range(steps):
        _, ended = driver.step(auto_reset=False)
        if ended:
            driver.reset(options={"start": STARTS[coin.integers(2)]})
    return team


def greedy_steps(team: Team, start, cap: int = 60) -> int:
    """Steps until both items are in the Dump under the greedy policies (``cap``: gave up)."""
    team.training = False
    driver = ParallelDriver(line_world(max_steps=cap), team)
    driver.reset(options={"start": start})
    t = 0
    while True:
        _, ended = driver.step(auto_reset=False)
        t += 1
        if ended:
            break
    team.training = True
    return t


def tables(agent: MaxQQ) -> tuple:
    v = agent.values
    return [dict(t) for n in H.composites for t in v.C[n.id]], [dict(t) for n in H.composites for t in v.Ct[n.id]], [
        dict(v.V[n.id]) for n in H.primitives
    ]


@pytest.fixture(scope="module")
def trained_coop() -> Team:
    return train(team_of("coop", seed=0), seed=0, steps=3000)


@pytest.fixture(scope="module")
def trained_selfish() -> Team:
    return train(team_of("selfish", seed=0), seed=0, steps=3000)


# --------------------------------------------------------------------------- coop: joint keys


def test_coop_agents_have_one_joint_level_and_a_context():
    team = team_of("coop")
    assert all(a.joint_levels == 1 and a.context is not None for a in team.agents)
    with pytest.raises(ValueError, match="level 2 holds only primitive actions"):  # Nav's children: moves, never told
        team_of("coop", joint_levels=2)


def test_coop_root_completion_is_keyed_by_the_other_agents_subtask(trained_coop):
    for agent in trained_coop.agents:
        for label, slot in ROOT_SLOTS.items():
            table = agent.values.C[ROOT][slot]
            assert table, f"C(Root, ., {label}) never updated"
            others_per_key: dict = {}
            for key in table:
                own, others = key
                # own: the Q node's abstraction (statuses for a Nav, the whole observation for Pick/Put)
                assert isinstance(own, tuple) and all(isinstance(x, int) for x in own)
                assert len(own) == (2 if label.startswith("Nav") else 3)
                # others: one entry (one other agent), its subtask at Root's level, or a marker
                # before its first choice (multi.py's docstring says None; the code writes "")
                assert isinstance(others, tuple) and len(others) == 1
                assert others[0] in ROOT_CHILDREN | {None, ""}
                others_per_key.setdefault(own, set()).add(others)
            # the same own key is stored once per subtask of the other agent
            assert max(len(v) for v in others_per_key.values()) >= 2, label
        # below the joint level (Nav's moves) the keys are the plain abstraction: the cell
        nav = agent.values.C[NAV_T1]
        assert all(isinstance(k, tuple) and len(k) == 1 and isinstance(k[0], int) for t in nav for k in t)


def test_coop_reads_the_entry_of_the_other_agents_subtask():
    team = team_of("coop", epsilon=EpsilonSchedule(0.0, 0.0, 1.0))
    me, other = team.agents
    C = me.values.C[ROOT]
    s = (WORLD.cell_index(1, 6), 0, 0)  # on the Dump, both items at their cans
    # when the other robot does Nav(T1), my NavT1 is worth little; when it does Nav(T2), my NavT2 is
    C[ROOT_SLOTS["NavT1"]][((0, 0), ("Nav(T1)",))] = -10.0
    C[ROOT_SLOTS["NavT2"]][((0, 0), ("Nav(T1)",))] = 10.0
    C[ROOT_SLOTS["NavT1"]][((0, 0), ("Nav(T2)",))] = 10.0
    C[ROOT_SLOTS["NavT2"]][((0, 0), ("Nav(T2)",))] = -10.0
    me.training = False
    for theirs, mine in (("Nav(T1)", "Nav(T2)"), ("Nav(T2)", "Nav(T1)")):
        other.announce(0, theirs)
        me.reset()
        me.act(s)
        assert me.current_subtask(0) == mine
        assert me.started == [mine]  # what it tells the others
    # the API's context: one entry per joint depth, each the tuple of the others' subtasks there
    assert me.completion("Root", s, "NavT1", context=(("Nav(T1)",),)) == -10.0
    assert me.completion("Root", s, "NavT1", context=(("Nav(T2)",),)) == 10.0
    assert me.completion("Root", s, "NavT1", context=(("Put",),)) == 0.0  # never written: init
    assert me.value("Root", s, context=(("Nav(T1)",),)) == 10.0  # V(Nav(T2), s) = 0 untrained, + C = 10
    assert me.value("Root", s, context=(("Put",),)) == 0.0
    with pytest.raises(ValueError, match="context"):
        me.completion("Root", s, "NavT1")
    # a task below the joint levels keys no context: none is asked for
    nav = me.values.C[NAV_T1]
    nav[0][(s[0],)] = -3.0
    assert me.completion("Nav(T1)", s, "North") == -3.0
    assert me.value("Nav(T1)", s) == me.value("Nav(T1)", s, context=(("Put",),))


def test_coop_update_keys_the_start_and_bootstraps_from_the_end_subtask():
    """Eq. 2: C^j(Root, s, a^j, a^-j at the start) <- ... max_a' Q^j(Root, s', a', a^-j at the end)."""
    team = team_of("coop", alpha=1.0, epsilon=EpsilonSchedule(0.0, 0.0, 1.0))
    me, other = team.agents
    C = me.values.C[ROOT]
    t1 = WORLD.T1
    start = WORLD.cell_index(1, 4)  # 3 cells east of T1
    # make me choose NavT1 and walk West; then in s' = (T1, 0, 0) the best child is Pick, whose
    # completion is 50 if the other robot does Put (at the end) and 20 if Nav(T2) (at the start)
    C[ROOT_SLOTS["NavT1"]][((0, 0), ("Nav(T2)",))] = 5.0
    for cell in range(WORLD.n_cells):
        me.values.C[NAV_T1][NAV_SLOTS["West"]][(cell,)] = 10.0
    C[ROOT_SLOTS["Pick"]][((t1, 0, 0), ("Put",))] = 50.0
    C[ROOT_SLOTS["Pick"]][((t1, 0, 0), ("Nav(T2)",))] = 20.0
    other.announce(0, "Nav(T2)")

    world = TrashWorld(n_robots=2, layout=LINE)
    obs, _ = world.reset(start=(start, WORLD.dump, 0, 0))
    steps = 0
    while True:
        a = me.act(obs[0])
        assert a == WEST and me.current_subtask(0) == "Nav(T1)"
        obs, r, term, trunc, info = world.step([a, NORTH])
        steps += 1
        if obs[0][0] == t1:
            other.announce(0, "Put")  # the other robot started Put while I navigated
        me.observe(r, obs[0], term, trunc, events=info["events"][0])
        if me.current_subtask(0) is None:
            break
    assert steps == 3
    key_start = ((0, 0), ("Nav(T2)",))
    # alpha = 1, gamma = 1: the updated entry is the start context's, the target the end context's
    assert C[ROOT_SLOTS["NavT1"]][key_start] == 50.0
    assert ((0, 0), ("Put",)) not in C[ROOT_SLOTS["NavT1"]]


def test_same_context_keys_each_q_node_by_how_many_others_run_its_subtask():
    """joint_context="same": C^j(Root, s, a, a^-j) is read at (key, #others running a)."""
    team = team_of("coop", joint_context="same", epsilon=EpsilonSchedule(0.0, 0.0, 1.0))
    me, other = team.agents
    C = me.values.C[ROOT]
    s = (WORLD.cell_index(1, 6), 0, 0)
    C[ROOT_SLOTS["NavT1"]][((0, 0), 1)] = -10.0  # another robot is on my can: worth little
    C[ROOT_SLOTS["NavT2"]][((0, 0), 0)] = 5.0
    C[ROOT_SLOTS["NavT1"]][((0, 0), 0)] = 10.0
    me.training = False
    for theirs, mine in (("Nav(T1)", "Nav(T2)"), ("Nav(T2)", "Nav(T1)"), ("Put", "Nav(T1)")):
        other.announce(0, theirs)
        me.reset()
        me.act(s)
        assert me.current_subtask(0) == mine, theirs
    assert me.completion("Root", s, "NavT1", context=(("Nav(T1)",),)) == -10.0
    assert me.completion("Root", s, "NavT1", context=(("Put",),)) == 10.0
    trained = train(team_of("coop", joint_context="same"), 0, 1500)
    keys = [k for t in trained.agents[0].values.C[ROOT] for k in t]
    assert keys and all(isinstance(k[1], int) and 0 <= k[1] <= 1 for k in keys)
    # neural mode keys the same way (tests/test_counts_context.py, tests/test_neural_equivalence.py)


# --------------------------------------------------------------------------- selfish


def test_selfish_agents_have_no_joint_level_and_no_context(trained_selfish):
    for agent in trained_selfish.agents:
        assert agent.joint_levels == 0 and agent.context is None and agent.started == []
    # coop with joint_levels = 0 is the same learner
    assert all(a.joint_levels == 0 and a.context is None for a in team_of("coop", joint_levels=0).agents)


def _no_subtask_names(x) -> bool:
    if isinstance(x, tuple):
        return all(_no_subtask_names(y) for y in x)
    return isinstance(x, int) and not isinstance(x, bool)


def test_selfish_keys_never_hold_another_agents_subtask(trained_selfish):
    for agent in trained_selfish.agents:
        for node in H.composites:
            for table in agent.values.C[node.id] + agent.values.Ct[node.id]:
                for key in table:
                    assert _no_subtask_names(key), key
        assert agent.values.C[ROOT][ROOT_SLOTS["NavT1"]]  # it did learn


def _drive(kind: str, other_view: str, steps: int = 2500):
    """Robot 0 learns in the line world; robot 1 only ever moves (so it never changes what
    robot 0 observes) and its learner sees either its true observation or a random cell.
    Returns robot 0's actions and tables."""
    team = team_of(kind, seed=3)
    me, other = team.agents
    world = TrashWorld(n_robots=2, layout=LINE, seed=0, max_steps=60)
    coin, noise = np.random.default_rng(5), np.random.default_rng(11 if other_view == "true" else 12)

    def view(o):
        return o if other_view == "true" else (int(noise.integers(WORLD.n_cells)), o[1], o[2])

    obs, _ = world.reset(start=STARTS[coin.integers(2)])
    team.reset()
    mine, episodes = [], 0
    for _ in range(steps):
        a0, a1 = me.act(obs[0]), other.act(view(obs[1]))
        mine.append(a0)
        obs, r, term, trunc, info = world.step([a0, a1 if a1 < 4 else NORTH])
        me.observe(r, obs[0], term, trunc, events=info["events"][0])
        other.observe(r, view(obs[1]), term, trunc)
        if term or trunc:
            episodes += term
            obs, _ = world.reset(start=STARTS[coin.integers(2)])
            team.reset()
    return mine, tables(me), episodes


def test_selfish_learning_is_unaffected_by_what_the_other_agent_observes():
    acts_a, tabs_a, done_a = _drive("selfish", "true")
    acts_b, tabs_b, done_b = _drive("selfish", "noise")
    assert done_a > 10  # robot 0 collected both items many times
    assert acts_a == acts_b and done_a == done_b
    assert tabs_a == tabs_b
    # the same experiment tells a coop agent apart: its tables follow the other's subtasks
    _, coop_a, _ = _drive("coop", "true")
    _, coop_b, _ = _drive("coop", "noise")
    assert coop_a != coop_b


def test_blind_coop_learns_exactly_what_selfish_learns():
    """With a constant context, the joint keys carry no information: stripping them gives the
    selfish tables entry for entry (the context is the only difference between the two)."""
    coop = train(blind(team_of("coop", seed=1)), seed=1, steps=1500)
    selfish = train(team_of("selfish", seed=1), seed=1, steps=1500)
    for a, b in zip(coop.agents, selfish.agents):
        for slot in ROOT_SLOTS.values():
            assert {k[0]: v for k, v in a.values.C[ROOT][slot].items()} == b.values.C[ROOT][slot]
        assert a.values.C[NAV_T1] == b.values.C[NAV_T1]


# --------------------------------------------------------------------------- shared tables, checkpoints


def test_share_tables_one_table_set_counted_once():
    team = train(team_of("coop", share_tables=True), seed=0, steps=800)
    a, b = team.agents
    assert a.values is b.values
    assert a.decisions is not b.decisions and sum(a.decisions) > 0 and sum(b.decisions) > 0
    assert team.num_values() == a.num_values() > 0
    apart = train(team_of("coop"), seed=0, steps=800)
    assert apart.agents[0].values is not apart.agents[1].values
    assert apart.num_values() == apart.agents[0].num_values() + apart.agents[1].num_values()
    sd = team.state_dict()
    assert set(sd) == {"shared", "decisions", "own"} and len(sd["decisions"]) == 2
    assert all("values" not in own for own in sd["own"])  # the tables are kept once; "own": each agent's generator, counts


@pytest.mark.parametrize("kind,share", [("coop", False), ("selfish", False), ("coop", True)])
def test_state_dict_round_trip_through_torch_weights_only(kind, share):
    team = train(team_of(kind, share_tables=share), seed=2, steps=1500)
    buf = io.BytesIO()
    torch.save(team.state_dict(), buf)
    buf.seek(0)
    state = torch.load(buf, weights_only=True)
    fresh = team_of(kind, seed=99, share_tables=share)
    fresh.load_state_dict(state)
    if share:
        assert fresh.agents[0].values is fresh.agents[1].values
    for a, b in zip(team.agents, fresh.agents):
        assert tables(a) == tables(b)
        assert a.decisions == b.decisions
    for start in STARTS:
        assert greedy_steps(team, start) == greedy_steps(fresh, start)


# --------------------------------------------------------------------------- coordination


def test_coordination_task_is_solved_by_coop_not_by_selfish_nor_blind_coop():
    seeds, steps = range(5), 6000
    result = {}
    for name, make in (
        ("coop", lambda s: team_of("coop", seed=s)),
        ("selfish", lambda s: team_of("selfish", seed=s)),
        ("blind coop", lambda s: blind(team_of("coop", seed=s))),
        ("coop, same", lambda s: team_of("coop", seed=s, joint_context="same")),
    ):
        result[name] = [np.mean([greedy_steps(train(make(s), s, steps), st) for st in STARTS]) for s in seeds]
    coop, selfish, blinded = (float(np.mean(result[k])) for k in ("coop", "selfish", "blind coop"))
    # coop is (nearly) optimal on every seed; without the other's subtask a robot 1 must guess
    assert coop <= OPTIMAL + 1.5, result
    assert float(np.mean(result["coop, same"])) <= OPTIMAL + 1.5, result  # the count is all it needs here
    assert coop <= selfish - 2.5, result
    assert coop <= blinded - 2.5, result
    assert min(result["selfish"]) >= OPTIMAL  # the bound holds for all


@pytest.mark.parametrize("kind", ["coop", "selfish"])
def test_a_team_of_no_agents_is_a_clear_error(kind):
    with pytest.raises(ValueError, match="at least one agent"):
        maxq_team(trash_hierarchy(), 0, kind=kind)
