"""Reproduce the paper's AGV figures (Figs. 8-12) over seeds, with mean and a min-max band.

    python scripts/reproduce_agv.py                 # 5 seeds, the configs' budgets
    python scripts/reproduce_agv.py --quick         # CI-sized: 2 seeds, 2000 s budgets

Every run is one point of a :func:`deepmaxq.experiments.sweep.sweep` (its run directory under
--runs; a finished run is reused, so delete --runs to recompute after changing code); the
curves are the greedy policy's throughput on a fresh evaluation horizon (solid) and the
throughput while learning (dotted), against simulated time. Prints a Markdown table of final
throughput (mean ± std over seeds) and each as a fraction of the capacity bound, with the
number of tabular values per learner; rules are evaluated over the same seeds.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

from deepmaxq.experiments.sweep import plan, sweep

ROOT = Path(__file__).resolve().parent.parent

# The slow coop configs' learner choices that are not about the others (configs/agv_slow_coop_shared.yaml),
# given to selfish too, so that coop vs selfish compares the joint values alone.
SELFISH_CHOICES = ["learner.share_tables=true", "learner.init_tilde=80", "learner.root_average=0.003",
                   "learner.epsilon.decay_steps=3000", "eval.polled=true"]
# figure -> [(label, config, extra overrides)]
FIGURES = {
    "fig8_fast": [("coop", "agv_coop", []), ("selfish", "agv_selfish", []), ("single", "agv_single", [])],
    "fig9_slow": [
        ("coop", "agv_slow_coop", []),
        ("coop, shared + same-subtask + optimistic C~ + averaged Root, polled", "agv_slow_coop_shared", []),
        ("selfish", "agv_slow_selfish", []),
        ("selfish, shared + optimistic C~ + averaged Root, polled", "agv_slow_selfish", SELFISH_CHOICES),
    ],
    "fig10_flat": [
        ("flat Q, 1 AGV", "agv_flat", ["env.kwargs.n_agvs=1"]),
        ("MAXQ, 1 AGV", "agv_single", ["env.kwargs.buffer_capacity=1", "budget.sim_time=70000"]),
    ],
    "fig11_rules": [("coop", "agv_coop", [])],
    "fig12_levels": [("1 joint level", "agv_coop", []), ("2 joint levels", "agv_coop_2level", [])],
    # not in the paper: a regime where the rules fall short of the bound (issue 9)
    "slow_3agvs": [
        ("coop", "agv_slow_coop", ["env.kwargs.n_agvs=3"]),
        ("coop, shared + same-subtask + optimistic C~ + averaged Root, polled", "agv_slow_3agv_coop", []),
        ("selfish", "agv_slow_selfish", ["env.kwargs.n_agvs=3"]),
        ("selfish, shared + optimistic C~ + averaged Root, polled", "agv_slow_selfish", ["env.kwargs.n_agvs=3", *SELFISH_CHOICES]),
    ],
}
SLOW_RULES = ["agv_slow_fcfs", "agv_slow_hqf", "agv_slow_nsf"]
# figure -> the rule configs (with overrides) drawn beside its learners (same regime)
RULES = {
    "fig9_slow": [(c, ()) for c in SLOW_RULES],
    "fig11_rules": [(c, ()) for c in ("agv_fcfs", "agv_hqf", "agv_nsf")],
    "slow_3agvs": [(c, ("env.kwargs.n_agvs=3",)) for c in SLOW_RULES],
}
QUICK = ["budget.sim_time=2000", "eval.every=1000", "eval.horizon=500"]


def _curve(run_dir: Path, key: str) -> tuple[list[float], list[float]]:
    rows = [json.loads(x) for x in (run_dir / "metrics.jsonl").read_text().splitlines()]
    return [r["sim_time"] for r in rows], [r[key] for r in rows]


def _mean_std(xs: list[float]) -> tuple[float, float]:
    return statistics.mean(xs), (statistics.stdev(xs) if len(xs) > 1 else 0.0)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=None, help="seeds 0..N-1 (default 5; 2 with --quick)")
    ap.add_argument("--quick", action="store_true", help="2000 s budgets, short evaluations (for CI)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--runs", default="runs/reproduce_agv", help="where run directories go")
    ap.add_argument("--img", default="docs/img", help="where the PNGs go")
    ap.add_argument("--figures", nargs="*", default=list(FIGURES), choices=list(FIGURES))
    args = ap.parse_args(argv)
    seeds = list(range(args.seeds if args.seeds is not None else 2 if args.quick else 5))
    runs = Path(args.runs) / ("quick" if args.quick else "full")
    # One sweep over every distinct (config, overrides) the figures and the rules need.
    entries: list[tuple[str, tuple[str, ...]]] = []
    for fig in args.figures:
        entries += [(config, tuple(extra)) for _, config, extra in FIGURES[fig]]
    entries += [rule for fig in args.figures for rule in RULES.get(fig, [])]
    entries = list(dict.fromkeys(entries))
    configs = [(ROOT / "configs" / f"{c}.yaml", list(extra)) for c, extra in entries]
    grid = ["logger.tensorboard=false"] + (QUICK if args.quick else [])
    _, jobs = plan(configs, seeds, grid, runs)
    job = {(e, seed): jobs[i * len(seeds) + k] for i, e in enumerate(entries) for k, seed in enumerate(seeds)}
    res = sweep(configs, seeds, grid, out=runs, workers=args.workers)
    if res.failed:
        sys.exit("reproduce_agv: runs failed: " + "; ".join(f"{n}: {e}" for n, e in res.failed.items()))
    summary = {key: res.summaries[j.name] for key, j in job.items()}

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    img = Path(args.img)
    img.mkdir(parents=True, exist_ok=True)
    table = ["| figure | learner | final throughput (mean ± std) | fraction of bound | bound | values stored |", "|---|---|---|---|---|---|"]
    for fig in args.figures:
        fig_ax = plt.figure(figsize=(7, 4.2)).gca()
        bound, bounds = None, {}
        for label, config, extra in FIGURES[fig]:
            finals, values, curves = [], [], []
            for seed in seeds:
                s, run_dir = summary[((config, tuple(extra)), seed)], Path(job[((config, tuple(extra)), seed)].out)
                finals.append(s["eval"]["throughput"])
                values.append(s["values_stored"])
                bound = s["eval"]["capacity_bound"]
                curves.append(_curve(run_dir, "throughput") + _curve(run_dir, "online_throughput")[1:])
            t = curves[0][0]
            n = min(len(c[1]) for c in curves)
            color = None
            for k, style in ((1, "-"), (2, ":")):
                ys = [[c[k][j] for c in curves] for j in range(n)]
                mean = [statistics.mean(y) for y in ys]
                line = fig_ax.plot(t[:n], mean, style, color=color, label=f"{label} ({'greedy' if k == 1 else 'while learning'})")[0]
                color = line.get_color()
                if k == 1:
                    fig_ax.fill_between(t[:n], [min(y) for y in ys], [max(y) for y in ys], alpha=0.2, color=color)
            bounds.setdefault(round(bound, 6), []).append(label)
            m, sd = _mean_std(finals)
            table.append(f"| {fig} | {label} | {m:.4f} ± {sd:.4f} | {m / bound:.2f} | {bound:.4f} | {statistics.mean(values):,.0f} |")
        for rule in RULES.get(fig, []):
            evals = [summary[(rule, seed)]["eval"] for seed in seeds]
            m, sd = _mean_std([e["throughput"] for e in evals])
            name = evals[0]["rule"].upper()
            fig_ax.axhline(m, ls="--", lw=1, color="gray")
            fig_ax.annotate(name, (fig_ax.get_xlim()[1], m), fontsize=8, ha="right", va="bottom")
            table.append(f"| {fig} | {name} | {m:.4f} ± {sd:.4f} | {m / bound:.2f} | {bound:.4f} | — |")
        for b, labels in bounds.items():  # one line per distinct bound (fleet sizes differ)
            fig_ax.axhline(b, color="black", lw=1)
            who = "" if len(bounds) == 1 else f" ({', '.join(labels)})"
            fig_ax.annotate(f"capacity bound{who}", (fig_ax.get_xlim()[0], b), fontsize=8, va="bottom")
        fig_ax.set_xlabel("simulated time (s)")
        fig_ax.set_ylabel("throughput (assemblies / s)")
        fig_ax.set_title(f"{fig}: mean over {len(seeds)} seeds, band = min..max of greedy")
        fig_ax.legend(fontsize=7, loc="lower right")
        out = img / f"agv_{fig}{'_quick' if args.quick else ''}.png"
        fig_ax.figure.tight_layout()
        fig_ax.figure.savefig(out, dpi=110)
        plt.close(fig_ax.figure)
        print(f"wrote {out}")
    print("\n".join(table))


if __name__ == "__main__":
    main()
