"""Drivers: the loop that feeds an environment's steps to its learner(s), one step at a time.

``step()`` executes one decision round and returns ``(units, episode_ended)``, where units
are what the budget counts (primitive steps, or simulated seconds in continuous time).
"""

from __future__ import annotations


class GymDriver:
    """One learner on a gymnasium env (Taxi)."""

    def __init__(self, env, agent):
        self.env, self.agent = env, agent
        self.obs = None

    def reset(self, seed: int | None = None, **options) -> None:
        self.obs, _ = self.env.reset(seed=seed, options=options or None)
        self.agent.reset()

    def step(self) -> tuple[float, bool]:
        obs, r, term, trunc, _ = self.env.step(self.agent.act(self.obs))
        self.agent.observe(r, obs, term, trunc)
        self.last = (r, term, trunc)
        if term or trunc:
            self.reset()
            return 1.0, True
        self.obs = obs
        return 1.0, False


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
        self.obs, _ = self.world.reset(seed=seed, start=start)
        self.team.reset()

    def step(self, auto_reset: bool = True) -> tuple[float, bool]:
        obs, r, term, trunc, info = self.world.step(self.team.act(self.obs))
        self.team.observe(r, obs, term, trunc, events=info.get("events"))
        self.last = (r, term, trunc)
        self.obs = obs
        if term or trunc:
            if auto_reset:
                self.reset()
            return 1.0, True
        return 1.0, False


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


def _takes_mask(agent) -> bool:
    import inspect

    return "mask" in inspect.signature(agent.act).parameters
