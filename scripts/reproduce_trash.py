"""Reproduce the paper's Fig. 7 (and the Fig. 6 trace) on the two-robot trash-collection task.

Trains four learners over ``--seeds`` seeds through :func:`deepmaxq.experiments.run.train`
(the same code path as ``deepmaxq train``):

* ``coop``    two robots, cooperative multi-agent MAXQ (joint completion at Root), configs/trash_coop.yaml
* ``selfish`` two robots, the same hierarchy with no knowledge of each other,     configs/trash_selfish.yaml
* ``single``  one robot doing the whole task with the same hierarchy,              configs/trash_single.yaml
* ``flat``    two robots, independent flat Q-learners (no hierarchy),              configs/trash_flat.yaml

then

1. plots the learning curves -- greedy steps to goal (both items in the Dump, averaged over
   the evaluation start states, 1000 = the time limit, i.e. not finished) against primitive
   training steps, mean line and min/max band over seeds -- and, in a second panel, how often
   the two robots navigate to the same can at once (``race_fraction``);
2. prints a Markdown table of the final numbers (mean +- std over seeds);
3. prints ``deepmaxq trace`` of one coop run (the Fig. 6 analogue) and checks, from the
   pick events of the same greedy episode and over all evaluation start states, whether the
   two robots handle different cans.

Usage::

    python scripts/reproduce_trash.py                      # 5 seeds x 200k steps: ~6 min on 2 idle cores
    python scripts/reproduce_trash.py --quick              # CI-sized smoke run
    python scripts/reproduce_trash.py --seeds 3 --budget 100000 --every 5000 --runs-dir runs/fig7
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent

LEARNERS = ("coop", "selfish", "single", "flat")
LABELS = {
    "coop": "2 robots, cooperative MAXQ",
    "selfish": "2 robots, selfish MAXQ",
    "single": "1 robot, MAXQ",
    "flat": "2 robots, flat Q",
}
COLORS = {"coop": "tab:blue", "selfish": "tab:orange", "single": "tab:green", "flat": "tab:gray"}


# --------------------------------------------------------------------------- one run


def run_one(job: tuple) -> dict:
    """Train one (learner, seed) and return its learning curve and summary (in a worker)."""
    learner, seed, budget, every, max_steps, run_dir = job
    from deepmaxq.experiments.config import load_config
    from deepmaxq.experiments.run import train

    overrides = [f"seed={seed}", f"budget.steps={budget}", f"eval.every={every}", "logger.tensorboard=false"]
    if max_steps is not None:
        overrides.append(f"env.kwargs.max_steps={max_steps}")
    cfg = load_config(ROOT / "configs" / f"trash_{learner}.yaml", overrides)
    train(cfg, Path(run_dir), progress=False)
    return read_run(learner, seed, run_dir)


def read_run(learner: str, seed: int, run_dir) -> dict:
    """A finished run directory's learning curve (metrics.jsonl) and summary.json."""
    rows = [json.loads(line) for line in (Path(run_dir) / "metrics.jsonl").read_text().splitlines()]
    summary = json.loads((Path(run_dir) / "summary.json").read_text())
    return {
        "learner": learner,
        "seed": seed,
        "run_dir": str(run_dir),
        "steps": [r["steps"] for r in rows],
        "steps_to_goal": [r["steps_to_goal"] for r in rows],
        "finished": [r["finished"] for r in rows],
        "race_fraction": [r["race_fraction"] for r in rows],
        "summary": summary,
    }


# --------------------------------------------------------------------------- analysis


def exact_single_robot_steps() -> float:
    """Mean steps to goal of the recursively optimal single-robot policy (exact DP) over the
    evaluation start states: the floor the ``single`` curve should reach."""
    from deepmaxq.envs.trash import TrashWorld, trash_hierarchy, transition_model
    from deepmaxq.envs.trash.domain import TrashKwargs, start_states
    from deepmaxq.exact.solver import solve

    world = TrashWorld(n_robots=1)
    sol = solve(trash_hierarchy(world).read_through(world.decode_state), transition_model(world), world.n_states)
    starts = start_states(TrashKwargs(n_robots=1))
    return float(np.mean([-sol.value("Root", s) for s in starts]))


def picks_per_robot(agent, start) -> list[set[str]]:
    """The cans each robot picks from in one greedy episode of a loaded run from ``start``
    (read from the env's events)."""
    from deepmaxq.envs.trash import TrashWorld

    world = TrashWorld(n_robots=len(agent.agents), max_steps=agent.config.env.kwargs.get("max_steps", 1000))
    obs, _ = world.reset(start=start)
    agent.reset()
    picked: list[set[str]] = [set() for _ in agent.agents]
    while True:
        obs, r, term, trunc, info = world.step(agent.act(obs))
        agent.observe(r, obs, term, trunc, events=info["events"])
        for k, ev in enumerate(info["events"]):
            picked[k] |= {e.split(":")[1] for e in ev if e.startswith("pick:")}
        if term or trunc:
            return picked


def split_fraction(run_dir: str) -> float:
    """Fraction of the evaluation start states in which each robot picks exactly one, different, can."""
    from deepmaxq.envs.trash.domain import TrashKwargs, start_states
    from deepmaxq.experiments.run import load

    agent = load(run_dir)
    starts = start_states(TrashKwargs(**agent.config.env.kwargs))
    ok = 0
    for start in starts:
        a, b = picks_per_robot(agent, start)
        ok += len(a) == 1 and len(b) == 1 and a != b
    return ok / len(starts)


def mean_std(xs) -> str:
    xs = list(xs)
    m = statistics.fmean(xs)
    s = statistics.stdev(xs) if len(xs) > 1 else 0.0
    return f"{m:.1f} ± {s:.1f}"


def first_leveled(steps, curve, tol: float = 0.05):
    """First evaluation from which the curve stays within ``tol`` of its final value."""
    final = curve[-1]
    for i in range(len(curve)):
        if all(abs(c - final) <= tol * final for c in curve[i:]):
            return steps[i]
    return steps[-1]


def at_step(run: dict, key: str, step: float) -> float:
    """The value of ``key`` at the last evaluation at or before ``step``."""
    i = max(k for k, x in enumerate(run["steps"]) if x <= step) if run["steps"][0] <= step else 0
    return run[key][i]


def table(results: dict, splits: dict, budget: int, max_steps: int) -> str:
    half = budget // 2
    head = (
        f"| learner | robots | steps to goal @ {half:,} | steps to goal @ {budget:,} (final) | finished (final) "
        f"| race @ {half:,} | race (final) | robots split the cans (final) | levelled off at (steps) | values stored | wall s |"
    )
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for name in LEARNERS:
        runs = results.get(name)
        if not runs:
            continue
        two = name != "single"
        multi = name in ("coop", "selfish")
        mid = [at_step(r, "steps_to_goal", half) for r in runs]
        final = [r["steps_to_goal"][-1] for r in runs]
        fin = [r["finished"][-1] for r in runs]
        pct = lambda xs: mean_std(x * 100 for x in xs) + " %"  # noqa: E731
        race_mid = pct(at_step(r, "race_fraction", half) for r in runs) if multi else "n/a"
        race_end = pct(r["race_fraction"][-1] for r in runs) if multi else "n/a"
        split = pct(splits[name]) if name in splits else "n/a"
        if all(f == 0 for f in fin):
            lev = "never finished"
        else:
            lev = f"{statistics.fmean(first_leveled(r['steps'], r['steps_to_goal']) for r in runs):,.0f}"
        vals = statistics.fmean(r["summary"]["values_stored"] for r in runs)
        wall = statistics.fmean(r["summary"]["wall_s"] for r in runs)
        lines.append(
            f"| {name} | {2 if two else 1} | {mean_std(mid)} | {mean_std(final)} | {statistics.fmean(fin) * 100:.0f} % "
            f"| {race_mid} | {race_end} | {split} | {lev} | {vals:,.0f} | {wall:.1f} |"
        )
    return "\n".join(lines)


def plot(results: dict, out: Path, exact_single: float | None, max_steps: int) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(12, 4.5), gridspec_kw={"width_ratios": [3, 2]})
    for name in LEARNERS:
        runs = results.get(name)
        if not runs:
            continue
        x = np.asarray(runs[0]["steps"])
        y = np.asarray([r["steps_to_goal"] for r in runs])
        ax.plot(x, y.mean(0), color=COLORS[name], label=f"{LABELS[name]} ({len(runs)} seeds)")
        ax.fill_between(x, y.min(0), y.max(0), color=COLORS[name], alpha=0.2, linewidth=0)
        if name in ("coop", "selfish"):
            z = np.asarray([r["race_fraction"] for r in runs]) * 100
            ax2.plot(x, z.mean(0), color=COLORS[name], label=LABELS[name])
            ax2.fill_between(x, z.min(0), z.max(0), color=COLORS[name], alpha=0.2, linewidth=0)
    if exact_single is not None:
        ax.axhline(exact_single, color=COLORS["single"], ls="--", lw=1, label=f"1 robot, recursively optimal (exact DP): {exact_single:.1f}")
    ax.set_yscale("log")
    ax.set_xlabel("primitive training steps")
    ax.set_ylabel("greedy steps to goal (log scale)")
    ax.set_title(f"Trash collection: steps to finish, mean and min-max over seeds\n(mean over 100 start states; {max_steps} = time limit, not finished)", fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8, loc="upper right")
    ax2.set_xlabel("primitive training steps")
    ax2.set_ylabel("% of evaluation episodes")
    ax2.set_ylim(0, 100)
    ax2.set_title("Races: both robots navigating to the same can at once\n(% of evaluation episodes)", fontsize=10)
    for a in (ax, ax2):
        a.xaxis.set_major_formatter(matplotlib.ticker.FuncFormatter(lambda v, _: f"{v / 1000:g}k"))
    ax2.grid(True, alpha=0.3)
    ax2.legend(fontsize=8)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120)
    plt.close(fig)


# --------------------------------------------------------------------------- main


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seeds", type=int, default=None, help="seeds 0..N-1 per learner (default 5)")
    p.add_argument(
        "--budget", type=int, default=None, help="primitive training steps per run (default 200,000: the MAXQ curves level off by ~170k)"
    )
    p.add_argument("--every", type=int, default=None, help="primitive steps between greedy evaluations (default 10,000)")
    p.add_argument("--max-steps", type=int, default=None, help="episode time limit (default: the configs' 1000)")
    p.add_argument(
        "--quick", action="store_true", help="CI-sized smoke run: 1 seed, 4,000 steps, evaluation every 2,000, time limit 200"
    )
    p.add_argument("--learners", default=",".join(LEARNERS), help=f"comma-separated subset of {','.join(LEARNERS)}")
    p.add_argument("--out", type=Path, default=None, help="the figure (default docs/img/trash_fig7.png; --quick: runs/trash_fig7_quick.png)")
    p.add_argument("--workers", type=int, default=2, help="parallel training processes")
    p.add_argument("--runs-dir", type=Path, default=None, help="keep the run directories here (default: a temp dir, deleted)")
    p.add_argument("--replot", action="store_true", help="no training: read the runs already in --runs-dir")
    args = p.parse_args(argv)
    quick = dict(seeds=1, budget=4_000, every=2_000, max_steps=200)
    full = dict(seeds=5, budget=200_000, every=10_000, max_steps=None)
    for key, value in (quick if args.quick else full).items():  # explicit options win over --quick
        if getattr(args, key) is None:
            setattr(args, key, value)
    if args.out is None:
        args.out = ROOT / ("runs/trash_fig7_quick.png" if args.quick else "docs/img/trash_fig7.png")
    args.learners = [x.strip() for x in args.learners.split(",") if x.strip()]
    bad = [x for x in args.learners if x not in LEARNERS]
    if bad or not args.learners:
        p.error(f"--learners: unknown {bad} (choose from {', '.join(LEARNERS)})")
    if min(args.seeds, args.budget, args.every, args.workers, args.max_steps or 1) < 1:
        p.error("--seeds, --budget, --every, --workers and --max-steps must be positive")
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    runs_dir = args.runs_dir or Path(tempfile.mkdtemp(prefix="trash_fig7_"))
    if args.replot and args.runs_dir is None:
        print("reproduce_trash: --replot needs --runs-dir", file=sys.stderr)
        return 2
    if not args.replot and args.runs_dir is not None and runs_dir.exists() and any(runs_dir.iterdir()):
        print(f"reproduce_trash: --runs-dir {runs_dir} is not empty (add --replot to reuse its runs)", file=sys.stderr)
        return 2
    jobs = [
        (name, seed, args.budget, args.every, args.max_steps, runs_dir / f"trash_{name}__seed{seed}")
        for seed in range(args.seeds)
        for name in args.learners
    ]
    t0 = time.perf_counter()
    results: dict[str, list] = {}
    try:
        with ProcessPoolExecutor(max_workers=args.workers) as pool:
            done = (read_run(j[0], j[1], j[-1]) for j in jobs) if args.replot else pool.map(run_one, jobs)
            for res in done:
                results.setdefault(res["learner"], []).append(res)
                print(
                    f"  {res['learner']:<8} seed {res['seed']}: steps to goal {res['steps_to_goal'][-1]:7.1f}, "
                    f"finished {res['finished'][-1]:.0%}, race {res['race_fraction'][-1]:.0%}, "
                    f"{res['summary']['wall_s']:.1f} s",
                    flush=True,
                )
        train_wall = time.perf_counter() - t0

        splits = {name: [split_fraction(r["run_dir"]) for r in results[name]] for name in ("coop", "selfish") if name in results}
        exact = exact_single_robot_steps() if "single" in results else None
        max_steps = args.max_steps or 1000
        plot(results, args.out, exact, max_steps)

        print()
        print(
            f"Fig. 7: {args.seeds} seed(s), {args.budget:,} primitive steps per run, greedy evaluation every "
            f"{args.every:,} steps over 100 fixed start states (time limit {max_steps}); training wall time "
            f"{train_wall:.0f} s on {args.workers} worker(s)"
        )
        print()
        print(table(results, splits, args.budget, max_steps))
        if exact is not None:
            print()
            print(f"1 robot, recursively optimal policy (exact DP solver) over the same start states: {exact:.2f} steps")
        print(f"\nfigure: {args.out}")

        if "coop" in results:
            from deepmaxq.experiments.run import load, trace

            coop0 = results["coop"][0]["run_dir"]
            print(f"\n$ deepmaxq trace {coop0}   (coop, seed 0: the Fig. 6 analogue, standard start)")
            lines = trace(coop0).splitlines()
            if len(lines) > 80:  # an untrained policy wanders until the time limit
                lines = lines[:79] + [f"... ({len(lines) - 79} more lines)"]
            print("\n".join(lines))
            a, b = picks_per_robot(load(coop0), "standard")
            verdict = "yes" if len(a) == 1 and len(b) == 1 and a != b else "NO"
            print(f"robot 0 picks {sorted(a)}, robot 1 picks {sorted(b)}: the robots handle different cans: {verdict}")
            if "coop" in splits:
                print(
                    "over the 100 evaluation start states, the robots split the cans in "
                    + ", ".join(f"{x:.0%}" for x in splits["coop"])
                    + " of episodes (coop, per seed)"
                    + (
                        "; selfish: " + ", ".join(f"{x:.0%}" for x in splits["selfish"])
                        if "selfish" in splits
                        else ""
                    )
                )
    finally:
        if args.runs_dir is None:
            shutil.rmtree(runs_dir, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
