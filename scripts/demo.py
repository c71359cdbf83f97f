"""`make demo`: a short cooperative-MAXQ AGV run against the dispatching rules, and Taxi.

1. Trains cooperative multi-agent MAXQ on the AGV task (4 AGVs, the paper's parameters,
   fast travel) for a short budget, then prints its greedy throughput beside FCFS, HQF, NSF
   and the capacity bound, all on the same evaluation horizon, and writes the learning curve
   to ``runs/demo/agv_learning_curve.png``.
2. Trains MAXQ-Q and flat Q on gymnasium Taxi-v4 and prints steps to the optimum.
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

from deepmaxq.experiments.config import load_config
from deepmaxq.experiments.run import train

ROOT = Path(__file__).resolve().parent.parent


def _rows(run_dir: Path) -> list[dict]:
    return [json.loads(x) for x in (run_dir / "metrics.jsonl").read_text().splitlines()]


def agv(out: Path, sim_time: float, horizon: float) -> None:
    run_dir = out / "agv_coop"
    cfg = load_config(
        ROOT / "configs" / "agv_coop.yaml",
        [f"budget.sim_time={sim_time}", f"eval.every={sim_time / 10}", f"eval.horizon={horizon}", "logger.tensorboard=false"],
    )
    s = train(cfg, run_dir, progress=True)
    table = [("coop MAXQ (greedy, learned)", s["eval"]["throughput"], s["eval"]["capacity_bound"])]
    for rule in ("fcfs", "hqf", "nsf"):
        rc = load_config(ROOT / "configs" / f"agv_{rule}.yaml", [f"budget.sim_time={horizon}", "logger.tensorboard=false"])
        r = train(rc, out / f"agv_{rule}", progress=False)
        table.append((rule.upper(), r["eval"]["throughput"], r["eval"]["capacity_bound"]))
    bound = table[0][2]
    print(f"\nAGV, fast travel, 4 AGVs: coop MAXQ trained {sim_time:g} simulated s; every row evaluated on {horizon:g} s")
    print("| policy | throughput (assemblies/s) | fraction of the capacity bound |")
    print("|---|---|---|")
    for name, tp, _ in table:
        print(f"| {name} | {tp:.4f} | {tp / bound:.2f} |")
    print(f"| capacity bound | {bound:.4f} | 1.00 |")

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = _rows(run_dir)
    t = [r["sim_time"] for r in rows]
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.plot(t, [r["throughput"] for r in rows], "o-", label="coop MAXQ, greedy")
    ax.plot(t, [r["online_throughput"] for r in rows], ":", label="coop MAXQ, while learning")
    for name, tp, _ in table[1:]:
        ax.axhline(tp, ls="--", lw=1, color="gray")
        ax.annotate(name, (t[0], tp), fontsize=8, va="bottom")
    ax.axhline(bound, color="black", lw=1, label="capacity bound")
    ax.set_xlabel("simulated time (s)")
    ax.set_ylabel("throughput (assemblies / s)")
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    png = out / "agv_learning_curve.png"
    fig.savefig(png, dpi=110)
    print(f"learning curve: {png}")


def taxi(out: Path) -> None:
    rows = []
    for name in ("taxi_maxq", "taxi_flat_q"):
        cfg = load_config(ROOT / "configs" / f"{name}.yaml", ["logger.tensorboard=false"])
        s = train(cfg, out / name, progress=True)
        # every greedy return is <= V*(s), so a mean equal to the optimum means optimal everywhere
        first = next((r["steps"] for r in _rows(out / name) if abs(r["mean_return"] - 7.93) < 1e-9), None)
        rows.append((name, s["primitive_steps"], s["eval"]["mean_return"], first, s["values_stored"]))
    print("\nTaxi-v4, gamma = 1 (optimum: 7.93 mean over the 300 start states)")
    print("| config | budget (steps) | greedy mean return | first evaluation at the optimum | values stored |")
    print("|---|---|---|---|---|")
    for name, steps, ret, first, vals in rows:
        print(f"| {name} | {steps} | {ret:.2f} | {int(first) if first else 'not reached'} | {vals} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="runs/demo")
    ap.add_argument("--sim-time", type=float, default=15000.0, help="AGV training budget (simulated s)")
    ap.add_argument("--horizon", type=float, default=5000.0, help="AGV evaluation horizon (simulated s)")
    args = ap.parse_args()
    out = Path(args.out)
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir(parents=True)
    agv(out, args.sim_time, args.horizon)
    taxi(out)


if __name__ == "__main__":
    main()
