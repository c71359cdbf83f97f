"""The robot trash-collection task of the paper's Sec. 2 / 5.1 (Fig. 1): the simulator.

Map (the default layout, ``DEFAULT_MAP``; row 0 at the top, North = up)::

              11111111112
    012345678901234567890
  0 #####################
  1 #1.....#######.....2#      Room1: rows 1-6, cols 1-6   (36 cells)  T1 = (1, 1)
  2 #......#######......#      Room2: rows 1-6, cols 14-19 (36 cells)  T2 = (1, 19)
  3 #..a...:::::::...b..#      Corridor ':' (16 cells): row 3, cols 7-13, and
  4 #......###:###......#          col 10, rows 4-12 (a T joining the three rooms)
  5 #......###:###......#      Room3: rows 13-18, cols 8-13 (36 cells) Dump = (18, 11)
  6 #......###:###......#
  7 ##########:##########      a = standard start of robot_0: (3, 3), the middle of Room1
  8          #:#               b = standard start of robot_1: (3, 17), the middle of Room2
  9          #:#                   (6 x 6 rooms have no middle cell: these are central ones)
 10          #:#               Rooms 1 and 2 open onto the corridor at (3, 7) and (3, 13),
 11          #:#               Room3 at (12, 10); '#' and ' ' are walls.
 12        ###:####
 13        #......#
 14        #......#
 15        #......#
 16        #......#
 17        #......#
 18        #...D..#
 19        ########

124 floor cells (3 x 36 room cells + 16 corridor cells). The paper's robot had 124
"locations" (31 sonar percepts x 4 headings); this grid has the same number of cells, so the
state counts line up with the paper's: 124 x 3 x 3 = 1116 single-robot combinations and
124 x 124 x 4 x 4 = 246,016 (the paper's "~24 x 10^4") for two robots. Because a robot here
carries one item at a time (see below), the combinations in which one robot holds both
items are impossible; the valid full states are 124 x 8 = 992 (one robot) and
124 x 124 x 14 = 215,264 (two robots).

Cells are numbered 0 .. n_cells-1 in row-major order of the map (``cell_coords[i]`` is
``(row, col)``). Regions: ``"Room1"``, ``"Room2"``, ``"Room3"`` (connected components of the
room floor, numbered in row-major order of their first cell) and ``"Corridor"``.

Dynamics (one time step; both robots act at once in the two-robot case):

* Actions ``0 North, 1 South, 2 East, 3 West, 4 Pick, 5 Put``. A move into a wall leaves the
  robot where it is. Robots never block each other; they may share a cell.
* ``Pick`` on the cell of can T1 (T2) while T1's (T2's) trash is still in its can and the
  robot carries nothing: the robot now carries that item. ``Put`` on the Dump cell while
  carrying an item: the item is in the Dump for good. Every other Pick / Put (wrong cell,
  can already empty, hands full, hands empty) is a no-op that still costs the step.
  A robot carries at most one item.
* Picks are resolved in robot-index order within a step: if both robots Pick the same item
  in the same step, the lower-index robot gets it and the other's Pick is a no-op.
* Reward: -1 per time step (one team reward in the two-robot case, whatever the robots do).
* The episode terminates when both items are in the Dump; it is truncated after
  ``max_steps`` steps (``None``: never).

Full state (a flat tuple of small ints): ``(cell_0, ..., cell_{n-1}, item_T1, item_T2)`` with
item codes ``0`` at its can, ``1`` carried by robot_0, ``2`` carried by robot_1, ``3`` in the
Dump. **Observation of robot k** (its local state; robots never see each other's cell):
``(cell_k, status_T1, status_T2)`` with status ``0`` at can, ``1`` carried by me, ``2`` carried
by the other robot, ``3`` in the Dump. For one robot the full state *is* its observation.

For the exact solver (one robot): :func:`transition_model` gives gymnasium-Taxi-style
``P[s][a] = [(prob, s_next, reward, terminated)]`` over the integer state index of
:meth:`TrashWorld.encode_state`; :meth:`TrashWorld.start_states` are the 124 states used for
"averaged over start states" (every floor cell, both items at their cans).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from deepmaxq.errors import EnvError

# --------------------------------------------------------------------------- constants

NORTH, SOUTH, EAST, WEST, PICK, PUT = range(6)
ACTION_NAMES = ("North", "South", "East", "West", "Pick", "Put")
N_ACTIONS = len(ACTION_NAMES)
_DELTAS = ((-1, 0), (1, 0), (0, 1), (0, -1))  # North, South, East, West as (drow, dcol)

ITEMS = ("T1", "T2")
TARGETS = ("T1", "T2", "Dump")

# Item codes in the full state and statuses in an observation.
AT_CAN = 0
CARRIED_BY_ME = 1  # observation status
CARRIED_BY_OTHER = 2  # observation status
IN_DUMP = 3
STATUS_NAMES = ("at can", "carried by me", "carried by the other robot", "in Dump")

MAX_ROBOTS = 2

DEFAULT_MAP = """\
#####################
#1.....#######.....2#
#......#######......#
#..a...:::::::...b..#
#......###:###......#
#......###:###......#
#......###:###......#
##########:##########
         #:#
         #:#
         #:#
         #:#
       ###:####
       #......#
       #......#
       #......#
       #......#
       #......#
       #...D..#
       ########"""

_FLOOR = set(".:12Dab")
_WALL = set("# ")


def carried_code(robot: int) -> int:
    """The full-state item code for "carried by robot ``robot``" (1 or 2)."""
    return 1 + robot


# --------------------------------------------------------------------------- the map


@dataclass(frozen=True)
class GridMap:
    """A parsed layout: floor cells, regions, the cans, the Dump, standard starts, moves.

    Map characters: ``#`` or space wall, ``.`` room floor, ``:`` corridor floor, ``1`` / ``2``
    the cans T1 / T2, ``D`` the Dump, ``a`` / ``b`` the standard starts of robot_0 / robot_1
    (all but ``#``, space are floor; ``1 2 D a b`` count as room floor).
    """

    text: str
    rows: int
    cols: int
    cell_coords: tuple[tuple[int, int], ...]
    regions: tuple[str, ...]  # per cell
    cans: tuple[int, int]  # cell of T1, T2
    dump: int
    standard_cells: tuple[int, int]  # 'a', 'b'
    moves: np.ndarray  # (n_cells, 4) next cell for North, South, East, West

    @classmethod
    def parse(cls, text: str) -> "GridMap":
        """Parse a text map (walls, floor, cans, Dump and start cells); EnvError on a malformed one."""
        if not isinstance(text, str) or not text.strip():
            raise EnvError("layout must be a non-empty multi-line string")
        lines = text.split("\n")
        rows, cols = len(lines), max(len(line) for line in lines)
        grid = [line.ljust(cols) for line in lines]
        coords: list[tuple[int, int]] = []
        marks: dict[str, list[int]] = {m: [] for m in "12Dab"}
        corridor: set[int] = set()
        for r, line in enumerate(grid):
            for c, ch in enumerate(line):
                if ch in _WALL:
                    continue
                if ch not in _FLOOR:
                    raise EnvError(f"layout: unknown character {ch!r} at row {r}, col {c} (use # . : 1 2 D a b)")
                i = len(coords)
                coords.append((r, c))
                if ch in marks:
                    marks[ch].append(i)
                if ch == ":":
                    corridor.add(i)
        for m, what in (("1", "can T1"), ("2", "can T2"), ("D", "Dump"), ("a", "start of robot_0"), ("b", "start of robot_1")):
            if len(marks[m]) != 1:
                raise EnvError(f"layout: needs exactly one {m!r} ({what}), found {len(marks[m])}")
        index = {rc: i for i, rc in enumerate(coords)}
        moves = np.empty((len(coords), 4), dtype=np.int64)
        for i, (r, c) in enumerate(coords):
            for d, (dr, dc) in enumerate(_DELTAS):
                moves[i, d] = index.get((r + dr, c + dc), i)
        moves.setflags(write=False)
        # Every floor cell must be reachable from every other one.
        seen, frontier = {0}, [0]
        while frontier:
            i = frontier.pop()
            for j in moves[i]:
                if int(j) not in seen:
                    seen.add(int(j))
                    frontier.append(int(j))
        if len(seen) != len(coords):
            raise EnvError(f"layout: the floor is not connected ({len(coords) - len(seen)} cells unreachable)")
        # Rooms: connected components of the non-corridor floor, in row-major order.
        regions: list[str | None] = [None] * len(coords)
        for i in corridor:
            regions[i] = "Corridor"
        room = 0
        for i in range(len(coords)):
            if regions[i] is not None:
                continue
            room += 1
            regions[i], frontier = f"Room{room}", [i]
            while frontier:
                k = frontier.pop()
                for j in moves[k]:
                    j = int(j)
                    if regions[j] is None:
                        regions[j] = f"Room{room}"
                        frontier.append(j)
        return cls(
            text=text,
            rows=rows,
            cols=cols,
            cell_coords=tuple(coords),
            regions=tuple(regions),  # type: ignore[arg-type]
            cans=(marks["1"][0], marks["2"][0]),
            dump=marks["D"][0],
            standard_cells=(marks["a"][0], marks["b"][0]),
            moves=moves,
        )


_DEFAULT_GRID: GridMap | None = None


def _default_grid() -> GridMap:
    global _DEFAULT_GRID  # a parse cache of an immutable constant, not mutable state
    if _DEFAULT_GRID is None:
        _DEFAULT_GRID = GridMap.parse(DEFAULT_MAP)
    return _DEFAULT_GRID


# --------------------------------------------------------------------------- the world


def _is_int(x: Any) -> bool:
    return isinstance(x, (int, np.integer)) and not isinstance(x, (bool, np.bool_))


class TrashWorld:
    """The trash-collection simulator for one or two robots (see the module docstring).

    >>> w = TrashWorld(n_robots=1, seed=0)
    >>> obs, info = w.reset(start="standard")
    >>> obs
    ((26, 0, 0),)
    >>> w.step([NORTH])[1]
    -1.0
    """

    def __init__(
        self,
        n_robots: int = 1,
        seed: int | None = None,
        max_steps: int | None = 1000,
        layout: str | None = None,
    ):
        if not _is_int(n_robots) or not 1 <= int(n_robots) <= MAX_ROBOTS:
            raise EnvError(f"n_robots must be 1 or 2, got {n_robots!r}")
        if max_steps is not None and (not _is_int(max_steps) or int(max_steps) < 1):
            raise EnvError(f"max_steps must be a positive int or None, got {max_steps!r}")
        if seed is not None and (not _is_int(seed) or int(seed) < 0):
            raise EnvError(f"seed must be a non-negative int or None, got {seed!r}")
        self.n_robots = int(n_robots)
        self.max_steps = None if max_steps is None else int(max_steps)
        self.grid = _default_grid() if layout is None else GridMap.parse(layout)
        self.rng: np.random.Generator = np.random.default_rng(seed)
        self.state: tuple[int, ...] | None = None
        self.t = 0
        self._done = True
        n = self.n_robots
        carried = [carried_code(k) for k in range(n)]
        codes = [AT_CAN, *carried, IN_DUMP]
        # Item pairs a valid state can hold (nobody carries both items).
        self._item_pairs = tuple((a, b) for a in codes for b in codes if not (a == b and a in carried))
        self._pair_index = {p: i for i, p in enumerate(self._item_pairs)}

    # ------------------------------------------------------------------ the map
    @property
    def n_cells(self) -> int:
        """Number of floor cells (a robot's location is a cell index)."""
        return len(self.grid.cell_coords)

    @property
    def cell_coords(self) -> tuple[tuple[int, int], ...]:
        """``cell_coords[i] = (row, col)`` of floor cell ``i`` in the map."""
        return self.grid.cell_coords

    def cell_index(self, row: int, col: int) -> int:
        """The floor-cell index of ``(row, col)`` (EnvError if it is not floor)."""
        try:
            return self.grid.cell_coords.index((row, col))
        except ValueError:
            raise EnvError(f"({row}, {col}) is not a floor cell of the map") from None

    @property
    def T1(self) -> int:
        """Cell index of trash can T1."""
        return self.grid.cans[0]

    @property
    def T2(self) -> int:
        """Cell index of trash can T2."""
        return self.grid.cans[1]

    @property
    def dump(self) -> int:
        """Cell index of the Dump."""
        return self.grid.dump

    @property
    def targets(self) -> dict[str, int]:
        """The navigation targets as cell indices: ``{"T1": .., "T2": .., "Dump": ..}``."""
        return {"T1": self.T1, "T2": self.T2, "Dump": self.dump}

    def region(self, cell: int) -> str:
        """``"Room1"``, ``"Room2"``, ``"Room3"`` or ``"Corridor"``."""
        return self.grid.regions[cell]

    def next_cell(self, cell: int, action: int) -> int:
        """Where a move (0-3) takes a robot from ``cell``; Pick / Put (4, 5) stay."""
        return int(self.grid.moves[cell, action]) if action < 4 else cell

    # ------------------------------------------------------------------ encodings
    @property
    def n_obs(self) -> int:
        """Size of the observation encoding: ``n_cells * 4 * 4``."""
        return self.n_cells * 16

    def encode(self, obs: Sequence[int]) -> int:
        """A robot's observation ``(cell, status_T1, status_T2)`` as ``cell*16 + s1*4 + s2``."""
        cell, s1, s2 = self._check_obs(obs)
        return cell * 16 + s1 * 4 + s2

    def decode(self, i: int) -> tuple[int, int, int]:
        """Inverse of :meth:`encode`."""
        if not _is_int(i) or not 0 <= int(i) < self.n_obs:
            raise EnvError(f"observation index must be an int in [0, {self.n_obs}), got {i!r}")
        i = int(i)
        return (i // 16, (i // 4) % 4, i % 4)

    def _check_obs(self, obs) -> tuple[int, int, int]:
        if not isinstance(obs, (tuple, list, np.ndarray)) or len(obs) != 3 or not all(_is_int(x) for x in obs):
            raise EnvError(f"an observation is a tuple (cell, status_T1, status_T2) of ints, got {obs!r}")
        cell, s1, s2 = (int(x) for x in obs)
        if not 0 <= cell < self.n_cells or not (0 <= s1 < 4 and 0 <= s2 < 4):
            raise EnvError(f"observation {tuple(obs)!r} out of range (cells 0..{self.n_cells - 1}, statuses 0..3)")
        return cell, s1, s2

    @property
    def n_states(self) -> int:
        """Number of valid full states: ``n_cells**n_robots * (number of valid item pairs)``."""
        return self.n_cells**self.n_robots * len(self._item_pairs)

    def encode_state(self, state: Sequence[int]) -> int:
        """A full state tuple as an int in ``[0, n_states)`` (row-major over cells, then items)."""
        state = self._check_state(state)
        n = self.n_robots
        index = 0
        for c in state[:n]:
            index = index * self.n_cells + c
        return index * len(self._item_pairs) + self._pair_index[state[n:]]

    def decode_state(self, i: int) -> tuple[int, ...]:
        """Inverse of :meth:`encode_state`."""
        if not _is_int(i) or not 0 <= int(i) < self.n_states:
            raise EnvError(f"state index must be an int in [0, {self.n_states}), got {i!r}")
        i = int(i)
        i, p = divmod(i, len(self._item_pairs))
        cells = []
        for _ in range(self.n_robots):
            i, c = divmod(i, self.n_cells)
            cells.append(c)
        return (*reversed(cells), *self._item_pairs[p])

    def _check_state(self, state) -> tuple[int, ...]:
        n = self.n_robots
        if not isinstance(state, (tuple, list, np.ndarray)) or len(state) != n + 2 or not all(_is_int(x) for x in state):
            shape = "(cell_0, cell_1, item_T1, item_T2)" if n == 2 else "(cell, item_T1, item_T2)"
            raise EnvError(f"a {n}-robot state is a tuple {shape} of ints, got {state!r}")
        state = tuple(int(x) for x in state)
        for k, c in enumerate(state[:n]):
            if not 0 <= c < self.n_cells:
                raise EnvError(f"state {state}: cell of robot_{k} must be in [0, {self.n_cells}), got {c}")
        items = state[n:]
        if items not in self._pair_index:
            valid = sorted({AT_CAN, IN_DUMP, *(carried_code(k) for k in range(n))})
            raise EnvError(
                f"state {state}: item codes must be in {valid} (0 at can, 1/2 carried by robot_0/robot_1, "
                f"3 in Dump) and no robot may carry both items"
            )
        return state

    # ------------------------------------------------------------------ observations
    def observe(self, state: Sequence[int], robot: int) -> tuple[int, int, int]:
        """Robot ``robot``'s local observation of a full state."""
        n = self.n_robots
        mine = carried_code(robot)

        def status(code: int) -> int:
            if code in (AT_CAN, IN_DUMP):
                return code
            return CARRIED_BY_ME if code == mine else CARRIED_BY_OTHER

        return (int(state[robot]), status(state[n]), status(state[n + 1]))

    def observations(self, state: Sequence[int] | None = None) -> tuple[tuple[int, int, int], ...]:
        """Every robot's observation of ``state`` (default: the current one)."""
        state = self._require_state() if state is None else state
        return tuple(self.observe(state, k) for k in range(self.n_robots))

    def is_goal(self, state: Sequence[int]) -> bool:
        """Both items are in the Dump."""
        n = self.n_robots
        return state[n] == IN_DUMP and state[n + 1] == IN_DUMP

    # ------------------------------------------------------------------ starts
    def standard_start(self) -> tuple[int, ...]:
        """The paper's start: robot_0 in the middle of Room1, robot_1 in the middle of Room2."""
        return (*self.grid.standard_cells[: self.n_robots], AT_CAN, AT_CAN)

    def start_states(self) -> tuple[int, ...]:
        """Encoded start states for "averaged over start states": every placement of the
        robots on floor cells with both items at their cans (124 for one robot, 124**2 for two)."""
        pair = self._pair_index[(AT_CAN, AT_CAN)]
        k = len(self._item_pairs)
        return tuple(cells * k + pair for cells in range(self.n_cells**self.n_robots))

    # ------------------------------------------------------------------ the episode
    def reset(self, seed: int | None = None, start: Any = None):
        """Start an episode; returns ``(observations, info)``.

        seed: reseed the world's generator first. start: ``None`` (random: each robot on a
        uniformly random floor cell, both items at their cans), ``"standard"``, a full state
        tuple, or an encoded state int. A start that is already the goal is refused.
        """
        if seed is not None:
            if not _is_int(seed) or int(seed) < 0:
                raise EnvError(f"seed must be a non-negative int or None, got {seed!r}")
            self.rng = np.random.default_rng(int(seed))
        if start is None:
            cells = self.rng.integers(0, self.n_cells, size=self.n_robots)
            state = (*(int(c) for c in cells), AT_CAN, AT_CAN)
        elif isinstance(start, str):
            if start == "standard":
                state = self.standard_start()
            elif start == "random":
                return self.reset(start=None)
            else:
                raise EnvError(f"start must be None, 'random', 'standard', a state tuple or an int, got {start!r}")
        elif _is_int(start):
            state = self.decode_state(start)
        else:
            state = self._check_state(start)
        if self.is_goal(state):
            raise EnvError(f"start state {state} is already the goal (both items in the Dump)")
        self.state, self.t, self._done = state, 0, False
        return self.observations(), self._info(tuple(frozenset() for _ in range(self.n_robots)))

    def _check_actions(self, actions) -> tuple[int, ...]:
        n = self.n_robots
        if isinstance(actions, np.ndarray):
            if actions.ndim != 1:
                raise EnvError(f"actions must be a 1-d sequence of {n} ints, got an array of shape {actions.shape}")
            actions = actions.tolist()
        if not isinstance(actions, (tuple, list)):
            raise EnvError(
                f"actions must be a tuple or list of {n} int(s), one per robot, got {type(actions).__name__} {actions!r}"
            )
        if len(actions) != n:
            raise EnvError(f"expected {n} action(s), one per robot, got {len(actions)}: {list(actions)!r}")
        for k, a in enumerate(actions):
            if not _is_int(a):
                raise EnvError(f"action of robot_{k} must be an int in [0, {N_ACTIONS}), got {type(a).__name__} {a!r}")
            if not 0 <= int(a) < N_ACTIONS:
                raise EnvError(
                    f"action of robot_{k} must be in [0, {N_ACTIONS}) ({', '.join(ACTION_NAMES)}), got {int(a)}"
                )
        return tuple(int(a) for a in actions)

    def step(self, actions: Sequence[int]):
        """Both robots act at once; returns ``(observations, reward, terminated, truncated, info)``.

        ``info``: ``state`` (the full state), ``t`` (steps so far), ``events`` (per robot, a
        frozenset of ``"pick:T1"``, ``"put:T2"``, ``"bump"`` (a move into a wall), ``"noop"``
        (a Pick / Put that did nothing)).
        """
        acts = self._check_actions(actions)
        state = self._require_state()
        if self._done:
            raise EnvError("the episode is over (terminated or truncated); call reset() first")
        state, reward, terminated, events = self.transition(state, acts)
        self.state = state
        self.t += 1
        truncated = (not terminated) and self.max_steps is not None and self.t >= self.max_steps
        self._done = terminated or truncated
        return self.observations(), reward, terminated, truncated, self._info(events)

    def transition(self, state: Sequence[int], actions: Sequence[int]):
        """The dynamics as a pure function: ``(next_state, reward, terminated, events)``.

        Deterministic; :meth:`step` and :func:`transition_model` both use it.
        """
        n = self.n_robots
        cells = list(state[:n])
        items = list(state[n:])
        events: list[set[str]] = [set() for _ in range(n)]
        for k, a in enumerate(actions):  # robot-index order: the lower index wins a tied Pick
            if a < 4:
                nxt = int(self.grid.moves[cells[k], a])
                if nxt == cells[k]:
                    events[k].add("bump")
                cells[k] = nxt
            elif a == PICK:
                holding = carried_code(k) in items
                for j, can in enumerate(self.grid.cans):
                    if cells[k] == can and items[j] == AT_CAN and not holding:
                        items[j] = carried_code(k)
                        events[k].add(f"pick:{ITEMS[j]}")
                        break
                else:
                    events[k].add("noop")
            else:  # PUT
                if cells[k] == self.grid.dump and carried_code(k) in items:
                    j = items.index(carried_code(k))
                    items[j] = IN_DUMP
                    events[k].add(f"put:{ITEMS[j]}")
                else:
                    events[k].add("noop")
        nxt_state = (*cells, *items)
        return nxt_state, -1.0, self.is_goal(nxt_state), tuple(frozenset(e) for e in events)

    def _require_state(self) -> tuple[int, ...]:
        if self.state is None:
            raise EnvError("no episode yet; call reset() first")
        return self.state

    def _info(self, events) -> dict:
        return {"state": self.state, "t": self.t, "events": events}

    # ------------------------------------------------------------------ the exact model
    def transition_model(self) -> dict[int, dict[int, list[tuple[float, int, float, bool]]]]:
        """Taxi-style ``P[s][a] = [(1.0, s_next, reward, terminated)]`` for ONE robot.

        States are :meth:`encode_state` ints (all ``n_states``). Goal states (both items in the
        Dump) are absorbing: ``[(1.0, s, 0.0, True)]`` for every action.
        """
        if self.n_robots != 1:
            raise EnvError(
                "transition_model is for the one-robot world; the two-robot joint model has "
                f"{self.n_states:,} states x 36 joint actions"
            )
        P: dict[int, dict[int, list[tuple[float, int, float, bool]]]] = {}
        for s in range(self.n_states):
            state = self.decode_state(s)
            if self.is_goal(state):
                P[s] = {a: [(1.0, s, 0.0, True)] for a in range(N_ACTIONS)}
                continue
            P[s] = {}
            for a in range(N_ACTIONS):
                nxt, r, term, _ = self.transition(state, (a,))
                P[s][a] = [(1.0, self.encode_state(nxt), r, term)]
        return P

    # ------------------------------------------------------------------ text
    def render(self) -> str:
        """The map with the robots (``A`` robot_0, ``B`` robot_1, ``*`` both on one cell), the
        cans (``1`` / ``2`` holding their trash, ``o`` emptied) and the Dump ``D``, then one
        status line per item."""
        g = self.grid
        lines = [list(line.ljust(g.cols)) for line in g.text.split("\n")]
        for ch in "ab":
            (r, c) = g.cell_coords[g.standard_cells["ab".index(ch)]]
            lines[r][c] = "."
        state = self.state
        n = self.n_robots
        for j, can in enumerate(g.cans):
            r, c = g.cell_coords[can]
            lines[r][c] = str(j + 1) if state is None or state[n + j] == AT_CAN else "o"
        if state is not None:
            seen: dict[int, str] = {}
            for k in range(n):
                cell = state[k]
                seen[cell] = "*" if cell in seen else "AB"[k]
            for cell, mark in seen.items():
                r, c = g.cell_coords[cell]
                lines[r][c] = mark
        out = ["".join(line).rstrip() for line in lines]
        if state is None:
            out.append("(no episode: call reset())")
            return "\n".join(out)
        where = []
        for j, name in enumerate(ITEMS):
            code = state[n + j]
            if code == AT_CAN:
                where.append(f"{name}: at its can")
            elif code == IN_DUMP:
                where.append(f"{name}: in the Dump")
            else:
                where.append(f"{name}: carried by robot_{code - 1}")
        robots = ", ".join(f"robot_{k}={'AB'[k]} {g.cell_coords[state[k]]} {self.region(state[k])}" for k in range(n))
        out.append(f"t={self.t}  {robots}")
        out.append("  ".join(where) + ("  [goal]" if self.is_goal(state) else ""))
        return "\n".join(out)

    def __repr__(self) -> str:
        return f"TrashWorld(n_robots={self.n_robots}, max_steps={self.max_steps}, n_cells={self.n_cells})"


def transition_model(world: TrashWorld):
    """``P[s][a] = [(prob, s_next, reward, terminated)]`` of a one-robot world (Taxi's format)."""
    return world.transition_model()
