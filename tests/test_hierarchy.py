"""Task-graph validation (bad hierarchies are rejected with an error naming the task) and
compilation (parameterised tasks, depths, children-first order, state-bound parameters)."""

from __future__ import annotations

import numpy as np
import pytest

from deepmaxq.envs.taxi.hierarchy import (
    IN_TAXI,
    N_STATES,
    NAMES,
    destination,
    encode,
    passenger,
    taxi_hierarchy,
)
from deepmaxq.errors import DeepMaxQError, HierarchyError
from deepmaxq.hierarchy import Child, Hierarchy, Primitive, Task
from deepmaxq.learners.maxq import EpsilonSchedule, MaxQQ

T = lambda s: s == 0  # noqa: E731  a terminal predicate for the toy graphs
MOVES = [Primitive("Go", 0), Primitive("Back", 1)]


def reject(root, definitions, *names, match=None):
    """Building the hierarchy raises HierarchyError whose message names every one of ``names``."""
    with pytest.raises(HierarchyError, match=match) as info:
        Hierarchy(root, definitions)
    msg = str(info.value)
    for name in names:
        assert repr(name) in msg or name in msg, f"{name!r} not named in: {msg}"
    assert isinstance(info.value, DeepMaxQError) and isinstance(info.value, ValueError)
    return msg


# ============================================================================ validation


def test_direct_cycle_self_loop():
    reject("Root", [Task("Root", ["A"], terminal=T), Task("A", ["A", "Go"], terminal=T), *MOVES], "A", match="cycle")


def test_direct_cycle_two_tasks():
    msg = reject(
        "Root",
        [Task("Root", ["A"], terminal=T), Task("A", ["B"], terminal=T), Task("B", ["A"], terminal=T), *MOVES],
        "A",
        "B",
        match="cycle",
    )
    assert "A -> B -> A" in msg


def test_indirect_cycle_through_three_tasks_and_a_child_object():
    msg = reject(
        "Root",
        [
            Task("Root", ["Go", "A"], terminal=T),
            Task("A", ["Go", Child("B")], terminal=T),
            Task("B", ["C"], terminal=T),
            Task("C", ["Back", "A"], terminal=T),
            *MOVES,
        ],
        "C",
        match="cycle",
    )
    assert "A -> B -> C -> A" in msg


def test_cycle_back_to_the_root():
    reject("Root", [Task("Root", ["A"], terminal=T), Task("A", ["Root"], terminal=T), *MOVES], "A", "Root", match="cycle")


def test_a_shared_subtask_is_not_a_cycle():
    # Diamond: Root -> A, B; A -> N; B -> N. N is reached twice but there is no cycle.
    h = Hierarchy(
        "Root",
        [
            Task("Root", ["A", "B"], terminal=T),
            Task("A", ["N"], terminal=T),
            Task("B", ["N"], terminal=T),
            Task("N", ["Go"], terminal=T),
            *MOVES,
        ],
    )
    assert [n.name for n in h.nodes].count("N") == 1


def test_undefined_child():
    reject("Root", [Task("Root", ["Go", "Fly"], terminal=T), *MOVES], "Root", "Fly", match="not defined")


def test_undefined_child_given_as_child_object():
    reject("Root", [Task("Root", [Child("Fly")], terminal=T), *MOVES], "Root", "Fly", match="not defined")


def test_undefined_root():
    reject("Top", [Task("Root", ["Go"], terminal=T), *MOVES], "Top", match="not defined")


def test_task_with_no_children():
    reject("Root", [Task("Root", ["A"], terminal=T), Task("A", [], terminal=T), *MOVES], "A", match="no children")


def test_children_given_as_a_string():
    reject("Root", [Task("Root", "Go", terminal=T), *MOVES], "Root", match="children")


def test_root_is_a_primitive():
    reject("Go", [Task("Root", ["Go"], terminal=T), *MOVES], "Go", match="primitive")


def test_root_cannot_be_parameterised():
    reject("Root", [Task("Root", ["Go"], terminal=lambda s, p: True, params=[1, 2]), *MOVES], "Root", match="parameterised")


@pytest.mark.parametrize("field", ["terminal", "abstraction", "pseudo_reward"])
def test_task_callable_fields_must_be_functions(field):
    kw = {"terminal": T, field: "not a function"}
    reject("Root", [Task("Root", ["A"], terminal=T), Task("A", ["Go"], **kw), *MOVES], "A", field, match="not a function")


def test_child_abstraction_must_be_a_function():
    reject(
        "Root",
        [Task("Root", [Child("Go", abstraction=(1, 2))], terminal=T), *MOVES],
        "Root",
        "Go",
        match="not a function",
    )


def test_primitive_abstraction_must_be_a_function():
    reject("Root", [Task("Root", ["Go"], terminal=T), Primitive("Go", 0, abstraction=5)], "Go", match="not a function")


def test_task_needs_a_termination():
    reject("Root", [Task("Root", ["A"], terminal=T), Task("A", ["Go"]), *MOVES], "A", match="terminal")


def test_ends_on_must_be_names_or_a_callable():
    reject("Root", [Task("Root", ["A"], terminal=T), Task("A", ["Go"], ends_on=[1, 2]), *MOVES], "A", match="ends_on")


NAV = Task("Nav", ["Go", "Back"], params=["L", "R"], terminal=lambda s, t: s == t)


def test_parameterised_child_without_param():
    reject("Root", [Task("Root", ["Nav"], terminal=T), NAV, *MOVES], "Root", "Nav", match="Child\\(param")


def test_param_not_in_domain():
    reject("Root", [Task("Root", [Child("Nav", param="Q")], terminal=T), NAV, *MOVES], "Root", "Q", match="not in")


def test_param_on_a_task_that_takes_none():
    reject(
        "Root",
        [Task("Root", [Child("A", param=3)], terminal=T), Task("A", ["Go"], terminal=T), *MOVES],
        "Root",
        "A",
        match="no parameter",
    )


def test_param_on_a_primitive():
    reject("Root", [Task("Root", [Child("Go", param="L")], terminal=T), *MOVES], "Root", "Go", match="no parameter")


def test_empty_params_domain():
    reject(
        "Root",
        [Task("Nav", ["Go"], params=[], terminal=T), Task("Root", [Child("Nav", param="L")], terminal=T), *MOVES],
        "Nav",
        match="params must be a non-empty",
    )


def test_duplicate_names():
    reject("Root", [Task("Root", ["Go"], terminal=T), Primitive("Go", 0), Task("Go", ["Root"], terminal=T)], "Go", match="twice")


def test_child_listed_twice():
    reject("Root", [Task("Root", ["Go", "Back", "Go"], terminal=T), *MOVES], "Root", "Go", match="twice")


def test_same_parameterised_child_with_two_params_is_fine_but_same_param_twice_is_not():
    ok = Hierarchy("Root", [Task("Root", [Child("Nav", param="L"), Child("Nav", param="R")], terminal=T), NAV, *MOVES])
    assert [s.label for s in ok.nodes[ok.root].slots] == ["Nav(L)", "Nav(R)"]
    reject("Root", [Task("Root", [Child("Nav", param="L"), Child("Nav", param="L")], terminal=T), NAV, *MOVES], "Root", match="twice")


def test_not_a_task_or_primitive():
    with pytest.raises(HierarchyError, match="neither a Task nor a Primitive"):
        Hierarchy("Root", [Task("Root", ["Go"], terminal=T), ("Go", 0)])


def test_unnamed_node():
    with pytest.raises(HierarchyError, match="name"):
        Hierarchy("Root", [Task("Root", [""], terminal=T), Primitive("", 0)])


# ============================================================================ compilation


@pytest.fixture(scope="module")
def taxi():
    return taxi_hierarchy()


def test_taxi_compiles_one_node_per_parameter_value(taxi):
    names = sorted(n.name for n in taxi.nodes)
    assert names == sorted(
        ["Root", "Get", "Put", "Pickup", "Putdown", "North", "South", "East", "West"] + [f"Navigate({t})" for t in NAMES]
    )
    navs = [n for n in taxi.nodes if n.task == "Navigate"]
    assert [n.param for n in navs] == list(NAMES)
    # Navigate(t) is shared by Get and Put (compiled once per value, not once per parent).
    assert len(taxi.nodes) == 13 and len(taxi.composites) == 7 and len(taxi.primitives) == 6
    assert sorted(taxi.primitive_actions()) == [0, 1, 2, 3, 4, 5]


def test_taxi_parameter_bound_into_the_terminal_predicate(taxi):
    # Navigate(t) is terminal exactly on landmark t's cell, for every passenger / destination.
    cells = {"R": (0, 0), "G": (0, 4), "Y": (4, 0), "B": (4, 3)}
    for t, (r, c) in cells.items():
        node = taxi.by_name[f"Navigate({t})"]
        for row in range(5):
            for col in range(5):
                s = encode(row, col, 0, 1)
                assert node.terminal(s) == ((row, col) == (r, c))


def test_taxi_depths(taxi):
    depth = {n.name: taxi.depth[n.id] for n in taxi.nodes}
    assert depth["Root"] == 0
    assert depth["Get"] == depth["Put"] == 1
    assert depth["Pickup"] == depth["Putdown"] == 2
    assert all(depth[f"Navigate({t})"] == 2 for t in NAMES)
    assert all(depth[m] == 3 for m in ("North", "South", "East", "West"))


def test_shallowest_depth_wins_for_a_node_reached_twice():
    h = Hierarchy(
        "Root",
        [Task("Root", ["A", "Go"], terminal=T), Task("A", ["B"], terminal=T), Task("B", ["Go"], terminal=T), *MOVES],
    )
    assert h.depth[h.by_name["Go"].id] == 1  # Root -> Go directly, also Root -> A -> B -> Go
    assert h.depth[h.by_name["B"].id] == 2


def test_topological_is_children_first(taxi):
    order = taxi.topological()
    pos = {n.id: i for i, n in enumerate(order)}
    assert sorted(pos) == list(range(len(taxi.nodes)))  # every node exactly once
    assert order[-1].name == "Root"
    for node in taxi.nodes:
        for slot in node.slots:
            for child in taxi.slot_nodes(slot):
                assert pos[child] < pos[node.id], (taxi.nodes[child].name, node.name)


def test_child_param_callable_resolves_by_state(taxi):
    get, put = taxi.by_name["Get"], taxi.by_name["Put"]
    nav_get = next(s for s in get.slots if s.label == "Navigate(source)")
    nav_put = next(s for s in put.slots if s.label == "Navigate(destination)")
    assert nav_get.target is None and nav_put.target is None
    assert sorted(taxi.nodes[i].name for i in taxi.slot_nodes(nav_get)) == sorted(f"Navigate({t})" for t in NAMES)
    for s in range(N_STATES):
        p, d = passenger(s), destination(s)
        assert taxi.nodes[nav_put.node(s)].name == f"Navigate({NAMES[d]})"
        if p != IN_TAXI:
            assert taxi.nodes[nav_get.node(s)].name == f"Navigate({NAMES[p]})"


def test_a_callable_param_outside_the_domain_is_a_clear_error():
    h = Hierarchy("Root", [Task("Root", [Child("Nav", param=lambda s: "Z")], terminal=T), NAV, *MOVES])
    slot = h.nodes[h.root].slots[0]
    with pytest.raises(HierarchyError, match="'Root'.*'Z'"):
        slot.node(3)


def test_q_node_abstraction_overrides_the_parent_and_binds_the_param(taxi):
    get = taxi.by_name["Get"]
    pickup = next(s for s in get.slots if s.label == "Pickup")
    nav = next(s for s in get.slots if s.label == "Navigate(source)")
    s = encode(2, 3, 1, 0)
    assert pickup.key(s) == (13, 1)
    assert nav.key(s) == 1
    # Navigate(t)'s own abstraction (s, t) -> taxi cell is bound to t for its moves.
    north = taxi.by_name["Navigate(G)"].slots[0]
    assert north.label == "North" and north.key(s) == 13


def test_ends_on_events_with_a_param_pattern():
    h = Hierarchy(
        "Root",
        [
            Task("Root", [Child("Nav", param="L"), Child("Nav", param="R")], terminal=T),
            Task("Nav", [Child("Go"), Child("Other")], params=["L", "R"], ends_on="at_{param}"),
            Task("Other", ["Go"], ends_on=lambda ev: "boom" in ev),
            *MOVES,
        ],
    )
    nl, nr = h.by_name["Nav(L)"], h.by_name["Nav(R)"]
    assert nl.ends(5, frozenset({"at_L"})) and not nl.ends(5, frozenset({"at_R"}))
    assert nr.ends(5, frozenset({"at_R", "x"})) and not nr.ends(5, frozenset())
    assert not nl.terminal(5)  # events never make a task unavailable
    assert h.by_name["Other"].ends(5, frozenset({"boom"})) and not h.by_name["Other"].ends(5, frozenset({"at_L"}))


def test_a_task_no_task_reaches_is_an_error_and_an_unused_primitive_is_not():
    """A defined task that no task lists (a child forgotten) used to be dropped without a word."""
    with pytest.raises(HierarchyError, match="'Other': defined, but no task reaches it from root 'Root'"):
        Hierarchy("Root", [Task("Root", ["Go"], terminal=T), Task("Other", ["Go"], terminal=T), *MOVES])
    h = Hierarchy("Root", [Task("Root", ["Go"], terminal=T), *MOVES])  # MOVES has more moves than Go
    assert len(h.primitives) == 1


def test_pseudo_reward_flag_and_value():
    h = Hierarchy(
        "Root",
        [Task("Root", ["A"], terminal=T), Task("A", ["Go"], terminal=T, pseudo_reward=lambda s: 2.5 * s), *MOVES],
    )
    a = h.by_name["A"]
    assert a.has_pseudo_reward and a.pseudo_reward(2) == 5.0
    assert not h.by_name["Root"].has_pseudo_reward and h.by_name["Root"].pseudo_reward(2) == 0.0


def test_describe_lists_the_graph(taxi):
    text = taxi.describe()
    assert text.splitlines()[0] == "Root"
    assert "Navigate(source) -> one of ['Navigate(R)', 'Navigate(G)', 'Navigate(Y)', 'Navigate(B)']" in text


# ============================================================================ what each callable receives

# A toy fetch world: s = (cell, source of item "a", source of item "b"), cells 0..2.
# Get(p) fetches item p; its child Navigate is bound to the source of p -- a param callable
# that needs the parent's parameter as well as the state.
CELLS = (0, 1, 2)


def fetch_definitions(source_of=lambda s, p: s[1] if p == "a" else s[2], **overrides):
    """Root -> Get(a), Get(b); Get(p) -> Navigate(source of p), Pick; Navigate(c) -> Step.
    ``overrides``: {"Task.field" or "Primitive.field" or "Child.field": callable} to swap in."""
    o = dict(overrides)
    get_children = [
        Child("Navigate", param=o.pop("Child.param", source_of), abstraction=o.pop("Child.abstraction", lambda s, p: s[0]),
              label="Navigate(source)"),
        "Pick",
    ]
    get = dict(terminal=lambda s, p: False, abstraction=lambda s, p: s, pseudo_reward=lambda s, p: 0.0, ends_on=lambda ev, p: f"got_{p}" in ev)
    get.update({k.split(".")[1]: o.pop(k) for k in list(o) if k.startswith("Task.")})
    prim = dict(abstraction=lambda s: (), available=lambda s: True)
    prim.update({k.split(".")[1]: o.pop(k) for k in list(o) if k.startswith("Primitive.")})
    assert not o, o
    return [
        Task("Root", [Child("Get", param="a"), Child("Get", param="b")], terminal=lambda s: False),
        Task("Get", get_children, params=["a", "b"], **get),
        Task("Navigate", ["Step"], params=list(CELLS), terminal=lambda s, c: s[0] == c),
        Primitive("Step", 0, **prim),
        Primitive("Pick", 1),
    ]


def test_a_param_callable_inside_a_parameterised_task_gets_the_parents_parameter():
    h = Hierarchy("Root", fetch_definitions())
    for p, which in (("a", 1), ("b", 2)):
        get = h.by_name[f"Get({p})"]
        nav = next(s for s in get.slots if s.label == "Navigate(source)")
        assert nav.target is None
        assert sorted(h.nodes[i].name for i in h.slot_nodes(nav)) == [f"Navigate({c})" for c in CELLS]
        for s in [(c, sa, sb) for c in CELLS for sa in CELLS for sb in CELLS]:
            assert h.nodes[nav.node(s)].name == f"Navigate({s[which]})"
            assert nav.key(s) == s[0]  # Child.abstraction(s, p), p bound
        assert get.ends(None, frozenset({f"got_{p}"})) and not get.ends(None, frozenset({"got_x"}))


def test_a_param_callable_inside_a_parameterised_task_runs_in_the_learner():
    """Exploring from every state, each Get(p) the learner enters runs Navigate(source of p)
    (or Pick): the (s, p) binder is called with the right parameter, with no TypeError."""
    agent = MaxQQ(Hierarchy("Root", fetch_definitions()), epsilon=EpsilonSchedule(1.0, 1.0), rng=np.random.default_rng(0))
    ran = set()
    for s in [(c, sa, sb) for c in CELLS for sa in CELLS for sb in CELLS] * 4:
        agent.reset()
        agent.trace = []
        agent.act(s)
        entered = [name for kind, _, name in agent.trace if kind in ("enter", "act")]
        get, below = entered[1], entered[2]
        assert get in ("Get(a)", "Get(b)")
        source = s[1] if get == "Get(a)" else s[2]
        assert below in ("Pick", f"Navigate({source})"), (s, entered)
        ran.add((get, below.startswith("Navigate")))
    assert ran == {(g, n) for g in ("Get(a)", "Get(b)") for n in (True, False)}


def test_a_param_callable_in_a_plain_task_still_gets_the_state_only(taxi):
    # Taxi's Get is not parameterised: its Navigate(source) binder is source(s).
    nav = next(s for s in taxi.by_name["Get"].slots if s.label == "Navigate(source)")
    assert taxi.nodes[nav.node(encode(0, 0, 2, 0))].name == "Navigate(Y)"


ONE, TWO = (lambda s: 0), (lambda s, p: 0)


@pytest.mark.parametrize(
    "where, fn, named, takes",
    [
        ("Task.terminal", ONE, "terminal", "(s, p)"),
        ("Task.abstraction", ONE, "abstraction", "(s, p)"),
        ("Task.pseudo_reward", (lambda: 0), "pseudo_reward", "(s, p)"),
        ("Task.ends_on", (lambda ev: True), "ends_on", "(events, p)"),
        ("Child.param", ONE, "param of child 'Navigate'", "(s, p)"),
        ("Child.abstraction", (lambda s, p, q: 0), "abstraction of child 'Navigate'", "(s, p)"),
        ("Primitive.abstraction", TWO, "abstraction", "(s)"),
        ("Primitive.available", (lambda: True), "available", "(s)"),
    ],
)
def test_a_callable_of_the_wrong_arity_is_rejected_at_construction(where, fn, named, takes):
    owner = "primitive 'Step'" if where.startswith("Primitive") else "task 'Get'"
    msg = reject("Root", fetch_definitions(**{where: fn}), match="must take")
    assert msg.startswith(f"{owner}: {named} must take {takes}"), msg


def test_the_arity_message_says_what_the_callable_takes_and_why():
    msg = reject("Root", fetch_definitions(source_of=lambda s: s[1]), "Get", "Navigate")
    assert msg == (
        "task 'Get': param of child 'Navigate' must take (s, p) "
        "(it is inside parameterised task 'Get'); it takes 1 argument"
    )
    msg = reject("Root", [Task("Root", ["Go"], terminal=lambda s, p: False), *MOVES], "Root", "terminal")
    assert msg == "task 'Root': terminal must take (s); it takes 2 arguments"
    msg = reject("Root", [Task("Root", ["Go"], terminal=lambda s, *, k: False), *MOVES], "Root")
    assert msg.endswith("it takes 1 argument and requires keyword 'k'")


@pytest.mark.parametrize(
    "fn",
    [lambda *a: a[0][1], lambda s, p, extra=None: s[1] if p == "a" else s[2], lambda s, *rest: s[1] if rest[0] == "a" else s[2]],
)
def test_star_args_and_defaults_pass_the_arity_check(fn):
    h = Hierarchy("Root", fetch_definitions(source_of=fn))
    nav = next(s for s in h.by_name["Get(a)"].slots if s.label == "Navigate(source)")
    assert h.nodes[nav.node((0, 2, 1))].name == "Navigate(2)"


def test_callables_without_a_signature_are_let_through():
    # bool has no inspectable signature (ValueError): it is not checked, and works.
    h = Hierarchy("Root", [Task("Root", ["Go"], terminal=bool), *MOVES])
    assert h.by_name["Root"].terminal(1) and not h.by_name["Root"].terminal(0)


def test_read_through_keeps_the_rules_and_decodes_for_every_callable():
    # States encoded as ints cell * 9 + source_a * 3 + source_b.
    decode = lambda i: (i // 9, i // 3 % 3, i % 3)  # noqa: E731
    h = Hierarchy("Root", fetch_definitions()).read_through(decode)
    get = h.by_name["Get(b)"]
    nav = next(s for s in get.slots if s.label == "Navigate(source)")
    for i in range(27):
        cell, _, sb = decode(i)
        assert h.nodes[nav.node(i)].name == f"Navigate({sb})"
        assert nav.key(i) == cell
        assert h.by_name[f"Navigate({cell})"].terminal(i)
    # The wrapped callables keep the signature the arity check reads (functools.wraps).
    with pytest.raises(HierarchyError, match="param of child 'Navigate' must take \\(s, p\\)"):
        Hierarchy("Root", fetch_definitions(source_of=lambda s: 0)).read_through(decode)


def test_a_state_with_no_available_child_names_task_and_state():
    defs = [Task("Root", ["Go"], terminal=lambda s: False), Primitive("Go", 0, available=lambda s: s != 7)]
    for training in (False, True):  # the greedy and the exploring choice
        agent = MaxQQ(Hierarchy("Root", defs), epsilon=EpsilonSchedule(1.0, 1.0))
        agent.training = training
        with pytest.raises(HierarchyError, match="task 'Root' has no available child in state 7"):
            agent.act(7)
    # The idle pattern (docs/api.md): a Wait that is available exactly when nothing else is.
    idle = [Task("Root", ["Go", "Wait"], terminal=lambda s: False), defs[1], Primitive("Wait", 9, available=lambda s: s == 7)]
    agent = MaxQQ(Hierarchy("Root", idle))
    agent.training = False
    assert agent.act(7) == 9
    agent.reset()
    assert agent.act(3) == 0
