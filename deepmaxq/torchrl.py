"""A TorchRL face for trained agents: a greedy deepmaxq agent as a ``TensorDictModule``.

    import deepmaxq, deepmaxq.torchrl
    from torchrl.envs import GymEnv, InitTracker, TransformedEnv

    env = TransformedEnv(GymEnv("Taxi-v4"), InitTracker())
    actor = deepmaxq.torchrl.policy(deepmaxq.load(run_dir), env=env)
    td = env.rollout(200, actor)

The module reads ``in_key`` and writes ``out_key``, like any TorchRL policy, so it runs in
``env.rollout`` and in collectors. The MAXQ task stack is not in the tensordict: it stays in
the agent, which the module carries. Episode starts come from TorchRL's ``InitTracker``
transform (``init_key``, ``"is_init"``): where it is True the agent is reset before it acts.
The env must have that transform; a tensordict without the key is refused (a policy that
guessed episode starts from observations would carry a stale stack across resets).

Observations and actions are converted with the env's own specs, the inverse of what
``GymEnv`` does to the gymnasium values: an observation goes through ``spec.to_numpy`` (a
one-hot ``Discrete`` observation becomes its int, as ``Taxi-v4`` gives it) and an action
through ``spec.encode`` (one-hot by default, an int with ``categorical_action_encoding=True``).

A batched env (``SerialEnv``, ``ParallelEnv``, batch size > 1) is served by one agent with
one *episode state* (task stack and trajectory) per batch element, swapped in and out around
each ``act`` through the agent contract's ``episode_state`` / ``set_episode_state``: the
values are read from one place and a team's members still see each other's subtasks.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.data import Composite

from deepmaxq.learners.multi import Team

__all__ = ["policy"]

_NO_INIT = (
    "the tensordict has no {key!r} entry: deepmaxq.torchrl.policy resets the agent's task stack "
    "at episode starts, which it reads from TorchRL's InitTracker transform; build the env as "
    "TransformedEnv(env, InitTracker())"
)

_NO_START = (
    "deepmaxq.torchrl.policy: an env acts before its episode start was seen (is_init True): "
    "reset the env (env.reset(), or env.rollout / a collector, which reset it) before stepping it "
    "with this policy, and keep the batch size fixed"
)


def _leaf(spec, key):
    """The spec at ``key`` when ``spec`` is a Composite, else ``spec`` itself."""
    return spec[key] if isinstance(spec, Composite) else spec


class GreedyAgentModule(nn.Module):
    """``(observation, is_init) -> action`` for one greedy agent over any batch shape.

    Built by :func:`policy`, which wraps it in a ``TensorDictModule``.
    """

    def __init__(self, agent, observation_spec=None, action_spec=None, init_key="is_init"):
        super().__init__()
        self.agent = agent
        self.init_key = init_key
        self.observation_spec = observation_spec
        self.action_spec = action_spec
        self.team = isinstance(agent, Team)
        self._states: list | None = None  # per batch element, when the batch has more than one
        self._started = False  # a single env: whether an episode start has been seen

    def _to_agent(self, obs: torch.Tensor) -> Any:
        """One batch element's observation as the agent reads it (a list, one per agent, for a team)."""
        if self.observation_spec is not None:
            x = self.observation_spec.to_numpy(obs, safe=False)
        else:
            x = obs.detach().cpu().numpy()
        x = np.asarray(x)
        return list(x) if self.team else x

    def _to_tensor(self, action: Any) -> torch.Tensor:
        a = np.asarray(action)
        if self.action_spec is not None:
            return self.action_spec.encode(a, ignore_device=True)
        return torch.as_tensor(a)

    def _act(self, obs: torch.Tensor) -> torch.Tensor:
        return self._to_tensor(self.agent.act(self._to_agent(obs)))

    def forward(self, observation: torch.Tensor, is_init: torch.Tensor | None) -> torch.Tensor:
        if is_init is None:
            raise KeyError(_NO_INIT.format(key=self.init_key))
        if self.agent.training:
            raise RuntimeError(
                "deepmaxq.torchrl.policy: the agent is training again (training = True); the module "
                "only acts, it never calls observe, so it needs a greedy agent"
            )
        # is_init has the done shape: the batch shape plus a trailing 1
        batch = is_init.shape[:-1] if is_init.shape[-1:] == (1,) else is_init.shape
        n = batch.numel()
        inits = is_init.reshape(n).tolist()
        obs = observation.reshape((n, *observation.shape[len(batch):]))
        if n == 1:
            self._states = None
            if inits[0]:
                self.agent.reset()
                self._started = True
            elif not self._started:
                raise RuntimeError(_NO_START)
            actions = [self._act(obs[0])]
        else:
            self._started = False  # the agent's own episode state is now a batch element's
            if self._states is None or len(self._states) != n:
                self._states = [None] * n
            actions = []
            for i in range(n):
                if inits[i]:
                    self.agent.reset()
                elif self._states[i] is None:
                    raise RuntimeError(_NO_START)
                else:
                    self.agent.set_episode_state(self._states[i])
                actions.append(self._act(obs[i]))
                self._states[i] = self.agent.episode_state()
        out = torch.stack(actions)
        return out.reshape((*batch, *out.shape[1:])).to(observation.device)



def policy(
    agent,
    *,
    env=None,
    in_key="observation",
    out_key="action",
    init_key="is_init",
    observation_spec=None,
    action_spec=None,
) -> TensorDictModule:
    """A greedy trained ``agent`` (``deepmaxq.load(run_dir)``; a ``MaxQQ``, ``NeuralMaxQ``,
    ``FlatQ`` or ``Team`` with ``training = False``) as a TensorDictModule for
    ``env.rollout`` and collectors.

    Reads ``in_key`` and ``init_key`` (the ``InitTracker`` flag: the env needs
    ``TransformedEnv(env, InitTracker())``), writes ``out_key``. The agent is reset where
    ``init_key`` is True; its task stack lives in the agent between calls. ``env`` supplies the
    specs that convert observations and actions (``env.observation_spec_unbatched[in_key]``,
    ``env.full_action_spec_unbatched[out_key]``); ``observation_spec`` / ``action_spec`` (one
    env's specs, a Composite or the leaf) override it. Without a spec the observation goes to
    the agent as a numpy array and the action is written as a plain (categorical) tensor.
    A ``Team`` reads its agents along the first dimension after the batch dimensions of
    ``in_key`` (e.g. ``("agents", "observation")``) and writes one action per agent.
    A batch of envs is served with one episode state per batch element.

    Raises ``ValueError`` for an agent that is still training: the module never calls
    ``observe``, and a learning agent needs it after every ``act``.
    """
    if agent.training:
        raise ValueError(
            "deepmaxq.torchrl.policy wraps a greedy agent (training = False), as deepmaxq.load(run_dir) "
            "returns it: a learning agent needs observe(reward, obs, terminated, truncated) after "
            "every act, and a TensorDictModule only acts"
        )
    if env is not None:
        if init_key not in env.observation_spec_unbatched.keys(True):  # say so now, not at the first step
            raise ValueError(_NO_INIT.format(key=init_key))
        if observation_spec is None:
            observation_spec = env.observation_spec_unbatched
        if action_spec is None:
            action_spec = env.full_action_spec_unbatched
    if observation_spec is not None:
        observation_spec = _leaf(observation_spec, in_key)
    if action_spec is not None:
        action_spec = _leaf(action_spec, out_key)
    module = GreedyAgentModule(agent, observation_spec, action_spec, init_key)
    return TensorDictModule(module, in_keys=[in_key, init_key], out_keys=[out_key])
