"""Tabular MAXQ-Q: convergence to the exact solver (corridor, Taxi), Taxi optimality,
abstraction table sizes, seeded reproducibility, checkpoints, termination semantics."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from taxi_util import (
    CORRIDOR_STATES,
    STARTS,
    ck,
    corridor_hierarchy,
    corridor_model,
    cstate,
    cx,
    make_maxq,
    non_optimal_starts,
    rollout,
    taxi_P,
    taxi_solution,
    taxi_v_star,
    train_on_gym,
    train_on_model,
)

from deepmaxq.envs.taxi.hierarchy import N_STATES, taxi_hierarchy
from deepmaxq.exact.solver import solve
from deepmaxq.hierarchy import Child, Hierarchy, Primitive, Task
from deepmaxq.learners.maxq import EpsilonSchedule, MaxQQ
from state_util import state_diff

TAXI_STEPS = 30_000
TAXI_SEEDS = (0, 1, 2)


# ============================================================================ helpers


def greedy_entries(h: Hierarchy, sol, states):
    """(node, s, slot) for every composite node and non-terminal s, with the solver's choice."""
    for node in h.composites:
        for s in states:
            j = int(sol.policy[node.id][s])
            if j >= 0:
                yield node, s, node.slots[j]


def errors_vs_solver(agent: MaxQQ, sol, states) -> dict:
    """Learner minus solver for C, C~ at the solver's greedy Q node and for V, per entry."""
    out = {}
    for node, s, slot in greedy_entries(agent.h, sol, states):
        key = slot.key(s)
        out[(node.name, s, "C")] = agent.values.completion(node.id, slot.index, key) - sol.C[node.id][s, slot.index]
        out[(node.name, s, "C~")] = agent.values.completion_tilde(node.id, slot.index, key) - sol.Ct[node.id][s, slot.index]
        out[(node.name, s, "V")] = agent.value(node.name, s) - sol.value(node.name, s)
    return out


def learner_choice(agent: MaxQQ, node, s) -> int:
    was = agent.training
    agent.training = False
    best = agent._greedy(node.id, s, agent.h.depth[node.id], ())
    agent.training = was
    return best[0]


# ============================================================================ corridor


def test_deterministic_corridor_learner_equals_solver_exactly():
    P = corridor_model(slip=0.0)
    h = corridor_hierarchy()
    sol = solve(h, P, CORRIDOR_STATES, gamma=1.0)
    rng = np.random.default_rng(0)
    agent = MaxQQ(h, alpha=1.0, gamma=1.0, epsilon=EpsilonSchedule(1.0, 0.0, 300), rng=rng)
    train_on_model(agent, P, list(range(CORRIDOR_STATES)), 2000, rng)
    errs = errors_vs_solver(agent, sol, range(CORRIDOR_STATES))
    assert len(errs) == 3 * 20  # Root on 10 states, Fetch and Deliver on 5 each; C, C~, V
    worst = max(errs, key=lambda k: abs(errs[k]))
    assert abs(errs[worst]) < 1e-9, (worst, errs[worst])
    for node, s, slot in greedy_entries(h, sol, range(CORRIDOR_STATES)):
        assert learner_choice(agent, node, s) == slot.index, (node.name, s)
    # The pseudo-reward is in C~ only: loading at x = 0 from x = 1 costs -10 there.
    fetch = h.by_name["Fetch"]
    left = next(sl.index for sl in fetch.slots if sl.label == "L")
    assert agent.values.completion_tilde(fetch.id, left, cstate(1, 0)) == pytest.approx(-10.0)
    assert agent.values.completion(fetch.id, left, cstate(1, 0)) == pytest.approx(0.0)


def test_deterministic_corridor_discounted_learner_equals_solver_exactly():
    """gamma = 0.5: multi-step children (Root's Fetch spans several moves) must discount by
    gamma^N from every state of the child's execution (all-states updating)."""
    P = corridor_model(slip=0.0)
    h = corridor_hierarchy()
    sol = solve(h, P, CORRIDOR_STATES, gamma=0.5)
    rng = np.random.default_rng(1)
    agent = MaxQQ(h, alpha=1.0, gamma=0.5, epsilon=EpsilonSchedule(1.0, 0.0, 300), rng=rng)
    train_on_model(agent, P, list(range(CORRIDOR_STATES)), 2000, rng)
    errs = errors_vs_solver(agent, sol, range(CORRIDOR_STATES))
    worst = max(errs, key=lambda k: abs(errs[k]))
    assert abs(errs[worst]) < 1e-9, (worst, errs[worst])
    assert agent.completion("Root", cstate(1, 0), "Fetch") == pytest.approx(0.125 * 10.0)


def test_discount_passed_to_observe_overrides_gamma():
    P = corridor_model(slip=0.0)
    h = corridor_hierarchy()
    sol = solve(h, P, CORRIDOR_STATES, gamma=0.5)
    agent = MaxQQ(h, alpha=1.0, gamma=1.0, epsilon=EpsilonSchedule(1.0, 0.0, 300), rng=np.random.default_rng(2))
    rng = np.random.default_rng(2)
    for _ in range(2000):
        s = int(rng.integers(CORRIDOR_STATES))
        agent.reset()
        for _t in range(100):
            a = agent.act(s)
            _, s1, r, done = P[s][a][0]
            agent.observe(r, s1, done, discount=0.5)
            s = s1
            if done:
                break
    errs = errors_vs_solver(agent, sol, range(CORRIDOR_STATES))
    assert max(abs(e) for e in errs.values()) < 1e-9


def test_stochastic_corridor_learner_converges_to_solver():
    """Sampling from the slippery corridor with a decaying learning rate: C, C~ (the
    pseudo-rewarded Fetch) and V approach the solver's on every state the greedy policy can
    visit. Measured worst error over 8 seeds: 0.083; a learner that put the pseudo-reward
    into C, or dropped it from C~, would be off by >= 0.59 at (2,0) and 2.5 at (1,0)."""
    P = corridor_model(slip=0.2)
    h = corridor_hierarchy()
    sol = solve(h, P, CORRIDOR_STATES, gamma=1.0)
    rng = np.random.default_rng(0)
    agent = MaxQQ(h, alpha=0.1, gamma=1.0, epsilon=EpsilonSchedule(1.0, 0.0, 2000), rng=rng)

    def alpha(ep: int) -> float:
        return 0.1 if ep < 2000 else 0.02 if ep < 6000 else 0.005 if ep < 12000 else 0.001 if ep < 20000 else 0.0003

    train_on_model(agent, P, list(range(CORRIDOR_STATES)), 36_000, rng, alpha=alpha)
    errs = errors_vs_solver(agent, sol, range(CORRIDOR_STATES))
    worst = max(errs, key=lambda k: abs(errs[k]))
    assert abs(errs[worst]) < 0.15, (worst, errs[worst])
    for node, s, slot in greedy_entries(h, sol, range(CORRIDOR_STATES)):
        assert learner_choice(agent, node, s) == slot.index, (node.name, s)
    # C and C~ really differ at a greedy Q node here (not only at the unchosen ones).
    fetch = h.by_name["Fetch"]
    r = next(sl.index for sl in fetch.slots if sl.label == "R")
    s = cstate(1, 0)
    gap = agent.values.completion_tilde(fetch.id, r, s) - agent.values.completion(fetch.id, r, s)
    assert gap == pytest.approx(sol.Ct[fetch.id][s, r] - sol.C[fetch.id][s, r], abs=0.3)
    assert gap < -2.0


# ============================================================================ Taxi


@pytest.fixture(scope="module")
def taxi_agents():
    agents = {}
    for seed in TAXI_SEEDS:
        agent = make_maxq(seed)
        train_on_gym(agent, TAXI_STEPS, seed)
        agent.training = False
        agents[seed] = agent
    return agents


@pytest.mark.parametrize("seed", TAXI_SEEDS)
def test_taxi_greedy_policy_is_optimal_from_every_start(taxi_agents, seed):
    agent = taxi_agents[seed]
    assert non_optimal_starts(agent) == []
    v_star = taxi_v_star(1.0)
    assert np.mean([rollout(agent, taxi_P(), s)[0] for s in STARTS]) == pytest.approx(np.mean(v_star[STARTS]))


@pytest.mark.parametrize("seed", TAXI_SEEDS)
def test_taxi_root_value_close_to_v_star(taxi_agents, seed):
    agent, v_star = taxi_agents[seed], taxi_v_star(1.0)
    diff = np.array([agent.value("Root", s) - v_star[s] for s in STARTS])
    assert np.max(np.abs(diff)) < 0.1


@pytest.mark.parametrize("seed", TAXI_SEEDS)
def test_taxi_polled_execution_is_optimal_too(taxi_agents, seed):
    assert non_optimal_starts(taxi_agents[seed], polled=True) == []


def test_a_greedy_agent_set_polled_acts_as_act_polled_does(taxi_agents):
    """``agent.polled = True`` (what ``eval.polled`` sets) is ``act(obs, polled=True)`` at every
    call: the root is chosen again at every step; training ignores the attribute."""
    agent, P, s = taxi_agents[1], taxi_P(), STARTS[3]

    def root_entries(**kw) -> tuple[int, int, list]:
        agent.trace = []
        _, done, steps = rollout(agent, P, s, **kw)
        assert done
        entries = sum(1 for e in agent.trace if e[0] == "enter" and e[1] == 0)
        return entries, steps, agent.trace

    try:
        want = root_entries(polled=True)
        agent.polled = True
        assert root_entries() == want and want[0] == want[1] > 1  # the root entered at every step
        agent.polled = False
        assert root_entries()[0] == 1  # hierarchical: once
    finally:
        agent.trace, agent.polled = None, False
    fresh = make_maxq(0)
    fresh.polled = True
    fresh.act(STARTS[0])  # a learning agent runs its subtasks to their end: no error


def test_taxi_learner_matches_the_solver_along_greedy_decisions(taxi_agents):
    """Every decision the trained greedy policy takes from the 300 starts: its C equals the
    exact solver's C for the same child (alpha = 1 on a deterministic model: exact)."""
    agent, sol = taxi_agents[0], taxi_solution(1.0)
    P = taxi_P()
    checked = 0
    for s0 in STARTS:
        agent.reset()
        s = s0
        for _ in range(200):
            a = agent.act(s)
            for frame in agent.stack:
                if frame.child_start == agent.offset + len(agent.traj_s):  # chosen in s
                    slot = agent.h.nodes[frame.node].slots[frame.slot]
                    mine = agent.values.completion(frame.node, frame.slot, slot.key(s))
                    assert mine == pytest.approx(sol.C[frame.node][s, frame.slot], abs=1e-9)
                    checked += 1
            _, s1, r, done = P[s][a][0]
            agent.observe(r, s1, done)
            s = s1
            if done:
                break
    assert checked > 3000


def abstract_key_sets(h: Hierarchy) -> dict[str, set]:
    """Every key a Q node / primitive table can be asked to store: C(i, ., j) is updated at
    states where i runs and j can start; V(a) wherever a parent may run a."""
    keys: dict[str, set] = {}
    for node in h.composites:
        for slot in node.slots:
            keys[f"{node.name}/{slot.label}"] = {
                slot.key(s) for s in range(N_STATES) if not node.terminal(s) and h.nodes[slot.node(s)].can_start(s)
            }
    for prim in h.primitives:
        keys[f"V({prim.name})"] = {prim.key(s) for s in range(N_STATES)}
    return keys


def test_abstractions_give_dietterichs_table_sizes():
    h = taxi_hierarchy()
    sizes = {k: len(v) for k, v in abstract_key_sets(h).items()}
    for t in "RGYB":
        for move in ("North", "South", "East", "West"):
            assert sizes[f"Navigate({t})/{move}"] == 24  # every cell but t's own
            assert sizes[f"V({move})"] == 1
    assert sizes["Get/Navigate(source)"] == 4
    assert sizes["Get/Pickup"] == 100
    assert sizes["Root/Get"] == 12  # passenger at a landmark other than the destination
    assert sizes["Root/Put"] == 1
    assert sizes["Put/Navigate(destination)"] == 4
    assert sizes["Put/Putdown"] == 100
    assert sizes["V(Pickup)"] == 2 and sizes["V(Putdown)"] == 3
    assert sum(sizes.values()) == 614


@pytest.mark.parametrize("seed", TAXI_SEEDS)
def test_trained_tables_stay_within_dietterichs_bounds(taxi_agents, seed):
    agent = taxi_agents[seed]
    counts = agent.values.counts()
    bounds = {
        "Get/Navigate(source)": 4,
        "Get/Pickup": 100,
        "Root/Get": 16,
        "Root/Put": 1,
        "Put/Navigate(destination)": 4,
        "Put/Putdown": 100,
        "V(Pickup)": 2,
        "V(Putdown)": 3,
        "V(North)": 1,
        "V(South)": 1,
        "V(East)": 1,
        "V(West)": 1,
    }
    for t in "RGYB":
        for move in ("North", "South", "East", "West"):
            bounds[f"Navigate({t})/{move}"] = 25
    assert set(counts) == set(bounds)  # no pseudo-rewards on Taxi: no separate C~ tables
    for name, bound in bounds.items():
        assert 0 < counts[name] <= bound, name
    total = sum(counts.values())
    assert total == agent.num_values() <= 634
    # Stronger: every stored key is one the abstraction can produce where the task runs.
    possible = abstract_key_sets(agent.h)
    for node in agent.h.composites:
        for slot in node.slots:
            assert set(agent.values.C[node.id][slot.index]) <= possible[f"{node.name}/{slot.label}"]
    # The navigation tables are (nearly) full after 30k steps; flat Q's would be 3,000 values.
    assert sum(v for k, v in counts.items() if k.startswith("Navigate")) >= 350
    assert total < 3000 / 4


def test_seeded_runs_reproduce_bit_for_bit():
    a, b, c = make_maxq(7), make_maxq(7), make_maxq(8)
    ta, tb, tc = (train_on_gym(x, 6000, seed) for x, seed in ((a, 7), (b, 7), (c, 8)))
    assert ta == tb
    assert state_diff(a.state_dict(), b.state_dict()) is None
    assert a.decisions == b.decisions
    assert ta != tc and state_diff(a.state_dict(), c.state_dict()) is not None
    # Same env seed, different learner seed: the trajectory still differs.
    d = make_maxq(9)
    assert train_on_gym(d, 6000, 7) != ta


def test_checkpoint_round_trip_weights_only(taxi_agents, tmp_path):
    agent = taxi_agents[1]
    path = tmp_path / "maxq.pt"
    torch.save(agent.state_dict(), path)
    restored = make_maxq(123, hierarchy=taxi_hierarchy())
    restored.load_state_dict(torch.load(path, weights_only=True))
    assert state_diff(restored.state_dict(), agent.state_dict()) is None
    assert restored.values.counts() == agent.values.counts()
    restored.training = False
    P = taxi_P()
    for s in STARTS:
        assert restored.value("Root", s) == agent.value("Root", s)
        for polled in (False, True):
            ta, tb = [], []
            rollout(agent, P, s, polled=polled, trace=ta)
            rollout(restored, P, s, polled=polled, trace=tb)
            assert ta == tb


def test_restored_learner_keeps_training_identically(tmp_path):
    a = make_maxq(3)
    train_on_gym(a, 3000, 3)
    path = tmp_path / "mid.pt"
    torch.save(a.state_dict(), path)
    b = make_maxq(0)
    b.load_state_dict(torch.load(path, weights_only=True))
    b.rng.bit_generator.state = a.rng.bit_generator.state  # the run owns the generator
    assert b.decisions == a.decisions  # the per-node epsilon schedules resume where they were
    assert train_on_gym(a, 3000, 33) == train_on_gym(b, 3000, 33)
    assert state_diff(a.state_dict(), b.state_dict()) is None


def test_act_twice_and_polled_training_are_errors():
    agent = make_maxq(0)
    s = STARTS[0]
    agent.act(s)
    with pytest.raises(RuntimeError, match="twice"):
        agent.act(s)
    agent.reset()
    with pytest.raises(RuntimeError, match="polled"):
        agent.act(s, polled=True)


def test_epsilon_schedule_decays_per_node():
    sched = EpsilonSchedule(1.0, 0.1, 100)
    assert sched(0) == 1.0
    assert sched(100) == pytest.approx(0.1 + 0.9 / np.e)
    assert sched(10_000) == pytest.approx(0.1)
    agent = make_maxq(0)
    train_on_gym(agent, 500, 0)
    d = {agent.h.nodes[i].name: n for i, n in enumerate(agent.decisions) if n}
    assert {"Root", "Get"} <= set(d) and any(k.startswith("Navigate(") for k in d)
    assert all(not agent.h.nodes[i].primitive for i, n in enumerate(agent.decisions) if n)
    # Navigate nodes decide once per move; Root once per subtask.
    assert sum(n for k, n in d.items() if k.startswith("Navigate")) > 3 * d["Root"]


# ============================================================================ termination semantics
#
# A line 0..5, L/R cost -1, reaching 5 ends the episode.
#   Root -> A, R      A -> B, L   (A terminal on x == 2)      B -> R   (B terminal on x >= 4)
# From x = 0 Root runs A, A runs B; after two moves A's termination (x == 2) interrupts B.

LINE = 6
LINE_P = {
    s: {
        0: [(1.0, max(s - 1, 0), -1.0, False)],
        1: [(1.0, s + 1, -1.0, s + 1 == LINE - 1)] if s < LINE - 1 else [(1.0, s, 0.0, True)],
    }
    for s in range(LINE)
}


def line_hierarchy(a_terminal=lambda s: s == 2, a_ends_on=None, b_terminal=lambda s: s >= 4) -> Hierarchy:
    return Hierarchy(
        "Root",
        [
            Task("Root", ["A", "R"], terminal=lambda s: s == LINE - 1),
            Task("A", ["B", "L"], terminal=a_terminal, ends_on=a_ends_on),
            Task("B", ["R"], terminal=b_terminal),
            Primitive("L", 0, abstraction=lambda s: ()),
            Primitive("R", 1, abstraction=lambda s: ()),
        ],
    )


def line_agent(h: Hierarchy, init: float = 0.0, alpha: float = 1.0) -> MaxQQ:
    agent = MaxQQ(h, alpha=alpha, gamma=0.5, init=init, epsilon=EpsilonSchedule(0.0, 0.0, 1), rng=np.random.default_rng(0))
    agent.trace = []
    return agent


def table(agent: MaxQQ, task: str, child: str) -> dict:
    node = agent.h.by_name[task]
    slot = next(s for s in node.slots if s.label == child)
    return dict(agent.values.C[node.id][slot.index])


def test_ancestor_termination_interrupts_the_child():
    agent = line_agent(line_hierarchy())
    assert agent.act(0) == 1
    assert [e[2] for e in agent.trace] == ["Root", "A", "B", "R"]
    agent.observe(-1.0, 1, False)
    assert agent.act(1) == 1
    agent.trace.clear()
    agent.observe(-1.0, 2, False)  # A's T holds in 2: A ends, and B with it
    assert agent.trace == [("exit", 2, "B"), ("exit", 1, "A")]
    assert len(agent.stack) == 1 and agent.stack[0].slot == -1  # Root chooses again in 2
    # B did not reach its own terminal: its last move is a non-terminal sample,
    # C(B,1,R) <- gamma [V(R) + C(B,2,R)] = 0.5 * (-1 + 0).
    assert table(agent, "B", "R") == {0: -0.5, 1: -0.5}
    # A ended: C(A, s, B) <- 0 for both states of B's execution.
    assert table(agent, "A", "B") == {0: 0.0, 1: 0.0}
    # Root's child A ended after 2 moves; Root bootstraps from 2 (A cannot start there):
    # target V(R) + C(Root,2,R) = -1, discounted gamma^2 from 0 and gamma from 1.
    assert table(agent, "Root", "A") == {0: -0.25, 1: -0.5}
    # Next: Root can only run R in 2.
    assert agent.act(2) == 1 and agent.trace[-1] == ("act", 1, "R")


def test_event_termination_of_an_ancestor_interrupts_the_child():
    agent = line_agent(line_hierarchy(a_terminal=None, a_ends_on="checkpoint"))
    agent.act(0)
    agent.observe(-1.0, 1, False, events=frozenset({"other"}))  # not A's event: nothing ends
    assert len(agent.stack) == 3
    agent.act(1)
    agent.trace.clear()
    agent.observe(-1.0, 2, False, events=frozenset({"checkpoint"}))
    assert agent.trace == [("exit", 2, "B"), ("exit", 1, "A")]
    assert table(agent, "B", "R") == {0: -0.5, 1: -0.5}
    assert table(agent, "A", "B") == {0: 0.0, 1: 0.0}
    assert set(table(agent, "Root", "A")) == {0, 1}
    # An event never makes a task unavailable: Root may start A again in 2.
    assert agent.h.by_name["A"].can_start(2)


def test_truncation_updates_only_what_completed():
    agent = line_agent(line_hierarchy())
    agent.act(0)
    agent.observe(-1.0, 1, False, truncated=True)
    # The move completed: B learns (bootstrapping, a time limit is not a terminal state).
    assert table(agent, "B", "R") == {0: -0.5}
    # A and Root's children were cut mid-way: no update at all.
    assert table(agent, "A", "B") == {} and table(agent, "Root", "A") == {}
    assert agent.stack == [] and agent.traj_s == []
    # A fresh episode starts from Root.
    agent.reset()
    agent.trace.clear()
    agent.act(3)
    assert agent.trace[:2] == [("enter", 0, "Root"), ("enter", 1, "A")] and len(agent.stack) == 2


def test_truncation_on_the_step_a_child_ends():
    agent = line_agent(line_hierarchy())
    agent.act(3)  # Root -> A -> B -> R; B ends in 4
    agent.observe(-1.0, 4, False, truncated=True)
    assert table(agent, "B", "R") == {3: 0.0}  # B's terminal: target 0
    # B completed under A, which learns from it: gamma [V(L) + C(A,4,L)] = 0.5 * (0 + 0).
    assert table(agent, "A", "B") == {3: 0.0}
    assert table(agent, "Root", "A") == {}  # A itself was cut by the time limit
    assert agent.stack == []


def test_episode_termination_ends_every_task_with_target_zero():
    h = Hierarchy(
        "Root",
        [
            Task("Root", ["A"], terminal=lambda s: False),
            Task("A", ["B"], terminal=lambda s: False),
            Task("B", ["R"], terminal=lambda s: False),
            Primitive("R", 1, abstraction=lambda s: ()),
        ],
    )
    agent = line_agent(h, init=-7.0, alpha=0.5)
    agent.act(4)
    agent.trace.clear()
    agent.observe(-1.0, 5, True)
    assert agent.trace == [("exit", 2, "B"), ("exit", 1, "A"), ("exit", 0, "Root")]
    # C <- (1 - alpha) init + alpha * 0 at every level (not a bootstrap from state 5).
    for task, child in (("Root", "A"), ("A", "B"), ("B", "R")):
        assert table(agent, task, child) == {4: -3.5}
    assert agent.stack == [] and agent.traj_s == []


@pytest.mark.parametrize("episode_end", ["interrupt", "all"])
def test_the_roots_own_end_interrupts_unfinished_subtasks(episode_end):
    """Root's T holds where the episode ends, A's and B's do not (in a team: the other agent
    finished the job). ``interrupt``: A and B take no sample from that step, as at a time
    limit; ``all``: they end too, target 0. Root ends either way."""
    h = Hierarchy(
        "Root",
        [
            Task("Root", ["A"], terminal=lambda s: s == LINE - 1),
            Task("A", ["B"], terminal=lambda s: False),
            Task("B", ["R"], terminal=lambda s: False),
            Primitive("R", 1, abstraction=lambda s: ()),
        ],
    )
    agent = MaxQQ(h, alpha=0.5, gamma=0.5, init=-7.0, episode_end=episode_end,
                  epsilon=EpsilonSchedule(0.0, 0.0, 1), rng=np.random.default_rng(0))
    agent.act(4)
    agent.observe(-1.0, 5, True)
    assert table(agent, "Root", "A") == {4: -3.5}
    below = {} if episode_end == "interrupt" else {4: -3.5}
    assert table(agent, "A", "B") == below and table(agent, "B", "R") == below
    assert agent.stack == []


def go_hierarchy() -> Hierarchy:
    """Root -> Go(2) | Go(4) on the line; Go(t) moves R / L and ends on x == t."""
    return Hierarchy(
        "Root",
        [
            Task("Root", [Child("Go", param=2), Child("Go", param=4)], terminal=lambda s: s == LINE - 1),
            Task("Go", ["R", "L"], terminal=lambda s, t: s == t, params=(2, 4)),
            Primitive("L", 0, abstraction=lambda s: ()),
            Primitive("R", 1, abstraction=lambda s: ()),
        ],
    )


@pytest.mark.parametrize("all_goals", [True, False])
def test_all_goals_updating_gives_a_step_to_every_parameter_value(all_goals):
    agent = MaxQQ(go_hierarchy(), alpha=1.0, gamma=0.5, init=-7.0, all_goals=all_goals,
                  epsilon=EpsilonSchedule(0.0, 0.0, 1), rng=np.random.default_rng(0))
    assert agent.act(1) == 1  # Root -> Go(2) (first of equal values) -> R
    agent.observe(-1.0, 2, False)
    assert table(agent, "Go(2)", "R") == {1: 0.0}  # Go(2) ended in 2: target 0
    # Go(4) could run R in 1 and goes on in 2: gamma [V(R) + C(Go(4), 2, R)] = 0.5 (-1 - 7).
    assert table(agent, "Go(4)", "R") == ({1: -4.0} if all_goals else {})
    # In 4 Go(4) cannot run: Go(2)'s step from 4 is no sample for it.
    agent.reset()
    assert agent.act(4) == 1
    agent.observe(-1.0, 3, False)
    assert table(agent, "Go(2)", "R") == {1: 0.0, 4: 0.5 * (-1.0 - 7.0)}
    assert table(agent, "Go(4)", "R") == ({1: -4.0} if all_goals else {})


# ============================================================================ regressions: bugs found here


def test_value_of_a_task_in_its_terminal_state_is_zero():
    """Was a bug: ``MaxQQ.value(task, s)`` for s in T_task returned max_j V(j,s) + C(task,s,j)
    (-1 here, a move's cost) instead of 0, the value of a task that has ended (the exact
    solver reports 0)."""
    P = corridor_model(slip=0.0)
    h = corridor_hierarchy()
    sol = solve(h, P, CORRIDOR_STATES, gamma=1.0)
    rng = np.random.default_rng(0)
    agent = MaxQQ(h, alpha=1.0, gamma=1.0, epsilon=EpsilonSchedule(1.0, 0.0, 300), rng=rng)
    train_on_model(agent, P, list(range(CORRIDOR_STATES)), 500, rng)
    loaded = cstate(2, 1)  # Fetch is over once loaded
    assert sol.value("Fetch", loaded) == 0.0
    assert agent.value("Fetch", loaded) == 0.0


def test_pseudo_reward_at_the_episode_end_learner_and_solver_agree():
    """Was a bug (learner vs solver): when a primitive ended the episode (done), the learner
    paid the task's pseudo-reward R~_i(s') of the real successor s' into C~, while the
    solver sends every done transition to its absorbing state, where the pseudo-reward is 0.
    Here Deliver has R~ = +5 on (4,1) (the delivery cell) and the delivering Drop ends the
    episode: the learner's C~(Deliver, (4,1), Drop) was 5, the solver's 0. Both now pay no
    pseudo-reward on the episode's end."""
    P = corridor_model(slip=0.0)
    goal = cstate(4, 1)
    h = Hierarchy(
        "Root",
        [
            Task("Root", ["Fetch", "Deliver"], terminal=lambda s: False),
            Task("Fetch", ["L", "R"], terminal=lambda s: s >= 5),
            Task("Deliver", ["L", "R", "Drop"], terminal=lambda s: s < 5, pseudo_reward=lambda s: 5.0 if s == goal else 0.0),
            Primitive("L", 0, abstraction=lambda s: ()),
            Primitive("R", 1, abstraction=lambda s: ()),
            Primitive("Drop", 2, abstraction=lambda s: s == goal),
        ],
    )
    sol = solve(h, P, CORRIDOR_STATES, gamma=1.0)
    rng = np.random.default_rng(0)
    agent = MaxQQ(h, alpha=1.0, gamma=1.0, epsilon=EpsilonSchedule(1.0, 0.0, 300), rng=rng)
    train_on_model(agent, P, list(range(CORRIDOR_STATES)), 2000, rng)
    deliver = h.by_name["Deliver"]
    drop = next(s.index for s in deliver.slots if s.label == "Drop")
    assert agent.values.completion(deliver.id, drop, goal) == pytest.approx(sol.C[deliver.id][goal, drop])  # both 0
    assert agent.values.completion_tilde(deliver.id, drop, goal) == pytest.approx(sol.Ct[deliver.id][goal, drop])


def test_interrupted_child_learner_and_solver_agree_or_solver_refuses():
    """BUG (learner vs solver): the learner ends a child when an ancestor's termination
    holds (Dietterich's stack discipline; ``observe``: "the highest task whose termination
    holds ends, and every task below it"), but the solver's exit matrix of a child ignores
    its ancestors' terminal states: on the line, B started in 0 under A runs to x = 4 in
    the solver, so C(A, 0, B) = -2 (walk back to 2 with L) and V(A, 0) = -6, while the
    learner's B is cut at x = 2 and C(A, 0, B) = 0. Fix: in ``solve``, build each child's
    exit rows as used under parent i with the absorbing set T_child | T_i | T_ancestors of i
    (the ancestors' terminal masks depend on the path, so per (node, ancestor mask)), or
    raise HierarchyError naming the tasks when an ancestor's terminal state is reachable
    inside a child's execution."""
    h = line_hierarchy()
    try:
        sol = solve(h, LINE_P, LINE, gamma=1.0)
    except Exception as exc:  # refusing such a hierarchy is an acceptable fix
        assert "A" in str(exc) and "B" in str(exc)
        return
    rng = np.random.default_rng(0)
    agent = MaxQQ(h, alpha=1.0, gamma=1.0, epsilon=EpsilonSchedule(1.0, 0.0, 200), rng=rng)
    train_on_model(agent, LINE_P, [0, 1, 3], 3000, rng, cap=50)
    assert agent.completion("A", 0, "B") == 0.0  # what actually happens: A ends when B reaches 2
    assert sol.completion("A", 0, "B") == agent.completion("A", 0, "B")


def test_init_tilde_starts_only_the_pseudo_rewarded_c_tilde_tables_there():
    """init_tilde is the never-updated value of C~ in a task with a pseudo-reward (Fetch);
    C, and C~ where it aliases C (Root, Deliver), keep init; learning overwrites it."""
    h = corridor_hierarchy()
    agent = MaxQQ(h, alpha=1.0, init=0.0, init_tilde=7.0, epsilon=EpsilonSchedule(0.0, 0.0, 1), rng=np.random.default_rng(0))
    fetch, root = h.by_name["Fetch"], h.by_name["Root"]
    s = cstate(2, 0)
    for slot in fetch.slots:
        assert agent.values.completion_tilde(fetch.id, slot.index, s) == 7.0
        assert agent.values.completion(fetch.id, slot.index, s) == 0.0
    for slot in root.slots:
        assert agent.values.completion_tilde(root.id, slot.index, slot.key(s)) == 0.0
    # Fetch's greedy choice reads the optimistic C~: V(L) = V(R) = 0, so both are worth 7 (L first)
    assert agent._greedy(fetch.id, s, 1, ())[0] == 0
    P = corridor_model(slip=0.0)
    train_on_model(agent, P, list(range(CORRIDOR_STATES)), 300, np.random.default_rng(1))
    left = next(sl.index for sl in fetch.slots if sl.label == "L")
    assert agent.values.completion_tilde(fetch.id, left, cstate(1, 0)) == pytest.approx(-10.0)  # learned


def test_init_tilde_from_pseudo_rewards_is_the_largest_the_task_has_paid():
    """init_tilde="pseudo_reward": an untried C~ entry of a task with a pseudo-reward starts at
    init until the task pays one, then at the largest it has paid (Fetch pays 6 on ending at
    the corridor's end x = 0, else 0); tasks whose C~ aliases C keep init; checkpoints keep it."""
    h = corridor_hierarchy(pseudo=6.0)
    fetch, root = h.by_name["Fetch"], h.by_name["Root"]

    def make():
        return MaxQQ(h, alpha=1.0, init_tilde="pseudo_reward", epsilon=EpsilonSchedule(1.0, 0.0, 300),
                     rng=np.random.default_rng(0))

    agent = make()
    untried = ("never", "seen")
    assert agent.values.completion_tilde(fetch.id, 0, untried) == 0.0
    P = corridor_model(slip=0.0)
    train_on_model(agent, P, list(range(CORRIDOR_STATES)), 500, np.random.default_rng(1))
    assert agent.values.completion_tilde(fetch.id, 0, untried) == 6.0
    assert agent.values.completion(fetch.id, 0, untried) == 0.0
    assert agent.values.completion_tilde(root.id, 0, untried) == 0.0
    again = make()
    again.load_state_dict(agent.state_dict())
    assert again.values.completion_tilde(fetch.id, 0, untried) == 6.0
    with pytest.raises(ValueError, match="pseudo_reward"):
        MaxQQ(h, init_tilde="largest")


def test_root_average_is_an_exponential_average_the_greedy_policy_reads():
    """root_average keeps, per entry of Root's C, the exponential average of its values over
    its updates; learning is unchanged (the same tables as without it), the greedy policy
    (training=False) reads the average, the learning policy the values; checkpoints keep it."""
    h = corridor_hierarchy()
    root = h.by_name["Root"]
    agents = [MaxQQ(h, alpha=0.5, root_average=ra, epsilon=EpsilonSchedule(0.3, 0.3, 1), rng=np.random.default_rng(0))
              for ra in (None, 0.2)]
    history: dict = {}

    class Recording(dict):  # every value written into Root's C, in order, per (slot, key)
        def __init__(self, slot):
            super().__init__()
            self.slot = slot

        def __setitem__(self, key, value):
            history.setdefault((self.slot, key), []).append(value)
            super().__setitem__(key, value)

    averaged = agents[1]
    for slot in root.slots:
        averaged.values.C[root.id][slot.index] = Recording(slot.index)  # Ct aliases C at Root
    P = corridor_model(slip=0.2)
    for agent in agents:
        train_on_model(agent, P, list(range(CORRIDOR_STATES)), 200, np.random.default_rng(1))
    assert state_diff(agents[0].values.state_dict()["C"], averaged.values.state_dict()["C"]) is None
    assert len(history) >= 2 and max(len(v) for v in history.values()) > 20
    for (slot, key), written in history.items():
        expected = written[0]
        for c in written[1:]:
            expected += 0.2 * (c - expected)
        assert averaged.values.avg[slot][key] == pytest.approx(expected, abs=1e-12)
    # the greedy policy reads the average, the learning policy the values
    s = cstate(2, 0)  # only Fetch can start
    fetch = next(sl for sl in root.slots if sl.label == "Fetch")
    averaged.values.C[root.id][fetch.index][fetch.key(s)] = -100.0
    averaged.values.avg[fetch.index][fetch.key(s)] = 100.0
    v_fetch = averaged._evaluate(fetch.node(s), s, 1, ())
    averaged.training = True
    assert averaged._greedy(root.id, s, 0, ())[4] == -100.0
    assert averaged.value("Root", s) == pytest.approx(v_fetch - 100.0)
    averaged.training = False
    assert averaged._greedy(root.id, s, 0, ())[4] == 100.0
    assert averaged.value("Root", s) == pytest.approx(v_fetch + 100.0)
    copy = MaxQQ(h, root_average=0.2)
    copy.values.load_state_dict(averaged.values.state_dict())
    assert copy.values.avg == averaged.values.avg
    with pytest.raises(ValueError, match="root_average"):
        MaxQQ(h, root_average=0.0)


# ============================================================================ value backend


def test_the_stack_machine_hands_every_sample_to_its_backend():
    """MaxQQ decides what is learned, its backend how: one leaf sample per training step with
    the primitive's abstracted key and reward; one SMDP sample per child that ended, with the
    visited states' keys newest first and their discounts gamma^1, gamma^2, ..., R~ where the
    task ended and None where it goes on; ``after_observe`` once per training step. A backend
    that records and passes everything on gives the tables of the default one."""
    from deepmaxq.learners.maxq import TabularBackend
    from deepmaxq.values.tabular import TabularValues

    h = corridor_hierarchy(pseudo=-10.0)
    gamma = 0.9

    class Recording(TabularBackend):
        def __init__(self):
            super().__init__(TabularValues(h), alpha=0.5)
            self.leaves, self.smdp, self.steps = [], [], 0

        def leaf_sample(self, prim, key, reward):
            self.leaves.append((prim, key, reward))
            super().leaf_sample(prim, key, reward)

        def smdp_sample(self, nid, slot, depth, visited, s1, ctx_end, pseudo):
            visited = list(visited)
            self.smdp.append((nid, slot, depth, visited, s1, pseudo))
            super().smdp_sample(nid, slot, depth, visited, s1, ctx_end, pseudo)

        def after_observe(self):
            self.steps += 1

    def make(**kw):
        return MaxQQ(h, gamma=gamma, epsilon=EpsilonSchedule(1.0, 0.1, 50), rng=np.random.default_rng(4), **kw)

    plain, rec = make(alpha=0.5), make(backend=Recording())
    P = corridor_model(slip=0.2)
    steps = train_on_model(plain, P, list(range(5)), 40, np.random.default_rng(1))
    assert train_on_model(rec, P, list(range(5)), 40, np.random.default_rng(1)) == steps
    b = rec.backend
    assert state_diff(plain.values.state_dict(), rec.values.state_dict()) is None
    assert len(b.leaves) == b.steps == steps
    drop = h.by_name["Drop"].id
    assert all(key in ((True, False) if prim == drop else ((),)) for prim, key, _ in b.leaves)  # the V abstractions
    assert {r for _, _, r in b.leaves} <= {-1.0, -5.0, 10.0}
    fetch, root = h.by_name["Fetch"].id, h.root
    seen = set()
    for nid, slot, depth, visited, s1, pseudo in b.smdp:
        assert depth == h.depth[nid]
        assert [g for _, g in visited] == pytest.approx([gamma ** (k + 1) for k in range(len(visited))])
        if nid == fetch:
            assert len(visited) == 1  # a primitive child: one state
            ended = ck(s1) == 1
            assert (pseudo is not None) == ended
            if ended:
                assert pseudo == (-10.0 if cx(s1) == 0 else 0.0)
        seen.add((nid == root, pseudo is None, len(visited) > 1))
    assert {(True, True, True), (False, False, False), (False, True, False)} <= seen
    rec.training = False  # greedy: no samples
    n = len(b.leaves)
    rollout(rec, P, cstate(2, 0), cap=20, rng=np.random.default_rng(0))
    assert len(b.leaves) == n and b.steps == steps


def test_a_backend_owns_the_tabular_options():
    from deepmaxq.learners.maxq import TabularBackend
    from deepmaxq.values.tabular import TabularValues

    h = corridor_hierarchy()
    with pytest.raises(ValueError, match="backend"):
        MaxQQ(h, alpha=0.5, backend=TabularBackend(TabularValues(h)))
    agent = MaxQQ(h, backend=TabularBackend(TabularValues(h), alpha=0.5, leaf_alpha="mean"))
    assert agent.alpha == 0.5 and agent.backend.leaf_alpha == "mean"
    agent.alpha = 0.1  # a schedule sets the backend's rate
    assert agent.backend.alpha == 0.1
    assert agent.metrics() == {}
