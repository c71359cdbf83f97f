"""Neural value store: per-Q-node MLPs for C and C~, per-primitive MLPs for V.

Why per Q node (and not one per-task MLP with a head per child): in our hierarchy API the
state abstraction belongs to the *Q node* -- under Taxi's Get, QPickup sees
``(taxi cell, passenger)`` and QNavigateForGet sees only ``passenger``. A per-task trunk over
the union of its Q nodes' inputs would let C(Get, s, Navigate) depend on the taxi cell,
throwing away Dietterich's safe abstraction (the reason MAXQ needs 632 values instead of
3,000) and breaking the exact tabular/neural equivalence. So every Q node ``(i, a)`` gets its
own small MLP over its own abstracted key, with output ``C(i, s, a)`` and, where task ``i``
has a pseudo-reward, a second output ``C~(i, s, a)``. A task's "heads" are its Q nodes' MLPs.

To keep that fast, the MLPs of *all* Q nodes are one :class:`StackedMLP`: parameters of
shape ``(members, in, out)``, inputs zero-padded to the widest Q node. A minibatch's
(sample, Q node) pairs are grouped by member into one padded block, so evaluating every Q
node a minibatch needs -- across all tasks -- is one batched matmul per layer.
:class:`LoopMLP` holds the same members as separate ``nn.Linear`` stacks and loops over
them (same initial weights, same numbers; it exists to measure what stacking buys).

Keys are interned: each distinct (Q node, key) pair seen gets a *row* (>= 1) in a feature
bank holding its encoded vector; row 0 is the all-zero "absent" row. Replay buffers and
graph views store rows (ints), never floats, so their size does not depend on the
encoders' widths.

A **graph view** of a state s is a long vector ``[kid(Q) | child(Q) | leaf(P)]``: the row
of every Q node's key at s (0 where that Q node cannot run at s, or was not reached),
the node id each Q node runs at s (parameterised children resolve per state), and the row
of each primitive's V key. :meth:`NeuralValues.evaluate` turns a batch of views into
``V(n, s)`` for every node, level by level (primitives, then composites by height), with no
per-sample Python -- the MAXQ graph recursion of Dietterich's EvaluateMaxNode, batched.
"""

from __future__ import annotations

import ast
import copy
import math
from typing import Hashable, Sequence

import torch
from torch import nn

from deepmaxq.hierarchy import Hierarchy
from deepmaxq.values.features import FeatureMap

_ACTIVATIONS = {"relu": torch.relu, "tanh": torch.tanh}


def _init_member(in_dim: int, hidden: Sequence[int], out_dim: int, bias: bool, output_init: float | None,
                 generator: torch.Generator, dtype) -> list[tuple[torch.Tensor, torch.Tensor | None]]:
    """One member's layers ``[(W (in, out), b (out,) | None), ...]``.

    PyTorch's ``nn.Linear`` default: ``U(-1/sqrt(fan_in), 1/sqrt(fan_in))`` for W and b.
    ``output_init`` = v: the last layer starts constant -- with a bias, ``W = 0, b = v``
    (every output is v); without a bias (a linear layer over one-hot features), ``W = v``.
    """
    sizes = [in_dim, *hidden, out_dim]
    layers = []
    for li, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
        last = li == len(sizes) - 2
        bound = 1.0 / math.sqrt(max(a, 1))
        if last and output_init is not None:
            W = torch.full((a, b), 0.0 if bias else float(output_init), dtype=dtype)
            B = torch.full((b,), float(output_init), dtype=dtype) if bias else None
        else:
            W = (torch.rand((a, b), generator=generator, dtype=dtype) * 2 - 1) * bound
            B = (torch.rand((b,), generator=generator, dtype=dtype) * 2 - 1) * bound if bias else None
        layers.append((W, B))
    return layers


class StackedMLP(nn.Module):
    """``M`` independent MLPs as stacked parameters ``W_l: (M, in_l, out_l)``.

    Member m reads the first ``in_dims[m]`` input columns (the rest are zero padding) and
    writes the first ``out_dims[m]`` outputs; ``forward(x, m)`` evaluates member ``m[b]`` on
    row ``b``.
    """

    def __init__(self, in_dims: Sequence[int], out_dims: Sequence[int], hidden: Sequence[int], *,
                 activation: str = "relu", bias: bool = True, output_init: float | None = None,
                 generator: torch.Generator, dtype=torch.float32):
        super().__init__()
        self.M, self.in_dim, self.out_dim = len(in_dims), max(in_dims), max(out_dims)
        self.in_dims, self.out_dims = list(in_dims), list(out_dims)
        self.act = _ACTIVATIONS[activation]
        sizes = [self.in_dim, *hidden, self.out_dim]
        Ws = [torch.zeros((self.M, a, b), dtype=dtype) for a, b in zip(sizes[:-1], sizes[1:])]
        Bs = [torch.zeros((self.M, b), dtype=dtype) for b in sizes[1:]] if bias else None
        for m, (d, o) in enumerate(zip(in_dims, out_dims)):
            for li, (W, B) in enumerate(_init_member(d, hidden, o, bias, output_init, generator, dtype)):
                Ws[li][m, : W.shape[0], : W.shape[1]] = W
                if bias:
                    Bs[li][m, : B.shape[0]] = B
        self.weights = nn.ParameterList([nn.Parameter(W) for W in Ws])
        self.biases = nn.ParameterList([nn.Parameter(B) for B in Bs]) if bias else None

    def _forward(self, h: torch.Tensor) -> torch.Tensor:
        """Every member on its own rows: ``h: (M, rows, in) -> (M, rows, out)``."""
        n = len(self.weights)
        for li in range(n):
            h = torch.bmm(h, self.weights[li])
            if self.biases is not None:
                h = h + self.biases[li].unsqueeze(1)
            if li < n - 1:
                h = self.act(h)
        return h

    def _forward_rows(self, x: torch.Tensor, m: torch.Tensor) -> torch.Tensor:
        """Gathered weights, one row per sample: ``(B, in) -> (B, out)``."""
        h = x.unsqueeze(1)
        n = len(self.weights)
        for li in range(n):
            h = torch.bmm(h, self.weights[li][m])
            if self.biases is not None:
                h = h + self.biases[li][m].unsqueeze(1)
            if li < n - 1:
                h = self.act(h)
        return h.squeeze(1)

    def forward(self, x: torch.Tensor, m: torch.Tensor, distinct: bool = False) -> torch.Tensor:
        """Member ``m[b]`` on input ``x[b]``: ``x: (B, in)``, ``m: (B,) -> (B, out)``.

        The rows are grouped by member into a zero-padded ``(M, k, in)`` block (k = the
        most rows any member gets), so the whole batch is one ``bmm`` per layer however
        the rows are spread over members. ``distinct``: the caller knows no member repeats
        (one state's view), so k = 1."""
        if x.shape[0] <= 1:  # one row (online updates): no grouping needed
            return self._forward_rows(x, m) if x.shape[0] else x.new_zeros((0, self.out_dim))
        if distinct:
            X = x.new_zeros((self.M, 1, x.shape[1]))
            X[m, 0] = x
            return self._forward(X)[m, 0]
        onehot = torch.nn.functional.one_hot(m, self.M)  # (B, M)
        pos = (onehot.cumsum(0) * onehot).sum(1) - 1  # rank of each row within its member
        k = int(pos.max()) + 1
        X = x.new_zeros((self.M, k, x.shape[1]))
        X[m, pos] = x
        return self._forward(X)[m, pos]

    @torch.no_grad()
    def clip_grad_norm_(self, max_norm: float) -> None:
        """Clip each member's gradient norm separately (members are independent networks)."""
        params = [p for p in self.parameters() if p.grad is not None]
        if not params:
            return
        sq = sum(p.grad.pow(2).flatten(1).sum(1) for p in params)
        scale = (max_norm / (sq.sqrt() + 1e-6)).clamp(max=1.0)
        for p in params:
            p.grad.mul_(scale.view(-1, *([1] * (p.dim() - 1))))

    def member_parameters(self, m: int) -> int:
        """Parameter count of member m (its true, unpadded shape)."""
        sizes = [self.in_dims[m], *[w.shape[2] for w in self.weights[:-1]], self.out_dims[m]]
        return sum(a * b + (b if self.biases is not None else 0) for a, b in zip(sizes[:-1], sizes[1:]))


class LoopMLP(nn.Module):
    """The same ``M`` MLPs as :class:`StackedMLP` (same initial weights), as separate
    ``nn.Linear`` stacks evaluated in a Python loop over members."""

    def __init__(self, in_dims: Sequence[int], out_dims: Sequence[int], hidden: Sequence[int], *,
                 activation: str = "relu", bias: bool = True, output_init: float | None = None,
                 generator: torch.Generator, dtype=torch.float32):
        super().__init__()
        self.M, self.in_dim, self.out_dim = len(in_dims), max(in_dims), max(out_dims)
        self.in_dims, self.out_dims = list(in_dims), list(out_dims)
        self.act = _ACTIVATIONS[activation]
        self.members = nn.ModuleList()
        for d, o in zip(in_dims, out_dims):
            layers = nn.ModuleList()
            for W, B in _init_member(d, hidden, o, bias, output_init, generator, dtype):
                lin = nn.Linear(W.shape[0], W.shape[1], bias=bias, dtype=dtype)
                with torch.no_grad():
                    lin.weight.copy_(W.T)
                    if bias:
                        lin.bias.copy_(B)
                layers.append(lin)
            self.members.append(layers)

    def _member(self, m: int, x: torch.Tensor) -> torch.Tensor:
        layers = self.members[m]
        h = x[..., : self.in_dims[m]]
        for li, lin in enumerate(layers):
            h = lin(h)
            if li < len(layers) - 1:
                h = self.act(h)
        return h

    def _pad(self, y: torch.Tensor) -> torch.Tensor:
        return y if y.shape[-1] == self.out_dim else torch.nn.functional.pad(y, (0, self.out_dim - y.shape[-1]))

    def forward(self, x: torch.Tensor, m: torch.Tensor, distinct: bool = False) -> torch.Tensor:
        """Member ``m[b]`` on input ``x[b]``, one member at a time."""
        out = x.new_zeros((x.shape[0], self.out_dim))
        for u in torch.unique(m).tolist():
            idx = (m == u).nonzero().squeeze(1)
            out = out.index_put((idx,), self._pad(self._member(u, x[idx])))
        return out

    @torch.no_grad()
    def clip_grad_norm_(self, max_norm: float) -> None:
        for layers in self.members:
            ps = [p for p in layers.parameters() if p.grad is not None]
            if ps:
                torch.nn.utils.clip_grad_norm_(ps, max_norm)

    def member_parameters(self, m: int) -> int:
        return sum(p.numel() for p in self.members[m].parameters())


class Nets(nn.Module):
    """The Q-node ensemble (outputs ``[C, C~]``) and the primitive ensemble (output ``V``)."""

    def __init__(self, q_in: Sequence[int], q_out: Sequence[int], leaf_in: Sequence[int], *, hidden, leaf_hidden,
                 activation, bias, output_init, batched: bool, generator, dtype):
        super().__init__()
        cls = StackedMLP if batched else LoopMLP
        kw = dict(activation=activation, bias=bias, output_init=output_init, generator=generator, dtype=dtype)
        self.q = cls(q_in, q_out, hidden, **kw)
        self.leaf = cls(leaf_in, [1] * len(leaf_in), leaf_hidden, **kw)


class KeyBank:
    """Interned keys of one ensemble: each distinct (member, key) seen gets a row >= 1 of a
    growing tensor holding its encoding (``encoders[member](key)``); row 0 is the all-zero
    "absent" row. ``keys[row]`` decodes a row."""

    def __init__(self, encoders: Sequence, dtype):
        self.encoders = list(encoders)
        self.dtype = dtype
        self.width = max(e.dim for e in self.encoders)
        self.reset()

    def reset(self) -> None:
        self.rows: dict[tuple[int, Hashable], int] = {}
        self.keys: list[tuple[int, Hashable]] = [(-1, None)]
        self.x = torch.zeros((64, self.width), dtype=self.dtype)

    def encode(self, member: int, key: Hashable) -> torch.Tensor:
        """``key``'s encoding for ``member``, zero-padded to the bank's width: ``(1, width)``."""
        vec = self.encoders[member](key)
        x = torch.zeros((1, self.width), dtype=self.dtype)
        x[0, : len(vec)] = torch.as_tensor(vec, dtype=self.dtype)
        return x

    def row(self, member: int, key: Hashable) -> int:
        """Row of ``member``'s ``key`` (encoded on first sight)."""
        r = self.rows.get((member, key))
        if r is None:
            r = self.rows[(member, key)] = len(self.keys)
            self.keys.append((member, key))
            if r >= self.x.shape[0]:
                self.x = torch.cat([self.x, torch.zeros_like(self.x)])
            self.x[r] = self.encode(member, key)[0]
        return r

    def lookup(self, member: int, key: Hashable) -> torch.Tensor:
        """``(1, width)`` input for a read: the interned row if seen, else encoded afresh
        (a read must not grow the bank)."""
        r = self.rows.get((member, key))
        return self.x[r : r + 1] if r is not None else self.encode(member, key)

    def state_dict(self) -> list:
        return [[m, repr(k)] for m, k in self.keys[1:]]

    def load_state_dict(self, keys: list) -> None:
        """Re-encode the keys in the same order, so every row number is as it was."""
        self.reset()
        for m, k in keys:
            self.row(int(m), ast.literal_eval(k))


class NeuralValues:
    """The neural value store: same reads as :class:`~deepmaxq.values.tabular.TabularValues`
    (``completion``, ``completion_tilde``, ``leaf``, ``num_values``), plus batched graph
    evaluation over views.

    Parameters
    ----------
    hierarchy: the compiled task graph.
    features: an encoder per Q node and per primitive (see :mod:`deepmaxq.values.features`).
    hidden / leaf_hidden: hidden widths of each Q node's / each primitive's MLP (``()`` =
        linear).
    activation, bias, output_init, dtype: see :class:`~deepmaxq.learners.neural_config.NeuralConfig`.
    batched: all members in one :class:`StackedMLP` (True) or a :class:`LoopMLP`.
    target: keep a separate target copy of the networks (False: ``self.target is self.net``).
    generator: the learner's ``torch.Generator`` (initial weights are drawn from it).
    """

    def __init__(self, hierarchy: Hierarchy, features: FeatureMap, *, hidden: Sequence[int] = (64,),
                 leaf_hidden: Sequence[int] | None = None, activation: str = "relu", bias: bool = True,
                 output_init: float | None = 0.0, dtype=torch.float32, batched: bool = True, target: bool = True,
                 generator: torch.Generator | None = None):
        features.check(hierarchy)
        self.h = hierarchy
        self.features = features
        self.dtype = dtype
        self.init = 0.0 if output_init is None else float(output_init)
        nodes = hierarchy.nodes
        self.N = len(nodes)
        # ---- indices: Q nodes (composite, slot) and primitives
        self.qnodes: list[tuple[int, int]] = [(n.id, s.index) for n in hierarchy.composites for s in n.slots]
        self.qidx = {qs: q for q, qs in enumerate(self.qnodes)}
        self.Q = len(self.qnodes)
        self.prims = [n.id for n in hierarchy.primitives]
        self.pidx = {nid: p for p, nid in enumerate(self.prims)}
        self.prim_ids = torch.tensor(self.prims, dtype=torch.long)
        self.P = len(self.prims)
        self.W = 2 * self.Q + self.P  # width of a graph view
        self.pseudo = {n.id for n in hierarchy.composites if n.has_pseudo_reward}
        q_in = [features.qnodes[qs].dim for qs in self.qnodes]
        q_out = [2 if qs[0] in self.pseudo else 1 for qs in self.qnodes]
        leaf_in = [features.leaves[nid].dim for nid in self.prims]
        g = generator if generator is not None else torch.Generator().manual_seed(0)
        self.net = Nets(q_in, q_out, leaf_in, hidden=tuple(hidden),
                        leaf_hidden=tuple(hidden if leaf_hidden is None else leaf_hidden), activation=activation,
                        bias=bias, output_init=output_init, batched=batched, generator=g, dtype=dtype)
        self.target = copy.deepcopy(self.net).requires_grad_(False) if target else self.net
        # column of C~ in each Q node's output (C~ aliases C where there is no pseudo-reward)
        self.ct_col = torch.tensor([1 if o == 2 else 0 for o in q_out], dtype=torch.long)
        self.cc_cols = torch.stack([torch.zeros_like(self.ct_col), self.ct_col], dim=1)  # [C, C~] columns
        self.q_node = torch.tensor([qs[0] for qs in self.qnodes], dtype=torch.long)  # parent node of each Q node
        # ---- interned keys (replay buffers and views hold rows, never floats)
        self.q_bank = KeyBank([features.qnodes[qs] for qs in self.qnodes], dtype)
        self.leaf_bank = KeyBank([features.leaves[nid] for nid in self.prims], dtype)
        self._build_levels()

    # ------------------------------------------------------------------ structure
    def _build_levels(self) -> None:
        """Composite nodes grouped by height (1 + the highest child), each level as padded
        ``(nodes, slots)`` index tables, so one level is evaluated in a handful of ops."""
        h = self.h
        height = {}
        for node in h.topological():
            if node.primitive:
                height[node.id] = 0
            else:
                height[node.id] = 1 + max(height[c] for s in node.slots for c in h.slot_nodes(s))
        self.levels = []
        for lv in sorted({height[n.id] for n in h.composites}):
            ids = [n.id for n in h.composites if height[n.id] == lv]
            k = max(len(h.nodes[i].slots) for i in ids)
            qtab = torch.zeros((len(ids), k), dtype=torch.long)
            valid = torch.zeros((len(ids), k), dtype=torch.bool)
            for r, i in enumerate(ids):
                for s in h.nodes[i].slots:
                    qtab[r, s.index] = self.qidx[(i, s.index)]
                    valid[r, s.index] = True
            self.levels.append((torch.tensor(ids, dtype=torch.long), qtab.reshape(-1), valid, len(ids), k))

    # ------------------------------------------------------------------ evaluation
    def q_values(self, rows: torch.Tensor, q: torch.Tensor, net: Nets | None = None) -> torch.Tensor:
        """``[C, C~]`` of Q node ``q[b]`` at key row ``rows[b]``: shape (B, 2). Differentiable."""
        net = self.net if net is None else net
        return net.q(self.q_bank.x.index_select(0, rows), q).gather(1, self.cc_cols.index_select(0, q))

    def leaf_values(self, rows: torch.Tensor, p: torch.Tensor, net: Nets | None = None) -> torch.Tensor:
        """V(a, s) of primitive index ``p[b]`` at key row ``rows[b]``: shape (B,). Differentiable."""
        net = self.net if net is None else net
        return net.leaf(self.leaf_bank.x.index_select(0, rows), p)[:, 0]

    def evaluate(self, view: torch.Tensor, net: Nets | None = None, best: bool = False) -> dict[str, torch.Tensor]:
        """Batched MAXQ graph evaluation on views ``(B, W)`` (call under ``no_grad`` or
        ``inference_mode``).

        Returns ``V`` (B, N): ``V(n, s)`` for every node n reached in the view (0 elsewhere,
        and 0 for a composite with no child available, as in the tabular learner);
        ``Vt`` (B, N): ``max_j [V(j,s) + C~(n,s,j)]`` for composites (the value driving n's
        own policy); ``CC`` (B, Q, 2): every Q node's ``[C, C~]``; with ``best``, also
        ``best`` (B, N): the greedy slot of each composite (-1 if none).

        Level by level, children first: ``j* = argmax_j [V(j,s) + C~(n,s,j)]`` over the
        available slots (first index on ties, as the tabular ``_greedy``), then
        ``V(n,s) = V(j*,s) + C(n,s,j*)``.
        """
        net = self.net if net is None else net
        view = view.long()  # views are stored as int32
        Q = self.Q
        B = view.shape[0]
        one = B == 1  # one state: no Q node appears twice
        kid, child, lrow = view[:, :Q], view[:, Q : 2 * Q], view[:, 2 * Q :]
        present = kid > 0
        # Only the (sample, Q node) pairs present in the views are evaluated.
        b, q = present.nonzero(as_tuple=True)
        out = net.q(self.q_bank.x.index_select(0, kid.masked_select(present)), q, distinct=one)
        CC = torch.zeros((B, Q, 2), dtype=self.dtype)
        CC[b, q] = out.gather(1, self.cc_cols.index_select(0, q))
        V = torch.zeros((B, self.N), dtype=self.dtype)
        lpresent = lrow > 0
        b, p = lpresent.nonzero(as_tuple=True)
        rows = lrow.masked_select(lpresent)
        V[b, self.prim_ids[p]] = net.leaf(self.leaf_bank.x.index_select(0, rows), p, distinct=one)[:, 0]
        Vt = torch.zeros((B, self.N), dtype=self.dtype)
        Best = torch.full((B, self.N), -1, dtype=torch.long) if best else None
        for ids, flat, valid, n, k in self.levels:
            vch = V.gather(1, child.index_select(1, flat)).view(B, n, k)
            cc = CC.index_select(1, flat).view(B, n, k, 2)
            avail = present.index_select(1, flat).view(B, n, k) & valid
            none = ~avail.any(2)
            qt = (vch + cc[..., 1]).masked_fill(~avail, -math.inf)
            j = qt.argmax(2, keepdim=True)  # first max
            V[:, ids] = (vch + cc[..., 0]).gather(2, j).squeeze(2).masked_fill(none, 0.0)
            Vt[:, ids] = qt.gather(2, j).squeeze(2).masked_fill(none, 0.0)
            if best:
                Best[:, ids] = j.squeeze(2).masked_fill(none, -1)
        out = {"V": V, "Vt": Vt, "CC": CC}
        if best:
            out["best"] = Best
        return out

    # ------------------------------------------------------------------ reads (tabular interface)
    @torch.no_grad()
    def _q_read(self, node: int, slot: int, key: Hashable) -> torch.Tensor:
        q = self.qidx[(node, slot)]
        return self.net.q(self.q_bank.lookup(q, key), torch.tensor([q]))[0]

    def completion(self, node: int, slot: int, key: Hashable) -> float:
        """C(node, s, slot) at the Q node's (abstracted) key."""
        return float(self._q_read(node, slot, key)[0])

    def completion_tilde(self, node: int, slot: int, key: Hashable) -> float:
        out = self._q_read(node, slot, key)
        return float(out[1] if node in self.pseudo else out[0])

    @torch.no_grad()
    def leaf(self, node: int, key: Hashable) -> float:
        """V(a, s) of primitive ``node`` at its key."""
        p = self.pidx[node]
        return float(self.net.leaf(self.leaf_bank.lookup(p, key), torch.tensor([p]))[0, 0])

    # ------------------------------------------------------------------ counting
    def counts(self) -> dict[str, int]:
        """Trainable parameters per Q node (``"Parent/child"``) and per primitive (``"V(a)"``)."""
        out = {}
        for q, (nid, slot) in enumerate(self.qnodes):
            node = self.h.nodes[nid]
            out[f"{node.name}/{node.slots[slot].label}"] = self.net.q.member_parameters(q)
        for p, nid in enumerate(self.prims):
            out[f"V({self.h.nodes[nid].name})"] = self.net.leaf.member_parameters(p)
        return out

    def num_values(self) -> int:
        """The neural analogue of the tabular count: trainable parameters (unpadded)."""
        return sum(self.counts().values())

    # ------------------------------------------------------------------ target network
    @torch.no_grad()
    def update_target(self, tau: float = 1.0) -> None:
        """``theta' <- tau theta + (1 - tau) theta'`` (tau = 1: hard copy)."""
        if self.target is self.net:
            return
        for tp, p in zip(self.target.parameters(), self.net.parameters()):
            if tau >= 1.0:
                tp.copy_(p)
            else:
                tp.lerp_(p, tau)

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict:
        """Networks, target networks and the interned keys (as ``repr``), all tensors or
        plain lists: loads with ``torch.load(weights_only=True)``. Feature rows are
        re-encoded from the keys on load, in the same order."""
        return {
            "net": self.net.state_dict(),
            "target": None if self.target is self.net else self.target.state_dict(),
            "q_keys": self.q_bank.state_dict(),
            "leaf_keys": self.leaf_bank.state_dict(),
        }

    def load_state_dict(self, state: dict) -> None:
        self.net.load_state_dict(state["net"])
        if state["target"] is not None and self.target is not self.net:
            self.target.load_state_dict(state["target"])
        self.q_bank.load_state_dict(state["q_keys"])
        self.leaf_bank.load_state_dict(state["leaf_keys"])
