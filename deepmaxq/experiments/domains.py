"""The registry of domains: for each env id, how to build its env, hierarchy and evaluation.

A new domain is an env plus a hierarchy file plus one :class:`Domain` entry here; the
learners never special-case a domain.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from deepmaxq.errors import ConfigError, EnvError


@dataclass
class Domain:
    """How the experiments layer drives one environment.

    make_driver(kwargs, agent, seed): the env wrapped in a driver (see ``drivers``).
    hierarchy(kwargs): the domain's MAXQ task graph.
    actions(kwargs): the primitive actions (for flat Q).
    n_agents(kwargs): how many learners act in it.
    evaluate(agent, kwargs, cfg): greedy evaluation -> the summary's ``eval`` dict.
    trace(agent, kwargs, seed): the greedy hierarchical policy as text lines (Fig. 6).
    """

    name: str
    make_driver: Callable[[dict, Any, int], Any]
    hierarchy: Callable[[dict], Any]
    actions: Callable[[dict], list]
    evaluate: Callable[..., dict]
    trace: Callable[..., list]
    learners: tuple[str, ...]
    n_agents: Callable[[dict], int] = lambda kw: 1
    budget_key: str = "steps"
    kwargs_allowed: frozenset = field(default_factory=frozenset)
    run_rule: Callable | None = None  # fixed policies: evaluate the rule a config names
    features: Callable | None = None  # features(hierarchy, kwargs, joint_levels) -> FeatureMap, for mode=neural


def format_trace(events: list, indent: int = 0) -> list[str]:
    """Indent subtasks by depth; runs of one primitive are folded ("North x3")."""
    out: list[str] = []
    pad = "  " * indent
    run_name, run_depth, count = None, 0, 0

    def flush():
        if run_name is not None:
            out.append(pad + "  " * run_depth + run_name + (f" x{count}" if count > 1 else ""))

    for kind, depth, name in events:
        if kind == "act" and name == run_name and depth == run_depth:
            count += 1
            continue
        flush()
        run_name = None
        if kind == "act":
            run_name, run_depth, count = name, depth, 1
        elif kind == "enter":
            out.append(pad + "  " * depth + name)
    flush()
    return out


# --------------------------------------------------------------------------- Taxi


def _taxi_env(kwargs: dict, seed: int):
    import gymnasium as gym

    return gym.make("Taxi-v4", **kwargs)


def _taxi_driver(kwargs: dict, agent, seed: int):
    from deepmaxq.experiments.drivers import GymDriver

    return GymDriver(_taxi_env(kwargs, seed), agent)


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


def _taxi_features(hierarchy):
    from deepmaxq.envs.taxi.hierarchy import taxi_features

    return taxi_features(hierarchy)


def _taxi_trace(agent, kwargs: dict, seed: int) -> list[str]:
    from deepmaxq.envs.taxi.hierarchy import NAMES, decode

    env = _taxi_env(kwargs, seed)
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


# --------------------------------------------------------------------------- trash collection


def _trash_world(kwargs: dict, seed: int | None = None):
    from deepmaxq.envs.trash.env import TrashWorld

    return TrashWorld(n_robots=kwargs.get("n_robots", 2), seed=seed, max_steps=kwargs.get("max_steps", 1000))


def _trash_driver(kwargs: dict, agent, seed: int):
    from deepmaxq.experiments.drivers import ParallelDriver

    return ParallelDriver(_trash_world(kwargs, seed), agent)


def _trash_hierarchy(kwargs: dict):
    from deepmaxq.envs.trash.hierarchy import trash_hierarchy

    return trash_hierarchy(result_abstraction=kwargs.get("result_abstraction", True))


def _trash_features(hierarchy, kwargs: dict, joint_levels: int):
    from deepmaxq.envs.trash.features import trash_features

    return trash_features(hierarchy, _trash_world(kwargs), joint_levels=joint_levels, n_agents=kwargs.get("n_robots", 2))


def _trash_starts(kwargs: dict) -> list:
    """Evaluation start states: all 124 for one robot; a fixed sample of 100 for two."""
    world = _trash_world(kwargs)
    starts = list(world.start_states())
    if len(starts) > 100:
        pick = np.random.default_rng(20240101).choice(len(starts), size=100, replace=False)
        starts = [starts[i] for i in sorted(pick)]
    return starts


def _trash_evaluate(agent, kwargs: dict, cfg) -> dict:
    """Greedy steps until both items are in the Dump, averaged over start states.

    ``race_fraction``: episodes in which two robots navigated to the same can at once.
    """
    from deepmaxq.experiments.drivers import ParallelDriver

    driver = ParallelDriver(_trash_world(kwargs, 0), agent)
    steps, finished, races = [], 0, 0
    for start in _trash_starts(kwargs):
        driver.reset(start=start)
        raced, t = False, 0
        while True:
            _, ended = driver.step(auto_reset=False)
            t += 1
            running = [x for x in agent.subtasks(0) if x in ("Nav(T1)", "Nav(T2)")]
            raced = raced or len(running) != len(set(running))
            if ended:
                break
        finished += bool(driver.last[1])
        races += raced
        steps.append(t)
    n = len(steps)
    return {"steps_to_goal": float(np.mean(steps)), "finished": finished / n, "race_fraction": races / n, "start_states": n}


def _trash_trace(agent, kwargs: dict, seed: int) -> list[str]:
    from deepmaxq.experiments.drivers import ParallelDriver

    driver = ParallelDriver(_trash_world(kwargs, seed), agent)
    driver.reset(start="standard")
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
    lines.append(f"end: {t} steps" + ("" if driver.last[1] else " (time limit: not finished)"))
    return lines


# --------------------------------------------------------------------------- AGV scheduling


AGV_HIERARCHY_KWARGS = frozenset({"root_state"})  # env.kwargs that shape the hierarchy, not the shop


def _agv_config(kwargs: dict):
    from deepmaxq.envs.agv.config import AGVConfig

    try:
        return AGVConfig.from_dict({k: v for k, v in kwargs.items() if k not in AGV_HIERARCHY_KWARGS})
    except EnvError as e:
        raise ConfigError(f"config key 'env.kwargs': {e}") from None


def _agv_driver(kwargs: dict, agent, seed: int):
    from deepmaxq.envs.agv.sim import AGVSim
    from deepmaxq.experiments.drivers import EventDriver

    return EventDriver(AGVSim(_agv_config(kwargs), seed), agent)


def _agv_hierarchy(kwargs: dict):
    from deepmaxq.envs.agv.hierarchy import agv_hierarchy

    try:
        return agv_hierarchy(_agv_config(kwargs), root_state=kwargs.get("root_state", "paper"))
    except EnvError as e:
        raise ConfigError(f"config key 'env.kwargs.root_state': {e}") from None


def _agv_features(hierarchy, kwargs: dict, joint_levels: int):
    from deepmaxq.envs.agv.features import agv_features

    return agv_features(hierarchy, _agv_config(kwargs), joint_levels=joint_levels)


EVAL_SEED = 1_000_003  # evaluation horizons use their own arrival stream, apart from training's


def _agv_evaluate(agent, kwargs: dict, cfg) -> dict:
    """Throughput of the greedy policy on a fresh horizon, with the capacity bound (both in
    assemblies delivered per simulated second)."""
    from deepmaxq.envs.agv.bound import capacity_bound
    from deepmaxq.envs.agv.sim import AGVSim
    from deepmaxq.experiments.drivers import EventDriver

    config = _agv_config(kwargs)
    horizon = cfg.eval.horizon or 2000.0
    sim = AGVSim(config, EVAL_SEED + cfg.seed, horizon=horizon)
    driver = EventDriver(sim, agent)
    driver.reset()
    while not driver.step()[1]:
        pass
    bound = capacity_bound(config)
    tp = sim.delivered / sim.time
    return {"throughput": tp, "capacity_bound": bound, "fraction_of_bound": tp / bound, "delivered": sim.delivered}


def _agv_rule(cfg) -> dict:
    from deepmaxq.envs.agv.rules import evaluate_rule

    res = evaluate_rule(_agv_config(cfg.env.kwargs), cfg.learner.rule, cfg.budget.sim_time, EVAL_SEED + cfg.seed)
    res["fraction_of_bound"] = res["throughput"] / res["capacity_bound"]
    return res


def _agv_trace(agent, kwargs: dict, seed: int, horizon: float = 120.0) -> list[str]:
    """Each AGV's subtasks over the first ``horizon`` simulated seconds of a fresh run."""
    from deepmaxq.envs.agv.sim import AGVSim
    from deepmaxq.experiments.drivers import EventDriver

    sim = AGVSim(_agv_config(kwargs), EVAL_SEED + seed, horizon=horizon)
    driver = EventDriver(sim, agent)
    driver.reset()
    for a in agent.agents:
        a.trace = []
    while not driver.step()[1]:
        pass
    lines = []
    for k, a in enumerate(agent.agents):
        lines.append(f"Learned policy for AGV {k} (first {horizon:g} s)")
        lines += format_trace(a.trace, indent=1)
    lines.append(f"delivered {sim.delivered} assemblies in {sim.time:g} s")
    return lines


def _agv_fields() -> frozenset:
    from dataclasses import fields

    from deepmaxq.envs.agv.config import AGVConfig

    return frozenset(f.name for f in fields(AGVConfig))


DOMAINS: dict[str, Domain] = {
    "taxi": Domain(
        "taxi",
        _taxi_driver,
        _taxi_hierarchy,
        lambda kw: list(range(6)),
        _taxi_evaluate,
        _taxi_trace,
        learners=("maxq", "flat_q"),
        kwargs_allowed=frozenset({"is_rainy", "fickle_passenger"}),
        features=lambda h, kw, levels: _taxi_features(h),
    ),
    "trash": Domain(
        "trash",
        _trash_driver,
        _trash_hierarchy,
        lambda kw: list(range(6)),
        _trash_evaluate,
        _trash_trace,
        learners=("maxq", "flat_q", "coop", "selfish"),
        n_agents=lambda kw: kw.get("n_robots", 2),
        kwargs_allowed=frozenset({"n_robots", "max_steps", "result_abstraction"}),
        features=_trash_features,
    ),
    "agv": Domain(
        "agv",
        _agv_driver,
        _agv_hierarchy,
        lambda kw: list(range(8)),
        _agv_evaluate,
        _agv_trace,
        learners=("maxq", "flat_q", "coop", "selfish", "rule"),
        n_agents=lambda kw: _agv_config(kw).n_agvs,
        budget_key="sim_time",
        kwargs_allowed=_agv_fields() | AGV_HIERARCHY_KWARGS,
        run_rule=_agv_rule,
        features=_agv_features,
    ),
}


def get_domain(name: str) -> Domain:
    """The registered domain ``name`` (ConfigError listing the known ones)."""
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
    n = dom.n_agents(cfg.env.kwargs)
    if not isinstance(n, int) or n < 1:
        raise ConfigError(f"config: {dom.name} needs at least one agent (got {n!r})")
    if cfg.learner.name in ("coop", "selfish") and n < 2:
        raise ConfigError(f"config key 'learner.name': {cfg.learner.name} needs at least 2 agents (this env has {n})")
    if cfg.learner.name == "maxq" and n != 1:
        raise ConfigError(f"config key 'learner.name': maxq is single-agent; use coop or selfish for {n} agents")
    if cfg.learner.name == "coop":
        _check_joint_levels(dom, cfg)
    if cfg.learner.name == "rule":
        if dom.run_rule is None:
            raise ConfigError(f"config key 'learner.name': {dom.name} has no dispatching rules")
        from deepmaxq.envs.agv.rules import RULES

        if cfg.learner.rule not in RULES:
            raise ConfigError(f"config key 'learner.rule': {cfg.learner.rule!r} is not a rule (allowed: {', '.join(RULES)})")
    from deepmaxq.learners.neural_config import neural_config

    neural_config(cfg.neural)  # checked in tabular mode too: a typo there is not silently ignored
    if cfg.mode == "neural" and cfg.learner.name not in ("maxq", "coop", "selfish"):
        raise ConfigError(f"config key 'mode': neural mode runs the MAXQ learners (maxq, coop, selfish), not {cfg.learner.name}")
    if cfg.mode == "neural" and dom.features is None:
        raise ConfigError(f"config key 'mode': {dom.name} has no feature encoders for neural mode yet")


def _check_joint_levels(dom: Domain, cfg) -> None:
    """Agents exchange subtasks, never primitives: every joint level must have a composite
    subtask among its children (trash's second level is moves only)."""
    h = dom.hierarchy(cfg.env.kwargs)
    for d in range(cfg.learner.joint_levels):
        tasks = [n for n in h.composites if h.depth[n.id] == d]
        if not any(not h.nodes[c].primitive for n in tasks for slot in n.slots for c in h.slot_nodes(slot)):
            raise ConfigError(
                f"config key 'learner.joint_levels': {cfg.learner.joint_levels} is too many for {dom.name}: "
                f"level {d + 1} holds only primitive actions, which agents never tell each other"
            )
