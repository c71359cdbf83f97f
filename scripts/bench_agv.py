"""Benchmark the AGV simulator against the same model written with SimPy, and tabulate the rules.

    python scripts/bench_agv.py                 # speed: ours vs SimPy under FCFS, + a 10^6 s run
    python scripts/bench_agv.py --rules         # each rule's throughput, fast and slow, 5 seeds
    python scripts/bench_agv.py --quick         # a smaller speed run (smoke test)

Speed is measured side by side in one process: for each engine and each driving mode, the
median over ``--repeats`` runs of ``--horizon`` simulated seconds under FCFS (same config, same
seeds). Two driving modes:

- ``macro``: each trip is one event (``goto`` in AGVSim, one ``timeout`` in SimPy) -- how a SimPy
  modeller would write it, and how the rules and the 10^6 s target run;
- ``primitive``: one event per cell moved (the learners' path through ``AGVSim.step``).

"Decisions" are AGV action starts (moves/trips, loads, unloads, waits) in both engines. Our
simulator does strictly more work per decision than the SimPy model (it builds the agent's
observation tuple, its action mask, tau, the discount and the reward for every Decision),
so the comparison is conservative.

The SimPy model below is the model of ``envs/agv/sim.py``: the same layout, distributions
(drawn in blocks from one seeded numpy Generator), buffer/claim/wait semantics, and the same
FCFS ``select`` function from ``envs/agv/rules.py``. Its throughput is printed next to ours
as a check that it is the same model: with the same seed the two runs deliver the same number
of assemblies to within one or two in 20,000 s (they differ only in that our clock rounds every
random duration to the microsecond; tests/test_agv_bench.py checks it).
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
from collections import deque

import numpy as np

from deepmaxq.envs.agv.bound import capacity_bound
from deepmaxq.envs.agv.config import N_TYPES, AGVConfig
from deepmaxq.envs.agv.layout import LAYOUT
from deepmaxq.envs.agv.rules import Claims, RuleDriver, compare_rules, markdown_table, rule_code, run_rule, select
from deepmaxq.envs.agv.sim import AGVSim

try:
    import simpy
except ImportError:  # pragma: no cover
    simpy = None

_BLOCK = 512


class SimpyShop:
    """The AGV shop under a dispatching rule, written in SimPy (processes + timeouts + events)."""

    def __init__(self, config: AGVConfig, seed: int, rule: str = "fcfs", macro: bool = True):
        self.env = env = simpy.Environment()
        self.c = config
        self.rng = np.random.default_rng(seed)
        self.code = rule_code(rule)
        self.macro = macro
        self.cap = config.buffer_capacity
        self.whcap = config.warehouse_capacity
        self.lo, self.hi = config.interarrival_bounds
        self.mix = np.asarray(config.part_mix)
        self.wh_items = [0] * N_TYPES
        self.wh_out = [0] * N_TYPES
        self.wh_times = [deque() for _ in range(N_TYPES)]
        self.in_items = [0] * N_TYPES
        self.in_inc = [0] * N_TYPES
        self.out_items = [0] * N_TYPES
        self.out_res = [0] * N_TYPES
        self.out_times = [deque() for _ in range(N_TYPES)]
        self.delivered = 0
        self.lost = 0
        self.decisions = 0
        self.claims = Claims()
        self.changed = env.event()
        self.machine_wake = [env.event() for _ in range(N_TYPES)]
        self._gaps: list[float] = []
        self._types: list[int] = []
        self._k = 0
        self._asm = [[] for _ in range(N_TYPES)]
        self._ak = [0] * N_TYPES
        env.process(self.arrivals())
        for i in range(N_TYPES):
            env.process(self.machine(i))
        for j in range(config.n_agvs):
            env.process(self.agv(j))

    # -- random streams (blocks, as in AGVSim)
    def _pair(self):
        k = self._k
        if k >= len(self._gaps):
            self._gaps = self.rng.uniform(self.lo, self.hi, _BLOCK).tolist()
            self._types = self.rng.choice(N_TYPES, size=_BLOCK, p=self.mix).tolist()
            k = 0
        self._k = k + 1
        return self._gaps[k], self._types[k]

    def _assembly(self, i):
        k = self._ak[i]
        if k >= len(self._asm[i]):
            x = self.rng.normal(self.c.assembly_mean[i], math.sqrt(self.c.assembly_var[i]), _BLOCK)
            self._asm[i] = np.maximum(x, self.c.assembly_min).tolist()
            k = 0
        self._ak[i] = k + 1
        return self._asm[i][k]

    # -- signalling
    def notify(self):
        ev, self.changed = self.changed, self.env.event()
        ev.succeed()

    def poke(self, i):
        ev = self.machine_wake[i]
        if not ev.triggered:
            ev.succeed()

    # -- processes
    def arrivals(self):
        env = self.env
        while True:
            gap, i = self._pair()
            yield env.timeout(gap)
            if self.wh_items[i] + self.wh_out[i] >= self.whcap:
                self.lost += 1
                continue
            self.wh_items[i] += 1
            self.wh_times[i].append(env.now)
            if self.wh_items[i] == 1:
                self.notify()

    def machine(self, i):
        env = self.env
        while True:
            while not (self.in_items[i] and self.out_items[i] + self.out_res[i] < self.cap):
                self.machine_wake[i] = env.event()
                yield self.machine_wake[i]
            self.in_items[i] -= 1
            self.notify()
            yield env.timeout(self._assembly(i))
            self.out_items[i] += 1
            self.out_times[i].append(env.now)
            self.notify()

    def drive(self, loc, dest):
        tt = self.c.travel_time
        if self.macro:
            self.decisions += 1
            yield self.env.timeout(LAYOUT.dist[loc][dest] * tt)
            return
        fwd, br, nxt = LAYOUT.forward, LAYOUT.branch, LAYOUT.next_move
        while loc != dest:
            self.decisions += 1
            loc = br[loc] if nxt[loc][dest] else fwd[loc]
            yield self.env.timeout(tt)

    def agv(self, j):
        env, c, cl = self.env, self.c, self.claims
        LD, UD, drop, pick, dist = LAYOUT.LD, LAYOUT.UD, LAYOUT.drop, LAYOUT.pick, LAYOUT.dist
        loc = LD
        while True:
            p = select(self.code, self, self.cap, loc, cl, dist, LD, pick)
            if p < 0:
                self.decisions += 1
                yield self.changed | env.timeout(c.wait_time)
                continue
            if p < N_TYPES:
                i = p
                cl.part[i] += 1
                cl.slot[i] += 1
                if loc != LD:
                    yield from self.drive(loc, LD)
                    loc = LD
                cl.part[i] -= 1
                self.wh_items[i] -= 1
                self.wh_out[i] += 1
                self.wh_times[i].popleft()
                if self.wh_items[i] == 0:
                    self.notify()
                self.decisions += 1
                yield env.timeout(c.load_time)
                self.wh_out[i] -= 1
                yield from self.drive(loc, drop[i])
                loc = drop[i]
                cl.slot[i] -= 1
                self.in_inc[i] += 1
                self.notify()
                self.decisions += 1
                yield env.timeout(c.unload_time)
                self.in_inc[i] -= 1
                self.in_items[i] += 1
                self.poke(i)
            else:
                i = p - N_TYPES
                cl.asm[i] += 1
                if loc != pick[i]:
                    yield from self.drive(loc, pick[i])
                    loc = pick[i]
                cl.asm[i] -= 1
                self.out_items[i] -= 1
                self.out_res[i] += 1
                self.out_times[i].popleft()
                self.notify()
                self.decisions += 1
                yield env.timeout(c.load_time)
                self.out_res[i] -= 1
                self.poke(i)
                yield from self.drive(loc, UD)
                loc = UD
                self.decisions += 1
                yield env.timeout(c.unload_time)
                self.delivered += 1

    def run(self, horizon: float):
        self.env.run(until=horizon)
        return self


# ----------------------------------------------------------------------------- measurements
def run_ours(cfg, seed, horizon, macro, fast=True):
    """Our simulator under FCFS: ``fast`` = AGVSim.run_policy, else Decision by Decision via step()."""
    sim = AGVSim(cfg, seed, horizon=horizon)
    drv = RuleDriver(sim, "fcfs", macro)
    w0, c0 = time.perf_counter(), time.process_time()
    run_rule(sim, "fcfs", macro, drv, fast=fast)
    return time.perf_counter() - w0, time.process_time() - c0, sim.n_decisions, sim.delivered / horizon


def run_simpy(cfg, seed, horizon, macro):
    shop = SimpyShop(cfg, seed, "fcfs", macro)
    w0, c0 = time.perf_counter(), time.process_time()
    shop.run(horizon)
    return time.perf_counter() - w0, time.process_time() - c0, shop.decisions, shop.delivered / horizon


ENGINES = (
    ("AGVSim.run_policy", lambda c, s, h, m: run_ours(c, s, h, m, fast=True)),
    ("AGVSim.step (Decisions)", lambda c, s, h, m: run_ours(c, s, h, m, fast=False)),
    ("SimPy", run_simpy),
)


def speed(args) -> None:
    cfg = AGVConfig(regime=args.regime)
    print(f"# AGV simulator speed: FCFS, regime {args.regime!r}, {cfg.n_agvs} AGVs, horizon {args.horizon:g} s, "
          f"median of {args.repeats} runs (seeds 0..{args.repeats - 1}, engines interleaved per seed), one core\n")
    print(f"python {sys.version.split()[0]}, numpy {np.__version__}, simpy {getattr(simpy, '__version__', '?')}\n")
    print("| trips | engine | sim s / wall s | decisions / wall s | sim s / CPU s | throughput (/s) "
          "| speed-up vs SimPy (wall, CPU) |")
    print("|---|---|---|---|---|---|---|")
    for macro in (True, False):
        mode = "macro" if macro else "primitive"
        raw = {name: [] for name, _ in ENGINES}
        for s in range(args.repeats):
            for name, fn in ENGINES:
                raw[name].append(fn(cfg, s, args.horizon, macro))
        med = {}
        for name, rows in raw.items():
            wall = statistics.median(r[0] for r in rows)
            cpu = statistics.median(r[1] for r in rows)
            dec = statistics.median(r[2] / r[0] for r in rows)
            tp = statistics.mean(r[3] for r in rows)
            med[name] = (wall, cpu, dec, tp)
        sw, sc = med["SimPy"][0], med["SimPy"][1]
        for name, (wall, cpu, dec, tp) in med.items():
            up = "1x" if name == "SimPy" else f"**{sw / wall:.1f}x**, {sc / cpu:.1f}x"
            print(f"| {mode} | {name} | {args.horizon / wall:,.0f} | {dec:,.0f} | {args.horizon / cpu:,.0f} | {tp:.4f} | {up} |")
    print()
    if args.long > 0:
        w, c, n, tp = run_ours(cfg, 0, args.long, True)
        print(f"{args.long:g} simulated seconds under FCFS (AGVSim.run_policy, macro trips, regime {args.regime!r}): "
              f"{w:.1f} s wall ({c:.1f} s CPU), {n:,} decisions, throughput {tp:.4f}/s (bound {capacity_bound(cfg):.4f}/s)")
        w, c, n, tp = run_ours(cfg, 0, args.long / 10, True, fast=False)
        print(f"{args.long / 10:g} simulated seconds through AGVSim.step (Decisions built): {w:.1f} s wall ({c:.1f} s CPU), "
              f"{n / w:,.0f} decisions/s")


def rules(args) -> None:
    seeds = tuple(range(args.seeds))
    rows = compare_rules(("fast", "slow"), seeds, args.horizon)
    print(markdown_table(rows, args.horizon, len(seeds)))


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rules", action="store_true", help="tabulate the rules' throughput instead of timing")
    ap.add_argument("--quick", action="store_true", help="short speed run (smoke test)")
    ap.add_argument("--regime", default="fast", choices=["fast", "slow"])
    ap.add_argument("--horizon", type=float, default=None, help="simulated seconds per run")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--seeds", type=int, default=5, help="seeds per rule and regime (--rules)")
    ap.add_argument("--long", type=float, default=1e6, help="length of the single long FCFS run (0: skip)")
    args = ap.parse_args(argv)
    if args.rules:
        args.horizon = args.horizon or 20_000.0
        rules(args)
        return
    if simpy is None:
        raise SystemExit("bench_agv.py needs simpy (pip install simpy, or the project's dev extra)")
    if args.quick:
        args.horizon = args.horizon or 2_000.0
        args.repeats = min(args.repeats, 3)
        args.long = 0
    args.horizon = args.horizon or 20_000.0
    speed(args)


if __name__ == "__main__":
    main()
