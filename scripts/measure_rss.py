"""Memory over a long run: resident set size (RSS) while ``deepmaxq train`` runs a config for
``--factor`` times its default budget (issue 7: memory stays flat; replay buffers bounded).

Samples RSS from /proc/self/statm every ``--interval`` seconds in a background thread and
prints RSS at the start of training, after the first tenth of the run (tables warm) and at
the end, plus the growth over the last 90 %. Example::

    python scripts/measure_rss.py configs/taxi_maxq.yaml --factor 10
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from deepmaxq.experiments import run  # noqa: E402
from deepmaxq.experiments.config import load_config  # noqa: E402
from deepmaxq.domain import get_domain  # noqa: E402

PAGE = os.sysconf("SC_PAGE_SIZE")


def rss_mib() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * PAGE / 2**20


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("config")
    ap.add_argument("overrides", nargs="*")
    ap.add_argument("--factor", type=float, default=10.0, help="budget multiple of the config's own")
    ap.add_argument("--interval", type=float, default=0.5)
    args = ap.parse_args()
    cfg = load_config(args.config, args.overrides)
    key = get_domain(cfg.env.id).budget
    budget = getattr(cfg.budget, key) * args.factor
    cfg = load_config(args.config, [*args.overrides, f"budget.{key}={budget}", "logger.tensorboard=false",
                                    f"eval.every={budget / 10}"])
    samples: list[tuple[float, float]] = []
    stop = threading.Event()

    def sample() -> None:
        t0 = time.perf_counter()
        while not stop.is_set():
            samples.append((time.perf_counter() - t0, rss_mib()))
            stop.wait(args.interval)

    start = rss_mib()
    th = threading.Thread(target=sample, daemon=True)
    th.start()
    with tempfile.TemporaryDirectory() as d:
        summary = run.train(cfg, Path(d) / "run", progress=False)
    stop.set()
    th.join()
    end = samples[-1][1]
    total = samples[-1][0]
    warm = next(r for t, r in samples if t >= total / 10)
    print(json.dumps({
        "config": args.config, key: budget, "wall_s": round(total, 1),
        "rss_start_mib": round(start, 1), "rss_after_10pct_mib": round(warm, 1), "rss_end_mib": round(end, 1),
        "rss_peak_mib": round(max(r for _, r in samples), 1),
        "growth_last_90pct_mib": round(end - warm, 1), "values_stored": summary.get("values_stored"),
    }, indent=2))


if __name__ == "__main__":
    main()
