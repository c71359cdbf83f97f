"""Two-robot trash collection as a deepmaxq domain, through its PettingZoo parallel face.

Evaluation: greedy steps until both items are in the Dump from a fixed set of start states
(all 124 for one robot; a fixed sample of 100 for two), episode i reset with seed
``EVAL_SEED + i``.
"""

from __future__ import annotations

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, StrictBool

from deepmaxq.domain import EVAL_SEED, Domain, format_trace
from deepmaxq.envs.trash.env import TrashWorld
from deepmaxq.envs.trash.faces import TrashParallelEnv
from deepmaxq.envs.trash.hierarchy import trash_hierarchy
from deepmaxq.experiments.drivers import ParallelDriver


class TrashKwargs(BaseModel):
    """``env.kwargs`` of trash collection."""

    model_config = ConfigDict(extra="forbid")
    n_robots: int = Field(2, ge=1, le=2)
    max_steps: int | None = Field(1000, ge=1)
    result_abstraction: StrictBool = True  # Root's Nav Q nodes see the items' statuses only


def make_env(kw: TrashKwargs) -> TrashParallelEnv:
    """The PettingZoo parallel face (one robot is a team of one)."""
    return TrashParallelEnv(n_robots=kw.n_robots, max_steps=kw.max_steps)


def start_states(kw: TrashKwargs) -> list:
    """Evaluation start states: all 124 for one robot; a fixed sample of 100 for two."""
    starts = list(TrashWorld(n_robots=kw.n_robots).start_states())
    if len(starts) > 100:
        pick = np.random.default_rng(20240101).choice(len(starts), size=100, replace=False)
        starts = [starts[i] for i in sorted(pick)]
    return starts


def evaluate(agent, kw: TrashKwargs, cfg) -> dict:
    """Greedy steps until both items are in the Dump, averaged over start states.

    ``race_fraction``: episodes in which two robots navigated to the same can at once;
    ``stuck``: episodes cut by the time limit after coming back to a situation they had been in.
    """
    driver = ParallelDriver(make_env(kw), agent)
    steps, finished, races, stuck = [], 0, 0, 0
    for i, start in enumerate(start_states(kw)):
        driver.reset(seed=EVAL_SEED + i, options={"start": start})
        raced, t, seen, revisited = False, 0, set(), False
        while True:
            here = driver.situation()
            revisited = revisited or here in seen
            seen.add(here)
            _, ended = driver.step(auto_reset=False)
            t += 1
            running = [x for x in agent.subtasks(0) if x in ("Nav(T1)", "Nav(T2)")]
            raced = raced or len(running) != len(set(running))
            if ended:
                break
        finished += driver.last_terminated
        stuck += revisited and not driver.last_terminated
        races += raced
        steps.append(t)
    n = len(steps)
    return {"steps_to_goal": float(np.mean(steps)), "finished": finished / n, "race_fraction": races / n,
            "stuck": stuck / n, "start_states": n, "eval_episodes": n}


def trace(agent, kw: TrashKwargs, seed: int) -> list[str]:
    """Each robot's subtasks from the paper's standard start (Fig. 6)."""
    driver = ParallelDriver(make_env(kw), agent)
    driver.reset(seed=seed, options={"start": "standard"})
    for a in agent.agents:
        a.trace = []
    t = 0
    while True:
        _, ended = driver.step(auto_reset=False)
        t += 1
        if ended:
            break
    lines = []
    for k, a in enumerate(agent.agents):
        lines.append(f"Learned policy for robot {k}")
        lines += format_trace(a.trace, indent=1)
    lines.append(f"end: {t} steps" + ("" if driver.last_terminated else " (time limit: not finished)"))
    return lines


def domain() -> Domain:
    """The trash-collection domain (entry point ``trash``); neural features are derived from
    the observation space."""
    return Domain(
        name="trash",
        make_env=make_env,
        hierarchy=lambda kw: trash_hierarchy(result_abstraction=kw.result_abstraction),
        n_agents=lambda kw: kw.n_robots,
        kwargs=TrashKwargs,
        evaluate=evaluate,
        trace=trace,
    )
