"""The guide path of the AGV shop floor: a one-way graph of 103 locations (after the paper's Fig. 4).

Every location is one cell of a grid; an AGV moves one cell per primitive move and every move
takes ``travel_time`` seconds. Each location has a *forward* successor; a *junction* also has a
*branch* successor, so navigation is a real choice at the five junctions J1..J4 and X::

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

Locations are integers 0..102; ``LD`` is 0 and the main loop is numbered first, in driving
order, then the spurs and the cross-link.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

N_STATIONS = 4

# Corner points of the polylines, on a grid x = 0..21 (east), y = 0..10 (south).
_LOOP = [(0, 0), (21, 0), (21, 10), (0, 10), (0, 1)]  # then back to (0, 0)
_SPURS = {  # junction ... rejoin, through the drop-off (first corner) and the pick-up (second)
    1: [(3, 0), (3, 3), (6, 3), (6, 0)],
    2: [(13, 0), (13, 3), (16, 3), (16, 0)],
    3: [(19, 10), (19, 7), (16, 7), (16, 10)],
    4: [(6, 10), (6, 7), (3, 7), (3, 10)],
}
_CROSS = [(9, 0), (9, 10)]
_MACHINE_LABEL = {1: (4, 1), 2: (14, 1), 3: (17, 9), 4: (4, 9)}
_NAMES = {
    (0, 0): "LD",
    (0, 10): "UD",
    (9, 0): "X",
    (9, 10): "Y",
}
for _i, _pts in _SPURS.items():
    _NAMES[_pts[0]] = f"J{_i}"
    _NAMES[_pts[1]] = f"D{_i}"
    _NAMES[_pts[2]] = f"P{_i}"
    _NAMES[_pts[3]] = f"R{_i}"


def _cells(points: list[tuple[int, int]]) -> list[tuple[int, int]]:
    """Expand the corner points of an axis-parallel polyline into every cell on it, in order."""
    out = [points[0]]
    for (x0, y0), (x1, y1) in zip(points, points[1:]):
        if x0 != x1 and y0 != y1:
            raise ValueError(f"polyline segment {(x0, y0)} -> {(x1, y1)} is not axis-parallel")
        dx = (x1 > x0) - (x1 < x0)
        dy = (y1 > y0) - (y1 < y0)
        x, y = x0, y0
        while (x, y) != (x1, y1):
            x, y = x + dx, y + dy
            out.append((x, y))
    return out


@dataclass(frozen=True)
class Layout:
    """The compiled guide path: integer locations, successors, distances, next moves, the map."""

    coords: tuple[tuple[int, int], ...]  # (x, y) of each location
    names: tuple[str, ...]  # "LD", "D1", ... for named locations, "" for plain cells
    forward: tuple[int, ...]  # forward successor of each location
    branch: tuple[int, ...]  # branch successor, -1 where the location is not a junction
    LD: int
    UD: int
    drop: tuple[int, ...]  # drop-off location of station 1..4 (index 0..3)
    pick: tuple[int, ...]  # pick-up location of station 1..4
    dist: tuple[tuple[int, ...], ...] = field(repr=False)  # dist[a][b] = fewest moves a -> b
    next_move: tuple[tuple[int, ...], ...] = field(repr=False)  # 0 forward / 1 branch, a -> b
    index: dict = field(repr=False, default_factory=dict)  # name -> location

    @property
    def n(self) -> int:
        return len(self.coords)

    @property
    def junctions(self) -> list[int]:
        return [v for v, b in enumerate(self.branch) if b >= 0]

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

    def grid(self) -> list[list[str]]:
        """The map as rows of 2-character cells (arrows for plain cells, names for named ones)."""
        w = max(x for x, _ in self.coords) + 1
        h = max(y for _, y in self.coords) + 1
        rows = [["  "] * w for _ in range(h)]
        for v, (x, y) in enumerate(self.coords):
            if self.names[v]:
                rows[y][x] = self.names[v].ljust(2)
                continue
            nx, ny = self.coords[self.forward[v]]
            rows[y][x] = {(1, 0): "> ", (-1, 0): "< ", (0, 1): "v ", (0, -1): "^ "}[(nx - x, ny - y)]
        for i, (x, y) in _MACHINE_LABEL.items():
            rows[y][x] = f"M{i}"
        return rows

    def ascii_map(self) -> str:
        return "\n".join(" ".join(r).rstrip() for r in self.grid())


def build_layout() -> Layout:
    """Build the guide path of the module docstring (deterministic; call once and share)."""
    loop = _cells(_LOOP)
    order: list[tuple[int, int]] = list(loop)
    ids = {c: k for k, c in enumerate(order)}
    if len(ids) != len(order):
        raise ValueError("the main loop crosses itself")
    fwd: dict[int, int] = {ids[a]: ids[b] for a, b in zip(loop, loop[1:] + loop[:1])}
    br: dict[int, int] = {}
    for pts in [*_SPURS.values(), _CROSS]:
        chain = _cells(pts)
        head, tail = chain[0], chain[-1]
        inner = chain[1:-1]
        for c in inner:
            if c in ids:
                raise ValueError(f"branch cell {c} collides with another path")
            ids[c] = len(order)
            order.append(c)
        seq = [ids[c] for c in chain]
        br[seq[0]] = seq[1]
        for a, b in zip(seq[1:-1], seq[2:]):
            fwd[a] = b
        if head not in ids or tail not in ids:
            raise ValueError("a branch must start and end on the main loop")
    n = len(order)
    forward = tuple(fwd[v] for v in range(n))
    branch = tuple(br.get(v, -1) for v in range(n))
    names = tuple(_NAMES.get(c, "") for c in order)
    index = {nm: v for v, nm in enumerate(names) if nm}

    # Reverse BFS from every target: dist[a][b] and the first move on a shortest path
    # (forward preferred on ties, so paths are deterministic).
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
        if inf in d:
            raise ValueError("the guide path is not strongly connected")
        to.append(d)
    dist = tuple(tuple(to[b][a] for b in range(n)) for a in range(n))
    next_move = tuple(
        tuple(
            0 if a == b or to[b][forward[a]] == to[b][a] - 1 else 1
            for b in range(n)
        )
        for a in range(n)
    )
    return Layout(
        coords=tuple(order),
        names=names,
        forward=forward,
        branch=branch,
        LD=index["LD"],
        UD=index["UD"],
        drop=tuple(index[f"D{i}"] for i in range(1, N_STATIONS + 1)),
        pick=tuple(index[f"P{i}"] for i in range(1, N_STATIONS + 1)),
        dist=dist,
        next_move=next_move,
        index=index,
    )


LAYOUT = build_layout()
