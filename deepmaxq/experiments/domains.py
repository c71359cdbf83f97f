"""The registry of domains: for each env id, how to build its env, hierarchy and evaluation.

A new domain is an env plus a hierarchy file plus one :class:`Domain` entry here; the
learners never special-case a domain.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from deepmaxq.errors import ConfigError


@dataclass
class Domain:
    """How the experiments layer drives one environment.

    make_env(kwargs, seed): a gymnasium env (single-agent domains).
    hierarchy(kwargs): the domain's MAXQ task graph.
    actions(kwargs): the primitive actions (for flat Q).
    evaluate(agent, kwargs, cfg): greedy evaluation -> the summary's ``eval`` dict.
    start_state(env, seed): a start state for ``deepmaxq trace``.
    """

    name: str
    make_env: Callable[[dict, int], Any]
    hierarchy: Callable[[dict], Any]
    actions: Callable[[dict], list]
    evaluate: Callable[..., dict]
    learners: tuple[str, ...]
    budget_key: str = "steps"
    describe_state: Callable[[Any], str] = repr
    kwargs_allowed: frozenset = field(default_factory=frozenset)


# --------------------------------------------------------------------------- Taxi


def _taxi_env(kwargs: dict, seed: int):
    import gymnasium as gym

    return gym.make("Taxi-v4", **kwargs)


def _taxi_hierarchy(kwargs: dict):
    from deepmaxq.envs.taxi.hierarchy import taxi_hierarchy

    return taxi_hierarchy()


def _taxi_evaluate(agent, kwargs: dict, cfg) -> dict:
    """Greedy return from each of the 300 start states (undiscounted, 200-step cap)."""
    from deepmaxq.envs.taxi.hierarchy import start_states

    env = _taxi_env(kwargs, 0)
    env.reset(seed=0)
    returns = []
    polled = cfg.eval.polled
    for s in start_states():
        env.reset(seed=0)
        env.unwrapped.s = s
        obs, ret = s, 0.0
        agent.reset()
        while True:
            a = agent.act(obs, polled=True) if polled else agent.act(obs)
            obs, r, term, trunc, _ = env.step(a)
            agent.observe(r, obs, term, trunc)
            ret += r
            if term or trunc:
                break
        returns.append(ret)
    env.close()
    returns = np.asarray(returns)
    return {"mean_return": float(returns.mean()), "min_return": float(returns.min()), "start_states": len(returns)}


def _taxi_state(s) -> str:
    from deepmaxq.envs.taxi.hierarchy import NAMES, decode

    row, col, p, d = decode(int(s))
    where = "in taxi" if p == 4 else f"at {NAMES[p]}"
    return f"taxi at (row {row}, col {col}), passenger {where}, destination {NAMES[d]}"


DOMAINS: dict[str, Domain] = {
    "taxi": Domain(
        "taxi",
        _taxi_env,
        _taxi_hierarchy,
        lambda kw: list(range(6)),
        _taxi_evaluate,
        learners=("maxq", "flat_q"),
        describe_state=_taxi_state,
        kwargs_allowed=frozenset({"is_rainy", "fickle_passenger"}),
    ),
}


def get_domain(name: str) -> Domain:
    try:
        return DOMAINS[name]
    except KeyError:
        raise ConfigError(f"config key 'env.id': unknown environment {name!r} (known: {', '.join(sorted(DOMAINS))})") from None


def check_config(cfg) -> None:
    """Checks that need the domain: env id, its kwargs, the learner, the budget unit."""
    dom = get_domain(cfg.env.id)
    for k in cfg.env.kwargs:
        if k not in dom.kwargs_allowed:
            allowed = ", ".join(sorted(dom.kwargs_allowed)) or "none"
            raise ConfigError(f"config key 'env.kwargs.{k}': unknown for {dom.name} (allowed: {allowed})")
    if cfg.learner.name not in dom.learners:
        raise ConfigError(
            f"config key 'learner.name': {cfg.learner.name!r} does not run on {dom.name} (allowed: {', '.join(dom.learners)})"
        )
    if getattr(cfg.budget, dom.budget_key) is None:
        raise ConfigError(f"config key 'budget.{dom.budget_key}' is required for {dom.name}")
    if cfg.mode == "neural" and cfg.learner.name not in ("maxq", "coop", "selfish"):
        raise ConfigError("config key 'mode': neural runs MAXQ learners only (maxq, coop, selfish)")
