"""Drivers: the loop that feeds an environment's steps to its learner(s), one step at a time.

``step()`` executes one decision round and returns ``(units, episode_ended)``, where units
are what the budget counts (primitive steps, or simulated seconds in continuous time).
"""

from __future__ import annotations

from typing import Any

import numpy as np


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


def _set_rng(rng: np.random.Generator, state: dict) -> None:
    rng.bit_generator.state = state


class GymDriver:
    """One learner on a gymnasium env (Taxi)."""

    def __init__(self, env, agent):
        self.env, self.agent = env, agent
        self.obs = None

    def reset(self, seed: int | None = None, **options) -> None:
        """Start an episode of the env and the learner."""
        self.obs, _ = self.env.reset(seed=seed, options=options or None)
        self.agent.reset()

    def step(self) -> tuple[float, bool]:
        """One primitive step; resets at the episode's end. Returns ``(1.0, episode_ended)``."""
        obs, r, term, trunc, _ = self.env.step(self.agent.act(self.obs))
        self.agent.observe(r, obs, term, trunc)
        self.last = (r, term, trunc)
        if term or trunc:
            self.reset()
            return 1.0, True
        self.obs = obs
        return 1.0, False

    # Checkpoints: everything the next step() depends on, as plain python.
    def _wrappers(self):
        w = self.env
        while True:
            yield w
            if not hasattr(w, "env"):
                return
            w = w.env

    def state_dict(self) -> dict:
        """The env's state, generator and time limits and the current observation, for checkpoints."""
        u = self.env.unwrapped
        env = {
            k: plain(getattr(u, k))
            for k in ("s", "lastaction", "fickle_step", "taxi_orientation")
            if hasattr(u, k)
        }
        env["np_random"] = plain(u.np_random.bit_generator.state)
        env["elapsed"] = [plain(getattr(w, "_elapsed_steps", None)) for w in self._wrappers()]
        return {"kind": "gym", "obs": plain(self.obs), "env": env}

    def load_state_dict(self, state: dict) -> None:
        """Restore what :meth:`state_dict` returned."""
        if state.get("kind") != "gym":
            raise ValueError("not a GymDriver state")
        self.env.reset(seed=0)  # passes the wrappers' order checks; everything is overwritten below
        u, env = self.env.unwrapped, dict(state["env"])
        _set_rng(u.np_random, env.pop("np_random"))
        for w, n in zip(self._wrappers(), env.pop("elapsed")):
            if n is not None:
                w._elapsed_steps = n
        for k, v in env.items():
            setattr(u, k, v)
        self.obs = state["obs"]


class ParallelDriver:
    """A team on a world where every agent acts at every step (trash collection).

    ``world.step(actions) -> (observations, reward, terminated, truncated, info)`` with
    ``info["events"][k]`` the events of agent k.
    """

    def __init__(self, world, team):
        self.world, self.team = world, team
        self.obs = None
        self.last = None

    def reset(self, seed: int | None = None, start=None) -> None:
        """Start an episode of the world (from ``start`` if given) and the team."""
        self.obs, _ = self.world.reset(seed=seed, start=start)
        self.team.reset()

    def step(self, auto_reset: bool = True) -> tuple[float, bool]:
        """One joint step; returns ``(1.0, episode_ended)`` (and resets then, if ``auto_reset``)."""
        obs, r, term, trunc, info = self.world.step(self.team.act(self.obs))
        self.team.observe(r, obs, term, trunc, events=info.get("events"))
        self.last = (r, term, trunc)
        self.obs = obs
        if term or trunc:
            if auto_reset:
                self.reset()
            return 1.0, True
        return 1.0, False

    def state_dict(self) -> dict:
        """The world's state, step count and generator, for checkpoints."""
        w = self.world
        return {
            "kind": "parallel",
            "obs": plain(self.obs),
            "last": plain(self.last),
            "world": {"state": plain(w.state), "t": w.t, "done": w._done, "rng": plain(w.rng.bit_generator.state)},
        }

    def load_state_dict(self, state: dict) -> None:
        """Restore what :meth:`state_dict` returned."""
        if state.get("kind") != "parallel":
            raise ValueError("not a ParallelDriver state")
        w, ws = self.world, state["world"]
        w.state, w.t, w._done = ws["state"], ws["t"], ws["done"]
        _set_rng(w.rng, ws["rng"])
        self.obs, self.last = state["obs"], state["last"]


class EventDriver:
    """A team on an asynchronous discrete-event simulator (AGV): only agents whose action
    ended decide. ``sim.step({agent: action}) -> [Decision]`` (see ``envs/agv/sim.py``); a
    Decision carries the reward accrued over its interval tau and ``discount = exp(-beta tau)``.
    Learners that take an action mask (flat Q) get the Decision's mask.
    """

    def __init__(self, sim, team):
        self.sim, self.team = sim, team
        self.masked = [_takes_mask(a) for a in team.agents]
        self.pending: list = []
        self.acted: set[int] = set()
        self.primitive_steps = 0

    def reset(self, seed: int | None = None) -> None:
        """An empty shop at time 0 and fresh episodes for the team."""
        self.pending = self.sim.reset(seed)
        self.team.reset()
        self.acted = set()
        self._mark = (0.0, 0)

    def online(self) -> dict:
        """Throughput while learning (exploration included) since the last call: the curve
        the paper's figures plot."""
        t0, d0 = self._mark
        t, d = self.sim.time, self.sim.delivered
        self._mark = (t, d)
        return {"online_throughput": (d - d0) / (t - t0) if t > t0 else 0.0}

    def step(self) -> tuple[float, bool]:
        """One decision round: the deciding agents learn from what ended, then act. Returns ``(simulated seconds, horizon reached)``."""
        t0 = self.sim.time
        agents = self.team.agents
        for d in self.pending:  # every agent that decides now first learns from what ended
            if d.agent in self.acted:
                agents[d.agent].observe(d.reward, d.obs, False, discount=d.discount, events=d.events)
        if self.sim.done:
            return 0.0, True
        actions = {}
        for d in self.pending:
            a = agents[d.agent]
            actions[d.agent] = a.act(d.obs, mask=d.mask) if self.masked[d.agent] else a.act(d.obs)
            self.acted.add(d.agent)
        self.primitive_steps += len(actions)
        self.pending = self.sim.step(actions)
        return self.sim.time - t0, False

    _DECISION = ("agent", "obs", "tau", "reward", "discount", "events", "mask")

    def state_dict(self) -> dict:
        """The simulator, the pending decisions and the counters, for checkpoints."""
        pending = [{k: plain(getattr(d, k)) for k in self._DECISION} for d in self.pending]
        return {
            "kind": "event",
            "sim": self.sim.get_state(),
            "pending": pending,
            "acted": sorted(self.acted),
            "primitive_steps": self.primitive_steps,
            "mark": list(self._mark),
        }

    def load_state_dict(self, state: dict) -> None:
        """Restore what :meth:`state_dict` returned."""
        if state.get("kind") != "event":
            raise ValueError("not an EventDriver state")
        from deepmaxq.envs.agv.sim import Decision

        self.sim.set_state(state["sim"])
        self.pending = [
            Decision(**{**d, "events": frozenset(d["events"]), "mask": np.asarray(d["mask"], dtype=np.int8)})
            for d in state["pending"]
        ]
        self.acted = set(state["acted"])
        self.primitive_steps = int(state["primitive_steps"])
        self._mark = tuple(state["mark"])


def _takes_mask(agent) -> bool:
    import inspect

    return "mask" in inspect.signature(agent.act).parameters
