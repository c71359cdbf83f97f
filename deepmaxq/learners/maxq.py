"""MAXQ-Q (Dietterich 2000, Table 4), written as a step-driven stack machine.

The recursive MAXQ-Q algorithm is unrolled into an explicit stack of frames so that the
learner can be driven one primitive at a time (``act`` / ``observe``), which is what an
asynchronous multi-agent simulator needs. The equations, in the paper's notation:

* primitive a, reward r:            ``V(a,s) <- (1-alpha) V(a,s) + alpha r``
  (or, with ``leaf_alpha="mean"``, the sample mean of the rewards seen: alpha = 1/n)
* child a of task i ends in s' after discount ``g = gamma^N`` (or ``exp(-beta tau)``),
  for every state s_k visited during that execution ("all-states updating"):
  ``a* = argmax_a' [V(a',s') + C~(i,s',a')]``
  ``C~(i,s_k,a) <- (1-alpha) C~ + alpha g_k [R~_i(s') + C~(i,s',a*) + V(a*,s')]``
  ``C (i,s_k,a) <- (1-alpha) C  + alpha g_k [C(i,s',a*) + V(a*,s')]``
  and, when s' is terminal for i: the bracket is ``R~_i(s')`` for C~ and ``0`` for C.
  With ``joint_residual`` the joint Q nodes' targets add ``R_k - V(a, s_k)``, R_k the child's
  discounted reward from s_k to its end (see :class:`MaxQQ`).
  Where an episode ends with the root's own T_root holding in s', a subtask whose own T_i
  does not hold was interrupted by the root's end and takes no sample, as at a time limit
  (``episode_end="interrupt"``; ``"all"``: it ends too, bracket 0).
* all-goals updating (Kaelbling 1993; Dietterich 2000, Sec. 6): a primitive a run by
  ``M(p)`` from s to s' is a sample for every other ``M(p')`` that could run in s and run a
  there: its Q node takes the update above with ``p'``'s termination and pseudo-reward.
* ``V(i,s) = V(j,s) + C(i,s,j)`` with ``j = argmax_j [V(j,s) + C~(i,s,j)]`` for composite i.

Multi-agent learners reuse this machine: at the *joint levels* (stack depth < joint_levels)
a Q node's key is extended with the subtasks the other agents run at that depth, which a
coordinator supplies through ``context`` (the paper's Eq. 2: C^j(i, s, a^j, a^-j)).

Who does what. :class:`MaxQQ` is the stack machine: acting, epsilon per node, termination,
pseudo-rewards, all-states updating and joint contexts live there once. Each sample it
produces -- ``(a, key(s), r)`` for a primitive, ``(i, a, [(key(s_k), g_k)], s', context at
s', R~_i(s') or None)`` for a child that ended -- goes to the **value backend** it holds
(:class:`~deepmaxq.learners.backend.ValueBackend`), which also answers the greedy reads
(``argmax_j`` and ``V(i,s)`` above):

* :class:`TabularBackend` (below) applies each sample to dict tables at once: the
  equations exactly as written, the reference every other mode is checked against;
* :class:`~deepmaxq.learners.neural_maxq.NeuralBackend` puts it in TorchRL replay and
  regresses per-Q-node networks on the same brackets as targets
  (:class:`~deepmaxq.learners.maxq_loss.MaxQLoss`), for state spaces no table covers; a
  batch of one, applied at once, is the tabular update again
  (``tests/test_neural_equivalence.py``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable, Hashable, Sequence

import numpy as np

from deepmaxq.errors import HierarchyError
from deepmaxq.hierarchy import Hierarchy
from deepmaxq.learners.backend import StateKeys, ValueBackend
from deepmaxq.learners.base import Learner, hashable
from deepmaxq.values.keys import pack, pack_counts, unpack
from deepmaxq.values.tabular import TabularValues, read_joint


#: ``TabularBackend(planning=...)``: outcomes kept per (task, slot, depth, key) in the model of the moves
MODEL_OUTCOMES = 8

#: ``MaxQQ(episode_end=...)``: at the root's own end, are unfinished subtasks interrupted, or ended.
EPISODE_ENDS = ("interrupt", "all")


@dataclass
class EpsilonSchedule:
    """Epsilon-greedy inside every task: ``eps(t) = end + (start - end) * exp(-t / decay_steps)``.

    ``t`` counts the decisions that task node has made, so each node cools at its own pace
    (Dietterich cooled Boltzmann temperatures per node for the same reason).
    """

    start: float = 1.0
    end: float = 0.0
    decay_steps: float = 2000.0

    def __post_init__(self):
        if not (0.0 <= self.start <= 1.0 and 0.0 <= self.end <= 1.0 and self.decay_steps > 0):
            raise ValueError(f"EpsilonSchedule: start and end are probabilities in [0, 1] and decay_steps > 0 "
                             f"(got start={self.start!r}, end={self.end!r}, decay_steps={self.decay_steps!r})")

    def __call__(self, t: int) -> float:
        return self.end + (self.start - self.end) * math.exp(-t / self.decay_steps)


class Frame:
    """One active composite task on the stack."""

    __slots__ = ("node", "slot", "child", "child_start", "claim")

    def __init__(self, node: int):
        self.node = node
        self.slot = -1  # Q node (child index) now executing
        self.child = -1  # node id of that child
        self.child_start = 0  # trajectory index where the child started
        self.claim = False  # the child holds a unit of its Q node's Claim



class TabularBackend(ValueBackend):
    """The tabular value backend: :class:`TabularValues` updated by each sample as it
    arrives, by the equations of the module docstring.

    alpha: learning rate of every table (``MaxQQ.alpha`` sets it).
    leaf_alpha: None (use ``alpha``) or ``"mean"``: V(a, s) as the sample mean of its
        rewards (alpha = 1/n per entry; ``leaf_counts`` holds the n).
    The store's ``avg`` (``root_average``) is what :meth:`greedy` reads at the root for the
    greedy policy (``average=True``).
    planning: Dyna-style planning (Sutton 1990), 0 (default) for none: after every training
        step, that many SMDP updates replayed from a model of the *moves* -- the samples of
        Q nodes whose child is a primitive (one step: its outcomes change little; a
        subtask's change with its policy). The model keeps each (task, slot, key)'s last
        :data:`MODEL_OUTCOMES` outcomes (s', the joint context in s' at a joint level, the
        discount, R~ or None); a replay draws an entry, then one of its outcomes, uniformly
        (``rng``), and applies the update with today's values: a state visited rarely keeps
        its values in step with its successors' instead of where they stood at its last
        visit (a route from a start corner; at a joint root, a Put valued when the partner
        still wandered). It assumes a move's outcome is a function of its Q node's key: where
        another agent can end a task through what that key does not see, a rare entry's last
        outcome is replayed as often as a common one's, and learning got worse
        (docs/results.md).
    """

    def __init__(self, values: TabularValues, *, alpha: float = 0.25, leaf_alpha: str | None = None,
                 planning: int = 0, rng: np.random.Generator | None = None):
        if leaf_alpha not in (None, "mean"):
            raise ValueError(f"leaf_alpha must be None or 'mean', got {leaf_alpha!r}")
        if isinstance(planning, bool) or not isinstance(planning, (int, np.integer)) or planning < 0:
            raise ValueError(f"planning must be an int >= 0, got {planning!r}")
        self.values = values
        self.alpha = float(alpha)
        self.leaf_alpha = leaf_alpha
        self.nodes = values.h.nodes
        self.root = values.h.root
        self.leaf_counts: list[dict] = [{} for _ in self.nodes]
        self.planning = int(planning)
        self.rng = rng if rng is not None else np.random.default_rng(0)
        # the model of the moves (``planning``): (task, slot, depth, key) -> its last outcomes
        # [(s', context or None, g, R~ or None), ...] and how many it has seen;
        # ``_entries``: the keys in order (for uniform draws)
        self.model: dict[tuple, list] = {}
        self.model_seen: dict[tuple, int] = {}
        self._entries: list[tuple] = []
        if self.planning:  # the end-of-step hook only where there is a model to replay
            self.after_observe = self._plan
        self._moves = frozenset((n.id, q.index) for n in values.h.composites for q in n.slots
                                if q.resolve is None and self.nodes[q.target].primitive)

    # ----------------------------------------------------------------- greedy reads
    def evaluate(self, nid: int, s, depth: int, ctx, average: bool = False) -> float:
        """V(i, s): recursive evaluation of the MAXQ graph (Dietterich's EvaluateMaxNode)."""
        if self.nodes[nid].primitive:
            return self.values.V[nid].get(self.keys.leaf(nid, s), self.values.init)
        j = self.greedy(nid, s, depth, ctx, average)
        if j is None:
            return 0.0
        return j[3] + j[4]

    def greedy(self, nid: int, s, depth: int, ctx, average: bool = False, skip=()):
        """argmax_j [V(j,s) + C~(i,s,j)] -> (slot, child, key, V(j,s), C(i,s,j)) or None, over
        the children not in ``skip`` (node ids claimed out: :attr:`MaxQQ.claimants`)."""
        vals = self.values
        C, Ct, init, ct_init = vals.C[nid], vals.Ct[nid], vals.init, vals.ct_init[nid]
        if average and vals.avg is not None and nid == self.root:
            C = Ct = vals.avg  # the greedy policy reads the averaged root values (TabularValues)
        keys, nodes, V = self.keys, self.nodes, vals.V
        # a joint entry never updated reads its marginal (TabularValues' joint_init)
        Cm = vals.Cm[nid] if vals.marginal and depth < keys.joint_levels else None
        Ctm = vals.Ctm[nid] if Cm is not None else None
        best = None
        best_q = -math.inf
        for slot, child, key in keys.children(nid, s):
            if skip and child in skip:
                continue
            k = keys.qkey(key, depth, ctx, child)
            if nodes[child].primitive:  # V(j, s): evaluate's first case, read here without the call
                v = V[child].get(keys.leaf(child, s), init)
            else:
                v = self.evaluate(child, s, depth + 1, ctx)
            q = v + (Ct[slot].get(k, ct_init) if Cm is None else read_joint(Ct[slot], Ctm[slot], k, ct_init))
            if q > best_q:
                best_q = q
                best = (slot, child, k, v, C[slot].get(k, init) if Cm is None else read_joint(C[slot], Cm[slot], k, init))
        return best

    # ----------------------------------------------------------------- samples
    def leaf_sample(self, prim: int, key, reward: float) -> None:
        """V(a,s) <- (1-alpha) V(a,s) + alpha r."""
        table = self.values.V[prim]
        alpha = self.alpha
        if self.leaf_alpha == "mean":
            counts = self.leaf_counts[prim]
            n = counts[key] = counts.get(key, 0) + 1
            alpha = 1.0 / n
        table[key] = (1.0 - alpha) * table.get(key, self.values.init) + alpha * reward

    def smdp_sample(self, nid: int, slot: int, depth: int, visited, s1, ctx_end, pseudo: float | None) -> None:
        """The SMDP update of C and C~ at Q node (nid, slot) for every visited state: targets
        0 and R~ where task nid ended in s1, else the greedy child's in s1 under ``ctx_end``."""
        if self.planning and (nid, slot) in self._moves:
            ctx = ctx_end if depth < self.keys.joint_levels else None  # only joint keys read it
            for key, g in visited:
                self._remember((nid, slot, depth, key), (s1, ctx, g, pseudo))
        self._update(nid, slot, depth, visited, s1, ctx_end, pseudo)

    def _update(self, nid: int, slot: int, depth: int, visited, s1, ctx_end, pseudo: float | None) -> None:
        vals = self.values
        joint = vals.marginal and depth < self.keys.joint_levels  # joint entries start from the marginal
        if pseudo is not None:
            tgt_c, tgt_ct = 0.0, pseudo
            vals.saw_pseudo_reward(nid, pseudo)
        else:
            best = self.greedy(nid, s1, depth, ctx_end)
            if best is None:  # nothing can run in s1 under this task: no sample to learn from
                return
            slot1, _, k1, v1, c1 = best
            tgt_c = v1 + c1
            tgt_ct = v1 + read_joint(vals.Ct[nid][slot1], vals.Ctm[nid][slot1] if joint else None, k1, vals.ct_init[nid])
        C = vals.C[nid][slot]
        Ct = vals.Ct[nid][slot]
        separate = Ct is not C
        alpha, init, ct_init = self.alpha, vals.init, vals.ct_init[nid]
        averaged = vals.avg is not None and nid == self.root
        Cm, Ctm = (vals.Cm[nid][slot], vals.Ctm[nid][slot]) if joint else (None, None)
        for key, g, *residual in visited:  # (key, g) or, with joint_residual, (key, g, R_k - V(a, s_k))
            r = residual[0] if residual else 0.0
            c = read_joint(C, Cm, key, init)  # a new joint entry starts from its marginal, before the sample
            ct = read_joint(Ct, Ctm, key, ct_init) if separate else 0.0
            if joint:  # the marginal takes every joint sample of its key
                base = key[0]  # StateKeys.qkey: (key, others)
                Cm[base] = (1.0 - alpha) * Cm.get(base, init) + alpha * (g * tgt_c + r)
                if separate:
                    Ctm[base] = (1.0 - alpha) * Ctm.get(base, ct_init) + alpha * (g * tgt_ct + r)
            C[key] = (1.0 - alpha) * c + alpha * (g * tgt_c + r)
            if separate:
                Ct[key] = (1.0 - alpha) * ct + alpha * (g * tgt_ct + r)
            if averaged:
                vals.update_average(slot, key)

    # ----------------------------------------------------------------- planning
    def _remember(self, entry: tuple, outcome: tuple) -> None:
        outcomes = self.model.get(entry)
        if outcomes is None:
            outcomes = self.model[entry] = []
            self._entries.append(entry)
        seen = self.model_seen.get(entry, 0)
        if seen < MODEL_OUTCOMES:
            outcomes.append(outcome)
        else:  # a ring: the oldest outcome makes room
            outcomes[seen % MODEL_OUTCOMES] = outcome
        self.model_seen[entry] = seen + 1

    def _plan(self) -> None:
        """``planning`` replayed updates from the model of the moves (the end-of-step hook)."""
        if not self._entries:
            return
        rng, entries, model = self.rng, self._entries, self.model
        for i in rng.integers(len(entries), size=self.planning):
            nid, slot, depth, key = entry = entries[i]
            outcomes = model[entry]
            s1, ctx, g, pseudo = outcomes[int(rng.integers(len(outcomes)))] if len(outcomes) > 1 else outcomes[0]
            self._update(nid, slot, depth, ((key, g),), s1, ctx, pseudo)

    # ----------------------------------------------------------------- checkpoints
    def state_dict(self) -> dict:
        """The tables and the leaf counts (through the key codec, :mod:`deepmaxq.values.keys`)."""
        state = {"values": self.values.state_dict(), "leaf_counts": pack_counts(self.leaf_counts)}
        if self.planning:  # the model: outcome j of entry e as the row (e, j, s', context, R~) -> g
            state["model"] = pack({(e, j, s1, ctx, pseudo): g for e, outcomes in self.model.items()
                                   for j, (s1, ctx, g, pseudo) in enumerate(outcomes)})
            state["model_seen"] = pack_counts([self.model_seen])[0]
        return state

    def load_state_dict(self, state: dict) -> None:
        """Restore what :meth:`state_dict` wrote."""
        self.values.load_state_dict(state["values"])
        self.leaf_counts = [unpack(c) for c in state.get("leaf_counts", [[] for _ in self.nodes])]
        if self.planning:
            self.model_seen = {e: int(n) for e, n in unpack(state["model_seen"]).items()}
            self._entries = list(self.model_seen)
            self.model = {e: [] for e in self._entries}
            for (e, _, s1, ctx, pseudo), g in unpack(state["model"]).items():  # rows in (entry, j) order
                self.model[e].append((s1, ctx, g, pseudo))


class MaxQQ(Learner):
    """MAXQ-Q for one agent over a compiled :class:`Hierarchy`: the stack machine, with its
    values in a :class:`~deepmaxq.learners.backend.ValueBackend` (tabular by default).

    Parameters
    ----------
    hierarchy: the task graph.
    alpha: learning rate of every table.
    leaf_alpha: ``None`` (use ``alpha``) or ``"mean"``: V(a, s) is a stationary expected
        reward, so its exact estimator is the sample mean (alpha = 1/n per entry). It matters
        where a primitive's reward is noise it does not cause (a team reward earned by
        other agents during the move): a constant alpha leaves V(a, s) jumping with every
        sample and the subtasks' choices with it.
    gamma: discount per primitive step (an ``observe(discount=...)`` overrides it, e.g.
        ``exp(-beta tau)`` in continuous time).
    epsilon: exploration schedule, per task node.
    init, init_tilde: value of a never-updated entry; ``init_tilde`` (default ``init``) for the
        C~ tables of tasks with a pseudo-reward (see :class:`TabularValues`): where the
        pseudo-reward makes those values positive, an init of 0 is pessimistic and a route
        never tried stays untried; an upper bound of the pseudo-reward is optimistic.
        ``init_tilde="pseudo_reward"``: that bound read off the task itself, the largest
        pseudo-reward it has paid so far.
    root_average: None, or the rate of an exponential average, per entry, of the root's
        completion values over their updates, which the greedy policy (``training=False``)
        reads instead of the values themselves; learning and exploration use the values. A
        constant alpha keeps the values following the noise of the last few samples (under
        a team reward, the others' deliveries), so the greedy choice between near-equal
        subtasks flips from one update to the next; the average follows the values' trend.
    planning: replayed updates per training step from a model of the moves (Dyna; see
        :class:`TabularBackend`), 0 for none: a state visited rarely (a start corner) otherwise
        keeps the values of its last visit, and a greedy policy can bump into a wall there
        for ever.
    rng: the run's ``numpy.random.Generator`` (all exploration and planning draws come from it).
    joint_levels: stack depths whose Q nodes are joint (0 = single agent / selfish).
    joint_init: ``"marginal"`` (default): a joint entry never updated reads -- and its first
        update starts from -- the marginal of its Q node over the others' subtasks, learned
        from every joint sample, where that is below ``init`` (see :class:`TabularValues`);
        ``"init"``: ``init`` always, the paper's tables.
    joint_residual: at the joint levels, each completion sample also takes the child's reward
        about its value, ``R_k - V(a, s_k)`` (R_k: the discounted reward the child earned from
        s_k to its end), so that ``V(a, s) + C^j(i, s, a, a^-j)`` is the joint SMDP value. The
        paper's C^j sees the others but V(a, s) does not, so where what a child earns depends on
        them (two agents after one part: one trip ends without the delivery) the decomposition
        averages it away. Tabular only, not with ``planning``.
    context: ``context(depth) -> hashable`` — the other agents' subtasks at that depth.
    joint_key: ``joint_key(child_name, others) -> hashable`` — what of the others' subtasks
        ``others`` (``context(depth)``) the Q node of child ``child_name`` keys its joint
        values by; None: all of it (the paper's C^j(i, s, a^j, a^-j)).
    episode_end: what an episode that ends with the root's own termination holding does to
        the active subtasks whose own termination does not hold. ``"interrupt"`` (default):
        they were interrupted by the root's end and take no sample from that step, as at a
        time limit: a sample "nothing left to pay" would key an end that happened elsewhere
        (the other agent finishing the team's job while I navigate) into C(Nav, cell, move),
        a value that sees only my cell. ``"all"``: every active task ends with the episode
        (target 0), Dietterich's reading. Where the root's own termination does not hold at
        the episode's end (an end the hierarchy does not model), both end every task.
    all_goals: all-goals updating (module docstring): each primitive step of a parameterised
        task also updates that task's other parameter values (Navigate(t) for every t), so
        a route learned towards one target is learned towards all; a routing problem with k
        targets then learns from k samples per step instead of one.
    cache_keys: memoise abstractions per observation (right for small discrete spaces).
    values: the :class:`TabularValues` to learn into (e.g. shared by a team); default new ones.
    backend: another value backend (e.g. :class:`~deepmaxq.learners.neural_maxq.NeuralBackend`);
        default a :class:`TabularBackend` over ``values``. The tabular options (``alpha``,
        ``init``, ``init_tilde``, ``root_average``, ``leaf_alpha``, ``planning``, ``joint_init``,
        ``values``) are then the backend's own and must be left at their defaults here.
    """

    def __init__(
        self,
        hierarchy: Hierarchy,
        *,
        alpha: float = 0.25,
        gamma: float = 1.0,
        epsilon: EpsilonSchedule | None = None,
        rng: np.random.Generator | None = None,
        init: float = 0.0,
        init_tilde: float | str | None = None,
        root_average: float | None = None,
        leaf_alpha: str | None = None,
        planning: int = 0,
        joint_levels: int = 0,
        joint_init: str = "marginal",
        joint_residual: bool = False,
        context: Callable[[int], Hashable] | None = None,
        joint_key: Callable[[str, Hashable], Hashable] | None = None,
        episode_end: str = "interrupt",
        all_goals: bool = True,
        cache_keys: bool = True,
        values: TabularValues | None = None,
        backend: ValueBackend | None = None,
    ):
        if not isinstance(hierarchy, Hierarchy):
            raise ValueError(f"MaxQQ: hierarchy must be a deepmaxq Hierarchy, got {type(hierarchy).__name__}")
        if not 0.0 <= gamma <= 1.0:
            raise ValueError(f"gamma must be in [0, 1], got {gamma!r}")
        if epsilon is not None and not callable(epsilon):
            raise ValueError(f"epsilon must be an EpsilonSchedule (a node's decision count -> a probability), got {epsilon!r}")
        self.h = hierarchy
        self.nodes = hierarchy.nodes
        rng = rng if rng is not None else np.random.default_rng(0)
        if backend is None:
            if not 0.0 < alpha <= 1.0:
                raise ValueError(f"alpha must be in (0, 1], got {alpha!r}")
            if leaf_alpha not in (None, "mean"):
                raise ValueError(f"leaf_alpha must be None or 'mean', got {leaf_alpha!r}")
            if values is None:
                values = TabularValues(hierarchy, init, init_tilde, root_average, joint_init)
            elif values.joint_init != joint_init:
                raise ValueError(f"joint_init={joint_init!r}, but the values given keep {values.joint_init!r}")
            backend = TabularBackend(values, alpha=alpha, leaf_alpha=leaf_alpha, planning=planning, rng=rng)
        elif (alpha, init, init_tilde, root_average, leaf_alpha, planning, joint_init, values) != (
                0.25, 0.0, None, None, None, 0, "marginal", None):
            raise ValueError("alpha, init, init_tilde, root_average, leaf_alpha, planning, joint_init and values are "
                             "the tabular backend's options: with backend=..., give the backend its own")
        if episode_end not in EPISODE_ENDS:
            raise ValueError(f"episode_end must be one of {EPISODE_ENDS}, got {episode_end!r}")
        if joint_residual and (not isinstance(backend, TabularBackend) or backend.planning):
            raise ValueError("joint_residual needs the tabular backend, without planning")
        self.joint_residual = bool(joint_residual)
        self.episode_end = episode_end
        # per composite node: the other parameter values of its task (all-goals updating)
        self.siblings = [
            [m.id for m in self.nodes if not m.primitive and m.task == n.task and m.id != n.id]
            if all_goals and not n.primitive and n.param is not None else []
            for n in self.nodes
        ]
        self.has_claim = [any(sl.capacity is not None for sl in n.slots) for n in self.nodes]  # a child with a Claim
        self.gamma = float(gamma)
        self.epsilon = epsilon or EpsilonSchedule()
        self.rng = rng
        self.joint_levels = int(joint_levels)
        self.context = context
        #: (depth, others) -> the context checked and in the team's form, and depth -> a valid one
        #: for the errors (``maxq_team`` sets both)
        self.canonical_context = self.context_example = None
        self.joint_key = joint_key
        self.cache_keys = cache_keys
        self.keys = StateKeys(hierarchy, self.joint_levels, joint_key, cache_keys)
        self.backend = backend
        backend.bind(self.keys)
        # the backend's end-of-step hook, None where the backend has none: a per-step call saved
        hook = backend.after_observe
        self._after_observe = None if getattr(hook, "__func__", None) is ValueBackend.after_observe else hook
        self.training = True
        self.decisions = [0] * len(self.nodes)  # per node, drives its epsilon
        self.trace: list | None = None  # set to [] to record ("enter"/"exit"/"act", depth, name)
        # tell(depth, subtask): hears every announce (a team's board of what its agents started)
        self.tell: Callable[[int, str | None], None] | None = None
        # The team whose claims this agent respects (Child.claim); None: claims are not read.
        self.claimants: Sequence[MaxQQ] | None = None
        self.reset()

    # ================================================================= the backend's state
    @property
    def values(self):
        """The value store (:class:`TabularValues`, or the backend's): C, C~ and V."""
        return self.backend.values

    @values.setter
    def values(self, values) -> None:
        self.backend.values = values

    @property
    def alpha(self) -> float:
        """The tabular learning rate (settable: a schedule may change it between episodes)."""
        return self.backend.alpha

    @alpha.setter
    def alpha(self, alpha: float) -> None:
        self.backend.alpha = float(alpha)

    @property
    def leaf_counts(self) -> list[dict]:
        """Per primitive, how many rewards each key's V has averaged (``leaf_alpha="mean"``)."""
        return self.backend.leaf_counts

    @leaf_counts.setter
    def leaf_counts(self, counts: list[dict]) -> None:
        self.backend.leaf_counts = counts

    # ================================================================= values
    def _evaluate(self, nid: int, s, depth: int, ctx) -> float:
        """V(i, s) through the graph, as the current policy reads it (the backend's)."""
        return self.backend.evaluate(nid, s, depth, ctx, not self.training)

    def _greedy(self, nid: int, s, depth: int, ctx):
        """argmax_j [V(j,s) + C~(i,s,j)] -> (slot, child, key, V(j,s), C(i,s,j)) or None,
        as the current policy reads it (the backend's)."""
        return self.backend.greedy(nid, s, depth, ctx, not self.training)

    def value(self, task: str, state, context: Hashable = None) -> float:
        """V(task, state) under the current tables (the projected value function).

        ``context``: the other agents' subtasks at the joint level(s) (multi-agent only),
        one entry per joint depth.
        """
        node = self._node(task)
        state = hashable(state)  # an ndarray or list as act() takes it
        if not node.primitive and node.terminal(state):
            return 0.0  # a task that has ended has nothing left to earn
        return self._evaluate(node.id, state, self.h.depth[node.id], self._ctx_arg(context, self.h.depth[node.id]))

    def completion(self, task: str, state, child: str, context: Hashable = None) -> float:
        """C(task, state, child): ``child`` is a Q-node label ("Navigate(source)") or the
        name of the node it runs in ``state`` ("Navigate(R)")."""
        node = self._node(task)
        state = hashable(state)
        depth = self.h.depth[node.id]
        for slot in node.slots:
            if slot.label == child or self.nodes[slot.node(state)].name == child:
                key = self.keys.qkey(slot.key(state), depth, self._ctx_arg(context, depth), slot.node(state))
                return self.values.completion(node.id, slot.index, key)
        raise KeyError(f"{child!r} is not a child of {task!r}")

    def _node(self, task: str):
        """The node named ``task`` (a parameterised task's nodes are named with their value: "Go(0)")."""
        try:
            return self.h.by_name[task]
        except (KeyError, TypeError):
            raise KeyError(f"no task named {task!r} (known: {', '.join(n.name for n in self.nodes)})") from None

    def _ctx_arg(self, context, depth: int) -> tuple:
        """The context argument checked; a task below the joint levels needs none."""
        if self.joint_levels == 0 or (context is None and depth >= self.joint_levels):
            return ()
        if context is None:
            raise ValueError(f"this learner has joint levels: give the others' subtasks as context, one tuple per "
                             f"joint level ({self.joint_levels}){self._context_example()}")
        context = tuple(context)
        if len(context) != self.joint_levels or not all(isinstance(c, tuple) for c in context):
            raise ValueError(
                f"context must hold one tuple of the others' subtasks per joint level ({self.joint_levels})"
                f"{self._context_example()}; got {context!r}"
            )
        if self.canonical_context is not None:  # a team member: checked against the team's board
            context = tuple(self.canonical_context(d, c) for d, c in enumerate(context))
        return context

    def _context_example(self) -> str:
        """", e.g. <a valid context>" for the errors (a team member's, from its board), else ""."""
        if self.context_example is None:
            return ""
        return ", e.g. " + repr(tuple(self.context_example(d) for d in range(self.joint_levels)))

    def _context(self) -> tuple:
        if self.joint_levels == 0 or self.context is None:
            return ()
        return tuple(self.context(d) for d in range(self.joint_levels))

    def num_values(self) -> int:
        return self.values.num_values()

    def metrics(self) -> dict[str, float]:
        """The backend's scalars (none for the tabular one)."""
        return self.backend.metrics()

    # ================================================================= acting
    def reset(self) -> None:
        """Start of an episode: an empty stack and trajectory."""
        self.stack: list[Frame] = []
        self.traj_s: list = []  # states at which primitives were executed
        self.traj_g: list[float] = []  # discount of each executed primitive
        self.traj_c: list[tuple] = []  # the joint context at each of those states
        self.traj_r: list[float] = []  # the reward of each executed primitive (joint_residual)
        self.offset = 0  # trajectory index of traj_*[0] (trimmed from the front)
        self._last = None  # (primitive node, state, context) awaiting observe()
        # The subtask last started at each joint depth: what this agent tells the others.
        self.started: list[str | None] = [None] * self.joint_levels
        for depth in range(self.joint_levels):
            self.announce(depth, None)

    def announce(self, depth: int, subtask: str | None) -> None:
        """This agent now runs ``subtask`` (None: nothing yet) at joint depth ``depth``: its
        ``started`` entry, and what ``tell`` (if set) passes on to the others."""
        self.started[depth] = subtask
        if self.tell is not None:
            self.tell(depth, subtask)

    def episode_state(self) -> tuple:
        """The in-episode state (stack and the trajectory its frames still need), to set aside
        around an evaluation or keep in a checkpoint."""
        self._trim()  # a continuing task keeps up to 4,096 steps it will never read again
        frames = [(f.node, f.slot, f.child, f.child_start, f.claim) for f in self.stack]
        return (frames, list(self.traj_s), list(self.traj_g), list(self.traj_c), self.offset, self._last,
                list(self.started), list(self.traj_r))

    def set_episode_state(self, state: tuple) -> None:
        frames, self.traj_s, self.traj_g, self.traj_c, self.offset, self._last, started = state[:7]
        # rewards joined the state later: a run saved before has no joint_residual to read them
        self.traj_r = list(state[7]) if len(state) > 7 else [0.0] * len(self.traj_s)
        for depth, subtask in enumerate(started):
            self.announce(depth, subtask)
        self.stack = []
        for node, slot, child, start, *claim in frames:  # frames saved before claims have 4 fields
            f = Frame(node)
            f.slot, f.child, f.child_start = slot, child, start
            f.claim = bool(claim and claim[0])
            self.stack.append(f)

    def decision_state(self) -> tuple:
        """The task stack: each active task and the child it runs."""
        return tuple((f.node, f.child) for f in self.stack)

    def current_subtask(self, depth: int) -> str | None:
        """Name of the subtask this agent executes below stack depth ``depth`` (None if none)."""
        if depth < len(self.stack) and self.stack[depth].child >= 0:
            return self.nodes[self.stack[depth].child].name
        return None

    def holds(self, child: int, parent: int | None = None) -> bool:
        """Whether this agent holds a claim on node ``child`` (:class:`~deepmaxq.hierarchy.Claim`),
        as a child of node ``parent`` where given: a claim is on its Q node (parent, child)."""
        return any(f.claim and f.child == child and (parent is None or f.node == parent) for f in self.stack)

    def _claimed_out(self, nid: int, s) -> frozenset:
        """The children of ``nid`` whose Claim is used up in s: as many of the other claimants
        hold it as its capacity, on this Q node (the same child under another parent, or under
        ``nid``'s task with another parameter, is another claim). Where that is every available child, none is (the claims
        order the team's choices; they do not leave an agent without one)."""
        info = self.keys.children(nid, s)
        slots = self.nodes[nid].slots
        out = set()
        for slot, child, _ in info:
            capacity = slots[slot].capacity
            if capacity is None:
                continue
            cap = capacity(s)
            if cap is not None and sum(a is not self and a.holds(child, nid) for a in self.claimants) >= cap:
                out.add(child)
        return frozenset(out) if len(out) < len(info) else frozenset()

    def _choose(self, frame: Frame, s, depth: int, ctx) -> tuple:
        nid = frame.node
        skip = self._claimed_out(nid, s) if self.claimants is not None and self.has_claim[nid] else frozenset()
        if self.training:
            t = self.decisions[nid]
            self.decisions[nid] = t + 1
            eps = self.epsilon(t)
            if eps > 0.0 and self.rng.random() < eps:
                info = self.keys.children(nid, s)
                if not info:
                    raise HierarchyError(f"task {self.nodes[nid].name!r} has no available child in state {s!r}")
                if skip:
                    info = [c for c in info if c[1] not in skip]
                slot, child, _ = info[int(self.rng.integers(len(info)))]
                return slot, child
        best = self.backend.greedy(nid, s, depth, ctx, not self.training, skip)
        if best is None:
            raise HierarchyError(f"task {self.nodes[nid].name!r} has no available child in state {s!r}")
        return best[0], best[1]

    def act(self, obs, mask=None, polled: bool = False) -> Any:
        """The primitive action to execute in ``obs``: descend from the innermost active task.

        ``obs`` may be an ndarray or a list (made a tuple here, once). ``mask`` is accepted
        for the common agent contract and not read: primitives say where they may run
        through ``Primitive(available=...)``. A greedy agent (``training = False``) may be
        called in a plain loop without ``observe``: the tasks whose termination predicate
        holds in ``obs`` end first. Tasks that end on *events* end only through
        ``observe(..., events=...)``. ``polled=True`` (evaluation only; or the attribute
        ``polled`` on a greedy agent) re-chooses greedily from the root at every step
        (Dietterich's polled execution) instead of running subtasks to termination.
        """
        obs = hashable(obs)
        if self._last is not None:
            if self.training:
                raise RuntimeError(
                    "act() called twice without observe(): a learning agent needs "
                    "observe(reward, obs, terminated, truncated) after every act() (or set training = False)"
                )
            self.observe(0.0, obs, False)  # no learning: ends the tasks whose T_i holds in obs
        if polled and self.training:
            raise RuntimeError("polled execution is for evaluation (training=False)")
        if polled or (self.polled and not self.training):
            self.stack = []
        if not self.stack:
            self.stack.append(Frame(self.h.root))
            if self.trace is not None:
                self.trace.append(("enter", 0, self.nodes[self.h.root].name))
        ctx = self._context()
        t_now = self.offset + len(self.traj_s)
        depth = len(self.stack) - 1
        frame = self.stack[-1]
        while True:
            if frame.slot < 0:
                frame.slot, frame.child = self._choose(frame, obs, depth, ctx)
                frame.child_start = t_now
                if self.claimants is not None:  # (a new or reset frame holds no claim)
                    capacity = self.nodes[frame.node].slots[frame.slot].capacity
                    frame.claim = capacity is not None and capacity(obs) is not None
                if depth < self.joint_levels:
                    self.announce(depth, self.nodes[frame.child].name)
            child = self.nodes[frame.child]
            if self.trace is not None:
                self.trace.append(("act" if child.primitive else "enter", depth + 1, child.name))
            if child.primitive:
                break
            frame = Frame(child.id)
            self.stack.append(frame)
            depth += 1
        self._last = (frame.child, obs, ctx)
        return child.action

    # ================================================================= learning
    def observe(
        self,
        reward: float,
        obs,
        terminated: bool,
        truncated: bool = False,
        *,
        discount: float | None = None,
        events: frozenset = frozenset(),
    ) -> None:
        """The primitive chosen by ``act`` ended in ``obs`` with ``reward``: learn, pop ended tasks.

        ``terminated``: the environment's episode ended (every task is done in ``obs``).
        ``truncated``: a time limit cut the episode; what completed at this step is learned
        from, the unfinished subtasks above are dropped without an update.
        """
        if self._last is None:
            raise RuntimeError("observe() called without a preceding act()")
        obs = hashable(obs)
        prim, s, ctx = self._last
        self._last = None
        g = self.gamma if discount is None else float(discount)
        reward = float(reward)  # numpy scalars would not load with weights_only=True
        if self.training:
            self.backend.leaf_sample(prim, self.keys.leaf(prim, s), reward)
        self.traj_s.append(s)
        self.traj_g.append(g)
        self.traj_c.append(ctx)
        self.traj_r.append(reward)

        stack = self.stack
        nodes = self.nodes
        if events and self.claimants is not None:  # a claim released before its child ends
            for f in stack:
                if f.claim:
                    release = nodes[f.node].slots[f.slot].release
                    f.claim = release is None or not release(events)
        # The highest task whose termination holds ends, and every task below it.
        own = [nodes[f.node].ends(obs, events) for f in stack]
        ended = [terminated or e for e in own]
        ends = ended.index(True) if True in ended else len(stack)
        ctx_end = self._context() if self.joint_levels else ()
        interrupted = terminated and own[0] and self.episode_end == "interrupt"
        if self.training and stack and self.siblings[stack[-1].node]:
            self._all_goals(len(stack) - 1, prim, s, ctx, obs, ctx_end, events, terminated, interrupted)
        # Frames from the innermost up to ends-1 see their child end now.
        for d in range(len(stack) - 1, max(ends - 1, 0) - 1, -1):
            frame = stack[d]
            if self.training and (own[d] or not interrupted):
                self._update(frame, d, obs, ended[d], ctx_end, events, terminated)
            if d >= ends:
                if self.trace is not None:
                    self.trace.append(("exit", d, nodes[frame.node].name))
                stack.pop()
            else:
                frame.slot = frame.child = -1
                frame.claim = False
        if terminated or truncated or not stack:
            self.stack = []
            self._clear_trajectory()
        elif len(self.traj_s) > 4096:
            self._trim()
        if self.training and self._after_observe is not None:
            self._after_observe()

    def _update(
        self, frame: Frame, depth: int, s1, done: bool, ctx_end, events: frozenset = frozenset(), terminated: bool = False
    ) -> None:
        """Frame's child ended in s1: the SMDP sample of its Q node, for every state it visited,
        handed to the backend (the end-of-subtask rules live here once)."""
        pseudo = self._terminal_pseudo(frame.node, s1, events, terminated) if done else None
        visited = self._visited(frame, depth)
        if self.joint_residual and depth < self.joint_levels:
            visited = self._with_residual(frame, depth, visited)
        self.backend.smdp_sample(frame.node, frame.slot, depth, visited, s1, ctx_end, pseudo)

    def _all_goals(self, depth: int, prim: int, s, ctx, s1, ctx_end, events: frozenset, terminated: bool,
                   interrupted: bool) -> None:
        """The primitive ``prim`` run from s to s1 by the innermost task, as a sample for each
        of that task's other parameter values that could run in s and run ``prim`` there
        (the episode's end as in :meth:`observe`)."""
        slot_index = self.stack[depth].slot
        joint = depth < self.joint_levels
        for sib in self.siblings[self.stack[depth].node]:
            node = self.nodes[sib]
            slot = node.slots[slot_index]
            if not node.can_start(s) or slot.node(s) != prim:
                continue
            own = node.ends(s1, events)
            if interrupted and not own:
                continue
            done = own or terminated
            pseudo = self._terminal_pseudo(sib, s1, events, terminated) if done else None
            key = slot.key(s)
            visited = [(self.keys.qkey(key, depth, ctx, prim) if joint else key, self.traj_g[-1])]
            if joint and self.joint_residual:  # the child is the primitive: R = its reward
                visited = [(*visited[0], self.traj_r[-1] - self.backend.evaluate(prim, s, depth + 1, ctx))]
            self.backend.smdp_sample(sib, slot_index, depth, visited, s1, ctx_end, pseudo)

    def _terminal_pseudo(self, nid: int, s1, events: frozenset, terminated: bool) -> float:
        """R~_i(s') where task i ended in s'. The episode's end is an absorbing state: no
        pseudo-reward there (as in the solver)."""
        return 0.0 if terminated else self.nodes[nid].pseudo_reward(s1, events)

    def _visited(self, frame: Frame, depth: int):
        """``(Q-node key of s_k, g_k)`` for every state s_k the frame's child visited, newest
        first (all-states updating); ``g_k`` is the discount from s_k to the child's end.
        At joint depths the key carries the others' subtasks *at s_k*. A Q node whose child is
        bound from the state (``Child(param=callable)``) takes the sample only at the s_k that
        bind it to the child that ran: elsewhere it would run another child."""
        slot = self.nodes[frame.node].slots[frame.slot]
        key_of, resolve = slot.key, slot.resolve
        traj_s, traj_g, traj_c = self.traj_s, self.traj_g, self.traj_c
        joint = depth < self.joint_levels
        qkey, child = self.keys.qkey, frame.child
        g = 1.0
        for i in range(len(traj_s) - 1, frame.child_start - self.offset - 1, -1):
            g *= traj_g[i]
            s = traj_s[i]
            if resolve is not None and resolve(s) != child:
                continue
            key = key_of(s)
            yield (qkey(key, depth, traj_c[i], child) if joint else key), g

    def _with_residual(self, frame: Frame, depth: int, visited):
        """``joint_residual``: each ``(key, g_k)`` of :meth:`_visited` with ``R_k - V(a, s_k)``,
        R_k the child's discounted reward from s_k to its end and V(a, s_k) its value now, read
        in the context at s_k (the same states, newest first)."""
        child, start = frame.child, frame.child_start - self.offset
        resolve = self.nodes[frame.node].slots[frame.slot].resolve
        traj_s, traj_g, traj_c, traj_r = self.traj_s, self.traj_g, self.traj_c, self.traj_r
        pairs = iter(visited)
        R = 0.0
        for i in range(len(traj_s) - 1, start - 1, -1):
            R = traj_r[i] + traj_g[i] * R
            if resolve is not None and resolve(traj_s[i]) != child:
                continue  # _visited skipped it too
            key, g = next(pairs)
            yield key, g, R - self.backend.evaluate(child, traj_s[i], depth + 1, traj_c[i])

    def _clear_trajectory(self) -> None:
        self.offset += len(self.traj_s)
        self.traj_s, self.traj_g, self.traj_c, self.traj_r = [], [], [], []

    def _trim(self) -> None:
        """Drop trajectory entries no active frame still needs (long, continuing tasks)."""
        starts = [f.child_start for f in self.stack if f.slot >= 0]
        keep_from = min(starts) if starts else self.offset + len(self.traj_s)
        cut = keep_from - self.offset
        if cut > 0:
            del self.traj_s[:cut], self.traj_g[:cut], self.traj_c[:cut], self.traj_r[:cut]
            self.offset = keep_from

    # ================================================================= checkpoints
    def state_dict(self) -> dict:
        """The backend's state (values, ...) and :meth:`machine_state`: plain python and
        tensors only."""
        return {**self.backend.state_dict(), **self.machine_state()}

    def machine_state(self) -> dict:
        """What is the agent's own beside its backend (which a team's agents may share): the
        per-node decision counts and the exploration generator."""
        return {"decisions": list(self.decisions), "rng": self.rng.bit_generator.state}

    def load_state_dict(self, state: dict) -> None:
        """Restore what :meth:`state_dict` returned."""
        self.backend.load_state_dict(state)
        self.load_machine_state(state)

    def load_machine_state(self, state: dict) -> None:
        """Restore what :meth:`machine_state` returned."""
        self.decisions = list(state["decisions"])
        if state.get("rng") is not None:
            self.rng.bit_generator.state = state["rng"]  # exploration draws continue where they stopped
