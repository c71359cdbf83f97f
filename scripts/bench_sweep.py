"""Sweep speed-up: the same 2-config x N-seed Taxi sweep on 1 worker and on W workers.

    python scripts/bench_sweep.py                       # 5 seeds, 20k steps, 1 vs 2 workers
    python scripts/bench_sweep.py --ray                 # and the same sweep on local Ray
    python scripts/bench_sweep.py --steps 5000 --seeds 2  # quicker
    python scripts/bench_sweep.py --repeat 3            # 3 interleaved tries: best and median

1 worker = the runs one after another in this process; W workers = the process pool. Each
sweep goes to a fresh directory. Prints the wall times side by side, the speed-up, and
whether the summaries are identical (all fields but the wall-clock ones). Also prints this
machine's own parallel efficiency (a pure-Python loop in 1 vs W processes), the ceiling any
process pool can reach on it.
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import shutil
import statistics
import tempfile
import time
from pathlib import Path

from deepmaxq.experiments.sweep import sweep

ROOT = Path(__file__).resolve().parent.parent
CONFIGS = [ROOT / "configs" / "taxi_maxq.yaml", ROOT / "configs" / "taxi_flat_q.yaml"]
WALL = ("wall_s", "train_steps_per_s")


def _spin(_=None) -> float:
    t = time.perf_counter()
    s = 0
    for i in range(20_000_000):
        s += i
    return time.perf_counter() - t


def machine_ceiling(workers: int) -> float:
    one = _spin()
    t = time.perf_counter()
    with multiprocessing.get_context("spawn").Pool(workers) as p:
        p.map(_spin, range(workers))
    return workers * one / (time.perf_counter() - t)


def _strip(summaries: dict) -> dict:
    return {n: {k: v for k, v in s.items() if k not in WALL} for n, s in summaries.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--steps", type=int, default=20000, help="budget.steps of every run")
    ap.add_argument("--every", type=int, default=5000, help="eval.every")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--repeat", type=int, default=1, help="best wall time of R interleaved tries")
    ap.add_argument("--ray", action="store_true", help="also run the sweep on a local Ray instance")
    args = ap.parse_args()
    grid = [f"budget.steps={args.steps}", f"eval.every={args.every}", "logger.tensorboard=false", "checkpoint.every=null"]
    tmp = Path(tempfile.mkdtemp(prefix="bench_sweep_"))
    quiet = dict(progress=False, log=lambda m: None)
    try:
        print(f"grid: {[c.name for c in CONFIGS]} x {args.seeds} seeds, {' '.join(grid)}")
        load0 = os.getloadavg()[0]
        ceiling = machine_ceiling(args.workers)
        seq = par = None
        ratios = []
        for k in range(args.repeat):  # interleaved, best of R: less at the mercy of other load
            s1 = sweep(CONFIGS, args.seeds, grid, out=tmp / f"seq{k}", workers=1, **quiet)
            p1 = sweep(CONFIGS, args.seeds, grid, out=tmp / f"par{k}", workers=args.workers, **quiet)
            ratios.append(s1.wall_s / p1.wall_s)
            print(f"try {k + 1}: 1 worker {s1.wall_s:.1f}s, {args.workers} workers {p1.wall_s:.1f}s ({ratios[-1]:.2f}x)", flush=True)
            assert _strip(s1.summaries) == _strip(p1.summaries)
            seq = s1 if seq is None or s1.wall_s < seq.wall_s else seq
            par = p1 if par is None or p1.wall_s < par.wall_s else par
        rows = [("1 worker (in process, one after another)", seq), (f"{args.workers} workers (process pool)", par)]
        if args.ray:
            ray = sweep(CONFIGS, args.seeds, grid, out=tmp / "ray", workers=args.workers, backend="ray", **quiet)
            rows.append((f"{args.workers} workers (local Ray, incl. start-up)", ray))
        n = len(seq.summaries)
        print("\n| backend | runs | wall (s) | speed-up | summaries == 1 worker |\n|---|---:|---:|---:|---|")
        for label, r in rows:
            same = _strip(r.summaries) == _strip(seq.summaries)
            print(f"| {label} | {len(r.summaries)} | {r.wall_s:.1f} | {seq.wall_s / r.wall_s:.2f}x | {'identical' if same else 'DIFFER'} |")
            assert not r.failed and len(r.summaries) == n
        print(f"\n{os.cpu_count()} CPUs; load average (1 min) before: {load0:.2f}, after: {os.getloadavg()[0]:.2f}"
              " (other processes on the machine skew the speed-up)")
        print(f"speed-up per try, side by side: median {statistics.median(ratios):.2f}x (min {min(ratios):.2f}x, max {max(ratios):.2f}x)")
        print(f"this machine's ceiling for {args.workers} processes (pure-Python loop): {ceiling:.2f}x")
        print(f"pool efficiency vs that ceiling: {seq.wall_s / par.wall_s / ceiling:.0%}")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
