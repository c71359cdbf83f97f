"""Dietterich's Taxi hierarchy over gymnasium ``Taxi-v4``, with his safe state abstractions.

gymnasium encodes a state as ``((row * 5 + col) * 5 + passenger) * 4 + destination``;
``passenger`` is one of the landmarks R, G, Y, B (0..3) or 4 = in the taxi. Actions:
0 South, 1 North, 2 East, 3 West, 4 Pickup, 5 Dropoff.

    Root                         terminal: passenger delivered (passenger == destination)
      Get      [QGet: passenger, destination -> 16]          terminal: passenger in taxi
        Pickup            [QPickup: taxi cell, passenger -> 100]
        Navigate(source)  [QNavigateForGet: passenger -> 4]
      Put      [QPut: nothing -> 1]                          terminal: passenger not in taxi
        Putdown           [QPutdown: taxi cell, destination -> 100]
        Navigate(dest)    [QNavigateForPut: destination -> 4]
    Navigate(t), t in R G Y B    terminal: taxi at t
      North South East West      [C: taxi cell -> 25 per move and t: 100 per move]

Leaves: V(North..West) is -1 everywhere (1 value each); V(Pickup) depends only on
whether the pickup is legal (2); V(Putdown) on legal-at-destination / legal elsewhere /
illegal (3: gymnasium lets the taxi drop the passenger at any landmark, Dietterich's
original did not, hence one value more than his 2). QPut stores 1 value where Dietterich
stores none: under a recursively optimal Put the completion is always 0, but during
learning a Put that drops the passenger at a wrong landmark leaves work to do.
Total at most 634 values (Dietterich: 632); flat Q-learning stores 500 x 6 = 3,000.

Neural mode (:data:`TAXI_CARDINALITIES`, :func:`taxi_features`): each Q node's key above as
a factored one-hot, one block per component: taxi cell 25, passenger 5 (4 landmarks + in
taxi), destination 4, Pickup's "legal" flag 2, Putdown's outcome 3.
"""

from __future__ import annotations

from deepmaxq.hierarchy import Child, Hierarchy, Primitive, Task
from deepmaxq.values.features import FeatureMap, factored_one_hot

LANDMARKS = ((0, 0), (0, 4), (4, 0), (4, 3))  # R, G, Y, B as (row, col)
NAMES = ("R", "G", "Y", "B")
N_STATES, N_ACTIONS = 500, 6
IN_TAXI = 4


def decode(s: int) -> tuple[int, int, int, int]:
    """(row, col, passenger, destination) of a Taxi-v4 state."""
    s, dest = divmod(s, 4)
    s, passenger = divmod(s, 5)
    row, col = divmod(s, 5)
    return row, col, passenger, dest


def encode(row: int, col: int, passenger: int, dest: int) -> int:
    """Inverse of :func:`decode`: the Taxi-v4 state index."""
    return ((row * 5 + col) * 5 + passenger) * 4 + dest


def taxi_cell(s: int) -> int:
    """The taxi's cell ``row * 5 + col`` (0..24)."""
    return s // 20


def passenger(s: int) -> int:
    """Where the passenger is: a landmark 0..3 (R, G, Y, B) or 4 = in the taxi."""
    return (s // 4) % 5


def destination(s: int) -> int:
    """The destination landmark 0..3 (R, G, Y, B)."""
    return s % 4


def source(s: int) -> str:
    """Navigate's parameter for Get: the landmark where the passenger waits."""
    return NAMES[passenger(s)]


def dest_name(s: int) -> str:
    """Navigate's parameter for Put: the passenger's destination."""
    return NAMES[destination(s)]


def _at(s: int, landmark: int) -> bool:
    r, c = LANDMARKS[landmark]
    return taxi_cell(s) == r * 5 + c


def pickup_legal(s: int) -> bool:
    """Whether Pickup succeeds in ``s`` (the taxi is at the waiting passenger): V(Pickup)'s abstraction."""
    p = passenger(s)
    return p != IN_TAXI and _at(s, p)


def putdown_outcome(s: int) -> int:
    """0 illegal (-10), 1 at another landmark (-1, passenger left there), 2 delivered (+20)."""
    if passenger(s) != IN_TAXI:
        return 0
    if _at(s, destination(s)):
        return 2
    return 1 if any(_at(s, i) for i in range(4)) else 0


def start_states() -> list[int]:
    """The 300 states gymnasium starts an episode in: passenger at a landmark != destination."""
    return [encode(r, c, p, d) for r in range(5) for c in range(5) for p in range(4) for d in range(4) if p != d]


def taxi_hierarchy() -> Hierarchy:
    """Root -> Get, Put; Get -> Pickup, Navigate(source); Put -> Putdown, Navigate(dest)."""
    return Hierarchy(
        "Root",
        [
            Task(
                "Root",
                [
                    Child("Get", abstraction=lambda s: (passenger(s), destination(s))),
                    Child("Put", abstraction=lambda s: ()),
                ],
                terminal=lambda s: passenger(s) == destination(s),
            ),
            Task(
                "Get",
                [
                    Child("Pickup", abstraction=lambda s: (taxi_cell(s), passenger(s))),
                    Child("Navigate", param=source, abstraction=passenger, label="Navigate(source)"),
                ],
                terminal=lambda s: passenger(s) == IN_TAXI,
            ),
            Task(
                "Put",
                [
                    Child("Putdown", abstraction=lambda s: (taxi_cell(s), destination(s))),
                    Child("Navigate", param=dest_name, abstraction=destination, label="Navigate(destination)"),
                ],
                terminal=lambda s: passenger(s) != IN_TAXI,
            ),
            Task(
                "Navigate",
                ["North", "South", "East", "West"],
                params=NAMES,
                terminal=lambda s, t: _at(s, NAMES.index(t)),
                abstraction=lambda s, t: taxi_cell(s),
            ),
            Primitive("South", 0, abstraction=lambda s: ()),
            Primitive("North", 1, abstraction=lambda s: ()),
            Primitive("East", 2, abstraction=lambda s: ()),
            Primitive("West", 3, abstraction=lambda s: ()),
            Primitive("Pickup", 4, abstraction=pickup_legal),
            Primitive("Putdown", 5, abstraction=putdown_outcome),
        ],
    )


#: Cardinality of each key component of every Q node ("Task/slot label") and primitive.
TAXI_CARDINALITIES: dict[str, tuple] = {
    "Root/Get": (5, 4),
    "Root/Put": (),
    "Get/Pickup": (25, 5),
    "Get/Navigate(source)": (5,),
    "Put/Putdown": (25, 4),
    "Put/Navigate(destination)": (4,),
    "Navigate/North": (25,),
    "Navigate/South": (25,),
    "Navigate/East": (25,),
    "Navigate/West": (25,),
    "North": (),
    "South": (),
    "East": (),
    "West": (),
    "Pickup": (2,),
    "Putdown": (3,),
}


def taxi_features(hierarchy: Hierarchy) -> FeatureMap:
    """Factored one-hot features for the Taxi hierarchy (neural mode)."""
    return factored_one_hot(hierarchy, TAXI_CARDINALITIES)
