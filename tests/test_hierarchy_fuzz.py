"""Random task graphs through the validator: it either compiles a graph that is really a
valid MAXQ hierarchy, or raises HierarchyError for a defect the graph really has."""

from __future__ import annotations

from hypothesis import given, settings
from hypothesis import strategies as st

from deepmaxq.errors import HierarchyError
from deepmaxq.hierarchy import Hierarchy, Primitive, Task

NAMES = [f"T{i}" for i in range(6)]
PRIMS = ["a", "b"]


@st.composite
def graphs(draw):
    """Tasks over NAMES (some maybe missing, i.e. undefined) with random children lists."""
    defined = draw(st.lists(st.sampled_from(NAMES), min_size=1, max_size=6, unique=True))
    pool = NAMES + PRIMS + ["ghost"]
    tasks = {t: draw(st.lists(st.sampled_from(pool), max_size=3, unique=True)) for t in defined}
    root = draw(st.sampled_from(defined + PRIMS))
    return root, tasks


def _reachable(root, tasks):
    seen, stack = set(), [root]
    while stack:
        n = stack.pop()
        if n in seen:
            continue
        seen.add(n)
        stack.extend(tasks.get(n, []))
    return seen


def _has_cycle(root, tasks) -> bool:
    state: dict[str, int] = {}

    def visit(n) -> bool:
        state[n] = 1
        for c in tasks.get(n, []):
            if state.get(c) == 1 or (c not in state and visit(c)):
                return True
        state[n] = 2
        return False

    return visit(root)


@settings(max_examples=300, deadline=None)
@given(graphs())
def test_random_graphs_compile_or_fail_for_a_real_reason(graph):
    root, tasks = graph
    defs = [Task(t, kids, terminal=lambda s: False) for t, kids in tasks.items()]
    defs += [Primitive(p, i) for i, p in enumerate(PRIMS)]
    reach = _reachable(root, tasks)
    defects = (
        root in PRIMS
        or any(not tasks[t] for t in tasks)  # a task with no children (anywhere)
        or any(c not in tasks and c not in PRIMS for t in tasks for c in tasks[t])  # undefined child
        or _has_cycle(root, tasks)
        or any(t not in reach for t in tasks)  # a task the root never reaches (a child forgotten)
    )
    try:
        h = Hierarchy(root, defs)
    except HierarchyError as e:
        assert defects, f"rejected a valid hierarchy: {e}"
        assert str(e), "an error needs a message"
        return
    assert not defects
    # A compiled graph: every reachable definition has a node, children come before parents.
    assert {n.name for n in h.nodes} == reach
    order = [n.id for n in h.topological()]
    position = {nid: i for i, nid in enumerate(order)}
    for n in h.composites:
        for slot in n.slots:
            for c in h.slot_nodes(slot):
                assert position[c] < position[n.id]
    assert order[-1] == h.root
