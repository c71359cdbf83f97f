"""The one agent contract: a greedy agent is a plain policy; observations may be ndarrays."""

import json
from pathlib import Path

import numpy as np
import pytest

import deepmaxq
from deepmaxq import FlatQ, Hierarchy, MaxQQ, Primitive, Task
from deepmaxq.learners.base import Learner, hashable

CONFIGS = Path(__file__).resolve().parent.parent / "configs"
NO_TB = ["logger.tensorboard=false", "checkpoint.every=null"]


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
    f = hashable(np.array([0.5, 1.0], dtype=np.float32))
    assert f == (0.5, 1.0) and all(type(x) is float for x in f)
    m = hashable(np.array([[1, 2], [3, 4]], dtype=np.int8))
    assert m == ((1, 2), (3, 4)) and type(m[1][0]) is int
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


# --------------------------------------------------------------------------- trained agents in plain loops


def _train(tmp_path, config: str, *overrides: str):
    cfg = deepmaxq.load_config(CONFIGS / config, [*overrides, *NO_TB])
    deepmaxq.train(cfg, tmp_path / "run", progress=False)
    return deepmaxq.load(tmp_path / "run")


def test_loaded_taxi_agent_is_optimal_from_all_300_starts_without_observe(tmp_path):
    import gymnasium as gym

    from deepmaxq.envs.taxi.hierarchy import start_states

    agent = _train(tmp_path, "taxi_maxq.yaml", "budget.steps=15000", "eval.every=15000")
    env = gym.make("Taxi-v4")
    returns = []
    for i, s in enumerate(start_states()):
        env.reset(seed=i)
        env.unwrapped.s = s
        obs, ret, done = s, 0.0, False
        agent.reset()
        while not done:
            obs, r, term, trunc, _ = env.step(agent.act(obs))
            ret += r
            done = term or trunc
        returns.append(ret)
    assert len(returns) == 300 and round(float(np.mean(returns)), 2) == 7.93


def test_loaded_trash_team_collects_through_the_pettingzoo_face_without_observe(tmp_path):
    from deepmaxq.envs.trash import TrashParallelEnv

    team = _train(tmp_path, "trash_coop.yaml", "budget.steps=60000", "eval.every=60000")
    env = TrashParallelEnv(max_steps=300)
    finished = 0
    for seed in range(10):
        obs, _ = env.reset(seed=seed)  # a dict of ndarrays
        team.reset()
        while env.agents:
            obs, rew, term, trunc, info = env.step(team.act(obs))
        finished += all(term.values())
    assert finished >= 8


def test_loaded_agv_team_runs_through_the_aec_face_on_ndarray_observations(tmp_path):
    """AGV subtasks end on events, so the greedy team observes (``events=``) without learning;
    the plain loop delivers exactly what the project's own evaluation counts."""
    from deepmaxq.envs.agv import AGVAECEnv, AGVConfig

    team = _train(tmp_path, "agv_coop.yaml", "budget.sim_time=2000", "eval.every=2000", "eval.horizon=500")
    expected = json.loads((tmp_path / "run" / "summary.json").read_text())["eval"]
    env = AGVAECEnv(AGVConfig(), horizon=500.0, seed=deepmaxq.EVAL_SEED + 0)
    env.reset()
    acted = set()
    for name in env.agent_iter():
        obs, r, term, trunc, info = env.last()
        agent = team.agents[env.possible_agents.index(name)]
        assert isinstance(obs, np.ndarray)
        if name in acted:
            agent.observe(r, obs, term, trunc, discount=info["discount"], events=info["events"])
        acted.add(name)
        env.step(None if term or trunc else agent.act(obs))
    assert env.sim.delivered == expected["delivered"] > 0
