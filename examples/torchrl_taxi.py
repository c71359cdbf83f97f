"""A trained MAXQ agent as a TorchRL policy on Taxi: ``deepmaxq.torchrl.policy`` in ``env.rollout``
and in a ``Collector``.

The policy is a ``TensorDictModule`` that reads ``"observation"`` and writes ``"action"``; the
MAXQ task stack stays in the agent, reset where TorchRL's ``InitTracker`` marks an episode
start. Its return over Taxi's 300 start states is the project's own greedy evaluation.

    python examples/torchrl_taxi.py [--quick] [--run RUN_DIR]
"""

import argparse
import logging
import tempfile
from pathlib import Path

import gymnasium as gym
from torchrl.collectors import Collector
from torchrl.envs import GymEnv, InitTracker, TransformedEnv

import deepmaxq
import deepmaxq.torchrl
from deepmaxq.envs.taxi.hierarchy import start_states

logging.getLogger("torchrl").setLevel(logging.WARNING)

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--run", help="a Taxi run directory (default: train one now)")
parser.add_argument("--quick", action="store_true", help="train 15,000 steps instead of the config's 30,000")
args = parser.parse_args()


def make_env() -> TransformedEnv:
    """gymnasium Taxi-v4 in TorchRL: one-hot observation and action; InitTracker marks episode starts."""
    return TransformedEnv(GymEnv("Taxi-v4"), InitTracker())


with tempfile.TemporaryDirectory() as tmp:
    run = args.run
    if run is None:  # train MAXQ-Q (configs/taxi_maxq.yaml) for a short budget
        run = Path(tmp) / "taxi"
        steps = ["budget.steps=15000", "eval.every=15000"] if args.quick else []
        deepmaxq.train(deepmaxq.load_config("configs/taxi_maxq.yaml", [*steps, "logger.tensorboard=false"]), out=run)
    agent = deepmaxq.load(run)  # greedy: training = False
    print(f"greedy evaluation: {deepmaxq.evaluate(run)['mean_return']:.2f}")  # what `deepmaxq eval` prints

    # env.rollout from each of the 300 start states, set in the gymnasium env under GymEnv
    env = make_env()
    policy = deepmaxq.torchrl.policy(agent, env=env)
    returns = []
    for state in start_states():
        td = env.reset()
        env.base_env._env.unwrapped.s = state
        td["observation"] = env.observation_spec["observation"].encode(state)
        rollout = env.rollout(200, policy, tensordict=td, auto_reset=False)
        returns.append(rollout["next", "reward"].sum().item())
    print(f"TorchRL rollout: {sum(returns) / len(returns):.2f} (mean over {len(returns)} start states)")

    # a Collector over episodes drawn by the env; every episode start resets the task stack
    env = make_env()
    env.set_seed(0)  # before the Collector resets it: the episodes below are the same every run
    collector = Collector(env, policy, frames_per_batch=250, total_frames=1000)
    episode_returns, ret = [], 0.0
    for batch in collector:  # frames in time order; an episode may run on into the next batch
        for init, reward, done in zip(
            batch["is_init"].reshape(-1).tolist(), batch["next", "reward"].reshape(-1).tolist(), batch["next", "done"].reshape(-1).tolist()
        ):
            ret = reward if init else ret + reward
            if done:
                episode_returns.append(ret)
    collector.shutdown()
    print(f"Collector episodes: {len(episode_returns)}")
    print(f"Collector mean return: {sum(episode_returns) / len(episode_returns):.2f}")

    # the same episodes in the project's plain loop: reset(seed=0) as set_seed did, then one reset each
    gym_env = gym.make("Taxi-v4")
    gym_env.reset(seed=0)
    plain = []
    for _ in episode_returns:
        (obs, _), _, ret, done = gym_env.reset(), agent.reset(), 0.0, False
        while not done:
            obs, reward, terminated, truncated, _ = gym_env.step(agent.act(obs))
            ret, done = ret + reward, terminated or truncated
        plain.append(ret)
    print(f"plain loop mean return: {sum(plain) / len(plain):.2f} (same {len(plain)} episodes)")
