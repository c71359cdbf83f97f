"""Feature encoders: a Q node's (or a primitive's) abstracted key -> a float vector.

The hierarchy API abstracts per Q node: ``slot.key(s)`` is an int, a bool or a tuple of
ints/bools (``()`` for "depends on nothing"), and at the joint levels of a multi-agent
learner the learner extends it to ``(key, context)`` with the other agents' subtasks.
A neural value store needs every such key as a fixed-width float vector; an
:class:`Encoder` does that, and a :class:`FeatureMap` holds one encoder per Q node and per
primitive.

Encoders here:

* :class:`OneHot` -- factored one-hot: one one-hot block per tuple component, given each
  component's cardinality, concatenated. The default for the MLPs.
* :class:`KeyIndex` -- one-hot of the *whole* key over an enumerated key set: the exact
  "one-hot of the full abstracted state" (a linear layer over it is a table; the
  tabular/neural equivalence test relies on it).
* :class:`Values` -- one-hot of hashable values from a vocabulary (the other agents'
  subtasks at a joint level: one value, or a tuple of one per other agent).
* :class:`Counts` -- the others' subtasks as per-subtask counts, scaled by the number of
  others (``joint_context="counts"``): k inputs whatever the team's size.
* :class:`Joint` -- ``(key, context) -> [base(key), context(context)]``.
* :class:`Crossed` -- one-hot of the whole key (with the context at a joint level): a
  linear layer over it is an exact table, interactions of the components included.

Builders: :func:`traced_one_hot` (cardinalities traced through the abstractions for a
MultiDiscrete observation: trash, AGV), :func:`factored_one_hot` (cardinalities per Q node / primitive, e.g.
``deepmaxq.envs.taxi.hierarchy.TAXI_CARDINALITIES``), :func:`exact_one_hot` (enumerate a finite state space, apply
every Q node's key function, index the distinct keys) and :func:`infer_factored`
(cardinalities read off an enumerable state space).

An empty key ``()`` encodes as the constant ``[1.0]``, so that even a bias-free linear
layer can represent the one value such a Q node has.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Hashable, Iterable, Mapping, Sequence

import numpy as np

from deepmaxq.errors import ConfigError
from deepmaxq.hierarchy import Hierarchy


def _components(key) -> tuple:
    """A key as a flat tuple of ints: ``3 -> (3,)``, ``True -> (1,)``, ``(2, 4) -> (2, 4)``."""
    if isinstance(key, tuple):
        return tuple(int(k) for k in key)
    return (int(key),)


class Encoder:
    """``encoder(key) -> np.ndarray`` of shape ``(dim,)``, float64."""

    dim: int

    def __call__(self, key) -> np.ndarray:  # pragma: no cover - interface
        raise NotImplementedError


class OneHot(Encoder):
    """Factored one-hot: component ``k`` of the key (an int in ``0..cards[k]-1``) sets one
    bit in its own block; blocks are concatenated. ``OneHot(())`` encodes ``()`` as ``[1.0]``."""

    def __init__(self, cardinalities: Sequence[int] | int):
        cards = (cardinalities,) if isinstance(cardinalities, int) else tuple(int(c) for c in cardinalities)
        if any(c < 1 for c in cards):
            raise ConfigError(f"one-hot cardinalities must be >= 1, got {cards}")
        self.cards = cards
        self.offsets = np.concatenate([[0], np.cumsum(cards)[:-1]]).astype(int) if cards else np.zeros(0, int)
        self.dim = int(sum(cards)) if cards else 1

    def __call__(self, key) -> np.ndarray:
        out = np.zeros(self.dim)
        if not self.cards:
            if key != ():
                raise ValueError(f"expected the empty key (), got {key!r}")
            out[0] = 1.0
            return out
        comps = _components(key)
        if len(comps) != len(self.cards):
            raise ValueError(f"key {key!r} has {len(comps)} components, the encoder expects {len(self.cards)}")
        for c, card, off in zip(comps, self.cards, self.offsets):
            if not 0 <= c < card:
                raise ValueError(f"key {key!r}: component {c} is outside 0..{card - 1}")
            out[off + c] = 1.0
        return out

    def __repr__(self) -> str:
        return f"OneHot({list(self.cards)})"


class KeyIndex(Encoder):
    """One-hot of the whole key over a fixed, enumerated set of keys (in first-seen order)."""

    def __init__(self, keys: Iterable[Hashable]):
        self.index: dict = {}
        for k in keys:
            self.index.setdefault(k, len(self.index))
        self.dim = max(len(self.index), 1)

    def __call__(self, key) -> np.ndarray:
        try:
            i = self.index[key]
        except KeyError:
            raise KeyError(f"key {key!r} was not in the enumerated key set ({len(self.index)} keys)") from None
        out = np.zeros(self.dim)
        out[i] = 1.0
        return out

    def __repr__(self) -> str:
        return f"KeyIndex({len(self.index)} keys)"


class Values(Encoder):
    """One-hot of hashable values from ``vocab``: the input is one value or a tuple of
    ``n`` values (the subtask of each other agent, as ``deepmaxq.learners.multi`` gives
    it), one block each."""

    def __init__(self, vocab: Sequence[Hashable], n: int = 1):
        self.vocab = list(vocab)
        self.pos = {v: i for i, v in enumerate(self.vocab)}
        self.n = int(n)
        self.dim = len(self.vocab) * self.n

    def __call__(self, value) -> np.ndarray:
        vals = tuple(value) if isinstance(value, tuple) else (value,)
        if len(vals) != self.n:
            raise ValueError(f"context {value!r}: expected {self.n} values")
        out = np.zeros(self.dim)
        for j, v in enumerate(vals):
            try:
                out[j * len(self.vocab) + self.pos[v]] = 1.0
            except KeyError:
                raise KeyError(f"context value {v!r} is not in the vocabulary {self.vocab}") from None
        return out

    def __repr__(self) -> str:
        return f"Values({self.vocab}, n={self.n})"


class Counts(Encoder):
    """The others' subtasks at a joint level as ``k`` counts, one per subtask (the context of
    ``joint_context="counts"``), divided by ``n``, the number of others: the input width is
    ``k`` for any team size, where :class:`Values` grows by a block per agent."""

    def __init__(self, k: int, n: int):
        self.dim = int(k)
        self.n = max(int(n), 1)
        self.nnz = min(self.dim, self.n)  # n others occupy at most n of the k counts

    def __call__(self, counts) -> np.ndarray:
        if len(counts) != self.dim:
            raise ValueError(f"context {counts!r}: expected {self.dim} counts")
        return np.asarray(counts, dtype=np.float64) / self.n

    def __repr__(self) -> str:
        return f"Counts({self.dim}, n={self.n})"


class Joint(Encoder):
    """A joint-level Q-node key ``(key, context)`` -> ``[base(key), context(context)]``."""

    def __init__(self, base: Encoder, context: Encoder):
        self.base, self.context = base, context
        self.dim = base.dim + context.dim

    def __call__(self, qkey) -> np.ndarray:
        key, ctx = qkey
        return np.concatenate([self.base(key), self.context(ctx)])

    def __repr__(self) -> str:
        return f"Joint({self.base!r}, {self.context!r})"


class Crossed(Encoder):
    """One-hot of the whole key: one input per combination of its components' values (at a
    joint level crossed with the context's), so a linear layer over it is a table of the Q
    node's values, interactions included, where :class:`OneHot` / :class:`Joint` are additive
    over the components. Width: the product of the cardinalities (at most ``MAX_CROSSED``)."""

    def __init__(self, base: OneHot, context: Values | None = None):
        self.base, self.context = base, context
        self.radices = [*(base.cards or (1,)), *([len(context.vocab)] * context.n if context else [])]
        self.offsets = np.concatenate([[0], np.cumsum(self.radices)[:-1]]).astype(int)
        self.dim = int(np.prod(self.radices, dtype=object))
        if self.dim > MAX_CROSSED:
            raise ConfigError(f"a crossed one-hot of {self!r} has {self.dim} inputs (at most {MAX_CROSSED}); "
                              "use neural.features: factored")
        self.nnz = 1

    def __call__(self, qkey) -> np.ndarray:
        parts = [self.base(qkey)] if self.context is None else [self.base(qkey[0]), self.context(qkey[1])]
        digits = np.flatnonzero(np.concatenate(parts)) - self.offsets  # one hot entry per block, in order
        out = np.zeros(self.dim)
        out[np.ravel_multi_index(digits, self.radices)] = 1.0
        return out

    def __repr__(self) -> str:
        return f"Crossed({self.base!r}" + (f" x {self.context!r})" if self.context else ")")


MAX_CROSSED = 1 << 22  # inputs of one crossed Q node: 4M weights per output of a linear layer


def context_encoder(enc: Encoder) -> Encoder | None:
    """The encoder of the others' subtasks inside a joint-level Q node's encoder; None for a
    plain one (and for a :class:`KeyIndex`, whose enumerated keys may hold a context)."""
    return enc.context if isinstance(enc, (Joint, Crossed)) else None


@dataclass
class FeatureMap:
    """One encoder per Q node and per primitive of a compiled hierarchy.

    ``qnodes[(node_id, slot_index)]`` encodes that Q node's key *as the learner forms it*
    (``key``, or ``(key, context)`` at a joint level); ``leaves[node_id]`` encodes a
    primitive's V key.
    """

    qnodes: dict[tuple[int, int], Encoder] = field(default_factory=dict)
    leaves: dict[int, Encoder] = field(default_factory=dict)

    def check(self, hierarchy: Hierarchy) -> None:
        missing = [n.q_name(s) for n in hierarchy.composites for s in n.slots if (n.id, s.index) not in self.qnodes]
        missing += [n.name for n in hierarchy.primitives if n.id not in self.leaves]
        if missing:
            raise ConfigError(f"no feature encoder for: {', '.join(missing)}")

    def describe(self, hierarchy: Hierarchy) -> str:
        lines = []
        for n in hierarchy.composites:
            for s in n.slots:
                e = self.qnodes[(n.id, s.index)]
                lines.append(f"{n.q_name(s)}: {e!r} -> {e.dim}")
        for n in hierarchy.primitives:
            e = self.leaves[n.id]
            lines.append(f"V({n.name}): {e!r} -> {e.dim}")
        return "\n".join(lines)


# --------------------------------------------------------------------------- builders


def context_vocab(hierarchy: Hierarchy, depth: int, nothing: Hashable = "") -> list:
    """What another agent can be running below stack depth ``depth``: ``nothing`` (the
    marker for "has not started one yet"; ``deepmaxq.learners.multi`` uses ``""``) and the
    name of every node a depth-``depth`` task can run."""
    names: dict = {nothing: None}
    for n in hierarchy.composites:
        if hierarchy.depth[n.id] == depth:
            for s in n.slots:
                for c in hierarchy.slot_nodes(s):
                    names.setdefault(hierarchy.nodes[c].name, None)
    return list(names)


def subtask_vocab(hierarchy: Hierarchy, depth: int) -> list:
    """The subtasks another agent can run below stack depth ``depth``, in a fixed order: what a
    ``joint_context="counts"`` context counts, entry by entry."""
    return context_vocab(hierarchy, depth)[1:]


def joint_nodes(hierarchy: Hierarchy, joint_levels: int) -> set[int]:
    """Composite nodes whose Q nodes are joint (their depth is < ``joint_levels``)."""
    return {n.id for n in hierarchy.composites if hierarchy.depth[n.id] < joint_levels}


def factored_one_hot(
    hierarchy: Hierarchy,
    cardinalities: Mapping[str, Sequence[int] | int],
    *,
    joint_levels: int = 0,
    context: Sequence[Encoder] | Encoder | None = None,
    crossed: bool = False,
) -> FeatureMap:
    """Factored one-hot encoders from a table of cardinalities (``crossed``: one-hot of each
    Q node's whole key instead, :class:`Crossed`; primitives keep factored one-hots).

    ``cardinalities`` is keyed by ``"Task/slot label"`` for Q nodes (the *task* name, so
    ``"Navigate/North"`` covers every ``Navigate(t)``; a compiled name such as
    ``"Navigate(R)/North"`` overrides it) and by the primitive's name for V. A value is the
    cardinality of each key component (``()`` for the empty key). At joint levels each Q
    node's encoder is ``Joint(OneHot(...), context)`` (``context``: one encoder for every
    joint depth, or a sequence of one per depth).
    """
    joint = joint_nodes(hierarchy, joint_levels)
    if joint and context is None:
        raise ConfigError("joint levels need a context encoder (the other agents' subtasks)")
    per_depth = context if isinstance(context, (list, tuple)) else [context] * joint_levels
    fm = FeatureMap()
    for n in hierarchy.composites:
        for s in n.slots:
            cards = cardinalities.get(n.q_name(s), cardinalities.get(f"{n.task}/{s.label}"))
            if cards is None:
                raise ConfigError(f"no cardinalities for Q node {n.task}/{s.label}")
            enc: Encoder = OneHot(cards)
            ctx = per_depth[hierarchy.depth[n.id]] if n.id in joint else None
            if crossed:
                if ctx is not None and not isinstance(ctx, Values):
                    raise ConfigError(f"a crossed one-hot takes a context of subtask names or a count, not {ctx!r}")
                enc = Crossed(enc, ctx)
            elif ctx is not None:
                enc = Joint(enc, ctx)
            fm.qnodes[(n.id, s.index)] = enc
    for n in hierarchy.primitives:
        if n.name not in cardinalities:
            raise ConfigError(f"no cardinalities for primitive {n.name}")
        fm.leaves[n.id] = OneHot(cardinalities[n.name])
    return fm


def enumerate_keys(hierarchy: Hierarchy, states: Iterable) -> tuple[dict, dict]:
    """Every key each Q node and primitive can see over ``states``, in first-seen order.

    A Q node's key is taken where the learner takes it: in states where its parent is not
    terminal and the child it runs may start there (``Node.can_start``).
    """
    qkeys: dict[tuple[int, int], dict] = {(n.id, s.index): {} for n in hierarchy.composites for s in n.slots}
    lkeys: dict[int, dict] = {n.id: {} for n in hierarchy.primitives}
    nodes = hierarchy.nodes
    for st in states:
        for n in hierarchy.composites:
            if n.terminal(st):
                continue
            for s in n.slots:
                if nodes[s.node(st)].can_start(st):
                    qkeys[(n.id, s.index)].setdefault(s.key(st), None)
        for n in hierarchy.primitives:
            lkeys[n.id].setdefault(n.key(st), None)
    return qkeys, lkeys


def exact_one_hot(
    hierarchy: Hierarchy,
    states: Iterable,
    *,
    joint_levels: int = 0,
    contexts: Sequence[Hashable] | None = None,
) -> FeatureMap:
    """One-hot of the full abstracted state of every Q node, learned from an enumerable
    state space (Taxi: all 500 states). At joint levels the index runs over ``(key, c)``
    for every context value ``c`` in ``contexts``, so a linear layer over it is a table of
    the joint completion function ``C^j(i, s, a^j, a^-j)``."""
    joint = joint_nodes(hierarchy, joint_levels)
    if joint and contexts is None:
        raise ConfigError("joint levels need the list of possible contexts")
    qkeys, lkeys = enumerate_keys(hierarchy, list(states))
    fm = FeatureMap()
    for (nid, slot), keys in qkeys.items():
        ks = [(k, c) for k in keys for c in contexts] if nid in joint else list(keys)
        fm.qnodes[(nid, slot)] = KeyIndex(ks)
    for nid, keys in lkeys.items():
        fm.leaves[nid] = KeyIndex(keys)
    return fm


def infer_factored(
    hierarchy: Hierarchy,
    states: Iterable,
    *,
    joint_levels: int = 0,
    context: Encoder | None = None,
    crossed: bool = False,
) -> FeatureMap:
    """Factored one-hot with each component's cardinality = 1 + its largest value seen
    over ``states`` (the generic default for a new discrete domain); ``crossed`` as for
    :func:`factored_one_hot`."""
    qkeys, lkeys = enumerate_keys(hierarchy, list(states))

    def cards(keys, where: str) -> tuple:
        comps = [_components(k) if k != () else () for k in keys]
        if not comps or comps[0] == ():
            return ()
        width = len(comps[0])
        if any(len(c) != width for c in comps):
            raise ConfigError(f"{where}: keys of different lengths; give cardinalities explicitly")
        for i in range(width):
            if (low := min(c[i] for c in comps)) < 0:
                raise ConfigError(f"{where}: key component {i} takes the value {low}: a one-hot needs 0, 1, ...; "
                                  "shift it, or give cardinalities explicitly")
        return tuple(1 + max(c[i] for c in comps) for i in range(width))

    table: dict[str, tuple] = {}
    for n in hierarchy.composites:
        for s in n.slots:
            table[n.q_name(s)] = cards(qkeys[(n.id, s.index)], f"Q node {n.q_name(s)}")
    for n in hierarchy.primitives:
        table[n.name] = cards(lkeys[n.id], f"primitive {n.name}")
    return factored_one_hot(hierarchy, table, joint_levels=joint_levels, context=context, crossed=crossed)


class _Tag(int):
    """An observation entry that remembers its index (value 0), for :func:`traced_one_hot`."""

    index: int

    def __new__(cls, index: int):
        t = super().__new__(cls, 0)
        t.index = index
        return t


def traced_cardinalities(key_fn, nvec: Sequence[int], where: str = "a key") -> tuple:
    """The cardinality of each component of ``key_fn(s)``, for an observation ``s`` that is a
    tuple of small ints with ``nvec[j]`` values in entry j: the key function is called once
    on a tuple of index-tagged entries, and each component it returns is traced back to the
    entry it copied (a bool it computed counts 2). A key that computes anything else from
    the entries cannot be traced; give its cardinalities explicitly then. ``where`` names the
    key (a Q node, a primitive) in the error."""
    key = key_fn(tuple(_Tag(j) for j in range(len(nvec))))
    comps = key if isinstance(key, tuple) else (key,)
    cards = []
    for i, c in enumerate(comps):
        if isinstance(c, _Tag):
            cards.append(int(nvec[c.index]))
        elif isinstance(c, (bool, np.bool_)):
            cards.append(2)
        else:
            raise ConfigError(f"{where}: key component {i} cannot be traced to an observation entry: derived features "
                              "need each component to be an entry as it is or a bool (not a value computed from "
                              "entries); give the domain its own features (docs/api.md)")
    return tuple(cards)


def traced_one_hot(
    hierarchy: Hierarchy,
    nvec: Sequence[int],
    *,
    joint_levels: int = 0,
    context: Sequence[Encoder] | Encoder | None = None,
    crossed: bool = False,
) -> FeatureMap:
    """Factored one-hot features whose cardinalities are read off the hierarchy's own
    abstractions (:func:`traced_cardinalities`) for observations with ``nvec`` values per
    entry (a MultiDiscrete space), so they follow any change of an abstraction; ``crossed``
    as for :func:`factored_one_hot`."""
    table: dict[str, tuple] = {}
    for n in hierarchy.composites:
        for s in n.slots:
            table[n.q_name(s)] = traced_cardinalities(s.key, nvec, f"Q node {n.q_name(s)}")
    for n in hierarchy.primitives:
        table[n.name] = traced_cardinalities(n.key, nvec, f"primitive {n.name}")
    return factored_one_hot(hierarchy, table, joint_levels=joint_levels, context=context, crossed=crossed)


def joint_context_encoders(hierarchy: Hierarchy, joint_levels: int, n_others: int,
                           joint_context: str = "multiset") -> list[Encoder]:
    """At each joint depth, the encoder of ``deepmaxq.learners.multi``'s context there: a
    one-hot of the subtask each of the ``n_others`` other agents runs (a tuple, ordered or
    sorted), with ``joint_context="counts"`` the per-subtask counts (:class:`Counts`), with
    ``"same"`` a one-hot of how many others run the Q node's own subtask."""
    if joint_context == "counts":
        return [Counts(len(subtask_vocab(hierarchy, d)), n_others) for d in range(joint_levels)]
    if joint_context == "same":  # how many of the others run the Q node's own subtask: 0 .. n_others
        return [Values(range(n_others + 1)) for _ in range(joint_levels)]
    return [Values(context_vocab(hierarchy, d), n=n_others) for d in range(joint_levels)]


def derived_features(hierarchy: Hierarchy, observation_space, *, joint_levels: int = 0, n_others: int = 0,
                     joint_context: str = "multiset", crossed: bool = False) -> FeatureMap:
    """The feature map neural mode uses when a domain gives none: factored one-hots of every
    Q node's and primitive's key, with the cardinalities traced through the hierarchy's
    abstractions for a ``MultiDiscrete`` observation space (:func:`traced_one_hot`) or read
    off the enumerated states of a ``Discrete`` one (:func:`infer_factored`); at the joint
    levels the others' subtasks join each Q node's input (:func:`joint_context_encoders`, in
    the form ``joint_context`` gives them). ``crossed``: each Q node's whole key (and
    context) as one one-hot (:class:`Crossed`)."""
    from gymnasium import spaces

    context = joint_context_encoders(hierarchy, joint_levels, n_others, joint_context) if joint_levels else None
    if isinstance(observation_space, spaces.MultiDiscrete):
        return traced_one_hot(hierarchy, [int(n) for n in observation_space.nvec.ravel()],
                              joint_levels=joint_levels, context=context, crossed=crossed)
    if isinstance(observation_space, spaces.Discrete):
        states = range(int(observation_space.start), int(observation_space.start + observation_space.n))
        return infer_factored(hierarchy, states, joint_levels=joint_levels, context=context, crossed=crossed)
    raise ConfigError(
        f"neural mode derives features for Discrete or MultiDiscrete observations, not {type(observation_space).__name__}; "
        "give the domain a features= function (see docs/api.md, 'Train neural')"
    )


def _context_form(x) -> str:
    """What a context encoder (or a ``joint_context`` name) takes: per-subtask counts, one
    count of the others running the Q node's own subtask (``same``), or subtask names."""
    if isinstance(x, str):
        return x if x in ("counts", "same") else "names"
    if isinstance(x, Counts):
        return "counts"
    return "same" if isinstance(x, Values) and all(isinstance(v, int) for v in x.vocab) else "names"


def check_joint_features(hierarchy: Hierarchy, features: FeatureMap, joint_levels: int,
                         joint_context: str = "multiset") -> None:
    """ConfigError where an encoder cannot take the keys its Q node will get: at the joint
    levels the key is ``(key, others' subtasks)``, which a factored :class:`OneHot` cannot
    encode; elsewhere it is the plain key, which a :class:`Joint` encoder cannot. A
    ``"counts"`` context (a count vector) needs a :class:`Counts` context encoder, ``"same"``
    (one int) a :class:`Values` over ints, and the other contexts (tuples of subtask names)
    one over names."""
    features.check(hierarchy)
    joint = joint_nodes(hierarchy, joint_levels)
    for n in hierarchy.composites:
        for s in n.slots:
            enc = features.qnodes[(n.id, s.index)]
            ctx = context_encoder(enc)
            if ctx is not None and _context_form(ctx) != _context_form(joint_context):
                raise ConfigError(
                    f"feature map does not fit joint_context={joint_context!r}: Q node {n.q_name(s)} encodes "
                    f"its context with {ctx!r}; build it with "
                    f"joint_context_encoders(..., joint_context={joint_context!r}), or use derived_features"
                )
            plain = isinstance(enc, (OneHot, Crossed)) and ctx is None
            if (n.id in joint and plain) or (n.id not in joint and ctx is not None):
                want = "a Joint encoder (key, others' subtasks)" if n.id in joint else "a plain encoder"
                raise ConfigError(
                    f"feature map does not fit joint_levels={joint_levels}: Q node {n.q_name(s)} needs {want}; "
                    "build it with joint_levels and context=joint_context_encoders(...), or use derived_features"
                )
