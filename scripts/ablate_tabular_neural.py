"""Tabular vs neural MAXQ-Q, side by side: learning curves, final performance, samples, speed.

    python scripts/ablate_tabular_neural.py                      # Taxi, 5 seeds, 20k steps each
    python scripts/ablate_tabular_neural.py --quick              # 2 seeds, 6k steps (smoke run)
    python scripts/ablate_tabular_neural.py --bench-batched      # updates/s: stacked vs per-node loop
    python scripts/ablate_tabular_neural.py --neural lr=0.003 target_every=50 --seeds 3

Taxi (gymnasium ``Taxi-v4``, gamma = 1): both modes train on the same seeded env stream with
the same exploration schedule; every ``--every`` primitive steps the greedy policy is rolled
out from each of the 300 start states on the env's own model (``env.unwrapped.P``, 200-step
cap) and the mean return is recorded. The optimum is 7.93 (value iteration on the model).

Reported per mode (mean +- std over seeds): final greedy return, primitive steps until the
return is within 0.15 of the optimum and stays there, steps to 95 % of the final level
(normalised between the first and the last evaluation), training wall time (evaluation
excluded), env steps/s, and for neural the gradient steps/s. Writes ``curves.png``,
``results.json`` and ``table.md`` under ``--out``.

Trash and AGV rows are not implemented yet (``--env`` accepts ``taxi`` only).
"""

from __future__ import annotations

import argparse
import ast
import json
import statistics
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

OPTIMUM = 7.93
WITHIN = 0.15
# Tabular MAXQ-Q: the settings of configs/taxi_maxq.yaml (alpha = 1 is exact on a deterministic model).
TABULAR = dict(alpha=1.0, gamma=1.0, init=0.0)
# Exploration for both modes: epsilon per task node; a small floor keeps trying actions the
# networks' generalisation would otherwise never revisit (a table's optimistic init does that).
EPSILON = (1.0, 0.05, 100.0)


def _parse_overrides(items: list[str]) -> dict:
    out = {}
    for item in items:
        if "=" not in item:
            raise SystemExit(f"--neural expects key=value, got {item!r}")
        k, v = item.split("=", 1)
        try:
            out[k] = ast.literal_eval(v)
        except (ValueError, SyntaxError):
            out[k] = v
    return out


def make_agent(mode: str, seed: int, neural: dict, eps: tuple):
    from deepmaxq.envs.taxi.hierarchy import taxi_hierarchy
    from deepmaxq.learners.maxq import EpsilonSchedule, MaxQQ
    from deepmaxq.learners.neural_maxq import build_neural_maxq
    from deepmaxq.values.features import taxi_features

    h = taxi_hierarchy()
    rng = np.random.default_rng(seed)
    schedule = EpsilonSchedule(*eps)
    if mode == "tabular":
        return MaxQQ(h, epsilon=schedule, rng=rng, **TABULAR)
    return build_neural_maxq(h, encoder=taxi_features(h), neural=neural, alpha=TABULAR["alpha"],
                             gamma=TABULAR["gamma"], epsilon=schedule, rng=rng, seed=seed)


def greedy_return(agent, P, starts, cap: int = 200) -> float:
    """Mean greedy return over ``starts``, rolled out on the model ``P`` (deterministic)."""
    was = agent.training
    agent.training = False
    total = 0.0
    for s in starts:
        agent.reset()
        for t in range(cap):
            a = agent.act(s)
            _, s1, r, done = P[s][a][0]
            total += r
            agent.observe(r, s1, done, truncated=(t == cap - 1 and not done))
            s = s1
            if done:
                break
    agent.training = was
    agent.reset()
    return total / len(starts)


def run_one(job: dict) -> dict:
    """Train one (mode, seed) for ``steps`` primitive steps, evaluating every ``every``."""
    import gymnasium as gym
    import torch

    from deepmaxq.envs.taxi.hierarchy import start_states

    torch.set_num_threads(1)
    mode, seed, steps, every = job["mode"], job["seed"], job["steps"], job["every"]
    agent = make_agent(mode, seed, job["neural"], tuple(job["eps"]))
    env = gym.make("Taxi-v4")
    P, starts = env.unwrapped.P, start_states()
    curve = [(0, greedy_return(agent, P, starts))]
    train_wall = 0.0
    obs, _ = env.reset(seed=seed)
    agent.reset()
    t0 = time.perf_counter()
    for step in range(1, steps + 1):
        a = agent.act(obs)
        obs1, r, term, trunc, _ = env.step(a)
        agent.observe(r, obs1, term, trunc)
        obs = obs1
        if term or trunc:
            obs, _ = env.reset()
            agent.reset()
        if step % every == 0:
            train_wall += time.perf_counter() - t0
            curve.append((step, greedy_return(agent, P, starts)))
            t0 = time.perf_counter()
            if job.get("verbose"):
                print(f"  {mode} seed {seed} step {step}: {curve[-1][1]:.3f}", file=sys.stderr, flush=True)
    out = {"mode": mode, "seed": seed, "curve": curve, "train_wall_s": train_wall, "steps": steps}
    if mode == "neural":
        m = agent.metrics()
        out["updates_per_s"] = m["charts/updates_per_s"]
        out["grad_steps"] = m["charts/grad_steps"]
        out["num_parameters"] = agent.num_values()
    else:
        out["num_values"] = agent.num_values()
    return out


def summarise(run: dict) -> dict:
    curve = run["curve"]
    steps = [s for s, _ in curve]
    rets = [r for _, r in curve]
    final = rets[-1]
    within = None  # first evaluation from which the return stays within WITHIN of the optimum
    for i in range(len(rets)):
        if all(r >= OPTIMUM - WITHIN for r in rets[i:]):
            within = steps[i]
            break
    r0 = rets[0]
    to95 = None
    if final > r0:
        for s, r in curve:
            if (r - r0) / (final - r0) >= 0.95:
                to95 = s
                break
    return {
        "final": final,
        "steps_within": within,
        "steps_to_95": to95,
        "train_wall_s": run["train_wall_s"],
        "env_steps_per_s": run["steps"] / run["train_wall_s"] if run["train_wall_s"] else None,
        "updates_per_s": run.get("updates_per_s"),
    }


def _ms(xs) -> str:
    xs = [x for x in xs if x is not None]
    if not xs:
        return "n/a"
    if len(xs) == 1:
        return f"{xs[0]:.4g}"
    return f"{statistics.mean(xs):.4g} +- {statistics.stdev(xs):.2g}"


def table(results: list[dict], n_seeds: int) -> str:
    rows = ["| mode | final greedy return | steps to within 0.15 of 7.93 (seeds that got there) | steps to 95 % of final | train wall s | env steps/s | grad steps/s |",
            "|---|---|---|---|---|---|---|"]
    for mode in ("tabular", "neural"):
        rs = [summarise(r) for r in results if r["mode"] == mode]
        if not rs:
            continue
        got = [r["steps_within"] for r in rs if r["steps_within"] is not None]
        rows.append(
            f"| {mode} | {_ms([r['final'] for r in rs])} | {_ms(got)} ({len(got)}/{len(rs)}) | "
            f"{_ms([r['steps_to_95'] for r in rs])} | {_ms([r['train_wall_s'] for r in rs])} | "
            f"{_ms([r['env_steps_per_s'] for r in rs])} | {_ms([r['updates_per_s'] for r in rs])} |"
        )
    return "\n".join(rows)


def plot(results: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    for mode, color in (("tabular", "tab:gray"), ("neural", "tab:blue")):
        rs = [r for r in results if r["mode"] == mode]
        if not rs:
            continue
        steps = [s for s, _ in rs[0]["curve"]]
        Y = np.array([[max(v, -50.0) for _, v in r["curve"]] for r in rs])  # clip the -2000 start for scale
        ax.plot(steps, Y.mean(0), color=color, label=f"{mode} ({len(rs)} seeds)")
        ax.fill_between(steps, Y.min(0), Y.max(0), color=color, alpha=0.2)
    ax.axhline(OPTIMUM, color="k", ls="--", lw=0.8, label="optimum 7.93")
    ax.set_xlabel("primitive steps")
    ax.set_ylabel("greedy mean return, 300 starts (clipped at -50)")
    ax.set_title("Taxi-v4: tabular vs neural MAXQ-Q")
    ax.legend(loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def bench_batched(steps: int, neural: dict, eps: tuple) -> None:
    """Gradient steps/s, stacked networks (one pass for all nodes) vs a per-node loop, in one
    process, same seed, same env stream, interleaved in two rounds to even out machine load."""
    import gymnasium as gym
    import torch

    torch.set_num_threads(1)
    res: dict[bool, list] = {True: [], False: []}
    for _round in range(2):
        for batched in (True, False):
            agent = make_agent("neural", 0, {**neural, "batched": batched}, eps)
            env = gym.make("Taxi-v4")
            obs, _ = env.reset(seed=0)
            agent.reset()
            t0, c0 = time.perf_counter(), time.process_time()
            for _ in range(steps):
                a = agent.act(obs)
                obs, r, term, trunc, _ = env.step(a)
                agent.observe(r, obs, term, trunc)
                if term or trunc:
                    obs, _ = env.reset()
                    agent.reset()
            wall, cpu = time.perf_counter() - t0, time.process_time() - c0
            m = agent.metrics()
            res[batched].append((m["charts/updates_per_s"], steps / wall, steps / cpu))
    print(f"{'':14s} {'grad steps/s':>14s} {'env steps/s (wall)':>20s} {'env steps/s (cpu)':>18s}")
    for batched, name in ((True, "stacked"), (False, "per-node loop")):
        ups = max(r[0] for r in res[batched])
        print(f"{name:14s} {ups:14.0f} {max(r[1] for r in res[batched]):20.0f} {max(r[2] for r in res[batched]):18.0f}")
    ratio = max(r[0] for r in res[True]) / max(r[0] for r in res[False])
    print(f"stacked / loop gradient steps per second: {ratio:.2f}x (best of 2 rounds each, {steps} steps)")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--env", default="taxi", choices=["taxi"])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--steps", type=int, default=20_000)
    ap.add_argument("--every", type=int, default=1000)
    ap.add_argument("--modes", default="tabular,neural")
    ap.add_argument("--neural", nargs="*", default=[], help="NeuralConfig overrides, key=value")
    ap.add_argument("--eps", type=float, nargs=3, default=EPSILON, metavar=("START", "END", "DECAY"))
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--out", default="runs/ablate_taxi")
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--bench-batched", action="store_true")
    ap.add_argument("--verbose", action="store_true")
    args = ap.parse_args(argv)
    neural = _parse_overrides(args.neural)
    if args.bench_batched:
        bench_batched(1500 if args.quick else 4000, neural, tuple(args.eps))
        return 0
    if args.quick:
        args.seeds, args.steps, args.every = 2, 6000, 2000
    jobs = [
        {"mode": m, "seed": s, "steps": args.steps, "every": args.every, "neural": neural, "eps": list(args.eps),
         "verbose": args.verbose}
        for s in range(args.seeds)
        for m in args.modes.split(",")
    ]
    t0 = time.perf_counter()
    if args.workers > 1:
        with ProcessPoolExecutor(args.workers) as ex:
            results = list(ex.map(run_one, jobs))
    else:
        results = [run_one(j) for j in jobs]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    md = table(results, args.seeds)
    (out / "results.json").write_text(json.dumps({"args": vars(args), "runs": results}, indent=1))
    (out / "table.md").write_text(md + "\n")
    plot(results, out / "curves.png")
    print(md)
    print(f"\n{len(jobs)} runs in {time.perf_counter() - t0:.0f} s; wrote {out}/curves.png, table.md, results.json")
    return 0


if __name__ == "__main__":
    sys.exit(main())
