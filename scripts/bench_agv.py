"""Benchmark the AGV simulator against the same model written with SimPy, and tabulate the rules.

    python scripts/bench_agv.py                 # speed: ours vs SimPy under FCFS, + a 10^6 s run
    python scripts/bench_agv.py --rules         # each rule's throughput, fast and slow, 5 seeds
    python scripts/bench_agv.py --quick         # a smaller speed run (smoke test)
    python scripts/bench_agv.py --factory8      # the rules on the 8-machine factory, 4..32 AGVs
    git show 6587330:envs/agv/sim.py > /tmp/sim_6587330.py
    python scripts/bench_agv.py --against /tmp/sim_6587330.py   # this sim.py vs that one

**Speed** is measured side by side in one process: for each seed 0..``--repeats``-1 the engines
run ``--horizon`` simulated seconds under FCFS back to back (same config, same seed), ``--inner``
times interleaved, and the fastest run of each engine counts (robust to load from other jobs);
the speed-up is SimPy's CPU time over ours on the same seed, reported as the median over the
seeds (min-max), with medians of the rates. Two driving modes:

- ``macro``: each trip is one event (``goto`` in AGVSim, one ``timeout`` in SimPy) -- how a SimPy
  modeller would write it, and how the rules and the 10^6 s target run;
- ``primitive``: one event per cell moved (the learners' moves).

Two ways to drive ours: ``AGVSim.run_policy`` (the policy gets agent, location, load; no
Decision objects) and ``AGVSim.step`` (a full Decision per decision: observation tuple, mask,
tau, discount, reward), which the SimPy model does not build.

**The same model.** ``SimpyShop`` below is the model of ``envs/agv/sim.py`` rendered as SimPy
processes: one arrival process, one process per machine, one per AGV; the same layout,
distributions (drawn in the same blocks from one seeded numpy Generator), stores, buffer,
claim and wait semantics, and the same decision points -- an AGV decides at time 0, after each
trip, load and unload, and when a wait ends (a change of the shared observation, or
``wait_time``), so "decisions" (AGV action starts: trips or cell moves, loads, unloads, waits)
are the same events in both engines. The policy is the same code: ``rules.select`` with the
same claims and the same "nothing to do until a store changes" cache (``version``) that
``RuleDriver`` keeps. The runs agree to within one or two assemblies per 2,000 s
(tests/test_agv_bench.py); they differ only in that our clock rounds every random duration to
the microsecond, and in the order of simultaneous events (SimPy: scheduling order, and a change
ends even a wait begun at that instant; ours: the arrival, machines, then AGVs by index, and a
change ends only waits begun earlier), which gives SimPy ~1 % more decisions.

``--factory8`` runs each rule on ``AGVConfig.factory8`` (congested, and without congestion for
comparison) for ``--fleets`` AGVs, ``--seeds`` seeds on the learners' evaluation streams
(``EVAL_SEED + seed``, what ``deepmaxq sweep configs/factory8_n16_congestion_<rule>.yaml
env.kwargs.n_agvs=4,8,16,32 --seeds 5`` scores), ``--horizon`` (default 5000) simulated seconds
each, with the capacity bound.

"Where the time goes" splits our run into the simulator and the FCFS policy (the run replayed
with the rule's recorded actions), and times a bare event loop of each engine (no model).
"""

from __future__ import annotations

import argparse
import heapq
import importlib.util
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
        self.version = 0  # +1 at every store change, as AGVSim.version
        self.nothing_at = -1  # version at which select found nothing (RuleDriver's cache)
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
            self.version += 1
            if self.wh_items[i] == 1:
                self.notify()

    def machine(self, i):
        env = self.env
        while True:
            while not (self.in_items[i] and self.out_items[i] + self.out_res[i] < self.cap):
                self.machine_wake[i] = env.event()
                yield self.machine_wake[i]
            self.in_items[i] -= 1
            self.version += 1
            self.notify()
            yield env.timeout(self._assembly(i))
            self.out_items[i] += 1
            self.out_times[i].append(env.now)
            self.version += 1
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
            if self.version == self.nothing_at:
                p = -1
            else:
                p = select(self.code, self, self.cap, loc, cl, dist, LD, pick)
                if p < 0:
                    self.nothing_at = self.version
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
                self.version += 1
                if self.wh_items[i] == 0:
                    self.notify()
                self.decisions += 1
                yield env.timeout(c.load_time)
                self.wh_out[i] -= 1
                self.version += 1
                yield from self.drive(loc, drop[i])
                loc = drop[i]
                cl.slot[i] -= 1
                self.in_inc[i] += 1
                self.version += 1
                self.notify()
                self.decisions += 1
                yield env.timeout(c.unload_time)
                self.in_inc[i] -= 1
                self.in_items[i] += 1
                self.version += 1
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
                self.version += 1
                self.notify()
                self.decisions += 1
                yield env.timeout(c.load_time)
                self.out_res[i] -= 1
                self.version += 1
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
    """Our simulator under FCFS: ``fast`` = AGVSim.run_policy, else Decision by Decision via step().
    Returns (wall s, CPU s, decisions, throughput)."""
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


def policy_share(cfg, seed, horizon, macro, repeats=3):
    """CPU µs per decision of (simulator, FCFS policy) in AGVSim.run_policy: the run timed
    with the rule, then again replaying the rule's recorded actions (the simulator alone)."""
    sim = AGVSim(cfg, seed, horizon=horizon)
    sim.reset()
    drv = RuleDriver(sim, "fcfs", macro)
    actions = []

    def recording(j, loc, ld):
        a = drv.decide(j, loc, ld)
        actions.append(a)
        return a

    sim.run_policy(recording)

    def timed(make_decide):
        s = AGVSim(cfg, seed, horizon=horizon)
        s.reset()
        decide = make_decide(s)
        c0 = time.process_time()
        s.run_policy(decide)
        return time.process_time() - c0

    def replay(_sim):
        nxt = iter(actions).__next__
        return lambda j, loc, ld: nxt()

    rule = bare = math.inf
    for _ in range(repeats):  # interleaved, the fastest of each
        rule = min(rule, timed(lambda s: RuleDriver(s, "fcfs", macro).decide))
        bare = min(bare, timed(replay))
    nxt = iter(actions).__next__  # the replay's own cost: one lambda call and next() per decision
    f = lambda j, loc, ld: nxt()  # noqa: E731
    c0 = time.process_time()
    for _ in range(len(actions)):
        f(0, 0, 0)
    own = time.process_time() - c0
    n = len(actions)
    return (bare - own) / n * 1e6, (rule - bare + own) / n * 1e6


def engine_floor(n_events=200_000, n_timers=8):
    """CPU µs per event of a bare event loop: heapq (what AGVSim is built on) vs SimPy processes
    that only wait on timeouts. No model code: the most any model on top can gain."""
    gaps = [0.1 + 0.07 * k for k in range(n_timers)]
    heap = [(g, k) for k, g in enumerate(gaps)]
    heapq.heapify(heap)
    c0 = time.process_time()
    for _ in range(n_events):
        t, k = heapq.heappop(heap)
        heapq.heappush(heap, (t + gaps[k], k))
    ours = time.process_time() - c0
    env = simpy.Environment()

    def ticker(g):
        while True:
            yield env.timeout(g)

    for g in gaps:
        env.process(ticker(g))
    c0 = time.process_time()
    for _ in range(n_events):
        env.step()
    theirs = time.process_time() - c0
    return ours / n_events * 1e6, theirs / n_events * 1e6


def speed(args) -> None:
    cfg = AGVConfig(regime=args.regime)
    print(f"# AGV simulator speed: FCFS, regime {args.regime!r}, {cfg.n_agvs} AGVs, horizon {args.horizon:g} s per run, "
          f"seeds 0..{args.repeats - 1}, one process\n")
    print(f"python {sys.version.split()[0]}, numpy {np.__version__}, simpy {getattr(simpy, '__version__', '?')}\n")
    print(f"Speed-up = SimPy's time / ours on the same seed (each the fastest of {args.inner} interleaved runs); "
          "the median over the seeds (min-max in brackets). Rates are medians over the seeds.\n")
    print("| trips | engine | sim s / CPU s | decisions / CPU s | throughput (/s) "
          "| speed-up vs SimPy, CPU | speed-up, wall |")
    print("|---|---|---|---|---|---|---|")
    for macro in (True, False):
        mode = "macro" if macro else "primitive"
        raw = {name: [] for name, _ in ENGINES}
        for s in range(args.repeats):
            runs = {name: [] for name, _ in ENGINES}
            for _ in range(args.inner):  # interleaved; the fastest run of each resists load spikes
                for name, fn in ENGINES:
                    runs[name].append(fn(cfg, s, args.horizon, macro))
            for name, rs in runs.items():
                raw[name].append(min(rs, key=lambda r: r[1]))
        simpy_rows = raw["SimPy"]
        for name, rows in raw.items():
            cpu = statistics.median(r[1] for r in rows)
            dec = statistics.median(r[2] / r[1] for r in rows)
            tp = statistics.mean(r[3] for r in rows)
            if name == "SimPy":
                up_cpu = up_wall = "1x"
            else:
                rc = [p[1] / r[1] for p, r in zip(simpy_rows, rows)]
                rw = [p[0] / r[0] for p, r in zip(simpy_rows, rows)]
                up_cpu = f"**{statistics.median(rc):.2f}x** ({min(rc):.2f}-{max(rc):.2f})"
                up_wall = f"{statistics.median(rw):.2f}x"
            print(f"| {mode} | {name} | {args.horizon / cpu:,.0f} | {dec:,.0f} | {tp:.4f} | {up_cpu} | {up_wall} |")
    print()
    print("Where the time goes (CPU µs per decision, seed 0; the policy is RuleDriver.decide + rules.select):")
    for macro in (True, False):
        sim_us, pol_us = policy_share(cfg, 0, args.horizon / 2, macro, repeats=2 * args.inner)
        print(f"- {'macro' if macro else 'primitive'}: AGVSim.run_policy {sim_us:.2f} + FCFS policy {pol_us:.2f}")
    ours, theirs = engine_floor()
    print(f"- a bare event loop, no model: heapq {ours:.2f} µs per event, SimPy {theirs:.2f} µs per event "
          f"({theirs / ours:.1f}x)\n")
    if args.long > 0:
        w, c, n, tp = run_ours(cfg, 0, args.long, True)
        print(f"{args.long:g} simulated seconds under FCFS (AGVSim.run_policy, macro trips, regime {args.regime!r}, seed 0): "
              f"{w:.1f} s wall ({c:.1f} s CPU), {n:,} decisions, throughput {tp:.4f}/s (bound {capacity_bound(cfg):.4f}/s)")
        w, c, n, tp = run_ours(cfg, 0, args.long / 10, True, fast=False)
        print(f"{args.long / 10:g} simulated seconds through AGVSim.step (Decisions built): {w:.1f} s wall ({c:.1f} s CPU), "
              f"{n / c:,.0f} decisions / CPU s")


def against(args) -> None:
    """Time this AGVSim against another version of sim.py (e.g. an older commit's), same seeds,
    both driven by this RuleDriver; checks the two runs end in the identical state."""
    spec = importlib.util.spec_from_file_location("agv_sim_other", args.against)
    other = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(other)
    cfg = AGVConfig(regime=args.regime)
    print(f"# AGVSim vs {args.against}: FCFS, regime {args.regime!r}, horizon {args.horizon:g} s, seeds 0..{args.repeats - 1}, "
          f"the fastest of {args.inner} interleaved runs each\n")
    print("| trips | path | that sim.py: CPU s per run (median) | this sim.py | speed-up (median over seeds, min-max) "
          "| final states identical |")
    print("|---|---|---|---|---|---|")
    for macro in (True, False):
        for fast in (True, False):
            ratios, same, t_other, t_this = [], True, [], []
            for s in range(args.repeats):
                best = {}
                for _ in range(args.inner):
                    for cls in (other.AGVSim, AGVSim):
                        sim = cls(cfg, s, horizon=args.horizon)
                        c0 = time.process_time()
                        run_rule(sim, "fcfs", macro, fast=fast)
                        c = time.process_time() - c0
                        best[cls] = min(best.get(cls, (math.inf,)), (c, sim.get_state()), key=lambda r: r[0])
                ratios.append(best[other.AGVSim][0] / best[AGVSim][0])
                t_other.append(best[other.AGVSim][0])
                t_this.append(best[AGVSim][0])
                same &= best[other.AGVSim][1] == best[AGVSim][1]
            path = "run_policy" if fast else "step"
            print(f"| {'macro' if macro else 'primitive'} | {path} | {statistics.median(t_other):.4f} | {statistics.median(t_this):.4f} "
                  f"| **{statistics.median(ratios):.2f}x** ({min(ratios):.2f}-{max(ratios):.2f}) | {'yes' if same else 'NO'} |")


def factory8(args) -> None:
    from deepmaxq.domain import EVAL_SEED
    from deepmaxq.envs.agv.rules import evaluate_rule

    seeds = range(args.seeds)
    print(f"# The rules on AGVConfig.factory8 (loop:8:cross): {args.horizon:g} s from an empty shop, seeds "
          f"EVAL_SEED + 0..{args.seeds - 1}; assemblies per simulated second, mean ± std\n")
    print("| AGVs | bound | rule | congestion | % of bound | no congestion | congestion costs |")
    print("|---|---|---|---|---|---|---|")
    for n in args.fleets:
        bound = capacity_bound(AGVConfig.factory8(n_agvs=n))
        for rule in ("fcfs", "hqf", "nsf"):
            tp = {}
            for cong in (True, False):
                cfg = AGVConfig.factory8(n_agvs=n, congestion=cong)
                tp[cong] = [evaluate_rule(cfg, rule, args.horizon, EVAL_SEED + s)["throughput"] for s in seeds]
            on, off = statistics.mean(tp[True]), statistics.mean(tp[False])
            sd = lambda xs: statistics.stdev(xs) if len(xs) > 1 else 0.0  # noqa: E731
            print(f"| {n} | {bound:.4f} | {rule.upper()} | {on:.4f} ± {sd(tp[True]):.4f} | {100 * on / bound:.1f} % "
                  f"| {off:.4f} ± {sd(tp[False]):.4f} | {f'{100 * (off - on) / off:+.1f} %' if off else 'n/a'} |")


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
    ap.add_argument("--repeats", type=int, default=5, help="seeds timed (speed)")
    ap.add_argument("--inner", type=int, default=3, help="interleaved runs per seed and engine; the fastest counts")
    ap.add_argument("--seeds", type=int, default=5, help="seeds per rule and regime (--rules)")
    ap.add_argument("--long", type=float, default=1e6, help="length of the single long FCFS run (0: skip)")
    ap.add_argument("--against", metavar="SIM_PY", help="time AGVSim against another version of envs/agv/sim.py")
    ap.add_argument("--factory8", action="store_true", help="the rules on AGVConfig.factory8 for --fleets AGVs")
    ap.add_argument("--fleets", type=lambda s: [int(x) for x in s.split(",")], default=[4, 8, 16, 32],
                    help="fleet sizes for --factory8 (comma-separated)")
    args = ap.parse_args(argv)
    if args.factory8:
        args.horizon = args.horizon or 5_000.0
        factory8(args)
        return
    if args.rules:
        args.horizon = args.horizon or 20_000.0
        rules(args)
        return
    if args.against:
        args.horizon = args.horizon or 20_000.0
        against(args)
        return
    if simpy is None:
        raise SystemExit("bench_agv.py needs simpy (pip install simpy, or the project's dev extra)")
    if args.quick:
        args.horizon = args.horizon or 2_000.0
        args.repeats = min(args.repeats, 3)
        args.inner = 1
        args.long = 0
    args.horizon = args.horizon or 20_000.0
    speed(args)


if __name__ == "__main__":
    main()
