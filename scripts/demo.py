"""`make demo`: a short cooperative-MAXQ AGV run against the dispatching rules, and Taxi.

1. Trains cooperative multi-agent MAXQ on the AGV task (4 AGVs, the paper's parameters,
   fast travel) for a short budget, then prints its greedy throughput beside FCFS, HQF, NSF
   and the capacity bound, all on the same evaluation horizon, and writes the learning curve
   to ``runs/demo/agv_learning_curve.png``.
2. Trains MAXQ-Q and flat Q on gymnasium Taxi-v4 and prints steps to the optimum.

A progress bar shows while training when stderr is a terminal. ``--quick``: a few seconds,
to see that it runs (short budgets; the numbers mean little).
"""

from __future__ import annotations

import argparse
import json
import shutil
import textwrap
from pathlib import Path

from deepmaxq.experiments.config import load_config
from deepmaxq.experiments.run import train

ROOT = Path(__file__).resolve().parent.parent


def _rows(run_dir: Path) -> list[dict]:
    return [json.loads(x) for x in (run_dir / "metrics.jsonl").read_text().splitlines()]


#: The rules and the bound lie within a hair of one another (FCFS and HQF can be equal): each
#: is drawn with the same dash period at its own phase, so where they overlap the line shows
#: every colour in turn, and the legend and the labels name each.
LINES = {"FCFS": ("tab:green", (0, (3, 9))), "HQF": ("tab:purple", (3, (3, 9))), "NSF": ("tab:red", (6, (3, 9))),
         "capacity bound": ("black", (9, (3, 9)))}


def agv(out: Path, sim_time: float, horizon: float) -> None:
    run_dir = out / "agv_coop"
    cfg = load_config(
        ROOT / "configs" / "agv_coop.yaml",
        [f"budget.sim_time={sim_time}", f"eval.every={sim_time / 10}", f"eval.horizon={horizon}", "logger.tensorboard=false"],
    )
    s = train(cfg, run_dir)  # a progress bar only on a terminal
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

    rows = _rows(run_dir)
    png = out / "agv_learning_curve.png"
    plot_learning_curve(rows, table[1:], bound, sim_time / 10, horizon, png)
    print(f"learning curve: {png}")


def plot_learning_curve(rows: list[dict], rules: list[tuple], bound: float, window: float, horizon: float,
                        png: Path) -> None:
    """The greedy and the while-learning throughput over training, each rule as its own line,
    the bound last, a zoom on the top band, and why the while-learning curve may pass the bound."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = [r["sim_time"] for r in rows]
    greedy = [r["throughput"] for r in rows]
    online = [r["online_throughput"] for r in rows]
    levels = [(name, tp) for name, tp, _ in rules] + [("capacity bound", bound)]
    fig, ax = plt.subplots(figsize=(8.4, 6.6))

    def draw(a, lw):
        a.plot(t, greedy, "o-", color="tab:blue", lw=lw, ms=6, zorder=4,
               label=f"coop MAXQ, greedy (each point: a fresh {horizon:g} s run)")
        a.plot(t, online, "s:", color="tab:orange", lw=lw * 0.8, ms=4, zorder=4,
               label=f"coop MAXQ while learning (deliveries in each {window:g} s window)")
        for name, tp in levels:  # the bound last
            colour, dash = LINES[name]
            a.axhline(tp, color=colour, ls=dash, lw=2.2, zorder=3,
                      label=f"{name}: {tp:.4f}" if name == "capacity bound" else f"{name} rule: {tp:.4f}")

    draw(ax, 2.0)
    top = max(bound, *greedy, *online)
    ax.set_ylim(0, top * 1.32)
    # labels stacked above the lines (they are too close to label on them), lowest value lowest
    for k, (name, tp) in enumerate(sorted(levels, key=lambda x: x[1])):
        ax.text(t[0], bound + top * (0.05 + 0.055 * k), f"{name} {tp:.4f}", color=LINES[name][0], fontsize=8.5)
    ax.set_xlabel("simulated training time (s)")
    ax.set_ylabel("throughput (assemblies / s)")
    ax.set_title("Cooperative MAXQ on the AGV task (fast travel, 4 AGVs)\nagainst the dispatching rules and the capacity bound")

    values = [tp for _, tp in levels]
    if max(values) - min(values) < 0.03 * top:  # their lines overlap: a zoom on their band
        zoom = ax.inset_axes((0.42, 0.08, 0.55, 0.42))
        draw(zoom, 1.4)
        late = [y for y in greedy if y >= min(values) - 0.01 * bound]  # the greedy points that reach the band
        lo, hi = min(values + late), max(values + late)
        pad = max(0.3 * (hi - lo), 0.001 * bound)
        zoom.set_ylim(lo - pad, hi + pad)
        first = next((x for x, y in zip(t, greedy) if y >= lo - pad), t[0])
        zoom.set_xlim(first - window / 2, t[-1] + window / 2)
        zoom.tick_params(labelsize=7)
        zoom.set_title("zoom: the rules and the bound (orange points off this scale)", fontsize=8)
        ax.indicate_inset_zoom(zoom, edgecolor="gray")

    from matplotlib.lines import Line2D

    handles, labels = ax.get_legend_handles_labels()
    # plain dashes in the legend: a phased pattern can fall blank over a legend's short sample
    handles[2:] = [Line2D([], [], color=h.get_color(), ls=(0, (4, 2)), lw=2.2) for h in handles[2:]]
    ax.legend(handles, labels, loc="upper center", bbox_to_anchor=(0.5, -0.1), ncol=2, fontsize=8, frameon=False)
    note = (f"Why the orange curve can pass the bound: the bound is a long-run rate (the machines' mean assembly "
            f"rates and the mean arrival rate), while each orange point counts the deliveries in one {window:g} s "
            "window of the one long training run. Random assembly times and arrivals, and assemblies finished and "
            "queued in the buffers before the window began, can make one window deliver more than the bound allows "
            "on average. Each blue point is a fresh run from an empty shop.")
    fig.text(0.01, 0.01, textwrap.fill(note, 140), fontsize=7.5, va="bottom", color="dimgray")
    fig.tight_layout(rect=(0, 0.09, 1, 1))
    fig.savefig(png, dpi=110)
    plt.close(fig)


def taxi(out: Path, steps: int | None = None) -> None:
    rows = []
    for name in ("taxi_maxq", "taxi_flat_q"):
        budget = [f"budget.steps={steps}", f"eval.every={steps}"] if steps else []
        cfg = load_config(ROOT / "configs" / f"{name}.yaml", ["logger.tensorboard=false", *budget])
        s = train(cfg, out / name)
        # every greedy return is <= V*(s), so a mean equal to the optimum means optimal everywhere
        first = next((r["steps"] for r in _rows(out / name) if abs(r["mean_return"] - 7.93) < 1e-9), None)
        rows.append((name, s["primitive_steps"], s["eval"]["mean_return"], first, s["values_stored"]))
    print("\nTaxi-v4, gamma = 1 (optimum: 7.93 mean over the 300 start states)")
    print("| config | budget (steps) | greedy mean return | first evaluation at the optimum | values stored |")
    print("|---|---|---|---|---|")
    for name, steps, ret, first, vals in rows:
        print(f"| {name} | {steps} | {ret:.2f} | {int(first) if first else 'not reached'} | {vals} |")


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="runs/demo")
    ap.add_argument("--sim-time", type=float, default=15000.0, help="AGV training budget (simulated s)")
    ap.add_argument("--horizon", type=float, default=5000.0, help="AGV evaluation horizon (simulated s)")
    ap.add_argument("--quick", action="store_true",
                    help="seconds, not a minute: AGV 1,500 s trained / 500 s evaluated, Taxi 3,000 steps")
    args = ap.parse_args(argv)
    if args.quick:
        args.sim_time, args.horizon = 1500.0, 500.0
    out = Path(args.out)
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir(parents=True)
    agv(out, args.sim_time, args.horizon)
    taxi(out, 3000 if args.quick else None)


if __name__ == "__main__":
    main()
