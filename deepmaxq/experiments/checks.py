"""The config checks that need the domain: its kwargs, the learner it can run, the budget unit,
the joint levels, and the options a mode does not have. All raise ConfigError naming the key."""

from __future__ import annotations

from deepmaxq.domain import Domain, get_domain
from deepmaxq.errors import ConfigError
from deepmaxq.experiments.config import TABULAR_ONLY


def check_config(cfg) -> None:
    """Check a schema-valid :class:`RunConfig` against its domain."""
    dom = get_domain(cfg.env.id)
    kw = dom.parse_kwargs(cfg.env.kwargs)
    lc = cfg.learner
    n = dom.agents(kw)
    if lc.name in ("coop", "selfish") and n < 2:
        raise ConfigError(f"config key 'learner.name': {lc.name} needs at least 2 agents (this env has {n})")
    if lc.name == "maxq" and n != 1:
        raise ConfigError(f"config key 'learner.name': maxq is single-agent; use coop or selfish for {n} agents")
    allowed = dom.learners(kw)
    if lc.name not in allowed:
        raise ConfigError(f"config key 'learner.name': {lc.name!r} does not run on {dom.name} (allowed: {', '.join(allowed)})")
    if getattr(cfg.budget, dom.budget) is None:
        raise ConfigError(f"config key 'budget.{dom.budget}' is required for {dom.name}")
    if lc.name == "coop":
        _check_joint_levels(dom, kw, lc.joint_levels)
    if lc.name == "rule" and lc.rule not in dom.rules:
        raise ConfigError(f"config key 'learner.rule': {lc.rule!r} is not a rule of {dom.name} (allowed: {', '.join(dom.rules)})")
    from deepmaxq.learners.neural_config import neural_config

    ncfg = neural_config(cfg.neural)  # checked in tabular mode too: a typo there says what it is
    if cfg.mode != "neural" and cfg.neural:
        raise ConfigError(f"config key 'neural.{next(iter(cfg.neural))}': the neural section is for mode: neural "
                          f"(this config's mode is {cfg.mode})")
    if cfg.mode == "neural":
        from dataclasses import asdict

        # every setting the run used, written to its config.yaml (widths as YAML lists, as read back)
        cfg.neural = {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(ncfg).items()}
        if ncfg.features == "crossed" and dom.features:
            raise ConfigError(f"config key 'neural.features': {dom.name} gives its own feature encoders")
        if lc.name not in ("maxq", "coop", "selfish"):
            raise ConfigError(f"config key 'mode': neural mode runs the MAXQ learners (maxq, coop, selfish), not {lc.name}")
        for key, unused in TABULAR_ONLY.items():
            if getattr(lc, key, unused) != unused:
                raise ConfigError(f"config key 'learner.{key}': it is for the tabular mode only")


def _check_joint_levels(dom: Domain, kw, levels: int) -> None:
    from deepmaxq.learners.multi import joint_levels_problem

    if problem := joint_levels_problem(dom.hierarchy(kw), levels):
        raise ConfigError(f"config key 'learner.joint_levels': on {dom.name}, {problem}")


def check_env(dom: Domain, env) -> None:
    """What ``make_env`` gave is a gymnasium env or a PettingZoo one (ConfigError otherwise)."""
    import gymnasium as gym

    if not isinstance(env, gym.Env) and not hasattr(env, "possible_agents"):
        raise ConfigError(f"domain {dom.name!r}: make_env gave a {type(env).__name__}, not a gymnasium env "
                          "or a PettingZoo (Parallel or AEC) env")


def check_hierarchy(dom: Domain, hierarchy, action_space) -> None:
    """What ``hierarchy`` gave is a :class:`Hierarchy` whose primitives' actions the env's
    (Discrete) action space holds: a wrong one is named here, not by the env mid-run."""
    import gymnasium as gym

    from deepmaxq.hierarchy import Hierarchy

    if not isinstance(hierarchy, Hierarchy):
        raise ConfigError(f"domain {dom.name!r}: hierarchy gave a {type(hierarchy).__name__}, not a deepmaxq Hierarchy")
    if isinstance(action_space, gym.spaces.Discrete):
        for node in hierarchy.primitives:
            if not action_space.contains(node.action):
                raise ConfigError(f"domain {dom.name!r}: primitive {node.name!r} executes action {node.action!r}, "
                                  f"which the env's action space {action_space} does not hold")
