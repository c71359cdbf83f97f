"""Domains: everything environment-specific, behind one public contract.

A :class:`Domain` says how to build a domain's env, its MAXQ hierarchy and its kwargs, how
many agents act in it and (optionally) how to evaluate, trace and featurise it. The
experiments layer (``deepmaxq train | eval | trace | sweep | compare``, TensorBoard,
checkpoints, ``--resume``) knows domains only through it; the built-in ones
(``deepmaxq.envs.<d>.domain``) use nothing a user's package cannot.

Registration, three ways (a *factory* is a :class:`Domain` or a zero-argument callable
returning one):

* ``deepmaxq.register_domain("name", factory)`` -- in this process (a sweep with
  ``--workers`` > 1 starts fresh processes: use one of the two below there);
* an entry point ``name = "package.module:factory"`` in the group ``deepmaxq.domains`` of an
  installed package (how the built-in domains register);
* ``env.id: "package.module:factory"`` in a config: imported by path, no registration.

Envs: a ``gymnasium.Env`` (one agent), a PettingZoo ``ParallelEnv`` (agents act together)
or ``AECEnv`` (agents take turns: the asynchronous, event-driven case). For exact resume the
env's state must be readable: ``env.unwrapped.get_state()`` / ``set_state(state)`` (plain
python), or ``Domain(env_state=(get, set))`` for an env one cannot change.
"""

from __future__ import annotations

import importlib
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Literal, Mapping, NamedTuple

import numpy as np

from deepmaxq.errors import ConfigError

#: First seed of the fixed evaluation episodes (episode i resets with ``EVAL_SEED + i``): apart
#: from any training seed, the same for every run, so runs are compared on the same episodes.
EVAL_SEED = 1_000_003
#: Episodes of the default evaluation when ``eval.episodes`` is None.
DEFAULT_EPISODES = 100

ENTRY_POINT_GROUP = "deepmaxq.domains"


@dataclass(frozen=True, kw_only=True)
class Domain:
    """A domain, built by keyword. Every callable receives the validated kwargs ``kw``.

    name: shown in run names and messages.
    make_env: ``make_env(kw) -> env`` (gymnasium, PettingZoo Parallel or AEC), unseeded: the
        run seeds it through ``reset(seed=...)``.
    hierarchy: ``hierarchy(kw) -> Hierarchy``; None: only flat learners run here.
    n_agents: how many learners act (an int or ``n_agents(kw)``).
    kwargs: the schema of ``env.kwargs``: a pydantic model class, or a callable
        ``kwargs(raw: dict) -> object`` that raises ``ValueError`` on bad input; None: the
        domain takes no kwargs (``kw`` is an empty dict).
    budget: what ``budget`` counts: ``"steps"`` (decisions) or ``"sim_time"`` (simulated
        seconds, read from ``info["time"]`` of the agent deciding next).
    evaluate: ``evaluate(agent, kw, cfg) -> dict`` (the summary's ``eval``); default
        :func:`evaluate_episodes`: mean return and steps over ``cfg.eval.episodes`` fixed,
        independently seeded episodes.
    trace: ``trace(agent, kw, seed) -> list[str]``, the greedy policy as text; default
        :func:`trace_episode`.
    features: ``features(hierarchy, kw, joint_levels) -> FeatureMap`` for ``mode: neural``;
        default: derived from the hierarchy and the Discrete / MultiDiscrete observation space.
    rules: fixed policies by name, ``rules[name](kw, cfg) -> dict`` (``learner: {name: rule}``).
    env_state: ``(get(env) -> state, set(env, state))`` for checkpoints, where the env itself
        has no ``get_state`` / ``set_state``.
    action_mask: hand ``info["action_mask"]`` to the learners' ``act`` (flat Q honours it;
        MAXQ reads ``Primitive.available`` instead).
    train_metrics: ``train_metrics(env) -> dict``: scalars read off the training env at each
        evaluation (logged beside the evaluation, e.g. throughput while learning).
    """

    name: str
    make_env: Callable[[Any], Any]
    hierarchy: Callable[[Any], Any] | None = None
    n_agents: int | Callable[[Any], int] = 1
    kwargs: Any = None
    budget: Literal["steps", "sim_time"] = "steps"
    evaluate: Callable[..., dict] | None = None
    trace: Callable[..., list] | None = None
    features: Callable[..., Any] | None = None
    rules: Mapping[str, Callable[..., dict]] = field(default_factory=dict)
    env_state: tuple[Callable, Callable] | None = None
    action_mask: bool = True
    train_metrics: Callable[[Any], dict] | None = None

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name:
            raise ConfigError("Domain: name must be a non-empty string")
        for key in ("make_env", "hierarchy", "evaluate", "trace", "features"):
            f = getattr(self, key)
            if f is not None and not callable(f):
                raise ConfigError(f"Domain {self.name!r}: {key} must be callable")
        if self.budget not in ("steps", "sim_time"):
            raise ConfigError(f"Domain {self.name!r}: budget must be 'steps' or 'sim_time', got {self.budget!r}")
        if self.env_state is not None and not (len(self.env_state) == 2 and all(map(callable, self.env_state))):
            raise ConfigError(f"Domain {self.name!r}: env_state must be a pair of callables (get, set)")

    # ------------------------------------------------------------------ kwargs
    def parse_kwargs(self, raw: Mapping[str, Any] | None) -> Any:
        """``env.kwargs`` validated by the domain's schema (ConfigError naming the key)."""
        raw = dict(raw or {})
        schema = self.kwargs
        if schema is None:
            if raw:
                raise ConfigError(f"config key 'env.kwargs.{sorted(raw)[0]}': {self.name} takes no kwargs")
            return {}
        from pydantic import BaseModel, ValidationError

        if isinstance(schema, type) and issubclass(schema, BaseModel):
            try:
                return schema.model_validate(raw)
            except ValidationError as e:
                err = e.errors()[0]
                where = ".".join(str(p) for p in err["loc"])
                if err["type"] == "extra_forbidden":
                    allowed = ", ".join(schema.model_fields) or "none"
                    raise ConfigError(f"config key 'env.kwargs.{where}': unknown for {self.name} (allowed: {allowed})") from None
                got = f" (got {err['input']!r})" if "input" in err and not isinstance(err["input"], dict) else ""
                raise ConfigError(f"config key 'env.kwargs.{where}': {err['msg']}{got}") from None
        try:
            return schema(raw)
        except ConfigError:
            raise
        except (ValueError, TypeError) as e:
            raise ConfigError(f"config key 'env.kwargs': {e}") from None

    def greedy_evaluation(self, agent, kw: Any, cfg) -> dict:
        """The summary's ``eval`` dict: the domain's ``evaluate``, or :func:`evaluate_episodes`;
        the agent runs polled throughout where ``cfg.eval.polled`` says so (every domain)."""
        was, agent.polled = getattr(agent, "polled", False), cfg.eval.polled
        try:
            return self.evaluate(agent, kw, cfg) if self.evaluate else evaluate_episodes(self, agent, kw, cfg)
        finally:
            agent.polled = was

    def greedy_trace(self, agent, kw: Any, seed: int) -> list[str]:
        """The trace lines: the domain's ``trace``, or :func:`trace_episode`."""
        return self.trace(agent, kw, seed) if self.trace else trace_episode(self, agent, kw, seed)

    def agents(self, kw: Any) -> int:
        """How many learners act in the domain with these kwargs."""
        n = self.n_agents(kw) if callable(self.n_agents) else self.n_agents
        if not isinstance(n, int) or isinstance(n, bool) or n < 1:
            raise ConfigError(f"config: {self.name} needs at least one agent (got {n!r})")
        return n

    def learners(self, kw: Any) -> tuple[str, ...]:
        """The learner names that run here: hierarchical ones where there is a hierarchy
        (``maxq`` for one agent, ``coop`` / ``selfish`` for several), ``flat_q``, ``rule``."""
        out = []
        if self.hierarchy is not None:
            out += ["maxq"] if self.agents(kw) == 1 else ["coop", "selfish"]
        out.append("flat_q")
        if self.rules:
            out.append("rule")
        return tuple(out)


# --------------------------------------------------------------------------- registry

_REGISTRY: dict[str, Any] = {}
_RESOLVED: dict[str, Domain] = {}


def register_domain(name: str, factory: Any, *, replace: bool = False) -> None:
    """Make ``env.id: name`` mean ``factory`` (a :class:`Domain` or a callable returning
    one) in this process; ConfigError if ``name`` is taken (registered here, or an installed
    entry point such as ``taxi``) and not ``replace``."""
    if not isinstance(name, str) or not name or ":" in name:
        raise ConfigError(f"register_domain: name must be a non-empty string without ':' (got {name!r})")
    if not replace and (name in _REGISTRY or name in _entry_points()):
        where = "registered already" if name in _REGISTRY else "an installed domain's name"
        raise ConfigError(f"register_domain: {name!r} is {where} (pass replace=True)")
    if not (isinstance(factory, Domain) or callable(factory)):
        raise ConfigError(f"register_domain: {name!r}: factory must be a Domain or a callable returning one")
    _REGISTRY[name] = factory
    _RESOLVED.pop(name, None)


def _entry_points() -> dict:
    from importlib.metadata import entry_points

    return {ep.name: ep for ep in entry_points(group=ENTRY_POINT_GROUP)}


def in_process_only(env_id: str) -> bool:
    """Whether ``env_id`` is known only through :func:`register_domain` in this process."""
    return env_id in _REGISTRY and ":" not in env_id and env_id not in _entry_points()


def known_domains() -> list[str]:
    """Names ``env.id`` can take without a ``module:factory`` path."""
    return sorted(set(_REGISTRY) | set(_entry_points()))


def get_domain(env_id: str) -> Domain:
    """The :class:`Domain` an ``env.id`` names (ConfigError saying what is known)."""
    hit = _RESOLVED.get(env_id)
    if hit is not None:
        return hit
    if env_id in _REGISTRY:
        factory = _REGISTRY[env_id]
    elif ":" in env_id:
        factory = _import(env_id)
    else:
        eps = _entry_points()
        if env_id not in eps:
            raise ConfigError(
                f"config key 'env.id': unknown environment {env_id!r} (known: {', '.join(known_domains()) or 'none'}; "
                "or give 'package.module:factory'; a register_domain() name is known only in the process that registered it)"
            )
        try:
            factory = eps[env_id].load()
        except Exception as e:  # a broken plug-in: say which and why, in one line
            raise ConfigError(f"config key 'env.id': entry point {env_id!r} failed to load: {type(e).__name__}: {e}") from None
    domain = factory if isinstance(factory, Domain) else factory()
    if not isinstance(domain, Domain):
        raise ConfigError(f"config key 'env.id': {env_id!r} gave {type(domain).__name__}, not a deepmaxq.Domain")
    _RESOLVED[env_id] = domain
    return domain


def _import(path: str) -> Any:
    """``module:attr``; a module not found on sys.path is looked for in the working directory too
    (as ``python -m`` would: the ``deepmaxq`` console script does not put it on sys.path)."""
    module, _, attr = path.partition(":")
    try:
        obj = importlib.import_module(module)
    except ModuleNotFoundError as e:
        here = os.getcwd()
        if e.name != module.split(".")[0] or here in sys.path or not _importable_from(here, e.name):
            raise ConfigError(f"config key 'env.id': cannot import {module!r} ({e}; is the directory that holds it "
                              "on PYTHONPATH, or its package installed?)") from None
        sys.path.append(here)  # last: it never shadows an installed module
        return _import(path)
    except ImportError as e:
        raise ConfigError(f"config key 'env.id': cannot import {module!r} ({e})") from None
    for part in attr.split("."):
        if not hasattr(obj, part):
            raise ConfigError(f"config key 'env.id': {module!r} has no {attr!r}")
        obj = getattr(obj, part)
    return obj


def _importable_from(directory: str, name: str) -> bool:
    """Whether ``directory`` holds a module or package ``name``."""
    d = Path(directory)
    return (d / f"{name}.py").is_file() or (d / name / "__init__.py").is_file()


# --------------------------------------------------------------------------- evaluation and traces


def evaluate_episodes(domain: Domain, agent, kw: Any, cfg) -> dict:
    """The default greedy evaluation: ``cfg.eval.episodes`` episodes (None: 100), episode i reset with seed
    ``cfg.eval.seed + i`` (independent, reproducible noise per episode), each run to its end or
    ``cfg.eval.horizon`` budget units (default 1,000). ``mean_return`` is the undiscounted
    return (the mean over agents of their rewards, for several agents); ``finished`` the share
    of episodes that terminated (not cut by a time limit or the horizon); ``stuck`` the share
    cut after going round in circles (:class:`Episode`)."""
    from deepmaxq.experiments.drivers import make_driver

    env = domain.make_env(kw)
    driver = make_driver(env, agent, domain)
    horizon = cfg.eval.horizon or 1000.0
    episodes = []
    for i in range(cfg.eval.episodes or DEFAULT_EPISODES):
        driver.reset(seed=cfg.eval.seed + i)
        episodes.append(run_episode(driver, horizon))
    _close(env)
    r = np.asarray([e.ret for e in episodes])
    return {
        "mean_return": float(r.mean()),
        "std_return": float(r.std()),
        "mean_steps": float(np.mean([e.decisions for e in episodes])),
        "finished": float(np.mean([e.finished for e in episodes])),
        "stuck": float(np.mean([e.stuck for e in episodes])),
        "eval_episodes": len(r),
    }


class Episode(NamedTuple):
    """One greedy episode: its return (the mean over agents), decisions, budget units spent,
    whether it terminated, and whether it was *stuck*: cut by a time limit or the horizon
    after coming back to a situation it had been in (the same observations and task stacks)."""

    ret: float
    decisions: int
    units: float
    finished: bool
    stuck: bool


def run_episode(driver, horizon: float) -> Episode:
    """Drive one episode (already reset) to its end or ``horizon`` budget units."""
    ret, n, t, ended, seen, revisited = 0.0, 0, 0.0, False, set(), False
    while not ended and t < horizon:
        if not revisited:
            here = driver.situation()
            revisited = here in seen
            seen.add(here)
        units, ended = driver.step(auto_reset=False)
        ret += driver.last_reward
        t += units
        n += 1
    finished = bool(ended and driver.last_terminated)
    return Episode(ret, n, t, finished, revisited and not finished)


class CircleWatch:
    """Subtask executions of a greedy run that come back to a situation they had been in:
    the deciding agent's observation again, with the same tasks on its stack, inside one
    execution of a subtask below the root. For continuing tasks, where the root runs for ever
    and its revisits are normal, this is what ``Episode.stuck`` is for episodes: a greedy
    policy that has made no progress since that situation will run round it until the world
    around it changes. Drive a team's run on an AEC driver through :meth:`step`. An execution
    is known by its stack, so two executions of one task in a row under the same parents
    count as one."""

    def __init__(self):
        self.circling = 0  # executions that came back to a situation (each counted once)
        self._now: dict = {}  # agent -> [execution, situations seen in it (until counted), counted]

    def step(self, driver) -> tuple[float, bool]:
        """``driver.step(auto_reset=False)``, watched; a situation counts once a decision was
        taken in it (not the one in which the horizon cut the run)."""
        name, obs = driver.turn()  # not the team's decision state: O(n) per step, and only the decider's is needed
        learner = driver.agent.agents[driver.index[name]]
        units, ended = driver.step(auto_reset=False)
        if not ended:  # the stack after the step: the tasks ended at obs popped, the choice made in it pushed
            self._see(name, obs, learner.decision_state())
        return units, ended

    def _see(self, name, obs, stack: tuple) -> None:
        if len(stack) < 2:  # the root alone runs a primitive: no execution below it
            self._now.pop(name, None)
            return
        execution = stack[:-1]  # the tasks above the innermost, each with its child: the innermost's child left out
        now = self._now.get(name)
        if now is None or now[0] != execution:
            self._now[name] = [execution, {obs}, False]
        elif not now[2]:
            if obs in now[1]:
                self.circling += 1
                now[2], now[1] = True, None
            else:
                now[1].add(obs)

    @property
    def stuck_agents(self) -> int:
        """Agents whose current execution has come back to a situation it had been in."""
        return sum(now[2] for now in self._now.values())


def format_trace(events: list, indent: int = 0) -> list[str]:
    """A learner's ``trace`` (("enter" | "act" | "exit", depth, name) tuples) as indented
    lines, subtasks by depth; runs of one primitive are folded ("North x3")."""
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


def trace_episode(domain: Domain, agent, kw: Any, seed: int, horizon: float = 1000.0) -> list[str]:
    """The default trace: what each agent sees after ``reset(seed=seed)``, then the greedy
    episode, each agent's subtasks and primitives indented by depth (the paper's Fig. 6)."""
    from deepmaxq.experiments.drivers import make_driver

    env = domain.make_env(kw)
    driver = make_driver(env, agent, domain)
    members = getattr(agent, "agents", [agent])
    driver.reset(seed=seed)
    start = _start_line(driver, env, len(members))
    for a in members:
        a.trace = []
    ep = run_episode(driver, horizon)
    _close(env)
    lines = [start]
    for k, a in enumerate(members):
        if len(members) > 1:
            lines.append(f"Learned policy for agent {k}")
        lines += format_trace(a.trace, indent=1 if len(members) > 1 else 0)
    ending = "" if ep.finished else " (not finished: time limit or horizon" + (", going round in circles)" if ep.stuck else ")")
    lines.append(f"end: return {ep.ret:g} after {ep.units:g} {domain.budget}{ending}")
    return lines


def _start_line(driver, env, n: int) -> str:
    """What each agent observes at the start (an AEC env is asked agent by agent)."""
    from deepmaxq.learners.base import hashable

    obs = driver.obs if hasattr(driver, "obs") else [env.observe(a) for a in env.possible_agents]
    if n == 1 and not isinstance(obs, list):
        return f"start: {hashable(obs)}"
    return "start: " + "; ".join(f"agent {k} sees {hashable(o)}" for k, o in enumerate(obs))


def _close(env) -> None:
    close = getattr(env, "close", None)
    if close is not None:
        close()
