"""Compare the runs of a sweep: a table over seeds and learning-curve plots.

    deepmaxq compare runs/sweep__taxi_maxq+taxi_flat_q

Runs are grouped by config + overrides (the run-directory name without ``__seed<k>``). For
every numeric field of ``summary["eval"]`` a group gets mean ± std (sample std, ``ddof=1``)
and, with at least 4 seeds, a 95 % percentile-bootstrap interval of the mean over its seeds
(a seeded numpy Generator, 10,000 resamples; with 1 or 2 seeds it would only be their
[min, max], so the table says ``n/a (k seeds)``); throughput also as a fraction of
``capacity_bound`` where the summary has one. A field with one value in every run of the
sweep (``start_states``, ``eval_episodes``, ``capacity_bound``) is listed once under the
table instead of in it. Written as ``compare.md`` and ``compare.csv`` in the sweep directory
and printed; learning curves (mean line, min-max band over seeds, x = ``steps`` or
``sim_time`` of ``metrics.jsonl``; curves constant in every run, the wall-clock speed and the
per-task epsilons left out) go to ``plots/<metric>.png``.
"""

from __future__ import annotations

import csv
import json
import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from deepmaxq.errors import RunDirError
from deepmaxq.experiments.config import config_diff, saved_config

SEED_RE = re.compile(r"__seed(\d+)$")
BOOT_SEED = 0
BOOT_RESAMPLES = 10_000
NOT_CURVES = {"wall_s", "episodes", "steps", "sim_time", "charts/steps_per_s"}
NOT_CURVE_PREFIXES = ("charts/epsilon/",)  # one per task node: in TensorBoard, not plotted here
MIN_CI_SEEDS = 4  # fewer seeds: no bootstrap interval (with 3, every resample is the minimum 1 time in 27, above 2.5 %: the "95 %" interval is their [min, max])


@dataclass
class Row:
    """One table row: a metric of one group (runs that differ only in seed) over its seeds."""
    group: str
    metric: str
    n: int
    mean: float
    std: float
    ci_low: float | None  # None with fewer than MIN_CI_SEEDS seeds
    ci_high: float | None


def bootstrap_ci(xs, resamples: int = BOOT_RESAMPLES, seed: int = BOOT_SEED, level: float = 0.95) -> tuple[float, float]:
    """Percentile bootstrap interval of the mean (the same numbers every call for the same data)."""
    x = np.asarray(xs, dtype=float)
    if len(x) == 1:
        return float(x[0]), float(x[0])
    rng = np.random.default_rng(seed)
    means = x[rng.integers(0, len(x), size=(resamples, len(x)))].mean(axis=1)
    lo, hi = np.percentile(means, [100 * (1 - level) / 2, 100 * (1 + level) / 2])
    return float(lo), float(hi)


def _num(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def load_runs(sweep_dir: Path) -> dict[str, list[tuple[int, Path, dict]]]:
    """group -> [(seed, run dir, summary)] of the finished runs, in the sweep's order."""
    sweep_dir = Path(sweep_dir)
    if not sweep_dir.is_dir():
        raise RunDirError(f"{str(sweep_dir)!r} is not a directory")
    order = None
    if (sweep_dir / "sweep.json").is_file():  # the runs' order; a damaged file only loses that
        try:
            record = json.loads((sweep_dir / "sweep.json").read_text())
        except (OSError, json.JSONDecodeError):
            record = None
        order = record.get("runs") if isinstance(record, dict) and isinstance(record.get("runs"), list) else None
    dirs = [d for d in sweep_dir.iterdir() if d.is_dir() and (d / "summary.json").is_file() and SEED_RE.search(d.name)]
    if not dirs:
        if (sweep_dir / "summary.json").is_file():
            raise RunDirError(f"{str(sweep_dir)!r} is a run, not a sweep: deepmaxq eval {sweep_dir} scores it")
        raise RunDirError(f"{str(sweep_dir)!r} holds no finished runs (no <name>__seed<k>/summary.json)")
    rank = {n: i for i, n in enumerate(order or [])}
    dirs.sort(key=lambda d: (rank.get(d.name, len(rank)), d.name))
    groups: dict[str, list] = {}
    for d in dirs:
        try:
            summary = json.loads((d / "summary.json").read_text())
        except json.JSONDecodeError:
            raise RunDirError(f"{str(d / 'summary.json')!r} is not valid JSON") from None
        groups.setdefault(SEED_RE.sub("", d.name), []).append((int(SEED_RE.search(d.name).group(1)), d, summary))
    for group, runs in groups.items():
        _check_seeds_of_one_config(group, [d for _, d, _ in runs])
    return groups


def _check_seeds_of_one_config(group: str, dirs: list[Path]) -> None:
    """A group's runs are averaged as seeds of one config: RunDirError naming the keys where two
    of them differ (runs without a readable ``config.yaml`` are not checked)."""
    configs = [(d, cfg) for d in dirs if (cfg := saved_config(d / "config.yaml")) is not None]
    for d, cfg in configs[1:]:
        if changed := config_diff(configs[0][1], cfg, skip=("seed",)):
            raise RunDirError(
                f"runs {configs[0][0].name!r} and {d.name!r} are one group ({group!r}) but differ in "
                f"{', '.join(changed[:5])}: averaged as seeds they would mix two configs; compare them from "
                "separate directories"
            )


def constant_fields(groups: dict[str, list]) -> dict[str, float]:
    """The numeric ``eval`` fields with one value in every run of the sweep (at least 2 runs):
    field -> that value. They describe the setup, not a difference between runs."""
    evals = [r[2].get("eval") or {} for runs in groups.values() for r in runs]
    if len(evals) < 2:
        return {}
    first = evals[0]
    return {k: v for k, v in first.items() if _num(v) and all(_num(ev.get(k)) and ev[k] == v for ev in evals)}


def table(groups: dict[str, list], skip=()) -> list[Row]:
    """Mean, std and (4 seeds or more) bootstrap CI of every numeric ``eval`` metric per group
    (plus throughput/bound), except the fields in ``skip``."""
    rows = []
    for group, runs in groups.items():
        evals = [r[2].get("eval") or {} for r in runs]
        metrics = []
        for ev in evals:
            metrics += [k for k, v in ev.items() if _num(v) and k not in metrics]
        series = {m: [ev[m] for ev in evals if _num(ev.get(m))] for m in metrics}
        if "throughput" in metrics and "capacity_bound" in metrics:
            series["throughput/bound"] = [
                ev["throughput"] / ev["capacity_bound"] for ev in evals
                if _num(ev.get("throughput")) and _num(ev.get("capacity_bound")) and ev["capacity_bound"] > 0
            ]
        for m, xs in series.items():
            if not xs or m in skip:
                continue
            x = np.asarray(xs, dtype=float)
            lo, hi = bootstrap_ci(x) if len(x) >= MIN_CI_SEEDS else (None, None)
            rows.append(Row(group, m, len(x), float(x.mean()), float(x.std(ddof=1)) if len(x) > 1 else 0.0, lo, hi))
    return rows


def _fmt(v: float) -> str:
    return f"{v:.4g}" if abs(v) < 1e5 else f"{v:.4e}"


def _ci(r: Row) -> str:
    if r.ci_low is None:
        return f"n/a ({r.n} seed{'s' if r.n != 1 else ''})"
    return f"[{_fmt(r.ci_low)}, {_fmt(r.ci_high)}]"


def constant_line(constant: dict[str, float]) -> str:
    """The line under the table naming the fields with one value in every run ("" if none)."""
    if not constant:
        return ""
    return "Same in every run (not tabulated): " + ", ".join(f"{k} = {_fmt(v)}" for k, v in sorted(constant.items()))


def markdown(rows: list[Row], constant: dict[str, float] | None = None) -> str:
    """The rows as a markdown table (``compare.md``), then the constant fields' line."""
    lines = ["| group | metric | seeds | mean ± std | 95 % bootstrap CI |", "|---|---|---:|---|---|"]
    for r in rows:
        lines.append(f"| {r.group} | {r.metric} | {r.n} | {_fmt(r.mean)} ± {_fmt(r.std)} | {_ci(r)} |")
    if constant:
        lines += ["", constant_line(constant)]
    return "\n".join(lines) + "\n"


def text_table(rows: list[Row], constant: dict[str, float] | None = None) -> str:
    """The rows as an aligned plain-text table (what ``deepmaxq compare`` prints)."""
    cells = [["group", "metric", "seeds", "mean ± std", "95% CI"]]
    cells += [[r.group, r.metric, str(r.n), f"{_fmt(r.mean)} ± {_fmt(r.std)}", _ci(r)] for r in rows]
    w = [max(len(c[i]) for c in cells) for i in range(5)]
    out = []
    for j, c in enumerate(cells):
        out.append("  ".join(s.ljust(w[i]) if i != 2 else s.rjust(w[i]) for i, s in enumerate(c)).rstrip())
        if j == 0:
            out.append("  ".join("-" * x for x in w))
    if constant:
        out.append(constant_line(constant))
    return "\n".join(out)


def write_csv(rows: list[Row], path: Path) -> None:
    """The rows as CSV (``compare.csv``; floats written exactly; no interval: empty cells)."""
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["group", "metric", "n", "mean", "std", "ci_low", "ci_high"])
        for r in rows:
            ci = ["", ""] if r.ci_low is None else [repr(r.ci_low), repr(r.ci_high)]
            w.writerow([r.group, r.metric, r.n, repr(r.mean), repr(r.std), *ci])


def _curves(run_dir: Path) -> list[dict]:
    p = run_dir / "metrics.jsonl"
    if not p.is_file():
        return []
    return [json.loads(x) for x in p.read_text().splitlines() if x.strip()]


def plot(groups: dict[str, list], out_dir: Path) -> list[Path]:
    """One PNG per metric of metrics.jsonl: per group the mean over seeds and a min-max band
    (none for a metric with one value in every row of every run)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    data = {g: [_curves(d) for _, d, _ in runs] for g, runs in groups.items()}
    xkey = None
    for curves in data.values():
        for rows in curves:
            if rows:
                xkey = "steps" if "steps" in rows[0] else "sim_time" if "sim_time" in rows[0] else None
                break
        if xkey:
            break
    if xkey is None:
        return []
    metrics: list[str] = []
    values: dict[str, set] = {}
    for curves in data.values():
        for rows in curves:
            for r in rows:
                metrics += [k for k, v in r.items() if _num(v) and k not in NOT_CURVES and k not in metrics
                            and not k.startswith(NOT_CURVE_PREFIXES)]
                for k, v in r.items():
                    values.setdefault(k, set()).add(v if _num(v) else None)
    metrics = [m for m in metrics if len(values[m]) > 1]  # a flat line says nothing
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for m in metrics:
        ax = plt.figure(figsize=(7, 4.2)).gca()
        any_line = False
        for g, curves in data.items():
            curves = [[r for r in rows if _num(r.get(m)) and _num(r.get(xkey))] for rows in curves]
            curves = [c for c in curves if c]
            if not curves:
                continue
            n = min(len(c) for c in curves)  # align on the shortest curve
            x = np.array([r[xkey] for r in curves[0][:n]], dtype=float)
            y = np.array([[r[m] for r in c[:n]] for c in curves], dtype=float)
            line = ax.plot(x, y.mean(axis=0), label=f"{g} (n={len(curves)})")[0]
            ax.fill_between(x, y.min(axis=0), y.max(axis=0), alpha=0.2, color=line.get_color())
            any_line = True
        if any_line:
            ax.set_xlabel(xkey)
            ax.set_ylabel(m)
            ax.set_title(f"{m}: mean over seeds, band = min..max")
            ax.legend(fontsize=7)
            ax.figure.tight_layout()
            path = out_dir / (re.sub(r"[^A-Za-z0-9._-]", "_", m) + ".png")
            ax.figure.savefig(path, dpi=100)
            written.append(path)
        plt.close(ax.figure)
    return written


def compare(sweep_dir: str | Path, plots: bool = True) -> dict:
    """Write compare.md, compare.csv (and plots/) in the sweep dir; returns the rows and paths."""
    sweep_dir = Path(sweep_dir)
    groups = load_runs(sweep_dir)
    constant = constant_fields(groups)
    rows = table(groups, skip=constant)
    if not rows:  # every field the same in every run (all at the optimum, say): tabulate them, so the groups show
        constant, rows = {}, table(groups)
    md, cs = sweep_dir / "compare.md", sweep_dir / "compare.csv"
    md.write_text(f"# {sweep_dir.name}\n\n" + markdown(rows, constant))
    write_csv(rows, cs)
    pngs = plot(groups, sweep_dir / "plots") if plots else []
    return {"rows": rows, "constant": constant, "text": text_table(rows, constant), "markdown": md, "csv": cs,
            "plots": pngs}
