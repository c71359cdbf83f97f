"""Cooperative multi-agent MAXQ driving the AGV task through its PettingZoo AEC face, from a
plain ``agent_iter()`` loop: no deepmaxq CLI, configs or experiments layer.

Each AGV is one MAXQ-Q learner over the paper's Fig. 5 hierarchy; at the children of Root its
completion function is over joint subtasks (it knows which DMi / DAi / Wait the other AGVs last
started, nothing else of them). An AGV's turn comes when its own action ends (asynchronous
decisions); it first learns from that action (reward and ``exp(-beta tau)`` from ``info``),
then chooses the next one.

    python examples/pettingzoo_coop.py [--quick] [--seed N]
"""

import argparse
import time

import numpy as np

from deepmaxq import EpsilonSchedule, maxq_team
from deepmaxq.envs.agv import AGVAECEnv, AGVConfig, agv_hierarchy, capacity_bound, evaluate_rule


def play(env, team, seed: int) -> float:
    """One episode of ``env`` (to its horizon) with ``team``; returns the throughput
    (assemblies delivered per simulated second). The team learns while ``team.training``."""
    env.reset(seed=seed)
    team.reset()
    acted = set()
    for name in env.agent_iter():
        obs, reward, terminated, truncated, info = env.last()
        if terminated or truncated:  # the horizon: every AGV leaves the episode
            env.step(None)
            continue
        j = env.possible_agents.index(name)
        learner, s = team.agents[j], tuple(obs.tolist())  # the hierarchy reads (and hashes) a tuple
        if j in acted:  # its previous action just ended: learn from it
            learner.observe(reward, s, False, discount=info["discount"], events=info["events"])
        env.step(learner.act(s))
        acted.add(j)
    return env.sim.throughput()


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="a short run (the CI smoke test)")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args()
    config = AGVConfig.fast(n_agvs=4)
    train_s, eval_s = (2_000.0, 1_000.0) if args.quick else (15_000.0, 5_000.0)

    team = maxq_team(
        agv_hierarchy(config),
        config.n_agvs,
        kind="coop",
        joint_levels=1,
        alpha=0.5,
        leaf_alpha="mean",  # V(a, s) as the sample mean: the team reward is noise a move does not cause
        epsilon=EpsilonSchedule(1.0, 0.05, 300),
        rng=np.random.default_rng(args.seed),
    )
    t0 = time.perf_counter()
    online = play(AGVAECEnv(config, horizon=train_s), team, seed=args.seed)
    wall = time.perf_counter() - t0
    team.training = False
    greedy = play(AGVAECEnv(config, horizon=eval_s), team, seed=10_000 + args.seed)
    nsf = evaluate_rule(config, "nsf", eval_s, 10_000 + args.seed)["throughput"]
    print(f"trained {train_s:g} simulated s in {wall:.1f} s wall; throughput while learning: {online:.4f}")
    print(f"coop MAXQ (greedy): {greedy:.4f}")
    print(f"NSF rule: {nsf:.4f}")
    print(f"capacity bound: {capacity_bound(config):.4f}")


if __name__ == "__main__":
    main()
