"""Tabular vs neural MAXQ-Q, side by side: learning curves, final performance, samples, speed.

    python scripts/ablate_tabular_neural.py                      # Taxi, 5 seeds, 20k steps each
    python scripts/ablate_tabular_neural.py --env trash          # trash, 2 coop robots (budget below)
    python scripts/ablate_tabular_neural.py --env agv            # AGV, 4 coop AGVs, fast travel
    python scripts/ablate_tabular_neural.py --quick              # 2 seeds, short budgets (smoke run)
    python scripts/ablate_tabular_neural.py --bench-batched      # updates/s: stacked vs per-node loop
    python scripts/ablate_tabular_neural.py --nav-reach runs/<trash run>  # greedy Nav(t) paths of a trash run
    python scripts/ablate_tabular_neural.py --neural lr=0.003 target_every=50 --seeds 3
    python scripts/ablate_tabular_neural.py --from-results runs/ablate_trash/results.json  # re-render

Taxi (gymnasium ``Taxi-v4``, gamma = 1): both modes train on the same seeded env stream with
the same exploration schedule; every ``--every`` primitive steps the greedy policy is rolled
out from each of the 300 start states on the env's own model (``env.unwrapped.P``, 200-step
cap) and the mean return is recorded. The optimum is 7.93 (value iteration on the model).

Trash and AGV run the CLI's own training loop (``deepmaxq.experiments.run.train``) on
``configs/{trash,agv}_coop.yaml`` (tabular) and ``configs/{trash,agv}_coop_neural.yaml``
(neural), both with the same ``--steps`` budget (primitive steps for trash, simulated
seconds for AGV) and ``--every``; the curve is the run's own greedy evaluation
(``metrics.jsonl``): trash, greedy steps until both items are in the Dump over 100 fixed
starts (lower is better); AGV, greedy throughput on a fresh 5,000 s horizon. Default
budgets: trash 200k steps (where tabular coop has levelled off, 50.5 steps to goal over 5
seeds; it is still at 96 at its config's 100k); AGV 3,000 of the tabular config's 30,000 s,
so that the ablation fits a small machine. Both modes always get the same budget.

Reported per mode (mean +- std over seeds): final performance, budget units until the curve
first reaches 95 % of its final level (normalised between the first and the last
evaluation), training wall time, env steps/s, and for neural the gradient steps/s
(all members together for a team). Writes ``curves.png``, ``results.json`` and
``table.md`` under ``--out``; ``--img PATH`` also writes the curves there (``docs/img/``).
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


ROOT = Path(__file__).resolve().parent.parent
# The multi-agent rows: (tabular config, neural config, budget unit, metric, higher is better,
# default budget, default evaluation interval, y label).
TEAM_ENVS = {
    "trash": dict(configs=("trash_coop.yaml", "trash_coop_neural.yaml"), unit="steps", metric="steps_to_goal",
                  higher=False, budget=200_000, every=10_000, quick=(3_000, 1_500),
                  ylabel="greedy steps to goal, 100 starts (lower is better)",
                  title="Trash, 2 coop robots: tabular vs neural MAXQ-Q", xlabel="primitive steps"),
    "agv": dict(configs=("agv_coop.yaml", "agv_coop_neural.yaml"), unit="sim_time", metric="throughput",
                higher=True, budget=3_000, every=1_000, quick=(300, 150),
                ylabel="greedy throughput, assemblies/s (5,000 s horizon)",
                title="AGV, 4 coop AGVs, fast travel: tabular vs neural MAXQ-Q", xlabel="simulated seconds"),
}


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
    from deepmaxq.envs.taxi.hierarchy import taxi_features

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


def run_team(job: dict) -> dict:
    """One (mode, seed) of a multi-agent row through the CLI's training loop; the curve is
    the run's own greedy evaluations (``metrics.jsonl``)."""
    import tempfile

    from deepmaxq.experiments.config import load_config
    from deepmaxq.experiments.run import train

    spec = TEAM_ENVS[job["env"]]
    config = spec["configs"][job["mode"] == "neural"]
    overrides = [f"seed={job['seed']}", f"budget.{spec['unit']}={job['steps']}", f"eval.every={job['every']}",
                 "logger.tensorboard=false"]
    if job["mode"] == "neural":
        overrides += [f"neural.{k}={v!r}" if isinstance(v, str) else f"neural.{k}={v}" for k, v in job["neural"].items()]
    cfg = load_config(ROOT / "configs" / config, overrides)
    with tempfile.TemporaryDirectory() as tmp:
        summary = train(cfg, Path(tmp) / "run", progress=False)
        rows = [json.loads(line) for line in (Path(tmp) / "run" / "metrics.jsonl").read_text().splitlines()]
    sign = 1.0 if spec["higher"] else -1.0
    out = {
        "mode": job["mode"], "seed": job["seed"], "env": job["env"], "steps": job["steps"],
        "curve": [(round(r[spec["unit"]]), r[spec["metric"]]) for r in rows],
        "sign": sign,
        "train_wall_s": summary["wall_s"],
        "env_steps_per_s": summary["train_steps_per_s"],
        "primitive_steps": summary["primitive_steps"],
        "values_stored": summary["values_stored"],
    }
    if job["mode"] == "neural":
        out["updates_per_s"] = rows[-1]["charts/updates_per_s"]
    if job.get("verbose"):
        print(f"  {job['env']} {job['mode']} seed {job['seed']}: {out['curve'][-1][1]:.4g} "
              f"({summary['wall_s']:.0f} s)", file=sys.stderr, flush=True)
    return out


def summarise(run: dict) -> dict:
    curve = run["curve"]
    sign = run.get("sign", 1.0)  # +1: higher is better
    steps = [s for s, _ in curve]
    rets = [r for _, r in curve]
    final = rets[-1]
    within = None  # Taxi: first evaluation from which the return stays within WITHIN of the optimum
    if "env" not in run:
        for i in range(len(rets)):
            if all(r >= OPTIMUM - WITHIN for r in rets[i:]):
                within = steps[i]
                break
    r0 = rets[0]
    to95 = None
    if sign * (final - r0) > 0:
        for s, r in curve:
            if (r - r0) / (final - r0) >= 0.95:
                to95 = s
                break
    return {
        "final": final,
        "steps_within": within,
        "steps_to_95": to95,
        "train_wall_s": run["train_wall_s"],
        "env_steps_per_s": run.get("env_steps_per_s") or (run["steps"] / run["train_wall_s"] if run["train_wall_s"] else None),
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
    team = results[0].get("env")
    if team:
        spec = TEAM_ENVS[team]
        rows = [f"| mode | final {spec['metric']} | {spec['unit']} to 95 % of final | wall s (eval incl.) | env steps/s | grad steps/s |",
                "|---|---|---|---|---|---|"]
    else:
        rows = ["| mode | final greedy return | steps to within 0.15 of 7.93 (seeds that got there) | steps to 95 % of final | train wall s | env steps/s | grad steps/s |",
                "|---|---|---|---|---|---|---|"]
    finals = {}
    for mode in ("tabular", "neural"):
        rs = [summarise(r) for r in results if r["mode"] == mode]
        if not rs:
            continue
        finals[mode] = statistics.mean(r["final"] for r in rs)
        head = f"| {mode} | {_ms([r['final'] for r in rs])} | "
        if not team:
            got = [r["steps_within"] for r in rs if r["steps_within"] is not None]
            head += f"{_ms(got)} ({len(got)}/{len(rs)}) | "
        reached = [r["steps_to_95"] for r in rs]
        rows.append(
            head + f"{_ms(reached)} ({sum(x is not None for x in reached)}/{len(rs)}) | "
            f"{_ms([r['train_wall_s'] for r in rs])} | {_ms([r['env_steps_per_s'] for r in rs])} | "
            f"{_ms([r['updates_per_s'] for r in rs])} |"
        )
    if len(finals) == 2 and finals["tabular"]:
        ratio = finals["neural"] / finals["tabular"]
        higher = TEAM_ENVS[team]["higher"] if team else True
        ok = ratio >= 0.95 if higher else ratio <= 1.05
        target = "neural >= 0.95 x tabular (higher is better)" if higher else "neural <= 1.05 x tabular (lower is better)"
        rows.append(f"\nneural / tabular final (means): {ratio:.3f}; target {target}: {'met' if ok else 'MISSED'}")
    return "\n".join(rows)


def plot(results: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    team = results[0].get("env")
    fig, ax = plt.subplots(figsize=(7, 4))
    for mode, color in (("tabular", "tab:gray"), ("neural", "tab:blue")):
        rs = [r for r in results if r["mode"] == mode]
        if not rs:
            continue
        steps = [s for s, _ in rs[0]["curve"]]
        clip = (lambda v: v) if team else (lambda v: max(v, -50.0))  # Taxi: clip the -2000 start for scale
        Y = np.array([[clip(v) for _, v in r["curve"]] for r in rs])
        ax.plot(steps, Y.mean(0), color=color, label=f"{mode} (mean of {len(rs)} seeds; band: min-max)")
        ax.fill_between(steps, Y.min(0), Y.max(0), color=color, alpha=0.2)
    if team:
        spec = TEAM_ENVS[team]
        ax.set_xlabel(spec["xlabel"])
        ax.set_ylabel(spec["ylabel"])
        ax.set_title(spec["title"])
        ax.legend(loc="best")
    else:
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


def nav_reach(team, world) -> list[str]:
    """Per robot of a trash ``team`` and per Nav target t: from how many cells (of all but
    t's) of ``world``'s map the greedy Nav(t) path -- argmax_move [V(move) + C(Nav(t), cell,
    move)], first on ties, no learning -- reaches t within ``n_cells`` steps, and the mean
    ratio of those paths' lengths to the shortest. Reads the values: both modes."""
    from collections import deque

    cells = range(world.n_cells)
    moves = ("North", "South", "East", "West")
    lines = []
    for k, member in enumerate(team.agents):
        h, v = member.h, member.values
        out = []
        for t, target in world.targets.items():
            dist, todo = {target: 0}, deque([target])  # shortest paths to t (BFS on reversed moves)
            while todo:
                c = todo.popleft()
                for n in cells:
                    if n not in dist and any(world.next_cell(n, a) == c for a in range(4)):
                        dist[n] = dist[c] + 1
                        todo.append(n)
            nav = h.by_name[f"Nav({t})"].id
            q = [[v.leaf(h.by_name[m].id, ()) + v.completion(nav, i, (c,)) for i, m in enumerate(moves)] for c in cells]
            ratios = []
            for c in cells:
                x, n = c, 0
                while x != target and n < world.n_cells:
                    x, n = world.next_cell(x, int(np.argmax(q[x]))), n + 1
                if c != target and x == target:
                    ratios.append(n / dist[c])
            mean = f"{statistics.mean(ratios):.2f}" if ratios else "n/a"
            out.append(f"Nav({t}) {len(ratios)}/{world.n_cells - 1} (length / shortest {mean})")
        lines.append(f"robot {k}: " + ", ".join(out))
    return lines


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--env", default="taxi", choices=["taxi", *TEAM_ENVS])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--seed-start", type=int, default=0, help="seeds seed-start .. seed-start + seeds - 1")
    ap.add_argument("--steps", type=int, default=None, help="budget (Taxi 20,000 steps; trash / AGV: TEAM_ENVS)")
    ap.add_argument("--every", type=int, default=None, help="evaluation interval (Taxi 1,000; trash / AGV: TEAM_ENVS)")
    ap.add_argument("--modes", default="tabular,neural")
    ap.add_argument("--neural", nargs="*", default=[], help="NeuralConfig overrides, key=value")
    ap.add_argument("--eps", type=float, nargs=3, default=EPSILON, metavar=("START", "END", "DECAY"))
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--out", default=None, help="default runs/ablate_<env>")
    ap.add_argument("--img", default=None, help="also write the curves PNG here (e.g. docs/img/ablation_trash.png)")
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--bench-batched", action="store_true")
    ap.add_argument("--nav-reach", default=None, metavar="RUN_DIR",
                    help="only print, for a trash run directory, how many cells' greedy Nav(t) paths reach t")
    ap.add_argument("--verbose", action="store_true")
    ap.add_argument("--from-results", nargs="+", default=None, metavar="RESULTS_JSON",
                    help="only write the table and curves of earlier (or interrupted) ablations, merged, "
                         "into the first one's directory")
    args = ap.parse_args(argv)
    if args.from_results:
        results = [r for path in args.from_results for r in json.loads(Path(path).read_text())["runs"]]
        md = table(results, len({r["seed"] for r in results}))
        out = Path(args.from_results[0]).parent
        (out / "table.md").write_text(md + "\n")
        plot(results, out / "curves.png")
        if args.img:
            plot(results, Path(args.img))
        print(md)
        return 0
    neural = _parse_overrides(args.neural)
    if args.nav_reach:
        from deepmaxq.envs.trash.env import TrashWorld
        from deepmaxq.experiments.run import load

        team = load(args.nav_reach)  # the newest checkpoint
        print("\n".join(nav_reach(team, TrashWorld(n_robots=team.config.env.kwargs.get("n_robots", 2)))))
        return 0
    if args.bench_batched:
        bench_batched(1500 if args.quick else 4000, neural, tuple(args.eps))
        return 0
    team = args.env != "taxi"
    if team:
        spec = TEAM_ENVS[args.env]
        steps, every = spec["quick"] if args.quick else (spec["budget"], spec["every"])
    else:
        steps, every = (6000, 2000) if args.quick else (20_000, 1000)
    if args.quick:
        args.seeds = 2
    args.steps, args.every = args.steps or steps, args.every or every
    jobs = [
        {"mode": m, "seed": s, "steps": args.steps, "every": args.every, "neural": neural, "eps": list(args.eps),
         "verbose": args.verbose, **({"env": args.env} if team else {})}
        for s in range(args.seed_start, args.seed_start + args.seeds)
        for m in args.modes.split(",")
    ]
    work = run_team if team else run_one
    t0 = time.perf_counter()
    if args.workers > 1:
        with ProcessPoolExecutor(args.workers) as ex:
            results = list(ex.map(work, jobs))
    out = Path(args.out or f"runs/ablate_{args.env}")
    out.mkdir(parents=True, exist_ok=True)
    if args.workers <= 1:
        results = []
        for j in jobs:  # results so far survive an interrupted ablation
            results.append(work(j))
            (out / "results.json").write_text(json.dumps({"args": vars(args), "runs": results}, indent=1))
    md = table(results, args.seeds)
    (out / "results.json").write_text(json.dumps({"args": vars(args), "runs": results}, indent=1))
    (out / "table.md").write_text(md + "\n")
    plot(results, out / "curves.png")
    if args.img:
        plot(results, Path(args.img))
    print(md)
    print(f"\n{len(jobs)} runs in {time.perf_counter() - t0:.0f} s; wrote {out}/curves.png, table.md, results.json")
    return 0


if __name__ == "__main__":
    sys.exit(main())
