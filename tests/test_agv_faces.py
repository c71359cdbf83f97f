"""The PettingZoo AEC and gymnasium faces pass their libraries' own checkers."""

import warnings

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from pettingzoo.test import api_test

from deepmaxq.envs.agv.config import AGVConfig
from deepmaxq.envs.agv.faces import AGVAECEnv, AGVGymEnv
from deepmaxq.envs.agv.sim import FORWARD, LOAD1, WAIT
from deepmaxq.errors import EnvError


def test_pettingzoo_api_test():
    env = AGVAECEnv(AGVConfig(), horizon=40.0, seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "obs all zeros" / "MultiDiscrete" advice
        api_test(env, num_cycles=400)


def test_aec_turns_follow_the_simulator_and_truncate_at_the_horizon():
    env = AGVAECEnv(AGVConfig(), horizon=30.0, render_mode="ansi")
    env.reset(seed=3)
    assert env.agent_selection == "agv_0" and env.agents == [f"agv_{j}" for j in range(4)]
    rng = np.random.default_rng(0)
    order, steps = [], 0
    for agent in env.agent_iter(100_000):
        obs, rew, term, trunc, info = env.last()
        assert env.observation_space(agent).contains(obs) and not term
        if trunc:
            env.step(None)
            continue
        assert set(info) >= {"action_mask", "tau", "events", "discount", "time"}
        order.append(agent)
        env.step(int(rng.choice(np.flatnonzero(info["action_mask"]))))
        steps += 1
    assert env.agents == [] and steps > 100
    assert order[:4] == ["agv_0", "agv_1", "agv_2", "agv_3"]
    env.reset(seed=3)
    assert "machine 1" in env.render()
    with pytest.raises(EnvError, match="LOAD1 is illegal"):
        env.step(LOAD1)
    assert env.state().shape == (2 * 4 + 12,)


def test_aec_rewards_are_each_deciders_reward_and_accumulate_as_pettingzoo_does():
    """Only deciding AGVs are paid: after every step ``rewards`` holds each one's reward since
    its last decision and 0 for every other, and ``_cumulative_rewards`` is what pettingzoo's
    accumulation over every agent gives (the acting agent's reset to 0, then each reward
    added). Six AGVs, 2,000 s, some deliveries."""
    env = AGVAECEnv(AGVConfig(n_agvs=6), horizon=2000.0, seed=2)
    env.reset(seed=2)
    rng = np.random.default_rng(1)
    cumulative = dict(env._cumulative_rewards)
    paid = sum(env.rewards.values())
    for agent in env.agent_iter(100_000):
        obs, rew, term, trunc, info = env.last()
        if trunc:
            env.step(None)
            continue
        sim_step, deciders = env.sim.step, []

        def spy(actions, _step=sim_step):
            ds = _step(actions)
            deciders.extend(ds)
            return ds

        env.sim.step = spy
        legal = np.flatnonzero(info["action_mask"])  # the last legal action half the time: some deliveries
        env.step(int(legal[-1] if rng.random() < 0.5 else rng.choice(legal)))
        env.sim.step = sim_step
        expected = {a: 0.0 for a in env.agents}
        for d in deciders:
            expected[env.possible_agents[d.agent]] = float(d.reward)
        assert env.rewards == expected
        cumulative[agent] = 0.0
        for a, r in expected.items():
            cumulative[a] += r
        assert env._cumulative_rewards == pytest.approx(cumulative)
        paid += sum(expected.values())
    assert env.sim.delivered > 0 and paid > 0


def test_gymnasium_check_env():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "no spec, cannot test other render modes"
        check_env(AGVGymEnv(horizon=200.0, illegal_action="wait"))


def test_gym_single_agv_face():
    env = AGVGymEnv(AGVConfig(n_agvs=1), horizon=20.0, render_mode="ansi")
    obs, info = env.reset(seed=1)
    assert env.observation_space.contains(obs) and info["action_mask"].dtype == np.int8
    with pytest.raises(EnvError, match="LOAD1 is illegal"):
        env.step(LOAD1)
    with pytest.raises(EnvError, match="action must be an integer in 0..7"):
        env.step(9)
    trunc, n = False, 0
    while not trunc:
        obs, r, term, trunc, info = env.step(WAIT if n % 3 else FORWARD)
        assert not term and info["tau"] > 0
        n += 1
    assert env.sim.time == 20.0
    with pytest.raises(EnvError, match="truncated"):
        env.step(WAIT)
    w = AGVGymEnv(horizon=20.0, illegal_action="wait")
    w.reset(seed=0)
    _, _, _, _, info = w.step(LOAD1)
    assert info["illegal"] is True
    with pytest.raises(EnvError, match="n_agvs must be 1"):
        AGVGymEnv(AGVConfig())
    with pytest.raises(EnvError, match="illegal_action"):
        AGVGymEnv(illegal_action="ignore")
    assert "AGV 0" in env.render()
