"""Reproduce the paper's AGV figures (Figs. 8-12) over seeds, with mean and a min-max band.

    python scripts/reproduce_agv.py                 # 5 seeds, the configs' budgets
    python scripts/reproduce_agv.py --quick         # CI-sized: 2 seeds, short budgets

Each run goes through ``deepmaxq.experiments.run.train`` (its run directory under --runs);
the curves are the greedy policy's throughput on a fresh evaluation horizon (solid) and the
throughput while learning (dotted), against simulated time. Prints a Markdown table of final
throughput (mean ± std over seeds) and each as a fraction of the capacity bound, with the
number of tabular values per learner; rules are evaluated over the same seeds.
"""

from __future__ import annotations

import argparse
import json
import statistics
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

# figure -> [(label, config, extra overrides)]
FIGURES = {
    "fig8_fast": [("coop", "agv_coop", []), ("selfish", "agv_selfish", []), ("single", "agv_single", [])],
    "fig9_slow": [("coop", "agv_slow_coop", []), ("selfish", "agv_slow_selfish", [])],
    "fig10_flat": [
        ("flat Q, 1 AGV", "agv_flat", ["env.kwargs.n_agvs=1"]),
        ("MAXQ, 1 AGV", "agv_single", ["env.kwargs.buffer_capacity=1", "budget.sim_time=70000"]),
    ],
    "fig11_rules": [("coop", "agv_coop", [])],
    "fig12_levels": [("1 joint level", "agv_coop", []), ("2 joint levels", "agv_coop_2level", [])],
}
RULES = {"fast": ["agv_fcfs", "agv_hqf", "agv_nsf"], "slow": ["agv_slow_fcfs", "agv_slow_hqf", "agv_slow_nsf"]}


def _run(job: tuple) -> dict:
    from deepmaxq.experiments.config import load_config
    from deepmaxq.experiments.run import train

    config, overrides, seed, out = job
    summary_file = Path(out) / "summary.json"
    if summary_file.exists():  # finished earlier: reuse (delete --runs to recompute)
        return json.loads(summary_file.read_text())
    cfg = load_config(ROOT / "configs" / f"{config}.yaml", overrides + [f"seed={seed}", "logger.tensorboard=false"])
    return train(cfg, Path(out), progress=False)


def _curve(run_dir: Path, key: str) -> tuple[list[float], list[float]]:
    rows = [json.loads(x) for x in (run_dir / "metrics.jsonl").read_text().splitlines()]
    return [r["sim_time"] for r in rows], [r[key] for r in rows]


def _mean_std(xs: list[float]) -> tuple[float, float]:
    return statistics.mean(xs), (statistics.stdev(xs) if len(xs) > 1 else 0.0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--quick", action="store_true", help="2 seeds, 3000 s budgets (for CI)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--runs", default="runs/reproduce_agv", help="where run directories go")
    ap.add_argument("--img", default="docs/img", help="where the PNGs go")
    ap.add_argument("--figures", nargs="*", default=list(FIGURES), choices=list(FIGURES))
    args = ap.parse_args()
    seeds = range(2 if args.quick else args.seeds)
    quick = ["budget.sim_time=3000", "eval.every=1000", "eval.horizon=500"] if args.quick else []
    runs = Path(args.runs) / ("quick" if args.quick else "full")
    jobs, index = [], {}
    for fig in args.figures:
        for label, config, extra in FIGURES[fig]:
            for seed in seeds:
                key = (config, tuple(extra), seed)
                if key not in index:
                    tag = "__".join([config] + [e.replace("=", "-") for e in extra] + [f"seed{seed}"])
                    index[key] = len(jobs)
                    jobs.append((config, extra + quick, seed, str(runs / tag)))
    rule_jobs = [(c, ["budget.sim_time=3000"] if args.quick else [], s, str(runs / f"{c}__seed{s}")) for cs in RULES.values() for c in cs for s in seeds]
    with ProcessPoolExecutor(args.workers) as pool:
        results = list(pool.map(_run, jobs + rule_jobs))
    summaries, rule_summaries = results[: len(jobs)], results[len(jobs) :]

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    img = Path(args.img)
    img.mkdir(parents=True, exist_ok=True)
    rule_tp: dict[str, dict[str, list[float]]] = {}
    for (config, _, _, _), s in zip(rule_jobs, rule_summaries):
        regime = "slow" if "slow" in config else "fast"
        rule_tp.setdefault(regime, {}).setdefault(s["eval"]["rule"], []).append(s["eval"]["throughput"])
    table = ["| figure | learner | final throughput (mean ± std) | fraction of bound | bound | values stored |", "|---|---|---|---|---|---|"]
    for fig in args.figures:
        fig_ax = plt.figure(figsize=(7, 4.2)).gca()
        bound, bounds = None, {}
        for label, config, extra in FIGURES[fig]:
            finals, values, curves = [], [], []
            for seed in seeds:
                i = index[(config, tuple(extra), seed)]
                s = summaries[i]
                finals.append(s["eval"]["throughput"])
                values.append(s["values_stored"])
                bound = s["eval"]["capacity_bound"]
                curves.append(_curve(Path(jobs[i][3]), "throughput") + _curve(Path(jobs[i][3]), "online_throughput")[1:])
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
        if fig in ("fig11_rules", "fig9_slow"):
            regime = "slow" if fig == "fig9_slow" else "fast"
            for rule, tps in sorted(rule_tp.get(regime, {}).items()):
                m, sd = _mean_std(tps)
                fig_ax.axhline(m, ls="--", lw=1, color="gray")
                fig_ax.annotate(rule.upper(), (fig_ax.get_xlim()[1], m), fontsize=8, ha="right", va="bottom")
                table.append(f"| {fig} | {rule.upper()} | {m:.4f} ± {sd:.4f} | {m / bound:.2f} | {bound:.4f} | — |")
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
