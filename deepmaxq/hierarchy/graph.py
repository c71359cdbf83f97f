"""MAXQ task graphs: tasks, primitives, parameterised subtasks, termination and abstraction.

A hierarchy is written once per domain with :class:`Task`, :class:`Primitive` and
:class:`Child`, then compiled by :class:`Hierarchy` into integer-indexed nodes that every
learner, the exact solver and both value-store modes share.

Notation (Dietterich 2000; the paper's Sec. 2): a composite subtask ``M_i`` has a
termination predicate ``T_i`` (a state predicate, an event predicate, or both), children
``A_i``, a pseudo-reward ``R~_i`` paid on reaching a terminal state, and a state
abstraction. A *Q node* is a (parent, child) pair: the completion function
``C(i, s, a)`` is stored per Q node over that Q node's abstracted state, so that
Dietterich's safe abstractions (QNavigateForGet: 4 values, QPickup: 100, ...) can be
written down exactly.

What each callable receives. ``s`` is the state (whatever the environment's agent
observes); ``p`` is the parameter value of the task the callable belongs to -- for a
:class:`Child`, its *parent's* parameter -- and is passed only when that task is
parameterised (``params=`` given, e.g. ``Navigate(t)``):

==============================  ==========================  ===========================
callable                        in a task ``M``             in a parameterised ``M(p)``
==============================  ==========================  ===========================
``Task.terminal``               ``(s)``                     ``(s, p)``
``Task.abstraction``            ``(s)``                     ``(s, p)``
``Task.pseudo_reward``          ``(s')``                    ``(s', p)``
``Task.ends_on`` (a callable)   ``(events)``                ``(events, p)``
``Child.param`` (a callable)    ``(s)``                     ``(s, p)``
``Child.abstraction``           ``(s)``                     ``(s, p)``
``Primitive.abstraction``       ``(s)``                     --
``Primitive.available``         ``(s)``                     --
==============================  ==========================  ===========================

``events`` is the non-empty frozenset of event names the primitive just executed emitted
(``ends_on`` is not called when it emitted none). So ``Get(p)`` can bind its child to the
source of ``p``: ``Child("Navigate", param=lambda s, p: source_of(p, s))``. Every callable is
checked when the :class:`Hierarchy` is built: one that cannot take these positional
arguments is a :class:`~deepmaxq.errors.HierarchyError` naming the task and the callable.
"""

from __future__ import annotations

import functools
import inspect
from dataclasses import dataclass, field, replace
from typing import Any, Callable, Hashable, Iterable, Sequence

from deepmaxq.errors import HierarchyError

State = Any
Abstraction = Callable[..., Hashable]


def _nothing(*_args) -> tuple:
    """The empty abstraction: the value does not depend on the state at all."""
    return ()


@dataclass(frozen=True)
class Primitive:
    """A primitive action: executes ``action`` in the environment and ends at once.

    ``abstraction(s)`` maps a state to the variables that the expected one-step reward
    ``V(a, s)`` depends on (default: the whole state).
    ``available(s)``: where the action may be chosen (an action mask; default: everywhere).
    Not in Dietterich's MAXQ, where an illegal action is only discouraged by its reward; a
    mask keeps a greedy policy from looping on a no-op whose value it has never learned.
    """

    name: str
    action: Any
    abstraction: Abstraction | None = None
    available: Callable[[State], bool] | None = None


@dataclass(frozen=True)
class Child:
    """A Q node: one child of a task, as its parent sees it.

    ``param`` binds a parameterised child: a constant from the child's ``params``, or a
    callable resolved when the child is chosen (Dietterich's ``Navigate(t)`` with ``t``
    bound to the passenger's source): ``param(s)``, or ``param(s, p)`` when the parent is a
    parameterised task (``p`` the parent's parameter: ``Get(p)`` -> ``Navigate(source of p)``).
    ``abstraction`` overrides the parent's abstraction for this Q node only; it receives
    what the parent's ``abstraction`` does: ``(s)``, or ``(s, p)`` in a parameterised parent.
    ``claim``: a :class:`Claim` on a resource the child uses up, respected by cooperative
    teams (none by default).
    """

    node: str
    param: Any = None
    abstraction: Abstraction | None = None
    label: str | None = None
    claim: "Claim | None" = None


@dataclass(frozen=True)
class Claim:
    """A shared resource a child uses up (:attr:`Child.claim`): in a cooperative team an agent
    starts the child only while fewer than ``capacity(s)`` of the others hold a claim on it --
    the dispatching rules' claims, one AGV per waiting item -- and holds one itself from the
    start until ``release`` or the child's end (``deepmaxq.learners.maxq.MaxQQ.claimants``).
    A claim is on its Q node: the same child under another parent, or under another parameter
    value of a parameterised parent, is counted against that Q node's own capacity.

    capacity: ``(s)`` / ``(s, p)`` as :attr:`Child.abstraction`; how many agents may hold the
        resource in s, or None where this start needs no unit (e.g. the item is on board).
    release: event name(s) that end the claim before the child ends (``Task.ends_on``'s
        string forms; ``{param}`` is the parent's parameter), e.g. the item picked up.
    """

    capacity: Callable[..., int | None]
    release: str | Iterable[str] | None = None


@dataclass(frozen=True)
class Task:
    """A composite subtask ``M_i``.

    In a parameterised task (``params`` given) every callable below, and every callable of
    its :class:`Child` entries, also receives the task's parameter ``p`` as a second argument.

    terminal: state predicate ``T_i(s)`` / ``T_i(s, p)``; the task cannot run in, and ends
        on, such states.
    ends_on: event predicate ``ends_on(events)`` / ``ends_on(events, p)`` (``events``: the
        non-empty frozenset of event names the primitive just executed emitted), or a string
        / set of event names, or a ``str.format`` pattern with ``{param}`` for parameterised
        tasks. The task ends when the primitive just executed emitted a matching event (the
        paper's Sec. 1: DM1 ends on "part 1 unloaded at machine 1's drop-off"). Events never
        make a task unavailable.
    abstraction: ``abstraction(s)`` / ``abstraction(s, p)``, the state variables the task's
        completion functions see (default: all).
    pseudo_reward: ``R~_i(s')`` / ``R~_i(s', p)`` paid on reaching a terminal state; drives
        the task's own policy through C~ but is never reported to the parent (C).
    params: the parameter domain of a parameterised task (one node per value is compiled).
    success_reward: a pseudo-reward paid (to C~ only) when the task ends through its
        ``ends_on`` events -- the success of an event-terminated task, which a state alone
        cannot tell from the task becoming impossible.
    """

    name: str
    children: Sequence[str | Child]
    terminal: Callable[..., bool] | None = None
    ends_on: Callable[..., bool] | str | Iterable[str] | None = None
    abstraction: Abstraction | None = None
    pseudo_reward: Callable[..., float] | None = None
    params: Sequence[Hashable] | None = None
    success_reward: float = 0.0


# --------------------------------------------------------------------------- compiled form


@dataclass
class Slot:
    """A compiled Q node ``(parent, child)``: which node it runs and what its C sees."""

    index: int  # position among the parent's children
    label: str  # e.g. "Navigate(source)", "Pickup"
    target: int | None  # node id when the child is fixed
    resolve: Callable[[State], int] | None  # node id from the state when bound by a callable
    key: Callable[[State], Hashable]  # abstraction of this Q node (param already bound)
    capacity: Callable[[State], int | None] | None = None  # Child.claim's, param bound; None: no claim
    release: Callable[[frozenset], bool] | None = None  # events that end the claim early

    def node(self, s: State) -> int:
        """The node this Q node runs in state ``s`` (its parameter bound)."""
        return self.target if self.resolve is None else self.resolve(s)


@dataclass
class Node:
    """A compiled MAX node: a primitive or a composite task bound to one parameter value."""

    id: int
    name: str  # "North", "Root", "Navigate(R)"
    task: str  # the Task/Primitive name it comes from
    param: Any
    primitive: bool
    action: Any = None  # primitives only
    key: Callable[[State], Hashable] = _nothing  # V abstraction (primitives)
    slots: list[Slot] = field(default_factory=list)
    _terminal: Callable[[State], bool] | None = None
    _ends_on: Callable[[frozenset], bool] | None = None
    _pseudo: Callable[[State], float] | None = None
    _available: Callable[[State], bool] | None = None

    def q_name(self, slot: Slot) -> str:
        """The Q node (this task, ``slot``) by name, ``"Root/Navigate(source)"``: how per-Q-node
        tables, counts and messages name it."""
        return f"{self.name}/{slot.label}"

    def can_start(self, s: State) -> bool:
        """Whether a parent may choose this node in ``s``: a task whose T holds may not, nor
        a primitive outside its ``available`` set."""
        if self.primitive:
            try:
                return self._available is None or bool(self._available(s))
            except Exception as e:
                blame(e, f"primitive {self.name!r}: available(s), s = {s!r}")
                raise
        return not self.terminal(s)

    def terminal(self, s: State) -> bool:
        """T_i(s) as a state predicate; primitives are never 'terminal' before running."""
        try:
            return self._terminal is not None and bool(self._terminal(s))
        except Exception as e:
            blame(e, f"task {self.name!r}: terminal(s), s = {s!r}")
            raise

    def ends(self, s: State, events: frozenset) -> bool:
        """Whether the task ends after a primitive that led to ``s`` and emitted ``events``."""
        return self.terminal(s) or self.succeeded(events)

    _success: float = 0.0

    def succeeded(self, events: frozenset) -> bool:
        """Whether ``events`` hold this task's ``ends_on`` event (its success, as against
        ending because its terminal predicate came true)."""
        return self._ends_on is not None and bool(events) and bool(self._ends_on(events))

    def pseudo_reward(self, s: State, events: frozenset = frozenset()) -> float:
        """R~_i(s') on ending in s' after a primitive that emitted ``events``."""
        r = 0.0 if self._pseudo is None else float(self._pseudo(s))
        if self._success and self.succeeded(events):
            r += self._success
        return r

    @property
    def has_pseudo_reward(self) -> bool:
        """Whether the task pays a pseudo-reward (so that C~ differs from C)."""
        return self._pseudo is not None or self._success != 0.0


def blame(e: BaseException, where: str) -> None:
    """Name the hierarchy callable an exception was raised in, below its own traceback (a note:
    Python 3.11+; the try blocks around the calls cost nothing until something raises)."""
    if hasattr(e, "add_note") and not any(n.startswith("deepmaxq: raised in") for n in getattr(e, "__notes__", ())):
        e.add_note(f"deepmaxq: raised in {where}")


def _bind(fn: Callable | None, param: Any, parameterised: bool) -> Callable | None:
    """Turn ``fn(s, param)`` into ``fn(s)`` for one parameter value."""
    if fn is None or not parameterised:
        return fn
    return lambda s, _f=fn, _p=param: _f(s, _p)


def _event_predicate(spec, param, parameterised: bool, task: str):
    if spec is None:
        return None
    if callable(spec):
        return _bind(spec, param, parameterised)
    names = [spec] if isinstance(spec, str) else list(spec)
    if not all(isinstance(n, str) for n in names):
        raise HierarchyError(f"task {task!r}: ends_on must be a callable, an event name or a set of names")
    wanted = frozenset(n.format(param=param) for n in names)
    return lambda events, _w=wanted: not _w.isdisjoint(events)


def _node_name(task: str, param: Any, parameterised: bool) -> str:
    return f"{task}({param})" if parameterised else task


class Hierarchy:
    """A validated, compiled MAXQ task graph.

    >>> h = Hierarchy("Root", [Task("Root", ["Go"], terminal=lambda s: s == 1), Primitive("Go", 0)])
    >>> [n.name for n in h.nodes]
    ['Root', 'Go']
    """

    def __init__(self, root: str, definitions: Sequence[Task | Primitive]):
        self.definitions = self._index(definitions)
        self._validate(root)
        self.root_name = root
        self.nodes: list[Node] = []
        self._ids: dict[tuple[str, Any], int] = {}
        self.root = self._compile(root, None)
        self.by_name = {n.name: n for n in self.nodes}
        self.depth = self._depths()

    # ------------------------------------------------------------------ validation
    @staticmethod
    def _index(definitions) -> dict[str, Task | Primitive]:
        out: dict[str, Task | Primitive] = {}
        for d in definitions:
            if not isinstance(d, (Task, Primitive)):
                raise HierarchyError(f"{d!r} is neither a Task nor a Primitive")
            if not isinstance(d.name, str) or not d.name:
                raise HierarchyError(f"{d!r}: a node needs a non-empty string name")
            if d.name in out:
                raise HierarchyError(f"node {d.name!r} is defined twice")
            out[d.name] = d
        return out

    def _validate(self, root: str) -> None:
        defs = self.definitions
        if root not in defs:
            raise HierarchyError(f"root {root!r} is not defined")
        if isinstance(defs[root], Primitive):
            raise HierarchyError(f"root {root!r} is a primitive; the root must be a composite task")
        if defs[root].params is not None:
            raise HierarchyError(f"root {root!r} cannot be parameterised")
        for d in defs.values():
            if isinstance(d, Primitive):
                for fname in ("abstraction", "available"):
                    f = getattr(d, fname)
                    if f is not None and not callable(f):
                        raise HierarchyError(f"primitive {d.name!r}: {fname} is not a function")
                    _check_arity(f, ("s",), f"primitive {d.name!r}: {fname}")
                continue
            self._validate_task(d)
        # Cycles: depth-first search over the child relation.
        state: dict[str, int] = {}  # 1 = on the path, 2 = done

        def visit(name: str, path: list[str]) -> None:
            state[name] = 1
            d = defs[name]
            if isinstance(d, Task):
                for c in d.children:
                    c = c.node if isinstance(c, Child) else c
                    if state.get(c) == 1:
                        cycle = " -> ".join(path[path.index(c):] + [c]) if c in path else f"{name} -> {c}"
                        raise HierarchyError(f"task {name!r}: cycle in the task graph: {cycle}")
                    if c not in state:
                        visit(c, path + [c])
            state[name] = 2

        visit(root, [root])
        # a task no task lists is a child forgotten (an unused primitive may be one of a shared set of moves)
        if unreached := [n for n, d in defs.items() if n not in state and isinstance(d, Task)]:
            raise HierarchyError(f"{', '.join(map(repr, unreached))}: defined, but no task reaches "
                                 f"{'it' if len(unreached) == 1 else 'them'} from root {root!r} (list it as a child, or leave it out)")

    def _validate_task(self, t: Task) -> None:
        defs = self.definitions
        if isinstance(t.children, (str, bytes)) or not isinstance(t.children, Sequence):
            raise HierarchyError(f"task {t.name!r}: children must be a list of names or Child")
        if len(t.children) == 0:
            raise HierarchyError(f"task {t.name!r} has no children")
        for fname in ("terminal", "abstraction", "pseudo_reward"):
            f = getattr(t, fname)
            if f is not None and not callable(f):
                raise HierarchyError(f"task {t.name!r}: {fname} is not a function")
        if t.terminal is None and t.ends_on is None:
            raise HierarchyError(f"task {t.name!r} has neither a terminal predicate nor ends_on events")
        if t.params is not None and (isinstance(t.params, (str, bytes)) or len(t.params) == 0):
            raise HierarchyError(f"task {t.name!r}: params must be a non-empty list of values")
        par = t.params is not None
        why = f" (task {t.name!r} is parameterised)" if par else ""
        for fname in ("terminal", "abstraction", "pseudo_reward"):
            _check_arity(getattr(t, fname), ("s", "p") if par else ("s",), f"task {t.name!r}: {fname}", why)
        if callable(t.ends_on):
            _check_arity(t.ends_on, ("events", "p") if par else ("events",), f"task {t.name!r}: ends_on", why)
        inside = f" (it is inside parameterised task {t.name!r})" if par else ""
        seen = set()
        for c in t.children:
            child = c if isinstance(c, Child) else Child(c) if isinstance(c, str) else None
            if child is None:
                raise HierarchyError(f"task {t.name!r}: child {c!r} is neither a name nor a Child")
            if child.node not in defs:
                raise HierarchyError(f"task {t.name!r}: child {child.node!r} is not defined")
            if child.abstraction is not None and not callable(child.abstraction):
                raise HierarchyError(f"task {t.name!r}: abstraction of child {child.node!r} is not a function")
            target = defs[child.node]
            parameterised = isinstance(target, Task) and target.params is not None
            if parameterised and child.param is None:
                raise HierarchyError(
                    f"task {t.name!r}: child {child.node!r} is parameterised; give Child(param=...)"
                )
            if not parameterised and child.param is not None:
                raise HierarchyError(f"task {t.name!r}: child {child.node!r} takes no parameter")
            if parameterised and not callable(child.param) and child.param not in target.params:
                raise HierarchyError(
                    f"task {t.name!r}: parameter {child.param!r} of {child.node!r} is not in {list(target.params)}"
                )
            args = ("s", "p") if par else ("s",)
            if callable(child.param):
                _check_arity(child.param, args, f"task {t.name!r}: param of child {child.node!r}", inside)
            _check_arity(child.abstraction, args, f"task {t.name!r}: abstraction of child {child.node!r}", inside)
            if child.claim is not None:
                if not isinstance(child.claim, Claim) or not callable(child.claim.capacity):
                    raise HierarchyError(f"task {t.name!r}: claim of child {child.node!r} must be a Claim(capacity=...)")
                _check_arity(child.claim.capacity, args, f"task {t.name!r}: claim capacity of child {child.node!r}", inside)
            label = _slot_label(child)
            if label in seen:
                raise HierarchyError(f"task {t.name!r}: child {label!r} listed twice")
            seen.add(label)

    # ------------------------------------------------------------------ compilation
    def _compile(self, name: str, param: Any) -> int:
        key = (name, param)
        if key in self._ids:
            return self._ids[key]
        d = self.definitions[name]
        nid = len(self.nodes)
        self._ids[key] = nid
        if isinstance(d, Primitive):
            node = Node(
                nid, d.name, d.name, None, True, action=d.action, key=d.abstraction or (lambda s: s), _available=d.available
            )
            self.nodes.append(node)
            return nid
        par = d.params is not None
        node = Node(
            nid,
            _node_name(name, param, par),
            name,
            param,
            False,
            _terminal=_bind(d.terminal, param, par),
            _ends_on=_event_predicate(d.ends_on, param, par, name),
            _pseudo=_bind(d.pseudo_reward, param, par),
            _success=float(d.success_reward),
        )
        self.nodes.append(node)
        own_key = _bind(d.abstraction, param, par) or (lambda s: s)
        for index, c in enumerate(d.children):
            child = c if isinstance(c, Child) else Child(c)
            target_def = self.definitions[child.node]
            if isinstance(target_def, Task) and target_def.params is not None:
                if callable(child.param):
                    ids = {p: self._compile(child.node, p) for p in target_def.params}
                    resolve = _resolver(ids, _bind(child.param, param, par), node.name, child.node)
                    target = None
                else:
                    target, resolve = self._compile(child.node, child.param), None
            else:
                target, resolve = self._compile(child.node, None), None
            qkey = _bind(child.abstraction, param, par) if child.abstraction else own_key
            slot = Slot(index, _slot_label(child), target, resolve, qkey)
            if child.claim is not None:
                slot.capacity = _bind(child.claim.capacity, param, par)
                slot.release = _event_predicate(child.claim.release, param, par, node.name)
            node.slots.append(slot)
        return nid

    # ------------------------------------------------------------------ queries
    @property
    def primitives(self) -> list[Node]:
        """The primitive nodes, in compilation order."""
        return [n for n in self.nodes if n.primitive]

    @property
    def composites(self) -> list[Node]:
        """The composite task nodes (one per parameter value), in compilation order."""
        return [n for n in self.nodes if not n.primitive]

    def topological(self) -> list[Node]:
        """Nodes ordered children first (the order the exact solver needs)."""
        order: list[Node] = []
        seen: set[int] = set()

        def visit(nid: int) -> None:
            if nid in seen:
                return
            seen.add(nid)
            for slot in self.nodes[nid].slots:
                for child in self.slot_nodes(slot):
                    visit(child)
            order.append(self.nodes[nid])

        visit(self.root)
        return order

    def _depths(self) -> list[int]:
        """Shallowest stack depth of each node (Root = 0): where its joint level is read."""
        depth = [-1] * len(self.nodes)
        depth[self.root] = 0
        frontier = [self.root]
        while frontier:
            nxt = []
            for nid in frontier:
                for slot in self.nodes[nid].slots:
                    for c in self.slot_nodes(slot):
                        if depth[c] < 0:
                            depth[c] = depth[nid] + 1
                            nxt.append(c)
            frontier = nxt
        return depth

    def slot_nodes(self, slot: Slot) -> list[int]:
        """Every node a Q node can run (all parameter values when bound by the state)."""
        if slot.resolve is None:
            return [slot.target]
        return list(slot.resolve.ids.values())  # type: ignore[attr-defined]

    def primitive_actions(self) -> list:
        """The environment actions of the primitives, in compilation order."""
        return [n.action for n in self.primitives]

    def read_through(self, decode: Callable[[State], State]) -> "Hierarchy":
        """The same task graph with every state callable reading ``decode(s)`` instead of ``s``.

        A parameter ``p`` passes through unchanged (``f(s, p)`` becomes ``f(decode(s), p)``);
        ``ends_on``, which reads events, is kept as it is.

        Lets a hierarchy written over observation tuples run where states are encoded ints,
        e.g. through the exact solver's model (``P`` over ``encode_state`` indices).
        """

        def wrap(f):
            return f if f is None else functools.wraps(f)(lambda s, *p, _f=f: _f(decode(s), *p))

        defs: list = []
        for d in self.definitions.values():
            if isinstance(d, Primitive):
                defs.append(replace(d, abstraction=wrap(d.abstraction), available=wrap(d.available)))
                continue
            kids = [
                replace(c, abstraction=wrap(c.abstraction), param=wrap(c.param) if callable(c.param) else c.param)
                if isinstance(c, Child)
                else c
                for c in d.children
            ]
            defs.append(
                replace(d, children=kids, terminal=wrap(d.terminal), abstraction=wrap(d.abstraction), pseudo_reward=wrap(d.pseudo_reward))
            )
        return Hierarchy(self.root_name, defs)

    def __repr__(self) -> str:
        return f"Hierarchy(root={self.root_name!r}, nodes={len(self.nodes)})"

    def describe(self) -> str:
        """The task graph as an indented text tree (shared subtasks shown once in full)."""
        lines: list[str] = []
        shown: set[int] = set()

        def walk(nid: int, depth: int) -> None:
            n = self.nodes[nid]
            mark = "" if n.primitive else (" ..." if nid in shown else "")
            lines.append("  " * depth + n.name + mark)
            if n.primitive or nid in shown:
                return
            shown.add(nid)
            for slot in n.slots:
                targets = self.slot_nodes(slot)
                if slot.resolve is not None:
                    lines.append("  " * (depth + 1) + f"{slot.label} -> one of {[self.nodes[t].name for t in targets]}")
                    continue
                walk(targets[0], depth + 1)

        walk(self.root, 0)
        return "\n".join(lines)


def _slot_label(child: Child) -> str:
    if child.label:
        return child.label
    if child.param is None:
        return child.node
    p = getattr(child.param, "__name__", None) if callable(child.param) else child.param
    return f"{child.node}({p})"


def _check_arity(fn: Callable | None, args: tuple[str, ...], what: str, why: str = "") -> None:
    """Raise HierarchyError unless ``fn`` accepts ``len(args)`` positional arguments.

    ``what`` names the task (or primitive) and the callable; ``why`` says why it gets these
    arguments. A callable without an inspectable signature (some builtins) is let through.
    """
    if fn is None:
        return
    try:
        sig = inspect.signature(fn)
    except (TypeError, ValueError):
        return
    try:
        sig.bind(*([None] * len(args)))
    except TypeError:
        raise HierarchyError(f"{what} must take ({', '.join(args)}){why}; it takes {_takes(sig)}") from None


def _takes(sig: inspect.Signature) -> str:
    """What a signature accepts, in words: "1 argument", "2 to 3 arguments", ..."""
    ps = sig.parameters.values()
    positional = [p for p in ps if p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)]
    need = sum(p.default is p.empty for p in positional)
    most = len(positional)
    if any(p.kind is p.VAR_POSITIONAL for p in ps):
        text = f"at least {need} argument{'s' * (need != 1)}"
    elif need == most:
        text = f"{most} argument{'s' * (most != 1)}"
    else:
        text = f"{need} to {most} arguments"
    kw = [p.name for p in ps if p.kind is p.KEYWORD_ONLY and p.default is p.empty]
    if kw:
        text += f" and requires keyword {', '.join(repr(k) for k in kw)}"
    return text


def _resolver(ids: dict, bind: Callable, parent: str, child: str):
    """``resolve(s)``: the node id of ``child`` for the parameter ``bind(s)`` chooses (the
    parent's own parameter, if any, is already bound into ``bind``)."""

    def resolve(s):
        p = bind(s)
        try:
            return ids[p]
        except KeyError:
            raise HierarchyError(
                f"task {parent!r}: parameter {p!r} chosen for {child!r} is not in {list(ids)}"
            ) from None

    resolve.ids = ids  # type: ignore[attr-defined]
    return resolve
