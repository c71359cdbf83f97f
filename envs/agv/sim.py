"""A fast discrete-event simulator of the multi-AGV shop floor (the paper's Sec. 4, Figs. 4-5).

The shop (map in ``envs/agv/layout.py`` and ``envs/agv/README.md``): parts of M types arrive
at the warehouse next to the loading deck ``LD``; AGV moves them to the drop-off point ``Di`` of
machine ``i``; the machine assembles them into assemblies of type ``i`` that wait at its pick-up
point ``Pi``; AGVs carry those to the unloading deck ``UD``, where they leave the system. The
guide path is one-way and comes from the config (``AGVConfig.layout``); the paper's, the
default (103 cells, M = 4: a main loop with four station spurs and one cross-link), is::

    LD >  >  J1 >  >  R1 >  >  X  >  >  >  J2 >  >  R2 >  >  >  >  v
    ^        v  M1    ^        v           v  M2    ^              v
    ^        v        ^        v           v        ^              v
    ^        D1 >  >  P1       v           D2 >  >  P2             v
    ^                          v                                   v
    ^                          v                                   v
    ^                          v                                   v
    ^        P4 <  <  D4       v                    P3 <  <  D3    v
    ^        v        ^        v                    v        ^     v
    ^        v  M4    ^        v                    v  M3    ^     v
    UD <  <  R4 <  <  J4 <  <  Y  <  <  <  <  <  <  R3 <  <  J3 <  <

**Core API.** ``sim = AGVSim(config, seed)``; ``sim.reset() -> [Decision]``;
``sim.step({agent: action}) -> [Decision]``. Decisions are asynchronous: an agent decides when
its own action ends. ``step`` starts the given action, advances continuous time through the
events (part arrivals, machine completions, other AGVs' actions) until some agent's action has
ended, and returns that agent's :class:`Decision`. When several actions end at the same instant
the agents are released *one at a time* (lowest index first), each seeing the effect of the
choices made before it at that instant, so every mask is exact and two AGVs can never both be
told they may take the last part. The returned list therefore holds one Decision, except at the
horizon (below).

**Primitive actions** (``N_ACTIONS = 8`` with up to four machines; M > 4 machines append
``LOAD5..LOADM`` as codes 8..M+3, so ``n_actions(M) = max(8, M + 4)``; every code below keeps
its meaning in every factory; ``mask`` says which are legal now):

=====  ===========  ==========================================================================
code   name         legal when / effect
=====  ===========  ==========================================================================
0      ``FORWARD``  always; move to the forward successor (``travel_time``)
1      ``BRANCH``   at a junction J1..J4, X; enter the station spur / the cross-link
2-5    ``LOAD1-4``  empty, and at ``LD`` with a part of that type in the warehouse, or at ``Pi``
                    (i = the type) with an assembly waiting; takes ``load_time``
6      ``UNLOAD``   carrying part i at ``Di`` whose input buffer has room, or carrying an
                    assembly at ``UD``; takes ``unload_time``
7      ``WAIT``     always; idles until the observation changes or ``wait_time`` has passed
=====  ===========  ==========================================================================

An illegal action raises :class:`~deepmaxq.errors.EnvError` and leaves the state untouched.
Unloading into a full buffer is therefore impossible (masked); an AGV that wants to must WAIT.
Besides the primitives, ``step`` accepts the macro action ``GOTO + t`` (``goto(t)``): drive to
location ``t`` along a shortest path as one event. It is exactly the sequence of primitive moves
a shortest-path Nav(t) would make (moves draw no randomness and, without congestion, nothing
blocks a move), and it is what the dispatching rules use to be fast. ``GOTO`` is
``goto_base(M) = n_actions(M)`` (8 on the paper's factory); ``sim.goto(t)`` gives the code.

**Timing of loads and unloads.** An unload reserves its buffer slot when it starts; the item
enters the buffer (and the machine may start on it) when it ends. A load removes the item from
what other AGVs can load when it starts; it is on the AGV, and its slot is free again, when the
load ends. A machine starts a part when it is idle, its input buffer holds a part and its output
buffer has room (counting assemblies being loaded); the assembly appears at ``Pi`` when it ends.
Without congestion (the paper's model, the default) AGVs are points: any number may share a
cell or load at the same place.

**Congestion** (``AGVConfig.congestion=True``). At most one AGV on each cell of the guide
path, except on the *unlimited* cells ``LD``, ``UD``, ``Di`` and ``Pi`` (the decks and the
docks, where AGVs load, unload and wait for work: any number), by zone blocking: an AGV holds
the cell it stands on; a move -- FORWARD, BRANCH, and each cell of a GOTO, which is then
driven cell by cell -- sets off only when nobody holds the next cell, and while it drives
(``travel_time``) the AGV holds both the cell it leaves and the one it enters, so the cell
behind it is free only once it has fully arrived. An AGV whose next cell is held joins that
cell's queue and sets off the instant the cell is free. Queues are first come, first served
(at a merge, the AGVs from both ways in the order they came; at one instant, lower index
first). A queued AGV does not decide: its action just takes longer (``tau`` includes the
wait). WAIT, loads and unloads keep the AGV on its cell. So AGVs in a lane follow each other
with one free cell between them, and a lane passes at most one AGV per two travel times. The
observed location of a GOTO in progress is the last cell reached.

*Why this cannot deadlock.* A deadlock is a set of AGVs A1 .. Ak, each waiting for a cell
held by the next and Ak for one held by A1. A waiting AGV stands on one cell and waits for a
successor of it; an AGV that is driving waits for nothing (it arrives within ``travel_time``,
then frees the cell behind it). So every Ai stands, waits for the cell Ai+1 stands on, and
those cells, each a successor of the one before, are a directed cycle of the guide path; and
none of them is unlimited (an unlimited cell never makes anyone wait). ``AGVConfig`` refuses
congestion on a layout whose limited cells form a cycle (``Layout.limited_cycle``; on the
paper's map and on every generated loop every cycle passes ``LD`` and ``UD``), so there is no
such set. Every chain of waiting AGVs therefore ends at an AGV that is not waiting: one
driving, or one its policy has stopped on a limited cell (WAIT, or deciding). Liveness follows
for every policy that keeps its AGVs driving while they are on limited cells -- the dispatching
rules (their AGVs stop only at ``LD``, ``Di``, ``Pi`` and ``UD``) and any shortest-path
Nav(t): the limited cells form an acyclic graph, so by induction from its last cells backwards
every AGV on a limited cell leaves it in finite time, and since queues are FIFO every waiting
AGV gets its cell in finite time. (A policy that parks an AGV on a path cell blocks the AGVs
behind it for as long as it parks there: its choice, never a cycle; tested.)
``sim.held_cells(j)``, ``sim.waiting_for_cell(j)`` and ``sim.wait_for_cycle()`` expose the
queues; ``invariant_violations()`` checks them (one AGV per limited cell, queues consistent, no
lost wake-up, no cycle).

**Observation** (a tuple of 2 + 3M small ints, 14 on the paper's factory; indices ``OBS_*``
for M = 4, ``obs_index(M)`` in general): own location (0..n-1, 0..102 on the paper's map), own
load (0 empty, 1..M part i, M+1..2M assembly i), the input buffer occupancy of machines 1..M
(parts in it + slots reserved by unloads in progress: what decides whether there is room), the
output buffer contents of machines 1..M (assemblies an AGV may still load), and for types 1..M
whether the warehouse has a part an AGV may load.

**Events** (``Decision.events``; what the agent's finished action did): ``"arrived:<loc>"`` after
a move or GOTO (``LD``, ``UD``, ``Di``, ``Pi``, ``Ji``, ``Ri``, ``X``, ``Y`` or ``c<n>`` for a
plain cell), ``"loaded_part:i"``, ``"loaded_assembly:i"``, ``"unloaded_part:i"`` (part i put into
machine i's drop-off buffer), ``"delivered_assembly:i"`` (assembly i unloaded at ``UD``),
``"woke"`` (a WAIT cut short by a change), ``"horizon"`` (the run ended at its horizon).
Types are numbered 1..M as in the paper.

**Reward**: +1 per assembly delivered, at the instant its unload ends. ``reward="team"``: every
delivery counts for every agent; ``"own"``: only for the AGV that delivered. A Decision's reward
is the sum over the deliveries in its interval (t0, t] of ``exp(-beta (t_k - t0))``, its
``discount`` is ``exp(-beta tau)``.

**WAIT** ends at the first change of the shared part of the observation (buffer levels,
warehouse bits) strictly after the wait began, or after ``wait_time``, whichever is first.

**Warehouse**: a bounded queue per type (``warehouse_capacity``, counting parts being loaded);
a part that arrives when its type is full is lost and counted in ``sim.lost``.

**Time**: the clock counts whole microseconds (``TICK``), so simultaneous events are exact and
ordered deterministically (arrival, then machines by index, then AGVs by index); every random
duration is rounded to the tick. ``sim.time`` is in seconds; ``sim.throughput()`` is assemblies
delivered per simulated second.

**Horizon**: ``AGVSim(..., horizon=T)`` stops at T seconds: the step that reaches it returns one
Decision for *every* agent (time and reward up to T, the observation at T, events
``{"horizon"}``) and sets ``sim.done``; stepping again raises EnvError until ``reset()``.
"""

from __future__ import annotations

import math
from collections import deque
from heapq import heappop, heappush
from operator import index as _index
from typing import Any, Callable, Mapping, NamedTuple

import numpy as np

from deepmaxq.envs.agv.config import N_TYPES, TICK, AGVConfig
from deepmaxq.envs.agv.layout import LAYOUT, Layout
from deepmaxq.errors import EnvError

# ---------------------------------------------------------------------------- actions
# The paper's eight codes keep their meaning in every factory; a factory with M > 4 machines
# appends LOAD5..LOADM after WAIT (codes 8..M+3), and its macro actions start after those.
FORWARD, BRANCH, LOAD1, LOAD2, LOAD3, LOAD4, UNLOAD, WAIT = range(8)
N_ACTIONS = 8  # primitives of a factory with up to 4 machines (the paper's); in general n_actions(M)
GOTO = 8  # macro action GOTO + t (up to 4 machines): drive to location t; in general goto_base(M)
ACTION_NAMES = ("FORWARD", "BRANCH", "LOAD1", "LOAD2", "LOAD3", "LOAD4", "UNLOAD", "WAIT")


def n_actions(m: int = N_TYPES) -> int:
    """Number of primitive action codes of a factory with ``m`` machines: max(8, m + 4)."""
    return max(N_ACTIONS, m + 4)


def goto_base(m: int = N_TYPES) -> int:
    """The first macro code of a factory with ``m`` machines (``goto(t, m) = goto_base(m) + t``)."""
    return n_actions(m)


def goto(t: int, m: int = N_TYPES) -> int:
    """The macro action code that drives to location ``t`` along a shortest path (``m`` machines;
    ``sim.goto(t)`` knows its own)."""
    return n_actions(m) + t


def load_action(i: int) -> int:
    """The primitive that loads an item of type ``i`` (1..M): LOAD1..LOAD4 = 2..5, LOAD5.. = 8.."""
    return LOAD1 + i - 1 if i <= 4 else WAIT + i - 4


def action_names(m: int = N_TYPES) -> tuple[str, ...]:
    """The names of the primitive codes 0..n_actions(m)-1 (a machine's load is LOADi)."""
    return ACTION_NAMES + tuple(f"LOAD{i}" for i in range(5, m + 1))


# ---------------------------------------------------------------------------- observation
# (loc, load, input occupancy 1..M, output contents 1..M, warehouse bits 1..M); the constants
# below are the paper's M = 4, obs_index(M) gives any factory's.
OBS_LOC, OBS_LOAD, OBS_IN, OBS_OUT, OBS_WH = 0, 1, 2, 2 + N_TYPES, 2 + 2 * N_TYPES
OBS_LEN = 2 + 3 * N_TYPES
EMPTY = 0


def obs_index(m: int = N_TYPES) -> tuple[int, int, int, int]:
    """``(OBS_IN, OBS_OUT, OBS_WH, OBS_LEN)`` of a factory with ``m`` machines."""
    return 2, 2 + m, 2 + 2 * m, 2 + 3 * m


def part(i: int) -> int:
    """Load code of part type i (1..M)."""
    return i


def assembly(i: int, m: int = N_TYPES) -> int:
    """Load code of assembly type i (1..M) in a factory with ``m`` machines."""
    return m + i


def load_name(code: int, m: int = N_TYPES) -> str:
    """A load code as words: ``"empty"``, ``"part i"`` or ``"assembly i"``."""
    if code == EMPTY:
        return "empty"
    return f"part {code}" if code <= m else f"assembly {code - m}"


def obs_nvec(config: AGVConfig, layout: Layout | None = None) -> list[int]:
    """Number of values of each observation entry (for a MultiDiscrete space)."""
    layout = layout or config.floor
    m = layout.n_stations
    c = config.buffer_capacity + 1
    return [layout.n, 2 * m + 1] + [c] * (2 * m) + [2] * m


class Decision(NamedTuple):
    """One agent asked to decide: what it sees, and what its last action brought."""

    agent: int
    obs: tuple  # the agent's local observation (see the module docstring)
    tau: float  # simulated seconds since the agent's previous decision
    reward: float  # reward accrued over tau, discounted to the start of the interval
    discount: float  # exp(-beta * tau)
    events: frozenset  # event names the finished action triggered
    mask: np.ndarray  # int8, 1 = legal primitive now (shared, read-only: copy before writing)


# ---------------------------------------------------------------------------- internals
# Agent operations in progress.
_OP_NONE, _OP_MOVE, _OP_WAIT, _OP_LOAD_WH, _OP_LOAD_P, _OP_UNLOAD_D, _OP_UNLOAD_UD = range(7)
_OP_NAMES = ("deciding", "moving", "waiting", "loading", "loading", "unloading", "unloading")
# Event classes; at equal times arrivals come first, then machines, then AGVs (by index).
_EV_ARRIVAL, _EV_MACHINE, _EV_AGENT = 0, 1, 2
# Location kinds.
_K_PLAIN, _K_LD, _K_UD, _K_DROP, _K_PICK = range(5)

_BIT_UNLOAD = 1 << UNLOAD


def _mask_array(bits: int, n: int) -> np.ndarray:
    m = np.array([(bits >> k) & 1 for k in range(n)], dtype=np.int8)
    m.setflags(write=False)
    return m


class _MaskTable(dict):
    """bits -> the shared read-only int8 mask of n actions, built on first use (n > 8)."""

    def __init__(self, n: int):
        super().__init__()
        self.n = n

    def __missing__(self, bits: int) -> np.ndarray:
        m = self[bits] = _mask_array(bits, self.n)
        return m


_MASKS = tuple(_mask_array(b, N_ACTIONS) for b in range(1 << N_ACTIONS))
_MASK_TABLES: dict[int, _MaskTable] = {}
_NO_EVENTS = frozenset()
_WOKE = frozenset({"woke"})
_HORIZON = frozenset({"horizon"})


def _type_events(m: int) -> tuple[tuple[frozenset, ...], ...]:
    """Per type 1..m: the event sets of loading a part, loading an assembly, unloading a part, delivering."""
    return tuple(
        tuple(frozenset({f"{what}:{i}"}) for i in range(1, m + 1))
        for what in ("loaded_part", "loaded_assembly", "unloaded_part", "delivered_assembly")
    )


_LOADED_PART, _LOADED_ASM, _UNLOADED_PART, _DELIVERED = _type_events(N_TYPES)
_BLOCK = 512  # random numbers drawn per refill
_new_decision = tuple.__new__  # builds a Decision without the namedtuple's Python-level __new__
_exp = math.exp


_PER_S = 1_000_000  # ticks per second (1 / TICK); dividing by it rounds correctly (0.1 s, not 0.0999...)
assert _PER_S * TICK == 1.0


def _ticks(seconds: float) -> int:
    return int(round(seconds * _PER_S))


class AGVSim:
    """The discrete-event AGV simulator. See the module docstring for the exact model.

    ``AGVSim(config=None, seed=None, horizon=None)``: config defaults to ``AGVConfig()`` (the
    paper's parameters, fast regime); one ``numpy.random.Generator`` seeded with ``seed`` draws
    everything; ``horizon`` (simulated seconds) ends a run, None runs forever.
    """

    def __init__(self, config: AGVConfig | None = None, seed: int | None = None, horizon: float | None = None):
        if config is None:
            config = AGVConfig()
        if not isinstance(config, AGVConfig):
            raise EnvError(f"AGVSim: config must be an AGVConfig, got {type(config).__name__}")
        if horizon is not None:
            if isinstance(horizon, bool) or not isinstance(horizon, (int, float)) or not horizon > 0 or not math.isfinite(horizon):
                raise EnvError(f"AGVSim: horizon must be a positive number of seconds or None (got {horizon!r})")
        self.config = config
        self.layout = L = config.floor
        self.n_machines = m = L.n_stations
        self.n_actions = n_actions(m)
        self.action_names = action_names(m)
        self.n_agents = config.n_agvs
        self.horizon = None if horizon is None else float(horizon)
        self._hz = 1 << 62 if horizon is None else _ticks(horizon)
        self.rng = np.random.default_rng(seed)
        self._seed = seed
        c = config
        self._tt = _ticks(c.travel_time)
        self._tload = _ticks(c.load_time)
        self._tunload = _ticks(c.unload_time)
        self._twait = _ticks(c.wait_time)
        self._cap = c.buffer_capacity
        self._whcap = c.warehouse_capacity
        self._beta = c.beta / _PER_S  # discount rate per tick
        self._team = c.reward == "team"
        self._gap_lo, self._gap_hi = c.interarrival_bounds
        self._mix = np.asarray(c.part_mix, dtype=float)
        self._asm_mu = c.assembly_mean
        self._asm_sd = tuple(math.sqrt(v) for v in c.assembly_var)
        # Per-location tables.
        n = L.n
        self._fwd = L.forward
        self._br = L.branch
        self._dist = L.dist
        self._LD, self._UD = L.LD, L.UD
        self._drop, self._pick = L.drop, L.pick
        kind = [_K_PLAIN] * n
        station = [-1] * n
        kind[L.LD], kind[L.UD] = _K_LD, _K_UD
        for i in range(m):
            kind[L.drop[i]], station[L.drop[i]] = _K_DROP, i
            kind[L.pick[i]], station[L.pick[i]] = _K_PICK, i
        self._kind = tuple(kind)
        self._station = tuple(station)
        # Action codes: the load code of each type, and each code's type (-1: not a load).
        self._goto = goto_base(m)
        self._lcode = tuple(load_action(i + 1) for i in range(m))
        self._lbit = tuple(1 << a for a in self._lcode)
        ltype = [-1] * self._goto
        for i, a in enumerate(self._lcode):
            ltype[a] = i
        self._ltype = tuple(ltype)
        self._masks = _MASKS if self.n_actions == N_ACTIONS else _MASK_TABLES.setdefault(self.n_actions, _MaskTable(self.n_actions))
        (self._ev_loaded_part, self._ev_loaded_asm, self._ev_unloaded_part,
         self._ev_delivered) = (_LOADED_PART, _LOADED_ASM, _UNLOADED_PART, _DELIVERED) if m == N_TYPES else _type_events(m)
        self._base_bits = tuple(
            (1 << FORWARD) | (1 << WAIT) | ((1 << BRANCH) if L.branch[v] >= 0 else 0) for v in range(n)
        )
        # The mask where it depends on the location alone (None at a deck or station: _mask_bits).
        self._fixed_mask = tuple(self._masks[self._base_bits[v]] if kind[v] == _K_PLAIN else None for v in range(n))
        # Congestion: which cells hold any number of AGVs (the decks and docks), the next moves.
        self._congest = c.congestion
        self._free = L.unlimited
        self._next = L.next_move
        self._arrived_ev = tuple(frozenset({f"arrived:{L.name(v)}"}) for v in range(n))
        self._pending = -1  # the agent asked to decide; -1 before reset() and after the horizon
        self.done = False
        self._reset_state()

    # ================================================================== reset / step
    def _reset_state(self) -> None:
        na = self.n_agents
        self._now = 0
        self._heap: list[tuple[int, int, int, int]] = []
        self._tok = [0] * na
        self._loc = [self._LD] * na
        self._load = [EMPTY] * na
        self._op = [_OP_NONE] * na
        self._arg = [0] * na
        self._tend = [0] * na
        self._tdec = [0] * na
        self._acc = [0.0] * na
        self._ev = [_NO_EVENTS] * na
        self._waiting: list[int] = []
        self._wstart = [0] * na
        self._ready: list[int] = []
        # Congestion: the cell each AGV is on (where it stands, or the cell it is driving into),
        # the cell it is leaving while it drives (-1: none, or unlimited), the cell it is
        # entering or waiting to enter (-1: not moving), each limited cell's holder (-1: free),
        # the AGVs waiting to enter each cell (FIFO), and per cell how many AGVs standing there
        # wait for their next cell.
        if self._congest:
            n = self.layout.n
            self._cell = [self._LD] * na
            self._tail = [-1] * na
            self._hop = [-1] * na
            self._occ = [-1] * n
            self._queue: list[deque] = [deque() for _ in range(n)]
            self._nblk = [0] * n
        m = self.n_machines
        # Stores. wh: warehouse per type; in: drop-off buffers; out: pick-up buffers.
        self.wh_items = [0] * m  # parts an AGV may load
        self.wh_out = [0] * m  # parts being loaded (still occupy the warehouse)
        self.wh_times: list[deque] = [deque() for _ in range(m)]  # arrival ticks, FIFO
        self.in_items = [0] * m  # parts waiting for the machine
        self.in_inc = [0] * m  # slots reserved by unloads in progress
        self.out_items = [0] * m  # assemblies an AGV may load
        self.out_res = [0] * m  # assemblies being loaded (still occupy the buffer)
        self.out_times: list[deque] = [deque() for _ in range(m)]  # completion ticks, FIFO
        self.busy = [False] * m  # machine i working
        self._mend = [0] * m  # when the current job ends
        # Counters.
        self.arrived = 0
        self.arrived_by_type = [0] * m
        self.lost = 0
        self.lost_by_type = [0] * m
        self.delivered = 0
        self.delivered_by_type = [0] * m
        self.n_decisions = 0
        self.n_events = 0
        self.version = 0  # +1 at every change of a store (warehouse, buffers); policies may cache on it
        # Random streams, drawn in blocks.
        self._gaps: list[int] = []
        self._types: list[int] = []
        self._gk = 0
        self._asm: list[list[int]] = [[] for _ in range(m)]
        self._ak = [0] * m
        self._glob: tuple = ()
        self._stale = True
        self._wake = False
        self.done = False
        self._bind()

    def _bind(self) -> None:
        """Drop the event loop (``_events``, which holds the state lists as local names); the next
        step starts a fresh one. Called wherever one of those lists is replaced; elsewhere they
        change in place."""
        self._loop = None

    def __getstate__(self) -> dict:
        return {**self.__dict__, "_loop": None}  # a generator does not pickle; it restarts

    def reset(self, seed: int | None = None) -> list[Decision]:
        """Start a new run at time 0: warehouse and buffers empty, every AGV empty at ``LD``.

        With ``seed`` the generator is re-seeded (same seed, same run); without, the run goes on
        drawing from the current generator (the first reset after construction uses its seed).
        Returns the first agent's Decision; the others follow, one per ``step``, at time 0.
        """
        if seed is not None:
            self.rng = np.random.default_rng(seed)
            self._seed = seed
        self._reset_state()
        heappush(self._heap, (self._next_gap(), _EV_ARRIVAL, 0, 0))
        self._ready.extend(range(self.n_agents))
        self._pending = -1
        return self._release()

    def step(self, actions: dict[int, int]) -> list[Decision]:
        """Start ``actions[agent]`` for the agent asked to decide, advance time to the next decision.

        ``actions`` maps the agent of the last Decision to a primitive (0..7) or ``goto(t)``.
        Returns the next Decision (a list of one; of every agent at the horizon).
        """
        j = self._pending
        if j < 0:
            if self.done:
                raise EnvError("AGVSim.step: the run reached its horizon; call reset() to start a new one")
            raise EnvError("AGVSim.step: call reset() before step()")
        try:
            a = actions[j]
            ok = len(actions) == 1 and (type(actions) is dict or isinstance(actions, Mapping))
        except (KeyError, TypeError, IndexError):
            ok = False
        if not ok:
            raise EnvError(
                f"AGVSim.step: actions must be {{{j}: action}} for agent {j}, the one asked to decide; got {actions!r}"
            )
        if self._drive(j, a, None) < 0:
            return self._end_at_horizon()
        return [self._decision(self._pending)]

    # ================================================================== actions
    def _as_action(self, a: Any, j: int) -> int:
        try:
            return _index(a)
        except TypeError:
            raise EnvError(f"agent {j}: action must be an integer, got {a!r}") from None

    def _illegal(self, j: int, a: int, why: str) -> None:
        names, n_act, g = self.action_names, self.n_actions, self._goto
        name = names[a] if 0 <= a < n_act else (f"GOTO({a - g})" if a >= g else repr(a))
        legal = [names[k] for k in range(n_act) if self._mask_bits(j) >> k & 1]
        raise EnvError(
            f"agent {j} at {self.layout.name(self._loc[j])} carrying {load_name(self._load[j], self.n_machines)} "
            f"(t={self._now / _PER_S:.6f} s): {name} is illegal: {why}; legal now: {', '.join(legal)}"
        )

    def _reject(self, j: int, a: int) -> None:
        """Raise the EnvError that says why action a of agent j is illegal now (``_drive`` has
        started every legal action itself, so a is illegal)."""
        loc, ld, n, m, g = self._loc[j], self._load[j], len(self._fwd), self.n_machines, self._goto
        if a >= g:
            self._illegal(j, a, f"there is no location {a - g} (0..{n - 1})" if a - g >= n else "the AGV is already there")
        if a == BRANCH:
            js = sorted((self.layout.name(v) for v in self.layout.junctions), key=lambda s: (len(s), s))
            self._illegal(j, a, f"not at a junction ({', '.join(js[:8])}{', ...' if len(js) > 8 else ''})")
        if LOAD1 <= a <= LOAD4 or WAIT < a < g:
            i = self._ltype[a]
            if i < 0:
                self._illegal(j, a, f"there is no machine {a - LOAD1 + 1} (this factory has {m})")
            if ld != EMPTY:
                self._illegal(j, a, "the AGV already carries an item")
            if loc == self._LD:
                self._illegal(j, a, f"no part {i + 1} in the warehouse")
            if loc == self._pick[i]:
                self._illegal(j, a, f"no assembly waiting at P{i + 1}")
            self._illegal(j, a, f"type {i + 1} is loaded only at LD (parts) or P{i + 1} (assemblies)")
        if a == UNLOAD:
            if ld == EMPTY:
                self._illegal(j, a, "the AGV is empty")
            if ld <= m:
                if loc != self._drop[ld - 1]:
                    self._illegal(j, a, f"part {ld} is unloaded only at D{ld}")
                self._illegal(j, a, f"the drop-off buffer of machine {ld} is full")
            self._illegal(j, a, "assemblies are unloaded only at UD")
        self._illegal(j, a, f"unknown action code (primitives 0..{self.n_actions - 1}, GOTO+t = {g}+t for t in 0..{n - 1})")

    def _wake_waiting(self) -> None:
        """End the waits that began before now (the shared observation just changed)."""
        now = self._now
        keep = []
        for k in self._waiting:
            if self._wstart[k] < now:
                self._tok[k] += 1  # its timeout in the heap is now stale
                self._op[k] = _OP_NONE
                self._ev[k] = _WOKE
                self._ready.append(k)
            else:
                keep.append(k)
        self._waiting[:] = keep

    # ================================================================== congestion
    def _advance(self, j: int, now: int) -> int:
        """Congestion: agent j, moving towards ``_arg[j]`` and standing on ``_cell[j]``, sets off
        into its next cell if nobody holds it, else joins the cell's queue. Returns when j will be
        in it, or ``now`` if it waits (the caller's event at ``now`` is then a placeholder that
        ``_hop_end`` skips; the grant re-arms j with a fresh token)."""
        cur = self._cell[j]
        nxt = self._br[cur] if self._next[cur][self._arg[j]] else self._fwd[cur]
        self._hop[j] = nxt
        if self._free[nxt]:
            self._cell[j] = nxt
            self._tail[j] = -1 if self._free[cur] else cur
            return now + self._tt
        if self._occ[nxt] < 0:
            self._occ[nxt] = j
            self._cell[j] = nxt
            self._tail[j] = -1 if self._free[cur] else cur
            return now + self._tt
        self._queue[nxt].append(j)
        self._nblk[cur] += 1
        return now

    def _hop_end(self, j: int, now: int) -> bool:
        """Congestion: an event of moving agent j. It has fully entered ``_cell[j]``: the cell it
        came from is free again and goes to the first AGV queued for it. False: j has reached
        its destination (the move ends as without congestion); True: j sets off into the next
        cell of its way (or waits for it), or the event is the placeholder of a wait."""
        c = self._cell[j]
        if c != self._hop[j]:
            return True  # still waiting to enter _hop[j]: the placeholder of a blocked start
        tail = self._tail[j]
        if tail >= 0:
            self._tail[j] = -1
            q = self._queue[tail]
            if q:  # the first AGV queued for it sets off into it now, with a fresh token
                k = q.popleft()
                self._occ[tail] = k
                self._nblk[self._cell[k]] -= 1
                self._tail[k] = -1 if self._free[self._cell[k]] else self._cell[k]
                self._cell[k] = tail
                self._tok[k] += 1
                t = now + self._tt
                self._tend[k] = t
                heappush(self._heap, (t, _EV_AGENT, k, self._tok[k]))
            else:
                self._occ[tail] = -1
        self._loc[j] = c
        if c == self._arg[j]:
            self._hop[j] = -1
            return False
        self.n_events += 1
        t = self._advance(j, now)
        if t != now:
            self._tend[j] = t
            heappush(self._heap, (t, _EV_AGENT, j, self._tok[j]))
        return True

    def held_cell(self, agent: int) -> int:
        """The cell ``agent`` is on: where it stands, or, while it drives, the cell it is entering
        (without congestion, its location: AGVs are points and hold nothing)."""
        return self._cell[agent] if self._congest else self._loc[agent]

    def held_cells(self, agent: int) -> tuple[int, ...]:
        """Congestion: the limited cells ``agent`` holds -- the one it stands on, or while it
        drives the one it is leaving and the one it is entering (unlimited cells are not held)."""
        if not self._congest:
            return ()
        return tuple(c for c in (self._tail[agent], self._cell[agent]) if c >= 0 and not self._free[c])

    def waiting_for_cell(self, agent: int) -> int | None:
        """Congestion: the cell ``agent`` is queued to enter (another AGV holds it), else None."""
        if not self._congest or self._hop[agent] < 0 or self._cell[agent] == self._hop[agent]:
            return None
        return self._hop[agent]

    def wait_for_cycle(self) -> list[int] | None:
        """Congestion: AGVs that each wait for a cell the next one holds, in a cycle (a deadlock),
        or None. By the layout check (``Layout.limited_cycle``) it is always None (tested)."""
        if not self._congest:
            return None
        for j0 in range(self.n_agents):
            seen: list[int] = []
            j = j0
            while j >= 0 and j not in seen:
                c = self.waiting_for_cell(j)
                if c is None:
                    break
                seen.append(j)
                j = self._occ[c]
            else:
                if j >= 0:
                    return seen[seen.index(j):]
        return None

    def _congestion_violations(self) -> list[str]:
        out = []
        L, free = self.layout, self._free
        holders: dict[int, list[int]] = {}
        for j in range(self.n_agents):
            for c in self.held_cells(j):
                holders.setdefault(c, []).append(j)
            c = self.waiting_for_cell(j)
            moving = self._hop[j] >= 0 and c is None
            if self._hop[j] >= 0 and self._op[j] != _OP_MOVE and j not in self._ready:
                out.append(f"AGV {j} is entering a cell but not moving")
            if self._tail[j] >= 0 and not moving:
                out.append(f"AGV {j} holds the cell behind it without moving")
            if c is not None:
                if list(self._queue[c]).count(j) != 1:
                    out.append(f"AGV {j} waits for {L.name(c)} but is not in its queue once")
                if free[c] or self._occ[c] < 0:
                    out.append(f"AGV {j} waits for {L.name(c)}, which has room (a lost wake-up)")
            elif self._hop[j] < 0 and self._cell[j] != self._loc[j]:
                out.append(f"AGV {j} is on {L.name(self._cell[j])} but stands at {L.name(self._loc[j])}")
        for c in range(L.n):
            hs = holders.get(c, [])
            if free[c]:
                if self._occ[c] != -1 or self._queue[c]:
                    out.append(f"unlimited cell {L.name(c)} has a holder or a queue")
            else:
                if len(hs) > 1:
                    out.append(f"congestion: AGVs {hs} share the cell {L.name(c)}")
                if self._occ[c] != (hs[0] if hs else -1):
                    out.append(f"cell {L.name(c)}: recorded holder {self._occ[c]}, actual {hs}")
            waiting_here = sum(1 for j in range(self.n_agents) if self._cell[j] == c and self.waiting_for_cell(j) is not None)
            if self._nblk[c] != waiting_here:
                out.append(f"cell {L.name(c)}: {self._nblk[c]} AGVs counted waiting there, {waiting_here} actual")
            if any(self.waiting_for_cell(j) != c for j in self._queue[c]):
                out.append(f"cell {L.name(c)}: an AGV in its queue does not wait for it")
        cyc = self.wait_for_cycle()
        if cyc:
            out.append(f"deadlock: AGVs {cyc} wait for each other's cells")
        return out

    # ================================================================== the event loop
    def _drive(self, j: int, a: int, decide: Callable[[int, int, int], int] | None) -> int:
        """Start action ``a`` of agent ``j``, run to the next release (see ``_events``), return the
        released agent (-1 at the horizon)."""
        loop = self._loop
        if loop is None:
            loop = self._loop = self._events()
            next(loop)
        try:
            return loop.send((j, a, decide))
        except BaseException:
            self._loop = None  # the generator has finished; the next call starts a fresh one
            raise

    def _events(self):
        """The simulator's hot loop, shared by ``step`` and ``run_policy``; a generator, so that its
        forty local names stay bound from one ``step`` to the next (``_bind`` drops it when the
        state lists are replaced).

        Each ``send((j, a, decide))`` starts action ``a`` of agent ``j``; processes events in time
        order until some agent's action has ended and every event at that instant is done;
        releases the lowest such agent. Without ``decide`` it yields that agent (``step`` builds
        its Decision); with ``decide``, it does the Decision's bookkeeping without building it and
        goes on with ``decide(agent, location, load)``'s action. It yields -1 when the horizon
        comes first. Every action starts and ends here, on local names; arrivals, machines,
        deliveries and the error messages are methods.
        """
        heap, ready, waiting, tok, ops, args = self._heap, self._ready, self._waiting, self._tok, self._op, self._arg
        locs, loads, evs, tend, tdec, acc, wstart = self._loc, self._load, self._ev, self._tend, self._tdec, self._acc, self._wstart
        wh_items, wh_out, wh_times, busy = self.wh_items, self.wh_out, self.wh_times, self.busy
        in_items, in_inc, out_items, out_res, out_times = self.in_items, self.in_inc, self.out_items, self.out_res, self.out_times
        fwd, br, dist, arrived_ev, pick, drop, LD, UD = self._fwd, self._br, self._dist, self._arrived_ev, self._pick, self._drop, self._LD, self._UD
        n_loc, cap, tt, tload, tunload, twait, hz = len(self._fwd), self._cap, self._tt, self._tload, self._tunload, self._twait, self._hz
        MOVE, WAITING, AGENT, ARRIVAL, NONE = _OP_MOVE, _OP_WAIT, _EV_AGENT, _EV_ARRIVAL, _OP_NONE
        M, GOTO, ltype, congest = self.n_machines, self._goto, self._ltype, self._congest
        lmax = LOAD1 + min(M, 4) - 1  # the last of LOAD1..LOAD4 this factory has (then 8.. for M > 4)
        ev_loaded_part, ev_loaded_asm, ev_unloaded_part = self._ev_loaded_part, self._ev_loaded_asm, self._ev_unloaded_part
        released = None
        while True:
            j, a, decide = yield released
            now = self._now
            nev = ndec = 0  # counters, added to the attributes on the way out
            self._pending = -1
            try:
                while True:
                    # ---- start the action (an error leaves the state untouched and j pending)
                    try:
                        if type(a) is not int:
                            a = self._as_action(a, j)
                        # (the conditions are disjoint: their order only saves comparisons)
                        if a == WAIT:
                            ops[j] = WAITING
                            waiting.append(j)
                            wstart[j] = now
                            t = now + twait
                        elif a >= GOTO and a - GOTO < n_loc and a != GOTO + locs[j]:
                            ops[j] = MOVE
                            args[j] = a - GOTO
                            # congested: cell by cell (at `now`: a placeholder event, it waits)
                            t = self._advance(j, now) if congest else now + dist[locs[j]][a - GOTO] * tt
                        elif a == FORWARD:
                            ops[j] = MOVE
                            args[j] = fwd[locs[j]]
                            t = self._advance(j, now) if congest else now + tt
                        elif a == BRANCH and br[locs[j]] >= 0:
                            ops[j] = MOVE
                            args[j] = br[locs[j]]
                            t = self._advance(j, now) if congest else now + tt
                        elif a == UNLOAD and loads[j] != EMPTY:
                            ld = loads[j]
                            if ld <= M:  # a part into its drop-off buffer: the slot is reserved now
                                i = ld - 1
                                if locs[j] != drop[i] or in_items[i] + in_inc[i] >= cap:
                                    self._reject(j, a)
                                in_inc[i] += 1
                                self.version += 1
                                self._stale = True
                                if waiting:
                                    self._wake_waiting()
                                ops[j] = _OP_UNLOAD_D
                            else:
                                if locs[j] != UD:
                                    self._reject(j, a)
                                i = ld - M - 1
                                ops[j] = _OP_UNLOAD_UD
                            args[j] = i
                            t = now + tunload
                        elif (LOAD1 <= a <= lmax or WAIT < a < GOTO) and loads[j] == EMPTY:
                            # A load takes the item out of what others may load when it starts.
                            i = ltype[a]
                            loc = locs[j]
                            if loc == LD and wh_items[i]:
                                wh_items[i] -= 1
                                wh_out[i] += 1
                                wh_times[i].popleft()
                                self.version += 1
                                if not wh_items[i]:  # the warehouse bit drops: waits end
                                    self._stale = True
                                    if waiting:
                                        self._wake_waiting()
                                ops[j] = _OP_LOAD_WH
                            elif loc == pick[i] and out_items[i]:
                                out_items[i] -= 1
                                out_res[i] += 1
                                out_times[i].popleft()
                                self.version += 1
                                self._stale = True
                                if waiting:
                                    self._wake_waiting()
                                ops[j] = _OP_LOAD_P
                            else:
                                self._reject(j, a)
                            args[j] = i
                            t = now + tload
                        else:
                            self._reject(j, a)
                    except BaseException:
                        self._pending = j
                        raise
                    tend[j] = t
                    heappush(heap, (t, AGENT, j, tok[j]))
                    # ---- events in time order until an agent is ready and its instant is done
                    while True:
                        if ready:  # (the heap always holds the next arrival)
                            if heap[0][0] != now:
                                break
                        elif heap[0][0] > hz:
                            break
                        t, cls, ent, tk = heappop(heap)
                        if t < now:  # pragma: no cover - impossible by construction; never let it pass silently
                            raise RuntimeError(f"AGVSim: time went back from {now} to {t}")
                        now = t
                        if cls == AGENT:
                            if tk != tok[ent]:
                                continue  # the timeout of a WAIT that was cut short
                            op = ops[ent]
                            if op == MOVE:
                                if congest and self._hop_end(ent, now):
                                    continue  # congested: on into its next cell, or waiting for it
                                nev += 1
                                ready.append(ent)
                                dest = args[ent]
                                locs[ent] = dest
                                evs[ent] = arrived_ev[dest]
                                continue
                            nev += 1
                            ready.append(ent)
                            if op == WAITING:
                                waiting.remove(ent)
                                evs[ent] = _NO_EVENTS
                                continue
                            i = args[ent]
                            self._now = now
                            if op == _OP_LOAD_WH:  # the item is on the AGV, its slot free again
                                wh_out[i] -= 1
                                self.version += 1
                                loads[ent] = i + 1
                                evs[ent] = ev_loaded_part[i]
                                continue
                            if op == _OP_LOAD_P:
                                out_res[i] -= 1
                                self.version += 1
                                loads[ent] = M + 1 + i
                                evs[ent] = ev_loaded_asm[i]
                            elif op == _OP_UNLOAD_D:  # the part enters the buffer
                                in_inc[i] -= 1
                                in_items[i] += 1
                                self.version += 1
                                loads[ent] = EMPTY
                                evs[ent] = ev_unloaded_part[i]
                            else:
                                self._deliver(ent, i)
                                continue
                            if not busy[i]:
                                self._try_start(i)
                        else:
                            nev += 1
                            self._now = now
                            if cls == ARRIVAL:
                                self._arrival()
                            else:
                                self._machine_done(ent)
                        if self._wake:
                            self._wake = False
                            if waiting:
                                self._wake_waiting()
                    self._now = now
                    if not ready:  # the horizon
                        released = -1
                        break
                    # ---- release the lowest ready agent (ready is one agent but at ties)
                    j = ready.pop()
                    if ready:
                        ready.append(j)
                        j = ready.pop(ready.index(min(ready)))
                    ops[j] = NONE
                    if decide is None:
                        self._pending = released = j
                        break
                    tdec[j] = now  # _decision's bookkeeping, minus the Decision
                    acc[j] = 0.0
                    ndec += 1
                    try:
                        a = decide(j, locs[j], loads[j])
                    except BaseException:
                        self._pending = j
                        raise
            finally:
                self.n_events += nev
                self.n_decisions += ndec

    def _release(self) -> list[Decision]:
        ready = self._ready
        j = ready.pop() if len(ready) == 1 else ready.pop(ready.index(min(ready)))
        self._pending = j
        self._op[j] = _OP_NONE
        return [self._decision(j)]

    def _decision(self, j: int, events: frozenset | None = None) -> Decision:
        now = self._now
        tdec, acc = self._tdec, self._acc
        dt = now - tdec[j]
        tdec[j] = now
        r = acc[j]
        acc[j] = 0.0
        self.n_decisions += 1
        if self._stale:
            self._rebuild_glob()
        loc = self._loc[j]
        mask = self._fixed_mask[loc]
        if mask is None:
            mask = self._masks[self._mask_bits(j)]
        return _new_decision(
            Decision,
            (
                j,
                (loc, self._load[j]) + self._glob,
                dt / _PER_S,
                r,
                _exp(-self._beta * dt),
                self._ev[j] if events is None else events,
                mask,
            ),
        )

    def run_policy(self, decide: Callable[[int, int, int], int]) -> list[Decision]:
        """Drive every agent with ``decide(agent, location, load) -> action`` until the horizon.

        The fast path for heuristic policies that need no Decision objects (the dispatching
        rules): it runs the same event loop and releases agents in the same order as
        ``step``, so the run, the counters and ``get_state()`` are identical to calling
        ``step({d.agent: decide(d.agent, d.obs[0], d.obs[1])})`` on every Decision (tested).
        Call it after ``reset()`` (or mid-run, for the agent now pending); needs a horizon.
        Returns the horizon's Decisions (one per agent). If ``decide`` raises or returns an
        illegal action, the error propagates with that agent pending and the state as the
        ``step`` loop has it at that Decision; ``n_decisions`` and ``n_events`` are brought up
        to date when it returns or raises (not during ``decide``).
        """
        if self._hz >= 1 << 62:
            raise EnvError("AGVSim.run_policy: the sim needs a horizon (AGVSim(..., horizon=T))")
        j = self._pending
        if j < 0:
            raise EnvError("AGVSim.run_policy: call reset() first (or the run is done)")
        a = decide(j, self._loc[j], self._load[j])
        self._drive(j, a, decide)
        return self._end_at_horizon()

    def _end_at_horizon(self) -> list[Decision]:
        """Stop at the horizon: one Decision for every agent, the run is done."""
        self._now = self._hz
        self._waiting.clear()
        self._ready.clear()
        self._pending = -1
        self.done = True
        return [self._decision(j, _HORIZON) for j in range(self.n_agents)]

    def _deliver(self, j: int, i: int) -> None:
        """Agent j's unload at UD ended: assembly i leaves the system; the reward accrues."""
        self._load[j] = EMPTY
        self.delivered += 1
        self.delivered_by_type[i] += 1
        self._ev[j] = self._ev_delivered[i]
        now = self._now
        b = self._beta
        acc = self._acc
        if self._team:
            td = self._tdec
            if b == 0.0:
                for k in range(self.n_agents):
                    acc[k] += 1.0
            else:
                for k in range(self.n_agents):
                    acc[k] += math.exp(-b * (now - td[k]))
        else:
            acc[j] += 1.0 if b == 0.0 else math.exp(-b * (now - self._tdec[j]))

    def _arrival(self) -> None:
        k = self._gk
        if k >= len(self._types):
            self._refill_arrivals()
            k = 0
        i = self._types[k]
        self._gk = k = k + 1
        self.arrived += 1
        self.arrived_by_type[i] += 1
        wh = self.wh_items
        if wh[i] + self.wh_out[i] >= self._whcap:
            self.lost += 1
            self.lost_by_type[i] += 1
        else:
            wh[i] += 1
            self.wh_times[i].append(self._now)
            self.version += 1
            if wh[i] == 1:
                self._stale = self._wake = True
        if k >= len(self._gaps):  # _next_gap, inlined (in the slow regime arrivals are most events)
            self._refill_arrivals()
            k = 0
        heappush(self._heap, (self._now + self._gaps[k], _EV_ARRIVAL, 0, 0))

    def _next_gap(self) -> int:
        k = self._gk
        if k >= len(self._gaps):
            self._refill_arrivals()
            k = 0
        return self._gaps[k]

    def _refill_arrivals(self) -> None:
        # A block of (gap to the next arrival, type of this arrival) pairs. _next_gap reads
        # gap k for the arrival that _arrival will give type k, so each arrival uses one pair.
        g = self.rng.uniform(self._gap_lo, self._gap_hi, _BLOCK)
        self._gaps = np.rint(g * _PER_S).astype(np.int64).tolist()
        self._types = self.rng.choice(self.n_machines, size=_BLOCK, p=self._mix).tolist()
        self._gk = 0

    def _try_start(self, i: int) -> None:
        """Machine i starts a part if idle, its input holds a part and its output has room."""
        if self.in_items[i] and self.out_items[i] + self.out_res[i] < self._cap:
            self.in_items[i] -= 1
            self.busy[i] = True
            self.version += 1
            k = self._ak[i]
            blk = self._asm[i]
            if k >= len(blk):
                x = self.rng.normal(self._asm_mu[i], self._asm_sd[i], _BLOCK)
                np.maximum(x, self.config.assembly_min, out=x)
                blk = self._asm[i] = np.rint(x * _PER_S).astype(np.int64).tolist()
                k = 0
            self._ak[i] = k + 1
            t = self._now + blk[k]
            self._mend[i] = t
            heappush(self._heap, (t, _EV_MACHINE, i, 0))
            self._stale = self._wake = True

    def _machine_done(self, i: int) -> None:
        self.busy[i] = False
        self.version += 1
        self.out_items[i] += 1
        self.out_times[i].append(self._now)
        self._stale = self._wake = True
        self._try_start(i)

    # ================================================================== observation / mask
    def _rebuild_glob(self) -> None:
        ii, ic = self.in_items, self.in_inc
        self._glob = (
            tuple(ii[i] + ic[i] for i in range(self.n_machines))
            + tuple(self.out_items)
            + tuple(1 if w else 0 for w in self.wh_items)
        )
        self._stale = False

    def _mask_bits(self, j: int) -> int:
        loc = self._loc[j]
        ld = self._load[j]
        bits = self._base_bits[loc]
        kind = self._kind[loc]
        if ld == EMPTY:
            if kind == _K_LD:
                for w, b in zip(self.wh_items, self._lbit):
                    if w:
                        bits |= b
            elif kind == _K_PICK:
                i = self._station[loc]
                if self.out_items[i]:
                    bits |= self._lbit[i]
        elif ld <= self.n_machines:
            if kind == _K_DROP:
                i = ld - 1
                if self._station[loc] == i and self.in_items[i] + self.in_inc[i] < self._cap:
                    bits |= _BIT_UNLOAD
        elif kind == _K_UD:
            bits |= _BIT_UNLOAD
        return bits

    def observe(self, agent: int) -> tuple:
        """Agent's current observation (also while it is busy: its location is where it set off)."""
        if self._stale:
            self._rebuild_glob()
        return (self._loc[agent], self._load[agent]) + self._glob

    def action_mask(self, agent: int) -> np.ndarray:
        """The agent's mask of legal primitives in the current state (shared, read-only)."""
        return self._masks[self._mask_bits(agent)]

    # ================================================================== queries
    def goto(self, t: int) -> int:
        """This factory's macro action code that drives to location ``t`` (``goto_base(M) + t``)."""
        return self._goto + t

    def load_code(self, i: int) -> int:
        """The primitive that loads an item of type ``i`` (1..M)."""
        return self._lcode[i - 1]

    @property
    def time(self) -> float:
        """Simulated time in seconds."""
        return self._now / _PER_S

    @property
    def pending(self) -> int | None:
        """The agent asked to decide (whose action ``step`` expects), or None."""
        return None if self._pending < 0 else self._pending

    def throughput(self) -> float:
        """Assemblies delivered per simulated second so far (0 at time 0)."""
        return self.delivered / (self._now / _PER_S) if self._now else 0.0

    def location(self, agent: int) -> int:
        return self._loc[agent]

    def load(self, agent: int) -> int:
        return self._load[agent]

    def counts(self) -> dict[str, int]:
        """Where every part that ever arrived is now, recounted from the state (not from counters).

        The conservation law: ``arrived == waiting + carried + buffered + in_machines + delivered + lost``.
        """
        return {
            "arrived": self.arrived,
            "waiting": sum(self.wh_items) + sum(self.wh_out),
            "carried": sum(1 for x in self._load if x != EMPTY),
            "buffered": sum(self.in_items) + sum(self.out_items) + sum(self.out_res),
            "in_machines": sum(1 for b in self.busy if b),
            "delivered": self.delivered,
            "lost": self.lost,
        }

    def invariant_violations(self) -> list[str]:
        """Every broken invariant (conservation, capacities, counters), as messages; [] if none."""
        out = []
        c = self.counts()
        total = c["waiting"] + c["carried"] + c["buffered"] + c["in_machines"] + c["delivered"] + c["lost"]
        if total != c["arrived"]:
            out.append(f"conservation: arrived {c['arrived']} != accounted {total} ({c})")
        cap, wcap = self._cap, self._whcap
        for i in range(self.n_machines):
            if min(self.wh_items[i], self.wh_out[i], self.in_items[i], self.in_inc[i], self.out_items[i], self.out_res[i]) < 0:
                out.append(f"type {i + 1}: a negative store count")
            if self.wh_items[i] + self.wh_out[i] > wcap:
                out.append(f"warehouse type {i + 1} over capacity")
            if self.in_items[i] + self.in_inc[i] > cap:
                out.append(f"input buffer {i + 1} over capacity")
            if self.out_items[i] + self.out_res[i] > cap:
                out.append(f"output buffer {i + 1} over capacity")
            if len(self.wh_times[i]) != self.wh_items[i] or len(self.out_times[i]) != self.out_items[i]:
                out.append(f"type {i + 1}: request time queues out of step with the stores")
            if not self.busy[i] and self.in_items[i] and self.out_items[i] + self.out_res[i] < cap:
                out.append(f"machine {i + 1} idle although it could start")
            if self.arrived_by_type[i] < self.lost_by_type[i]:
                out.append(f"type {i + 1}: more lost than arrived")
        if sum(self.delivered_by_type) != self.delivered or sum(self.arrived_by_type) != self.arrived:
            out.append("per-type counters do not add up")
        loading = {i: 0 for i in range(self.n_machines)}
        unloading = {i: 0 for i in range(self.n_machines)}
        ended = set(self._ready)  # actions that ended at this instant; the agents await release
        for j in range(self.n_agents):
            if j in ended:
                continue
            if self._op[j] == _OP_LOAD_WH:
                loading[self._arg[j]] += 1
            elif self._op[j] == _OP_UNLOAD_D:
                unloading[self._arg[j]] += 1
        for i in range(self.n_machines):
            if loading[i] != self.wh_out[i]:
                out.append(f"warehouse type {i + 1}: {self.wh_out[i]} reserved but {loading[i]} AGVs loading")
            if unloading[i] != self.in_inc[i]:
                out.append(f"input buffer {i + 1}: {self.in_inc[i]} reserved but {unloading[i]} AGVs unloading")
        if self._congest:
            out += self._congestion_violations()
        return out

    # ================================================================== checkpoints
    _STATE_LISTS = (
        "_tok", "_loc", "_load", "_op", "_arg", "_tend", "_tdec", "_acc", "_waiting", "_wstart", "_ready",
        "wh_items", "wh_out", "in_items", "in_inc", "out_items", "out_res", "busy", "_mend",
        "arrived_by_type", "lost_by_type", "delivered_by_type", "_gaps", "_types", "_ak",
    )
    _CONGESTION_LISTS = ("_cell", "_tail", "_hop", "_occ", "_nblk")
    _STATE_SCALARS = (
        "_now", "_gk", "_pending", "done", "arrived", "lost", "delivered", "n_decisions", "n_events", "version",
    )

    def get_state(self) -> dict[str, Any]:
        """The full simulator state as plain python (ints, floats, str, bool, lists, dicts): JSON-
        and ``torch.load(weights_only=True)``-safe. ``set_state`` on a sim with the same config
        resumes it exactly (same future for the same actions)."""
        s: dict[str, Any] = {"format": "AGVSim/1", "config": self.config.to_dict(), "horizon": self.horizon}
        for k in self._STATE_SCALARS:
            s[k] = getattr(self, k)
        for k in self._STATE_LISTS:
            s[k] = list(getattr(self, k))
        s["_heap"] = [list(e) for e in self._heap]
        s["_ev"] = [sorted(e) for e in self._ev]
        s["wh_times"] = [list(q) for q in self.wh_times]
        s["out_times"] = [list(q) for q in self.out_times]
        s["_asm"] = [list(b) for b in self._asm]
        s["rng"] = _plain(self.rng.bit_generator.state)
        if self._congest:  # (absent otherwise, so the paper's states read as they always did)
            for k in self._CONGESTION_LISTS:
                s[k] = list(getattr(self, k))
            s["_queue"] = [list(q) for q in self._queue]
        return s

    def set_state(self, state: dict[str, Any]) -> None:
        """Restore a state from :meth:`get_state` (raises EnvError if it does not fit this sim)."""
        if not isinstance(state, dict) or state.get("format") != "AGVSim/1":
            raise EnvError("AGVSim.set_state: not a state from AGVSim.get_state (format AGVSim/1)")
        if state.get("config") != self.config.to_dict():
            raise EnvError("AGVSim.set_state: the state was saved with a different AGVConfig")
        try:
            for k in self._STATE_SCALARS:
                setattr(self, k, state[k])
            for k in self._STATE_LISTS:
                setattr(self, k, list(state[k]))
            self.busy = [bool(b) for b in self.busy]
            self._heap = [tuple(e) for e in state["_heap"]]
            self._ev = [frozenset(e) for e in state["_ev"]]
            self.wh_times = [deque(q) for q in state["wh_times"]]
            self.out_times = [deque(q) for q in state["out_times"]]
            self._asm = [list(b) for b in state["_asm"]]
            if self._congest:
                for k in self._CONGESTION_LISTS:
                    setattr(self, k, list(state[k]))
                self._queue = [deque(q) for q in state["_queue"]]
            h = state["horizon"]
            self.horizon = h
            self._hz = 1 << 62 if h is None else _ticks(h)
            bg = getattr(np.random, state["rng"]["bit_generator"])()
            bg.state = state["rng"]
            self.rng = np.random.Generator(bg)
        except (KeyError, TypeError, ValueError, AttributeError) as e:
            raise EnvError(f"AGVSim.set_state: malformed state ({type(e).__name__}: {e})") from None
        finally:
            self._bind()
        self._stale = True
        self._wake = False

    # ================================================================== rendering
    def render(self) -> str:
        """The map with the AGVs (``@j``; ``@*`` where several share a cell), then the state. An
        AGV is drawn at its location, the cell its status line names: under congestion a moving
        AGV holds the next cell too, but stands where it set off until it has fully entered it."""
        L = self.layout
        rows = [r[:] for r in L.grid()]
        at: dict[int, list[int]] = {}
        for j in range(self.n_agents):
            at.setdefault(self._loc[j], []).append(j)
        cw = len(rows[0][0])
        for v, js in at.items():
            x, y = L.coords[v]
            tag = f"@{js[0]}" if len(js) == 1 else "@*"
            rows[y][x] = (tag if len(tag) <= cw else "@*").ljust(cw)
        lines = [" ".join(r).rstrip() for r in rows]
        cap = self._cap
        t = self._now / _PER_S
        lines.append(
            f"t = {t:.3f} s   delivered {self.delivered} ({self.throughput():.4f}/s)   "
            f"arrived {self.arrived}   lost {self.lost}"
        )
        lines.append(
            "warehouse  "
            + "  ".join(f"part{i + 1} {self.wh_items[i] + self.wh_out[i]}/{self._whcap}" for i in range(self.n_machines))
        )
        for i in range(self.n_machines):
            inn = self.in_items[i] + self.in_inc[i]
            out = self.out_items[i] + self.out_res[i]
            state = f"busy until {self._mend[i] / _PER_S:.3f} s" if self.busy[i] else "idle"
            lines.append(
                f"machine {i + 1}  in [{'#' * inn}{'.' * (cap - inn)}]  {state:<22} out [{'#' * out}{'.' * (cap - out)}]"
            )
        ended = set(self._ready) | {self._pending}
        for j in range(self.n_agents):
            op = self._op[j]
            if op == _OP_NONE or j in ended:
                doing = "deciding"
            elif op == _OP_MOVE and self.waiting_for_cell(j) is not None:
                c = self.waiting_for_cell(j)
                doing = f"moving to {L.name(self._arg[j])}, waiting to enter {L.name(c)} (AGV {self._occ[c]} is there)"
            elif op == _OP_MOVE:
                doing = f"moving to {L.name(self._arg[j])} until {self._tend[j] / _PER_S:.3f} s"
            else:
                doing = f"{_OP_NAMES[op]} until {self._tend[j] / _PER_S:.3f} s"
            lines.append(f"AGV {j}  at {L.name(self._loc[j]):<4} carrying {load_name(self._load[j], self.n_machines):<10}  {doing}")
        return "\n".join(lines)

    def __repr__(self) -> str:
        return f"AGVSim(t={self.time:.3f}s, agents={self.n_agents}, delivered={self.delivered})"


def _plain(x: Any) -> Any:
    """numpy scalars inside nested dicts/lists -> python scalars."""
    if isinstance(x, dict):
        return {k: _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if isinstance(x, np.generic):
        return x.item()
    return x
