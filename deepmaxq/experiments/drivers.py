"""Drivers: the loop that feeds an environment's steps to its learner(s), one step at a time.

One driver per env API, none per domain: :class:`GymDriver` (a ``gymnasium.Env``, one
learner), :class:`ParallelDriver` (a PettingZoo ``ParallelEnv``, a team acting together) and
:class:`AECDriver` (a PettingZoo ``AECEnv``, a team taking turns: asynchronous decisions,
each agent deciding when its own action ends). ``step()`` executes one decision and returns
``(units, episode_ended)``; units are what the budget counts: 1 per decision, or the
simulated seconds elapsed (``info["time"]``) for ``clock="sim_time"``. What the learners get
from ``info``: ``action_mask`` (if the domain passes masks), ``discount`` (continuous time:
``exp(-beta tau)``) and ``events`` (event-terminated subtasks).
"""

from __future__ import annotations

import sys
from typing import Any

import numpy as np

from deepmaxq.errors import ConfigError, EnvError
from deepmaxq.learners.base import hashable


def plain(x: Any) -> Any:
    """numpy scalars inside nested tuples/lists/dicts -> python ones; tuples stay tuples, so
    the value goes through ``torch.load(weights_only=True)`` unchanged."""
    if isinstance(x, tuple):
        return tuple(plain(v) for v in x)
    if isinstance(x, list):
        return [plain(v) for v in x]
    if isinstance(x, dict):
        return {k: plain(v) for k, v in x.items()}
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, (frozenset, set)):
        return sorted(plain(v) for v in x)
    return x


def make_driver(env, agent, domain=None):
    """The driver for ``env``'s API (gymnasium / PettingZoo Parallel / AEC), with the
    domain's clock, mask and env-state settings (defaults without a domain)."""
    from gymnasium import Env
    from pettingzoo import AECEnv, ParallelEnv

    opts = {}
    if domain is not None:
        opts = dict(clock=domain.budget, masks=domain.action_mask, env_state=domain.env_state)
    if isinstance(env, (AECEnv, ParallelEnv)):  # one learner per agent, matched by position
        n_env, n_team = len(env.possible_agents), len(getattr(agent, "agents", [agent]))
        if n_env != n_team:
            name = domain.name if domain is not None else "the env"
            raise ConfigError(f"{name}: the env has {n_env} agents (possible_agents), the team {n_team} "
                              "(the domain's n_agents must match its env)")
    if isinstance(env, AECEnv):
        return AECDriver(env, agent, **opts)
    if isinstance(env, ParallelEnv):
        return ParallelDriver(env, agent, **opts)
    if isinstance(env, Env):
        return GymDriver(env, agent, **opts)
    name = domain.name if domain is not None else "the domain"
    raise ConfigError(
        f"{name}: make_env gave {type(env).__name__}; it must be a gymnasium.Env, a PettingZoo ParallelEnv or AECEnv"
    )


class _Driver:
    """What the three drivers share: the clock, masks and the env's state for checkpoints."""

    def __init__(self, env, agent, clock: str = "steps", masks: bool = True, env_state=None):
        if clock not in ("steps", "sim_time"):
            raise ValueError(f"clock must be 'steps' or 'sim_time', got {clock!r}")
        self.env, self.agent = env, agent
        self.clock, self.masks = clock, masks
        self._get, self._set = env_state or (_env_get, _env_set)
        self.primitive_steps = 0  # decisions taken (every agent's)
        self.last_reward = 0.0  # the last step's reward (the mean over agents for a team)
        self.last_terminated = False  # whether the last episode end was a termination

    kind = ""  # names the driver in its checkpoint state
    _saved: tuple[str, ...] = ()  # what an episode in progress needs besides the env's own state

    def _mask(self, info: dict):
        return info.get("action_mask") if self.masks else None

    def situation(self):
        """What the next decision depends on, hashable: the observation(s) and the agent's
        decision state (task stacks). The same situation twice in a deterministic env is a cycle."""
        return hashable(self.obs), self.agent.decision_state()

    def state_dict(self) -> dict:
        """The env's state, the episode's pending values and the counter, for checkpoints."""
        return {"kind": self.kind, "env": self.env_state(), "primitive_steps": self.primitive_steps,
                **{k: plain(getattr(self, k)) for k in self._saved}}

    def load_state_dict(self, state: dict, seed: int = 0) -> None:
        """Restore what :meth:`state_dict` returned (``seed``: see :meth:`restore_env`)."""
        if state.get("kind") != self.kind:
            raise ValueError(f"not a {self.kind} driver state (got {state.get('kind')!r})")
        self.restore_env(state["env"], seed)
        if state["env"] is not None:
            for k in self._saved:
                setattr(self, k, state[k])
        self.primitive_steps = state["primitive_steps"]

    def env_state(self):
        """The env's state as plain python (None if the env cannot give it)."""
        state = self._get(self.env)
        return None if state is None else plain(state)

    def restore_env(self, state, seed: int) -> None:
        """Put the env back in ``state``; an env without state starts a fresh episode (seeded
        with ``seed``) and says so: the resumed run then differs from an uninterrupted one."""
        if state is not None:
            self._set(self.env, state)
            return
        print(
            f"deepmaxq: warning: {type(self.env.unwrapped).__name__} has no get_state/set_state: "
            "the resumed run starts a fresh episode (it will differ from an uninterrupted run)",
            file=sys.stderr,
        )
        self.reset(seed=seed)


def _env_get(env):
    get = getattr(env.unwrapped, "get_state", None)
    return None if get is None else get()


def _env_set(env, state) -> None:
    env.unwrapped.set_state(state)


class GymDriver(_Driver):
    """One learner on a gymnasium env."""

    kind, _saved = "gym", ("obs", "info")

    def reset(self, seed: int | None = None, options: dict | None = None) -> None:
        """Start an episode of the env and the learner."""
        self.obs, self.info = self.env.reset(seed=seed, options=options)
        self.agent.reset()

    def step(self, auto_reset: bool = True) -> tuple[float, bool]:
        """One primitive step (a new episode after the end, if ``auto_reset``)."""
        t0 = self.info.get("time", 0.0)
        obs, r, term, trunc, info = self.env.step(self.agent.act(self.obs, self._mask(self.info)))
        self.agent.observe(r, obs, term, trunc, discount=info.get("discount"), events=info.get("events", frozenset()))
        self.primitive_steps += 1
        self.last_reward = float(r)
        self.obs, self.info = obs, info
        units = 1.0 if self.clock == "steps" else info["time"] - t0
        if term or trunc:
            self.last_terminated = bool(term)
            if auto_reset:
                self.reset()
            return units, True
        return units, False



class ParallelDriver(_Driver):
    """A team on a PettingZoo parallel env: every agent acts at every step. Each agent learns
    from its own reward, next observation and ``info["events"]``; agents must stay until the
    episode ends (an env that removes some earlier is refused)."""

    kind, _saved = "parallel", ("obs", "infos")

    def __init__(self, env, team, **opts):
        super().__init__(env, team, **opts)
        self.names = list(env.possible_agents)

    def reset(self, seed: int | None = None, options: dict | None = None) -> None:
        """Start an episode of the env and the team."""
        obs, infos = self.env.reset(seed=seed, options=options)
        self.obs = [obs[a] for a in self.names]
        self.infos = [infos.get(a, {}) for a in self.names]
        self.agent.reset()

    def step(self, auto_reset: bool = True) -> tuple[float, bool]:
        """One joint step (a new episode after the end, if ``auto_reset``)."""
        names = self.names
        t0 = self.infos[0].get("time", 0.0)
        masks = [self._mask(i) for i in self.infos] if self.masks else None
        actions = self.agent.act(self.obs, masks)
        obs, rewards, terms, truncs, infos = self.env.step(dict(zip(names, actions)))
        if set(obs) != set(names) and (set(self.env.agents) or set(obs)):
            raise EnvError(f"ParallelDriver: agents must stay until the episode ends; got observations for {sorted(obs)}")
        self.obs = [obs[a] for a in names]
        self.infos = [infos.get(a, {}) for a in names]
        reward = [rewards[a] for a in names]
        term = [bool(terms[a]) for a in names]
        trunc = [bool(truncs[a]) for a in names]
        self.agent.observe(reward, self.obs, term, trunc, discount=[i.get("discount") for i in self.infos],
                           events=[i.get("events", frozenset()) for i in self.infos])
        self.primitive_steps += 1
        self.last_reward = float(np.mean(reward))
        units = 1.0 if self.clock == "steps" else self.infos[0]["time"] - t0
        if all(t or u for t, u in zip(term, trunc)):
            self.last_terminated = all(term)
            if auto_reset:
                self.reset()
            return units, True
        return units, False



class AECDriver(_Driver):
    """A team on a PettingZoo AEC env: agents take turns (``agent_selection``), each when its
    own action has ended, as in a discrete-event simulator. At its turn an agent first learns
    from what ended (the reward accrued since it acted, ``info["discount"]``,
    ``info["events"]``), then chooses its next action."""

    kind, _saved = "aec", ("acted",)

    def __init__(self, env, team, **opts):
        super().__init__(env, team, **opts)
        self.names = list(env.possible_agents)
        self.index = {a: k for k, a in enumerate(self.names)}
        self.acted: set[str] = set()

    def reset(self, seed: int | None = None, options: dict | None = None) -> None:
        """Start an episode of the env and the team."""
        self.env.reset(seed=seed, options=options)
        self.agent.reset()
        self.acted = set()

    def turn(self) -> tuple:
        """The deciding agent and its observation."""
        name = self.env.agent_selection
        return name, hashable(self.env.observe(name))

    def situation(self):
        """The deciding agent, its observation and the team's decision state."""
        return *self.turn(), self.agent.decision_state()

    def _now(self) -> float:
        env = self.env
        return env.infos[env.agent_selection].get("time", 0.0) if env.agents else 0.0

    def step(self, auto_reset: bool = True) -> tuple[float, bool]:
        """The turn of ``env.agent_selection`` (a new episode after the end, if ``auto_reset``)."""
        env, learners, n = self.env, self.agent.agents, len(self.names)
        t0 = self._now()
        self.last_reward = 0.0
        while True:
            name = env.agent_selection
            obs, r, term, trunc, info = env.last()
            learner = learners[self.index[name]]
            if name in self.acted:  # its action ended: learn from it
                learner.observe(r, obs, term, trunc, discount=info.get("discount"), events=info.get("events", frozenset()))
                self.last_reward += float(r) / n
            if not (term or trunc):
                break
            self.acted.discard(name)  # this agent's episode is over
            self.last_terminated = bool(term)
            env.step(None)
            if not env.agents:
                if auto_reset:
                    self.reset()
                return 0.0, True
        env.step(learner.act(obs, self._mask(info)))
        self.acted.add(name)
        self.primitive_steps += 1
        return (1.0 if self.clock == "steps" else self._now() - t0), False

    def load_state_dict(self, state: dict, seed: int = 0) -> None:
        """Restore what :meth:`state_dict` returned."""
        super().load_state_dict(state, seed)
        self.acted = set(self.acted)
