"""Memory over a long run: resident set size (RSS) while ``deepmaxq train`` runs a config for
``--factor`` times its default budget (issue 7: memory stays flat; replay buffers bounded).

Samples RSS from /proc/self/statm every ``--interval`` seconds in a background thread and
prints RSS at the start of training, after the first tenth of the run (tables warm) and at
the end, plus the growth over the last 90 %; and the cost of a primitive step in the first
and the last tenth (training wall time per agent-0 primitive step, from the run's own
metrics rows: evaluations excluded), which a growing memo or buffer would also show. For a
neural learner also the MiB its backends' arrays hold at the end (``NeuralBackend.memory_bytes``,
summed over agents: the replay storage is preallocated, so that figure is its size at
capacity) and its per-state memos' entries against their bound. Example::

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
    ap.add_argument("--memo-limit", type=int, default=None,
                    help="entries of each per-state memo of a neural learner (deepmaxq.learners.neural_maxq.MEMO_LIMIT)")
    args = ap.parse_args()
    if args.memo_limit is not None:
        from deepmaxq.learners import neural_maxq

        neural_maxq.MEMO_LIMIT = args.memo_limit
    cfg = load_config(args.config, args.overrides)
    backends = []  # every NeuralBackend the run builds (memory_bytes at the end)
    if cfg.mode == "neural":
        from deepmaxq.learners import neural_maxq

        init = neural_maxq.NeuralBackend.__init__

        def record(self, *a, **kw):
            init(self, *a, **kw)
            backends.append(self)

        neural_maxq.NeuralBackend.__init__ = record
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
        rows = [json.loads(line) for line in (Path(d) / "run" / "metrics.jsonl").read_text().splitlines()]
        arrays, memos = {}, [0, 0]
        for back in {id(x): x for x in backends}.values():
            for k, n in back.memory_bytes().items():
                arrays[k] = arrays.get(k, 0) + n
            memos = [a + b for a, b in zip(memos, back.memo_entries())]
    stop.set()
    th.join()
    end = samples[-1][1]
    total = samples[-1][0]
    warm = next(r for t, r in samples if t >= total / 10)
    print(json.dumps({
        "config": args.config, key: budget, "memo_limit": args.memo_limit, "wall_s": round(total, 1),
        "rss_start_mib": round(start, 1), "rss_after_10pct_mib": round(warm, 1), "rss_end_mib": round(end, 1),
        "rss_peak_mib": round(max(r for _, r in samples), 1),
        "growth_last_90pct_mib": round(end - warm, 1), "values_stored": summary.get("values_stored"),
        **({"neural_arrays_mib": {k: round(n / 2**20, 1) for k, n in arrays.items()},
            "memo_entries": memos[0], "memo_entries_bound": memos[1]} if arrays else {}),
        **step_cost(rows, key),
    }, indent=2))


def step_cost(rows: list[dict], key: str) -> dict:
    """Training wall microseconds per primitive step (agent 0's, where the learner counts them)
    in each of the run's evaluation intervals (the first, the last, and all): the interval's budget units
    over its ``charts/steps_per_s`` is its training time."""
    tag = next((k for k in ("charts/primitive_steps", "charts/primitive_steps/agent0") if k in rows[0]), None)
    if tag is None or len(rows) < 2:
        return {}

    def cost(prev: dict, row: dict) -> float:
        seconds = (row[key] - prev.get(key, 0.0)) / row["charts/steps_per_s"]
        return round(1e6 * seconds / max(row[tag] - prev.get(tag, 0.0), 1.0), 1)

    every = [cost(prev, row) for prev, row in zip([{}] + rows[:-1], rows)]
    return {"us_per_step_first_10pct": every[0], "us_per_step_last_10pct": every[-1], "us_per_step_by_interval": every}


if __name__ == "__main__":
    main()
