"""Gymnasium and PettingZoo faces of :class:`~deepmaxq.envs.trash.env.TrashWorld`.

* :class:`TrashEnv` -- one robot, a ``gymnasium.Env`` (passes ``check_env``).
  Observation: ``Discrete(world.n_states)`` = ``Discrete(992)``, the integer
  :meth:`TrashWorld.encode_state` of the robot's ``(cell, status_T1, status_T2)`` (for one
  robot the observation is the full state). The same integers index ``env.unwrapped.P``,
  exactly as gymnasium's Taxi does, so value iteration on ``P`` and a tabular learner on
  the observations speak about the same states. ``env.decode(i)`` gives the tuple back.
  Action: ``Discrete(6)`` (North, South, East, West, Pick, Put).
* :class:`TrashParallelEnv` -- a PettingZoo ``ParallelEnv`` (passes ``parallel_api_test``),
  agents ``"robot_0"``, ``"robot_1"`` acting simultaneously. Each agent observes its local
  state only, ``(cell, status_T1, status_T2)`` as an int64 vector in
  ``MultiDiscrete([n_cells, 4, 4])``, with statuses 0 at can, 1 carried by me, 2 carried by
  the other robot, 3 in the Dump: the tuple ``trash_hierarchy()`` reads (deepmaxq's learners
  turn the vector into that tuple). ``env.encode(obs)`` / ``env.decode(i)`` map it to and
  from one int (:meth:`TrashWorld.encode`). Both agents get the team reward -1 per step.
  ``state()`` is the full state ``(cell_0, cell_1, item_T1, item_T2)`` for centralised
  critics; ``get_state()`` / ``set_state()`` save and restore an episode exactly.

Both faces take ``options={"start": ...}`` in ``reset`` (``"standard"``, ``"random"``, a
full-state tuple or an encoded state; default random) and ignore other option keys.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from pettingzoo.utils.env import ParallelEnv

from deepmaxq.envs.trash.env import N_ACTIONS, TrashWorld
from deepmaxq.errors import EnvError

RENDER_MODES = ("ansi", "human")


def _check_render_mode(render_mode):
    if render_mode is not None and render_mode not in RENDER_MODES:
        raise EnvError(f"render_mode must be None, 'ansi' or 'human', got {render_mode!r}")
    return render_mode


def _start(options) -> Any:
    if options is None:
        return None
    if not isinstance(options, dict):
        raise EnvError(f"options must be a dict or None, got {type(options).__name__}")
    return options.get("start")


class TrashEnv(gym.Env):
    """One robot collecting both items (gymnasium face); see the module docstring."""

    metadata = {"render_modes": list(RENDER_MODES), "render_fps": 4}

    def __init__(self, render_mode: str | None = None, max_steps: int | None = 1000, layout: str | None = None):
        self.render_mode = _check_render_mode(render_mode)
        self.world = TrashWorld(n_robots=1, max_steps=max_steps, layout=layout)
        self.observation_space = spaces.Discrete(self.world.n_states)
        self.action_space = spaces.Discrete(N_ACTIONS)
        self._P = None

    @property
    def P(self):
        """Taxi-style ``P[s][a] = [(prob, s_next, reward, terminated)]`` (built once)."""
        if self._P is None:
            self._P = self.world.transition_model()
        return self._P

    def encode(self, obs) -> int:
        """A full state tuple as its int index (see :meth:`TrashWorld.encode_state`)."""
        return self.world.encode_state(obs)

    def decode(self, i: int) -> tuple[int, int, int]:
        """Inverse of :meth:`encode`."""
        return self.world.decode_state(i)  # type: ignore[return-value]

    def start_states(self) -> tuple[int, ...]:
        """The encoded start states (every robot cell, both items at their cans)."""
        return self.world.start_states()

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Start an episode (``options={"start": ...}``: ``"standard"`` or a given state); returns ``(state index, info)``."""
        super().reset(seed=seed)
        self.world.rng = self.np_random  # one generator, owned by gymnasium's seeding
        (obs,), info = self.world.reset(start=_start(options))
        if self.render_mode == "human":
            print(self.world.render())
        return self.world.encode_state(obs), self._info(info)

    def step(self, action):
        """One primitive (North, South, East, West, Pick, Put); ``info["events"]`` holds its events."""
        if isinstance(action, np.ndarray) and action.shape == ():
            action = action[()]  # a 0-d array from a vectorised policy
        (obs,), reward, terminated, truncated, info = self.world.step((action,))
        if self.render_mode == "human":
            print(self.world.render())
        return self.world.encode_state(obs), reward, terminated, truncated, self._info(info)

    @staticmethod
    def _info(info: dict) -> dict:
        return {"state": info["state"], "t": info["t"], "events": info["events"][0]}

    def render(self):
        """The text map (printed for ``render_mode="human"``, returned for ``"ansi"``)."""
        return _render(self.world, self.render_mode)


class TrashParallelEnv(ParallelEnv):
    """Robots collecting trash together, acting simultaneously (PettingZoo parallel face)."""

    metadata = {"render_modes": list(RENDER_MODES), "name": "trash_v0", "is_parallelizable": True}

    def __init__(
        self,
        n_robots: int = 2,
        seed: int | None = None,
        render_mode: str | None = None,
        max_steps: int | None = 1000,
        layout: str | None = None,
    ):
        self.render_mode = _check_render_mode(render_mode)
        self.world = TrashWorld(n_robots=n_robots, seed=seed, max_steps=max_steps, layout=layout)
        self.possible_agents = [f"robot_{k}" for k in range(self.world.n_robots)]
        self.agents: list[str] = []
        obs_space = spaces.MultiDiscrete([self.world.n_cells, 4, 4], dtype=np.int64)
        self._obs_spaces = {a: obs_space for a in self.possible_agents}
        self._act_spaces = {a: spaces.Discrete(N_ACTIONS) for a in self.possible_agents}
        n = self.world.n_robots
        self.state_space = spaces.MultiDiscrete([self.world.n_cells] * n + [4, 4])

    def observation_space(self, agent: str) -> spaces.Discrete:
        """The encoded observation space of one robot (EnvError for an unknown agent)."""
        return self._space(self._obs_spaces, agent)

    def action_space(self, agent: str) -> spaces.Discrete:
        """The six primitive actions of one robot (EnvError for an unknown agent)."""
        return self._space(self._act_spaces, agent)

    def _space(self, table, agent):
        try:
            return table[agent]
        except (KeyError, TypeError):
            raise EnvError(f"unknown agent {agent!r}; agents are {self.possible_agents}") from None

    def encode(self, obs) -> int:
        """A robot's observation ``(cell, status_T1, status_T2)`` (tuple or vector) as one int."""
        return self.world.encode(tuple(int(x) for x in obs))

    def decode(self, i: int) -> tuple[int, int, int]:
        """Inverse of :meth:`encode`."""
        return self.world.decode(i)

    def reset(self, seed: int | None = None, options: dict | None = None):
        """Start an episode; returns ``(observations, infos)`` keyed by agent."""
        obs, info = self.world.reset(seed=seed, start=_start(options))
        self.agents = list(self.possible_agents)
        if self.render_mode == "human":
            print(self.world.render())
        return self._obs(obs), {a: {"t": info["t"]} for a in self.agents}

    def step(self, actions: dict):
        """One simultaneous step: an action for every live agent; returns the five per-agent dicts."""
        if not self.agents:
            raise EnvError("no live agents: the episode is over; call reset() first")
        if not isinstance(actions, dict):
            raise EnvError(f"actions must be a dict {{agent: action}}, got {type(actions).__name__}")
        missing = [a for a in self.agents if a not in actions]
        extra = [a for a in actions if a not in self.agents]
        if missing or extra:
            raise EnvError(
                f"actions must name every live agent exactly: missing {missing}, unknown {extra}"
            )
        obs, reward, terminated, truncated, info = self.world.step([actions[a] for a in self.possible_agents])
        agents = self.agents
        out = (
            self._obs(obs),
            {a: reward for a in agents},
            {a: terminated for a in agents},
            {a: truncated for a in agents},
            {a: {"t": info["t"], "events": info["events"][k]} for k, a in enumerate(agents)},
        )
        if terminated or truncated:
            self.agents = []
        if self.render_mode == "human":
            print(self.world.render())
        return out

    def _obs(self, obs) -> dict[str, np.ndarray]:
        return {a: np.array(o, dtype=np.int64) for a, o in zip(self.possible_agents, obs)}

    def get_state(self) -> dict:
        """The episode in progress as plain python (world state, step, generator, live agents)."""
        w = self.world
        return {"state": w.state, "t": w.t, "done": w._done, "rng": w.rng.bit_generator.state, "agents": list(self.agents)}

    def set_state(self, state: dict) -> None:
        """Restore what :meth:`get_state` returned."""
        w = self.world
        w.state = None if state["state"] is None else tuple(state["state"])
        w.t, w._done = state["t"], state["done"]
        w.rng.bit_generator.state = state["rng"]
        self.agents = list(state["agents"])

    def state(self) -> np.ndarray:
        """The full state ``(cell_0, .., item_T1, item_T2)`` (item codes: 0 can, 1/2 robot, 3 Dump)."""
        if self.world.state is None:
            raise EnvError("no episode yet; call reset() first")
        return np.asarray(self.world.state, dtype=np.int64)

    def render(self):
        """The text map (printed for ``render_mode="human"``, returned for ``"ansi"``)."""
        return _render(self.world, self.render_mode)

    def close(self):
        """Nothing to release (text rendering only)."""
        pass


def _render(world, render_mode):
    """The text map: printed for ``render_mode="human"``, returned for ``"ansi"``."""
    text = world.render()
    if render_mode == "human":
        print(text)
        return None
    return text
