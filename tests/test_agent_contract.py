"""The one agent contract: a greedy agent is a plain policy; observations may be ndarrays."""

import numpy as np
import pytest

from deepmaxq import FlatQ, Hierarchy, MaxQQ, Primitive, Task
from deepmaxq.learners.base import Learner, hashable


def corridor():
    """Walk right from 0 to 3 along a corridor; Root ends at 3. States are 1-element arrays."""
    at_end = lambda s: s[0] == 3  # noqa: E731
    return Hierarchy("Root", [
        Task("Root", ["Walk"], terminal=at_end),
        Task("Walk", ["Left", "Right"], terminal=at_end),
        Primitive("Left", -1, abstraction=lambda s: ()),
        Primitive("Right", +1, abstraction=lambda s: ()),
    ])


def test_hashable_turns_arrays_and_lists_into_python_tuples():
    h = hashable(np.array([1, 2], dtype=np.int64))
    assert h == (1, 2) and all(type(x) is int for x in h)
    assert hashable(np.int64(4)) == 4 and type(hashable(np.int64(4))) is int
    assert hashable(np.array(7)) == 7
    assert hashable([1, [2, np.int32(3)]]) == (1, (2, 3))
    assert hashable((1, 2)) == (1, 2) and hashable(5) == 5


@pytest.mark.parametrize("make", [lambda: MaxQQ(corridor(), rng=np.random.default_rng(0)), lambda: FlatQ([-1, 1])])
def test_learners_implement_the_contract(make):
    assert isinstance(make(), Learner)


def test_greedy_maxq_acts_in_a_plain_loop_on_ndarray_observations():
    agent = MaxQQ(corridor(), alpha=1.0, rng=np.random.default_rng(0))
    for _ in range(30):  # learn: Right costs nothing more than Left, but ends the episode sooner
        agent.reset()
        s = 0
        while s != 3:
            a = agent.act(np.array([s]))
            s = max(0, s + a)
            agent.observe(-1.0, np.array([s]), s == 3)
    agent.training = False
    agent.reset()
    s, steps = 0, 0
    while s != 3 and steps < 20:
        s = max(0, s + agent.act(np.array([s])))  # no observe between two acts
        steps += 1
    assert s == 3 and steps == 3


def test_learning_agent_refuses_act_twice():
    agent = MaxQQ(corridor(), rng=np.random.default_rng(0))
    agent.act(np.array([0]))
    with pytest.raises(RuntimeError, match="observe"):
        agent.act(np.array([1]))
