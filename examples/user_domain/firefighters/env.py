"""Two firefighters on a street of ``length`` cells, two fires: a PettingZoo parallel env.

Each agent observes ``[my cell, fire 0 cell, fire 1 cell, fire 0 burning, fire 1 burning]``
as an int64 vector (``MultiDiscrete``). Actions: 0 Left, 1 Right, 2 Spray (puts out a
burning fire in the agent's cell). Every step costs the team -1; the episode ends when both
fires are out, or is truncated after ``max_steps``. Fires and agents start in random cells.
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

LEFT, RIGHT, SPRAY = 0, 1, 2


class FirefightersEnv(ParallelEnv):
    metadata = {"name": "firefighters_v0", "render_modes": []}

    def __init__(self, length: int = 9, max_steps: int = 100):
        self.length, self.max_steps = length, max_steps
        self.possible_agents = ["ff_0", "ff_1"]
        self.agents: list[str] = []
        self._obs_space = spaces.MultiDiscrete([length, length, length, 2, 2], dtype=np.int64)
        self._act_space = spaces.Discrete(3)
        self.rng = np.random.default_rng()
        self.pos, self.fires, self.burning, self.t = [0, 0], [0, 0], [0, 0], 0

    def observation_space(self, agent):
        return self._obs_space

    def action_space(self, agent):
        return self._act_space

    def _obs(self):
        return {a: np.array([self.pos[k], *self.fires, *self.burning], dtype=np.int64)
                for k, a in enumerate(self.possible_agents)}

    def reset(self, seed=None, options=None):
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        self.fires = [int(x) for x in self.rng.choice(self.length, size=2, replace=False)]
        self.pos = [int(x) for x in self.rng.integers(self.length, size=2)]
        self.burning, self.t = [1, 1], 0
        self.agents = list(self.possible_agents)
        return self._obs(), {a: {} for a in self.agents}

    def step(self, actions):
        for k, a in enumerate(self.possible_agents):
            act = int(actions[a])
            if act == SPRAY:
                for f in (0, 1):
                    if self.burning[f] and self.fires[f] == self.pos[k]:
                        self.burning[f] = 0
            else:
                self.pos[k] = min(self.length - 1, max(0, self.pos[k] + (1 if act == RIGHT else -1)))
        self.t += 1
        done = not any(self.burning)
        cut = not done and self.t >= self.max_steps
        names = self.agents
        out = (self._obs(), {a: -1.0 for a in names}, {a: done for a in names}, {a: cut for a in names},
               {a: {} for a in names})
        if done or cut:
            self.agents = []
        return out

    def get_state(self) -> dict:
        """The episode in progress as plain python (for deepmaxq's checkpoints)."""
        return {"pos": list(self.pos), "fires": list(self.fires), "burning": list(self.burning), "t": self.t,
                "agents": list(self.agents), "rng": self.rng.bit_generator.state}

    def set_state(self, state: dict) -> None:
        self.pos, self.fires, self.burning = list(state["pos"]), list(state["fires"]), list(state["burning"])
        self.t, self.agents = state["t"], list(state["agents"])
        self.rng.bit_generator.state = state["rng"]
