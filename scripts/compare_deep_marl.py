"""Deep flat MARL (IQL, VDN, QMIX with TorchRL) against cooperative MAXQ and the rules on the AGV task.

    python scripts/compare_deep_marl.py                # the README's table: 5 seeds (2 for primitive actions), 6,000 s each
    python scripts/compare_deep_marl.py --lr 1e-3 --target-tau 0.01 --methods IQL-subtask VDN-subtask  # the first try
    python scripts/compare_deep_marl.py --quick        # CI-sized (< 30 s)

Every learner gets the same simulated-time budget (``--sim-time``) on the fast regime with four
AGVs (``configs/agv_coop.yaml``'s task); every ``--eval-every`` simulated seconds its greedy
policy is evaluated on a fresh ``--eval-horizon`` from an empty shop with the evaluation seed
``EVAL_SEED + seed`` (MAXQ's own AGV evaluation, ``envs/agv/domain.py``; the rules
and the deep baselines are evaluated on that same horizon). Cooperative MAXQ runs through
``deepmaxq.experiments.run.train`` with ``configs/agv_coop.yaml`` (budget and evaluation
overridden to match). Writes ``results.json`` and ``table.md`` under ``--out`` and the learning
curves (mean and the min-max band over seeds) to ``--img``.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import shutil
import statistics
import time
from concurrent.futures import ProcessPoolExecutor
from functools import partial
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
DEEP = {  # label -> (algo, action space)
    "IQL-primitive": ("iql", "primitive"),
    "VDN-primitive": ("vdn", "primitive"),
    "IQL-subtask": ("iql", "subtask"),
    "VDN-subtask": ("vdn", "subtask"),
    "QMIX-primitive": ("qmix", "primitive"),
    "QMIX-subtask": ("qmix", "subtask"),
}
MAXQ = "coop MAXQ (tabular)"
MAXQ_NEURAL = "coop MAXQ (neural)"
MAXQ_CONFIGS = {MAXQ: "agv_coop", MAXQ_NEURAL: "agv_coop_neural"}


def _one_thread() -> None:
    """Each worker process: one torch thread (the networks are tiny; W workers use W cores)."""
    import torch

    torch.set_num_threads(1)


def run_deep(label: str, seed: int, args) -> dict:
    """One deep baseline run: its curve (greedy throughput at each evaluation) and wall time."""
    from deepmaxq.envs.agv.deep_marl import DeepMARLConfig, train
    from deepmaxq.envs.agv.config import AGVConfig

    algo, actions = DEEP[label]
    cfg = DeepMARLConfig(
        algo=algo,
        actions=actions,
        sim_time=args.sim_time,
        eval_every=args.eval_every,
        eval_horizon=args.eval_horizon,
        explore_time=args.explore_time,
        lr=args.lr,
        target_tau=args.target_tau,
        frames_per_batch=args.frames_per_batch,
        seed=seed,
    )
    res = train(cfg, AGVConfig(regime="fast", n_agvs=4, buffer_capacity=3))
    return {"curve": [(r["sim_time"], r["throughput"]) for r in res["curve"]], "wall_s": res["wall_s"]}


def run_maxq(label: str, seed: int, args) -> dict:
    """Cooperative MAXQ (tabular or neural) through the experiments layer, same budget and evaluation."""
    from deepmaxq.experiments.config import load_config
    from deepmaxq.experiments.run import train

    out = Path(args.out) / f"{MAXQ_CONFIGS[label].replace('agv_coop', 'maxq')}_seed{seed}"
    shutil.rmtree(out, ignore_errors=True)
    cfg = load_config(
        ROOT / "configs" / f"{MAXQ_CONFIGS[label]}.yaml",
        [
            f"seed={seed}",
            f"budget.sim_time={args.sim_time}",
            f"eval.every={args.eval_every}",
            f"eval.horizon={args.eval_horizon}",
            "logger.tensorboard=false",
        ],
    )
    summary = train(cfg, out, progress=False)
    rows = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]
    return {"curve": [(r["sim_time"], r["throughput"]) for r in rows], "wall_s": summary["wall_s"]}


def run_rule(rule: str, seed: int, args) -> dict:
    from deepmaxq.envs.agv.config import AGVConfig
    from deepmaxq.envs.agv.rules import evaluate_rule
    from deepmaxq.domain import EVAL_SEED

    res = evaluate_rule(AGVConfig(regime="fast", n_agvs=4, buffer_capacity=3), rule, args.eval_horizon, EVAL_SEED + seed)
    return {"throughput": res["throughput"], "wall_s": res["wall_s"]}


def _ms(xs: list[float]) -> str:
    m = statistics.mean(xs)
    sd = statistics.stdev(xs) if len(xs) > 1 else 0.0
    return f"{m:.4f} ± {sd:.4f}"


def table(results: dict, args, bound: float) -> str:
    """Markdown: greedy throughput at each evaluation budget, fraction of the bound, wall time."""
    n_points = min(len(r["curve"]) for runs in results["learners"].values() for r in runs)
    budgets = [round(args.eval_every * (k + 1)) for k in range(n_points)]
    head = " | ".join(f"at {b:,} s" for b in budgets)
    out = [
        f"| method | {head} | final / bound | wall s per run |",
        "|---|" + "---|" * len(budgets) + "---|---|",
    ]
    for label, runs in results["learners"].items():
        cells = [_ms([r["curve"][k][1] for r in runs]) for k in range(n_points)]
        final = statistics.mean(r["curve"][n_points - 1][1] for r in runs)
        wall = statistics.mean(r["wall_s"] for r in runs)
        out.append(f"| {label} | " + " | ".join(cells) + f" | {final / bound:.2f} | {wall:.0f} |")
    for rule, runs in results["rules"].items():
        tp = [r["throughput"] for r in runs]
        cell = _ms(tp)
        out.append(
            f"| {rule.upper()} (rule) | " + " | ".join([cell] * n_points)
            + f" | {statistics.mean(tp) / bound:.2f} | {statistics.mean(r['wall_s'] for r in runs):.1f} |"
        )
    out.append("| capacity bound | " + " | ".join([f"{bound:.4f}"] * n_points) + " | 1.00 | |")
    return "\n".join(out)


def plot(results: dict, args, bound: float, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, ax = plt.subplots(figsize=(8, 4.8))
    for label, runs in results["learners"].items():
        n = min(len(r["curve"]) for r in runs)
        t = np.mean([[c[0] for c in r["curve"][:n]] for r in runs], axis=0)
        y = np.array([[c[1] for c in r["curve"][:n]] for r in runs])
        (line,) = ax.plot(t, y.mean(0), marker="o", label=label)
        ax.fill_between(t, y.min(0), y.max(0), color=line.get_color(), alpha=0.2)
    for (rule, runs), ls in zip(results["rules"].items(), [":", "-.", (0, (1, 3))]):
        ax.axhline(statistics.mean(r["throughput"] for r in runs), color="0.4", ls=ls, lw=1.2, label=f"{rule.upper()} (rule)")
    ax.axhline(bound, color="k", ls="--", lw=1, label="capacity bound")
    ax.set_xlim(left=0)
    ax.set_xlabel("simulated seconds of learning")
    ax.set_ylabel("greedy throughput (assemblies / s)")
    ax.set_title(f"AGV, fast travel, 4 AGVs: {len(next(iter(results['learners'].values())))} seeds, mean and min-max band")
    ax.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    from deepmaxq.envs.agv.deep_marl import DeepMARLConfig

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=5, help="seeds 0..N-1 for every learner and rule")
    ap.add_argument("--sim-time", type=float, default=6000.0, help="learning budget, simulated seconds")
    ap.add_argument("--eval-every", type=float, default=2000.0, help="simulated seconds between greedy evaluations")
    ap.add_argument("--eval-horizon", type=float, default=1000.0, help="simulated seconds per evaluation run")
    ap.add_argument("--explore-time", type=float, default=3000.0, help="deep baselines: epsilon decays over this")
    ap.add_argument("--lr", type=float, default=DeepMARLConfig.lr, help="deep baselines: Adam learning rate")
    ap.add_argument("--target-tau", type=float, default=DeepMARLConfig.target_tau, help="deep baselines: SoftUpdate rate")
    ap.add_argument("--frames-per-batch", type=int, default=DeepMARLConfig.frames_per_batch,
                    help="deep baselines: decision epochs collected between updates (and evaluation checks)")
    ap.add_argument(
        "--methods", nargs="+", default=["IQL-subtask", "VDN-subtask", "QMIX-subtask", MAXQ, MAXQ_NEURAL, "IQL-primitive", "VDN-primitive"],
        help=f"any of {list(DEEP) + list(MAXQ_CONFIGS)}"
    )
    ap.add_argument("--neural-seeds", type=int, default=3, help="seeds for the neural coop MAXQ runs (~75 s CPU per 1,000 simulated s)")
    ap.add_argument("--workers", type=int, default=1, help="runs of one method in parallel processes")
    ap.add_argument("--prim-seeds", type=int, default=2, help="seeds for the primitive-action runs (~40 decisions per simulated s)")
    ap.add_argument("--out", default="runs/compare_deep_marl")
    ap.add_argument("--img", default="docs/img/agv_deep_marl.png")
    ap.add_argument("--update", action="store_true", help="rerun only --methods; keep the other rows of --out's results.json")
    ap.add_argument("--replot", action="store_true", help="only rebuild table and curves from --out's results.json")
    ap.add_argument("--quick", action="store_true", help="CI-sized: every method, 1 seed, 60 s budget, 30 s evaluations")
    args = ap.parse_args()
    if args.quick:
        args.seeds, args.prim_seeds, args.sim_time, args.eval_every, args.eval_horizon = 1, 1, 60.0, 30.0, 30.0
        args.explore_time = 30.0
        args.frames_per_batch = 8  # a batch of 64 subtask epochs spans more than one 30 s evaluation interval
        args.neural_seeds = 1
        args.methods = list(DEEP) + list(MAXQ_CONFIGS)
        args.img = str(Path(args.out) / "agv_deep_marl.png")
    import torch

    torch.set_num_threads(1)
    from deepmaxq.envs.agv.bound import capacity_bound
    from deepmaxq.envs.agv.config import AGVConfig
    from deepmaxq.envs.agv.rules import RULES

    Path(args.out).mkdir(parents=True, exist_ok=True)
    bound = capacity_bound(AGVConfig(regime="fast", n_agvs=4, buffer_capacity=3))
    results: dict = {"args": vars(args), "learners": {}, "rules": {}}
    if args.replot:  # the runs as recorded (their own budgets), e.g. after an interrupted comparison
        results = json.loads((Path(args.out) / "results.json").read_text())
        args = argparse.Namespace(**{**results["args"], "replot": True, "img": args.img, "out": args.out})
        args.methods = []
    elif args.update:  # e.g. the MAXQ row after a hierarchy change, without rerunning the deep learners
        kept = json.loads((Path(args.out) / "results.json").read_text())["learners"]
        results["learners"] = {k: v for k, v in kept.items() if not any(k.startswith(m) for m in args.methods)}
    t0 = time.perf_counter()
    for label in args.methods:
        n = args.seeds
        if args.prim_seeds and label.endswith("primitive"):
            n = args.prim_seeds
        elif args.neural_seeds and label == MAXQ_NEURAL:
            n = args.neural_seeds
        job = partial(run_maxq, label) if label in MAXQ_CONFIGS else partial(run_deep, label)
        if args.workers == 1:  # in this process: a spawned worker pays torch's import again (~5 s a method)
            runs = [job(seed, args) for seed in range(n)]
        else:
            with ProcessPoolExecutor(args.workers, mp_context=multiprocessing.get_context("spawn"), initializer=_one_thread) as pool:
                runs = list(pool.map(job, range(n), [args] * n))  # each run is seeded by its own seed alone
        for seed, run in enumerate(runs):
            c = run["curve"][-1]
            print(f"{label} seed {seed}: {c[1]:.4f} at {c[0]:.0f} s ({run['wall_s']:.0f} s wall)", flush=True)
        results["learners"][f"{label} ({n} seeds)" if n != args.seeds else label] = runs
        (Path(args.out) / "results.json").write_text(json.dumps(results, indent=1) + "\n")  # partial results survive
    for rule in RULES:
        results["rules"][rule] = [run_rule(rule, s, args) for s in range(args.seeds)]
    md = table(results, args, bound)
    (Path(args.out) / "results.json").write_text(json.dumps(results, indent=1) + "\n")
    (Path(args.out) / "table.md").write_text(md + "\n")
    plot(results, args, bound, Path(args.img))
    print(md)
    print(f"\n{args.seeds} seeds, {args.sim_time:g} simulated s each; total wall {time.perf_counter() - t0:.0f} s; curves: {args.img}")


if __name__ == "__main__":
    main()
