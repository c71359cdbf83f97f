"""Taxi as a deepmaxq domain: gymnasium's ``Taxi-v4`` with Dietterich's hierarchy.

Evaluation: the greedy return from each of gymnasium's 300 start states, episode i reset with
seed ``EVAL_SEED + i`` (independent noise per episode where the env has any: ``is_rainy``,
``fickle_passenger``). Taxi is gymnasium's env, not ours, so this domain reads and writes its
state for checkpoints (``env_state``).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from pydantic import BaseModel, ConfigDict, StrictBool

from deepmaxq.domain import EVAL_SEED, Domain, format_trace
from deepmaxq.envs.taxi.hierarchy import NAMES, decode, start_states, taxi_features, taxi_hierarchy


class TaxiKwargs(BaseModel):
    """``env.kwargs`` of Taxi: gymnasium's own options."""

    model_config = ConfigDict(extra="forbid")
    is_rainy: StrictBool = False
    fickle_passenger: StrictBool = False


def make_env(kw: TaxiKwargs):
    """``Taxi-v4`` with its 200-step time limit."""
    return gym.make("Taxi-v4", **kw.model_dump())


def evaluate(agent, kw: TaxiKwargs, cfg) -> dict:
    """Greedy return from each of the 300 start states (undiscounted, 200-step cap); ``stuck``:
    the share cut by the time limit after coming back to a state with the same task stack."""
    env = make_env(kw)
    returns, stuck = [], 0
    for i, s in enumerate(start_states()):
        env.reset(seed=EVAL_SEED + i)
        env.unwrapped.s = s
        obs, ret, seen, revisited = s, 0.0, set(), False
        agent.reset()
        while True:
            here = (obs, agent.decision_state())
            revisited = revisited or here in seen
            seen.add(here)
            a = agent.act(obs)  # polled where eval.polled says (Domain.greedy_evaluation)
            obs, r, term, trunc, _ = env.step(a)
            agent.observe(r, obs, term, trunc)
            ret += r
            if term or trunc:
                break
        returns.append(ret)
        stuck += revisited and not term
    env.close()
    returns = np.asarray(returns)
    return {"mean_return": float(returns.mean()), "min_return": float(returns.min()), "stuck": stuck / len(returns),
            "start_states": len(returns), "eval_episodes": len(returns)}


def trace(agent, kw: TaxiKwargs, seed: int) -> list[str]:
    """One greedy episode from ``reset(seed=seed)``, with the start written out."""
    env = make_env(kw)
    obs, _ = env.reset(seed=seed)
    row, col, p, d = decode(int(obs))
    lines = [f"start: taxi at (row {row}, col {col}), passenger at {NAMES[p]}, destination {NAMES[d]}"]
    agent.reset()
    agent.trace = []
    ret, term = 0.0, False
    while True:
        obs, r, term, trunc, _ = env.step(agent.act(obs))
        agent.observe(r, obs, term, trunc)
        ret += r
        if term or trunc:
            break
    lines += format_trace(agent.trace)
    lines.append(f"end: return {ret:g}" + ("" if term else " (time limit: not delivered)"))
    return lines


def _wrappers(env):
    while True:
        yield env
        if not hasattr(env, "env"):
            return
        env = env.env


def get_env_state(env) -> dict:
    """Taxi's state, generator and time limits, as plain python."""
    u = env.unwrapped
    state = {k: getattr(u, k) for k in ("s", "lastaction", "fickle_step", "taxi_orientation") if hasattr(u, k)}
    state["np_random"] = u.np_random.bit_generator.state
    state["elapsed"] = [getattr(w, "_elapsed_steps", None) for w in _wrappers(env)]
    return state


def set_env_state(env, state: dict) -> None:
    """Restore what :func:`get_env_state` returned."""
    env.reset(seed=0)  # passes the wrappers' order checks; everything is overwritten below
    state = dict(state)
    u = env.unwrapped
    u.np_random.bit_generator.state = state.pop("np_random")
    for w, n in zip(_wrappers(env), state.pop("elapsed")):
        if n is not None:
            w._elapsed_steps = n
    for k, v in state.items():
        setattr(u, k, v)


def domain() -> Domain:
    """The Taxi domain (entry point ``taxi``)."""
    return Domain(
        name="taxi",
        make_env=make_env,
        hierarchy=lambda kw: taxi_hierarchy(),
        kwargs=TaxiKwargs,
        evaluate=evaluate,
        trace=trace,
        features=lambda h, kw, levels: taxi_features(h),
        env_state=(get_env_state, set_env_state),
        action_mask=False,  # gymnasium's mask is a hint Dietterich's flat Q learned without
    )
