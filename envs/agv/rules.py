"""Industrial AGV dispatching rules as policies over the top-level subtasks DM1..M / DA1..M.

A rule decides *which subtask an idle AGV does next*; below it the AGV drives shortest paths
along the guide path (``Layout.next_move``: forward preferred on ties) and loads / unloads, i.e.
it runs the hierarchy's DMi / DAi (``envs/agv/hierarchy.py``) with the shortest-path Nav(t).

**Move requests.** A *request* is an item waiting to be moved: a part of type i in the warehouse
(to be taken to Di: subtask DMi) or an assembly in machine i's output buffer (to UD: DAi). Its
*time* is the instant the item appeared there (the part's arrival, the assembly's completion);
FIFO within a type. The rules are vehicle-initiated: an AGV chooses when it becomes idle (at
time 0, after its Unload, or when its Wait ends; Wait ends on any change of the shop state, so
idle AGVs react to new requests at once; when several are idle they choose in index order).

**Claims.** A request is served by exactly one AGV: choosing DMi claims the oldest unclaimed
part i and one free slot of Di's buffer; DAi claims the oldest unclaimed assembly at Pi. A
request is *serviceable* when it is unclaimed and, for a part i, Di has a free slot that nobody
has claimed: ``capacity - occupancy_i - claimed_slots_i > 0``. The AGV commits to its trip (no
re-planning en route); the claims make every Load and Unload it arrives for legal.

**The rules** (ties broken by the next key; the last key is the subtask order DM1..DMM,
DA1..DAM), for any number M of machines:

- ``fcfs`` (first-come-first-served): the serviceable request with the earliest time.
- ``hqf`` (highest-queue-first): the serviceable request whose queue holds the most unclaimed
  items (output buffer i for DAi, the warehouse's type-i queue for DMi); then FCFS.
- ``nsf`` (nearest-station-first): the serviceable request whose pick-up place (LD for a part,
  Pi for an assembly) is the fewest moves away along the one-way guide path; then FCFS.

With no serviceable request the AGV waits where it is (primitive WAIT).

**Congestion** (``AGVConfig.congestion``). FCFS and HQF are defined by the requests alone (when
they appeared, how many wait), so congestion does not enter their choice. NSF's "nearest" is a
travel time, and under congestion a route's time is its moves plus the queues on it: its key
becomes ``moves + 2 q``, where ``q`` counts the AGVs that stand on the route's cells (after the
AGV's own, up to and including the pick-up place) waiting for their next cell -- each is a
queue to pass, at a merge or behind a deck, and a lane lets one AGV through per two travel
times (``envs/agv/sim.py``), i.e. two moves' worth. Without congestion ``q`` is 0 and NSF is
the rule above, bit for bit. Under every rule the AGVs drive
the same shortest paths, queueing behind the AGVs ahead, and stop only at LD, Di, Pi and UD
(where congestion lets any number stand), which is what makes congested runs deadlock-free
(``envs/agv/sim.py``).

``RuleDriver(sim, rule).act(decision) -> action`` drives :class:`AGVSim` through its core API;
``macro=True`` (default) drives each trip as one ``goto`` event, ``macro=False`` as primitive
FORWARD/BRANCH moves -- the two give the identical run (tested), the first with far fewer
events. ``AGVSim.run_policy(driver.decide)`` gives the same run again without building
Decision objects (what ``evaluate_rule`` uses, being faster than going through ``step``).
Their speeds: ``docs/results.md``.
"""

from __future__ import annotations

import math
import time
from typing import Any

from deepmaxq.envs.agv.bound import capacity_bound
from deepmaxq.envs.agv.config import N_TYPES, AGVConfig
from deepmaxq.envs.agv.sim import EMPTY, UNLOAD, WAIT, AGVSim, Decision, goto_base, load_action
from deepmaxq.errors import EnvError

RULES = ("fcfs", "hqf", "nsf")
_RULE_CODE = {"fcfs": 0, "hqf": 1, "nsf": 2}


def subtasks(m: int = N_TYPES) -> tuple[str, ...]:
    """The subtask names of codes 0..2m-1: DM1..DMm, DA1..DAm."""
    return tuple(f"DM{i}" for i in range(1, m + 1)) + tuple(f"DA{i}" for i in range(1, m + 1))


SUBTASKS = subtasks()  # the paper's factory


class Claims:
    """Requests claimed by AGVs that have not yet started the load / unload that settles them."""

    __slots__ = ("part", "slot", "asm")

    def __init__(self, m: int = N_TYPES) -> None:
        self.part = [0] * m  # DMi chosen, part i not yet being loaded at LD
        self.slot = [0] * m  # DMi chosen, not yet unloading at Di
        self.asm = [0] * m  # DAi chosen, assembly i not yet being loaded at Pi


def rule_code(rule: str) -> int:
    """The internal code of a rule name (``fcfs``, ``hqf``, ``nsf``); EnvError for an unknown one."""
    try:
        return _RULE_CODE[rule]
    except (KeyError, TypeError):
        raise EnvError(f"unknown dispatching rule {rule!r}; known rules are {list(RULES)}") from None


def select(code: int, shop: Any, capacity: int, loc: int, claims: Claims, dist, LD: int, pick, queued=None) -> int:
    """The subtask (0..M-1 = DM1..M, M..2M-1 = DA1..M) rule ``code`` gives an idle AGV at ``loc``; -1: none.

    ``shop`` has the simulator's store lists ``wh_items, wh_times, in_items, in_inc, out_items,
    out_times`` (``AGVSim`` and the SimPy model of ``scripts/bench_agv.py`` both do); M is
    ``len(pick)``. The choice minimises the rule's key over the serviceable requests; the last
    key entry is the subtask code, so candidates are scanned in code order and only a strictly
    smaller key wins. ``queued(loc, place)``: NSF's congestion term in moves (twice the AGVs
    waiting on the route), None without congestion.
    """
    wh, wht, ii, ic, oi, ot = shop.wh_items, shop.wh_times, shop.in_items, shop.in_inc, shop.out_items, shop.out_times
    cp, cs, ca = claims.part, claims.slot, claims.asm
    m = len(pick)
    best = -1
    if code == 0:  # FCFS: earliest request time
        bt = 0
        for i in range(m):
            c = cp[i]
            if wh[i] > c and capacity - ii[i] - ic[i] - cs[i] > 0:
                t = wht[i][c]
                if best < 0 or t < bt:
                    best, bt = i, t
        for i in range(m):
            c = ca[i]
            if oi[i] > c:
                t = ot[i][c]
                if best < 0 or t < bt:
                    best, bt = m + i, t
        return best
    bkey = None
    if code == 1:  # HQF: the longest queue of unclaimed items
        for i in range(m):
            c = cp[i]
            if wh[i] > c and capacity - ii[i] - ic[i] - cs[i] > 0:
                key = (c - wh[i], wht[i][c])
                if bkey is None or key < bkey:
                    best, bkey = i, key
        for i in range(m):
            c = ca[i]
            if oi[i] > c:
                key = (c - oi[i], ot[i][c])
                if bkey is None or key < bkey:
                    best, bkey = m + i, key
        return best
    dl = dist[loc]  # NSF: the nearest pick-up place (+ the queues on the way, under congestion)
    d_ld = dl[LD] if queued is None else dl[LD] + queued(loc, LD)
    for i in range(m):
        c = cp[i]
        if wh[i] > c and capacity - ii[i] - ic[i] - cs[i] > 0:
            key = (d_ld, wht[i][c])
            if bkey is None or key < bkey:
                best, bkey = i, key
    for i in range(m):
        c = ca[i]
        if oi[i] > c:
            key = (dl[pick[i]] if queued is None else dl[pick[i]] + queued(loc, pick[i]), ot[i][c])
            if bkey is None or key < bkey:
                best, bkey = m + i, key
    return best


class RuleDriver:
    """A dispatching rule as a policy: ``act(decision)`` returns the agent's next action."""

    def __init__(self, sim: AGVSim, rule: str, macro: bool = True):
        self.sim = sim
        self.rule = rule
        self.code = rule_code(rule)
        self.macro = bool(macro)
        L = sim.layout
        self._dist, self._next, self._LD, self._UD = L.dist, L.next_move, L.LD, L.UD
        self._drop, self._pick = L.drop, L.pick
        self.n_machines = m = L.n_stations
        self.subtasks = subtasks(m)
        self._goto = goto_base(m)
        self._lcode = tuple(load_action(i) for i in range(1, m + 1))
        self._cap = sim.config.buffer_capacity
        # NSF under congestion: the queues on each route (the route's cells, cached per pair).
        self._queued = self._queued_on_route if (sim.config.congestion and self.code == 2) else None
        self._routes: dict[tuple[int, int], tuple[int, ...]] = {}
        self.record = False  # set True to log every choice in self.chosen
        self.reset()

    def reset(self) -> None:
        """Forget plans and claims (call after ``sim.reset()``)."""
        self.plan = [-1] * self.sim.n_agents  # current subtask code, -1 = idle
        self._goal = [-1] * self.sim.n_agents  # cell-by-cell driving: where the AGV is heading
        self.claims = Claims(self.n_machines)
        self._nothing_at = -1  # sim.version at which select found no serviceable request
        self.chosen: list[tuple[float, int, str]] = []  # (time, agent, subtask) if record=True

    def subtask(self, agent: int) -> str | None:
        """The subtask the agent is executing (``"DM2"``...), None when idle."""
        p = self.plan[agent]
        return None if p < 0 else self.subtasks[p]

    def _queued_on_route(self, a: int, b: int) -> int:
        """NSF's congestion term, in moves: twice the AGVs standing on the shortest route a -> b
        (a excluded, b included) that wait for their next cell."""
        cells = self._routes.get((a, b))
        if cells is None:
            cells = self._routes[a, b] = tuple(self.sim.layout.path(a, b))
        nblk = self.sim._nblk
        return 2 * sum(nblk[c] for c in cells)

    def _nav(self, j: int, loc: int, dest: int) -> int:
        if self.macro:
            return self._goto + dest
        self._goal[j] = dest
        return self._next[loc][dest]

    def act(self, d: Decision) -> int:
        """The action for a Decision of the core API."""
        return self.decide(d.agent, d.obs[0], d.obs[1])

    def claim(self, j: int, p: int) -> None:
        """Agent j takes subtask p (0..2M-1): its part / slot / assembly is claimed until the
        Load / Unload that uses it, so no other AGV is sent for the same request."""
        self.plan[j] = p
        c = self.claims
        m = self.n_machines
        if p < m:
            c.part[p] += 1
            c.slot[p] += 1
        else:
            c.asm[p - m] += 1
        if self.record:
            self.chosen.append((self.sim.time, j, self.subtasks[p]))

    def decide(self, j: int, loc: int, ld: int) -> int:
        """The action for agent j at location loc with load ld (the ``AGVSim.run_policy`` form)."""
        p = self.plan[j]
        if p >= 0:
            g = self._goal[j]
            if g != loc and g >= 0:  # driving cell by cell towards g: the next move on a shortest path
                return self._next[loc][g]
            c = self.claims
        else:  # idle; not driving either (a plan ends with the Unload at its goal)
            if ld != EMPTY:  # cannot happen under the rule; be safe rather than stuck
                raise EnvError(f"RuleDriver: agent {j} is idle but carries load {ld}")
            # Serviceability does not depend on the AGV's location and only grows when a store
            # changes (claims are released just before the load/unload that changes a store),
            # so "nothing to do" stays true until sim.version moves on.
            v = self.sim.version
            if v == self._nothing_at:
                return WAIT
            p = select(self.code, self.sim, self._cap, loc, self.claims, self._dist, self._LD, self._pick, self._queued)
            if p < 0:
                self._nothing_at = v
                return WAIT
            self.claim(j, p)
            c = self.claims
        m = self.n_machines
        if p < m:  # DMi: NavLoad, Load_i, NavPut_i, Unload
            if ld == EMPTY:
                if loc != self._LD:
                    return self._goto + self._LD if self.macro else self._nav(j, loc, self._LD)
                c.part[p] -= 1
                return self._lcode[p]
            dest = self._drop[p]
            if loc != dest:
                return self._goto + dest if self.macro else self._nav(j, loc, dest)
            c.slot[p] -= 1
            self.plan[j] = -1
            return UNLOAD
        i = p - m  # DAi: NavPick_i, Load_i, NavUnload, Unload
        if ld == EMPTY:
            dest = self._pick[i]
            if loc != dest:
                return self._goto + dest if self.macro else self._nav(j, loc, dest)
            c.asm[i] -= 1
            return self._lcode[i]
        if loc != self._UD:
            return self._goto + self._UD if self.macro else self._nav(j, loc, self._UD)
        self.plan[j] = -1
        return UNLOAD


def run_rule(
    sim: AGVSim, rule: str, macro: bool = True, driver: RuleDriver | None = None, fast: bool = True
) -> RuleDriver:
    """Reset ``sim`` (which must have a horizon) and drive it with ``rule`` until the horizon.

    ``fast=True`` uses ``AGVSim.run_policy`` (no Decision objects); ``fast=False`` goes through
    ``reset()`` / ``step()`` Decision by Decision. Both give the identical run.
    """
    if sim.horizon is None:
        raise EnvError("run_rule: the AGVSim needs a horizon")
    ds = sim.reset()
    drv = driver or RuleDriver(sim, rule, macro)
    drv.reset()
    if fast:
        sim.run_policy(drv.decide)
        return drv
    step, act = sim.step, drv.act
    while not sim.done:
        d = ds[0]
        ds = step({d.agent: act(d)})
    return drv


def evaluate_rule(
    config: AGVConfig | None, rule: str, horizon: float, seed: int, macro: bool = True, fast: bool = True
) -> dict:
    """Run ``rule`` for ``horizon`` simulated seconds from an empty shop.

    Returns ``throughput`` (assemblies delivered per simulated second over the whole horizon),
    ``capacity_bound`` (same unit), ``delivered``, ``sim_time`` and run statistics.
    """
    config = config or AGVConfig()
    rule_code(rule)
    sim = AGVSim(config, seed, horizon=horizon)
    t0 = time.perf_counter()
    run_rule(sim, rule, macro, fast=fast)
    wall = time.perf_counter() - t0
    return {
        "rule": rule,
        "regime": config.regime,
        "seed": seed,
        "throughput": sim.delivered / sim.time,
        "capacity_bound": capacity_bound(config),
        "delivered": sim.delivered,
        "delivered_by_type": list(sim.delivered_by_type),
        "arrived": sim.arrived,
        "lost": sim.lost,
        "sim_time": sim.time,
        "decisions": sim.n_decisions,
        "events": sim.n_events,
        "wall_s": wall,
    }


def compare_rules(
    regimes: tuple[str, ...] = ("fast", "slow"),
    seeds: tuple[int, ...] = (0, 1, 2, 3, 4),
    horizon: float = 20_000.0,
    rules: tuple[str, ...] = RULES,
    **overrides: Any,
) -> list[dict]:
    """Each rule in each regime over seeds: mean and std of the throughput, with the bound."""
    rows = []
    for regime in regimes:
        cfg = AGVConfig(regime=regime, **overrides)
        bound = capacity_bound(cfg)
        for rule in rules:
            tp = [evaluate_rule(cfg, rule, horizon, s)["throughput"] for s in seeds]
            m = sum(tp) / len(tp)
            sd = math.sqrt(sum((x - m) ** 2 for x in tp) / (len(tp) - 1)) if len(tp) > 1 else 0.0
            rows.append({"regime": regime, "rule": rule, "mean": m, "std": sd, "runs": tp, "capacity_bound": bound})
    return rows


def markdown_table(rows: list[dict], horizon: float, n_seeds: int) -> str:
    """The rules table of :func:`compare_rules` rows as markdown (what ``scripts/bench_agv.py --rules`` prints)."""
    out = [
        f"| regime | rule | throughput (assemblies/s), mean ± std over {n_seeds} seeds | capacity bound | % of bound |",
        "|---|---|---|---|---|",
    ]
    for r in rows:
        out.append(
            f"| {r['regime']} | {r['rule'].upper()} | {r['mean']:.4f} ± {r['std']:.4f} | "
            f"{r['capacity_bound']:.4f} | {100 * r['mean'] / r['capacity_bound']:.1f} % |"
        )
    out.append(f"\n(horizon {horizon:g} simulated seconds per run, from an empty shop)")
    return "\n".join(out)


if __name__ == "__main__":  # python -m deepmaxq.envs.agv.rules [horizon]
    import sys

    h = float(sys.argv[1]) if len(sys.argv) > 1 else 20_000.0
    rows = compare_rules(horizon=h)
    print(markdown_table(rows, h, 5))
