"""AGV scheduling as a deepmaxq domain, through its PettingZoo AEC face (asynchronous decisions).

``env.kwargs`` are the :class:`~deepmaxq.envs.agv.config.AGVConfig` fields plus ``root_state``
(``paper`` or ``full``: what Root's Q nodes key by) and ``claims`` (``none``, ``assemblies`` or
``all``: what a coop fleet's Root choices claim; both in ``agv_hierarchy``). The budget counts
simulated seconds. Evaluation: the greedy fleet's throughput over ``eval.horizon`` simulated
seconds (default 2,000) of a fresh shop, with the capacity bound: the mean over
``eval.episodes`` runs (default 1), run k on its own arrival stream (:func:`eval_streams`).
Fixed rules (FCFS, HQF, NSF) run as ``learner: {name: rule, rule: ...}``, on the same streams.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from deepmaxq.domain import EVAL_SEED, CircleWatch, Domain, format_trace
from deepmaxq.envs.agv.bound import capacity_bound
from deepmaxq.envs.agv.config import AGVConfig, FieldError
from deepmaxq.envs.agv.faces import AGVAECEnv
from deepmaxq.envs.agv.hierarchy import CLAIMS, ROOT_STATES, agv_hierarchy
from deepmaxq.envs.agv.rules import RULES, evaluate_rule
from deepmaxq.errors import ConfigError
from deepmaxq.experiments.drivers import AECDriver



@dataclass(frozen=True)
class AGVKwargs:
    """Validated ``env.kwargs``: the shop, what Root's Q nodes see and what its choices claim."""

    config: AGVConfig
    root_state: str = "paper"
    claims: str = "none"


def parse_kwargs(raw: dict) -> AGVKwargs:
    """``env.kwargs`` -> :class:`AGVKwargs` (ConfigError / EnvError naming the bad key)."""
    raw = dict(raw)
    allowed = [f.name for f in fields(AGVConfig)] + ["root_state", "claims"]
    if unknown := sorted(set(raw) - set(allowed), key=str):
        raise ConfigError(f"config key 'env.kwargs.{unknown[0]}': unknown for agv (allowed: {', '.join(allowed)})")
    root_state = raw.pop("root_state", "paper")
    if root_state not in ROOT_STATES:
        raise ConfigError(f"config key 'env.kwargs.root_state': must be one of {list(ROOT_STATES)} (got {root_state!r})")
    claims = raw.pop("claims", "none")
    if claims not in CLAIMS:
        raise ConfigError(f"config key 'env.kwargs.claims': must be one of {list(CLAIMS)} (got {claims!r})")
    try:
        config = AGVConfig.from_dict(raw)
    except FieldError as e:
        raise ConfigError(f"config key 'env.kwargs.{e.field}': {e.detail}") from None
    return AGVKwargs(config, root_state, claims)


def make_env(kw: AGVKwargs, horizon: float | None = None, seed: int | None = None) -> AGVAECEnv:
    """The AEC face over a shop that runs for ever (training) or for ``horizon`` seconds."""
    return AGVAECEnv(kw.config, horizon=horizon, seed=seed)


def _greedy_run(agent, kw: AGVKwargs, horizon: float, seed: int) -> tuple[AGVAECEnv, CircleWatch]:
    env = make_env(kw, horizon, seed)
    driver = AECDriver(env, agent, clock="sim_time")
    driver.reset()  # the shop's first run draws from the stream the env was seeded with
    watch = CircleWatch()
    while not watch.step(driver)[1]:
        pass
    return env, watch


#: Seed distance between a run's evaluation streams: apart from every training seed's stream 0.
STREAM_STRIDE = 1_000_033


def eval_streams(cfg) -> list[int]:
    """The arrival-stream seeds a run is scored on: ``eval.seed + seed + k * STREAM_STRIDE`` for
    k < ``eval.episodes`` (default 1). Stream 0 is the one every AGV figure before multi-stream
    evaluation used; a learner and a rule scored with one config share them, run for run."""
    return [cfg.eval.seed + cfg.seed + k * STREAM_STRIDE for k in range(cfg.eval.episodes or 1)]


def _mean_runs(runs: list[dict], bound: float, streams: list[int]) -> dict:
    """Each run's numbers averaged (``delivered_by_type`` per type; ``circling``, ``stuck_agvs``
    summed; one run: as it is), with how many runs it averaged, on which arrival streams
    (``seeds``: a list, so that no table takes a stream's seed for a metric) and, for several,
    the throughput's spread and its worst run."""
    summed = ("circling", "stuck_agvs")
    if len(runs) == 1:
        out = {k: v for k, v in runs[0].items() if k != "seed"}
    else:
        tp = np.array([r["throughput"] for r in runs])
        out = {k: float(np.mean([r[k] for r in runs])) for k, v in runs[0].items()
               if k not in (*summed, "seed") and isinstance(v, (int, float))}
        out.update({k: int(sum(r[k] for r in runs)) for k in summed if k in runs[0]})
        if "delivered_by_type" in runs[0]:
            out["delivered_by_type"] = np.mean([r["delivered_by_type"] for r in runs], axis=0).tolist()
        out.update({"throughput_std": float(tp.std()), "throughput_min": float(tp.min())})
    out.update({"capacity_bound": bound, "fraction_of_bound": out["throughput"] / bound, "eval_episodes": len(runs),
                "seeds": streams})
    return out


def evaluate(agent, kw: AGVKwargs, cfg) -> dict:
    """Throughput of the greedy policy over fresh horizons (assemblies delivered per simulated
    second; the mean over :func:`eval_streams`), with the capacity bound; ``circling``: subtask
    executions that came back to a situation they had been in, ``stuck_agvs``: AGVs in one at
    the horizon (:class:`~deepmaxq.domain.CircleWatch`: a Nav running round the loop for ever),
    both summed over the runs."""
    runs, streams = [], eval_streams(cfg)
    for seed in streams:
        env, watch = _greedy_run(agent, kw, cfg.eval.horizon or 2000.0, seed)
        sim = env.sim
        runs.append({"throughput": sim.delivered / sim.time, "delivered": sim.delivered,
                     "delivered_by_type": list(sim.delivered_by_type), "arrived": sim.arrived, "lost": sim.lost,
                     "circling": watch.circling, "stuck_agvs": watch.stuck_agents})  # the shop's counts as a rule's
    return _mean_runs(runs, capacity_bound(kw.config), streams)


def trace(agent, kw: AGVKwargs, seed: int, horizon: float = 120.0) -> list[str]:
    """Each AGV's subtasks over the first ``horizon`` simulated seconds of a fresh run."""
    for a in agent.agents:
        a.trace = []
    env, watch = _greedy_run(agent, kw, horizon, EVAL_SEED + seed)
    sim, lines = env.sim, []
    for k, a in enumerate(agent.agents):
        lines.append(f"Learned policy for AGV {k} (first {horizon:g} s)")
        lines += format_trace(a.trace, indent=1)
    circles = f" ({watch.stuck_agents} AGVs going round in circles)" if watch.stuck_agents else ""
    lines.append(f"delivered {sim.delivered} assemblies in {sim.time:g} s{circles}")
    return lines


def _rule(name: str):
    def run(kw: AGVKwargs, cfg) -> dict:
        streams = eval_streams(cfg)
        span = cfg.eval.horizon or cfg.budget.sim_time  # the learners' evaluation span where one is given
        runs = [evaluate_rule(kw.config, name, span, seed) for seed in streams]
        res = _mean_runs(runs, runs[0]["capacity_bound"], streams)
        res.update({"rule": name, "regime": kw.config.regime})  # not numbers: averaging dropped them
        return res

    return run


def domain() -> Domain:
    """The AGV scheduling domain (entry point ``agv``)."""
    return Domain(
        name="agv",
        make_env=make_env,
        hierarchy=lambda kw: agv_hierarchy(kw.config, root_state=kw.root_state, claims=kw.claims),
        n_agents=lambda kw: kw.config.n_agvs,
        kwargs=parse_kwargs,
        budget="sim_time",
        evaluate=evaluate,
        trace=trace,
        rules={name: _rule(name) for name in RULES},
        train_metrics=lambda env: {"online_throughput": env.online_throughput()},
    )
