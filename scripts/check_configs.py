"""Check that every shipped learner config learns on seeds it was never tuned on.

    python scripts/check_configs.py                      # every config of configs/expectations.yaml
    python scripts/check_configs.py taxi_maxq.yaml --seeds 2 --workers 2
    python scripts/check_configs.py --quick              # CI-sized: two configs, two seeds, short budgets

Trains each config of ``configs/expectations.yaml`` on its seeds from ``--first-seed`` (10:
no setting was chosen on seeds 10 and up) through :func:`deepmaxq.sweep` (finished runs under
``--runs`` are reused), checks every bound of its final greedy evaluation (and of ``settle/<metric>``: how far the
learning curve rose above its end after half the budget), and prints a table:
config, seeds passed, each metric's mean ± std and worst seed. Exit code 1 if any fails.

A row is a config name, or a label with ``config:`` and ``overrides:`` (applied to the config
and to the rules it is scored against: the same config on a world no shipped config uses).
``at_least`` names a rule config, or a list (per seed, the best of them); ``mean_at_least``
a list whose best *mean* the config's mean must reach (seeds passed: seeds at or above it).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

from deepmaxq.experiments.config import load_yaml
from deepmaxq.experiments.sweep import sweep

ROOT = Path(__file__).resolve().parent.parent
QUICK = {"taxi_maxq.yaml": ["budget.steps=15000"], "taxi_flat_q.yaml": []}


def load_table(path: Path) -> dict:
    table = load_yaml(path.read_text())  # numbers as the configs read them (1e-3 a number)
    for name, row in table.items():
        if not (ROOT / "configs" / row.setdefault("config", name)).is_file():
            raise SystemExit(f"{path}: {row['config']} is not a config in configs/")
        for metric, bound in row["expect"].items():
            if not set(bound) <= {"min", "max", "at_least", "mean_at_least"} or not bound:
                raise SystemExit(f"{path}: {name}: {metric}: bounds are min, max, at_least or mean_at_least")
    return table


def train(config: str, seeds: list[int], extra: list[str], runs: Path, workers: int) -> dict[int, dict]:
    """Final greedy evaluation per seed of ``config`` (runs reused where finished), with
    ``settle/<metric>``: the worst evaluation after the budget's first half over the final one
    (lower-is-better metrics; 1.0 = the curve never rose above its end there)."""
    overrides = [*extra, "logger.tensorboard=false"]
    out = runs / Path(config).stem
    res = sweep([(ROOT / "configs" / config, overrides)], seeds, out=out, workers=workers, progress=False)
    by_seed = {}
    for run, summary in res.summaries.items():
        final = dict(summary["eval"])
        curve = out / run / "metrics.jsonl"  # absent for a rule, which only evaluates
        rows = [json.loads(line) for line in curve.read_text().splitlines()] if curve.is_file() else []
        unit = "steps" if "steps" in summary else "sim_time"  # the budget's unit
        for metric, value in summary["eval"].items() if rows else ():
            later = [r[metric] for r in rows if r[unit] > summary[unit] / 2 and isinstance(r.get(metric), (int, float))]
            if later and isinstance(value, (int, float)) and value > 0:
                final[f"settle/{metric}"] = max(later) / value
        by_seed[summary["seed"]] = final
    return by_seed


def check(row: dict, seeds: list[int], extra: list[str], runs: Path, workers: int) -> dict:
    """One config's result: per-seed pass/fail and per-metric values."""
    world = list(row.get("overrides", []))
    evals = train(row["config"], seeds, [*world, *extra], runs, workers)
    passed = {s: True for s in seeds}
    metrics = {}
    mean_ok = True

    def rules(names, metric: str) -> list[dict[int, float]]:
        """Each rule's ``metric`` per seed, on the row's world."""
        names = [names] if isinstance(names, str) else names
        scored = [train(r, seeds, [*world, *row.get("rule_overrides", [])], runs, workers) for r in names]
        return [{s: by_seed[s][metric] for s in seeds} for by_seed in scored]

    for metric, bound in row["expect"].items():
        values = {s: evals[s][metric] for s in seeds}
        reference = None
        if "at_least" in bound:  # seed by seed, the best rule on that seed
            reference = {s: max(r[s] for r in rules(bound["at_least"], metric)) for s in seeds}
        if "mean_at_least" in bound:  # the rule with the best mean, on the mean
            reference = max(rules(bound["mean_at_least"], metric), key=lambda r: statistics.mean(r.values()))
            mean_ok = mean_ok and statistics.mean(values.values()) >= statistics.mean(reference.values())
        for s, v in values.items():
            ok = (("min" not in bound or v >= bound["min"] - 1e-9) and ("max" not in bound or v <= bound["max"] + 1e-9)
                  and (reference is None or v >= reference[s]))
            passed[s] = passed[s] and ok
        worst = min(values, key=values.get) if "max" not in bound else max(values, key=values.get)
        metrics[metric] = (values, reference, worst)
    return {"passed": passed, "metrics": metrics, "mean_ok": mean_ok}


def fmt(xs) -> str:
    xs = list(xs)
    return f"{statistics.mean(xs):.4g} ± {statistics.pstdev(xs):.2g}" if len(xs) > 1 else f"{xs[0]:.4g}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("configs", nargs="*", help="config names of the table (default: all)")
    ap.add_argument("--seeds", type=int, help="seeds per config (default: the table's)")
    ap.add_argument("--first-seed", type=int, default=10)
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--runs", type=Path, default=ROOT / "runs" / "check_configs")
    ap.add_argument("--table", type=Path, default=ROOT / "configs" / "expectations.yaml")
    ap.add_argument("--quick", action="store_true", help="two configs, two seeds, short budgets (CI)")
    args = ap.parse_args(argv)
    table = load_table(args.table)
    names = list(QUICK) if args.quick else (args.configs or list(table))
    unknown = [n for n in names if n not in table]
    if unknown:
        raise SystemExit(f"not in {args.table}: {', '.join(unknown)}")
    lines = ["| config | seeds passed | metric | mean ± std | worst seed (value) | bound |", "|---|---|---|---|---|---|"]
    failed = False
    for name in names:
        row = table[name]
        n = 2 if args.quick else (args.seeds or row["seeds"])
        seeds = list(range(args.first_seed, args.first_seed + n))
        res = check(row, seeds, QUICK.get(name, []) if args.quick else [], args.runs, args.workers)
        ok = sum(res["passed"].values())
        on_mean = any("mean_at_least" in b for b in row["expect"].values())
        failed |= not res["mean_ok"] if on_mean else ok < len(seeds)
        for metric, (values, reference, worst) in res["metrics"].items():
            bound = row["expect"][metric]
            text = ", ".join(f"{k} {v}" for k, v in bound.items())
            if reference is not None:
                text += f" ({fmt(reference.values())})"
            lines.append(f"| {name} | {ok}/{len(seeds)} | {metric} | {fmt(values.values())} | {worst} ({values[worst]:.4g}) | {text} |")
        print(lines[-1], file=sys.stderr, flush=True)
    print("\n".join(lines))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
