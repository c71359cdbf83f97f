"""The AGV task inside a TorchRL training loop: a small DQN over the single-AGV gymnasium face.

TorchRL's own parts throughout, in the order of its example scripts: env (``GymWrapper`` with
the action mask and the action's duration tau read from ``info``; ``ActionMask``) -> model
(``QValueActor`` over one-hot observations, ``EGreedyModule``) -> ``Collector`` ->
``TensorDictReplayBuffer`` -> ``DQNLoss`` -> ``SoftUpdate``. Decisions are asynchronous in
continuous time, so the TD target discounts by ``gamma ** tau`` with ``gamma = exp(-beta)``:
tau goes in as DQNLoss's ``steps_to_next_obs`` (SMDP Q-learning).

    python examples/torchrl_agv.py [--quick] [--seed N] [--frames N]
"""

import argparse
import logging
import math
import time

import gymnasium as gym
import numpy as np
import torch
from tensordict.nn import TensorDictSequential
from torch import nn
from torchrl.collectors import Collector
from torchrl.data import Binary, LazyTensorStorage, TensorDictReplayBuffer, Unbounded
from torchrl.envs import ActionMask, ExplorationType, GymWrapper, TransformedEnv, default_info_dict_reader, set_exploration_type
from torchrl.modules import MLP, EGreedyModule, QValueActor
from torchrl.objectives import DQNLoss, SoftUpdate

from deepmaxq.envs.agv import AGVConfig, AGVGymEnv, capacity_bound, evaluate_rule

logging.getLogger("torchrl").setLevel(logging.WARNING)  # LazyTensorStorage logs its init at INFO


class InfoForTorchRL(gym.Wrapper):
    """``info["tau"]`` as a numpy scalar and the action mask as bools: what TorchRL's info reader reads."""

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        return obs, self._info(info)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        return obs, reward, terminated, truncated, self._info(info)

    @staticmethod
    def _info(info: dict) -> dict:
        return {**info, "tau": np.float32(info["tau"]), "action_mask": info["action_mask"].astype(bool)}


def make_env(config: AGVConfig, horizon: float, seed: int):
    """The single-AGV face as a TorchRL env; returns ``(torchrl env, the gymnasium face)``."""
    face = AGVGymEnv(config, horizon=horizon)
    env = GymWrapper(InfoForTorchRL(face), categorical_action_encoding=True)
    env.set_info_dict_reader(
        default_info_dict_reader(
            ["tau", "action_mask"], spec={"tau": Unbounded(shape=(), dtype=torch.float32), "action_mask": Binary(n=8, dtype=torch.bool)}
        )
    )
    env = TransformedEnv(env, ActionMask())  # random actions (exploration) respect the mask too
    env.set_seed(seed)
    return env, face


class OneHot(nn.Module):
    """A MultiDiscrete observation (location, load, buffers, warehouse bits) as concatenated one-hots."""

    def __init__(self, nvec):
        super().__init__()
        self.nvec = [int(n) for n in nvec]

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        parts = [nn.functional.one_hot(obs[..., i], n) for i, n in enumerate(self.nvec)]
        return torch.cat(parts, dim=-1).float()


def throughput(policy, config: AGVConfig, horizon: float, seed: int) -> float:
    """Assemblies delivered per simulated second by ``policy`` (None: random legal actions) over one horizon."""
    env, face = make_env(config, horizon, seed)
    torch.manual_seed(seed)  # the random actions do not depend on what ran before
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        env.rollout(10**7, policy, break_when_any_done=True)
    return face.sim.throughput()


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="a short run (the CI smoke test)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--frames", type=int, default=20_000, help="decisions to train for (--quick: 1,000)")
    args = p.parse_args()
    torch.manual_seed(args.seed)
    torch.set_num_threads(1)  # tiny networks: one thread is fastest (several spin-wait on a busy machine)
    config = AGVConfig.fast(n_agvs=1)
    total_frames, eval_s = (1_000, 100.0) if args.quick else (args.frames, 2_000.0)

    env, face = make_env(config, horizon=300.0, seed=args.seed)
    qnet = nn.Sequential(OneHot(face.observation_space.nvec), MLP(out_features=8, num_cells=[64, 64]))
    actor = QValueActor(qnet, in_keys=["observation"], spec=env.action_spec, action_mask_key="action_mask")
    explore = EGreedyModule(env.action_spec, eps_init=1.0, eps_end=0.05, annealing_num_steps=total_frames // 2,
                            action_mask_key="action_mask")
    policy = TensorDictSequential(actor, explore)

    collector = Collector(env, policy, frames_per_batch=100, total_frames=total_frames,
                          init_random_frames=500, auto_register_policy_transforms=False)
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(50_000), batch_size=128)
    loss = DQNLoss(actor, action_space=env.action_spec, delay_value=True, loss_function="smooth_l1")
    loss.make_value_estimator(gamma=math.exp(-config.beta))  # per simulated second
    target = SoftUpdate(loss, eps=0.99)
    optim = torch.optim.Adam(loss.parameters(), lr=1e-3)

    t0 = time.perf_counter()
    for data in collector:
        data["steps_to_next_obs"] = data["next", "tau"]  # this action's duration: discount gamma ** tau
        buffer.extend(data.reshape(-1))
        explore.step(data.numel())
        if len(buffer) < 500:
            continue
        for _ in range(10):
            out = loss(buffer.sample())
            optim.zero_grad()
            out["loss"].backward()
            optim.step()
            target.step()
    collector.shutdown()
    wall = time.perf_counter() - t0

    seed = 10_000 + args.seed
    print(f"trained {total_frames} decisions in {wall:.1f} s wall")
    print(f"DQN (greedy): {throughput(actor, config, eval_s, seed):.4f}")
    print(f"random legal actions: {throughput(None, config, eval_s, seed):.4f}")
    print(f"NSF rule: {evaluate_rule(config, 'nsf', eval_s, seed)['throughput']:.4f}")
    print(f"capacity bound: {capacity_bound(config):.4f}")


if __name__ == "__main__":
    main()
