"""A native TorchRL face over :class:`AGVSim`: one ``step`` per *decision epoch*.

The AGVs decide asynchronously (an agent decides when its own action ends), so a TorchRL step
here is not "every agent acts" but "the one agent whose action just ended acts": the epoch
``k`` starts at that decision and ends at the next decision of any agent. Per step:

- ``("agents", "observation")`` float ``[n, F]``: each AGV's features *at its latest decision*
  (one-hot location, load, input occupancies, output contents, warehouse bits, the legal-action
  mask it had then, its own index one-hot). An AGV in the middle of an action keeps the
  features of the decision that started it.
- ``("agents", "action_mask")`` bool ``[n, A]``: for the acting AGV its legal actions now; for
  every other AGV only the action it is executing (so a policy masked by it leaves busy AGVs
  on their ongoing action, and a max over it is the value of that ongoing action).
- ``("agents", "acting")`` bool ``[n]``: which AGV decides at this epoch (exactly one).
- ``("agents", "action")`` (input) categorical ``[n]``: only the acting AGV's entry is used.
- ``"reward"`` ``[1]``: the team reward of the epoch, discounted in continuous time to its
  start, ``sum_k exp(-beta (t_k - t_epoch))`` over the deliveries in it; ``"tau"`` ``[1]``: the
  epoch's simulated duration, so the bootstrap discount is ``gamma ** tau`` with
  ``gamma = exp(-beta)`` (TorchRL's ``steps_to_next_obs`` read from ``("next", "tau")``);
  ``"time"`` ``[1]``: simulated time at the end of the epoch.
- ``"state"`` float ``[S]``: the global state a centralised mixer (QMIX) conditions on, at the
  epoch's start: per machine the warehouse queue / its capacity, the drop-off occupancy
  (parts waiting plus slots being filled) and the pick-up contents / buffer capacity, and
  whether the machine works; the fraction of AGVs at each cell, carrying each load and
  running each action. Fractions, not one block per AGV, so S does not grow with the fleet.

**Action spaces** (``actions=``):

- ``"primitive"``: the simulator's primitives (8 on the paper's factory, ``n_actions(M)``) with
  its mask; every Decision is an epoch.
- ``"subtask"``: the top-level subtasks DM1..DMM, DA1..DAM and Wait (2M + 1 actions) with the
  dispatching rules' execution below them (``envs/agv/rules.py``: a :class:`RuleDriver` drives
  the chosen trip along the guide path and loads / unloads). A subtask is legal when its request
  is *serviceable* in the rules' sense (unclaimed item, and for DMi a free unclaimed slot at Di);
  choosing it claims the request, so every load and unload the trip arrives for is legal. Only
  an idle AGV with a choice decides: the primitive decisions inside a trip are taken by the
  rules' navigation, and an idle AGV whose only legal action is Wait waits, and neither is an
  epoch (with a large fleet most AGVs are idle most of the time: one epoch per idle AGV per
  second of Wait made 32 AGVs ~70x the CPU of 8).

Deliveries happen only when an unload ends, which is an AGV's decision instant, so the epoch
reward is exact. Only ``reward="team"`` is supported (the epoch reward is the team's).
"""

from __future__ import annotations

import math

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from deepmaxq.envs.agv.config import N_TYPES, AGVConfig
from deepmaxq.envs.agv.rules import SUBTASKS, RuleDriver, subtasks
from deepmaxq.envs.agv.sim import WAIT, AGVSim, Decision, action_names, obs_nvec
from deepmaxq.envs.agv.sim import n_actions as n_primitives
from deepmaxq.errors import EnvError

ACTION_SPACES = ("primitive", "subtask")
SUBTASK_NAMES = SUBTASKS + ("Wait",)  # the paper's factory; any: subtasks(M) + ("Wait",)
SUBTASK_WAIT = len(SUBTASKS)  # index of Wait among the subtask actions (2M in general)


def n_actions(actions: str, m: int = N_TYPES) -> int:
    """Size of the action space ``actions`` with ``m`` machines ("primitive": 8 with up to four, "subtask": 2m + 1)."""
    if actions not in ACTION_SPACES:
        raise EnvError(f"AGVTorchRLEnv: actions must be one of {ACTION_SPACES} (got {actions!r})")
    return n_primitives(m) if actions == "primitive" else 2 * m + 1


class ObsEncoder:
    """Decision observation (2 + 3M small ints) + legal mask + agent index -> one float vector."""

    def __init__(self, config: AGVConfig, n_act: int):
        m = config.n_machines
        nvec = obs_nvec(config)
        nvec[-m:] = [1] * m  # warehouse bits: one input each, not a one-hot pair
        self._offsets = np.concatenate([[0], np.cumsum(nvec)[:-1]]).astype(np.int64)
        self._bits = len(nvec) - m
        self._n_obs = int(sum(nvec))
        self._n_act = n_act
        self.size = self._n_obs + n_act + config.n_agvs

    def __call__(self, obs: tuple, mask: np.ndarray, agent: int) -> np.ndarray:
        x = np.zeros(self.size, dtype=np.float32)
        o = np.asarray(obs, dtype=np.int64)
        b = self._bits
        x[self._offsets[:b] + o[:b]] = 1.0
        x[self._offsets[b:]] = o[b:]
        x[self._n_obs : self._n_obs + self._n_act] = mask
        x[self._n_obs + self._n_act + agent] = 1.0
        return x


class AGVTorchRLEnv(EnvBase):
    """The AGV task as a TorchRL ``EnvBase`` over decision epochs (see the module docstring).

    ``AGVTorchRLEnv(config=None, actions="subtask", horizon=None, seed=0)``: without a horizon the
    shop runs on forever (training, as the MAXQ runs do); with one, the epoch that reaches it is
    ``done`` / ``truncated``. ``sim`` is the underlying :class:`AGVSim`.
    """

    batch_locked = True

    def __init__(self, config: AGVConfig | None = None, actions: str = "subtask", horizon: float | None = None, seed: int = 0):
        super().__init__(batch_size=torch.Size([]))
        self.config = config or AGVConfig()
        if self.config.reward != "team":
            raise EnvError(f"AGVTorchRLEnv: only reward='team' is supported (got {self.config.reward!r})")
        self.actions = actions
        self.n_machines = m = self.config.n_machines
        self.n_act = n_actions(actions, m)
        self.subtask_names = subtasks(m) + ("Wait",)
        self._subtask_wait = 2 * m
        self.n_agents = n = self.config.n_agvs
        self.sim = AGVSim(self.config, seed, horizon=horizon)
        self._seed: int | None = seed
        self._beta = self.config.beta
        self._cap = self.config.buffer_capacity
        self.encoder = ObsEncoder(self.config, self.n_act)
        self._n_cells = self.sim.layout.n
        self.state_size = 4 * m + self._n_cells + (2 * m + 1) + self.n_act
        # The rules' trip code executes the chosen subtasks; its own choice (here FCFS's) is never asked.
        self.executor = RuleDriver(self.sim, "fcfs", macro=True) if actions == "subtask" else None
        F, A = self.encoder.size, self.n_act
        self.full_observation_spec = Composite(
            agents=Composite(
                observation=Unbounded((n, F), dtype=torch.float32),
                action_mask=Categorical(2, (n, A), dtype=torch.bool),
                acting=Categorical(2, (n,), dtype=torch.bool),
                shape=(n,),
            ),
            tau=Unbounded((1,), dtype=torch.float32),
            time=Unbounded((1,), dtype=torch.float32),
            state=Unbounded((self.state_size,), dtype=torch.float32),
        )
        self.full_action_spec = Composite(agents=Composite(action=Categorical(A, (n,), dtype=torch.int64), shape=(n,)))
        self.full_reward_spec = Composite(reward=Unbounded((1,), dtype=torch.float32))
        self.full_done_spec = Composite(
            done=Categorical(2, (1,), dtype=torch.bool),
            terminated=Categorical(2, (1,), dtype=torch.bool),
            truncated=Categorical(2, (1,), dtype=torch.bool),
        )
        self._wait = WAIT if actions == "primitive" else self._subtask_wait

    # ------------------------------------------------------------------ EnvBase
    def _set_seed(self, seed: int | None) -> None:
        self._seed = seed

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        ds = self.sim.reset(self._seed)
        self._seed = None  # later resets go on drawing from the same generator
        if self.executor is not None:
            self.executor.reset()
        n = self.n_agents
        # Before its first decision an AGV counts as waiting, with what it sees at time 0.
        self._feat = np.stack([self.encoder(self.sim.observe(k), self._no_mask(), k) for k in range(n)])
        self._ongoing = [self._wait] * n
        self._t_epoch = 0.0
        self._delivered = self.sim.delivered
        self._advance(ds, 0.0)  # nothing is delivered before the first choice
        out = self._output(0.0, 0.0, self.sim.done)
        del out["reward"]  # TorchRL: no reward at reset
        return out

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        j = self._acting
        a = int(tensordict.get(("agents", "action"))[j])
        if not 0 <= a < self.n_act or not self._legal[a]:
            names = self.subtask_names if self.executor is not None else action_names(self.n_machines)
            what = names[a] if 0 <= a < len(names) else a
            raise EnvError(f"AGVTorchRLEnv: action {what} of agv_{j} is illegal now (mask {self._legal.astype(int).tolist()})")
        self._ongoing[j] = a
        t0 = self._t_epoch
        if self.executor is None:
            ds = self.sim.step({j: a})
        else:
            ds = self.sim.step({j: self._start_subtask(j, a)})
        reward = self._advance(ds, t0)
        return self._output(reward, self.sim.time - t0, self.sim.done)

    # ------------------------------------------------------------------ internals
    def _advance(self, ds: list, t0: float) -> float:
        """Run the simulator on from decisions ``ds`` to the next epoch and start it (unless the
        horizon came first): the trips' own moves (the rules' execution) and, with subtask
        actions, the Waits of idle AGVs that have nothing else to choose, which are no choice.
        Returns the reward since ``t0``, discounted to it."""
        reward = 0.0
        while True:
            new, self._delivered = self.sim.delivered - self._delivered, self.sim.delivered
            if new:  # deliveries happen when an unload ends: at the instant this sim step stopped
                reward += new * math.exp(-self._beta * (self.sim.time - t0))
            if self.sim.done:
                break
            d = ds[0]
            if self.executor is None:
                legal = d.mask.astype(bool)
                break
            if self.executor.plan[d.agent] >= 0:
                ds = self.sim.step({d.agent: self.executor.decide(d.agent, d.obs[0], d.obs[1])})
                continue
            legal = self.subtask_mask()
            if legal.sum() > 1:
                break  # an idle AGV with a choice decides: the next epoch
            # Wait is its only action: it waits without an epoch (its features: this decision's)
            self._feat[d.agent] = self.encoder(d.obs, legal, d.agent)
            self._ongoing[d.agent] = self._subtask_wait
            ds = self.sim.step({d.agent: WAIT})
        self._t_epoch = self.sim.time
        if not self.sim.done:
            self._epoch(ds[0], legal)
        return reward

    def _no_mask(self) -> np.ndarray:
        m = np.zeros(self.n_act, dtype=bool)
        m[self._wait] = True
        return m

    def _epoch(self, d: Decision, legal: np.ndarray) -> None:
        """Agent ``d.agent`` decides: record its features and legal actions."""
        j = d.agent
        self._acting = j
        self._legal = legal
        self._feat[j] = self.encoder(d.obs, self._legal, j)

    def subtask_mask(self) -> np.ndarray:
        """Serviceable subtasks now (the rules' ``select`` condition, claims included) + Wait."""
        s, c, cap, k = self.sim, self.executor.claims, self._cap, self.n_machines
        m = np.zeros(self.n_act, dtype=bool)
        for i in range(k):
            m[i] = s.wh_items[i] > c.part[i] and cap - s.in_items[i] - s.in_inc[i] - c.slot[i] > 0
            m[k + i] = s.out_items[i] > c.asm[i]
        m[self._subtask_wait] = True
        return m

    def _start_subtask(self, j: int, p: int) -> int:
        """Claim subtask p for agent j (``RuleDriver.claim``, as the rules do after ``select``); its first primitive."""
        if p == self._subtask_wait:
            return WAIT
        self.executor.claim(j, p)
        return self.executor.decide(j, self.sim.location(j), self.sim.load(j))

    def global_state(self) -> np.ndarray:
        """The ``"state"`` entry (module docstring): the shop and the fleet's make-up, as fractions."""
        s, m, n = self.sim, self.n_machines, self.n_agents
        cap, whcap = float(self._cap), float(self.config.warehouse_capacity)
        shop = [[w / whcap for w in s.wh_items], [(a + b) / cap for a, b in zip(s.in_items, s.in_inc)],
                [o / cap for o in s.out_items], [float(b) for b in s.busy]]
        fleet = [np.bincount([s.location(j) for j in range(n)], minlength=self._n_cells),
                 np.bincount([s.load(j) for j in range(n)], minlength=2 * m + 1),
                 np.bincount(self._ongoing, minlength=self.n_act)]
        return np.concatenate([np.ravel(shop), np.concatenate(fleet) / n]).astype(np.float32)

    def _output(self, reward: float, tau: float, done: bool) -> TensorDictBase:
        n = self.n_agents
        mask = np.zeros((n, self.n_act), dtype=bool)
        mask[np.arange(n), self._ongoing] = True
        acting = np.zeros(n, dtype=bool)
        if not done:
            j = self._acting
            mask[j] = self._legal
            acting[j] = True
        mask_t = torch.from_numpy(mask)
        # Random actions (check_env_specs, rand_step) then respect the mask, as the policy does.
        self.full_action_spec["agents", "action"].update_mask(mask_t)
        return TensorDict(
            {
                "agents": TensorDict(
                    {"observation": torch.from_numpy(self._feat.copy()), "action_mask": mask_t, "acting": torch.from_numpy(acting)},
                    batch_size=(n,),
                ),
                "reward": torch.tensor([reward], dtype=torch.float32),
                "tau": torch.tensor([tau], dtype=torch.float32),
                "time": torch.tensor([self.sim.time], dtype=torch.float32),
                "state": torch.from_numpy(self.global_state()),
                "done": torch.tensor([done]),
                "terminated": torch.tensor([False]),
                "truncated": torch.tensor([done]),
            },
            batch_size=(),
        )
