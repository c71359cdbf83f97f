"""The MAXQ hierarchy of the AGV task (the paper's Fig. 5), written once in the hierarchy API.

::

    Root                         (never ends: the shop runs on)
      DM1 .. DM4                 deliver material to station i: ends on "unloaded_part:i"
        NavLoad   = Nav(LD)
        Load_i    (primitive LOADi: load part i at LD)
        NavPut_i  = Nav(Di)
        Unload    (primitive UNLOAD)
      DA1 .. DA4                 deliver the assembly from station i: ends on "delivered_assembly:i"
        NavPick_i = Nav(Pi)
        Load_i    (primitive LOADi: load assembly i at Pi)
        NavUnload = Nav(UD)
        Unload
      Wait        (primitive WAIT)
      DriveOn     (primitive FORWARD; with congestion only, see below)
    Nav(t), t in LD, UD, D1..D4, P1..P4:  ends when the AGV is at t
      Forward, Branch (primitives FORWARD, BRANCH)

The state ``s`` every predicate sees is the agent's observation (``Decision.obs``, indices
``OBS_*`` in ``envs/agv/sim.py``): location, load, input-buffer occupancy 1..4, output-buffer
contents 1..4, warehouse bits 1..4.

**Availability** (the terminal predicates; a task whose predicate holds cannot be chosen, and a
running task ends when it becomes true):

- ``DMi`` is terminal unless it can make sense: ``(load == part i or (load == empty and
  warehouse bit i == 1)) and input occupancy i < buffer_capacity``.
- ``DAi`` is terminal unless ``load == assembly i or (load == empty and output i > 0)``.
- ``Nav(t)`` is terminal when ``location == t``, or when the load does not fit t's role
  (NavLoad / NavPick_i: empty; NavPut_i: carrying part i; NavUnload: carrying an assembly).
- ``Wait`` is offered only when no DMi / DAi can start (:func:`idle`): Root is
  work-conserving, as the dispatching rules are. ``Root`` never terminates.

So an AGV carrying part i whose drop-off buffer is full can only Wait; an empty AGV with
nothing to fetch can only Wait; an AGV with something to do cannot. **With congestion** an idle
AGV waits only where any number may stand (LD, UD, Di, Pi); on a path cell it drives on instead
(``DriveOn``, one FORWARD move, offered only there), because an AGV parked on a path cell blocks
the lane behind it, and when the AGVs it blocks are the ones that would give it work, nothing
ever changes again (a DMi / DAi that becomes unavailable en route leaves its AGV idle wherever
it is; what that did: ``docs/results.md``). Why Wait is restricted:
the task is continuing and the reward is the team's, so Q(Root, Wait) is the team's value a
second later, bootstrapped from the max over the other choices' noisy values at almost the
same state, and it drifts above the work that earns it (what that did: ``docs/results.md``).

**Claims** (``claims``, not in the paper; ``deepmaxq.hierarchy.Claim``, respected by coop teams):
with ``"assemblies"`` an empty AGV starts DAi only while fewer of the others are on their way
to Pi, not yet loaded, than assemblies wait there -- the rules' claim on a request -- so two
AGVs no longer race for one assembly (on the 16-AGV factory half the DAi trips ended without
it); ``"all"`` adds DMi's claim on one of Di's free input slots, held until the Unload. A claim
is first come, first served: an AGV that is closer when the assembly is claimed cannot take it
over (what that costs on the paper's slow factory: ``docs/results.md``).

Inside a non-terminal DMi / DAi some child is always available (checked by the tests).
``DMi`` ends on the event ``"unloaded_part:i"`` and ``DAi`` on ``"delivered_assembly:i"``,
which only the agent's own Unload emits.

**State abstractions** (the paper's Sec. 4.1), per Q node:

=======================  ================================================  ===================
node / Q node            sees                                              values (cap 3)
=======================  ================================================  ===================
Root -> DMi              location, load, input occupancy i, warehouse bit i  103 x 9 x 4 x 2
Root -> DAi              location, load, output contents i                 103 x 9 x 4
Root -> Wait             location, load                                    103 x 9
DMi, DAi (their C)       location, load                                    103 x 9
Nav(t) (its C)           location (t is the node's parameter)              103
primitives (V)           location, load                                    103 x 9
=======================  ================================================  ===================

The top level is the paper's 100 x 9 x 4 x 2 ~ 2^13 per Q node.

**Any factory** (M machines, ``AGVConfig.layout``): the same graph with DM1..DMM, DA1..DAM and
Nav(t) for t in LD, UD, D1..DM, P1..PM; the observation indices are ``obs_index(M)``, the load
codes 1..M (parts) and M+1..2M (assemblies), and the sizes above become n x (2M+1) x ... for a
layout of n cells. With M <= 4 every name is the paper's. Congestion changes nothing here: a
blocked move simply takes longer (``envs/agv/sim.py``), and Nav has only Forward and Branch. These abstractions are
approximate for Root (the others' behaviour matters too), as in the paper.
``agv_hierarchy(config, root_state="full")`` (config: ``env.kwargs.root_state: full``) gives
every Root Q node the whole observation instead -- 103 x 9 x 4^8 x 2^4 ~ 10^9 keys each, a
table that cannot be filled, for the neural mode to show what it does with it.
"""

from __future__ import annotations

from dataclasses import replace

from deepmaxq.envs.agv.bound import capacity_bound
from deepmaxq.envs.agv.config import N_TYPES, AGVConfig
from deepmaxq.envs.agv.sim import BRANCH, EMPTY, FORWARD, OBS_LOAD, OBS_LOC, UNLOAD, WAIT, load_action, obs_index, part
from deepmaxq.errors import EnvError
from deepmaxq.hierarchy import Child, Claim, Hierarchy, Primitive, Task


def top_level(m: int = N_TYPES) -> tuple[str, ...]:
    """Root's children with ``m`` machines: DM1..DMm, DA1..DAm, Wait."""
    return tuple(f"DM{i}" for i in range(1, m + 1)) + tuple(f"DA{i}" for i in range(1, m + 1)) + ("Wait",)


def nav_targets(m: int = N_TYPES) -> tuple[str, ...]:
    """The Nav(t) parameters with ``m`` machines: LD, UD, D1..Dm, P1..Pm."""
    return ("LD", "UD") + tuple(f"D{i}" for i in range(1, m + 1)) + tuple(f"P{i}" for i in range(1, m + 1))


TYPES = tuple(range(1, N_TYPES + 1))  # the paper's factory; any config's: range(1, config.n_machines + 1)
TOP_LEVEL = top_level()
NAV_TARGETS = nav_targets()


def pseudo_reward(config: AGVConfig) -> float:
    """Pseudo-reward on reaching a Nav target and on a DMi / DAi's success event.

    Paid at the end of the subtask and discounted by exp(-beta tau), it makes the quickest way
    best. It must outweigh what a subtask could earn by *not* ending: with the team reward,
    every delivery of another AGV during the subtask enters its C~ through the primitives' V,
    and a Nav that circles the one-way loop for ever collects r / beta (r the team's delivery
    rate, at most about the capacity bound; what a pseudo-reward of 1 did: ``docs/results.md``).
    Ten times bound / beta keeps the quickest route best by a wide margin; with beta = 0 there
    is no time preference to express and 1 is used. It drives C~ (the subtask's own policy)
    only; C, reported upward, stays pseudo-reward free, so its size changes no parent's values.
    """
    if config.beta <= 0:
        return 1.0
    return max(1.0, 10.0 * capacity_bound(config) / config.beta)


def dm_available(s: tuple, i: int, capacity: int, m: int | None = None) -> bool:
    """Whether DMi can make sense in observation s (see the module docstring); ``m`` machines,
    by default read off the observation's length (2 + 3m)."""
    if m is None:
        m = (len(s) - 2) // 3
    ld = s[OBS_LOAD]  # s[1 + i]: input occupancy i; s[1 + 2m + i]: warehouse bit i
    return (ld == part(i) or (ld == EMPTY and s[1 + 2 * m + i] == 1)) and s[1 + i] < capacity


def da_available(s: tuple, i: int, m: int | None = None) -> bool:
    """Whether DAi can make sense in observation s."""
    if m is None:
        m = (len(s) - 2) // 3
    ld = s[OBS_LOAD]  # m + i: the load code of assembly i; s[1 + m + i]: output contents i
    return ld == m + i or (ld == EMPTY and s[1 + m + i] > 0)


def idle(s: tuple, capacity: int, m: int | None = None) -> bool:
    """Whether no DMi / DAi can start in s: the only state in which Root offers Wait."""
    if m is None:
        m = (len(s) - 2) // 3
    return not any(dm_available(s, i, capacity, m) or da_available(s, i, m) for i in range(1, m + 1))


def _loc_load(s: tuple) -> tuple:
    return (s[OBS_LOC], s[OBS_LOAD])


ROOT_STATES = ("paper", "full")
CLAIMS = ("none", "assemblies", "all")


def agv_hierarchy(config: AGVConfig | None = None, root_state: str = "paper", claims: str = "none") -> Hierarchy:
    """The Fig. 5 hierarchy for this config (the buffer capacity enters DMi's availability).

    ``root_state``: ``"paper"``, the abstractions in the module docstring, or ``"full"``: every
    Root Q node keys by the whole observation. ``claims`` (not in the paper; a coop team
    respects them, ``deepmaxq.hierarchy.Claim``): ``"assemblies"``, an empty AGV starts DAi
    only while fewer others are on their way to Pi than assemblies wait there (released on
    ``loaded_assembly:i``), as the rules claim requests; ``"all"``, DMi also claims one of
    Di's free input slots until its Unload; ``"none"``, the paper's hierarchy."""
    if root_state not in ROOT_STATES:
        raise EnvError(f"root_state must be one of {list(ROOT_STATES)}, got {root_state!r}")
    if claims not in CLAIMS:
        raise EnvError(f"claims must be one of {list(CLAIMS)}, got {claims!r}")
    config = config or AGVConfig()
    floor = config.floor
    m = floor.n_stations
    types = range(1, m + 1)
    OBS_IN, OBS_OUT, OBS_WH, _ = obs_index(m)
    cap = config.buffer_capacity
    bonus = pseudo_reward(config)
    where = {t: floor.loc(t) for t in nav_targets(m)}
    junctions = frozenset(floor.junctions)
    LD, UD = where["LD"], where["UD"]

    def can_branch(s) -> bool:
        return s[OBS_LOC] in junctions

    def can_load(i: int):
        def legal(s) -> bool:
            if s[OBS_LOAD] != EMPTY:
                return False
            loc = s[OBS_LOC]
            return (loc == LD and s[OBS_WH + i - 1] == 1) or (loc == where[f"P{i}"] and s[OBS_OUT + i - 1] > 0)

        return legal

    def can_unload(s) -> bool:
        ld, loc = s[OBS_LOAD], s[OBS_LOC]
        if ld == EMPTY:
            return False
        if ld <= m:
            return loc == where[f"D{ld}"] and s[OBS_IN + ld - 1] < cap
        return loc == UD

    # Each Nav target serves one role, and a Nav is pointless with the wrong load: NavLoad and
    # NavPick_i need an empty AGV, NavPut_i one carrying part i, NavUnload one carrying an
    # assembly. Ending (so: not offering) Nav(t) otherwise orders each DMi / DAi the way Fig. 5
    # draws it; the load does not change while navigating, so Nav's cell-only C stays exact.
    carrying_fits = {"LD": lambda ld: ld == EMPTY, "UD": lambda ld: ld > m}
    # Where an idle AGV may wait: anywhere without congestion, else only on the unlimited cells.
    may_park = [True] * floor.n if not config.congestion else list(floor.unlimited)
    for i in types:
        carrying_fits[f"D{i}"] = lambda ld, i=i: ld == part(i)
        carrying_fits[f"P{i}"] = lambda ld: ld == EMPTY

    # The primitives' `available` is the simulator's action mask read off the observation
    # (Wait, always legal, is further restricted to idle AGVs: see the module docstring).
    defs: list = [
        Primitive("Forward", FORWARD, abstraction=_loc_load),
        Primitive("Branch", BRANCH, abstraction=_loc_load, available=can_branch),
        Primitive("Unload", UNLOAD, abstraction=_loc_load, available=can_unload),
        Primitive("Wait", WAIT, abstraction=_loc_load, available=lambda s: may_park[s[OBS_LOC]] and idle(s, cap, m)),
    ]
    if config.congestion:
        defs.append(Primitive("DriveOn", FORWARD, abstraction=_loc_load,
                              available=lambda s: not may_park[s[OBS_LOC]] and idle(s, cap, m)))
    defs += [Primitive(f"Load{i}", load_action(i), abstraction=_loc_load, available=can_load(i)) for i in types]
    defs.append(
        Task(
            "Nav",
            ["Forward", "Branch"],
            terminal=lambda s, t: s[OBS_LOC] == where[t] or not carrying_fits[t](s[OBS_LOAD]),
            abstraction=lambda s, t: s[OBS_LOC],
            pseudo_reward=lambda s, t: bonus,
            params=list(nav_targets(m)),
        )
    )
    root_children: list[Child] = []
    for i in types:
        k = i - 1
        defs.append(
            Task(
                f"DM{i}",
                [
                    Child("Nav", param="LD", label="NavLoad"),
                    Child(f"Load{i}"),
                    Child("Nav", param=f"D{i}", label=f"NavPut{i}"),
                    Child("Unload"),
                ],
                terminal=lambda s, i=i: not dm_available(s, i, cap, m),
                ends_on=f"unloaded_part:{i}",
                abstraction=_loc_load,
                success_reward=bonus,
            )
        )
        defs.append(
            Task(
                f"DA{i}",
                [
                    Child("Nav", param=f"P{i}", label=f"NavPick{i}"),
                    Child(f"Load{i}"),
                    Child("Nav", param="UD", label="NavUnload"),
                    Child("Unload"),
                ],
                terminal=lambda s, i=i: not da_available(s, i, m),
                ends_on=f"delivered_assembly:{i}",
                abstraction=_loc_load,
                success_reward=bonus,
            )
        )
        slots = Claim(lambda s, k=k: cap - s[OBS_IN + k] if s[OBS_LOAD] == EMPTY else None) if claims == "all" else None
        root_children.append(
            Child(f"DM{i}", abstraction=lambda s, k=k: (s[OBS_LOC], s[OBS_LOAD], s[OBS_IN + k], s[OBS_WH + k]), claim=slots)
        )
    for i in types:
        k = i - 1
        waiting = Claim(lambda s, k=k: s[OBS_OUT + k] if s[OBS_LOAD] == EMPTY else None,
                        release=f"loaded_assembly:{i}") if claims != "none" else None
        root_children.append(Child(f"DA{i}", abstraction=lambda s, k=k: (s[OBS_LOC], s[OBS_LOAD], s[OBS_OUT + k]),
                                   claim=waiting))
    root_children.append(Child("Wait", abstraction=_loc_load))
    if config.congestion:
        root_children.append(Child("DriveOn", abstraction=_loc_load))
    if root_state == "full":
        root_children = [replace(c, abstraction=tuple) for c in root_children]
    defs.append(Task("Root", root_children, terminal=lambda s: False))
    return Hierarchy("Root", defs)
