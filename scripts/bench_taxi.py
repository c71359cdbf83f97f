"""Taxi-v4: MAXQ-Q against flat Q-learning, side by side in one run.

    python scripts/bench_taxi.py                          # 10 seeds, the issue's settings
    python scripts/bench_taxi.py --seeds 3 --repeats 3    # quicker

Three tables (Markdown):

1. **Primitive steps until the greedy policy is optimal from every start state**: each
   learner trains on a seeded gymnasium ``Taxi-v4`` (env seed = learner seed = the run's
   seed); every ``--every`` primitive steps the greedy policy (hierarchical execution for
   MAXQ-Q) is rolled out on the env's own model ``P`` from each of the 300 start states
   (200-step cap) and its return compared with flat value iteration's V*(s). The first
   check at which all 300 are optimal is the result (so it has a resolution of
   ``--every``): "first optimal". Because a greedy policy can still change after that
   (flat Q's does: an optimistic, never-tried action takes over a state for a while), the
   second result is the first check from which every check for ``--hold`` more steps is
   optimal too: "stays optimal". Median, min and max over the seeds.
   The check reads the learners' tables without touching their episode state (MAXQ-Q: a
   second MaxQQ sharing the tables; flat Q: the greedy row lookup), and stops at the first
   non-optimal start state, so it is cheap while the policy is not optimal yet.
2. **Values stored** by each learner when it became optimal for the --hold window (MAXQ-Q: C entries of
   every Q node plus V of the primitives; flat Q: 6 per state seen).
3. **Cost per primitive step**: ``--timing-steps`` steps of training from scratch
   (env.step + act + observe), against a bare ``env.step`` loop with pre-drawn random
   actions on the same kind of env, each repeated ``--repeats`` times, interleaved, in this
   one process; medians of the process CPU time (``time.process_time``, so that other load
   on the machine does not leak into the ratios). "learner / env.step" is (loop - bare) / bare: what the learner
   adds per step in units of one bare ``env.step``.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout

from deepmaxq.envs.taxi.hierarchy import N_ACTIONS, N_STATES, start_states, taxi_hierarchy  # noqa: E402
from deepmaxq.exact.solver import value_iteration  # noqa: E402
from deepmaxq.learners.flat_q import FlatQ  # noqa: E402
from deepmaxq.learners.maxq import EpsilonSchedule, MaxQQ  # noqa: E402

ENV_ID = "Taxi-v4"
CAP = 200


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--seeds", type=int, default=10, help="number of seeds (0 .. seeds-1)")
    p.add_argument("--budget", type=int, default=300_000, help="most primitive steps per learner and seed")
    p.add_argument("--every", type=int, default=500, help="greedy check every this many primitive steps")
    p.add_argument("--hold", type=int, default=10_000, help="steps trained after the first optimal check before re-checking (0: stop)")
    p.add_argument("--gamma", type=float, default=1.0, help="discount of both learners and of V*")
    p.add_argument("--maxq-alpha", type=float, default=1.0)
    p.add_argument("--maxq-init", type=float, default=0.0)
    p.add_argument("--maxq-planning", type=int, default=0, help="MAXQ-Q's replayed updates per step from its model of the moves")
    p.add_argument("--maxq-eps", type=float, nargs=3, default=[1.0, 0.0, 100.0], metavar=("START", "END", "DECAY"),
                   help="per-node EpsilonSchedule(start, end, decay_steps)")
    p.add_argument("--flat-alpha", type=float, default=1.0)
    p.add_argument("--flat-init", type=float, default=20.0)
    p.add_argument("--flat-eps", type=float, nargs=3, default=[1.0, 0.0, 2000.0], metavar=("START", "END", "DECAY"),
                   help="EpsilonSchedule(start, end, decay_steps)")
    p.add_argument("--timing-steps", type=int, default=30_000, help="primitive steps per timing run")
    p.add_argument("--repeats", type=int, default=5, help="timing runs per loop (medians reported)")
    args = p.parse_args(argv)
    if args.maxq_planning < 0:
        p.error("--maxq-planning must be >= 0")
    for name in ("seeds", "budget", "every", "timing_steps", "repeats"):
        if getattr(args, name) <= 0:
            p.error(f"--{name.replace('_', '-')} must be positive")
    return args


# ============================================================================ learners


def make_maxq(args, seed: int) -> MaxQQ:
    return MaxQQ(
        taxi_hierarchy(),
        alpha=args.maxq_alpha,
        gamma=args.gamma,
        init=args.maxq_init,
        planning=args.maxq_planning,
        epsilon=EpsilonSchedule(*args.maxq_eps),
        rng=np.random.default_rng(seed),
    )


def make_flat(args, seed: int) -> FlatQ:
    return FlatQ(
        list(range(N_ACTIONS)),
        alpha=args.flat_alpha,
        gamma=args.gamma,
        init=args.flat_init,
        epsilon=EpsilonSchedule(*args.flat_eps),
        rng=np.random.default_rng(seed),
    )


# ============================================================================ greedy check


class GreedyCheck:
    """Is the greedy policy optimal from every start state? Rolled out on the model ``P``."""

    def __init__(self, P, v_star, starts):
        self.P, self.v_star, self.starts = P, v_star, starts
        self.first = 0  # start with the state that failed last time: most checks fail fast

    def _ok(self, policy_return, s) -> bool:
        return abs(policy_return(s) - self.v_star[s]) < 1e-6

    def __call__(self, policy_return) -> bool:
        n = len(self.starts)
        for i in range(n):
            k = (self.first + i) % n
            if not self._ok(policy_return, self.starts[k]):
                self.first = k
                return False
        return True


def maxq_return(agent: MaxQQ, P):
    """Return of the hierarchical greedy policy from s; a second MaxQQ shares the tables."""
    ev = MaxQQ(agent.h, values=agent.values, gamma=agent.gamma)
    ev.training = False

    def ret(s: int) -> float:
        ev.reset()
        G = 0.0
        for t in range(CAP):
            a = ev.act(s)
            _, s1, r, done = P[s][a][0]
            G += r
            ev.observe(r, s1, done, truncated=t == CAP - 1)
            if done:
                return G
            s = s1
        return -np.inf

    return ret


def flat_return(agent: FlatQ, P):
    """Return of flat Q's greedy policy from s (FlatQ.act's rule: first maximal action)."""
    Q, init = agent.Q, [agent.init] * N_ACTIONS
    acts = range(N_ACTIONS)

    def ret(s: int) -> float:
        G = 0.0
        for _ in range(CAP):
            row = Q.get(s) or init
            a = max(acts, key=row.__getitem__)
            _, s1, r, done = P[s][agent.actions[a]][0]
            G += r
            if done:
                return G
            s = s1
        return -np.inf

    return ret



def learn_step(env, agent, obs):
    """One primitive step of training; returns the next observation (a new episode's after an end)."""
    obs1, r, term, trunc, _ = env.step(agent.act(obs))
    agent.observe(r, obs1, term, trunc)
    if term or trunc:
        agent.reset()
        return env.reset()[0]
    return obs1

def steps_to_optimal(agent, policy_return, check: GreedyCheck, args, seed: int) -> dict:
    """Train on a seeded env; ``first``: the first check that is optimal from all starts;
    ``stable``: the first check from which every check for ``--hold`` more steps is too."""
    env = gym.make(ENV_ID)
    obs, _ = env.reset(seed=seed)
    agent.reset()
    out = {"first": None, "first_values": None, "stable": None, "stable_values": None}
    candidate = None
    for step in range(1, args.budget + 1):
        obs = learn_step(env, agent, obs)
        if step % args.every:
            continue
        if check(policy_return):
            if out["first"] is None:
                out["first"], out["first_values"] = step, agent.num_values()
            if candidate is None:
                candidate = (step, agent.num_values())
            if step - candidate[0] >= args.hold:
                out["stable"], out["stable_values"] = candidate
                break
        else:
            candidate = None
    return out


# ============================================================================ timing


def time_bare(steps: int, seed: int) -> float:
    env = gym.make(ENV_ID)
    env.reset(seed=seed)
    actions = np.random.default_rng(seed).integers(0, N_ACTIONS, steps).tolist()
    t0 = time.process_time()
    for a in actions:
        _, _, term, trunc, _ = env.step(a)
        if term or trunc:
            env.reset()
    return (time.process_time() - t0) / steps


def time_learner(agent, steps: int, seed: int) -> float:
    env = gym.make(ENV_ID)
    obs, _ = env.reset(seed=seed)
    agent.reset()
    t0 = time.process_time()
    for _ in range(steps):
        obs = learn_step(env, agent, obs)
    return (time.process_time() - t0) / steps


# ============================================================================ report


def fmt_steps(xs: list, budget: int) -> tuple[str, str, str, str]:
    """median, min, max (a seed that never got there counts as beyond the budget), reached."""
    vals = sorted(np.inf if x is None else x for x in xs)

    def show(v: float) -> str:
        return f"> {budget:,}" if np.isinf(v) else f"{v:,.0f}"

    reached = sum(x is not None for x in xs)
    return show(float(np.median(vals))), show(vals[0]), show(vals[-1]), f"{reached}/{len(xs)}"


def main(argv=None) -> int:
    args = parse_args(argv)
    P = gym.make(ENV_ID).unwrapped.P
    v_star = value_iteration(P, N_STATES, N_ACTIONS, args.gamma)
    starts = start_states()
    seeds = list(range(args.seeds))
    print(f"# Taxi-v4: MAXQ-Q vs flat Q\n\n`{' '.join(['python', 'scripts/bench_taxi.py'] + (argv if argv is not None else sys.argv[1:]))}`\n")
    print(
        f"seeds {seeds[0]}..{seeds[-1]}, greedy check every {args.every:,} steps, budget {args.budget:,}, gamma {args.gamma}; "
        f"MAXQ-Q alpha {args.maxq_alpha}, init {args.maxq_init}, planning {args.maxq_planning}, EpsilonSchedule{tuple(args.maxq_eps)} per node; "
        f"flat Q alpha {args.flat_alpha}, init {args.flat_init}, EpsilonSchedule{tuple(args.flat_eps)}. "
        f"Optimal mean return (V*, 300 start states): {np.mean(v_star[starts]):.2f}\n",
        flush=True,
    )

    results = {"MAXQ-Q": [], "flat Q": []}
    for seed in seeds:
        m = make_maxq(args, seed)
        results["MAXQ-Q"].append(steps_to_optimal(m, maxq_return(m, P), GreedyCheck(P, v_star, starts), args, seed))
        f = make_flat(args, seed)
        results["flat Q"].append(steps_to_optimal(f, flat_return(f, P), GreedyCheck(P, v_star, starts), args, seed))
        mr, fr = results["MAXQ-Q"][-1], results["flat Q"][-1]
        print(f"<!-- seed {seed}: MAXQ-Q {mr['first']} / {mr['stable']}, flat Q {fr['first']} / {fr['stable']} -->", flush=True)

    print("\n## Primitive steps until the greedy policy is optimal from all 300 start states\n")
    print(f"| learner | first optimal: median | min | max | optimal and still at every check {args.hold:,} steps on: median | min | max | reached | values stored |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    for name, rs in results.items():
        f_med, f_lo, f_hi, _ = fmt_steps([r["first"] for r in rs], args.budget)
        s_med, s_lo, s_hi, reached = fmt_steps([r["stable"] for r in rs], args.budget)
        vals = [r["stable_values"] for r in rs if r["stable_values"] is not None]
        vals_s = f"{statistics.median(vals):,.0f} ({min(vals):,}-{max(vals):,})" if vals else "-"
        print(f"| {name} | {f_med} | {f_lo} | {f_hi} | {s_med} | {s_lo} | {s_hi} | {reached} | {vals_s} |")
    for key, label in (("first", "first optimal"), ("stable", f"stays optimal for {args.hold:,} steps")):
        ms = [r[key] for r in results["MAXQ-Q"]]
        fs = [r[key] for r in results["flat Q"]]
        if all(x is not None for x in ms + fs):
            print(f"\nflat Q / MAXQ-Q, {label}: median {statistics.median(fs) / statistics.median(ms):.1f}x; "
                  f"per seed {', '.join(f'{f / m:.1f}' for m, f in zip(ms, fs))}")
    print("\n(values stored: median (min-max) at the point from which it stays optimal; Dietterich: MAXQ-Q 632, flat Q 3,000 = 500 x 6)")

    # ---------------------------------------------------------------- timing
    per = {"bare env.step": [], "MAXQ-Q": [], "flat Q": []}
    loops = list(per)
    for rep in range(args.repeats):
        order = loops[rep % 3:] + loops[: rep % 3]  # interleaved, rotated
        for name in order:
            if name == "bare env.step":
                per[name].append(time_bare(args.timing_steps, rep))
            elif name == "MAXQ-Q":
                per[name].append(time_learner(make_maxq(args, rep), args.timing_steps, rep))
            else:
                per[name].append(time_learner(make_flat(args, rep), args.timing_steps, rep))
    med = {k: statistics.median(v) for k, v in per.items()}
    bare = med["bare env.step"]
    print(f"\n## Cost per primitive step (training from scratch, {args.timing_steps:,} steps, median of {args.repeats})\n")
    print("| loop | us / step | steps / s | loop / bare env.step | learner / env.step |")
    print("|---|---:|---:|---:|---:|")
    for name in loops:
        t = med[name]
        extra = "-" if name == "bare env.step" else f"{(t - bare) / bare:.2f}x"
        print(f"| {name} | {t * 1e6:.1f} | {1 / t:,.0f} | {t / bare:.2f}x | {extra} |")
    print(f"\n(`{ENV_ID}` via gymnasium.make, wrappers included; 'learner / env.step' = (loop - bare) / bare)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
