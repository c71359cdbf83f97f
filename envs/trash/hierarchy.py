"""The MAXQ graph of the trash-collection task (the paper's Figs. 2-3).

::

    Root                       terminal: both items in the Dump
      NavT1   = Nav(T1)        Q nodes of Root; Nav is ONE parameterised task
      NavT2   = Nav(T2)
      NavDump = Nav(Dump)
      Pick                     primitive
      Put                      primitive
    Nav(t), t in {T1, T2, Dump}   terminal: the robot is on t's cell
      North, South, East, West    primitives

Every robot uses this same graph on its own observation ``s = (cell, status_T1,
status_T2)`` (statuses: 0 at can, 1 carried by me, 2 carried by the other robot, 3 in the
Dump; see :mod:`deepmaxq.envs.trash.env`). The cooperative learner turns Root's Q nodes
into joint ones (``C^j(Root, s, a^j, a^other)``); that is the learner's business, not the
graph's.

Termination and availability (a design choice). ``Nav(t)`` is terminal exactly when the
robot stands on t's cell: a function of the cell alone, so the one ``Nav`` task is shared
by the three Q nodes with a cell-only completion function. Root may choose any child in any
non-terminal state, except a ``Nav(t)`` that is already terminal there (the standard MAXQ
rule). We do *not* make NavT1 unavailable once T1's trash has left its can: that would make
Nav's termination read the item statuses, and a recursively optimal Root never wastes steps
on a useless Nav or a no-op Pick / Put anyway (every step costs -1). In the two-robot case
the other robot may empty T1 while I am navigating there; my Nav(T1) still runs to T1 and
the Pick is a no-op -- the selfish "race" that Fig. 7's comparison is about.

State abstractions:

* ``Nav(t)``: only the robot's own cell, ``(cell,)`` (the parameter picks the node).
* ``Root``: the whole observation ``(cell, status_T1, status_T2)``.
* With ``result_abstraction=True`` (default), the Q nodes NavT1 / NavT2 / NavDump of Root
  see only ``(status_T1, status_T2)``: a Nav(t) always ends on t's cell, so what is left to
  do after it does not depend on where it started (Dietterich's result-distribution
  irrelevance, the same argument as his QNavigateForGet = 4 values). It is exact for one
  robot with gamma = 1 (the steps-to-goal objective of the paper); with gamma < 1, or with a
  second robot changing the statuses meanwhile, it is an approximation -- pass
  ``result_abstraction=False`` for the plain ``(cell, s1, s2)`` at every Root Q node.
* Primitives: every action costs -1 in every state, so ``V(a, s) = -1`` and every primitive
  has the empty abstraction ``()`` (1 value each). (Taxi's Pickup / Putdown need 2 values
  because an illegal one costs -10; here a misplaced Pick / Put costs -1 like any step.)

Value counts per table (default map, 124 cells; keys over every valid observation,
terminal ones included, as Dietterich counts):

=========================================  ============  ==============
table                                      one robot     two robots (per robot)
=========================================  ============  ==============
V(North|South|East|West|Pick|Put)          6 x 1         6 x 1
C(Nav(t), cell, move), 3 t x 4 moves       12 x 124      12 x 124
C(Root, (s1, s2), NavT1|NavT2|NavDump)     3 x 8         3 x 14
C(Root, (cell, s1, s2), Pick|Put)          2 x 992       2 x 1,736
total                                      3,502         5,008
  same, result_abstraction=False           6,454         10,174
  MAXQ without any abstraction             22,816        39,928
flat Q over the observation (6 actions)    5,952         10,416
=========================================  ============  ==============

(8 = the 3 x 3 item statuses of one robot less "carrying both"; 14 = 4 x 4 less "I carry
both" and "the other carries both".) With joint Q nodes at Root (cooperative, 5 choices of
the other robot) Root's two rows grow five-fold: 3 x 70 + 2 x 8,680, 19,064 in all.
``tests/test_trash_hierarchy.py`` recounts these numbers from the compiled graph.
"""

from __future__ import annotations

from deepmaxq.envs.trash.env import AT_CAN, CARRIED_BY_ME, EAST, IN_DUMP, NORTH, PICK, PUT, SOUTH, TARGETS, WEST, TrashWorld
from deepmaxq.hierarchy import Child, Hierarchy, Primitive, Task

NAV_LABELS = {"T1": "NavT1", "T2": "NavT2", "Dump": "NavDump"}


def _nothing(_s) -> tuple:
    return ()


def trash_hierarchy(world: TrashWorld | None = None, *, result_abstraction: bool = True) -> Hierarchy:
    """The compiled MAXQ graph of Figs. 2-3 for ``world``'s map (default: the standard map).

    The graph only reads a robot's observation ``(cell, status_T1, status_T2)``, so one
    graph serves the one- and the two-robot world.
    """
    world = TrashWorld() if world is None else world
    target_cell = dict(world.targets)

    def nav_terminal(s, t) -> bool:
        return s[0] == target_cell[t]

    def nav_abstraction(s, _t) -> tuple:
        return (s[0],)

    def root_terminal(s) -> bool:
        return s[1] == IN_DUMP and s[2] == IN_DUMP

    def root_abstraction(s) -> tuple:
        return (s[0], s[1], s[2])

    def after_nav(s) -> tuple:
        return (s[1], s[2])

    def pick_works(s) -> bool:
        """Pick is offered only where it picks something up (hands empty, at a full can)."""
        if CARRIED_BY_ME in (s[1], s[2]):
            return False
        return (s[0] == target_cell["T1"] and s[1] == AT_CAN) or (s[0] == target_cell["T2"] and s[2] == AT_CAN)

    def put_works(s) -> bool:
        """Put is offered only at the Dump while carrying an item."""
        return s[0] == target_cell["Dump"] and CARRIED_BY_ME in (s[1], s[2])

    nav_q = None if not result_abstraction else after_nav
    return Hierarchy(
        "Root",
        [
            Task(
                "Root",
                [Child("Nav", param=t, label=NAV_LABELS[t], abstraction=nav_q) for t in TARGETS] + ["Pick", "Put"],
                terminal=root_terminal,
                abstraction=root_abstraction,
            ),
            Task(
                "Nav",
                ["North", "South", "East", "West"],
                terminal=nav_terminal,
                abstraction=nav_abstraction,
                params=TARGETS,
            ),
            Primitive("North", NORTH, abstraction=_nothing),
            Primitive("South", SOUTH, abstraction=_nothing),
            Primitive("East", EAST, abstraction=_nothing),
            Primitive("West", WEST, abstraction=_nothing),
            Primitive("Pick", PICK, abstraction=_nothing, available=pick_works),
            Primitive("Put", PUT, abstraction=_nothing, available=put_works),
        ],
    )
