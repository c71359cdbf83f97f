"""``deepmaxq.torchrl.policy``: a trained agent as a TensorDictModule in ``env.rollout`` and collectors.

The reference everywhere is the project's plain loop, ``agent.reset(); env.step(agent.act(obs))``
on gymnasium Taxi-v4, and its greedy evaluation over the 300 start states (``deepmaxq.evaluate``).
"""

from __future__ import annotations

import copy
import functools
import subprocess
import sys

import gymnasium as gym
import pytest
import torch
from tensordict import TensorDict
from torchrl.collectors import Collector
from torchrl.data import OneHot
from torchrl.envs import GymEnv, InitTracker, SerialEnv, TransformedEnv

import deepmaxq
import deepmaxq.torchrl
from deepmaxq.envs.taxi.hierarchy import start_states
from deepmaxq.learners.multi import Team

CAP = 200  # Taxi-v4's TimeLimit
OVERRIDES = ["eval.every=1000000", "logger.tensorboard=false"]


@pytest.fixture(scope="module")
def maxq_run(tmp_path_factory):
    run = tmp_path_factory.mktemp("taxi") / "maxq"
    deepmaxq.train(deepmaxq.load_config("configs/taxi_maxq.yaml", ["budget.steps=15000", *OVERRIDES]), out=run)
    return run


@pytest.fixture(scope="module")
def flat_run(tmp_path_factory):
    run = tmp_path_factory.mktemp("taxi") / "flat"
    deepmaxq.train(deepmaxq.load_config("configs/taxi_flat_q.yaml", OVERRIDES), out=run)
    return run


def taxi(**kwargs) -> TransformedEnv:
    return TransformedEnv(GymEnv("Taxi-v4", **kwargs), InitTracker())


def plain_loop(agent, env: gym.Env, obs) -> tuple[float, list[int]]:
    """The project's plain loop from ``obs`` (the env already reset there): return and actions."""
    agent.reset()
    ret, actions = 0.0, []
    while True:
        a = agent.act(obs)
        actions.append(int(a))
        obs, r, term, trunc, _ = env.step(a)
        ret += r
        if term or trunc:
            return ret, actions


def ints(td: TensorDict, key, onehot: bool = True) -> list[int]:
    """A one-hot (GymEnv's default) or categorical Taxi entry as ints, one per step."""
    x = td[key]
    return (x.argmax(-1) if onehot else x).reshape(-1).tolist()


@pytest.mark.parametrize("categorical", [False, True])
def test_rollout_equals_the_plain_loop_on_20_seeds(maxq_run, categorical):
    agent = deepmaxq.load(maxq_run)
    env = taxi(categorical_action_encoding=categorical)
    actor = deepmaxq.torchrl.policy(agent, env=env)
    ref, gym_env = deepmaxq.load(maxq_run), gym.make("Taxi-v4")
    for seed in range(20):
        obs, _ = gym_env.reset(seed=seed)
        want, want_actions = plain_loop(ref, gym_env, obs)
        td0 = env.reset(seed=seed)
        assert ints(td0, "observation", not categorical) == [obs]  # both start from the same state
        td = env.rollout(CAP, actor, tensordict=td0, auto_reset=False)
        assert td["next", "reward"].sum().item() == want  # exact: integer rewards
        assert ints(td, "action", not categorical) == want_actions
        assert td["next", "done"][-1].item()


def test_set_seed_then_rollout_equals_the_plain_loop(maxq_run):
    """``env.set_seed(k)`` resets with seed k; ``rollout`` resets again: gym's second episode after seed k."""
    agent, ref, gym_env = deepmaxq.load(maxq_run), deepmaxq.load(maxq_run), gym.make("Taxi-v4")
    env = taxi()
    actor = deepmaxq.torchrl.policy(agent, env=env)
    for seed in range(5):
        gym_env.reset(seed=seed)
        obs, _ = gym_env.reset()
        env.set_seed(seed)
        td = env.rollout(CAP, actor)
        assert ints(td[:1], "observation") == [obs]
        assert td["next", "reward"].sum().item() == plain_loop(ref, gym_env, obs)[0]


def rollout_from(env: TransformedEnv, actor, state: int) -> float:
    """Return of ``actor`` from Taxi state ``state``, set in the gym env under the TorchRL one."""
    td = env.reset()
    env.base_env._env.unwrapped.s = state
    td["observation"] = env.observation_spec["observation"].encode(state)
    td = env.rollout(CAP, actor, tensordict=td, auto_reset=False)
    return td["next", "reward"].sum().item()


@pytest.mark.parametrize("run", ["maxq_run", "flat_run"])
def test_mean_over_the_300_start_states_is_the_projects_greedy_evaluation(run, request):
    run = request.getfixturevalue(run)
    env = taxi()
    actor = deepmaxq.torchrl.policy(deepmaxq.load(run), env=env)
    returns = [rollout_from(env, actor, s) for s in start_states()]
    mean = sum(returns) / len(returns)
    assert mean == pytest.approx(7.93, abs=1e-9)  # the optimum
    assert mean == pytest.approx(deepmaxq.evaluate(run)["mean_return"], abs=1e-9)


def test_is_init_resets_the_task_stack(maxq_run):
    """Mid-episode, a new state without is_init continues the old stack; with is_init it starts afresh."""
    agent, ref = deepmaxq.load(maxq_run), deepmaxq.load(maxq_run)
    actor = deepmaxq.torchrl.policy(agent, env=taxi())

    def call(state: int, init: bool) -> int:
        td = TensorDict(observation=torch.nn.functional.one_hot(torch.tensor(state), 500), is_init=torch.tensor([init]))
        return int(actor(td)["action"].argmax())

    def fresh(state: int) -> int:
        ref.reset()
        return ref.act(state)

    starts, differ = start_states(), 0
    for s0, s1 in zip(starts, starts[7:] + starts[:7]):
        call(s0, True)
        stale = copy.deepcopy(agent)  # an episode under way from s0, its stack set
        stale_action = stale.act(s1)
        assert call(s1, True) == fresh(s1)  # is_init: the agent was reset, as in a plain loop
        call(s0, True)
        assert call(s1, False) == stale_action  # no is_init: the episode (and stack) goes on
        differ += stale_action != fresh(s1)
    assert differ > 0  # there are states where the stale stack acts differently: the reset matters


def segments_match_plain_loop(td: TensorDict, ref) -> int:
    """Every step of ``td`` (one env, time along dim 0) is what ``ref`` chooses in a plain loop
    restarted at each is_init. Returns the number of episode starts seen."""
    obs, actions, inits = ints(td, "observation"), ints(td, "action"), td["is_init"].reshape(-1).tolist()
    starts = 0
    for o, a, init in zip(obs, actions, inits):
        if init:
            ref.reset()
            starts += 1
        assert ref.act(o) == a
    return starts


def test_collector_runs_the_policy_over_episodes(maxq_run):
    env = taxi()
    actor = deepmaxq.torchrl.policy(deepmaxq.load(maxq_run), env=env)
    collector = Collector(taxi, actor, frames_per_batch=100, total_frames=300)
    ref, frames, starts, delivered = deepmaxq.load(maxq_run), 0, 0, 0
    ref.reset()
    for batch in collector:
        frames += batch.numel()
        if not batch["is_init"][0]:  # an episode carried over from the previous batch
            batch = batch[int(batch["is_init"].reshape(-1).nonzero()[0]):]
        starts += segments_match_plain_loop(batch, ref)
        delivered += int((batch["next", "reward"] == 20).sum())
    collector.shutdown()
    assert frames == 300
    assert starts >= 15 and delivered >= 15  # the optimal policy delivers in at most ~20 steps


def test_batched_env_keeps_one_task_stack_per_env(maxq_run):
    env = TransformedEnv(SerialEnv(3, functools.partial(GymEnv, "Taxi-v4")), InitTracker())
    agent = deepmaxq.load(maxq_run)
    actor = deepmaxq.torchrl.policy(agent, env=env)
    env.set_seed(0)
    td = env.rollout(120, actor, break_when_any_done=False)
    assert td.batch_size == (3, 120)
    for i in range(3):
        assert segments_match_plain_loop(td[i], deepmaxq.load(maxq_run)) >= 6
        done = td[i]["next", "done"].reshape(-1).nonzero().reshape(-1).tolist()
        assert all(td[i]["next", "reward"][j].item() == 20 for j in done)  # every episode delivered
    # the batch size is fixed once the episodes started
    with pytest.raises(RuntimeError, match="episode start was seen"):
        actor(env.reset()[:2].set("is_init", torch.zeros(2, 1, dtype=torch.bool)))


def test_a_team_acts_per_agent_along_the_agent_dimension(maxq_run):
    """A Team reads one observation per agent (the dimension after the batch) and writes one action each."""
    team = Team([deepmaxq.load(maxq_run), deepmaxq.load(maxq_run)])
    team.training = False
    actor = deepmaxq.torchrl.policy(
        team, in_key=("agents", "observation"), out_key=("agents", "action"),
        observation_spec=OneHot(500, shape=(2, 500)), action_spec=OneHot(6, shape=(2, 6)),
    )
    ref = Team([deepmaxq.load(maxq_run), deepmaxq.load(maxq_run)])
    ref.training = False
    states = torch.tensor([[start_states()[5], start_states()[200]], [start_states()[17], start_states()[99]]])
    for step, init in enumerate([True, False, False]):
        td = TensorDict(
            {("agents", "observation"): torch.nn.functional.one_hot(states, 500), "is_init": torch.full((2, 1), init)},
            batch_size=[2],
        )
        out = actor(td)["agents", "action"]
        assert out.shape == (2, 2, 6)
        for b in range(2):  # each env of the batch has its own team episode: replay it alone
            r = copy.deepcopy(ref)
            r.reset()
            for _ in range(step + 1):
                want = r.act(states[b].tolist())
            assert out[b].long().argmax(-1).tolist() == want


def test_refusals_name_the_fix(maxq_run, tmp_path):
    agent = deepmaxq.load(maxq_run)
    agent.training = True
    with pytest.raises(ValueError, match="greedy agent"):
        deepmaxq.torchrl.policy(agent)
    agent.training = False
    actor = deepmaxq.torchrl.policy(agent, env=taxi())
    with pytest.raises(KeyError, match=r"InitTracker\(\)"):  # the env given for specs is not the one it runs on
        GymEnv("Taxi-v4").rollout(5, actor)
    with pytest.raises(ValueError, match=r"InitTracker\(\)"):  # an env given without it: refused at once
        deepmaxq.torchrl.policy(agent, env=GymEnv("Taxi-v4"))
    env = taxi()
    actor(env.reset())
    agent.training = True
    with pytest.raises(RuntimeError, match="training again"):
        actor(env.reset())


def test_the_face_is_imported_on_demand_and_imports_the_real_torchrl():
    code = (
        "import sys, deepmaxq\n"
        "assert 'torch' not in sys.modules and 'deepmaxq.torchrl' not in sys.modules\n"
        "import deepmaxq.torchrl, torchrl\n"
        "assert torchrl.__file__.replace(chr(92), '/').endswith('/torchrl/__init__.py'), torchrl\n"
        "assert deepmaxq.torchrl is not torchrl and deepmaxq.torchrl.policy\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
