"""Tabular value store: the completion tables C and C~ per Q node, and V per primitive.

Tables are dicts from an abstracted-state key to a float, grown on first visit, so the
number of values stored is exactly the number of abstract states a Q node has seen
(Dietterich's count: 632 on Taxi with his safe abstractions).
"""

from __future__ import annotations


from typing import Hashable

from deepmaxq.hierarchy import Hierarchy
from deepmaxq.values.keys import pack, unpack

#: ``init_tilde`` that derives C~'s start from the pseudo-rewards each task pays.
INIT_FROM_PSEUDO = "pseudo_reward"
#: ``joint_init``: what a joint entry never updated holds -- the marginal over the others'
#: subtasks capped at ``init``, or ``init`` (the paper's tables, one independent entry per context).
JOINT_INITS = ("marginal", "init")


def read_joint(table: dict, marginal: dict | None, key, init: float) -> float:
    """``table[key]``; for a joint key ``(base, others)`` never updated, ``marginal[base]`` capped
    at ``init`` (``marginal`` None: ``init``, the paper's tables)."""
    v = table.get(key)
    if v is not None:
        return v
    return init if marginal is None else min(marginal.get(key[0], init), init)


class TabularValues:
    """``C[i][slot]``, ``Ct[i][slot]`` (C~) and ``V[a]`` as dicts over abstract keys.

    ``init`` is the value of a key never updated (0 is optimistic for negative rewards);
    ``init_tilde`` (default ``init``) that of a C~ entry of a task with a pseudo-reward, whose
    values are the pseudo-reward's scale rather than the task's (``ct_init[i]``: C~'s default
    per node). ``init_tilde="pseudo_reward"`` derives it from the task: the largest of ``init``
    and the pseudo-rewards task i has paid so far (:meth:`saw_pseudo_reward`), an optimistic
    start that needs no number fitted to one task.
    C~ is kept separately only for tasks with a pseudo-reward; elsewhere ``Ct`` aliases ``C``
    (they obey the same update, so storing both would only double the count).

    ``root_average`` (a rate in (0, 1], default None: off): ``avg[slot]`` keeps, per entry of
    the root's C~, an exponential average of its values over its updates (Polyak-Ruppert
    averaging of a constant-step iterate), which the greedy policy reads at the root.

    ``joint_init="marginal"`` (default): ``Cm[i][slot]`` / ``Ctm[i][slot]`` keep, per key
    *without* the others' subtasks, the same update applied to every joint sample of that key
    whatever the others ran: C(i, s, a), the marginal of C^j(i, s, a, a^-j) over the contexts
    seen. A joint entry never updated reads min(marginal, ``init``), and its first update
    starts from it. Optimism is for what the agent chooses; the others' subtasks are not its
    choice, so a context never seen is valued by the less optimistic of the two: with costs
    (init 0 above every value) what the agent knows of (s, a), not an init that sends the
    greedy policy after every (s, a, context) in turn; with rewards (init 0 below every
    value) ``init``, a joint entry as the paper's. ``"init"``: ``init`` always, the paper's tables.
    """

    def __init__(self, hierarchy: Hierarchy, init: float = 0.0, init_tilde: float | str | None = None,
                 root_average: float | None = None, joint_init: str = "marginal"):
        if joint_init not in JOINT_INITS:
            raise ValueError(f"joint_init must be one of {JOINT_INITS}, got {joint_init!r}")
        if isinstance(init_tilde, str) and init_tilde != INIT_FROM_PSEUDO:
            raise ValueError(f"init_tilde must be a number, None or {INIT_FROM_PSEUDO!r}, got {init_tilde!r}")
        if root_average is not None and not 0.0 < root_average <= 1.0:
            raise ValueError(f"root_average must be in (0, 1] or None, got {root_average!r}")
        self.h = hierarchy
        self.init = float(init)
        self.root_average = root_average
        root = hierarchy.nodes[hierarchy.root]
        self.avg: list[dict] | None = None if root_average is None else [{} for _ in root.slots]
        self.tilde_from_pseudo = init_tilde == INIT_FROM_PSEUDO
        tilde = self.init if init_tilde is None or self.tilde_from_pseudo else float(init_tilde)
        n = len(hierarchy.nodes)
        self.ct_init = [self.init] * n
        self.C: list[list[dict]] = [[] for _ in range(n)]
        self.Ct: list[list[dict]] = [[] for _ in range(n)]
        self.V: list[dict] = [{} for _ in range(n)]
        self.joint_init = joint_init
        self.marginal = joint_init == "marginal"
        self.Cm: list[list[dict]] = [[] for _ in range(n)]
        self.Ctm: list[list[dict]] = [[] for _ in range(n)]
        for node in hierarchy.composites:
            self.C[node.id] = [{} for _ in node.slots]
            self.Ct[node.id] = [{} for _ in node.slots] if node.has_pseudo_reward else self.C[node.id]
            self.Cm[node.id] = [{} for _ in node.slots]
            self.Ctm[node.id] = [{} for _ in node.slots] if node.has_pseudo_reward else self.Cm[node.id]
            if node.has_pseudo_reward:
                self.ct_init[node.id] = tilde

    # ----------------------------------------------------------------- reading
    def _marginal(self, tables: list, node: int, slot: int) -> dict | None:
        """The marginal table of a joint Q node (only joint ones are ever written), else None."""
        m = tables[node][slot]
        return m if self.marginal and m else None

    def completion(self, node: int, slot: int, key: Hashable) -> float:
        """C at a Q-node key; a joint key never updated reads its marginal (:func:`read_joint`)."""
        return read_joint(self.C[node][slot], self._marginal(self.Cm, node, slot), key, self.init)

    def completion_tilde(self, node: int, slot: int, key: Hashable) -> float:
        return read_joint(self.Ct[node][slot], self._marginal(self.Ctm, node, slot), key, self.ct_init[node])

    def leaf(self, node: int, key: Hashable) -> float:
        return self.V[node].get(key, self.init)

    def saw_pseudo_reward(self, node: int, pseudo: float) -> None:
        """Task ``node`` paid ``pseudo``: with ``init_tilde="pseudo_reward"`` its untried C~
        entries start at the largest paid so far."""
        if self.tilde_from_pseudo and pseudo > self.ct_init[node] and self.Ct[node] is not self.C[node]:
            self.ct_init[node] = pseudo

    def update_average(self, slot: int, key: Hashable) -> None:
        """After an update of the root's C~ at (slot, key): move its average towards it."""
        c, avg = self.Ct[self.h.root][slot][key], self.avg[slot]
        a = avg.get(key)
        avg[key] = c if a is None else a + self.root_average * (c - a)

    # ----------------------------------------------------------------- counting
    def counts(self) -> dict[str, int]:
        """Values stored per Q node (``"Parent/child"``, ``"Parent/child~"`` for C~,
        ``"... marginal"`` for the joint entries' marginals) and per primitive (``"V(a)"``)."""
        out: dict[str, int] = {}
        for node in self.h.nodes:
            if node.primitive:
                out[f"V({node.name})"] = len(self.V[node.id])
                continue
            for slot in node.slots:
                name, i = node.q_name(slot), slot.index
                out[name] = len(self.C[node.id][i])
                if node.has_pseudo_reward:
                    out[f"{name}~"] = len(self.Ct[node.id][i])
                if self.Cm[node.id][i]:  # written at joint depths only
                    out[f"{name} marginal"] = len(self.Cm[node.id][i])
                    if node.has_pseudo_reward:
                        out[f"{name}~ marginal"] = len(self.Ctm[node.id][i])
        return out

    def num_values(self) -> int:
        return sum(self.counts().values())

    # ----------------------------------------------------------------- checkpoints
    def state_dict(self) -> dict:
        """Every table through the key codec (:mod:`deepmaxq.values.keys`): loadable with
        ``torch.load(weights_only=True)``."""
        dump = pack
        state = {
            "C": [[dump(t) for t in self.C[n.id]] for n in self.h.composites],
            "Ct": [[dump(t) for t in self.Ct[n.id]] if n.has_pseudo_reward else [] for n in self.h.composites],
            "V": [dump(self.V[n.id]) for n in self.h.primitives],
        }
        if self.avg is not None:
            state["avg"] = [dump(t) for t in self.avg]
        if self.marginal:
            state["Cm"] = [[dump(t) for t in self.Cm[n.id]] for n in self.h.composites]
            state["Ctm"] = [[dump(t) for t in self.Ctm[n.id]] if n.has_pseudo_reward else [] for n in self.h.composites]
        if self.tilde_from_pseudo:
            state["ct_init"] = list(self.ct_init)
        return state

    def load_state_dict(self, state: dict) -> None:
        load = unpack
        for n, tables in zip(self.h.composites, state["C"]):
            self.C[n.id] = [load(t) for t in tables]
        for n, tables in zip(self.h.composites, state["Ct"]):
            self.Ct[n.id] = [load(t) for t in tables] if n.has_pseudo_reward else self.C[n.id]
        for n, rows in zip(self.h.primitives, state["V"]):
            self.V[n.id] = load(rows)
        if self.avg is not None:
            self.avg = [load(t) for t in state["avg"]]
        if self.marginal:
            for n, tables, tilde in zip(self.h.composites, state["Cm"], state["Ctm"]):
                self.Cm[n.id] = [load(t) for t in tables]
                self.Ctm[n.id] = [load(t) for t in tilde] if n.has_pseudo_reward else self.Cm[n.id]
        if "ct_init" in state:
            self.ct_init = [float(x) for x in state["ct_init"]]
