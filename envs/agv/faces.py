"""Standard faces over :class:`AGVSim`: a PettingZoo AEC env and a gymnasium env (single AGV).

Both observe the agent's local observation as an ``int64`` vector in a ``MultiDiscrete`` space
(the 2 + 3M entries of ``Decision.obs``: 14 on the paper's factory, ``obs_nvec(config)`` values
each), act with ``Discrete(n_actions(M))`` primitives (8 with up to four machines), and put in
``info``:

- ``"action_mask"``: int8 vector, 1 = legal now (a fresh copy each time);
- ``"tau"``: simulated seconds since the agent's previous decision;
- ``"discount"``: ``exp(-beta * tau)``, the factor to bootstrap with;
- ``"events"``: frozenset of the event names of the finished action (``envs/agv/sim.py``);
- ``"time"``: the simulated time of the decision.

The reward an agent gets at its turn is ``Decision.reward``: deliveries during its last action,
discounted in continuous time to the start of that action. Episodes never terminate (the shop
runs on); they are truncated at ``horizon`` simulated seconds.

**AEC** (``AGVAECEnv``): agents ``agv_0`` .. ``agv_{n-1}``; ``agent_selection`` is the next AGV
whose action has ended (the simulator releases one at a time). Illegal actions raise EnvError.

**gymnasium** (``AGVGymEnv``): the single-AGV task (``n_agvs`` must be 1). ``illegal_action``:
``"raise"`` (default) raises EnvError; ``"wait"`` executes WAIT instead and sets
``info["illegal"] = True`` — for tools that sample actions without the mask, such as
``gymnasium.utils.env_checker.check_env``.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from pettingzoo import AECEnv

from deepmaxq.envs.agv.config import AGVConfig
from deepmaxq.envs.agv.sim import WAIT, AGVSim, Decision, obs_nvec
from deepmaxq.errors import EnvError


def _info(d: Decision, sim: AGVSim) -> dict[str, Any]:
    return {
        "action_mask": np.array(d.mask, dtype=np.int8),
        "tau": d.tau,
        "discount": d.discount,
        "events": d.events,
        "time": sim.time,
    }


class AGVAECEnv(AECEnv):
    """PettingZoo AEC face: the AGVs take turns in the order their actions end."""

    metadata = {"name": "deepmaxq_agv_v0", "render_modes": ["ansi"], "is_parallelizable": False}

    def __init__(
        self,
        config: AGVConfig | None = None,
        horizon: float | None = 1000.0,
        render_mode: str | None = None,
        seed: int | None = None,
    ):
        super().__init__()
        if render_mode not in (None, "ansi"):
            raise EnvError(f"AGVAECEnv: render_mode must be None or 'ansi' (got {render_mode!r})")
        self.config = config or AGVConfig()
        self.render_mode = render_mode
        self.sim = AGVSim(self.config, seed, horizon=horizon)
        self.possible_agents = [f"agv_{j}" for j in range(self.config.n_agvs)]
        self._index = {a: j for j, a in enumerate(self.possible_agents)}
        self._obs_space = spaces.MultiDiscrete(obs_nvec(self.config), dtype=np.int64)
        self._act_space = spaces.Discrete(self.sim.n_actions)
        self.agents: list[str] = []
        self._mark = (0.0, 0)

    def observation_space(self, agent: str) -> spaces.MultiDiscrete:
        """The local observation of one AGV (``Decision.obs``: 2 + 3M entries, 14 on the paper's factory)."""
        return self._obs_space

    def action_space(self, agent: str) -> spaces.Discrete:
        """The primitives (FORWARD, BRANCH, LOAD1..4, UNLOAD, WAIT, then LOAD5..LOADM); legal ones in ``info["action_mask"]``."""
        return self._act_space

    def observe(self, agent: str) -> np.ndarray:
        """The agent's current local observation."""
        return np.array(self.sim.observe(self._index[agent]), dtype=np.int64)

    def reset(self, seed: int | None = None, options: dict | None = None) -> None:
        """An empty shop at time 0; ``agent_selection`` is the first AGV to decide."""
        ds = self.sim.reset(seed)
        self.agents = list(self.possible_agents)
        self.rewards = {a: 0.0 for a in self.agents}
        self._cumulative_rewards = {a: 0.0 for a in self.agents}
        self.terminations = {a: False for a in self.agents}
        self.truncations = {a: False for a in self.agents}
        self.infos = {a: {} for a in self.agents}
        self._mark = (0.0, 0)
        self._paid: list[str] = []  # the agents _take paid at the last step
        self._take(ds)

    def _take(self, ds: list[Decision]) -> None:
        # Only deciding AGVs are paid (each its reward since its own last decision), so a step
        # touches them and the last step's paid ones: O(len(ds)), not O(n_agvs) as a loop over
        # every agent (and pettingzoo's _accumulate_rewards) would be.
        for a in self._paid:
            self.rewards[a] = 0.0
        self._paid = list(dict.fromkeys(self.possible_agents[d.agent] for d in ds))
        for d in ds:
            a = self.possible_agents[d.agent]
            self.rewards[a] = float(d.reward)
            self.infos[a] = _info(d, self.sim)
        for a in self._paid:
            self._cumulative_rewards[a] += self.rewards[a]
        if self.sim.done:
            for a in self.agents:
                self.truncations[a] = True
        self.agent_selection = self.possible_agents[ds[0].agent]

    def step(self, action: Any) -> None:
        """The selected AGV's action; the simulator runs until the next AGV's action ends (EnvError if illegal)."""
        agent = self.agent_selection
        if self.terminations[agent] or self.truncations[agent]:
            self._was_dead_step(action)
            return
        self._cumulative_rewards[agent] = 0.0
        self._take(self.sim.step({self._index[agent]: action}))

    def online_throughput(self) -> float:
        """Assemblies delivered per simulated second since the last call (or the reset): the
        throughput while learning, exploration included, that the paper's figures plot."""
        t0, d0 = self._mark
        t, d = self.sim.time, self.sim.delivered
        self._mark = (t, d)
        return (d - d0) / (t - t0) if t > t0 else 0.0

    def get_state(self) -> dict:
        """The run in progress as plain python: the simulator and the turn bookkeeping."""
        infos = {a: {**i, "action_mask": i["action_mask"].tolist(), "events": sorted(i["events"])} if i else {}
                 for a, i in self.infos.items()}
        return {
            "sim": self.sim.get_state(),
            "agents": list(self.agents),
            "agent_selection": self.agent_selection,
            "rewards": dict(self.rewards),
            "cumulative": dict(self._cumulative_rewards),
            "terminations": dict(self.terminations),
            "truncations": dict(self.truncations),
            "infos": infos,
            "mark": list(self._mark),
        }

    def set_state(self, state: dict) -> None:
        """Restore what :meth:`get_state` returned."""
        self.sim.set_state(state["sim"])
        self.agents = list(state["agents"])
        self.agent_selection = state["agent_selection"]
        self.rewards = dict(state["rewards"])
        self._cumulative_rewards = dict(state["cumulative"])
        self._paid = [a for a, r in self.rewards.items() if r]
        self.terminations = dict(state["terminations"])
        self.truncations = dict(state["truncations"])
        self.infos = {a: {**i, "action_mask": np.asarray(i["action_mask"], dtype=np.int8), "events": frozenset(i["events"])}
                      if i else {} for a, i in state["infos"].items()}
        self._mark = tuple(state["mark"])

    def render(self) -> str | None:
        """The shop floor as text (``render_mode="ansi"``)."""
        if self.render_mode is None:
            gym.logger.warn("AGVAECEnv.render() called without render_mode='ansi'")
            return None
        return self.sim.render()

    def close(self) -> None:
        """Nothing to release (text rendering only)."""

    def state(self) -> np.ndarray:
        """Global state for centralised critics: every AGV's (location, load), then the shop."""
        parts = []
        for j in range(self.config.n_agvs):
            o = self.sim.observe(j)
            parts.extend(o[:2])
        parts.extend(self.sim.observe(0)[2:])
        return np.array(parts, dtype=np.int64)


class AGVGymEnv(gym.Env):
    """gymnasium face for one AGV."""

    metadata = {"render_modes": ["ansi"]}

    def __init__(
        self,
        config: AGVConfig | None = None,
        horizon: float = 1000.0,
        render_mode: str | None = None,
        illegal_action: str = "raise",
    ):
        self.config = config or AGVConfig(n_agvs=1)
        if self.config.n_agvs != 1:
            raise EnvError(f"AGVGymEnv is the single-AGV task: config.n_agvs must be 1 (got {self.config.n_agvs}); use AGVAECEnv")
        if illegal_action not in ("raise", "wait"):
            raise EnvError(f"AGVGymEnv: illegal_action must be 'raise' or 'wait' (got {illegal_action!r})")
        if render_mode not in (None, "ansi"):
            raise EnvError(f"AGVGymEnv: render_mode must be None or 'ansi' (got {render_mode!r})")
        self.render_mode = render_mode
        self.illegal_action = illegal_action
        self.horizon = horizon
        self.sim = AGVSim(self.config, 0, horizon=horizon)
        self.observation_space = spaces.MultiDiscrete(obs_nvec(self.config), dtype=np.int64)
        self.action_space = spaces.Discrete(self.sim.n_actions)
        self._mask: np.ndarray | None = None

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """An empty shop at time 0; returns ``(observation, info)``."""
        super().reset(seed=seed)
        ds = self.sim.reset(int(self.np_random.integers(2**63 - 1)))
        d = ds[0]
        self._mask = d.mask
        return np.array(d.obs, dtype=np.int64), _info(d, self.sim)

    def step(self, action: Any):
        """Run the action until the AGV's next decision; never terminates, truncated at the horizon."""
        if self._mask is None:
            raise EnvError("AGVGymEnv.step: call reset() first")
        if self.sim.done:
            raise EnvError("AGVGymEnv.step: the episode was truncated at its horizon; call reset()")
        illegal = False
        if isinstance(action, np.ndarray) and action.shape == ():
            action = action.item()
        n_act = self.sim.n_actions
        if not isinstance(action, (int, np.integer)) or isinstance(action, bool) or not 0 <= action < n_act:
            if self.illegal_action == "raise":
                raise EnvError(f"AGVGymEnv.step: action must be an integer in 0..{n_act - 1}, got {action!r}")
            action, illegal = WAIT, True
        elif not self._mask[action]:
            if self.illegal_action == "wait":
                action, illegal = WAIT, True
        d = self.sim.step({0: int(action)})[0]
        self._mask = d.mask
        info = _info(d, self.sim)
        if self.illegal_action == "wait":
            info["illegal"] = illegal
        return np.array(d.obs, dtype=np.int64), float(d.reward), False, self.sim.done, info

    def render(self) -> str | None:
        """The shop floor as text (``render_mode="ansi"``)."""
        if self.render_mode is None:
            gym.logger.warn("AGVGymEnv.render() called without render_mode='ansi'")
            return None
        return self.sim.render()
