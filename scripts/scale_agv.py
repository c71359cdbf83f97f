"""Scaling to many AGVs: rules, deep MARL and MAXQ learners on the 8-machine factory with congestion.

    python scripts/scale_agv.py                 # docs/results.md's table ("AGV at scale"; budget below)
    python scripts/scale_agv.py --quick         # CI-sized (seconds): 2 and 3 AGVs and the paper's, tiny budgets

For every fleet size n in ``--n`` the factory is ``AGVConfig.factory8(n_agvs=n)`` (congestion on; its
parameters are fixed there, never tuned here), plus the paper's factory (fast travel, 4 AGVs) as a
reference row. Every learner gets the same learning budget of ``--sim-time`` simulated seconds on
one continuing shop run, and every method -- rule or learner -- is scored like
``configs/factory8_n16_congestion_*.yaml``: the greedy fleet over ``--eval-horizon`` simulated
seconds from an empty shop on the arrival stream ``EVAL_SEED + seed``. Per method and n: greedy
throughput and its fraction of the capacity bound (mean ± std over the seeds), the values stored
(tabular) or trained parameters (networks), and the CPU seconds per 1,000 simulated seconds of the
whole run (learning, the final evaluation and the final checkpoint, ``time.process_time``; one
process, one torch thread).

Methods: the rules FCFS / HQF / NSF; IQL, VDN and QMIX over the subtasks (``envs/agv/deep_marl.py``,
the rules' navigation below them); selfish MAXQ, coop MAXQ tabular with the ``same`` or the
``counts`` joint context (``same`` also with ``env.kwargs.claims=assemblies``: an empty AGV's DAi
claims one of the assemblies waiting, as the rules claim requests), and coop MAXQ neural
(``counts`` context), all through
``deepmaxq.experiments.run.train`` from ``configs/factory8_n16_congestion_coop.yaml`` with
``env.kwargs.n_agvs=n`` and ``learner.init_tilde`` that factory's pseudo-reward. Neural MAXQ
(``neural`` as in ``configs/agv_coop_neural.yaml``; one network set per AGV, or with ``shared`` one
for the fleet) is costly: it runs ``--costly-seeds`` seeds on the fleets in ``--costly-n`` only.

Writes ``results.json`` (every run) and ``table.md`` under ``--out``, the throughput figure to
``--img`` and the cost figure to ``--cost-img`` (default: both under ``--out``; the docs' figures
are written by naming them). ``--replot`` rebuilds them from ``results.json``,
with ``--with`` the rows of other runs' ``results.json`` added (e.g. a fleet run on its own; a
method already there gains the seeds it lacks). ``paired.md``: each coop MAXQ learner against the
best rule, the best deep baseline and selfish MAXQ, paired by seed.
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
COOP_YAML = ROOT / "configs" / "factory8_n16_congestion_coop.yaml"
RULES = ("FCFS", "HQF", "NSF")
DEEP = {"IQL": "iql", "VDN": "vdn", "QMIX": "qmix"}
TABULAR_ONLY = ["~learner.leaf_alpha", "~learner.init_tilde", "~learner.joint_init"]
NEURAL_SAME = ["mode=neural", *TABULAR_ONLY, "neural.train_every=8", "neural.batch_size=16", "neural.buffer_size=10000"]
NEURAL = [*NEURAL_SAME, "learner.joint_context=counts"]
# the linear Q nodes of configs/agv_coop_neural.yaml (each Nav an exact table over the cells)
LINEAR = ["neural.hidden=[]", "neural.lr=0.1", "neural.lr_end=0.01", "neural.lr_decay_steps=60000", "neural.target_every=0"]
NO_CLAIMS = ["env.kwargs.claims=none"]  # the paper's hierarchy: every row but the config's own
MAXQ = {  # label -> overrides of configs/factory8_n16_congestion_coop.yaml
    "selfish MAXQ": ["learner.name=selfish", "~learner.joint_levels", "~learner.joint_context", "~learner.joint_init",
                     *NO_CLAIMS],
    "coop MAXQ (same)": NO_CLAIMS,
    "coop MAXQ (same, claims)": [],  # the config: DAi claims a waiting assembly (agv_hierarchy)
    "coop MAXQ (counts)": ["learner.joint_context=counts", *NO_CLAIMS],
    "coop MAXQ neural (counts)": [*NEURAL, "learner.share_tables=false", *NO_CLAIMS],  # one network set per AGV
    "coop MAXQ neural shared (counts)": [*NEURAL, *NO_CLAIMS],  # the config's share_tables: one set for the fleet
    "coop MAXQ neural shared linear (same)": [*NEURAL_SAME, *LINEAR, *NO_CLAIMS],  # the config's joint context
}
COSTLY = {label for label in MAXQ if "neural" in label}
METHODS = (*RULES, *DEEP, *MAXQ)
PAPER = "paper (fast, 4)"  # the reference row's fleet label


def factory(n) -> "AGVConfig":
    """The factory of fleet ``n``: factory8 with n AGVs, or the paper's (fast travel, 4 AGVs)."""
    from deepmaxq.envs.agv.config import AGVConfig

    return AGVConfig() if n == PAPER else AGVConfig.factory8(n_agvs=n)


def env_overrides(n) -> list[str]:
    """``env.kwargs`` overrides that turn the coop yaml's factory into ``factory(n)``."""
    if n != PAPER:
        return [f"env.kwargs.n_agvs={n}"]
    return ["~env.kwargs", "env.kwargs={regime: fast, n_agvs: 4, buffer_capacity: 3}"]


def run_rule(label: str, n, seed: int, args) -> dict:
    from deepmaxq.domain import EVAL_SEED
    from deepmaxq.envs.agv.rules import evaluate_rule

    res = evaluate_rule(factory(n), label.lower(), args.eval_horizon, EVAL_SEED + seed)
    return {"throughput": res["throughput"], "bound": res["capacity_bound"], "size": 0}


def run_deep(label: str, n, seed: int, args) -> dict:
    from deepmaxq.envs.agv.deep_marl import DeepMARLConfig, train

    cfg = DeepMARLConfig(algo=DEEP[label], actions="subtask", sim_time=args.sim_time, eval_every=args.sim_time,
                         eval_horizon=args.eval_horizon, explore_time=args.sim_time / 2, seed=seed)
    res = train(cfg, factory(n))
    return {"throughput": res["final"]["throughput"], "bound": res["final"]["capacity_bound"], "size": res["parameters"]}


def run_maxq(label: str, n, seed: int, args) -> dict:
    from deepmaxq.envs.agv.hierarchy import pseudo_reward
    from deepmaxq.experiments.config import load_config
    from deepmaxq.experiments.run import train

    out = Path(args.out) / "runs" / f"{label.replace(' ', '_').replace('(', '').replace(')', '')}__n{n}__seed{seed}"
    shutil.rmtree(out, ignore_errors=True)
    over = [*env_overrides(n), *MAXQ[label], f"seed={seed}", f"budget.sim_time={args.sim_time}",
            f"eval.every={args.sim_time}", f"eval.horizon={args.eval_horizon}", "logger.tensorboard=false",
            "checkpoint.every=null"]
    if "neural" not in label:
        over.append(f"learner.init_tilde={pseudo_reward(factory(n)):.6g}")
    summary = train(load_config(COOP_YAML, over), out, progress=False)
    return {"throughput": summary["eval"]["throughput"], "bound": summary["eval"]["capacity_bound"],
            "size": summary["values_stored"]}


def run_one(label: str, n, seed: int, args) -> dict:
    """One method on one fleet and seed, with its CPU seconds per 1,000 simulated seconds."""
    job = run_rule if label in RULES else run_deep if label in DEEP else run_maxq
    t = time.process_time()
    res = job(label, n, seed, args)
    cpu = time.process_time() - t
    simulated = args.eval_horizon + (0.0 if label in RULES else args.sim_time)
    return {**res, "seed": seed, "cpu_s": cpu, "cpu_per_1000": 1000.0 * cpu / simulated}


def _ms(xs: list[float], fmt: str = ".4f") -> str:
    sd = statistics.stdev(xs) if len(xs) > 1 else 0.0
    return f"{statistics.mean(xs):{fmt}} ± {sd:{fmt}}"


def table(results: dict) -> str:
    """Markdown: one row per (fleet, method)."""
    out = ["| AGVs | bound (/s) | method | seeds | throughput | fraction of bound | values / parameters | CPU s per 1,000 sim s |",
           "|---|---|---|---|---|---|---|---|"]
    for n, per in results["runs"].items():
        for label, runs in per.items():
            if not runs:
                continue
            bound = runs[0]["bound"]
            size = statistics.mean(r["size"] for r in runs)
            out.append(
                f"| {n} | {bound:.4f} | {label} | {len(runs)} | {_ms([r['throughput'] for r in runs])} | "
                f"{_ms([r['throughput'] / r['bound'] for r in runs], '.2f')} | {f'{size:,.0f}' if size else '—'} | "
                f"{statistics.mean(r['cpu_per_1000'] for r in runs):.2f} |"
            )
    return "\n".join(out)


def paired(results: dict) -> str:
    """Markdown: per fleet, each coop MAXQ learner against the best rule, the best of IQL / VDN /
    QMIX (each the best by mean over its seeds) and selfish MAXQ, paired by seed (every method
    of a seed is scored on the same arrival stream): the mean ± std of the per-seed differences
    and on how many seeds coop is above."""
    out = ["| AGVs | coop learner | against | seeds paired | coop − other (mean ± std) | coop above on |",
           "|---|---|---|---|---|---|"]
    for n, per in results["runs"].items():
        by_seed = {label: {r["seed"]: r["throughput"] for r in runs} for label, runs in per.items() if runs}
        mean = {label: statistics.mean(v.values()) for label, v in by_seed.items()}
        groups = {"best rule": [x for x in RULES if x in by_seed], "best deep": [x for x in DEEP if x in by_seed],
                  "selfish": [x for x in ("selfish MAXQ",) if x in by_seed]}
        for coop in (x for x in MAXQ if x.startswith("coop") and x in by_seed):
            for what, labels in groups.items():
                if not labels:
                    continue
                other = max(labels, key=mean.get)
                seeds = sorted(set(by_seed[coop]) & set(by_seed[other]))
                if not seeds:
                    continue
                d = [by_seed[coop][k] - by_seed[other][k] for k in seeds]
                out.append(f"| {n} | {coop} | {what} ({other}) | {len(seeds)} | {_ms(d)} | "
                           f"{sum(x > 0 for x in d)} of {len(seeds)} |")
    return "\n".join(out)


def _finish(fig, ax, fleets: list[str], path: Path) -> None:
    """Fleet sizes on a log2 axis; the figure written to ``path``."""
    import matplotlib.pyplot as plt

    ax.set_xscale("log", base=2)
    ax.set_xticks([int(n) for n in fleets], [str(n) for n in fleets])
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot(results: dict, path: Path, cost_path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fleets = [n for n in results["runs"] if n != PAPER]
    a = results["args"]
    fig, ax = plt.subplots(figsize=(8.5, 5))
    bound = [results["runs"][n][METHODS[0]][0]["bound"] for n in fleets if results["runs"][n].get(METHODS[0])]
    if len(bound) == len(fleets):
        ax.plot([int(n) for n in fleets], bound, "k--", lw=1, label="capacity bound")
    for label in METHODS:
        pts = [(int(n), [r["throughput"] for r in results["runs"][n].get(label, [])]) for n in fleets]
        pts = [(n, y) for n, y in pts if y]
        if not pts:
            continue
        x = np.array([p[0] for p in pts])
        m = np.array([np.mean(p[1]) for p in pts])
        s = np.array([np.std(p[1], ddof=1) if len(p[1]) > 1 else 0.0 for p in pts])
        (line,) = ax.plot(x, m, marker="o", ls=":" if label in RULES else "-", label=label)
        ax.fill_between(x, m - s, m + s, color=line.get_color(), alpha=0.15)
    ax.set_xlabel("AGVs (8-machine factory, congestion)")
    ax.set_ylabel("greedy throughput (assemblies / s)")
    ax.set_title(f"{a['sim_time']:g} simulated s of learning; {a['eval_horizon']:g} s evaluations; mean ± std over seeds")
    ax.legend(fontsize=7, loc="upper left")
    _finish(fig, ax, fleets, path)

    fig, ax = plt.subplots(figsize=(8.5, 5))
    linear = "linear in n from the smallest fleet (dotted)"
    for label in MAXQ:
        pts = [(int(n), results["runs"][n].get(label, [])) for n in fleets]
        pts = [(n, r) for n, r in pts if r]
        if not pts:
            continue
        x = [p[0] for p in pts]
        y = [statistics.mean(r["cpu_per_1000"] for r in p[1]) / 1000.0 for p in pts]
        (line,) = ax.plot(x, y, marker="o", label=label)
        # linear growth from the smallest fleet: a point above its line grew faster than n
        ax.plot(x, [y[0] * n / x[0] for n in x], ls=":", lw=1, color=line.get_color(), label=linear)
        linear = None  # one legend entry for all the reference lines
        if "neural" not in label:  # the tabular value count beside each point
            for xi, yi, (_, r) in zip(x, y, pts):
                ax.annotate(f"{statistics.mean(v['size'] for v in r):,.0f}", (xi, yi), fontsize=7,
                            textcoords="offset points", xytext=(4, -10), color=line.get_color())
    ax.set_yscale("log")
    ax.set_xlabel("AGVs")
    ax.set_ylabel("CPU s per simulated s (learning, final evaluation, checkpoint)")
    ax.set_title("Cost of the MAXQ learners (labels: tabular values stored)")
    ax.legend(fontsize=8)
    _finish(fig, ax, fleets, cost_path)


_SIZED = {"n": [4, 8, 16, 32], "costly_n": [4, 16, 32], "seeds": 2, "costly_seeds": 1, "sim_time": 10_000.0,
          "eval_horizon": 5000.0}
_QUICK = {"n": [2, 3], "costly_n": [2], "seeds": 1, "costly_seeds": 1, "sim_time": 200.0, "eval_horizon": 200.0}


def _sizes_or_exit(ap: argparse.ArgumentParser, args) -> None:
    """The sizes ``--quick`` or the defaults give, and every size checked before anything runs."""
    from deepmaxq.envs.agv.config import AGVConfig
    from deepmaxq.errors import EnvError

    given = [k for k in _SIZED if getattr(args, k) is not None]
    if args.quick and given:
        ap.error(f"--quick sets --{given[0].replace('_', '-')} itself: give one or the other")
    for k, v in (_QUICK if args.quick else _SIZED).items():
        if getattr(args, k) is None:
            setattr(args, k, v)
    if args.seeds < 1 or args.costly_seeds < 1 or args.first_seed < 0:
        ap.error("--seeds and --costly-seeds must be >= 1, --first-seed >= 0")
    if not (args.sim_time > 0 and args.eval_horizon > 0):
        ap.error("--sim-time and --eval-horizon must be > 0")
    for flag, fleets in (("--n", args.n), ("--costly-n", args.costly_n)):
        for n in fleets:
            try:
                AGVConfig.factory8(n_agvs=n)
            except EnvError as e:
                ap.error(f"{flag} {n}: {e}")


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", nargs="+", type=int, help=f"fleet sizes on factory8 (default {_SIZED['n']})")
    ap.add_argument("--paper", action=argparse.BooleanOptionalAction, default=True, help="the paper's factory as a reference row")
    ap.add_argument("--seeds", type=int, help=f"how many seeds (from --first-seed on) for every method but neural MAXQ (default {_SIZED['seeds']})")
    ap.add_argument("--costly-seeds", type=int, help=f"seeds for neural MAXQ (default {_SIZED['costly_seeds']})")
    ap.add_argument("--first-seed", type=int, default=0, help="seeds run from here on (first-seed .. first-seed + N - 1)")
    ap.add_argument("--costly-n", nargs="*", type=int, help=f"fleets neural MAXQ runs on (default {_SIZED['costly_n']})")
    ap.add_argument("--sim-time", type=float, help=f"learning budget of every learner, simulated s (default {_SIZED['sim_time']:g})")
    ap.add_argument("--eval-horizon", type=float, help=f"greedy evaluation, simulated s from an empty shop (default {_SIZED['eval_horizon']:g})")
    ap.add_argument("--methods", nargs="+", default=list(METHODS), choices=list(METHODS), metavar="METHOD",
                    help=f"any of {list(METHODS)}")
    ap.add_argument("--out", default="runs/scale_agv")
    # figures go beside the run unless asked for elsewhere: a partial run must not overwrite docs/img
    ap.add_argument("--img", default=None, help="throughput figure (default: OUT/throughput.png)")
    ap.add_argument("--cost-img", default=None, help="cost figure (default: OUT/cost.png)")
    ap.add_argument("--replot", action="store_true", help="only rebuild table and figures from --out's results.json")
    ap.add_argument("--with", dest="extra", nargs="*", default=[],
                    help="--replot: add these results.json files' rows (and a method's seeds it lacks)")
    ap.add_argument("--quick", action="store_true", help="CI-sized: 2 and 3 AGVs (and the paper's factory), 1 seed, 200 s budget, 200 s evaluations")
    args = ap.parse_args(argv)
    _sizes_or_exit(ap, args)
    args.img = args.img or str(Path(args.out) / "throughput.png")
    args.cost_img = args.cost_img or str(Path(args.out) / "cost.png")
    import torch

    torch.set_num_threads(1)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.replot:
        results = json.loads((out / "results.json").read_text())
        for path in args.extra:
            for n, per in json.loads(Path(path).read_text())["runs"].items():
                mine = results["runs"].setdefault(n, {})
                for label, runs in per.items():  # a method already here gains the seeds it lacks
                    have = {r["seed"] for r in mine.get(label, [])}
                    mine[label] = sorted(mine.get(label, []) + [r for r in runs if r["seed"] not in have],
                                         key=lambda r: r["seed"])
    else:
        results = {"args": vars(args), "runs": {}}
        fleets = ([PAPER] if args.paper else []) + [str(n) for n in args.n]
        t0 = time.perf_counter()
        for n in fleets:
            results["runs"][n] = {}
            for label in args.methods:
                costly = label in COSTLY
                if costly and n != PAPER and int(n) not in args.costly_n:
                    continue
                seeds = args.costly_seeds if costly else args.seeds
                runs = []
                for seed in range(args.first_seed, args.first_seed + seeds):
                    runs.append(run_one(label, n if n == PAPER else int(n), seed, args))
                    r = runs[-1]
                    print(f"n={n} {label} seed {seed}: {r['throughput']:.4f} ({r['throughput'] / r['bound']:.2f} of "
                          f"the bound), {r['cpu_s']:.1f} CPU s", flush=True)
                results["runs"][n][label] = runs
                (out / "results.json").write_text(json.dumps(results, indent=1) + "\n")  # partial results survive
        results["wall_s"] = time.perf_counter() - t0
        (out / "results.json").write_text(json.dumps(results, indent=1) + "\n")
    md = table(results)
    (out / "table.md").write_text(md + "\n")
    pairs = paired(results)
    (out / "paired.md").write_text(pairs + "\n")
    plot(results, Path(args.img), Path(args.cost_img))
    a = results["args"]
    cpu = sum(r["cpu_s"] for per in results["runs"].values() for runs in per.values() for r in runs)
    print(md)
    print()
    print(pairs)
    print(f"\nBudget: {a['sim_time']:g} simulated s of learning per run, {a['eval_horizon']:g} s greedy evaluations; "
          f"seeds 0..k-1 with k in the table's seeds column; {cpu:.0f} CPU s in all (one process, one torch "
          f"thread). Figures: {args.img}, {args.cost_img}")


if __name__ == "__main__":
    main()
