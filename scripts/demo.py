"""`make demo`: train MAXQ-Q and flat Q on Taxi-v4 and print the result table.

The AGV demo (cooperative MAXQ against the dispatching rules) replaces this once the
cooperative learner reaches the rules on the AGV task (issue 9).
"""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

from deepmaxq.experiments.config import load_config
from deepmaxq.experiments.run import train

ROOT = Path(__file__).resolve().parent.parent


def main() -> None:
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name in ("taxi_maxq", "taxi_flat_q"):
            cfg = load_config(ROOT / "configs" / f"{name}.yaml", ["logger.tensorboard=false"])
            s = train(cfg, Path(tmp) / name, progress=True)
            first = None
            for line in (Path(tmp) / name / "metrics.jsonl").read_text().splitlines():
                row = json.loads(line)
                # every greedy return <= V*(s), so a mean equal to the optimum means optimal everywhere
                if first is None and abs(row["mean_return"] - 7.93) < 1e-9:
                    first = row["steps"]
            rows.append((name, s["primitive_steps"], s["eval"]["mean_return"], first, s["values_stored"], s["wall_s"]))
    print()
    print("| config | budget (steps) | greedy mean return (optimum 7.93) | first eval at the optimum | values stored | wall s |")
    print("|---|---|---|---|---|---|")
    for name, steps, ret, first, vals, wall in rows:
        print(f"| {name} | {steps} | {ret:.2f} | {first if first else 'not reached'} | {vals} | {wall:.1f} |")


if __name__ == "__main__":
    main()
