"""The gymnasium (one robot) and PettingZoo parallel (two robots) faces of the trash world."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.envs.registration import EnvSpec
from gymnasium.utils.env_checker import check_env
from pettingzoo.test import parallel_api_test

from deepmaxq.envs.trash import PICK, PUT, TrashEnv, TrashParallelEnv, TrashWorld
from deepmaxq.errors import EnvError

SPEC = EnvSpec("deepmaxq/Trash-v0", entry_point="deepmaxq.envs.trash.faces:TrashEnv")


def test_gymnasium_check_env_passes_without_warnings(capsys):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        # made from a spec (not registered) so that check_env also tries every render mode
        check_env(gym.make(SPEC, render_mode="ansi").unwrapped)
        check_env(TrashEnv(), skip_render_check=True)


def test_gymnasium_face_observations_index_the_model():
    env = TrashEnv(max_steps=None)
    assert env.observation_space == gym.spaces.Discrete(992)
    assert env.action_space == gym.spaces.Discrete(6)
    obs, info = env.reset(seed=0, options={"start": "standard"})
    assert env.decode(obs) == info["state"] == env.world.standard_start()
    rng = np.random.default_rng(0)
    for _ in range(300):
        a = int(rng.integers(6))
        [(p, s2, r, term)] = env.P[obs][a]
        obs, reward, terminated, truncated, info = env.step(a)
        assert (s2, r, term) == (obs, reward, terminated) and p == 1.0
        assert env.decode(obs) == info["state"] and env.encode(info["state"]) == obs
        if terminated:
            break
    assert env.start_states() == env.world.start_states()


def test_gymnasium_face_seeding_and_errors():
    env = TrashEnv()
    a = [env.reset(seed=7)[0] for _ in range(1)] + [env.reset()[0] for _ in range(4)]
    b = [env.reset(seed=7)[0] for _ in range(1)] + [env.reset()[0] for _ in range(4)]
    assert a == b
    env.reset(seed=0)
    with pytest.raises(EnvError, match="must be in"):
        env.step(6)
    with pytest.raises(EnvError, match="must be an int"):
        env.step(1.0)
    env.step(np.array(2))  # a 0-d integer array is an action too
    with pytest.raises(EnvError, match="render_mode"):
        TrashEnv(render_mode="rgb_array")
    with pytest.raises(EnvError, match="options"):
        env.reset(options=[1])
    obs, _ = env.reset(options={"start": (env.world.dump, 1, 3)})
    *_, terminated, truncated, info = env.step(PUT)
    assert terminated and not truncated
    assert env.render().splitlines()[-1].endswith("[goal]")


def test_pettingzoo_parallel_api_test_passes():
    parallel_api_test(TrashParallelEnv(seed=0), num_cycles=1000)
    parallel_api_test(TrashParallelEnv(seed=0, max_steps=30), num_cycles=100)  # truncation path
    parallel_api_test(TrashParallelEnv(n_robots=1, seed=0), num_cycles=200)


def test_pettingzoo_episode_to_the_goal():
    env = TrashParallelEnv(max_steps=None)
    w = env.world
    obs, infos = env.reset(seed=0, options={"start": (w.dump, w.T2, 1, 0)})
    assert env.agents == ["robot_0", "robot_1"]
    assert {a: tuple(o) for a, o in obs.items()} == {"robot_0": (w.dump, 1, 0), "robot_1": (w.T2, 2, 0)}
    assert all(env.decode(env.encode(o)) == tuple(o) for o in obs.values())
    obs, rew, term, trunc, info = env.step({"robot_0": PUT, "robot_1": PICK})
    assert {a: tuple(o) for a, o in obs.items()} == {"robot_0": (w.dump, 3, 2), "robot_1": (w.T2, 3, 1)}
    assert rew == {"robot_0": -1.0, "robot_1": -1.0}
    assert info["robot_0"]["events"] == frozenset({"put:T1"})
    assert info["robot_1"]["events"] == frozenset({"pick:T2"})
    assert not any(term.values()) and env.agents == ["robot_0", "robot_1"]
    np.testing.assert_array_equal(env.state(), [w.dump, w.T2, 3, 2])
    assert env.state() in env.state_space
    env.world.state = (w.dump, w.dump, 3, 2)  # teleport robot_1 to the Dump for the last Put
    obs, rew, term, trunc, info = env.step({"robot_0": 0, "robot_1": PUT})
    assert all(term.values()) and not any(trunc.values()) and env.agents == []
    with pytest.raises(EnvError, match="no live agents"):
        env.step({"robot_0": 0, "robot_1": 0})


def test_pettingzoo_bad_actions_and_spaces():
    env = TrashParallelEnv(seed=1)
    env.reset()
    for bad, message in [
        ({"robot_0": 0}, "missing"),
        ({"robot_0": 0, "robot_1": 0, "robot_2": 0}, "unknown"),
        ([0, 0], "dict"),
        ({"robot_0": 0, "robot_1": 9}, "robot_1"),
        ({"robot_0": "N", "robot_1": 0}, "robot_0"),
    ]:
        with pytest.raises(EnvError, match=message):
            env.step(bad)
    assert env.observation_space("robot_0") is env.observation_space("robot_0")
    assert env.observation_space("robot_1") == gym.spaces.MultiDiscrete([124, 4, 4])
    with pytest.raises(EnvError, match="unknown agent"):
        env.action_space("robot_7")


def test_pettingzoo_state_round_trips_an_episode():
    env = TrashParallelEnv(seed=3)
    env.reset(seed=3)
    for _ in range(5):
        env.step({a: 0 for a in env.agents})
    saved = env.get_state()
    first = [env.step({a: k % 6 for a in env.agents})[0] for k in range(20)]
    env.set_state(saved)
    again = [env.step({a: k % 6 for a in env.agents})[0] for k in range(20)]
    assert [[tuple(o) for o in x.values()] for x in first] == [[tuple(o) for o in x.values()] for x in again]


def test_pettingzoo_seeding_is_reproducible():
    def run():
        env = TrashParallelEnv(seed=None, max_steps=None)
        env.reset(seed=42)
        rng = np.random.default_rng(1)
        out = []
        for _ in range(100):
            obs, *_ = env.step({a: int(rng.integers(6)) for a in env.agents})
            out.append(tuple(tuple(o) for o in obs.values()))
        return out

    assert run() == run()


def test_faces_render_text(capsys):
    env = TrashParallelEnv(render_mode="ansi", seed=0)
    env.reset()
    assert "robot_1=B" in env.render()
    human = TrashEnv(render_mode="human")
    human.reset(seed=0)
    assert human.render() is None
    assert "robot_0=A" in capsys.readouterr().out
    assert isinstance(TrashWorld().render(), str)
