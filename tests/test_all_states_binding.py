"""All-states updating keys a visited state by the child that actually ran: where a state-bound
parameter (here the target) changed while the child ran, the states that bind the Q node to
another child take no sample of this one; checked against the exact solver."""

import numpy as np
import pytest
from taxi_util import train_on_model

from deepmaxq import Child, Hierarchy, MaxQQ, Primitive, Task, solve
from deepmaxq.learners.maxq import EpsilonSchedule

N, FLIP = 5, 0.25  # cells 0..4; each step the target flips with probability FLIP
END = (0, N - 1)  # the target's cell: 0 (left) or N-1 (right)


def pos(s):
    return s // 2


def tgt(s):
    return s % 2


def model():
    """P[s][a]: move left (0) or right (1), then the target flips with probability FLIP; the
    episode ends when the agent stands on the target's cell."""
    P = {}
    for s in range(2 * N):
        P[s] = {}
        for a in (0, 1):
            x = min(N - 1, max(0, pos(s) + (1 if a else -1)))
            P[s][a] = [(p, 2 * x + t, -1.0, x == END[t]) for p, t in ((1 - FLIP, tgt(s)), (FLIP, 1 - tgt(s)))]
    return P


def hierarchy():
    return Hierarchy("Root", [
        Task("Root", [Child("Go", param=tgt)], terminal=lambda s: pos(s) == END[tgt(s)]),
        Task("Go", ["Left", "Right"], params=[0, 1],
             terminal=lambda s, t: pos(s) in (END[t], END[tgt(s)])),
        Primitive("Left", 0, abstraction=lambda s: ()),
        Primitive("Right", 1, abstraction=lambda s: ()),
    ])


def trained(episodes: int) -> tuple:
    h, P = hierarchy(), model()
    starts = [s for s in range(2 * N) if pos(s) != END[tgt(s)]]
    agent = MaxQQ(h, alpha=1.0, epsilon=EpsilonSchedule(1.0, 0.0, 30000), rng=np.random.default_rng(0))
    train_on_model(agent, P, starts, episodes, np.random.default_rng(1), cap=60, alpha=lambda ep: 1.0 / (1 + ep / 200) ** 0.7)
    return h, solve(h, P, 2 * N), agent, starts


@pytest.mark.slow
def test_completion_of_a_state_bound_child_matches_the_exact_solver():
    h, sol, agent, starts = trained(100_000)
    err = [abs(agent.completion("Root", s, "Go(tgt)") - sol.C[h.root][s, 0]) for s in starts]
    # with the samples of Go(L) written into states that bind Go(R) (and back) the mean error is 0.29
    assert np.mean(err) < 0.2, err


def test_a_state_that_binds_another_child_takes_no_sample():
    """One scripted execution of Go(L) during which the target flips to R: Root's completion
    is learned at the states that bind Go(L) and left alone at the one that binds Go(R)."""
    h = hierarchy()
    agent = MaxQQ(h, alpha=1.0, epsilon=EpsilonSchedule(0.0, 0.0, 1), rng=np.random.default_rng(0))
    agent.values.V[h.by_name["Right"].id][()] = -100.0  # the greedy Go always moves left
    agent.reset()
    # (pos 3, L) -> Left -> (2, L) -> Left -> (1, R) [flip] -> Left -> (0, R): Go(L) ends at cell 0
    path = [(3, 0), (2, 0), (1, 1), (0, 1)]
    for (x, t), (x1, t1) in zip(path, path[1:]):
        assert agent.act(2 * x + t) == 0
        agent.observe(-1.0, 2 * x1 + t1, False)
    C = agent.values.C[h.root][0]
    assert set(C) == {2 * 3 + 0, 2 * 2 + 0}  # the state (1, R) binds Go(R): no sample of Go(L)
