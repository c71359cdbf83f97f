"""The trash-collection MAXQ graph (Figs. 2-3): structure, termination, abstractions, table sizes."""

from __future__ import annotations

import itertools

import pytest

from deepmaxq.envs.trash import EAST, NORTH, PICK, PUT, SOUTH, WEST, TrashWorld, trash_hierarchy
from deepmaxq.hierarchy import Hierarchy

N, S, E, W = NORTH, SOUTH, EAST, WEST

# The optimal 89-step route from the middle of Room1 (also checked in test_trash_env.py).
ROUTE_SEGMENTS = [
    ("NavT1", [N, N, W, W]),
    ("Pick", [PICK]),
    ("NavDump", [S, S] + [E] * 9 + [S] * 15 + [E]),
    ("Put", [PUT]),
    ("NavT2", [W] + [N] * 15 + [E] * 9 + [N] * 2),
    ("Pick", [PICK]),
    ("NavDump", [S] * 2 + [W] * 9 + [S] * 15 + [E]),
    ("Put", [PUT]),
]


def valid_observations(world: TrashWorld, n_robots: int):
    """Every observation (cell, s1, s2) a robot can have: 3x3 statuses less (1,1) for one
    robot; 4x4 less (1,1), (2,2) for two."""
    statuses = (0, 1, 3) if n_robots == 1 else (0, 1, 2, 3)
    pairs = [(a, b) for a in statuses for b in statuses if not (a == b and a in (1, 2))]
    return [(c, a, b) for c in range(world.n_cells) for a, b in pairs]


def table_sizes(h: Hierarchy, observations) -> dict[str, int]:
    """Distinct abstract keys per table: V of each primitive, C of each (parent, child) Q node."""
    sizes = {}
    for node in h.nodes:
        if node.primitive:
            sizes[f"V({node.name})"] = len({node.key(s) for s in observations})
        for slot in node.slots:
            sizes[f"C({node.name},{slot.label})"] = len({slot.key(s) for s in observations})
    return sizes


def test_the_graph_of_figs_2_and_3():
    h = trash_hierarchy()
    assert isinstance(h, Hierarchy)
    root = h.nodes[h.root]
    assert root.name == "Root"
    assert [s.label for s in root.slots] == ["NavT1", "NavT2", "NavDump", "Pick", "Put"]
    assert [h.nodes[s.target].name for s in root.slots] == ["Nav(T1)", "Nav(T2)", "Nav(Dump)", "Pick", "Put"]
    for t in ("T1", "T2", "Dump"):
        nav = h.by_name[f"Nav({t})"]
        assert nav.task == "Nav" and nav.param == t and not nav.primitive
        assert [h.nodes[s.target].name for s in nav.slots] == ["North", "South", "East", "West"]
    assert {n.name: n.action for n in h.primitives} == {
        "North": NORTH, "South": SOUTH, "East": EAST, "West": WEST, "Pick": PICK, "Put": PUT,
    }
    # one shared task: Nav's moves are the same primitive nodes under every parameter
    assert len({s.target for t in ("T1", "T2", "Dump") for s in h.by_name[f"Nav({t})"].slots}) == 4
    assert len(h.nodes) == 1 + 3 + 6
    order = [n.name for n in h.topological()]
    assert order.index("Nav(T1)") < order.index("Root") and order.index("North") < order.index("Nav(T1)")


def test_termination_predicates():
    w = TrashWorld(n_robots=2)
    h = trash_hierarchy(w)
    root = h.nodes[h.root]
    for s in valid_observations(w, 2):
        assert root.terminal(s) == (s[1] == 3 and s[2] == 3)
        for t, cell in w.targets.items():
            assert h.by_name[f"Nav({t})"].terminal(s) == (s[0] == cell)


def test_nav_sees_only_the_cell():
    w = TrashWorld()
    h = trash_hierarchy(w)
    for t in ("T1", "T2", "Dump"):
        nav = h.by_name[f"Nav({t})"]
        for slot in nav.slots:
            keys = {}
            for s in valid_observations(w, 2):
                keys.setdefault(s[0], set()).add(slot.key(s))
            # one key per cell, whatever the statuses; different cells, different keys
            assert all(len(k) == 1 for k in keys.values())
            assert len({next(iter(k)) for k in keys.values()}) == w.n_cells
            assert slot.key((5, 0, 1)) == (5,)


def test_root_abstractions():
    h = trash_hierarchy()
    root = h.nodes[h.root]
    s = (17, 1, 0)
    assert [slot.key(s) for slot in root.slots] == [(1, 0), (1, 0), (1, 0), s, s]
    plain = trash_hierarchy(result_abstraction=False).nodes[0]
    assert [slot.key(s) for slot in plain.slots] == [s] * 5
    assert all(n.key(s) == () for n in h.primitives)


@pytest.mark.parametrize(
    "n_robots, result_abstraction, total",
    [(1, True, 3_502), (2, True, 5_008), (1, False, 6_454), (2, False, 10_174)],
)
def test_value_counts_in_the_docstring(n_robots, result_abstraction, total):
    w = TrashWorld(n_robots=n_robots)
    obs = valid_observations(w, n_robots)
    sizes = table_sizes(trash_hierarchy(w, result_abstraction=result_abstraction), obs)
    per_state = 8 if n_robots == 1 else 14
    assert len(obs) == 124 * per_state
    for name in ("North", "South", "East", "West", "Pick", "Put"):
        assert sizes[f"V({name})"] == 1
    for t, move in itertools.product(("T1", "T2", "Dump"), ("North", "South", "East", "West")):
        assert sizes[f"C(Nav({t}),{move})"] == 124
    for label in ("NavT1", "NavT2", "NavDump"):
        assert sizes[f"C(Root,{label})"] == (per_state if result_abstraction else len(obs))
    assert sizes["C(Root,Pick)"] == sizes["C(Root,Put)"] == len(obs)
    assert sum(sizes.values()) == total
    # flat Q over the observation, and MAXQ with no abstraction at all (the docstring's rows)
    assert len(obs) * 6 == {1: 5_952, 2: 10_416}[n_robots]
    assert len(obs) * (6 + 12 + 5) == {1: 22_816, 2: 39_928}[n_robots]


def test_the_optimal_route_decomposes_into_root_subtasks():
    """The 89-step optimal route is NavT1, Pick, NavDump, Put, NavT2, Pick, NavDump, Put, each
    Nav ending exactly where Nav(t) becomes terminal and Root terminal only at the end."""
    w = TrashWorld(max_steps=None)
    h = trash_hierarchy(w)
    root = h.nodes[h.root]
    (obs,), _ = w.reset(start="standard")
    assert sum(len(a) for _, a in ROUTE_SEGMENTS) == 89
    for label, actions in ROUTE_SEGMENTS:
        assert not root.terminal(obs)
        if label.startswith("Nav"):
            nav = h.by_name[{"NavT1": "Nav(T1)", "NavT2": "Nav(T2)", "NavDump": "Nav(Dump)"}[label]]
            for a in actions:
                assert not nav.terminal(obs)
                (obs,), *_ = w.step([a])
            assert nav.terminal(obs)
        else:
            (obs,), *_ = w.step(actions)
    assert root.terminal(obs)
