"""The guide path of the AGV shop floor as data: a small map format, the paper's map, a generator.

A *layout* is a one-way graph of cells on a grid. Every cell has a *forward* successor; a
*junction* also has a *branch* successor. An AGV moves one cell per primitive move (every move
takes ``travel_time`` seconds). Some cells have roles: the loading deck ``LD`` (where parts
arrive: the warehouse), the unloading deck ``UD`` (where assemblies leave), and for each
machine i = 1..M its drop-off point ``Di`` (input buffer) and pick-up point ``Pi`` (output
buffer). M, the number of machines and of part types, is the number of ``Di`` in the map.

**The map format** (``parse_map(text)``; ``Layout.to_map()`` writes it). One line per grid row
(y = 0, 1, ... downwards), whitespace-separated tokens, one per column (x = 0, 1, ...
eastwards); lines that are empty or start with ``#`` are skipped, so a map may carry comments
(they are no rows: an error names the row, the column and the text line).
A token is

=============  =================================================================================
``.``          no cell (floor); a row may stop early, the rest is floor
``>`` ``<``    a plain path cell; its forward successor is the neighbouring cell east (``>``), west
``^`` ``v``    (``<``), north (``^``, the row above) or south (``v``, the row below)
``NAME>``      a named cell, forward successor in the direction of the arrow (``LD>``, ``D3v``)
``NAME>v``     a junction: forward successor first (``>``), branch successor second (``v``);
               ``>v`` without a name is an unnamed junction
``NAME``       no arrow: a label drawn on the map (``M1``), not a cell
=============  =================================================================================

A name is an upper-case letter followed by upper-case letters and digits (so ``v`` is always
an arrow; plain cells are called ``c<number>`` in events). ``LD``, ``UD`` and ``D1``/``P1`` .. ``DM``/``PM`` are required
(each exactly once, ``Di`` and ``Pi`` for every i in 1..M); every other name (``J1``, ``R1``,
``X``) only labels the cell -- it appears in events (``arrived:J1``) and on the map. Every arrow
must point at a cell, and every cell must be reachable from every other (strongly connected).

**Cell numbers.** Locations are integers 0..n-1: ``LD`` is 0 and the *main loop* (following
forward successors from ``LD`` until back at ``LD``) is numbered first, in driving order; then
the *branch paths*, one at a time, each numbered in driving order from a junction's branch
successor along forward successors up to the first cell already numbered. The branch paths
are taken station first: the one holding the lowest-numbered drop-off ``Di`` not yet numbered,
and once no remaining one holds a drop-off, the one whose junction has the lowest number.
(This numbers the paper's map exactly as it always was: loop, spurs 1..4, cross-link.)

**Congestion** (``AGVConfig.congestion``, ``envs/agv/sim.py``): ``LD``, ``UD``, every ``Di`` and
every ``Pi`` hold any number of AGVs (the decks and the stations' docks: the places where AGVs
load, unload and wait for work); every other cell holds at most one. The simulator cannot
deadlock when every directed cycle of the guide path passes through one of those unlimited
cells, i.e. when the *limited* cells form no cycle among themselves; ``Layout.limited_cycle()``
finds such a cycle, and a congested config on a map that has one is refused.

The paper's map (``PAPER_MAP``, ``LAYOUT``; the paper's Fig. 4), drawn as ``render()`` draws it::

      x: 0  1  2  3  4  5  6  7  8  9  10 11 12 13 14 15 16 17 18 19 20 21
    y 0  LD >  >  J1 >  >  R1 >  >  X  >  >  >  J2 >  >  R2 >  >  >  >  v
    y 1  ^        v  M1    ^        v           v  M2    ^              v
    y 2  ^        v        ^        v           v        ^              v
    y 3  ^        D1 >  >  P1       v           D2 >  >  P2             v
    y 4  ^                          v                                   v
    y 5  ^                          v                                   v
    y 6  ^                          v                                   v
    y 7  ^        P4 <  <  D4       v                    P3 <  <  D3    v
    y 8  ^        v        ^        v                    v        ^     v
    y 9  ^        v  M4    ^        v                    v  M3    ^     v
    y10  UD <  <  R4 <  <  J4 <  <  Y  <  <  <  <  <  <  R3 <  <  J3 <  <

- The **main loop** runs clockwise: the top lane eastbound from the loading deck ``LD``, down the
  east side, the bottom lane westbound to the unloading deck ``UD``, and up the west side back to
  ``LD``.
- **Station i** hangs off the loop as a U-shaped spur from junction ``Ji`` to the rejoin cell
  ``Ri``: its drop-off point ``Di`` (the machine's input buffer) comes first, its pick-up point
  ``Pi`` (the output buffer) second; machine ``Mi`` sits inside the U (not a location). At
  ``Ji`` the forward move bypasses the station (3 moves to ``Ri``), the branch move enters the
  spur (9 moves to ``Ri`` through ``Di`` and ``Pi``).
- The **cross-link** from ``X`` (top lane) south to ``Y`` (bottom lane, between stations 3 and 4)
  is a shortcut: it takes loaded parts from ``LD`` to station 4 and assemblies from station 1 to
  ``UD`` without the long way round the east side. Station 3 is only reachable the long way.

Shortest distances in moves (used by the rules and the capacity bound)::

    LD -> D1  6   LD -> D2 16   LD -> D3 36   LD -> D4 25      Di -> Pi  3
    P1 -> UD 25   P2 -> UD 39   P3 -> UD 19   P4 -> UD  6      UD -> LD 10

**Loops with k stations** (``loop_map(k, gap=2, depth=3, cross=False)``, ``loop_layout``; config
``layout: "loop:8"``): the paper's shape stretched: a clockwise rectangle, ``LD`` top left,
``UD`` bottom left, the west side 2 depth + 4 cells tall; stations 1..ceil(k/2) hang below the top
lane (west to east), the others above the bottom lane (east to west), each a U-shaped spur
``Ji -> Di -> Pi -> Ri`` like the paper's (``depth`` cells deep, ``Di -> Pi`` = 3 moves, the
bypass ``Ji -> Ri`` = 3 moves) with ``gap`` plain cells between one station's ``Ri`` and the next
``Jj``; ``cross=True`` adds a cross-link ``X -> Y`` from the top lane down to the bottom lane in
the free column nearest the middle. ``loop_map(8)`` (``layout: loop:8``; 136 cells)::

    LD >  >  J1 >  >  R1 >  >  J2 >  >  R2 >  >  J3 >  >  R3 >  >  J4 >  >  R4 >  v
    ^        v  M1    ^        v  M2    ^        v  M3    ^        v  M4    ^     v
    ^        v        ^        v        ^        v        ^        v        ^     v
    ^        D1 >  >  P1       D2 >  >  P2       D3 >  >  P3       D4 >  >  P4    v
    ^                                                                             v
    ^                                                                             v
    ^                                                                             v
    ^        P8 <  <  D8       P7 <  <  D7       P6 <  <  D6       P5 <  <  D5    v
    ^        v        ^        v        ^        v        ^        v        ^     v
    ^        v  M8    ^        v  M7    ^        v  M6    ^        v  M5    ^     v
    UD <  <  R8 <  <  J8 <  <  R7 <  <  J7 <  <  R6 <  <  J6 <  <  R5 <  <  J5 <  <

``get_layout(spec)`` gives the (cached, shared) layout of a config's ``layout`` string:
``"paper"``, ``"loop:K"`` with options ``loop:K:cross``, ``loop:K:gap=G``, ``loop:K:depth=D``
(any combination, e.g. ``loop:8:cross:gap=3``), or a map in the format above (any string
with a line break).
"""

from __future__ import annotations

import re
from collections import deque
from dataclasses import dataclass, field
from functools import lru_cache

N_STATIONS = 4  # stations of the paper's map (LAYOUT); a layout's own count is Layout.n_stations

_ARROWS = {">": (1, 0), "<": (-1, 0), "^": (0, -1), "v": (0, 1)}
_DIRS = {d: a for a, d in _ARROWS.items()}
_TOKEN = re.compile(r"^([A-Z][A-Z0-9]*)?([<>^v]{0,2})$")
_STATION = re.compile(r"^([DP])([1-9][0-9]*)$")
MAX_STATIONS = 64


class MapError(ValueError):
    """A map that does not follow the format (the message says where and why)."""


@dataclass(frozen=True)
class Layout:
    """The compiled guide path: integer locations, successors, distances, next moves, the map."""

    coords: tuple[tuple[int, int], ...]  # (x, y) of each location
    names: tuple[str, ...]  # "LD", "D1", ... for named locations, "" for plain cells
    forward: tuple[int, ...]  # forward successor of each location
    branch: tuple[int, ...]  # branch successor, -1 where the location is not a junction
    LD: int
    UD: int
    drop: tuple[int, ...]  # drop-off location of station 1..M (index 0..M-1)
    pick: tuple[int, ...]  # pick-up location of station 1..M
    dist: tuple[tuple[int, ...], ...] = field(repr=False)  # dist[a][b] = fewest moves a -> b
    next_move: tuple[tuple[int, ...], ...] = field(repr=False)  # 0 forward / 1 branch, a -> b
    index: dict = field(repr=False, default_factory=dict)  # name -> location
    labels: tuple[tuple[str, int, int], ...] = ()  # map labels that are not cells: (text, x, y)

    @property
    def n(self) -> int:
        return len(self.coords)

    @property
    def n_stations(self) -> int:
        """M: machines = part types = stations."""
        return len(self.drop)

    @property
    def junctions(self) -> list[int]:
        return [v for v, b in enumerate(self.branch) if b >= 0]

    @property
    def unlimited(self) -> tuple[bool, ...]:
        """Per cell: whether it holds any number of AGVs under congestion (LD, UD, Di, Pi)."""
        free = {self.LD, self.UD, *self.drop, *self.pick}
        return tuple(v in free for v in range(self.n))

    def name(self, v: int) -> str:
        """The location's name, or ``c<v>`` for a plain cell."""
        return self.names[v] or f"c{v}"

    def loc(self, name: str) -> int:
        """The location with this name (``"LD"``, ``"D3"``, ``"c17"``)."""
        if name in self.index:
            return self.index[name]
        if name.startswith("c") and name[1:].isdigit() and int(name[1:]) < self.n:
            return int(name[1:])
        raise KeyError(f"no location named {name!r}; named ones are {sorted(self.index)}")

    def path(self, a: int, b: int) -> list[int]:
        """The locations visited on a shortest path from a to b (b included, a not)."""
        out = []
        while a != b:
            a = self.branch[a] if self.next_move[a][b] == 1 else self.forward[a]
            out.append(a)
        return out

    def limited_cycle(self) -> list[int] | None:
        """A directed cycle of cells that each hold at most one AGV under congestion, or None.

        None is what makes congestion deadlock-free (``envs/agv/sim.py``): then every cycle of
        the guide path passes a deck or a dock, where any number of AGVs fit."""
        free = self.unlimited
        succ = [[s for s in (self.forward[v], self.branch[v]) if s >= 0 and not free[s]] for v in range(self.n)]
        state = [0] * self.n  # 0 new, 1 on the stack, 2 done
        for root in range(self.n):
            if free[root] or state[root]:
                continue
            stack = [(root, iter(succ[root]))]
            state[root] = 1
            while stack:
                v, it = stack[-1]
                for s in it:
                    if state[s] == 1:
                        cyc = [u for u, _ in stack]
                        return cyc[cyc.index(s):]
                    if state[s] == 0:
                        state[s] = 1
                        stack.append((s, iter(succ[s])))
                        break
                else:
                    state[v] = 2
                    stack.pop()
        return None

    def grid(self) -> list[list[str]]:
        """The map as rows of cells, each as wide as the longest name (2 characters on the paper's
        map): arrows for plain cells, names for named ones, the labels."""
        w = max(x for x, _ in self.coords) + 1
        h = max(y for _, y in self.coords) + 1
        cw = max([2] + [len(s) for s in self.names] + [len(t) for t, _, _ in self.labels])
        rows = [[" " * cw] * w for _ in range(h)]
        for v, (x, y) in enumerate(self.coords):
            if self.names[v]:
                rows[y][x] = self.names[v].ljust(cw)
                continue
            nx, ny = self.coords[self.forward[v]]
            rows[y][x] = _DIRS[(nx - x, ny - y)].ljust(cw)
        for text, x, y in self.labels:
            rows[y][x] = text.ljust(cw)
        return rows

    def ascii_map(self) -> str:
        return "\n".join(" ".join(r).rstrip() for r in self.grid())

    def to_map(self) -> str:
        """This layout in the map format (``parse_map`` reads it back to an equal layout)."""
        cells: dict[tuple[int, int], str] = {}
        for v, (x, y) in enumerate(self.coords):
            tok = self.names[v] + _arrow(self.coords, v, self.forward[v])
            if self.branch[v] >= 0:
                tok += _arrow(self.coords, v, self.branch[v])
            cells[x, y] = tok
        for text, x, y in self.labels:
            cells[x, y] = text
        return _write(cells)


def _arrow(coords, a: int, b: int) -> str:
    (x0, y0), (x1, y1) = coords[a], coords[b]
    try:
        return _DIRS[(x1 - x0, y1 - y0)]
    except KeyError:
        raise MapError(f"cells {coords[a]} and {coords[b]} are not neighbours") from None


def _write(cells: dict[tuple[int, int], str]) -> str:
    """Tokens at grid positions -> the map text, columns aligned."""
    w = max(x for x, _ in cells) + 1
    h = max(y for _, y in cells) + 1
    cw = max(len(t) for t in cells.values()) + 1
    lines = []
    for y in range(h):
        toks = [cells.get((x, y), ".") for x in range(w)]
        while toks and toks[-1] == ".":
            toks.pop()
        lines.append("".join(t.ljust(cw) for t in toks).rstrip() or ".")
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------- parsing
_ONE_LINE = " (the map is one line: in YAML write it as a | block, not >, which folds the rows into one)"


def parse_map(text: str) -> Layout:
    """Compile a map in the format of the module docstring (MapError saying where, if it is not one)."""
    if not isinstance(text, str):
        raise MapError(f"a map is a string, got {type(text).__name__}")
    try:
        return _parse_map(text)
    except MapError as e:  # no guide path fits in one row: say why a map came out as one
        rows = [r for r in text.splitlines() if r.strip() and not r.strip().startswith("#")]
        if len(rows) <= 1 and len(text.split()) > 1:
            raise MapError(f"{e}{_ONE_LINE}") from None
        raise


def _parse_map(text: str) -> Layout:
    cells: dict[tuple[int, int], tuple[str, str, str]] = {}  # (x, y) -> (name, forward dir, branch dir)
    labels: list[tuple[str, int, int]] = []
    line_of: list[int] = []  # the text line (from 1) of each row: comments and blank lines are no rows

    def at(x: int, y: int) -> str:
        return f"row {y}, column {x} (line {line_of[y]})"

    y = 0
    for number, raw in enumerate(text.splitlines(), 1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        line_of.append(number)
        for x, tok in enumerate(line.split()):
            if tok == ".":
                continue
            m = _TOKEN.match(tok)
            if not m or not (m.group(1) or m.group(2)):
                raise MapError(f"{at(x, y)}: {tok!r} is not a map token (., an arrow > < ^ v, NAME+arrow, "
                               f"NAME+two arrows for a junction, or a bare NAME as a label; NAME = A-Z then A-Z, 0-9)")
            name, arrows = m.group(1) or "", m.group(2)
            if not arrows:
                if name in ("LD", "UD") or _STATION.match(name):
                    raise MapError(f"{at(x, y)}: {name} must be a cell: give it an arrow (e.g. {name}>)")
                labels.append((name, x, y))
                continue
            if len(arrows) == 2 and arrows[0] == arrows[1]:
                raise MapError(f"{at(x, y)}: a junction {tok!r} needs two different directions")
            cells[x, y] = (name, arrows[0], arrows[1] if len(arrows) == 2 else "")
        y += 1
    if not cells:
        raise MapError("the map has no cells")
    succ: dict[tuple[int, int], list[tuple[int, int]]] = {}
    for (x, y), (name, f, b) in cells.items():
        out = []
        for d in (f, b):
            if not d:
                continue
            dx, dy = _ARROWS[d]
            if (x + dx, y + dy) not in cells:
                raise MapError(f"{at(x, y)}: {d!r} of {name or 'a plain cell'} points at row {y + dy}, "
                               f"column {x + dx}, which is not a path cell")
            out.append((x + dx, y + dy))
        succ[x, y] = out
    where: dict[str, tuple[int, int]] = {}
    for c, (name, _, _) in cells.items():
        if name:
            if name in where:
                raise MapError(f"the name {name!r} is used twice ({at(*where[name])} and {at(*c)})")
            where[name] = c
    for need in ("LD", "UD"):
        if need not in where:
            raise MapError(f"the map has no {need} (the {'loading' if need == 'LD' else 'unloading'} deck)")
    drops = sorted(int(m.group(2)) for m in map(_STATION.match, where) if m and m.group(1) == "D")
    picks = sorted(int(m.group(2)) for m in map(_STATION.match, where) if m and m.group(1) == "P")
    m_st = len(drops)
    if m_st == 0:
        raise MapError("the map has no station (D1 and P1 at least)")
    if drops != list(range(1, m_st + 1)) or picks != drops:
        raise MapError(f"stations must be numbered 1..M with one D<i> and one P<i> each (found D{drops}, P{picks})")
    if m_st > MAX_STATIONS:
        raise MapError(f"at most {MAX_STATIONS} stations (found {m_st})")

    # Number the cells: the main loop from LD, then the branch paths (module docstring).
    order: list[tuple[int, int]] = []
    ids: dict[tuple[int, int], int] = {}
    c = where["LD"]
    while c not in ids:
        ids[c] = len(order)
        order.append(c)
        c = succ[c][0]
    if c != where["LD"]:
        raise MapError(f"following the forward arrows from LD must lead back to LD (the main loop); it ends in a "
                       f"cycle through {at(*c)} instead")
    drop_no = {where[f"D{i}"]: i for i in range(1, m_st + 1)}
    done: set[tuple[int, int]] = set()
    while True:
        todo = [c for c in order if len(succ[c]) == 2 and c not in done]
        if not todo:
            break
        chains = {}
        for j in todo:
            chain, c = [], succ[j][1]
            seen = set()
            while c not in ids and c not in seen:
                seen.add(c)
                chain.append(c)
                c = succ[c][0]
            chains[j] = chain
        with_drop = [(min(drop_no[c] for c in ch if c in drop_no), ids[j]) for j, ch in chains.items()
                     if any(c in drop_no for c in ch)]
        if with_drop:
            first = order[min(with_drop)[1]]
        else:
            first = min(todo, key=lambda j: ids[j])
        done.add(first)
        for c in chains[first]:
            ids[c] = len(order)
            order.append(c)
    missing = [c for c in cells if c not in ids]
    if missing:
        x, y = missing[0]
        raise MapError(f"{at(x, y)}: the cell cannot be reached from LD")
    n = len(order)
    forward = tuple(ids[succ[c][0]] for c in order)
    branch = tuple(ids[succ[c][1]] if len(succ[c]) == 2 else -1 for c in order)
    names = tuple(cells[c][0] for c in order)
    index = {nm: v for v, nm in enumerate(names) if nm}
    dist, next_move = _distances(forward, branch)
    if any(10**9 in row for row in dist):
        a, b = next((a, b) for a, row in enumerate(dist) for b, d in enumerate(row) if d == 10**9)
        raise MapError(f"the guide path is not strongly connected: no way from {names[a] or at(*order[a])} to "
                       f"{names[b] or at(*order[b])}")
    return Layout(
        coords=tuple(order),
        names=names,
        forward=forward,
        branch=branch,
        LD=index["LD"],
        UD=index["UD"],
        drop=tuple(index[f"D{i}"] for i in range(1, m_st + 1)),
        pick=tuple(index[f"P{i}"] for i in range(1, m_st + 1)),
        dist=dist,
        next_move=next_move,
        index=index,
        labels=tuple(sorted(labels, key=lambda t: (t[2], t[1]))),
    )


def _distances(forward: tuple[int, ...], branch: tuple[int, ...]):
    """Reverse BFS from every target: dist[a][b] and the first move on a shortest path (forward
    preferred on ties, so paths are deterministic); 10**9 where b cannot be reached from a."""
    n = len(forward)
    preds: list[list[int]] = [[] for _ in range(n)]
    for v in range(n):
        preds[forward[v]].append(v)
        if branch[v] >= 0:
            preds[branch[v]].append(v)
    inf = 10**9
    to: list[list[int]] = []
    for b in range(n):
        d = [inf] * n
        d[b] = 0
        q = deque([b])
        while q:
            u = q.popleft()
            for p in preds[u]:
                if d[p] == inf:
                    d[p] = d[u] + 1
                    q.append(p)
        to.append(d)
    dist = tuple(tuple(to[b][a] for b in range(n)) for a in range(n))
    next_move = tuple(
        tuple(0 if a == b or to[b][forward[a]] == to[b][a] - 1 else 1 for b in range(n)) for a in range(n)
    )
    return dist, next_move


# ---------------------------------------------------------------------------- generators
def _polyline(points: list[tuple[int, int]]) -> list[tuple[int, int]]:
    """Every cell on an axis-parallel polyline through the corner points, in order."""
    out = [points[0]]
    for (x0, y0), (x1, y1) in zip(points, points[1:]):
        dx, dy = (x1 > x0) - (x1 < x0), (y1 > y0) - (y1 < y0)
        x, y = x0, y0
        while (x, y) != (x1, y1):
            x, y = x + dx, y + dy
            out.append((x, y))
    return out


def _draw(loop: list[tuple[int, int]], branches: list[list[tuple[int, int]]], names: dict, labels: dict) -> str:
    """A main loop (corner points, closed back to the first) and branch polylines (junction ...
    rejoin) -> map text."""
    tok: dict[tuple[int, int], list[str]] = {}
    ring = _polyline(loop + [loop[0]])[:-1]
    for a, b in zip(ring, ring[1:] + ring[:1]):
        tok[a] = [_DIRS[(b[0] - a[0], b[1] - a[1])]]
    for pts in branches:
        chain = _polyline(pts)
        for a, b in zip(chain, chain[1:]):
            d = _DIRS[(b[0] - a[0], b[1] - a[1])]
            if a == chain[0]:
                if a not in tok or len(tok[a]) != 1:
                    raise MapError(f"a branch must start on a plain path cell (at {a})")
                tok[a].append(d)
            else:
                if a in tok:
                    raise MapError(f"branch cell {a} collides with another path")
                tok[a] = [d]
        if chain[-1] not in tok:
            raise MapError(f"a branch must end on the path (at {chain[-1]})")
    cells = {c: names.get(c, "") + "".join(ds) for c, ds in tok.items()}
    for c, text in labels.items():
        if c in cells:
            raise MapError(f"label {text} at {c} lies on a path cell")
        cells[c] = text
    return _write(cells)


def _paper_map() -> str:
    """The paper's Fig. 4 as map text (kept to document how PAPER_MAP was drawn; tested equal)."""
    spurs = {
        1: [(3, 0), (3, 3), (6, 3), (6, 0)],
        2: [(13, 0), (13, 3), (16, 3), (16, 0)],
        3: [(19, 10), (19, 7), (16, 7), (16, 10)],
        4: [(6, 10), (6, 7), (3, 7), (3, 10)],
    }
    names = {(0, 0): "LD", (0, 10): "UD", (9, 0): "X", (9, 10): "Y"}
    for i, p in spurs.items():
        names[p[0]], names[p[1]], names[p[2]], names[p[3]] = f"J{i}", f"D{i}", f"P{i}", f"R{i}"
    labels = {(4, 1): "M1", (14, 1): "M2", (17, 9): "M3", (4, 9): "M4"}
    return _draw([(0, 0), (21, 0), (21, 10), (0, 10)], [*spurs.values(), [(9, 0), (9, 10)]], names, labels)


def loop_map(k: int, gap: int = 2, depth: int = 3, cross: bool = False) -> str:
    """The map text of a loop with ``k`` stations (module docstring; ``k`` in 1..MAX_STATIONS,
    ``gap`` >= 0 plain cells between stations, ``depth`` >= 1 cells of each spur)."""
    for nm, v, lo in (("k", k, 1), ("gap", gap, 0), ("depth", depth, 1)):
        if isinstance(v, bool) or not isinstance(v, int) or v < lo:
            raise MapError(f"loop_map: {nm} must be an integer >= {lo} (got {v!r})")
    if k > MAX_STATIONS:
        raise MapError(f"loop_map: at most {MAX_STATIONS} stations (got {k})")
    h = 2 * depth + 4  # the bottom lane's row
    pitch = 4 + gap
    top, bottom = (k + 1) // 2, k // 2
    w = 9 + (top - 1) * pitch  # the east side's column + 1
    for _ in range(4 * pitch + 4):  # cross: widen until a free column lines up (a few tries at most)
        spans, branches, names, labels = [], [], {(0, 0): "LD", (0, h): "UD"}, {}
        for s in range(k):
            if s < top:
                x = 3 + s * pitch
                pts = [(x, 0), (x, depth), (x + 3, depth), (x + 3, 0)]
                lab = (x + 1, 1)
            else:
                x = w - 3 - (s - top) * pitch
                pts = [(x, h), (x, h - depth), (x - 3, h - depth), (x - 3, h)]
                lab = (x - 2, h - 1)
            i = s + 1
            branches.append(pts)
            spans.append((min(pts[0][0], pts[3][0]), max(pts[0][0], pts[3][0])))
            for p, nm in zip(pts, ("J", "D", "P", "R")):
                names[p] = f"{nm}{i}"
            if depth >= 2:
                labels[lab] = f"M{i}"
        if not cross:
            break
        free = [c for c in range(1, w - 1) if not any(lo <= c <= hi for lo, hi in spans)]
        if free:
            c = min(free, key=lambda c: (abs(2 * c - (w - 1)), c))
            branches.append([(c, 0), (c, h)])
            names[c, 0], names[c, h] = "X", "Y"
            break
        w += 1
    else:  # pragma: no cover - a free column always turns up within a pitch
        raise MapError("loop_map: no free column for the cross-link")
    return _draw([(0, 0), (w - 1, 0), (w - 1, h), (0, h)], branches, names, labels)


def loop_layout(k: int, gap: int = 2, depth: int = 3, cross: bool = False) -> Layout:
    """The compiled :func:`loop_map`."""
    return parse_map(loop_map(k, gap, depth, cross))


_LOOP_SPEC = re.compile(r"^loop:([0-9]+)((?::(?:cross|gap=[0-9]+|depth=[0-9]+))*)$")


def parse_spec(spec: str) -> tuple[str, dict]:
    """``"paper"`` / ``"loop:K[:cross][:gap=G][:depth=D]"`` / map text -> (kind, arguments); MapError if none."""
    if not isinstance(spec, str):
        raise MapError(f"a layout is a string ('paper', 'loop:K[:cross][:gap=G][:depth=D]' or a map), got {spec!r}")
    if "\n" in spec:
        return "map", {"text": spec}
    if spec == "paper":
        return "paper", {}
    m = _LOOP_SPEC.match(spec)
    if not m:
        raise MapError(f"unknown layout {spec!r}: use 'paper', 'loop:K' with options ':cross', ':gap=G', "
                       f"':depth=D' (e.g. 'loop:8:cross'), or a map (a string with line breaks)"
                       + (_ONE_LINE if len(spec.split()) > 1 else ""))
    kw: dict = {"k": int(m.group(1))}
    for opt in filter(None, m.group(2).split(":")):
        if opt == "cross":
            kw["cross"] = True
        else:
            key, val = opt.split("=")
            kw[key] = int(val)
    return "loop", kw


@lru_cache(maxsize=64)
def get_layout(spec: str = "paper") -> Layout:
    """The layout a config's ``layout`` string names (module docstring); built once and shared."""
    kind, kw = parse_spec(spec)
    if kind == "paper":
        return LAYOUT
    if kind == "loop":
        return loop_layout(**kw)
    return parse_map(kw["text"])


PAPER_MAP = """\
# The paper's shop floor (Fig. 4): 103 cells, 4 stations, one cross-link X -> Y.
LD>  >    >    J1>v >    >    R1>  >    >    X>v  >    >    >    J2>v >    >    R2>  >    >    >    >    v
^    .    .    v    M1   .    ^    .    .    v    .    .    .    v    M2   .    ^    .    .    .    .    v
^    .    .    v    .    .    ^    .    .    v    .    .    .    v    .    .    ^    .    .    .    .    v
^    .    .    D1>  >    >    P1^  .    .    v    .    .    .    D2>  >    >    P2^  .    .    .    .    v
^    .    .    .    .    .    .    .    .    v    .    .    .    .    .    .    .    .    .    .    .    v
^    .    .    .    .    .    .    .    .    v    .    .    .    .    .    .    .    .    .    .    .    v
^    .    .    .    .    .    .    .    .    v    .    .    .    .    .    .    .    .    .    .    .    v
^    .    .    P4v  <    <    D4<  .    .    v    .    .    .    .    .    .    P3v  <    <    D3<  .    v
^    .    .    v    .    .    ^    .    .    v    .    .    .    .    .    .    v    .    .    ^    .    v
^    .    .    v    M4   .    ^    .    .    v    .    .    .    .    .    .    v    M3   .    ^    .    v
UD^  <    <    R4<  <    <    J4<^ <    <    Y<   <    <    <    <    <    <    R3<  <    <    J3<^ <    <
"""
"""The paper's map in the map format (module docstring): ``LAYOUT`` is ``parse_map(PAPER_MAP)``."""

LAYOUT = parse_map(PAPER_MAP)
