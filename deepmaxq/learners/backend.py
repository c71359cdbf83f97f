"""What the MAXQ stack machine (:class:`~deepmaxq.learners.maxq.MaxQQ`) shares with the value
backend it holds: the state abstraction (:class:`StateKeys`) and the backend interface
(:class:`ValueBackend`).

The machine decides *what* is learned -- which SMDP samples, the states they cover
(all-states updating) and their discounts, the joint contexts, whether the task ended and
with which pseudo-reward; a backend decides *how* a sample becomes a value, and reads
values back for the greedy choices. Two backends implement it:
:class:`~deepmaxq.learners.maxq.TabularBackend` (apply each sample to dict tables now) and
:class:`~deepmaxq.learners.neural_maxq.NeuralBackend` (replay it through a loss module into
per-Q-node networks).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any, Callable, Hashable, Iterable

from deepmaxq.hierarchy import Hierarchy
from deepmaxq.hierarchy.graph import blame


class StateKeys:
    """What each node of ``hierarchy`` sees of a state (its state abstraction).

    ``children(i, s)``: ``((slot, child, key), ...)`` for the children of composite i that
    may start in s (``Node.can_start``; a parameterised child resolved in s), with the Q
    node's abstracted key of s. ``leaf(a, s)``: primitive a's key of s. Both memoised per
    state with ``cache`` (right for small discrete spaces). ``qkey(key, depth, ctx, child)``:
    at the joint depths (``depth < joint_levels``) the key extended with the others'
    subtasks ``ctx[depth]`` (through ``joint_key(child_name, others)``, if given).
    """

    def __init__(self, hierarchy: Hierarchy, joint_levels: int = 0,
                 joint_key: Callable[[str, Hashable], Hashable] | None = None, cache: bool = True):
        self.nodes = hierarchy.nodes
        self.joint_levels = int(joint_levels)
        self.joint_key = joint_key
        self.cache = cache
        self._cache: list[dict] = [{} for _ in self.nodes]

    def children(self, nid: int, s) -> tuple:
        """((slot, child, key), ...) of the children of ``nid`` that may start in ``s``."""
        cache = self._cache[nid]
        if self.cache:
            hit = cache.get(s)
            if hit is not None:
                return hit
        nodes = self.nodes
        out = []
        for slot in nodes[nid].slots:
            try:
                child = slot.target if slot.resolve is None else slot.resolve(s)
                if nodes[child].can_start(s):
                    key = slot.key(s)
                    hash(key)  # once per state with the cache: a list key fails here, named, not in a table
                    out.append((slot.index, child, key))
            except Exception as e:
                blame(e, f"task {nodes[nid].name!r}, child {slot.label!r} (its param, abstraction or terminal), s = {s!r}")
                raise
        out = tuple(out)
        if self.cache:
            cache[s] = out
        return out

    def leaf(self, nid: int, s):
        """Primitive ``nid``'s abstracted key of ``s``."""
        if self.cache:
            cache = self._cache[nid]
            k = cache.get(s, cache)
            if k is cache:
                k = cache[s] = self.nodes[nid].key(s)
            return k
        return self.nodes[nid].key(s)

    def qkey(self, key, depth: int, ctx, child: int):
        """The Q-node key of ``child``; at joint depths it carries the others' subtasks
        ``ctx[depth]`` (the paper's C^j(i, s, a^j, a^-j))."""
        if depth >= self.joint_levels:
            return key
        others = ctx[depth]
        return (key, others if self.joint_key is None else self.joint_key(self.nodes[child].name, others))


class ValueBackend(ABC):
    """Holds the values of a MAXQ-Q learner and turns its samples into values.

    ``values``: the store read by ``MaxQQ.completion`` / ``num_values`` (``completion``,
    ``completion_tilde``, ``leaf``, ``num_values``, ``state_dict``). ``alpha``: the tabular
    learning rate. A backend serves one stack machine, which calls :meth:`bind` with its
    :class:`StateKeys` once.

    Greedy reads: ``greedy(i, s, depth, ctx)`` is ``argmax_j [V(j,s) + C~(i,s,j)]`` over the
    children that may start in s, as ``(slot, child, Q-node key, V(j,s), C(i,s,j))`` or
    None; ``evaluate(i, s, depth, ctx)`` is ``V(i,s)`` through the graph. ``average``: the
    greedy policy is asking (not learning): a backend may read smoothed values there.

    Samples (only while training): :meth:`leaf_sample` for every primitive step,
    :meth:`smdp_sample` for every child execution that ended, :meth:`after_observe` once
    ``observe`` is done with a step.
    """

    values: Any
    alpha: float
    #: several stack machines with the same state keys may hold this backend (one value store
    #: read and trained by homogeneous agents); otherwise each learner needs its own
    shareable: bool = False

    def bind(self, keys: StateKeys) -> None:
        """Called by each stack machine that holds this backend (once, unless ``shareable``)."""
        bound = getattr(self, "keys", None)
        if bound is not None:
            if not self.shareable:
                raise ValueError("this value backend serves a learner already: give each learner its own")
            if (keys.nodes, keys.joint_levels, keys.joint_key, keys.cache) != (
                    bound.nodes, bound.joint_levels, bound.joint_key, bound.cache):
                raise ValueError("a shared value backend needs learners with the same state keys (hierarchy, "
                                 "joint levels, joint key, caching)")
            return
        self.keys = keys

    @abstractmethod
    def greedy(self, nid: int, s, depth: int, ctx, average: bool = False, skip=()) -> tuple | None:
        """argmax_j [V(j,s) + C~(i,s,j)] -> (slot, child, key, V(j,s), C(i,s,j)) or None, over
        the children not in ``skip`` (node ids claimed out by a team's claims)."""

    @abstractmethod
    def evaluate(self, nid: int, s, depth: int, ctx, average: bool = False) -> float:
        """V(i, s) through the MAXQ graph (Dietterich's EvaluateMaxNode); 0 where nothing can run."""

    @abstractmethod
    def leaf_sample(self, prim: int, key: Hashable, reward: float) -> None:
        """Primitive ``prim`` ran at abstracted ``key`` and earned ``reward``: a sample of V(a, s)."""

    @abstractmethod
    def smdp_sample(self, nid: int, slot: int, depth: int, visited: Iterable[tuple[Hashable, float]], s1, ctx_end,
                    pseudo: float | None) -> None:
        """The child at Q node (``nid``, ``slot``) ended in ``s1``. ``visited``: ``(Q-node key
        of s_k, g_k)`` for every state s_k it visited, newest first; ``ctx_end``: the joint
        context in s1; ``pseudo``: R~_i(s1) where task ``nid`` ended in s1 (targets 0 and R~),
        None where it goes on (bootstrap from its greedy child in s1)."""

    def after_observe(self) -> None:
        """``observe`` is done with a training step (a backend may train on schedule here)."""

    def metrics(self) -> dict[str, float]:
        """Scalars for the run loop (none for a table)."""
        return {}

    @abstractmethod
    def state_dict(self) -> dict:
        """The backend's part of the learner's checkpoint (merged into ``MaxQQ.state_dict``)."""

    @abstractmethod
    def load_state_dict(self, state: dict) -> None:
        """Restore from the learner's checkpoint."""
