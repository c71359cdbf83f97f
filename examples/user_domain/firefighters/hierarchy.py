"""The MAXQ hierarchy: Root -> GoTo(fire 0 | fire 1), Spray; GoTo(f) -> Left, Right.

An observation ``s`` is ``(my cell, fire 0 cell, fire 1 cell, fire 0 burning, fire 1 burning)``.
Root sees only which fires still burn (plus, for a cooperative team, the other's subtask);
GoTo(f) sees my cell and fire f's cell.
"""

from deepmaxq import Child, Hierarchy, Primitive, Task

from firefighters.env import LEFT, RIGHT, SPRAY


def at_burning_fire(s) -> bool:
    return any(s[3 + f] and s[0] == s[1 + f] for f in (0, 1))


def firefighters_hierarchy() -> Hierarchy:
    return Hierarchy("Root", [
        Task("Root", [Child("GoTo", param=0), Child("GoTo", param=1), "Spray"],
             terminal=lambda s: not (s[3] or s[4]), abstraction=lambda s: (s[3], s[4])),
        Task("GoTo", ["Left", "Right"], params=[0, 1],
             terminal=lambda s, f: not s[3 + f] or s[0] == s[1 + f],
             abstraction=lambda s, f: (s[0], s[1 + f])),
        Primitive("Left", LEFT, abstraction=lambda s: ()),
        Primitive("Right", RIGHT, abstraction=lambda s: ()),
        Primitive("Spray", SPRAY, abstraction=lambda s: (), available=at_burning_fire),
    ])
